"""The Planner: init and step, the stages composed; Tunable (parameters as arrays)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import kinds, mpc
from shine_jax.planner.config import PlannerConfig
from shine_jax.planner.stages import (
    guide,
    impose,
    initial_state,
    predict,
    score,
    select,
    solve,
)
from shine_jax.planner.types import (
    ClassOverride,
    Observation,
    PlannerState,
    StepInfo,
    check_observation,
)


@struct.dataclass
class Tunable:
    """Planner quantities as arrays, so that a step can be differentiated (or vmapped) with
    respect to them; a None field keeps the config's value. mpc_weights: the MPC's cost weights
    (mpc.CostWeights); consistency (): the consistency factor (it only enters the class
    choice, an argmin: its pathwise derivative is zero); pedestrian_margin () m: the allowance
    of PlannerConfig.pedestrian_margin (the planning radius around every pedestrian is
    pedestrian_radius + it: the guidance's and the MPC's collision constraints, and the lower
    bound of the inflation); v_max () m/s: PlannerConfig.v_max, the speed limit (the MPC's
    v <= v_max constraints, its command clip, warm starts and straight reference, the
    guidance's speed cones and goal reach). Each replaces every use of its config field, so
    a step under Tunable arrays equal to the config's values is the configured step."""

    mpc_weights: mpc.CostWeights | None = None
    consistency: jax.Array | None = None
    pedestrian_margin: jax.Array | None = None
    v_max: jax.Array | None = None


class Planner:
    """A planner of one kind with its network parameters (None for lmpcc and gmpcc).

    `init` and `step` are pure functions of arrays (the config and parameters are closed over),
    so `jax.jit(planner.step)`, vmap over scenes and lax.scan over an episode all work, and
    `shine_jax.runtime` exports the step with the weights included. The step is the composition
    of the module's stages predict, guide, score, select and solve (lmpcc: predict and solve).
    tunable: arrays that replace config values (``Tunable``; they may be tracers, e.g. inside
    jax.grad).

    Derivatives: the command is differentiable with respect to the observation and the tunable
    arrays through prediction and the MPC (``mpc.implicit``); guidance, scoring and the class
    choice are discrete decisions and pass no gradient (their inputs are stop_gradient).
    """

    def __init__(self, config: PlannerConfig = PlannerConfig(), params: Any = None, *,
                 tunable: Tunable | None = None):
        if config.kind in kinds.LEARNED and params is None:
            raise ValueError("the shine planner needs network parameters "
                             "(shine_jax.checkpoint.load_shipped('all'))")
        self.config = config
        self.params = params
        self.tunable = Tunable() if tunable is None else tunable

    # -- state ------------------------------------------------------------------------------------
    def init(self, observation: Observation, key: jax.Array | None = None) -> PlannerState:
        """Initial state for a robot that has just started observing (initial_state)."""
        return initial_state(self.config, observation, key=key)

    # -- one control step --------------------------------------------------------------------------
    def step(self, state: PlannerState, observation: Observation, *,
             override: ClassOverride | None = None) -> tuple[jax.Array, PlannerState, StepInfo]:
        """One control period: returns (command (2,) [v, omega], next state, StepInfo).

        Any P >= 0 pedestrians (state from ``init`` with the same P); wrong shapes raise a
        one-line ValueError. override: a class choice imposed on this step (ClassOverride;
        guided kinds without mpc_all_classes; None: the planner's own)."""
        check_observation(observation, state)
        if override is not None and (not kinds.guided(self.config.kind)
                                     or self.config.mpc_all_classes):
            raise ValueError("a class override needs a guided planner (gmpcc, shine) without "
                             "mpc_all_classes")
        precision = self.config.matmul_precision
        if precision is None:
            return self._step(state, observation, override)
        with jax.default_matmul_precision(precision):
            return self._step(state, observation, override)

    def _step(self, state: PlannerState, observation: Observation,
              override: ClassOverride | None = None
              ) -> tuple[jax.Array, PlannerState, StepInfo]:
        cfg = self.config
        n = cfg.mpc.horizon_steps
        tune = self.tunable
        predicted = predict(cfg, state, observation, margin=tune.pedestrian_margin)
        key, k_plan = jax.random.split(state.key)
        dtype = predicted.obstacles.dtype
        if not kinds.guided(cfg.kind):  # predict + solve
            solution = solve(cfg, state, predicted, weights=tune.mpc_weights, v_max=tune.v_max)
            paths = jnp.zeros((1, n + 1, 2), dtype)
            g_valid = jnp.zeros((1,), bool)
            class_costs = class_lengths = jnp.full((1,), jnp.inf, dtype)
            h = jnp.zeros_like(state.previous_h)
            has_class = jnp.zeros((), bool)
            index = jnp.full((), -1, jnp.int32)
            n_classes = jnp.zeros((), jnp.int32)
            status = jnp.full((), -1, jnp.int32)
            class_h = class_acc = None
            followed_path = solution.reference
            changed = lost = jnp.zeros((), bool)
        else:
            discrete = jax.lax.stop_gradient(predicted)  # guidance and choice: no gradient
            # ... from the carried state either (its previous path, class and dwell): under
            # forward mode a scan's carry holds dense tangents, which would otherwise be pushed
            # through every guidance operation (wasted work, and 0 * inf where one is singular)
            guided = guide(cfg, jax.lax.stop_gradient(state), discrete, key=k_plan,
                           max_velocity=None if tune.v_max is None
                           else jax.lax.stop_gradient(tune.v_max))
            g = guided.result
            class_costs = score(cfg, g, discrete, params=jax.lax.stop_gradient(self.params))
            chosen = select(cfg, state, guided, class_costs=class_costs,
                            consistency=tune.consistency)
            if override is not None:
                chosen = impose(state, guided, chosen, class_costs=class_costs,
                                override=override)
            solution = solve(cfg, state, predicted, guided=guided, selection=chosen,
                             class_costs=class_costs, weights=tune.mpc_weights,
                             v_max=tune.v_max)
            has_class, index = chosen.has_class, solution.index
            followed_path = g.paths[index]
            changed = has_class & guided.known & ~guided.continues[index]
            lost = guided.known & ~jnp.any(guided.continues)
            h = jnp.where(has_class, g.h[index], 0.0)
            paths, g_valid = g.paths, g.valid
            class_costs = jnp.where(g.valid, class_costs, jnp.inf)
            class_lengths = jnp.where(g.valid, g.length, jnp.inf).astype(dtype)
            class_h = jnp.where(g.valid[:, None], g.h, 0.0).astype(dtype)
            class_acc = jnp.where(g.valid, g.acceleration, jnp.inf).astype(dtype)
            n_classes = g.n_valid.astype(jnp.int32)
            status = g.status.astype(jnp.int32)
            index = jnp.where(has_class, index, -1).astype(jnp.int32)

        sol, robot_ok = solution.mpc, predicted.robot_ok
        new_state = PlannerState(
            key=key, steps=state.steps + 1, controls=jnp.where(sol.feasible, sol.controls, 0.0),
            controls_valid=sol.feasible & robot_ok,
            previous_h=jnp.where(has_class, h, state.previous_h),
            previous_path=jnp.where(has_class, followed_path, state.previous_path),
            previous_age=jnp.where(has_class, 0, jnp.minimum(state.previous_age + 1,
                                                             cfg.previous_max_age + 1)),
            previous_valid=(has_class | state.previous_valid) & robot_ok,
            dwell=jnp.where(changed, 0, jnp.minimum(state.dwell + 1, cfg.min_dwell_steps)),
            robot_buffer=predicted.robot_buffer, robot_present=predicted.robot_present,
            pedestrian_buffer=predicted.pedestrian_buffer,
            pedestrian_present=predicted.pedestrian_present, kalman=predicted.kalman)
        info = StepInfo(
            h=h, has_class=has_class, class_index=index, n_classes=n_classes,
            guidance_status=status, mpc_feasible=sol.feasible, fallback=solution.fallback,
            invalid_input=~robot_ok, objective=sol.objective, plan=sol.states[:, :2],
            reference=solution.reference, guidance_paths=paths, guidance_valid=g_valid,
            class_costs=class_costs, class_changed=changed & robot_ok,
            class_lost=lost & robot_ok,
            class_lengths=class_lengths, class_h=class_h, class_accelerations=class_acc,
            active_set=sol.multipliers > 0, max_violation=sol.max_violation)
        return solution.command, new_state, info
