"""Circle crossing, the DRL baseline's training scenario, as a pure JAX environment.

    state = reset(key, config)                              # vmap over keys
    state, transition = step(state, action, drl_config, config)

The reference's training world (docs/drl.md): the robot starts at (0, -R) facing +y with its
goal at (0, R) (R = circle_radius, 4 m); each of n_humans humans starts at a random angle on the
circle, its position jittered by U(-placement_noise, placement_noise) per axis, at rest, and
walks toward the opposite point; starts are drawn again (a fixed number of candidates) while
closer than the two radii + placement_margin to another human's start or goal or to the robot's
start or goal. The reference's humans are ORCA agents; ours are the project's Social Force
pedestrians (shine_sim.social_force, `social_force`, no walls), since ORCA has no JAX
implementation here: model_dt / social_force.dt Euler steps per model step (5 of 0.05 s). The
robot is invisible to them (they never react to it), as in the reference. Humans never stop: one
within goal_switch_distance of its goal turns back (its goal becomes the opposite point again).

One step applies an action of shine_sim.baselines.drl's action table at the training v_pref: the
robot turns, drives one model step, the humans move, and shine_sim.baselines.drl.step_reward gives
the reward, the collision and the arrival. An episode ends on a collision, on arrival or after
time_limit / model_dt steps (a timeout; `step` reports it, the caller freezes ended episodes).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from shine_sim import social_force as sf
from shine_sim.baselines import drl


@dataclasses.dataclass(frozen=True)
class CircleCrossingConfig:
    """The training scenario (SI units); defaults: the reference's (docs/drl.md)."""

    circle_radius: float = 4.0
    n_humans: int = 10
    human_radius: float = 0.3
    human_speed: float = 1.0  # m/s, the humans' desired speed (their v_pref)
    robot_radius: float = 0.3
    v_pref: float = 1.0  # m/s, the robot's preferred speed in training
    time_limit: float = 30.0  # s
    placement_noise: float = 0.5  # m, start jitter per axis
    placement_margin: float = 0.2  # m, clearance beyond the two radii between starts
    n_candidates: int = 64  # start candidates per human (fixed-iteration rejection)
    goal_switch_distance: float = 0.6  # m, > social_force.stop_radius: humans never stop
    social_force: sf.SocialForceConfig = sf.SocialForceConfig(walls=())

    def __post_init__(self):
        if self.n_humans < 0 or self.n_candidates < 1:
            raise ValueError(f"n_humans must be >= 0 and n_candidates >= 1, got "
                             f"{self.n_humans} and {self.n_candidates}")
        for name in ("circle_radius", "v_pref", "time_limit", "robot_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    def substeps(self, model_dt: float) -> int:
        """Social Force steps per model step; model_dt must be a multiple of its dt."""
        n = round(model_dt / self.social_force.dt)
        if n < 1 or abs(n * self.social_force.dt - model_dt) > 1e-9:
            raise ValueError(f"the model step {model_dt} s is not a multiple of the humans' "
                             f"step social_force.dt = {self.social_force.dt} s")
        return n

    def max_steps(self, model_dt: float) -> int:
        return max(1, int(math.ceil(self.time_limit / model_dt - 1e-9)))


@struct.dataclass
class State:
    """robot (9,) drl.ROBOT_FIELDS; crowd: the humans; t () int32 model steps so far."""

    robot: jax.Array
    crowd: sf.CrowdState
    t: jax.Array


@struct.dataclass
class Transition:
    """One step: world before and after, action, reward, collision, reached, timeout."""

    world: drl.World
    next_world: drl.World
    action: jax.Array
    reward: jax.Array
    collision: jax.Array
    reached: jax.Array
    timeout: jax.Array


def reset(key: jax.Array, config: CircleCrossingConfig = CircleCrossingConfig()) -> State:
    """A fresh episode (static config; jit/vmap-able over key)."""
    r = config.circle_radius
    n = config.n_humans
    robot = jnp.array([0.0, -r, 0.0, 0.0, config.robot_radius, 0.0, r, config.v_pref,
                       math.pi / 2], jnp.float32)
    k = config.n_candidates
    keys = jax.random.split(key, max(n, 1))
    min_dist = 2 * config.human_radius + config.placement_margin
    robot_dist = config.human_radius + config.robot_radius + config.placement_margin
    fixed = jnp.array([[0.0, -r], [0.0, r]], jnp.float32)  # robot start and goal

    def body(i, pos):
        ka, kn = jax.random.split(keys[i])
        angle = jax.random.uniform(ka, (k,), maxval=2 * math.pi)
        noise = jax.random.uniform(kn, (k, 2), minval=-config.placement_noise,
                                   maxval=config.placement_noise)
        cand = r * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1) + noise  # (K, 2)
        placed = jnp.arange(n) < i
        others = jnp.concatenate([pos, -pos])  # starts and goals of the placed humans
        d_h = jnp.sqrt(jnp.sum((cand[:, None] - others[None]) ** 2, -1))
        d_h = jnp.where(jnp.concatenate([placed, placed])[None], d_h, jnp.inf)
        d_r = jnp.sqrt(jnp.sum((cand[:, None] - fixed[None]) ** 2, -1))
        near_h = jnp.min(d_h, 1, initial=jnp.inf) - min_dist  # (K,); inf with no humans
        near_r = jnp.min(d_r, 1) - robot_dist
        ok = (near_h >= 0) & (near_r >= 0)
        margin = jnp.minimum(near_h, near_r)
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(margin))
        return pos.at[i].set(cand[pick])

    pos = jnp.zeros((n, 2), jnp.float32)
    if n:
        pos = jax.lax.fori_loop(0, n, body, pos)
    crowd = sf.CrowdState(positions=pos, velocities=jnp.zeros_like(pos), goals=-pos,
                          desired_speed=jnp.full((n,), config.human_speed, jnp.float32),
                          mask=jnp.ones((n,), bool))
    return State(robot=robot, crowd=crowd, t=jnp.zeros((), jnp.int32))


def observe(state: State, config: CircleCrossingConfig = CircleCrossingConfig()) -> drl.World:
    """The robot's (perfect) observation as a drl.World: every human, radius human_radius."""
    c = state.crowd
    radius = jnp.full(c.mask.shape + (1,), config.human_radius, jnp.float32)
    humans = jnp.concatenate([c.positions, c.velocities, radius], -1)
    return drl.World(robot=state.robot, humans=humans, mask=c.mask)


def _move_humans(crowd: sf.CrowdState, config: CircleCrossingConfig, substeps: int
                 ) -> sf.CrowdState:
    def body(_, crowd):
        d = crowd.goals - crowd.positions
        turn = jnp.sum(d * d, -1) < config.goal_switch_distance ** 2
        crowd = crowd.replace(goals=jnp.where(turn[:, None], -crowd.goals, crowd.goals))
        return sf.step(crowd, None, None, config.social_force)  # the robot is invisible

    return jax.lax.fori_loop(0, substeps, body, crowd)


def step(state: State, action: jax.Array, drl_config: drl.DRLConfig,
         config: CircleCrossingConfig = CircleCrossingConfig()) -> tuple[State, Transition]:
    """One model step under an action index; (next state, Transition)."""
    world = observe(state, config)
    speeds, rotations = drl.action_table(drl_config, config.v_pref)
    robot = drl.propagate_robot(state.robot, speeds[action], rotations[action],
                                drl_config.model_dt)
    crowd = _move_humans(state.crowd, config, config.substeps(drl_config.model_dt))
    nxt = State(robot=robot, crowd=crowd, t=state.t + 1)
    next_world = observe(nxt, config)
    reward, collision, reached = drl.step_reward(drl_config, world, next_world)
    timeout = nxt.t >= config.max_steps(drl_config.model_dt)
    return nxt, Transition(world=world, next_world=next_world,
                           action=jnp.asarray(action, jnp.int32), reward=reward,
                           collision=collision, reached=reached, timeout=timeout)
