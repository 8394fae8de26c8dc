"""The closed loop: planner -> plant -> crowd, one `lax.scan` per episode.

    traj = run_episode(planner, scenario, EnvConfig())            # one episode (traceable)
    trajs = run_batch(planner, make_scenarios("corridor", seed=0, n_episodes=50, n_peds=12))

Each control step t (dt = 0.05 s): the robot observes its pose, [v, omega] and the pedestrians'
positions and velocities (perfect tracks), the planner returns a command, the plant advances one
period under it and the crowd one Euler step (pedestrian goals after `apply_goal_switches` at
t dt; the robot is perceived as one more pedestrian with its world velocity when
`pedestrians_react_to_robot`). Then the new state (row t + 1) is checked: a collision when the
centre distance to a present pedestrian is below robot_radius + pedestrian_radius (0.525 m),
success per the scenario (x > success_x or |p - goal| < goal_radius). The first such row ends the
episode: end_step is that row (T if none; a collision wins over a simultaneous success). Rows
0..end_step are active; afterwards everything is frozen (robot, crowd and planner state keep
their last values, recorded velocities and commands are zero, planner diagnostics are zero), so
the scan has a fixed length T = timeout_steps. Exactly one of reached_goal, collided, timed_out
holds.

The crowd model (`crowd_model`, `step_crowd`) is the Social Force crowd (`EnvConfig.social_force`
with the scenario's walls), ORCA humans (`EnvConfig.orca`) or, for a scenario that carries a
recording (`Scenario.recorded`), the recording replayed as it is (non-reactive); a scenario's
`max_steps` ends its episode early (a timeout), e.g. a replay at twice the human's time. What
the planner sees is exact, or the tracker's slots (`EnvConfig.perception`, `seen_by`). The
planner is any
`shine_jax.planner.PlannerLike`: `init(observation)` and `step(state, observation) -> (command,
state, StepInfo)`; `run_batch` treats it as static by identity (one compile per planner object,
config and shape). Plants are
built once per (variant, PlantConfig) and reused (`make_plant`), so MJX models compile once.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import owned
from shine_jax.errors import check_choice
from shine_jax.planner import Observation, PlannerConfig, PlannerLike
from shine_sim import orca, registry
from shine_sim import recorded as recorded_lib
from shine_sim import scenarios as scenarios_lib
from shine_sim import social_force as sf
from shine_sim.orca import ORCAConfig
from shine_sim.perception import Perceived, PerceptionConfig
from shine_sim.plant import KinematicPlant, MJXPlant, PlantConfig
from shine_sim.scenarios import Scenario, apply_goal_switches, episode_keys, pad

PLANTS = ("planar", "kinematic", "wheels")
PERCEPTIONS = ("exact", "tracked")  # EnvConfig.perception
CROWDS = ("auto", "social_force", "orca")  # EnvConfig.crowd


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Closed-loop settings (SI units); defaults: docs/reference.md, 'Corridor benchmark'."""

    control_dt: float = 0.05  # s (20 Hz)
    robot_radius: float = 0.325  # m
    pedestrian_radius: float = 0.2  # m (collision: centre distance < 0.525 m)
    plant: str = "planar"  # "planar" | "kinematic" | "wheels"
    plant_config: PlantConfig = PlantConfig()
    social_force: sf.SocialForceConfig = sf.SocialForceConfig()  # walls come from the scenario
    timeout_steps: int = 600  # T (30 s)
    pedestrians_react_to_robot: bool = True
    #: The crowd model: "auto" (the scenario's own: the Social Force pedestrians, ORCA humans
    #: for CrowdNav's circle crossing, the recording for replays), "social_force" (`social_force`
    #: with the scenario's walls) or "orca" (`orca`, CrowdNav's human policy; the robot is
    #: invisible to them unless orca.robot_visible).
    crowd: str = "auto"
    orca: ORCAConfig = ORCAConfig()
    #: What the planner sees of the crowd: "exact" (every pedestrian's true position and
    #: velocity, slot i = pedestrian i) or "tracked" (shine_sim.perception: the tracker's noisy
    #: slots with dropouts, range, field of view and new-track flags; `tracker` sets it).
    perception: str = "exact"
    tracker: PerceptionConfig = PerceptionConfig()
    #: Stop simulating once every episode of the batch has ended (a while_loop instead of the
    #: scan; same results, not reverse-differentiable). `shine bench` turns it on.
    early_exit: bool = False

    #: The control period is the plant's and the crowd's step (shine_jax.owned).
    OWNED = {"control_dt": ("plant_config.control_dt", "social_force.dt", "orca.dt"),
             "robot_radius": ("orca.robot_radius",)}

    def __post_init__(self):
        owned.fill(self, self.OWNED)
        if self.plant not in PLANTS:
            raise ValueError(f"unknown plant {self.plant!r}; use one of {PLANTS}")
        check_choice(self.perception, PERCEPTIONS, name="perception")
        check_choice(self.crowd, CROWDS, name="crowd")
        if self.timeout_steps < 1:
            raise ValueError("timeout_steps must be positive")

    @property
    def collision_distance(self) -> float:
        return self.robot_radius + self.pedestrian_radius


#: The closed loop's shared facts, key -> the key it follows, in the command-line tree's names
#: (planner: PlannerConfig, env: EnvConfig, social_force_robot / drl: the baselines' configs):
#: the planner plans for the simulated bodies, runs at the loop's control period and filters
#: with the tracker's position noise; the baselines report plans over the planner's horizon.
#: `couple` applies them in Python; shine_cli.config fills the same keys in the tree (they
#: cannot be set there).
COUPLED = {
    "planner.robot_radius": "env.robot_radius",
    "planner.pedestrian_radius": "env.pedestrian_radius",
    "planner.control_period": "env.control_dt",
    "planner.kalman.measurement_std": "env.tracker.position_std",
    "social_force_robot.horizon_steps": "planner.horizon_steps",
    "social_force_robot.plan_dt": "planner.dt",
    "social_force_robot.social_force.dt": "env.control_dt",
    "drl.horizon_steps": "planner.horizon_steps",
    "drl.plan_dt": "planner.dt",
}


def couple(env: EnvConfig, planner: PlannerConfig) -> PlannerConfig:
    """The planner config for this closed loop: `planner` with the COUPLED facts of `env`
    (robot_radius and pedestrian_radius = the simulated bodies, control_period = the loop's,
    the Kalman filter's measurement noise = the tracker's)."""
    return dataclasses.replace(planner, robot_radius=env.robot_radius,
                               pedestrian_radius=env.pedestrian_radius,
                               control_period=env.control_dt,
                               kalman=dataclasses.replace(
                                   planner.kalman, measurement_std=env.tracker.position_std))


@struct.dataclass
class Trajectory:
    """One episode at 20 Hz (batched: a leading E axis on every field). T = timeout_steps.

    robot_pose (T+1, 3); robot_velocity (T+1, 2) [v, omega]; command (T, 2);
    pedestrian_positions, pedestrian_velocities (T+1, P, 2); pedestrian_mask (P,); goal (2,);
    active (T+1,) bool, rows 0..end_step; reached_goal, collided, timed_out () bool;
    end_step () int32; selected_h (T, P) info.h; has_class, class_changed, class_lost, fallback
    (T,) bool;
    n_classes (T,) int32; differs_from_len (T,) bool: the followed class is not J_len's choice
    (`len_choice_differs`). Inactive rows hold frozen poses and zero velocities/commands/info.
    """

    robot_pose: jax.Array
    robot_velocity: jax.Array
    command: jax.Array
    pedestrian_positions: jax.Array
    pedestrian_velocities: jax.Array
    pedestrian_mask: jax.Array
    goal: jax.Array
    active: jax.Array
    reached_goal: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    end_step: jax.Array
    selected_h: jax.Array
    has_class: jax.Array
    class_changed: jax.Array
    class_lost: jax.Array
    fallback: jax.Array
    n_classes: jax.Array
    differs_from_len: jax.Array


def len_choice_differs(info: Any) -> jax.Array:
    """() bool: info follows a class (has_class) and it is not J_len's choice, the valid
    candidate of least info.class_lengths (its first on ties). False where no candidate has a
    finite length."""
    lengths = info.class_lengths
    lengths = jnp.where(jnp.isnan(lengths), jnp.inf, lengths)
    choice = jnp.argmin(lengths)
    return (jnp.asarray(info.has_class, bool) & jnp.isfinite(lengths[choice])
            & (jnp.asarray(info.class_index) != choice))


@functools.cache
def make_plant(variant: str = "planar", config: PlantConfig = PlantConfig()):
    """The plant of a variant, built once per (variant, config) and then reused."""
    if variant == "kinematic":
        return KinematicPlant(config)
    return MJXPlant(variant, config)


def observe(plant_state, crowd: sf.CrowdState, goal: jax.Array) -> Observation:
    """Perfect observation of the robot (pose, [v, omega]) and the pedestrians."""
    return Observation(robot_pose=plant_state.pose, robot_velocity=plant_state.velocity,
                       goal=goal, pedestrian_positions=crowd.positions,
                       pedestrian_velocities=crowd.velocities, pedestrian_mask=crowd.mask)


def check_events(pose: jax.Array, crowd: sf.CrowdState, scenario: Scenario, config: EnvConfig
                 ) -> tuple[jax.Array, jax.Array]:
    """(collision, success) () bool for robot pose (3,) and the crowd."""
    d = crowd.positions - pose[:2]
    dist2 = jnp.sum(d * d, -1)
    collision = jnp.any(crowd.mask & (dist2 < config.collision_distance ** 2))
    to_goal = pose[:2] - scenario.goal
    near = jnp.sum(to_goal * to_goal) < scenario.goal_radius ** 2
    success = jnp.where(scenario.use_success_x, pose[0] > scenario.success_x, near)
    return collision, success


def _where(flag, a, b):
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)


def _zeros_unless(flag, x):
    return jnp.where(flag, x, jnp.zeros_like(x))


def seen_by(planner: PlannerLike, config: EnvConfig) -> PlannerLike:
    """The planner as the loop runs it: behind the tracker when config.perception is
    "tracked" (shine_sim.perception.Perceived), else itself."""
    if config.perception == "tracked":
        return Perceived(planner, config.tracker)
    return planner


def crowd_model(config: EnvConfig, scenario: Scenario) -> str:
    """The crowd model of an episode: "replay" when the scenario carries a recording, else
    config.crowd, where "auto" is the scenario's own (Scenario.crowd_model)."""
    if getattr(scenario, "recorded", None) is not None:
        return "replay"
    if config.crowd == "auto":
        return getattr(scenario, "crowd_model", "social_force")
    return config.crowd


def step_crowd(config: EnvConfig, scenario: Scenario, crowd: sf.CrowdState, *, robot_position,
               robot_velocity, t) -> sf.CrowdState:
    """The crowd one control period after row t (goals already switched for time t)."""
    model = crowd_model(config, scenario)
    if model == "replay":
        positions, velocities, present = recorded_lib.step(scenario.recorded, t + 1)
        return crowd.replace(positions=positions, velocities=velocities, mask=present)
    if model == "orca":
        return orca.step(crowd, robot_position, robot_velocity, config.orca,
                         robot_mask=config.pedestrians_react_to_robot)
    return sf.step(crowd, robot_position, robot_velocity,
                   scenario.social_force_config(config.social_force),
                   robot_mask=config.pedestrians_react_to_robot)


def episode_start(planner: PlannerLike, scenario: Scenario, config: EnvConfig, key: jax.Array | None
                  = None):
    """Row 0 of an episode: (plant state, crowd, planner state, collision, success)."""
    planner = seen_by(planner, config)
    plant = make_plant(config.plant, config.plant_config)
    start = scenario.robot_start
    plant0 = plant.reset(start[0], start[1], start[2])
    crowd0 = scenario.crowd
    obs0 = observe(plant0, crowd0, scenario.goal)
    planner0 = planner.init(obs0) if key is None else planner.init(obs0, key)
    coll0, goal0 = check_events(plant0.pose, crowd0, scenario, config)
    return plant0, crowd0, planner0, coll0, goal0


def advance(planner: PlannerLike, scenario: Scenario, config: EnvConfig, *, plant_s,
            crowd: sf.CrowdState, pstate, running: jax.Array, t: jax.Array):
    """One control period of one episode from row t: the planner's command, the plant and the
    crowd; nothing moves unless `running`. Returns (plant state, crowd, planner state, command,
    info, collision, success) of row t + 1."""
    planner = seen_by(planner, config)
    plant = make_plant(config.plant, config.plant_config)
    obs = observe(plant_s, crowd, scenario.goal)
    command, pstate_next, info = planner.step(pstate, obs)
    command = _zeros_unless(running, jnp.asarray(command, plant_s.pose.dtype))
    pose = plant_s.pose
    robot_vel = plant_s.velocity[0] * jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
    crowd_t = crowd.replace(goals=apply_goal_switches(scenario, crowd.goals,
                                                      t * config.control_dt))
    crowd_next = step_crowd(config, scenario, crowd_t, robot_position=pose[:2],
                            robot_velocity=robot_vel, t=t)
    plant_next = plant.step(plant_s, command)
    plant_next = _where(running, plant_next, plant_s)
    crowd_next = _where(running, crowd_next, crowd)
    pstate_next = _where(running, pstate_next, pstate)
    coll, success = check_events(plant_next.pose, crowd_next, scenario, config)
    return plant_next, crowd_next, pstate_next, command, info, coll, success


def episode_ends(scenario: Scenario, *, running, collision, success, t) -> jax.Array:
    """() bool: a running episode ends at row t + 1, on a collision, a success or the
    scenario's own deadline (Scenario.max_steps, when it has one)."""
    deadline = getattr(scenario, "max_steps", None)
    timeup = jnp.zeros((), bool) if deadline is None else t + 1 >= deadline
    return running & (collision | success | timeup)


def run_episode(planner: PlannerLike, scenario: Scenario, config: EnvConfig = EnvConfig(),
                key: jax.Array | None = None) -> Trajectory:
    """Simulate one (unbatched) scenario for config.timeout_steps steps; pure and traceable.

    key: the planner's random stream (guidance samples) for this episode; None: PRNGKey(0).
    """
    plant0, crowd0, planner0, coll0, goal0 = episode_start(planner, scenario, config, key)
    ended0 = coll0 | goal0

    def body(carry, t):
        plant_s, crowd, pstate, ended, end_step, collided, reached = carry
        running = ~ended
        plant_next, crowd_next, pstate_next, command, info, coll, success = advance(
            planner, scenario, config, plant_s=plant_s, crowd=crowd, pstate=pstate,
            running=running, t=t)
        pose = plant_s.pose
        new_end = episode_ends(scenario, running=running, collision=coll, success=success, t=t)
        carry = (plant_next, crowd_next, pstate_next, ended | new_end,
                 jnp.where(new_end, t + 1, end_step), collided | (new_end & coll),
                 reached | (new_end & success & ~coll))
        row = dict(
            robot_pose=plant_next.pose,
            robot_velocity=_zeros_unless(running, plant_next.velocity),
            command=command,
            pedestrian_positions=crowd_next.positions,
            pedestrian_velocities=_zeros_unless(running, crowd_next.velocities),
            active=running,
            selected_h=_zeros_unless(running, jnp.asarray(info.h, pose.dtype)),
            has_class=running & info.has_class,
            class_changed=running & info.class_changed,
            class_lost=running & info.class_lost,
            fallback=running & info.fallback,
            n_classes=_zeros_unless(running, jnp.asarray(info.n_classes, jnp.int32)),
            differs_from_len=running & len_choice_differs(info))
        return carry, row

    t_max = config.timeout_steps
    init = (plant0, crowd0, planner0, ended0, jnp.where(ended0, 0, t_max).astype(jnp.int32),
            coll0, goal0 & ~coll0)
    if config.early_exit:
        ended, end_step, collided, reached, rows = _loop_until_done(body, init, t_max)
    else:
        (_, _, _, ended, end_step, collided, reached), rows = jax.lax.scan(
            body, init, jnp.arange(t_max, dtype=jnp.int32))
    first = lambda x0, xs: jnp.concatenate([x0[None], xs], axis=0)
    return Trajectory(
        robot_pose=first(plant0.pose, rows["robot_pose"]),
        robot_velocity=first(plant0.velocity, rows["robot_velocity"]),
        command=rows["command"],
        pedestrian_positions=first(crowd0.positions, rows["pedestrian_positions"]),
        pedestrian_velocities=first(crowd0.velocities, rows["pedestrian_velocities"]),
        pedestrian_mask=crowd0.mask, goal=scenario.goal,
        active=first(jnp.ones((), bool), rows["active"]),
        reached_goal=reached, collided=collided, timed_out=~(collided | reached),
        end_step=end_step,
        selected_h=rows["selected_h"], has_class=rows["has_class"],
        class_changed=rows["class_changed"], class_lost=rows["class_lost"],
        fallback=rows["fallback"],
        n_classes=rows["n_classes"], differs_from_len=rows["differs_from_len"])


def _loop_until_done(body, init, t_max: int):
    """The scan of `body` as a while_loop that stops once the episode (under vmap: every
    episode of the batch) has ended. Rows are written into fixed buffers; rows never written
    repeat the frozen state (last pose and crowd, zeros elsewhere), so the result equals the
    fixed-length scan. Not reverse-differentiable (use the scan for gradients)."""
    row_shapes = jax.eval_shape(lambda c: body(c, jnp.zeros((), jnp.int32))[1], init)
    buffers = jax.tree.map(lambda a: jnp.zeros((t_max,) + a.shape, a.dtype), row_shapes)

    def loop_body(state):
        t, carry, rows = state
        carry, row = body(carry, t)
        return t + 1, carry, jax.tree.map(lambda buf, r: buf.at[t].set(r), rows, row)

    t_stop, (_, _, _, ended, end_step, collided, reached), rows = jax.lax.while_loop(
        lambda state: (state[0] < t_max) & ~state[1][3], loop_body,
        (jnp.zeros((), jnp.int32), init, buffers))
    last = jnp.maximum(t_stop - 1, 0)
    written = jnp.arange(t_max) < t_stop

    def fill(name, buf):
        frozen = buf[last] if name in ("robot_pose", "pedestrian_positions") else jnp.zeros_like(
            buf[0])
        return jnp.where(written.reshape((t_max,) + (1,) * (buf.ndim - 1)), buf, frozen)

    return ended, end_step, collided, reached, {k: fill(k, v) for k, v in rows.items()}


class _ByIdentity:
    """Hashable wrapper comparing by object identity (a planner with arrays inside is static)."""

    def __init__(self, obj):
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other) -> bool:
        return isinstance(other, _ByIdentity) and other.obj is self.obj


@functools.lru_cache(maxsize=16)
def _batched(planner: _ByIdentity, config: EnvConfig):
    """vmap(run_episode) over (scenarios, keys) for one planner (cached: a stable function)."""
    return jax.vmap(lambda s, k: run_episode(planner.obj, s, config, k))


@functools.lru_cache(maxsize=16)
def _jitted(planner: _ByIdentity, config: EnvConfig):
    return jax.jit(_batched(planner, config))


def run_batch(planner: PlannerLike, scenarios: Scenario, config: EnvConfig = EnvConfig(), *,
              keys: jax.Array | None = None, device_list=None) -> Trajectory:
    """jit(vmap(run_episode)) over scenarios with a leading E axis; Trajectory with axis E.

    keys (E,) planner keys (default: episode_keys(0, E), the same for every planner);
    device_list: split the episodes over these devices (shine_jax.sharding; same results).
    """
    wrapped, keys = _prepare(planner, scenarios, config, keys)
    if device_list is not None and len(device_list) > 1:
        from shine_jax import sharding

        return sharding.sharded_call(_batched(wrapped, config), scenarios, keys,
                                     device_list=device_list)
    return _jitted(wrapped, config)(scenarios, keys)


def compile_batch(planner: PlannerLike, scenarios: Scenario, config: EnvConfig = EnvConfig(),
                  keys: jax.Array | None = None):
    """run_batch compiled ahead of time for these shapes: returns f(scenarios, keys)."""
    wrapped, keys = _prepare(planner, scenarios, config, keys)
    return _jitted(wrapped, config).lower(scenarios, keys).compile()


def _prepare(planner: PlannerLike, scenarios: Scenario, config: EnvConfig, keys):
    """(hashable planner wrapper, keys) for run_batch / compile_batch."""
    make_plant(config.plant, config.plant_config)  # build (and cache) outside the trace
    n = jax.tree.leaves(scenarios)[0].shape[0]
    return _ByIdentity(planner), (episode_keys(0, n) if keys is None else keys)


@functools.cache
def _batched_generator(name: str, n_peds: int, layout: scenarios_lib.LayoutConfig):
    make = scenarios_lib.generator(name, layout)
    return jax.jit(jax.vmap(lambda k: make(k, n_peds)))


def make_scenarios(name: str, seed: int, n_episodes: int, n_peds: int | None = None, *,
                   n_slots: int | None = None, n_switches: int | None = None,
                   layout: scenarios_lib.LayoutConfig | None = None) -> Scenario:
    """Batched Scenario (leading axis n_episodes) of SCENARIOS[name] with layout's config
    (default: the reference layouts); episode e uses episode_keys(seed, n)[e]. n_peds: None for
    the family's default (shine_sim.registry). n_slots / n_switches: pad the crowd / goal
    switches (see `pad`). Replays are built from the data (shine_train.replay_scenarios)."""
    fam = registry.family(name)
    if fam.source == "recordings":
        raise ValueError(f"scenario {name!r} is built from ETH/UCY recordings: "
                         f"shine_train.replay_scenarios (`shine bench --scenario {name}`)")
    n_peds = fam.n_peds if n_peds is None else n_peds
    layout = scenarios_lib.LayoutConfig() if layout is None else layout
    batch = _batched_generator(name, n_peds, layout)(episode_keys(seed, n_episodes))
    if n_slots is not None or n_switches is not None:
        batch = pad(batch, batch.n_slots if n_slots is None else n_slots, n_switches)
    return batch
