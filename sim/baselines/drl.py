"""The DRL baseline of Table II (SG-D3QN) as a planner: network, observation, actions, command.

    planner = load_planner(DRLConfig())                  # shipped or DRLConfig.weights
    state = planner.init(observation)
    command, state, info = planner.step(state, observation)     # jit/vmap/scan-able

What the policy is (docs/drl.md has the reference's facts and our deviations):

- World state (`World`): the robot as 9 numbers in the world frame, ROBOT_FIELDS = (px, py,
  vx, vy, radius, gx, gy, v_pref, theta), and P humans as 5 numbers, HUMAN_FIELDS = (px, py,
  vx, vy, radius), with a mask (any P >= 0; padding slots never change the result).
- Observation (`features`): everything in the goal-aligned frame centred at the robot (x
  toward the goal). Robot: the reference's 9 slots (position, velocity, radius, goal, preferred
  speed, heading); the position is always (0, 0) in that frame, so its two slots carry the
  heading as (cos, sin) instead: (cos th, sin th, vx, vy, radius, d_goal, 0, v_pref, th), th
  the heading relative to the goal direction. Each human: position and velocity relative to
  the robot, and its radius + `human_radius_offset` (0.3 m).
- Network (`QNetwork`): one graph-attention layer over the robot and every human (`GraphEncoder`:
  9 -> 64 -> 32 and 5 -> 64 -> 32 ReLU embeddings; concatenation similarity A_ij =
  relu(MLP([x_i, x_j])) with a 64-unit hidden layer, unnormalised as in the reference, masked
  columns zero; H = relu(A X W) + X, the skip connection), then a dueling head on the robot's
  row: value and advantage streams of 128-128, Q = V + A - mean(A), 81 actions.
- Actions (`action_table`): index 0 stops; index 1 + j R + i moves at speed (j + 1) / S x v_pref
  after turning by rotation i of R evenly spaced in [-pi/6, pi/6] (S = 5 speeds, R = 16
  rotations). The model's step is `model_dt` (0.25 s): turn by r, then drive v for 0.25 s
  (`propagate_robot`).
- Lookahead (`act`): the top `top_k` (10) actions by Q are expanded one model step with the
  learned human-motion predictor (`MotionPredictor`: its own graph encoder, a 64-unit head
  giving each human's displacement and next velocity in the goal-aligned frame) and scored
  (r + gamma' V' + Q) / 2 with r the reward of that predicted step (`step_reward`), V' = max Q
  of the predicted state (0 where the predicted step ends the episode) and gamma' = gamma **
  (model_dt x v_pref) of training (the checkpoint's meta["discount"]).
- Reward (`step_reward`): progress_weight (0.2) x progress toward the goal, plus +0.25 on
  reaching it (centre within the robot radius), -0.25 on a collision (the relative motion over
  the step passes closer than the radii, point to segment), else (d - 0.2) for each human whose
  surface distance d over the step falls below 0.2 m.
- Command (`command`): the chosen action as (v, omega) for a 20 Hz controller, omega =
  clip(r / model_dt, +-omega_max). "reference": where |omega| > hard_turn_omega (pi / 2),
  v = min(hard_turn_speed, r / model_dt): the two left-most rotations give v = 0.2 m/s, the two
  right-most v = r / 0.25, about -1.8 and -2.1 m/s (the reference's robot reverses there).
  "fixed": the same slow-down with the sign error removed, v = min(hard_turn_speed, v_action)
  where |omega| > pi / 2, else v_action; never negative.

Deployment (`DRLPlanner`): every control step the observation becomes a World with the
deployment's v_pref (1.25), radii (0.2 m) and the corridor carrot as goal: `carrot_distance`
(6 m) ahead of the robot along x, on the goal's y, never beyond the goal's x ((x + 6, 0) in the
corridor). Non-finite pedestrian positions are masked, non-finite velocities count as zero; a
non-finite robot state or goal gives the zero command with info.invalid_input.

Checkpoints (`save`, `load`): one msgpack file with the parameters, the network fields of the
config (NETWORK_FIELDS), free metadata and a sha256 of the rest, written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from shine_jax import checkpoint
from shine_jax.errors import CheckpointError, check_choice
from shine_jax.numerics import norm, wrap_angle
from shine_jax.planner import Observation, StepInfo
from shine_sim.baselines.common import guard_robot, straight_command_info

COMMAND_MODES = ("reference", "fixed")
ROBOT_FIELDS = ("px", "py", "vx", "vy", "radius", "gx", "gy", "v_pref", "theta")
HUMAN_FIELDS = ("px", "py", "vx", "vy", "radius")
PX, PY, VX, VY, RADIUS, GX, GY, VPREF, THETA = range(9)
#: DRLConfig fields that shape the network or give its inputs and outputs their meaning; a
#: checkpoint records them and a planner only loads a checkpoint whose values match.
NETWORK_FIELDS = ("x_dim", "embed_hidden", "stream_hidden", "motion_hidden", "n_speeds",
                  "n_rotations", "rotation_max", "model_dt", "human_radius_offset")
FORMAT = "shine-jax-drl"
VERSION = 1
_FIELDS = ("format", "meta", "network", "params", "version")


@dataclasses.dataclass(frozen=True)
class DRLConfig:
    """The SG-D3QN policy and its corridor deployment (SI units); defaults: the reference's.

    Network: x_dim (32) node embedding, embed_hidden (64) hidden units of the node embeddings
    (the attention MLP has 2 x_dim), stream_hidden (128, 128) of the value and advantage
    streams, motion_hidden (64) of the motion predictor's head. Actions: n_speeds x n_rotations
    + 1 (81), rotations in [-rotation_max, rotation_max], model_dt (0.25 s) the model's step.
    human_radius_offset: added to a human's radius in its observation. lookahead: score the
    top_k actions one predicted step ahead (False: argmax Q). Reward: goal_reward,
    collision_penalty, progress_weight, discomfort_distance (m, surface); gamma per second at
    v_pref 1 m/s (the discount per step is gamma ** (model_dt x v_pref)).
    Deployment: v_pref (m/s), robot_radius and human_radius (m) of the world state, the carrot
    carrot_distance m ahead, command mode (COMMAND_MODES), omega_max, hard_turn_omega,
    hard_turn_speed; weights: checkpoint path (None: the shipped shine_jax/weights/drl.msgpack);
    horizon_steps x plan_dt: the straight plan reported in StepInfo.
    """

    x_dim: int = 32
    embed_hidden: int = 64
    stream_hidden: tuple[int, ...] = (128, 128)
    motion_hidden: int = 64
    n_speeds: int = 5
    n_rotations: int = 16
    rotation_max: float = math.pi / 6
    model_dt: float = 0.25
    human_radius_offset: float = 0.3
    lookahead: bool = True
    top_k: int = 10
    goal_reward: float = 0.25
    collision_penalty: float = -0.25
    progress_weight: float = 0.2
    discomfort_distance: float = 0.2
    gamma: float = 0.9
    v_pref: float = 1.25
    robot_radius: float = 0.2
    human_radius: float = 0.2
    carrot_distance: float = 6.0
    command: str = "reference"
    omega_max: float = math.pi / 1.5
    hard_turn_omega: float = math.pi / 2
    hard_turn_speed: float = 0.2
    weights: str | None = None
    horizon_steps: int = 30
    plan_dt: float = 0.2

    def __post_init__(self):
        check_choice(self.command, COMMAND_MODES, name="command")
        for name in ("x_dim", "embed_hidden", "motion_hidden", "n_speeds", "n_rotations",
                     "top_k", "horizon_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.stream_hidden or min(self.stream_hidden) < 1:
            raise ValueError(f"stream_hidden must be positive sizes, got {self.stream_hidden}")
        if self.top_k > self.n_actions:
            raise ValueError(f"top_k ({self.top_k}) exceeds the {self.n_actions} actions")
        for name in ("model_dt", "v_pref", "plan_dt", "omega_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")

    @property
    def n_actions(self) -> int:
        return 1 + self.n_speeds * self.n_rotations

    def discount(self, v_pref: float) -> float:
        """The discount per model step at preferred speed v_pref: gamma ** (model_dt v_pref)."""
        return float(self.gamma ** (self.model_dt * v_pref))

    def network_fields(self) -> dict:
        return {k: _plain(getattr(self, k)) for k in NETWORK_FIELDS}


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


@struct.dataclass
class World:
    """robot (9,) ROBOT_FIELDS (world frame); humans (P, 5) HUMAN_FIELDS; mask (P,) bool."""

    robot: jax.Array
    humans: jax.Array
    mask: jax.Array


# -- observation ---------------------------------------------------------------------------------


def _goal_frame(robot: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(cos, sin) of the direction to the goal, the goal distance and that angle."""
    d = robot[GX:GY + 1] - robot[PX:PY + 1]
    dg = norm(d)
    rot = jnp.where(dg > 0, jnp.arctan2(d[1], jnp.where(dg > 0, d[0], 1.0)), 0.0)
    return jnp.cos(rot), jnp.sin(rot), dg, rot


def _to_frame(v: jax.Array, c, s) -> jax.Array:
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)


def _from_frame(v: jax.Array, c, s) -> jax.Array:
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def features(world: World, config: DRLConfig) -> tuple[jax.Array, jax.Array]:
    """(robot (9,), humans (P, 5)) network inputs in the goal-aligned frame (module docstring);
    masked human rows are zero."""
    r = world.robot
    c, s, dg, rot = _goal_frame(r)
    th = wrap_angle(r[THETA] - rot)
    v = _to_frame(r[VX:VY + 1], c, s)
    robot = jnp.stack([jnp.cos(th), jnp.sin(th), v[0], v[1], r[RADIUS], dg,
                       jnp.zeros_like(dg), r[VPREF], th])
    h = world.humans
    rel_p = _to_frame(h[:, 0:2] - r[PX:PY + 1], c, s)
    rel_v = _to_frame(h[:, 2:4] - r[VX:VY + 1], c, s)
    humans = jnp.concatenate([rel_p, rel_v, h[:, 4:5] + config.human_radius_offset], -1)
    return robot, jnp.where(world.mask[:, None], humans, 0.0)


# -- networks ------------------------------------------------------------------------------------


#: He-uniform kernels (init_params draws them so, in one go: uniform_init).
KERNEL_INIT = nn.initializers.variance_scaling(2.0, "fan_in", "uniform")
#: Added inside the attention's last ReLU, whose kernel starts at zero (ZERO_INIT): every
#: weight starts at 1 (mean aggregation) with a live gradient. With the usual random start the
#: reference's relu(MLP) weights are zero for every pair of most states for most seeds, a dead
#: ReLU that no gradient revives, and the policy never sees a human.
ATTENTION_OFFSET = 1.0
#: Parameters (or modules) that start at zero whatever their shape (uniform_init): the
#: attention's last kernel (above) and the Q head's output layers, so that Q starts at 0
#: instead of random values of the returns' size or more, which the target network would
#: otherwise hand back as targets until its first copy (500 episodes).
ZERO_INIT = ("attention_kernel_2", "value_out", "advantage_out")


def Dense(features: int, name: str) -> nn.Dense:  # noqa: N802 (a layer, as flax names them)
    return nn.Dense(features, kernel_init=KERNEL_INIT, name=name)


class GraphEncoder(nn.Module):
    """One graph-attention layer over [robot, humans] (module docstring); returns the robot's
    row (1, x_dim) or, with all_rows, every row (1 + P, x_dim)."""

    x_dim: int = 32
    hidden: int = 64
    all_rows: bool = False

    @nn.compact
    def __call__(self, robot, humans, mask):
        d = self.x_dim
        embed = lambda x, name: nn.relu(Dense(d, name=f"{name}_2")(
            nn.relu(Dense(self.hidden, name=f"{name}_1")(x))))
        x = jnp.concatenate([embed(robot[None], "robot"), embed(humans, "human")], 0)
        present = jnp.concatenate([jnp.ones((1,), bool), mask])
        init = KERNEL_INIT
        k1 = self.param("attention_kernel_1", init, (2 * d, 2 * d))
        b1 = self.param("attention_bias_1", nn.initializers.zeros, (2 * d,))
        k2 = self.param("attention_kernel_2", nn.initializers.zeros, (2 * d, 1))
        b2 = self.param("attention_bias_2", nn.initializers.zeros, (1,))
        w = self.param("graph_kernel", init, (d, d))
        rows = x if self.all_rows else x[:1]
        # [x_i, x_j] @ k1 = x_i @ k1[:d] + x_j @ k1[d:], without building the pairs
        hidden = nn.relu((rows @ k1[:d])[:, None, :] + (x @ k1[d:])[None, :, :] + b1)
        a = nn.relu(hidden @ k2 + b2 + ATTENTION_OFFSET)[..., 0]  # (R, N)
        a = jnp.where(present[None, :], a, 0.0) / jnp.sum(present)  # over the present nodes
        return nn.relu((a @ x) @ w) + rows


class QNetwork(nn.Module):
    """Q values (A,) of one state: the graph encoder's robot row into a dueling head."""

    x_dim: int = 32
    hidden: int = 64
    stream_hidden: tuple[int, ...] = (128, 128)
    n_actions: int = 81

    @nn.compact
    def __call__(self, robot, humans, mask):
        h = GraphEncoder(self.x_dim, self.hidden, name="graph")(robot, humans, mask)[0]

        def stream(x, out, name):
            for i, n in enumerate(self.stream_hidden):
                x = nn.relu(Dense(n, name=f"{name}_{i}")(x))
            return Dense(out, name=f"{name}_out")(x)

        value = stream(h, 1, "value")
        advantage = stream(h, self.n_actions, "advantage")
        return value + advantage - jnp.mean(advantage)


class MotionPredictor(nn.Module):
    """Each human's next displacement and velocity (P, 4) in the goal-aligned frame."""

    x_dim: int = 32
    hidden: int = 64
    motion_hidden: int = 64

    @nn.compact
    def __call__(self, robot, humans, mask):
        h = GraphEncoder(self.x_dim, self.hidden, all_rows=True, name="graph")(robot, humans,
                                                                                mask)[1:]
        return Dense(4, name="out")(nn.relu(Dense(self.motion_hidden, name="hidden")(h)))


def q_network(config: DRLConfig) -> QNetwork:
    return QNetwork(config.x_dim, config.embed_hidden, tuple(config.stream_hidden),
                    config.n_actions)


def motion_network(config: DRLConfig) -> MotionPredictor:
    return MotionPredictor(config.x_dim, config.embed_hidden, config.motion_hidden)


def uniform_init(key: jax.Array, shapes: Any) -> Any:
    """Parameters shaped like `shapes` (a tree of ShapeDtypeStructs): kernels (the leaves with
    two or more axes) He-uniform, U(+-sqrt(6 / fan_in)), so that ReLU activations keep their
    scale through the layers; the rest (biases, ZERO_INIT) zero. One uniform draw for the whole
    tree (a truncated normal per leaf takes seconds to compile on a CPU)."""
    paths, treedef = jax.tree_util.tree_flatten_with_path(shapes)
    leaves = [leaf for _, leaf in paths]
    sizes = [int(np.prod(x.shape)) for x in leaves]
    u = jax.random.uniform(key, (max(sum(sizes), 1),), minval=-1.0, maxval=1.0)
    out, offset = [], 0
    for (path, leaf), size in zip(paths, sizes, strict=True):
        names = {str(getattr(p, "key", p)) for p in path[-2:]}
        if len(leaf.shape) >= 2 and not names & set(ZERO_INIT):
            bound = math.sqrt(6.0 / leaf.shape[0])
            out.append((u[offset:offset + size] * bound).reshape(leaf.shape).astype(leaf.dtype))
        else:
            out.append(jnp.zeros(leaf.shape, leaf.dtype))
        offset += size
    return jax.tree.unflatten(treedef, out)


def init_params(key: jax.Array, config: DRLConfig) -> dict:
    """{"q": Q-network parameters, "motion": motion-predictor parameters} (uniform_init)."""
    args = (jnp.zeros(9), jnp.zeros((1, 5)), jnp.ones((1,), bool))
    shapes = jax.eval_shape(lambda: {
        "q": q_network(config).init(jax.random.PRNGKey(0), *args)["params"],
        "motion": motion_network(config).init(jax.random.PRNGKey(0), *args)["params"]})
    return uniform_init(key, shapes)


def q_values(config: DRLConfig, q_params, world: World) -> jax.Array:
    """Q (A,) of a world state."""
    robot, humans = features(world, config)
    return q_network(config).apply({"params": q_params}, robot, humans, world.mask)


def motion_targets(world: World, next_world: World) -> jax.Array:
    """What the motion predictor learns (P, 4): each human's displacement and next velocity
    between two world states, in the goal-aligned frame of the first."""
    c, s, _, _ = _goal_frame(world.robot)
    dp = _to_frame(next_world.humans[:, 0:2] - world.humans[:, 0:2], c, s)
    return jnp.concatenate([dp, _to_frame(next_world.humans[:, 2:4], c, s)], -1)


def predict_motion(config: DRLConfig, motion_params, world: World) -> jax.Array:
    """The motion predictor's output (P, 4) (motion_targets' layout)."""
    robot, humans = features(world, config)
    return motion_network(config).apply({"params": motion_params}, robot, humans, world.mask)


def predict_humans(config: DRLConfig, motion_params, world: World) -> jax.Array:
    """The humans (P, 5) one model step ahead, world frame (masked rows unchanged)."""
    out = predict_motion(config, motion_params, world)
    c, s, _, _ = _goal_frame(world.robot)
    h = world.humans
    nxt = jnp.concatenate([h[:, 0:2] + _from_frame(out[:, 0:2], c, s),
                           _from_frame(out[:, 2:4], c, s), h[:, 4:5]], -1)
    return jnp.where(world.mask[:, None], nxt, h)


# -- actions, dynamics, reward ------------------------------------------------------------------


def action_table(config: DRLConfig, v_pref) -> tuple[jax.Array, jax.Array]:
    """(speeds (A,), rotations (A,)): index 0 stops, 1 + j R + i is speed j, rotation i."""
    rotations = np.linspace(-config.rotation_max, config.rotation_max, config.n_rotations)
    fractions = (np.arange(config.n_speeds) + 1.0) / config.n_speeds
    speeds = jnp.concatenate([jnp.zeros(1), jnp.repeat(jnp.asarray(fractions, jnp.float32),
                                                       config.n_rotations) * v_pref])
    rot = np.concatenate([[0.0], np.tile(rotations, config.n_speeds)])
    return speeds, jnp.asarray(rot, jnp.float32)


def propagate_robot(robot: jax.Array, v, rotation, dt: float) -> jax.Array:
    """The robot (9,) after one model step: heading += rotation, then speed v for dt."""
    theta = wrap_angle(robot[THETA] + rotation)
    vel = v * jnp.stack([jnp.cos(theta), jnp.sin(theta)])
    return robot.at[PX:PY + 1].add(vel * dt).at[VX:VY + 1].set(vel).at[THETA].set(theta)


def step_reward(config: DRLConfig, world: World, next_world: World
                ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(reward, collision, reached) () of the step world -> next_world (module docstring).

    Each human's relative position moves on a segment over the step; its distance to the
    robot is the point-to-segment distance from the origin minus both radii (the reference's
    check). reached: the robot's centre ends within its radius of the goal, without a collision.
    """
    r0, r1 = world.robot, next_world.robot
    a = world.humans[:, 0:2] - r0[PX:PY + 1]
    b = next_world.humans[:, 0:2] - r1[PX:PY + 1]
    seg = b - a
    t = jnp.clip(-jnp.sum(a * seg, -1) / jnp.maximum(jnp.sum(seg * seg, -1), 1e-12), 0.0, 1.0)
    closest = norm(a + t[:, None] * seg)
    surface = jnp.where(world.mask, closest - world.humans[:, 4] - r0[RADIUS], jnp.inf)
    collision = jnp.any(surface < 0.0)
    goal = r0[GX:GY + 1]
    d0, d1 = norm(r0[PX:PY + 1] - goal), norm(r1[PX:PY + 1] - goal)
    reached = (d1 < r1[RADIUS]) & ~collision
    near = surface < config.discomfort_distance
    discomfort = jnp.sum(jnp.where(near, surface - config.discomfort_distance, 0.0))
    event = jnp.where(collision, config.collision_penalty,
                      jnp.where(reached, config.goal_reward, discomfort))
    return config.progress_weight * (d0 - d1) + event, collision, reached


def act(config: DRLConfig, params, world: World, discount) -> tuple[jax.Array, jax.Array]:
    """(action index () int32, Q (A,)) of the policy in a world state: the lookahead's choice
    among the top_k actions (module docstring), or argmax Q without lookahead."""
    q = q_values(config, params["q"], world)
    if not config.lookahead:
        return jnp.argmax(q).astype(jnp.int32), q
    q_top, top = jax.lax.top_k(q, config.top_k)
    humans = predict_humans(config, params["motion"], world)
    speeds, rotations = action_table(config, world.robot[VPREF])

    def score(a):
        robot = propagate_robot(world.robot, speeds[a], rotations[a], config.model_dt)
        nxt = World(robot=robot, humans=humans, mask=world.mask)
        reward, collision, reached = step_reward(config, world, nxt)
        v_next = jnp.max(q_values(config, params["q"], nxt))
        return reward + discount * jnp.where(collision | reached, 0.0, v_next)

    returns = (jax.vmap(score)(top) + q_top) / 2.0
    return top[jnp.argmax(returns)].astype(jnp.int32), q


def command(config: DRLConfig, action, v_pref) -> jax.Array:
    """(v, omega) (2,) for the 20 Hz controller from an action index (module docstring)."""
    speeds, rotations = action_table(config, v_pref)
    v_action, r = speeds[action], rotations[action]
    omega_raw = r / config.model_dt
    omega = jnp.clip(omega_raw, -config.omega_max, config.omega_max)
    hard = jnp.abs(omega) > config.hard_turn_omega
    if config.command == "reference":
        v = jnp.where(hard, jnp.minimum(config.hard_turn_speed, omega_raw), v_action)
    else:
        v = jnp.where(hard, jnp.minimum(config.hard_turn_speed, v_action), v_action)
    return jnp.stack([v, omega])


# -- the planner ---------------------------------------------------------------------------------


@struct.dataclass
class DRLState:
    """steps () int32 calls so far; action () int32 the last action index (-1 before any)."""

    steps: jax.Array
    action: jax.Array


class DRLPlanner:
    """The SG-D3QN policy with the planner interface (shine_jax.planner.PlannerLike).

    params: init_params' tree; discount: the lookahead's gamma' (None: gamma ** model_dt, the
    training discount at v_pref 1 m/s). Compared by identity (it holds arrays).
    """

    def __init__(self, config: DRLConfig, params, *, discount: float | None = None):
        self.config = config
        self.params = params
        self.discount = config.discount(1.0) if discount is None else float(discount)

    def world(self, observation: Observation) -> World:
        """The deployment's World of an observation (module docstring); finite inputs assumed
        for the robot (step sanitises them)."""
        cfg = self.config
        obs = observation
        pose = obs.robot_pose
        dtype = pose.dtype
        heading = jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
        vel = obs.robot_velocity[0] * heading
        dx = obs.goal[0] - pose[0]
        carrot_x = pose[0] + jnp.sign(dx) * jnp.minimum(jnp.abs(dx), cfg.carrot_distance)
        robot = jnp.stack([pose[0], pose[1], vel[0], vel[1], jnp.asarray(cfg.robot_radius, dtype),
                           carrot_x, obs.goal[1], jnp.asarray(cfg.v_pref, dtype), pose[2]])
        pos_ok = jnp.all(jnp.isfinite(obs.pedestrian_positions), -1)
        mask = jnp.asarray(obs.pedestrian_mask, bool) & pos_ok
        pos = jnp.where(mask[:, None], obs.pedestrian_positions, 0.0)
        ped_vel = jnp.where(mask[:, None] & jnp.isfinite(obs.pedestrian_velocities),
                            obs.pedestrian_velocities, 0.0)
        radius = jnp.full(mask.shape + (1,), cfg.human_radius, dtype)
        humans = jnp.concatenate([pos, ped_vel, radius], -1).astype(dtype)
        return World(robot=robot.astype(dtype), humans=humans, mask=mask)

    def init(self, observation: Observation, key: jax.Array | None = None) -> DRLState:
        del observation, key  # deterministic
        return DRLState(steps=jnp.zeros((), jnp.int32), action=jnp.full((), -1, jnp.int32))

    def step(self, state: DRLState, observation: Observation
             ) -> tuple[jax.Array, DRLState, StepInfo]:
        """One control period: (command (2,) [v, omega], next state, StepInfo)."""
        cfg = self.config
        obs = observation
        pose = obs.robot_pose
        dtype = pose.dtype
        robot_ok, safe = guard_robot(obs, goal_fill=1.0)
        action, _ = act(cfg, self.params, self.world(safe), self.discount)
        cmd = jnp.where(robot_ok, command(cfg, action, cfg.v_pref), 0.0).astype(dtype)
        info = straight_command_info(safe.robot_pose, cmd, robot_ok=robot_ok,
                                     n_pedestrians=obs.pedestrian_positions.shape[0],
                                     horizon_steps=cfg.horizon_steps, plan_dt=cfg.plan_dt)
        return cmd, DRLState(steps=state.steps + 1, action=action), info


# -- checkpoints ---------------------------------------------------------------------------------


def shipped_path() -> Path:
    """Where the shipped weights live (package data: DRLConfig()'s network at the reference's
    budget, docs/drl.md)."""
    return Path(str(resources.files("shine_jax") / "weights" / "drl.msgpack"))


def save(path: str | os.PathLike, params, config: DRLConfig, *, meta: dict | None = None
         ) -> Path:
    """Write params, the config's network fields and meta to path atomically (a temporary
    file, then a rename)."""
    return checkpoint.write_payload(path, {
        "format": FORMAT, "meta": json.dumps(meta or {}),
        "network": json.dumps(config.network_fields()),
        "params": serialization.to_state_dict(jax.tree.map(np.asarray, params)),
        "version": VERSION})


def load(path: str | os.PathLike) -> tuple[dict, dict, dict]:
    """(params, network fields, meta) of a checkpoint; CheckpointError (one line naming the
    file) when it is missing, foreign, damaged or its parameters have the wrong shapes."""
    path = Path(path)
    payload = checkpoint.read_payload(path, format=FORMAT, versions=(VERSION,), fields=_FIELDS,
                                      what="DRL checkpoint")
    try:
        network = json.loads(payload["network"])
        meta = json.loads(payload["meta"])
        config = DRLConfig(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in network.items()})
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{path}: bad network fields ({e})") from None
    template = jax.eval_shape(lambda: init_params(jax.random.PRNGKey(0), config))
    params = serialization.from_state_dict(
        template, checkpoint.restore_params(path, payload.get("params"), template))
    return params, network, meta


def load_planner(config: DRLConfig = DRLConfig(), path: str | os.PathLike | None = None
                 ) -> DRLPlanner:
    """The planner of a checkpoint: path, else config.weights, else the shipped weights. The
    checkpoint's network fields must equal the config's (one-line CheckpointError)."""
    source = path or config.weights
    if source is None:
        source = shipped_path()
        if not source.is_file():
            raise CheckpointError(f"no DRL weights shipped yet ({source}): train them with "
                                  "`shine train-drl --out FILE` and pass --set "
                                  "drl.weights=FILE")
    params, network, meta = load(source)
    mine = config.network_fields()
    for key in NETWORK_FIELDS:
        if network.get(key) != mine[key]:
            raise CheckpointError(f"{source}: trained with drl.{key}={network.get(key)}, the "
                                  f"config has {mine[key]}: set it or use another checkpoint")
    return DRLPlanner(config, params, discount=meta.get("discount"))


def describe(meta: dict[str, Any]) -> str:
    """One line about a checkpoint's training (from its meta)."""
    ev = (meta.get("history") or [{}])[-1]
    return (f"{meta.get('episodes', '?')} episodes, {meta.get('gradient_steps', '?')} gradient "
            f"steps, final evaluation success {ev.get('success_rate', float('nan')):.2f}")
