"""The stages of one step: predict, guide (and previous_class), score, select, solve."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from shine_jax import costs as costs_lib
from shine_jax import guidance, homology, kinds, mpc, network, prediction, selectors
from shine_jax.planner import backup
from shine_jax.planner.config import PlannerConfig
from shine_jax.planner.types import (
    ClassOverride,
    Guidance,
    Observation,
    PlannerState,
    Prediction,
    Selection,
    Solution,
    check_observation,
)


def _finite(x: jax.Array) -> jax.Array:
    return jnp.all(jnp.isfinite(x))


def _roll_in(buffer: jax.Array, value: jax.Array, axis: int) -> jax.Array:
    """Drop the oldest entry along axis and append value at the end."""
    rolled = jnp.roll(buffer, -1, axis=axis)
    index = [slice(None)] * buffer.ndim
    index[axis] = -1
    return rolled.at[tuple(index)].set(value)


def goal_grid(position: jax.Array, goal: jax.Array, config: PlannerConfig, *,
              max_velocity=None) -> tuple[jax.Array, jax.Array]:
    """Guidance goals (G, 2) around a reachable sub-goal toward goal, and their costs (G,);
    max_velocity: the speed limit (m/s; None: config.guidance.max_velocity)."""
    g = config.guidance
    speed = g.max_velocity if max_velocity is None else max_velocity
    reach = config.subgoal_fraction * speed * g.horizon_steps * g.dt
    d = goal - position
    dist = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    direction = jnp.where(dist > 1e-6, d / dist, jnp.array([1.0, 0.0], d.dtype))
    normal = jnp.stack([-direction[1], direction[0]])
    n_along, n_across = config.goal_grid
    along = jnp.linspace(-config.goal_spread[0], config.goal_spread[0], n_along) \
        if n_along > 1 else jnp.zeros(1)
    across = jnp.linspace(-config.goal_spread[1], config.goal_spread[1], n_across) \
        if n_across > 1 else jnp.zeros(1)
    centre_dist = jnp.minimum(dist, reach)
    a = jnp.clip(centre_dist + along, 0.0, reach + config.goal_spread[0])
    # Nothing beyond the final goal: the along offsets only pull back there.
    a = jnp.where(dist <= reach, jnp.minimum(a, dist), a)
    pts = (position + a[:, None, None] * direction + across[None, :, None] * normal)
    pts = pts.reshape(-1, 2)
    subgoal = position + centre_dist * direction
    costs = jnp.sqrt(jnp.sum((pts - subgoal) ** 2, -1) + 1e-12)
    return pts, costs


def _agent_frame(points: jax.Array, origin: jax.Array, heading: jax.Array) -> jax.Array:
    c, s = jnp.cos(heading), jnp.sin(heading)
    d = points - origin
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def predict(config: PlannerConfig, state: PlannerState, observation: Observation, *,
            margin=None) -> Prediction:
    """Stage 1: sanitise the observation (non-finite pedestrians dropped, non-finite velocities
    zeroed), predict the pedestrians over the horizon (PlannerConfig.prediction) and append this
    step to the histories. Shapes as in Prediction; margin: the pedestrian margin (m; an array
    in place of config.pedestrian_margin, planning_radii)."""
    mcfg = config.mpc
    n = mcfg.horizon_steps
    obs = observation
    robot_ok = (_finite(obs.robot_pose) & _finite(obs.robot_velocity) & _finite(obs.goal))
    pose = jnp.where(robot_ok, obs.robot_pose, 0.0)
    velocity = jnp.where(robot_ok, obs.robot_velocity, 0.0)
    goal = jnp.where(robot_ok, obs.goal, pose[:2])
    ped_ok = obs.pedestrian_mask & jnp.all(jnp.isfinite(obs.pedestrian_positions), -1)
    ped_pos = jnp.where(ped_ok[:, None], obs.pedestrian_positions, 0.0)

    new_track = obs.pedestrian_new_track
    kalman, _ = prediction.kalman_step(state.kalman, obs.pedestrian_positions, ped_ok,
                                       dt=mcfg.control_period, config=config.kalman,
                                       new_track=new_track)
    # A slot that now holds someone else forgets the previous person's history.
    old_present = (state.pedestrian_present if new_track is None
                   else state.pedestrian_present & ~jnp.asarray(new_track, bool)[:, None])
    if config.prediction == "kalman":
        pred, tracked = prediction.kalman_predict(kalman, n, mcfg.dt)
        ped_mask = tracked & obs.pedestrian_mask
    else:
        vel_ok = ped_ok & jnp.all(jnp.isfinite(obs.pedestrian_velocities), -1)
        ped_vel = jnp.where(vel_ok[:, None], obs.pedestrian_velocities, 0.0)
        pred = prediction.constant_velocity(ped_pos, ped_vel, steps=n, dt=mcfg.dt)
        ped_mask = tracked = ped_ok
    radii, ped_mask = planning_radii(config, kalman, seen=ped_mask, tracked=tracked,
                                     dtype=pred.dtype, margin=margin)
    pred = jnp.where(ped_mask[:, None, None], pred, 0.0)
    return Prediction(
        robot_ok=robot_ok, pose=pose, velocity=velocity,
        measured_speed=jnp.where(jnp.isfinite(obs.robot_velocity[0]), obs.robot_velocity[0], 0.0),
        goal=goal, pedestrians=ped_pos,
        seen=ped_ok, obstacles=pred, mask=ped_mask,
        radii=radii,
        # Histories (for the network), one entry per control period.
        robot_buffer=_roll_in(state.robot_buffer, pose[:2], 0),
        robot_present=_roll_in(state.robot_present, robot_ok, 0),
        pedestrian_buffer=_roll_in(state.pedestrian_buffer, ped_pos, 1),
        pedestrian_present=_roll_in(old_present, ped_ok, 1), kalman=kalman)


def planning_radii(config: PlannerConfig, kalman: prediction.KalmanState, *, seen: jax.Array,
                   tracked: jax.Array, dtype, margin=None) -> tuple[jax.Array, jax.Array]:
    """Radii (P,) m kept around the pedestrians (plus the robot radius) and the planned ones
    (P,) bool. Without inflation (PlannerConfig.inflates): the planning radius around the seen
    ones. With it: the body plus the larger of pedestrian_margin and the filtered position's
    confidence radius u (read inflation_lookahead s ahead), at most inflation_max, around the
    seen ones and around tracks missed this step (a dropout: the filter predicts them on) while
    u now <= inflation_max. margin: the
    pedestrian margin as an array (m; None: config.pedestrian_margin, Tunable.pedestrian_margin)
    in both."""
    if margin is None:
        base = jnp.full(seen.shape, config.planning_radius, dtype)
        margin = config.pedestrian_margin
    else:
        base = jnp.broadcast_to(config.pedestrian_radius + jnp.asarray(margin, dtype),
                                seen.shape)
    if not config.inflates:
        return base, seen
    ahead = config.inflation_lookahead_steps
    spreads = prediction.position_uncertainty(kalman, ahead, config.mpc.dt, config.kalman,
                                              confidence=config.inflation_confidence)
    spread, later = spreads[:, 0].astype(dtype), spreads[:, ahead].astype(dtype)
    planned = tracked & (seen | (spread <= config.inflation_max))
    allowance = jnp.clip(later, margin, jnp.maximum(margin, config.inflation_max))
    return jnp.where(planned, config.pedestrian_radius + allowance, base), planned


def guide(config: PlannerConfig, state: PlannerState, predicted: Prediction, *,
          key: jax.Array, max_velocity=None) -> Guidance:
    """Stage 2: guidance candidates toward the goal grid (guidance.plan with the PRNG key), and
    which of them continue the class followed at the last replan (previous_class).
    max_velocity: the speed limit as a () array (Tunable.v_max; None: the config's); the
    guidance uses it arithmetically only (speed cones, visibility, the goal's reach)."""
    position, start_velocity = predicted.pose[:2], predicted.start_velocity
    goals, goal_costs = goal_grid(position, predicted.goal, config, max_velocity=max_velocity)
    gcfg = (config.guidance if max_velocity is None
            else dataclasses.replace(config.guidance, max_velocity=max_velocity))
    g = guidance.plan(key, start=position, start_velocity=start_velocity, goals=goals,
                      goal_costs=goal_costs, obstacles=predicted.obstacles,
                      obstacle_radii=predicted.radii, config=gcfg,
                      obstacle_mask=predicted.mask)
    g, continues, known = previous_class(config, state, g, predicted=predicted,
                                         guidance_config=gcfg)
    return Guidance(result=g, continues=continues, known=known)


def previous_class(config: PlannerConfig, state: PlannerState, g: guidance.GuidanceResult, *,
                   predicted: Prediction, guidance_config: guidance.GuidanceConfig | None = None
                   ) -> tuple[guidance.GuidanceResult, jax.Array, jax.Array]:
    """Finds the class followed at the last replan among the candidates g (K paths).

    Returns (g, continues (K,) bool, known () bool): known when a class was followed within
    previous_max_age control periods; continues marks the valid candidates in it. With
    class_match="path", when sampling missed that class but the previous path, shifted by the
    elapsed time and re-anchored at the robot, is still collision-free, it is added as a
    candidate (guidance.with_path, per keep_previous_path) so the consistency factor can keep it.
    guidance_config: the guidance's settings (None: config.guidance; guide's with a tuned speed
    limit).
    """
    cfg = config
    gcfg = config.guidance if guidance_config is None else guidance_config
    pred, ped_mask = predicted.obstacles, predicted.mask
    age = state.previous_age + 1
    known = state.previous_valid & (age <= cfg.previous_max_age)
    if cfg.class_match == "h_ref":
        hit = homology.same_class(g.h, state.previous_h[None], ped_mask[None])
        return g, hit & g.valid & known, known
    n = cfg.mpc.horizon_steps
    before = homology.shift_path(state.previous_path, age * cfg.mpc.control_period,
                                 cfg.guidance.dt)
    fade = (1.0 - jnp.arange(n + 1, dtype=before.dtype) / n)[:, None]
    before = before + fade * (predicted.pose[:2] - before[0])
    rel = homology.relative_h(g.paths, before[None], pred[None])  # (K, P)
    hit = jnp.all((rel == 0) | ~ped_mask[None], axis=-1) & g.valid & known
    if cfg.keep_previous_path == "never":
        return g, hit, known
    keep = (known & ~jnp.any(hit)
            & guidance.path_clear(before, pred, predicted.radii, config=gcfg,
                                  obstacle_mask=ped_mask))
    if cfg.keep_previous_path == "dwell":
        keep = keep & (state.dwell < cfg.min_dwell_steps)
    h = homology.h_signature(before, pred) * ped_mask
    g, slot = guidance.with_path(g, before, h, start_velocity=predicted.start_velocity,
                                 config=gcfg, insert=keep)
    hit = jnp.where(keep, jnp.arange(hit.shape[0]) == slot, hit)
    return g, hit, known


def score(config: PlannerConfig, g: guidance.GuidanceResult, predicted: Prediction, *,
          params: Any = None) -> jax.Array:
    """Stage 3: the class costs (K,) of the candidates, lower is better: the heuristic
    (PlannerConfig.heuristic: J_len, J_acc, J_mix or an H rule) for gmpcc, the SHINE network
    (params) on the agent-frame histories for shine (network.INVALID_COST where invalid). The
    consistency factor is applied by ``select``."""
    cfg = config
    if "heuristic" in kinds.STAGES[cfg.kind]:
        if cfg.heuristic in selectors.H_RULES:
            return selectors.rule_costs(cfg.heuristic, lengths=g.length, accelerations=None,
                                        h=g.h, present=predicted.mask)
        return costs_lib.heuristic(cfg.heuristic, g.length, g.acceleration)
    out = network.cost(params, features(cfg, g, predicted), cfg.network)
    return jnp.where(g.valid, out, network.INVALID_COST)


def features(config: PlannerConfig, g: guidance.GuidanceResult, predicted: Prediction
             ) -> network.Features:
    """The SHINE network's input for the candidates g: the robot's and the neighbours'
    histories (history_steps every history_stride control periods) in the robot's frame,
    neighbours within neighbour_range m, the candidates' H_ref and validity."""
    cfg = config
    pose = predicted.pose
    idx = jnp.arange(cfg.history_steps) * cfg.history_stride
    r_hist = _agent_frame(predicted.robot_buffer[idx], pose[:2], pose[2])
    p_hist = _agent_frame(predicted.pedestrian_buffer[:, idx], pose[:2], pose[2])
    near = jnp.sqrt(jnp.sum(p_hist[:, -1] ** 2, -1)) < cfg.neighbour_range
    p_present = predicted.pedestrian_present[:, idx] & (near & predicted.mask)[:, None]
    return network.featurize(r_hist, predicted.robot_present[idx], neighbour_positions=p_hist,
                             neighbour_present=p_present, h=g.h, candidate_mask=g.valid,
                             dt=cfg.history_stride * cfg.mpc.control_period)


def select(config: PlannerConfig, state: PlannerState, guided: Guidance, *,
           class_costs: jax.Array, consistency: jax.Array | None = None) -> Selection:
    """Stage 4: the class to follow: the least class cost (K,), the previous class's cost divided
    by the consistency factor (costs.select_favouring; consistency: an array in place of
    config.consistency); within min_dwell_steps of a class change only candidates that continue
    the class are eligible when any does (the dwell)."""
    continues = guided.continues
    hold = jnp.any(continues) & (state.dwell < config.min_dwell_steps)
    index, has_class = costs_lib.select_favouring(
        class_costs, jnp.where(hold, continues, guided.result.valid), continues,
        consistency=config.consistency if consistency is None else consistency)
    return Selection(index=index, has_class=has_class,
                     same=has_class & continues[index] & state.controls_valid)


def impose(state: PlannerState, guided: Guidance, chosen: Selection, *,
           class_costs: jax.Array, override: ClassOverride) -> Selection:
    """Selection with override applied (ClassOverride): candidate override.index where that is
    valid, else with override.hold the least-cost (class_costs (K,)) candidate continuing the
    previous class where any does, else `chosen`."""
    valid, continues = guided.result.valid, guided.continues
    k = valid.shape[0]
    forced = jnp.clip(override.index, 0, k - 1)
    use_forced = (override.index >= 0) & valid[forced]
    held = jnp.argmin(jnp.where(continues, class_costs, jnp.inf)).astype(chosen.index.dtype)
    use_held = ~use_forced & override.hold & jnp.any(continues)
    index = jnp.where(use_forced, forced.astype(chosen.index.dtype),
                      jnp.where(use_held, held, chosen.index))
    has_class = use_forced | use_held | chosen.has_class
    return Selection(index=index, has_class=has_class,
                     same=has_class & continues[index] & state.controls_valid)


def mpc_problem(config: PlannerConfig, predicted: Prediction, *,
                weights: mpc.CostWeights | None = None, v_max=None) -> mpc.Problem:
    """The step's MPC problem (straight reference to the goal, the predicted pedestrians as
    obstacles; mpc.make_problem) before a guidance path replaces the reference; weights: the
    cost weights as arrays (None: config.mpc's); v_max: the speed limit as a () array
    (Problem.v_max; None: config.mpc.v_max)."""
    return mpc.make_problem(predicted.mpc_state, predicted.goal, predicted.obstacles,
                            config=config.mpc, radii=predicted.radii, mask=predicted.mask,
                            weights=weights, v_max=v_max)


def solve(config: PlannerConfig, state: PlannerState, predicted: Prediction, *,
          guided: Guidance | None = None, selection: Selection | None = None,
          class_costs: jax.Array | None = None,
          weights: mpc.CostWeights | None = None, v_max=None) -> Solution:
    """Stage 5: the MPC on the selected class's path (the straight line without guidance, as
    lmpcc; with mpc_all_classes on every class), the unguided backup where configured, and the
    command: the brake for a bad robot state or a non-finite solution. guided, selection and
    class_costs: the outputs of guide, select and score (None: no guidance); weights: the MPC's
    cost weights as arrays (None: config.mpc's); v_max: the speed limit (mpc_problem)."""
    cfg = config
    mcfg = cfg.mpc
    mpc_state = predicted.mpc_state
    problem = mpc_problem(cfg, predicted, weights=weights, v_max=v_max)
    warm = jnp.where(state.controls_valid, mpc.shift(state.controls, mcfg), 0.0)
    if guided is None:
        reference = problem.reference
        init = jnp.where(state.controls_valid, warm,
                         mpc.warm_start_from_path(mpc_state, reference, mcfg, v_max=v_max))
        sol = mpc.solve(problem, mcfg, init)
        index = jnp.full((), -1, jnp.int32)
    else:
        g, index, has_class, same = (guided.result, selection.index, selection.has_class,
                                     selection.same)
        parallel_backup = cfg.unguided_backup and cfg.backup_schedule == "parallel"
        reference = jnp.where(has_class, g.paths[index], problem.reference)
        init = jnp.where(same, warm, mpc.warm_start_from_path(mpc_state, reference, mcfg,
                                                              v_max=v_max))
        if cfg.mpc_all_classes:
            sol, index = backup.solve_all(mcfg, problem, g, class_costs, index, has_class, warm,
                                          same)
            reference = jnp.where(has_class, g.paths[index], problem.reference)
            parallel_backup = False
        elif parallel_backup:
            sol = backup.solve_beside_backup(mcfg, problem, reference, init, mpc_state, warm,
                                       state.controls_valid)
        else:
            sol = mpc.solve(problem.replace(reference=reference), mcfg, init)
        if cfg.unguided_backup and not parallel_backup:
            sol = backup.with_backup(mcfg, sol, problem, mpc_state, warm, state.controls_valid)

    # Bad robot state: brake from the measured speed when that is finite, else stop.
    robot_ok = predicted.robot_ok
    brake = mpc.brake_command(mpc_state.at[3].set(jnp.where(robot_ok, predicted.velocity[0],
                                                            predicted.measured_speed)), mcfg)
    command = jnp.where(robot_ok, sol.command, brake)
    command = jnp.where(jnp.all(jnp.isfinite(command)), command, brake)
    return Solution(mpc=sol, index=index, reference=reference, command=command,
                    fallback=sol.fallback | ~robot_ok)


def initial_state(config: PlannerConfig, observation: Observation, *,
                  key: jax.Array | None = None) -> PlannerState:
    """Initial state for a robot that has just started observing: empty histories, no previous
    class, no warm start; key: the guidance's PRNG key (None: PRNGKey(0))."""
    cfg = config
    p = check_observation(observation)
    n, ln = cfg.mpc.horizon_steps, cfg.buffer_length
    dtype = observation.robot_pose.dtype
    key = jax.random.PRNGKey(0) if key is None else key
    return PlannerState(
        key=key, steps=jnp.zeros((), jnp.int32), controls=jnp.zeros((n, 2), dtype),
        controls_valid=jnp.zeros((), bool), previous_h=jnp.zeros((p,), dtype),
        previous_path=jnp.zeros((n + 1, 2), dtype), previous_age=jnp.zeros((), jnp.int32),
        previous_valid=jnp.zeros((), bool),
        dwell=jnp.full((), cfg.min_dwell_steps, jnp.int32),
        robot_buffer=jnp.zeros((ln, 2), dtype),
        robot_present=jnp.zeros((ln,), bool), pedestrian_buffer=jnp.zeros((p, ln, 2), dtype),
        pedestrian_present=jnp.zeros((p, ln), bool),
        kalman=prediction.KalmanState.empty(p))
