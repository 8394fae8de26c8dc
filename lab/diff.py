"""The differentiable closed loop: an episode objective as a smooth function of parameters.

    names = resolve_names("mpc.weights,consistency", planner_config, env_config)
    theta = initial_theta(names, planner_config, env_config)          # {name: () log value}
    f = make_objective(planner_config=..., params=..., env_config=..., diff=DiffConfig())
    J, terms = f(theta, scenarios, keys)                               # scenarios batched (E,)
    grads = jax.grad(lambda th: f(th, scenarios, keys)[0])(theta)

Each episode runs ``DiffConfig.steps`` control periods (a fixed-length lax.scan with done masks:
after a collision or the goal, everything is frozen as in ``shine_sim.env``) on the kinematic
plant (``KinematicPlant``: the planar MJX plant's lagged midpoint unicycle in pure JAX, equal
to it to float precision; differentiating MJX itself is not needed), the Social Force crowd and
the planner (``shine_jax.planner.Planner`` with a ``Tunable`` built from theta). Gradients flow
through the dynamics, the crowd, prediction and the MPC (implicit differentiation at each
solution, ``shine_jax.mpc.implicit``); guidance, the network's scores and the class choice are
discrete and pass none (stop_gradient). With ``window`` > 0 the carry is cut from the gradient
every ``window`` steps (truncated backpropagation: long horizons through a chaotic crowd
explode; each window's terms still depend on theta).

Per episode (``EpisodeTerms``; rows 1..steps that were active):
- margin: soft minimum over rows and present pedestrians of the clearance |p - q| - (robot +
  pedestrian radius), -tau log sum exp(-d / tau) (m; a lower bound of the minimum, within
  tau log(count) of it); min_clearance: the hard minimum (not smooth, reported);
- progress: displacement along the start-goal direction / (steps x dt) (m/s);
- jerk: root mean square of the robot's jerk, from its speed (m/s^3); omega: mean of
  sqrt(omega^2 + eps^2) (rad/s);
- time_to_goal: the distance to cover at the start / max(progress, 0.05 m/s) (s, extrapolated).
- collision_soft: a smooth collision indicator, sigmoid(-margin / s) in (0, 1): about 1 once
  the robot is inside a pedestrian by more than s, about 0 when it keeps clear by more than s;
- time_soft: a smooth time to goal, dt x the sum over rows 0..steps-1 of a soft "not yet
  arrived" indicator, sigmoid(remaining / goal_temperature) (remaining: m to the success line
  or the goal circle), 0 from the row the episode reached the goal (s; an episode that does not
  arrive counts every row: censored at steps x dt).
objective ("surrogate", the default):
    w_margin s softplus((safe_clearance - margin) / s) + w_jerk jerk + w_omega omega
    - w_progress progress, with s = temperature;
objective ("pareto", the success-time trade-off over whole episodes):
    collision_soft + time_weight x time_soft,
    time_weight = lambda per second (default 0.05: one collision costs as much as 20 s);
the batch objective is its mean. diff.steps = 0 runs whole episodes (env.timeout_steps).

Parameters (``PARAMETERS``) are optimised in log space: theta[name] = log(value), so they stay
positive. "mpc.weights" expands to every positive MPC cost weight of the config;
"pedestrian_margin" is the planning radius's allowance (planner.pedestrian_margin: the radius
kept around every pedestrian is pedestrian_radius + it, in the guidance and in the MPC's
collision constraints) and "v_max" the speed limit (planner.v_max: the MPC's v <= v_max
constraints and command clip, the guidance's speed cones); both reach the planner as
``Tunable`` arrays that replace every use of their config field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import mpc
from shine_jax.errors import check_choice
from shine_jax.numerics import cast_floats, smooth_norm
from shine_jax.planner import Planner, PlannerConfig, Tunable
from shine_sim import env as env_lib

#: MPC cost weights that can be tuned (CostWeights fields), by their parameter name.
MPC_WEIGHTS = ("w_a", "w_omega", "w_goal", "goal_delta", "w_contour", "w_lag", "w_velocity",
               "reference_velocity")
#: Social Force crowd parameters (SocialForceConfig fields) that can be differentiated.
CROWD_PARAMETERS = ("strength", "range", "tau")
#: Planner fields that decide outcomes (PlannerConfig fields, through Tunable arrays): the
#: planning radius's allowance around pedestrians (m) and the speed limit (m/s).
PLANNER_PARAMETERS = ("pedestrian_margin", "v_max")
PARAMETERS = tuple(f"mpc.{n}" for n in MPC_WEIGHTS) + ("consistency",) + PLANNER_PARAMETERS \
    + tuple(f"crowd.{n}" for n in CROWD_PARAMETERS)
#: DiffConfig.objective values (module docstring).
OBJECTIVES = ("surrogate", "pareto")
GROUPS = {"mpc.weights": "every positive MPC cost weight (w_a, w_omega, w_goal, w_contour, "
                         "w_lag, w_velocity)"}
_SMOOTH_ABS_EPS = 1e-2  # rad/s in sqrt(omega^2 + eps^2)
_FAR = 10.0  # m: the clearance counted when no pedestrian is present


@dataclasses.dataclass(frozen=True)
class DiffConfig:
    """The differentiable episode: length, truncation, and the objective's terms (SI units)."""

    steps: int = 200  # control periods per episode (10 s at 20 Hz); 0: env.timeout_steps
    window: int = 50  # truncated backpropagation every `window` steps (0: through everything)
    #: "surrogate" (margin penalty, jerk, omega, progress) or "pareto" (collision_soft +
    #: time_weight x time_soft over the episode); module docstring.
    objective: str = "surrogate"
    time_weight: float = 0.05  # lambda, per s of time to goal: 1 collision = 1 / lambda s
    goal_temperature: float = 0.25  # m, the soft "not yet arrived" indicator's scale
    remat: bool = False  # jax.checkpoint each step (reverse mode: memory of one step per row)
    temperature: float = 0.05  # m, soft minimum of the clearances and the margin penalty
    safe_clearance: float = 0.2  # m: the margin penalty grows below it
    w_margin: float = 10.0
    w_progress: float = 1.0
    w_jerk: float = 0.02
    w_omega: float = 0.2
    float64: bool = False  # check mode: the episode in double precision

    def __post_init__(self):
        check_choice(self.objective, OBJECTIVES, name="diff.objective")
        if self.steps < 0:
            raise ValueError(f"diff.steps must be >= 0 (0: the env's episode), got {self.steps}")
        if self.time_weight < 0 or self.goal_temperature <= 0:
            raise ValueError("diff.time_weight must be >= 0 and diff.goal_temperature > 0")
        if self.window < 0:
            raise ValueError(f"diff.window must be >= 0, got {self.window}")
        if self.temperature <= 0:
            raise ValueError(f"diff.temperature must be > 0, got {self.temperature}")


@struct.dataclass
class EpisodeTerms:
    """Per-episode terms of the objective (see the module docstring); () each, or (E,)."""

    objective: jax.Array
    margin: jax.Array
    min_clearance: jax.Array
    progress: jax.Array
    jerk: jax.Array
    omega: jax.Array
    time_to_goal: jax.Array
    collided: jax.Array
    reached: jax.Array
    collision_soft: jax.Array
    time_soft: jax.Array


def episode_steps(diff: DiffConfig, env_config: env_lib.EnvConfig) -> DiffConfig:
    """diff with steps resolved: 0 becomes env_config.timeout_steps (whole episodes)."""
    return diff if diff.steps else dataclasses.replace(diff, steps=env_config.timeout_steps)


def resolve_names(spec: str | list[str] | tuple[str, ...], planner_config: PlannerConfig
                  ) -> tuple[str, ...]:
    """Parameter names from a comma-separated spec (groups expanded, order kept, no repeats).
    Unknown names, and weights that are 0 (no log), raise a one-line ValueError."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    names: list[str] = []
    for item in (i.strip() for i in items):
        if not item:
            continue
        if item == "mpc.weights":
            expanded = [f"mpc.{n}" for n in MPC_WEIGHTS[:-1] if n != "goal_delta"
                        and getattr(planner_config.mpc, n) > 0]
        elif item in PARAMETERS:
            expanded = [item]
        elif item in ("planner.pedestrian_margin", "planner.v_max"):  # the config key
            expanded = [item[8:]]
        else:
            raise ValueError(f"unknown parameter {item!r}; choose from "
                             f"{', '.join(PARAMETERS + tuple(GROUPS))}")
        names += [n for n in expanded if n not in names]
    if not names:
        raise ValueError("no parameters given")
    for n in names:
        if n.startswith("mpc.") and getattr(planner_config.mpc, n[4:]) <= 0:
            raise ValueError(f"{n} is {getattr(planner_config.mpc, n[4:])}: parameters are "
                             f"tuned in log space; set it > 0 first (--set planner.{n}=...)")
    return tuple(names)


def config_value(name: str, planner_config: PlannerConfig, env_config: env_lib.EnvConfig
                 ) -> float:
    """The configured (natural, not log) value of a parameter."""
    if name.startswith("mpc."):
        return float(getattr(planner_config.mpc, name[4:]))
    if name == "consistency" or name in PLANNER_PARAMETERS:
        return float(getattr(planner_config, name))
    if name.startswith("crowd."):
        return float(getattr(env_config.social_force, name[6:]))
    raise ValueError(f"unknown parameter {name!r}")


def initial_theta(names, planner_config: PlannerConfig, env_config: env_lib.EnvConfig
                  ) -> dict[str, jax.Array]:
    """{name: log(configured value)} as float32 () arrays."""
    return {n: jnp.log(jnp.asarray(config_value(n, planner_config, env_config), jnp.float32))
            for n in names}


def upper_bounds(names, env_config: env_lib.EnvConfig) -> dict[str, float]:
    """Natural upper bounds of the parameters that have one: the speed limit v_max (m/s) at
    most the plant's top speed (env_config.plant_config.v_max: the plant clips faster
    commands, so a higher limit would plan motion the robot cannot make)."""
    return {"v_max": float(env_config.plant_config.v_max)} if "v_max" in names else {}


def project(theta: dict[str, jax.Array], bounds: dict[str, float]) -> dict[str, jax.Array]:
    """theta (log values) with each bounded parameter at most log(bound) (upper_bounds)."""
    return {n: jnp.minimum(v, jnp.log(jnp.asarray(bounds[n], jnp.result_type(v))))
            if n in bounds else v for n, v in theta.items()}


def natural(theta: dict[str, jax.Array]) -> dict[str, float]:
    """{name: exp(theta)} as Python floats."""
    return {n: float(jnp.exp(v)) for n, v in theta.items()}


def config_overrides(theta: dict[str, jax.Array], planner_config: PlannerConfig | None = None
                     ) -> dict[str, float]:
    """The config-tree keys and values of theta (for ``--set`` / ``--config``): planner.mpc.*,
    planner.consistency, planner.pedestrian_margin, planner.v_max, env.social_force.*: the
    fields the planner reads. A pedestrian margin above planner_config's inflation_max also
    raises planner.inflation_max to it (PlannerConfig requires inflation_max >= the margin;
    the step under the Tunable margin uses max(margin, inflation_max) as the bound, the same)."""
    out = {}
    for n, v in natural(theta).items():
        if n.startswith("mpc."):
            out[f"planner.{n}"] = v
        elif n == "consistency" or n in PLANNER_PARAMETERS:
            out[f"planner.{n}"] = v
        else:
            out[f"env.social_force.{n[6:]}"] = v
    margin = out.get("planner.pedestrian_margin")
    if (margin is not None and planner_config is not None
            and margin > planner_config.inflation_max):
        out["planner.inflation_max"] = margin
    return out


def apply_theta(theta: dict[str, jax.Array], planner_config: PlannerConfig,
                env_config: env_lib.EnvConfig, dtype=jnp.float32):
    """(Tunable, EnvConfig): theta (log values, possibly tracers) in place of the config's."""
    weights = mpc.CostWeights.from_config(planner_config.mpc, dtype)
    changes = {n[4:]: jnp.exp(v).astype(dtype) for n, v in theta.items() if n.startswith("mpc.")}
    weights = weights.replace(**changes) if changes else weights
    consistency = (jnp.exp(theta["consistency"]).astype(dtype) if "consistency" in theta
                   else None)
    crowd = {n[6:]: jnp.exp(v).astype(dtype) for n, v in theta.items() if n.startswith("crowd.")}
    if crowd:
        env_config = dataclasses.replace(
            env_config, social_force=dataclasses.replace(env_config.social_force, **crowd))
    planner = {n: jnp.exp(theta[n]).astype(dtype) for n in PLANNER_PARAMETERS if n in theta}
    return Tunable(mpc_weights=weights, consistency=consistency, **planner), env_config


def _cut(flag, tree):
    """tree with no gradient flowing through it where flag (truncation)."""
    return jax.tree.map(lambda x: jnp.where(flag, jax.lax.stop_gradient(x), x), tree)


def _violation(info, dtype) -> jax.Array:
    """() the step's MPC max_violation (StepInfo), 0 where the planner reports none."""
    v = getattr(info, "max_violation", None)
    return jnp.zeros((), dtype) if v is None else jax.lax.stop_gradient(
        jnp.asarray(v, dtype))


def episode_rows(planner, scenario, env_config: env_lib.EnvConfig, key, diff: DiffConfig, *,
                 events: bool = False):
    """Rows 0..steps of one episode: (pose (S+1, 3), velocity (S+1, 2), pedestrian positions
    (S+1, P, 2), active (S+1,) bool, collided (), reached ()); with events, a seventh element:
    the discrete events of each step {"class_index" (S,) int32, "fallback" (S,) bool,
    "active_set" (S, N * C) bool, "max_violation" (S,) (StepInfo's; 0 for a planner without
    an MPC; no derivative), "running" (S,) bool}."""
    diff = episode_steps(diff, env_config)
    plant0, crowd0, pstate0, coll0, goal0 = env_lib.episode_start(planner, scenario, env_config,
                                                                  key)

    def body(carry, t):
        if diff.window:
            carry = _cut((t > 0) & (t % diff.window == 0), carry)
        plant_s, crowd, pstate, ended, collided, reached = carry
        running = ~ended
        plant_n, crowd_n, pstate_n, _, info, coll, success = env_lib.advance(
            planner, scenario, env_config, plant_s=plant_s, crowd=crowd, pstate=pstate,
            running=running, t=t)
        new_end = running & (coll | success)
        carry = (plant_n, crowd_n, pstate_n, ended | new_end, collided | (new_end & coll),
                 reached | (new_end & success & ~coll))
        row = (plant_n.pose, plant_n.velocity, crowd_n.positions, running)
        if events:
            row += ({"class_index": jnp.asarray(info.class_index, jnp.int32),
                     "fallback": jnp.asarray(info.fallback, bool),
                     "active_set": jax.lax.stop_gradient(info.active_set),
                     "max_violation": _violation(info, plant_n.pose.dtype),
                     "running": running},)
        return carry, row

    if diff.remat:
        body = jax.checkpoint(body)
    ended0 = coll0 | goal0
    init = (plant0, crowd0, pstate0, ended0, coll0, goal0 & ~coll0)
    (_, _, _, _, collided, reached), rows = jax.lax.scan(
        body, init, jnp.arange(diff.steps, dtype=jnp.int32))
    first = lambda x0, xs: jnp.concatenate([x0[None], xs], 0)
    pose, vel, peds, active = rows[:4]
    out = (first(plant0.pose, pose), first(plant0.velocity, vel), first(crowd0.positions, peds),
           first(~ended0, active), collided, reached)
    return out + (rows[4],) if events else out


def episode_terms(rows, scenario, env_config: env_lib.EnvConfig, diff: DiffConfig
                  ) -> EpisodeTerms:
    """The smooth per-episode terms (EpisodeTerms) of episode_rows' output."""
    pose, vel, peds, active, collided, reached = rows
    diff = episode_steps(diff, env_config)
    dt = env_config.control_dt
    dtype = pose.dtype
    # Rows 1..S that were simulated (row t + 1 exists when row t was running).
    moved = active[:-1]
    gap = smooth_norm(pose[1:, None, :2] - peds[1:], 1e-12) - env_config.collision_distance
    counted = moved[:, None] & scenario.crowd.mask[None, :]
    tau = diff.temperature
    logits = jnp.where(counted, -gap / tau, -jnp.inf).reshape(-1)
    logits = jnp.concatenate([logits, jnp.full((1,), -_FAR / tau, dtype)])
    margin = -tau * jax.nn.logsumexp(logits)
    min_clearance = jnp.min(jnp.where(counted, gap, _FAR))
    start, goal = scenario.robot_start[:2], scenario.goal
    direction = jnp.where(scenario.use_success_x, jnp.array([1.0, 0.0], dtype),
                          (goal - start) / smooth_norm(goal - start, 1e-12))
    progress = jnp.dot(pose[-1, :2] - start, direction) / (diff.steps * dt)
    to_cover = jnp.where(scenario.use_success_x, scenario.success_x - start[0],
                         smooth_norm(goal - start, 1e-12))
    time_to_goal = to_cover / jnp.maximum(progress, 0.05)
    v = vel[:, 0]
    acc = (v[1:] - v[:-1]) / dt
    jerk_rows = (acc[1:] - acc[:-1]) / dt
    jm = moved[1:].astype(dtype)
    jerk = jnp.sqrt(jnp.sum(jm * jerk_rows**2) / jnp.maximum(jnp.sum(jm), 1.0) + 1e-12)
    om = moved.astype(dtype)
    omega = jnp.sum(om * jnp.sqrt(vel[1:, 1] ** 2 + _SMOOTH_ABS_EPS**2)) / jnp.maximum(
        jnp.sum(om), 1.0)
    collision_soft = jax.nn.sigmoid(-margin / tau)
    time_soft = soft_time_to_goal(pose, active, reached, scenario, dt, diff.goal_temperature)
    if diff.objective == "pareto":
        objective = collision_soft + diff.time_weight * time_soft
    else:
        penalty = tau * jax.nn.softplus((diff.safe_clearance - margin) / tau)
        objective = (diff.w_margin * penalty + diff.w_jerk * jerk + diff.w_omega * omega
                     - diff.w_progress * progress)
    return EpisodeTerms(objective=objective, margin=margin, min_clearance=min_clearance,
                        progress=progress, jerk=jerk, omega=omega, time_to_goal=time_to_goal,
                        collided=collided, reached=reached, collision_soft=collision_soft,
                        time_soft=time_soft)


def soft_time_to_goal(pose, active, reached, scenario, dt: float, temperature: float):
    """The smooth time to goal (s) of rows pose (S+1, 3), active (S+1,) (episode_rows'),
    reached (): dt x sum over rows r = 0..S-1 of sigmoid(remaining_r / temperature), remaining
    the distance (m) to the success line (x beyond success_x) or to the goal circle (radius
    goal_radius), and 0 from the row at which the episode reached the goal (it ended there:
    active[r + 1] false). Never arriving counts every row (S dt)."""
    remaining = jnp.where(scenario.use_success_x, scenario.success_x - pose[:-1, 0],
                          smooth_norm(pose[:-1, :2] - scenario.goal, 1e-12)
                          - scenario.goal_radius)
    arrived = reached & ~active[1:]
    not_arrived = jnp.where(arrived, 0.0, jax.nn.sigmoid(remaining / temperature))
    return dt * jnp.sum(not_arrived)


def make_events(*, planner_config: PlannerConfig, params: Any, env_config: env_lib.EnvConfig,
                diff: DiffConfig = DiffConfig()) -> Callable[..., dict]:
    """g(theta, scenarios, keys) -> the discrete events of each step of each episode of
    make_objective's episodes (episode_rows' events, leading axis E): what a pathwise
    derivative does not see. Pure and traceable (jit it)."""
    diff = episode_steps(diff, env_config)
    env_config = dataclasses.replace(env_config, plant="kinematic", early_exit=False)
    dtype = jnp.float64 if diff.float64 else jnp.float32

    def one(theta, scenario, key):
        tunable, cfg = apply_theta(theta, planner_config, env_config, dtype)
        planner = Planner(planner_config, params, tunable=tunable)
        return episode_rows(planner, scenario, cfg, key, diff, events=True)[6]

    def g(theta, scenarios, keys):
        theta, scenarios = cast_floats(theta, dtype), cast_floats(scenarios, dtype)
        return jax.vmap(one, in_axes=(None, 0, 0))(theta, scenarios, keys)

    return g


def make_objective(*, planner_config: PlannerConfig, params: Any,
                   env_config: env_lib.EnvConfig, diff: DiffConfig = DiffConfig()
                   ) -> Callable[..., tuple[jax.Array, EpisodeTerms]]:
    """f(theta, scenarios, keys, crowd=None) -> (mean objective (), EpisodeTerms (E,)).

    scenarios: a batched Scenario (E,), keys (E, 2) the planners' PRNG keys; crowd: optional
    initial crowd states (E,) replacing the scenarios' (the attack's variables). Pure and
    traceable (jit it; differentiate w.r.t. theta or crowd). The plant is the kinematic one;
    diff.steps = 0: whole episodes of env_config.timeout_steps."""
    diff = episode_steps(diff, env_config)
    env_config = dataclasses.replace(env_config, plant="kinematic", early_exit=False)
    if diff.float64 and not jax.config.jax_enable_x64:
        raise ValueError("diff.float64 needs double precision: "
                         "jax.config.update('jax_enable_x64', True) first")
    dtype = jnp.float64 if diff.float64 else jnp.float32

    def one(theta, scenario, key):
        tunable, cfg = apply_theta(theta, planner_config, env_config, dtype)
        planner = Planner(planner_config, params, tunable=tunable)
        rows = episode_rows(planner, scenario, cfg, key, diff)
        return episode_terms(rows, scenario, cfg, diff)

    def f(theta, scenarios, keys, crowd=None):
        if crowd is not None:
            scenarios = scenarios.replace(crowd=crowd)
        theta, scenarios = cast_floats(theta, dtype), cast_floats(scenarios, dtype)
        terms = jax.vmap(one, in_axes=(None, 0, 0))(theta, scenarios, keys)
        return jnp.mean(terms.objective), terms

    return f
