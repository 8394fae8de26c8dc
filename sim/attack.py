"""Adversarial crowds: initial conditions that make a planner collide, found by gradient.

    ctx = setup(tree, "shine", AttackConfig())     # planner, scenarios (E,), keys, box, Attack
    state = ctx.attack.init(ctx.box)
    state, out = ctx.attack.iterate(state, key, ctx.scenarios, ctx.keys, ctx.box)  # one step
    sc = ctx.attack.materialize(out.u, episode, ctx.scenarios, ctx.box)   # points -> Scenario
    found = failures(Replayer(ctx.planner, env_config, chunk=64)(sc, ctx.keys[episode]))
    save_failures("failures.npz", sc, keys=ctx.keys[episode]); load_failures("failures.npz")

`run(tree, ...)` is `shine attack` (docs/attack.md): the attack, the i.i.d. baseline of the same
box at the same evaluation budget, the validation replays, the patterns and the files.

**Variables** (``VARIABLES``, per pedestrian): start x, y (m); heading (rad, the initial
velocity's direction off the direction to the goal; it relaxes within the Social Force tau);
speed (m/s, initial); desired_speed (m/s, the Social Force v0); lane (m, the goal moved
sideways, perpendicular to the nominal walking direction: a lasting change of heading).
**Box**: the nominal sample of the scenario generator plus or minus BoxConfig's half-widths,
cut to the generator's support where it has one (corridor: the two start areas in x, the start
band |y| <= 3 m for starts and goals) and to BoxConfig.speed_range. Variables are optimised in
normalised coordinates u in [0, 1] (value = lo + u (hi - lo)); every step is clipped to the box,
so every iterate is inside it. **Prior**: a Gaussian around the nominal sample, standard
deviation prior_scale x half-width, truncated to the box: the restarts and the i.i.d. baseline
draw from it. **Plausible**: every start at least min(BoxConfig.min_robot_distance, the nominal
distance) from the robot and min(min_pedestrian_distance, the nominal distance) from every other
pedestrian; the i.i.d. draws are rejection-sampled on it (no replay is spent on an implausible
draw), the attack pays a squared-hinge penalty and never validates an implausible iterate.

**Attack** (one slot per episode, ``AttackConfig``): the energy
    U(u) = moving_margin(u) / margin_scale + prior_weight 0.5 |z|^2 + plausibility_weight pen(u)
with z the prior's standardised coordinates and moving_margin the soft minimum (temperature
margin_tau) over rows and pedestrians of the clearance |p - q| - (robot + pedestrian radius)
plus slow_weight x softplus(slow_speed - v_robot) (a collision with a standing robot is not a
failure, so the margin rises where the robot is slow), over ``horizon`` control periods of the
differentiable closed loop (``shine_sim.diff.episode_rows``: the kinematic plant, equal to the
planar MJX plant to float precision). By default (through_planner=False) the gradient flows
through the crowd and the plant with the planner's commands held (its observations are
stop_gradient): a backward pass then costs little more than the forward one; with
through_planner=True it also flows through the MPC (implicit differentiation; guidance and the
class choice pass none), 3-9 forward passes a step. Each iteration proposes one point per slot
and evaluates U and its gradient there: a restart proposes a fresh prior draw, otherwise
    u' = clip(u - eta g / max|g| + sqrt(2 eta T) xi, 0, 1)       (Langevin-type; xi ~ N(0, 1))
The proposal is accepted when finite (also when U rose: Langevin); eta grows by step_growth
after a decrease and halves after a rise, within [step_size / 8, 4 step_size]. A proposal with a
non-finite energy or gradient is rejected: the slot keeps its previous iterate and halves eta;
max_rejections in a row end the restart. The rollout of the proposal itself tells whether it
collided while the robot moved faster than moving_speed; such a plausible proposal is a
**candidate**, is sent to validation, and the slot restarts (a fresh prior draw). A slot also
restarts after restart_steps accepted points (then, with validate_margin > 0, its closest
plausible point is validated too when its minimum clearance is below it; off by default).
Everything per iteration is one jitted, vmapped pure function of (state, key) with explicit
keys: same key, same result.

**Validation**: a candidate counts only when the full closed loop (``shine_sim.env.run_batch``:
the env config's plant, planar MJX by default, the whole episode up to timeout_steps) replays it
as a collision with the robot's speed above moving_speed at the collision row.

**Patterns** (``classify``): the colliding pedestrian (nearest at the collision row), its
velocity over the last second before the collision (displacement / time) in the robot's frame
at the collision: slower than standing_speed: "standing"; within 45 degrees of the robot's
heading: "overtaking" when it is ahead of the robot (the robot runs into it from behind), else
"from_behind"; within 45 degrees of the opposite heading: "head_on"; moving to the robot's left
(it came from the right): "crossing_from_right", to its right: "crossing_from_left". The side
("left" / "right") is where the pedestrian was, relative to the robot, at the collision.

**Accounting** (``accounting``): one closed-loop evaluation is one forward episode. An attack
iteration costs, per slot, its measured time over the measured time of a forward-only rollout
of the same horizon and batch (k forward-equivalents, each counted as one closed-loop
evaluation although it is shorter than a full episode); a validation replay costs 1. The i.i.d.
baseline gets that many replays (``--iid-budget`` caps it; the cap is reported). The rate is
validated failures per 1,000 evaluations with a Wilson interval. Also reported: the same in
replay time (attack seconds / seconds of one validation replay).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from shine_sim import diff as diff_lib
from shine_sim import env as env_lib
from shine_sim.scenarios import CorridorConfig, Scenario
from shine_sim.social_force import CrowdState

from shine_jax import atomic
from shine_jax.kinds import KINDS
from shine_jax.numerics import smooth_norm

VARIABLES = ("x", "y", "heading", "speed", "desired_speed", "lane")
PATTERNS = ("head_on", "crossing_from_left", "crossing_from_right", "overtaking", "from_behind",
            "standing")
SIDES = ("left", "right")
ATTACK_PLANNERS = KINDS
FORMAT = "shine-jax failures v1"
_NV = len(VARIABLES)
_SCENARIO_FIELDS = ("robot_start", "goal", "success_x", "goal_radius", "use_success_x",
                    "switch_times", "switch_goals")
_CROWD_FIELDS = ("positions", "velocities", "goals", "desired_speed", "mask")


# -- settings ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BoxConfig:
    """The plausibility box around the nominal sample (half-widths, SI units) and its prior."""

    position_x: float = 2.0  # m
    position_y: float = 1.5  # m
    heading: float = 0.35  # rad, initial velocity direction off the direction to the goal
    speed: float = 0.4  # m/s, initial speed
    desired_speed: float = 0.4  # m/s, Social Force v0
    lane: float = 1.0  # m, the goal moved sideways
    speed_range: tuple[float, float] = (0.5, 2.0)  # m/s, both speeds (the generator's clip)
    prior_scale: float = 0.5  # prior standard deviation / half-width
    min_robot_distance: float = 2.0  # m (the corridor generator's min_separation)
    min_pedestrian_distance: float = 1.0  # m

    def __post_init__(self):
        for name in ("position_x", "position_y", "heading", "speed", "desired_speed", "lane",
                     "min_robot_distance", "min_pedestrian_distance"):
            if getattr(self, name) < 0:
                raise ValueError(f"box.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.speed_range[0] < self.speed_range[1]:
            raise ValueError(f"box.speed_range must be 0 <= lo < hi, got {self.speed_range}")
        if self.prior_scale <= 0:
            raise ValueError(f"box.prior_scale must be > 0, got {self.prior_scale}")

    def half_widths(self) -> np.ndarray:
        return np.array([self.position_x, self.position_y, self.heading, self.speed,
                         self.desired_speed, self.lane], np.float32)


@dataclasses.dataclass(frozen=True)
class AttackConfig:
    """The attack's loop and energy (SI units; u is the box's normalised coordinate)."""

    horizon: int = 400  # control periods of the differentiable rollout (20 s)
    steps: int = 30  # iterations (proposals, each one forward + backward pass) per slot
    restart_steps: int = 20  # accepted points per restart
    step_size: float = 0.1  # eta: the largest coordinate moves by eta (u units) per step
    step_growth: float = 1.25  # eta's factor after a step that lowered the energy
    max_rejections: int = 4  # non-finite proposals in a row that end a restart
    temperature: float = 0.002  # T of the Langevin noise sqrt(2 eta T) xi
    margin_tau: float = 0.3  # m, soft minimum of the clearances
    margin_scale: float = 0.1  # m per unit of energy
    slow_speed: float = 0.3  # m/s: the moving margin rises below it
    slow_weight: float = 1.0  # m per m/s
    prior_weight: float = 1.0
    plausibility_weight: float = 100.0  # per m^2 of squared hinge, over (0.1 m)^2
    moving_speed: float = 0.1  # m/s: a failure's robot speed at the collision row
    standing_speed: float = 0.2  # m/s: slower colliding pedestrians are "standing"
    validate_margin: float = -1.0  # m: a restart's closest point below it is validated too
    through_planner: bool = False  # True: the gradient also flows through the planner's MPC
    box: BoxConfig = BoxConfig()  # the plausibility box and its prior

    def __post_init__(self):
        for name in ("horizon", "steps", "restart_steps", "max_rejections"):
            if getattr(self, name) < 1:
                raise ValueError(f"attack {name} must be >= 1, got {getattr(self, name)}")
        for name in ("step_size", "margin_tau", "margin_scale"):
            if getattr(self, name) <= 0:
                raise ValueError(f"attack {name} must be > 0, got {getattr(self, name)}")
        if self.temperature < 0:
            raise ValueError(f"attack temperature must be >= 0, got {self.temperature}")


# -- the box -----------------------------------------------------------------------------------


@struct.dataclass
class Box:
    """Per episode (leading axis E) and pedestrian: lo, hi, nominal (E, P, 6) in VARIABLES'
    order; u0, sigma (E, P, 6) the prior's centre and standard deviation in u; crowd: the
    nominal CrowdState; robot_xy (E, 2); y_limits (E, 2) (+-inf: none)."""

    lo: jax.Array
    hi: jax.Array
    nominal: jax.Array
    u0: jax.Array
    sigma: jax.Array
    crowd: CrowdState
    robot_xy: jax.Array
    y_limits: jax.Array


def support(name: str) -> dict[str, tuple[float, float]]:
    """The generator's support of a scenario: {"forward_x", "backward_x", "y"} for the corridor
    (its start areas; y also bounds the goals), {} for the others."""
    if name == "corridor":
        c = CorridorConfig()
        return {"forward_x": tuple(c.forward_x), "backward_x": tuple(c.backward_x),
                "y": tuple(c.start_y)}
    return {}


def make_box(scenarios: Scenario, name: str, config: BoxConfig = BoxConfig()) -> Box:
    """The box of every episode of a batched Scenario (E,) of scenario `name`."""
    crowd = jax.tree.map(np.asarray, scenarios.crowd)
    pos, vel, goals = crowd.positions, crowd.velocities, crowd.goals
    mask = np.asarray(crowd.mask, bool)
    e, p = mask.shape
    speed = np.sqrt(np.sum(vel * vel, -1))
    nominal = np.stack([pos[..., 0], pos[..., 1], np.zeros_like(speed), speed,
                        crowd.desired_speed, np.zeros_like(speed)], -1).astype(np.float32)
    hw = np.broadcast_to(config.half_widths(), (e, p, _NV))
    lo, hi = nominal - hw, nominal + hw
    for i in (3, 4):
        lo[..., i] = np.maximum(lo[..., i], config.speed_range[0])
        hi[..., i] = np.minimum(hi[..., i], config.speed_range[1])
    sup = support(name)
    y_limits = np.tile(np.array([-np.inf, np.inf], np.float32), (e, 1))
    if sup:
        forward = goals[..., 0] > pos[..., 0]
        fx, bx = sup["forward_x"], sup["backward_x"]
        lo[..., 0] = np.maximum(lo[..., 0], np.where(forward, fx[0], bx[0]))
        hi[..., 0] = np.minimum(hi[..., 0], np.where(forward, fx[1], bx[1]))
        lo[..., 1] = np.maximum(lo[..., 1], sup["y"][0])
        hi[..., 1] = np.minimum(hi[..., 1], sup["y"][1])
        y_limits[:] = sup["y"]
    # The nominal sample always lies inside (the generator may clip beyond a support edge).
    lo = np.minimum(lo, nominal)
    hi = np.maximum(hi, nominal)
    lo = np.where(mask[..., None], lo, nominal)
    hi = np.where(mask[..., None], hi, nominal)
    width = hi - lo
    wide = width > 0
    u0 = np.where(wide, (nominal - lo) / np.where(wide, width, 1.0), 0.5)
    sigma = np.where(wide, config.prior_scale * hw / np.where(wide, width, 1.0), 1.0)
    f = lambda x: jnp.asarray(x, jnp.float32)
    return Box(lo=f(lo), hi=f(hi), nominal=f(nominal), u0=f(u0), sigma=f(sigma),
               crowd=scenarios.crowd, robot_xy=f(np.asarray(scenarios.robot_start)[:, :2]),
               y_limits=f(y_limits))


def values(u: jax.Array, box: Box) -> jax.Array:
    """Variable values (.., P, 6) of normalised coordinates u for one episode's box."""
    return box.lo + jnp.clip(u, 0.0, 1.0) * (box.hi - box.lo)


def _unit(v):
    return v / smooth_norm(v, 1e-12)[..., None]


def to_crowd(x: jax.Array, nominal: CrowdState, y_limits: jax.Array) -> CrowdState:
    """The initial CrowdState of variable values x (P, 6) (one episode; masked slots keep the
    nominal state)."""
    pos = x[:, :2]
    d_nom = _unit(nominal.goals - nominal.positions)
    perp = jnp.stack([-d_nom[:, 1], d_nom[:, 0]], -1)
    goals = nominal.goals + x[:, 5:6] * perp
    goals = goals.at[:, 1].set(jnp.clip(goals[:, 1], y_limits[0], y_limits[1]))
    e = _unit(goals - pos)
    psi = jnp.arctan2(e[:, 1], e[:, 0]) + x[:, 2]
    vel = x[:, 3:4] * jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1)
    m = nominal.mask
    return nominal.replace(
        positions=jnp.where(m[:, None], pos, nominal.positions),
        velocities=jnp.where(m[:, None], vel, nominal.velocities),
        goals=jnp.where(m[:, None], goals, nominal.goals),
        desired_speed=jnp.where(m, x[:, 4], nominal.desired_speed))


def separation_violations(crowd: CrowdState, robot_xy: jax.Array, nominal: CrowdState,
                          config: BoxConfig) -> tuple[jax.Array, jax.Array]:
    """(robot (P,), pedestrians (P, P)) metres by which the starts are closer than plausible
    (0 where not; the nominal distances lower the thresholds where they are smaller)."""
    m = crowd.mask
    d_r = smooth_norm(crowd.positions - robot_xy, 1e-12)
    n_r = smooth_norm(nominal.positions - robot_xy, 1e-12)
    v_r = jnp.where(m, jax.nn.relu(jnp.minimum(config.min_robot_distance, n_r) - d_r), 0.0)
    diff = crowd.positions[:, None] - crowd.positions[None]
    nd = nominal.positions[:, None] - nominal.positions[None]
    d_p, n_p = smooth_norm(diff, 1e-12), smooth_norm(nd, 1e-12)
    pair = m[:, None] & m[None] & ~jnp.eye(m.shape[0], dtype=bool)
    v_p = jnp.where(pair, jax.nn.relu(jnp.minimum(config.min_pedestrian_distance, n_p) - d_p),
                    0.0)
    return v_r, v_p


def plausible(crowd: CrowdState, robot_xy, nominal: CrowdState, config: BoxConfig,
              tol: float = 1e-4) -> jax.Array:
    """() bool: no separation violation beyond tol (m)."""
    v_r, v_p = separation_violations(crowd, robot_xy, nominal, config)
    return (jnp.max(v_r, initial=0.0) <= tol) & (jnp.max(v_p, initial=0.0) <= tol)


def sample_prior(key: jax.Array, box: Box) -> jax.Array:
    """u (P, 6) from the prior truncated to the box (one episode's box)."""
    lower = (0.0 - box.u0) / box.sigma
    upper = (1.0 - box.u0) / box.sigma
    z = jax.random.truncated_normal(key, lower, upper, box.u0.shape, jnp.float32)
    return jnp.clip(box.u0 + box.sigma * z, 0.0, 1.0)


def sample_plausible(key: jax.Array, box: Box, config: BoxConfig, tries: int = 16
                     ) -> tuple[jax.Array, jax.Array]:
    """(u (P, 6), found ()): the first plausible of `tries` prior draws (rejection sampling);
    found False when none was (u is then the last draw)."""
    us = jax.vmap(lambda k: sample_prior(k, box))(jax.random.split(key, tries))
    ok = jax.vmap(lambda u: plausible(to_crowd(values(u, box), box.crowd, box.y_limits),
                                      box.robot_xy, box.crowd, config))(us)
    pick = jnp.where(jnp.any(ok), jnp.argmax(ok), tries - 1)
    return us[pick], jnp.any(ok)


def take(tree, index):
    """tree with every leaf indexed by index along its leading axis."""
    return jax.tree.map(lambda x: x[index], tree)


# -- the attack ---------------------------------------------------------------------------------


@struct.dataclass
class SlotState:
    """Per slot (leading axis B): the accepted iterate u and its gradient g (B, P, 6) and
    energy; fresh: the next proposal is a prior draw; age: accepted points of this restart;
    eta: step size; fails: non-finite proposals in a row;
    best_u, best_clear: the closest plausible point of this restart and its hard minimum
    clearance (m); counters of rejected proposals and restarts."""

    u: jax.Array
    g: jax.Array
    energy: jax.Array
    fresh: jax.Array
    age: jax.Array
    eta: jax.Array
    fails: jax.Array
    best_u: jax.Array
    best_clear: jax.Array
    rejected: jax.Array
    restarts: jax.Array


@struct.dataclass
class Terms:
    """One proposal's rollout: moving margin and hard minimum clearance (m), collided,
    collided_moving (robot faster than moving_speed at the collision row), plausible, prior."""

    margin: jax.Array
    min_clearance: jax.Array
    collided: jax.Array
    collided_moving: jax.Array
    plausible: jax.Array
    prior: jax.Array


@struct.dataclass
class IterationOutput:
    """Per slot: emitted (0 none, 1 a candidate, 2 a restart's closest point) and its u
    (B, P, 6); the proposal's energy, terms, finite, accepted."""

    emitted: jax.Array
    u: jax.Array
    energy: jax.Array
    terms: Terms
    finite: jax.Array
    accepted: jax.Array


class _Detached:
    """A planner whose observations pass no gradient (AttackConfig.through_planner=False)."""

    def __init__(self, planner):
        self.planner = planner

    def init(self, observation, key=None):
        return self.planner.init(jax.lax.stop_gradient(observation), key)

    def step(self, state, observation):
        return self.planner.step(state, jax.lax.stop_gradient(observation))


def moving_terms(rows, scenario: Scenario, env_config: env_lib.EnvConfig,
                 config: AttackConfig):
    """(moving margin, hard min clearance, collided, collided_moving) of episode rows
    (``shine_sim.diff.episode_rows``)."""
    pose, vel, peds, active, collided, _ = rows
    dtype = pose.dtype
    ran = active[1:]  # row t + 1 was produced by a running step
    gap = smooth_norm(pose[1:, None, :2] - peds[1:], 1e-12) - env_config.collision_distance
    v = vel[1:, 0]
    s = 0.05
    slow = s * jax.nn.softplus((config.slow_speed - jnp.abs(v)) / s)
    counted = ran[:, None] & scenario.crowd.mask[None, :]
    tau = config.margin_tau
    g = gap + config.slow_weight * slow[:, None]
    logits = jnp.where(counted, -g / tau, -jnp.inf).reshape(-1)
    logits = jnp.concatenate([logits, jnp.full((1,), -10.0 / tau, dtype)])
    margin = -tau * jax.nn.logsumexp(logits)
    hard = jnp.min(jnp.where(counted, gap, 10.0))
    last = jnp.maximum(jnp.sum(active.astype(jnp.int32)) - 1, 0)
    moving = jnp.abs(vel[last, 0]) > config.moving_speed
    return margin, hard, collided, collided & moving


def propose(s: SlotState, key: jax.Array, box: Box, config: AttackConfig) -> jax.Array:
    """One slot's proposal: a prior draw where fresh, else the normalised Langevin step
    clip(u - eta g / max|g| + sqrt(2 eta T) xi, 0, 1) (inside the box by construction)."""
    k_prior, k_noise = jax.random.split(key)
    fresh_u = sample_prior(k_prior, box)
    direction = s.g / jnp.maximum(jnp.max(jnp.abs(s.g)), 1e-12)
    noise = jnp.sqrt(2.0 * s.eta * config.temperature) * jax.random.normal(
        k_noise, s.u.shape, s.u.dtype)
    stepped = jnp.clip(s.u - s.eta * direction + noise, 0.0, 1.0)
    return jnp.where(s.fresh, fresh_u, stepped)


def update(s: SlotState, x: jax.Array, total: jax.Array, terms: Terms, g: jax.Array,
           config: AttackConfig) -> tuple[SlotState, IterationOutput]:
    """One slot's state after evaluating proposal x (energy total, terms, gradient g).

    A non-finite proposal is rejected: the previous iterate (and its gradient and energy) is
    kept and eta halved; max_rejections in a row end the restart. A finite one is accepted
    (Langevin: also when the energy rose); eta grows by step_growth after a decrease of the
    energy and shrinks by half after an increase (within [step_size / 8, 4 step_size]). A
    plausible proposal that collided while the robot moved is emitted (1) and the slot restarts;
    a restart that ends otherwise (restart_steps accepted points, or the rejections) emits its
    closest plausible point (2) when closer than validate_margin."""
    finite = jnp.isfinite(total) & jnp.all(jnp.isfinite(g)) & jnp.isfinite(terms.margin)
    candidate = finite & terms.collided_moving & terms.plausible
    u = jnp.where(finite, x, s.u)
    g = jnp.where(finite, g, s.g)
    energy = jnp.where(finite, total, s.energy)
    lo, hi = config.step_size / 8, 4.0 * config.step_size
    adapted = jnp.clip(jnp.where(total < s.energy, s.eta * config.step_growth, s.eta * 0.5),
                       lo, hi)
    eta = jnp.where(s.fresh, config.step_size, jnp.where(finite, adapted, s.eta * 0.5))
    age = jnp.where(s.fresh, 0, s.age) + finite.astype(jnp.int32)
    fails = jnp.where(finite, 0, s.fails + 1)
    base_clear = jnp.where(s.fresh, jnp.inf, s.best_clear)
    base_u = jnp.where(s.fresh, x, s.best_u)
    better = finite & terms.plausible & (terms.min_clearance < base_clear)
    best_clear = jnp.where(better, terms.min_clearance, base_clear)
    best_u = jnp.where(better, x, base_u)
    started = ~s.fresh | finite  # a restart whose first draw failed has not started
    end = started & (candidate | (age >= config.restart_steps)
                     | (fails >= config.max_rejections))
    close = end & ~candidate & (best_clear < config.validate_margin)
    emitted = jnp.where(candidate, 1, jnp.where(close, 2, 0)).astype(jnp.int32)
    new = SlotState(u=u, g=g, energy=energy, fresh=end | (s.fresh & ~finite), age=age,
                    eta=eta, fails=jnp.where(end, 0, fails), best_u=best_u,
                    best_clear=best_clear, rejected=s.rejected + (~finite).astype(jnp.int32),
                    restarts=s.restarts + end.astype(jnp.int32))
    return new, IterationOutput(emitted=emitted, u=jnp.where(candidate, x, best_u),
                                energy=total, terms=terms, finite=finite, accepted=finite)


def init_slots(box: Box, config: AttackConfig) -> SlotState:
    """Every slot fresh (its first proposal is a prior draw)."""
    e, p = box.lo.shape[:2]
    z = jnp.zeros((e, p, _NV), jnp.float32)
    zi = jnp.zeros((e,), jnp.int32)
    return SlotState(u=box.u0, g=z, energy=jnp.full((e,), jnp.inf, jnp.float32),
                     fresh=jnp.ones((e,), bool), age=zi,
                     eta=jnp.full((e,), config.step_size, jnp.float32), fails=zi,
                     best_u=box.u0, best_clear=jnp.full((e,), jnp.inf, jnp.float32),
                     rejected=zi, restarts=zi)


class Attack:
    """The attack's jitted pure functions for one planner, env config and settings.

    iterate(state, key, scenarios, planner_keys, box) -> (state, IterationOutput): one
    proposal per slot (slot b attacks episode b of the batch); init(box) -> SlotState;
    forward(u, scenarios, planner_keys, box) -> (energy, Terms) without the gradient (the
    accounting's forward pass); materialize(u, episode, scenarios, box) -> Scenario batch.
    """

    def __init__(self, planner, env_config: env_lib.EnvConfig,
                 config: AttackConfig = AttackConfig()):
        self.planner = planner
        self.config = config
        self.box_config = box_config = config.box
        self.env_config = dataclasses.replace(env_config, plant="kinematic", early_exit=False)
        self.diff = diff_lib.DiffConfig(steps=config.horizon, window=0,
                                        temperature=config.margin_tau)
        rollout_planner = planner if config.through_planner else _Detached(planner)
        cfg, bcfg, ecfg, dcfg = config, box_config, self.env_config, self.diff

        def energy(u, scenario, pkey, box):
            crowd = to_crowd(values(u, box), box.crowd, box.y_limits)
            sc = scenario.replace(crowd=crowd)
            rows = diff_lib.episode_rows(rollout_planner, sc, ecfg, pkey, dcfg)
            margin, hard, collided, moving = moving_terms(rows, sc, ecfg, cfg)
            wide = box.hi > box.lo
            z = jnp.where(wide, (u - box.u0) / box.sigma, 0.0)
            prior = 0.5 * jnp.sum(z * z)
            v_r, v_p = separation_violations(crowd, box.robot_xy, box.crowd, bcfg)
            penalty = (jnp.sum(v_r**2) + 0.5 * jnp.sum(v_p**2)) / 0.01
            ok = (jnp.max(v_r, initial=0.0) <= 1e-4) & (jnp.max(v_p, initial=0.0) <= 1e-4)
            total = (margin / cfg.margin_scale + cfg.prior_weight * prior
                     + cfg.plausibility_weight * penalty)
            return total, Terms(margin=margin, min_clearance=hard, collided=collided,
                                collided_moving=moving, plausible=ok, prior=prior)

        grad = jax.value_and_grad(energy, has_aux=True)

        def slot(s: SlotState, key, scenario, pkey, box):
            x = propose(s, key, box, cfg)
            (total, terms), g = grad(x, scenario, pkey, box)
            return update(s, x, total, terms, g, cfg)

        def iterate(state, key, scenarios, pkeys, box):
            n = state.u.shape[0]
            return jax.vmap(slot)(state, jax.random.split(key, n), scenarios, pkeys, box)

        def forward(u, scenarios, pkeys, box):
            return jax.vmap(energy)(u, scenarios, pkeys, box)

        def materialize(u, episode, scenarios, box):
            sc, bx = take(scenarios, episode), take(box, episode)
            crowd = jax.vmap(lambda uu, b: to_crowd(values(uu, b), b.crowd, b.y_limits))(u, bx)
            return sc.replace(crowd=crowd)

        self.iterate = jax.jit(iterate)
        self.forward = jax.jit(forward)
        self.materialize = jax.jit(materialize)
        self.energy = energy

    def init(self, box: Box) -> SlotState:
        """Every slot fresh (its first proposal is a prior draw)."""
        return init_slots(box, self.config)

    def compiled(self, scenarios: Scenario, pkeys: jax.Array, box: Box):
        """(iterate, forward, compile seconds of each): compiled ahead of time for these
        shapes, once per Attack (later calls return the same executables)."""
        shapes = jax.tree.map(lambda x: (x.shape, x.dtype), (scenarios, pkeys, box))
        if getattr(self, "_compiled", None) is None or self._compiled[0] != shapes:
            state = self.init(box)
            t0 = time.time()
            it = self.iterate.lower(state, jax.random.PRNGKey(0), scenarios, pkeys,
                                    box).compile()
            t1 = time.time()
            fw = self.forward.lower(state.u, scenarios, pkeys, box).compile()
            self._compiled = (shapes, it, fw, t1 - t0, time.time() - t1)
        return self._compiled[1:]


# -- validation and patterns --------------------------------------------------------------------


def classify(ped_velocity, robot_heading, rel_position, standing_speed: float = 0.2
             ) -> tuple[np.ndarray, np.ndarray]:
    """(pattern index into PATTERNS, side index into SIDES) of colliding pedestrians.

    ped_velocity (..., 2) world frame (m/s, e.g. over the last second); robot_heading (...)
    rad; rel_position (..., 2) pedestrian minus robot, world frame (m)."""
    vel = np.asarray(ped_velocity, np.float64)
    psi = np.asarray(robot_heading, np.float64)
    rel = np.asarray(rel_position, np.float64)
    c, s = np.cos(psi), np.sin(psi)
    to_robot = lambda v: np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]],
                                  -1)
    v_r, p_r = to_robot(vel), to_robot(rel)
    speed = np.sqrt(np.sum(v_r * v_r, -1))
    phi = np.degrees(np.arctan2(v_r[..., 1], v_r[..., 0]))
    pattern = np.where(
        speed < standing_speed, 5,
        np.where(np.abs(phi) >= 135.0, 0,
                 np.where(np.abs(phi) <= 45.0, np.where(p_r[..., 0] >= 0.0, 3, 4),
                          np.where(phi > 0.0, 2, 1))))
    side = np.where(p_r[..., 1] >= 0.0, 0, 1)
    return pattern.astype(np.int32), side.astype(np.int32)


def failures(traj, *, moving_speed: float = 0.1, standing_speed: float = 0.2,
             dt: float = 0.05, window: float = 1.0) -> dict[str, np.ndarray]:
    """Per episode of a batched numpy Trajectory: failure (collided with the robot faster than
    moving_speed at the collision row), speed there, the colliding pedestrian, its pattern and
    side (``classify`` on its velocity over the last `window` s), end_step."""
    end = np.asarray(traj.end_step)
    n = end.shape[0]
    rows = np.arange(n)
    pose = np.asarray(traj.robot_pose)
    peds = np.asarray(traj.pedestrian_positions)
    mask = np.asarray(traj.pedestrian_mask, bool)
    speed = np.abs(np.asarray(traj.robot_velocity)[rows, end, 0])
    collided = np.asarray(traj.collided, bool)
    at = pose[rows, end]
    d = np.sqrt(np.sum((peds[rows, end] - at[:, None, :2]) ** 2, -1))
    who = np.argmin(np.where(mask, d, np.inf), -1)
    back = np.maximum(end - int(round(window / dt)), 0)
    span = np.maximum(end - back, 1) * dt
    vel = (peds[rows, end, who] - peds[rows, back, who]) / span[:, None]
    rel = peds[rows, end, who] - at[:, :2]
    pattern, side = classify(vel, at[:, 2], rel, standing_speed)
    return {"failure": collided & (speed > moving_speed), "collided": collided,
            "speed": speed, "pedestrian": who.astype(np.int32), "pattern": pattern,
            "side": side, "end_step": end.astype(np.int32)}


class Replayer:
    """The full closed loop: ``env.run_batch`` compiled once for chunks of `chunk` episodes
    (the last one padded); call(scenarios, keys) -> numpy Trajectory (n,). seconds, episodes:
    replay time after compilation and the episodes it covered (padding included)."""

    def __init__(self, planner, env_config: env_lib.EnvConfig, chunk: int):
        self.planner, self.env_config, self.chunk = planner, env_config, chunk
        self._compiled = None
        self.seconds = 0.0  # replay time after compilation
        self.episodes = 0  # episodes replayed (padding included)
        self.compile_seconds = 0.0

    def prepare(self, scenarios: Scenario, keys: jax.Array) -> None:
        """Compile for chunks shaped like (scenarios, keys)'s first episodes (once)."""
        if self._compiled is None:
            idx = np.resize(np.arange(keys.shape[0]), self.chunk)
            t0 = time.time()
            self._compiled = env_lib.compile_batch(self.planner, take(scenarios, idx),
                                                   self.env_config, keys[idx])
            self.compile_seconds = time.time() - t0

    def __call__(self, scenarios: Scenario, keys: jax.Array):
        n = keys.shape[0]
        parts = []
        for lo in range(0, n, self.chunk):
            idx = np.resize(np.arange(lo, min(lo + self.chunk, n)), self.chunk)
            sc, ks = take(scenarios, idx), keys[idx]
            self.prepare(sc, ks)
            t0 = time.time()
            traj = jax.tree.map(np.asarray, jax.block_until_ready(self._compiled(sc, ks)))
            self.seconds += time.time() - t0
            self.episodes += self.chunk
            parts.append(take(traj, slice(0, min(self.chunk, n - lo))))
        return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)

    @property
    def seconds_per_episode(self) -> float:
        return self.seconds / max(self.episodes, 1)


# -- files --------------------------------------------------------------------------------------


def save_failures(path: str | os.PathLike, scenarios: Scenario, *, keys=None,
                  info: dict[str, Any] | None = None, meta: dict[str, Any] | None = None) -> Path:
    """Write a batched Scenario (N,) and its planner keys (N, 2) as an .npz that
    ``load_failures`` reads (and `shine bench --scenarios` replays); info: per-failure arrays
    (N, ...) stored under "info.NAME"; meta: JSON-able settings. Atomic (a temporary file, then
    a rename)."""
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT)}
    for name in _SCENARIO_FIELDS:
        arrays[name] = np.asarray(getattr(scenarios, name))
    for name in _CROWD_FIELDS:
        arrays[f"crowd.{name}"] = np.asarray(getattr(scenarios.crowd, name))
    n = arrays["robot_start"].shape[0] if arrays["robot_start"].ndim == 2 else None
    if n is None:
        raise ValueError("save_failures needs a batched Scenario (a leading axis)")
    arrays["walls"] = np.asarray(scenarios.walls, np.float64).reshape(-1, 4)
    if keys is not None:
        arrays["keys"] = np.asarray(keys, np.uint32).reshape(-1, 2)
    for name, value in (info or {}).items():
        arrays[f"info.{name}"] = np.asarray(value)
    arrays["meta"] = np.array(json.dumps(meta or {}, default=str))
    return atomic.write_with(path, lambda f: np.savez(f, **arrays), binary=True)


def _read(path) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"failures file {path}: not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"failures file {path}: not a readable .npz ({msg})") from None
    if "format" not in data or str(data["format"]) != FORMAT:
        raise ValueError(f"failures file {path}: not a {FORMAT!r} file (no 'format' entry)")
    missing = [k for k in (*_SCENARIO_FIELDS, *(f"crowd.{c}" for c in _CROWD_FIELDS), "walls")
               if k not in data]
    if missing:
        raise ValueError(f"failures file {path}: missing {', '.join(missing)}")
    n = data["robot_start"].shape[0] if data["robot_start"].ndim == 2 else -1
    shapes = {"robot_start": (n, 3), "goal": (n, 2), "success_x": (n,), "goal_radius": (n,),
              "use_success_x": (n,)}
    for k, shape in shapes.items():
        if data[k].shape != shape:
            raise ValueError(f"failures file {path}: {k} has shape {data[k].shape}, expected "
                             f"{shape}")
    p = data["crowd.mask"].shape[-1] if data["crowd.mask"].ndim == 2 else -1
    for k, shape in (("crowd.positions", (n, p, 2)), ("crowd.velocities", (n, p, 2)),
                     ("crowd.goals", (n, p, 2)), ("crowd.desired_speed", (n, p)),
                     ("crowd.mask", (n, p))):
        if data[k].shape != shape:
            raise ValueError(f"failures file {path}: {k} has shape {data[k].shape}, expected "
                             f"{shape}")
    if "keys" in data and data["keys"].shape != (n, 2):
        raise ValueError(f"failures file {path}: keys has shape {data['keys'].shape}, "
                         f"expected {(n, 2)}")
    for k, v in data.items():
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            raise ValueError(f"failures file {path}: {k} has non-finite values")
    return data


def load_failures(path: str | os.PathLike) -> Scenario:
    """The batched Scenario (N,) of a file written by ``save_failures``. A missing, unreadable
    or malformed file raises a one-line ValueError naming it."""
    data = _read(path)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    crowd = CrowdState(positions=f32(data["crowd.positions"]),
                       velocities=f32(data["crowd.velocities"]),
                       goals=f32(data["crowd.goals"]),
                       desired_speed=f32(data["crowd.desired_speed"]),
                       mask=jnp.asarray(data["crowd.mask"], bool))
    walls = tuple(tuple(float(c) for c in w) for w in data["walls"].reshape(-1, 4))
    return Scenario(robot_start=f32(data["robot_start"]), goal=f32(data["goal"]),
                    success_x=f32(data["success_x"]), goal_radius=f32(data["goal_radius"]),
                    use_success_x=jnp.asarray(data["use_success_x"], bool), crowd=crowd,
                    switch_times=f32(data["switch_times"]),
                    switch_goals=f32(data["switch_goals"]), walls=walls)


def load_failure_keys(path: str | os.PathLike) -> jax.Array | None:
    """The planner keys (N, 2) uint32 stored with the failures (None if the file has none)."""
    data = _read(path)
    return jnp.asarray(data["keys"], jnp.uint32) if "keys" in data else None


def load_failure_info(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """(per-failure info arrays {NAME: (N, ...)}, meta dict) of a failures file."""
    data = _read(path)
    info = {k[5:]: v for k, v in data.items() if k.startswith("info.")}
    return info, json.loads(str(data["meta"])) if "meta" in data else {}


# -- rates ----------------------------------------------------------------------------------------


def rate(k: int, n: float) -> dict[str, Any]:
    """k failures in n evaluations: per 1,000 with the Wilson 95% interval (n rounded)."""
    from shine_sim.stats import wilson_interval

    m = max(int(round(n)), 0)
    lo, hi = wilson_interval(int(k), m) if m > 0 else (math.nan, math.nan)
    per = 1000.0 * k / n if n > 0 else math.nan
    return {"failures": int(k), "evaluations": float(n), "per_1000": per,
            "per_1000_interval": [1000.0 * lo, 1000.0 * hi]}


def pattern_counts(pattern: np.ndarray, side: np.ndarray) -> dict[str, Any]:
    """{"approach": {PATTERN: n}, "side": {SIDE: n}, "combined": {"PATTERN/SIDE": n}}."""
    pattern, side = np.asarray(pattern, int), np.asarray(side, int)
    return {"approach": {p: int(np.sum(pattern == i)) for i, p in enumerate(PATTERNS)},
            "side": {s: int(np.sum(side == i)) for i, s in enumerate(SIDES)},
            "combined": {f"{p}/{s}": int(np.sum((pattern == i) & (side == j)))
                         for i, p in enumerate(PATTERNS) for j, s in enumerate(SIDES)
                         if np.any((pattern == i) & (side == j))}}


def distinct(episode, pedestrian, pattern) -> int:
    """Distinct failures: different (episode, colliding pedestrian, pattern) triples."""
    return len(set(zip(np.asarray(episode).tolist(), np.asarray(pedestrian).tolist(),
                       np.asarray(pattern).tolist(), strict=True)))


def compare(attack_found: dict, attack_evals: float, iid_found: dict, iid_evals: float,
            factor: float = 5.0) -> dict[str, Any]:
    """Per pattern: both rates per 1,000, the ratio, and whether the attack's rate is >= factor
    x the i.i.d. one (point estimates; "conservative": the attack's Wilson lower bound against
    the i.i.d. point rate, or against 1 failure when it found none)."""
    out = {}
    for i, p in enumerate(PATTERNS):
        ka, ki = int(np.sum(attack_found["pattern"] == i)), int(np.sum(iid_found["pattern"] == i))
        ra, ri = rate(ka, attack_evals), rate(ki, iid_evals)
        ratio = ra["per_1000"] / ri["per_1000"] if ki > 0 else (math.inf if ka > 0 else math.nan)
        floor = 1000.0 * max(ki, 1) / iid_evals if iid_evals > 0 else math.nan
        out[p] = {"attack": ra, "iid": ri, "ratio": ratio,
                  "meets_point": bool(ka > 0 and ratio >= factor),
                  "meets_conservative": bool(ra["per_1000_interval"][0] >= factor * floor)}
    return out


# -- the figure -----------------------------------------------------------------------------------


def failures_figure(trajs: list, labels: list[str], who: list[int], path, walls=(),
                    dt: float = 0.05) -> str:
    """A few validated failures, one row each: the robot's path (coloured by time), every
    pedestrian faint (a dot at its start), the colliding one in red, the collision marked."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle
    from shine_sim import figures

    n = max(len(trajs), 1)
    fig = figures._new_figure(12.0, 0.8 + 2.6 * n)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    if not trajs:
        axes[0].text(0.5, 0.5, "no validated failures", ha="center", va="center")
        axes[0].set_axis_off()
        return figures._save(fig, path)
    for ax, traj, label, p in zip(axes, trajs, labels, who, strict=False):
        end = int(traj.end_step)
        pose = np.asarray(traj.robot_pose)[: end + 1]
        peds = np.asarray(traj.pedestrian_positions)[: end + 1]
        mask = np.asarray(traj.pedestrian_mask, bool)
        for x0, y0, x1, y1 in walls:
            ax.plot([x0, x1], [y0, y1], color="k", lw=2)
        for i in np.flatnonzero(mask):
            red = i == p
            ax.plot(peds[:, i, 0], peds[:, i, 1], color="tab:red" if red else "0.5",
                    lw=1.6 if red else 0.8, alpha=1.0 if red else 0.4)
            ax.plot(peds[0, i, 0], peds[0, i, 1], "o", color="tab:red" if red else "0.5",
                    ms=3, alpha=0.8)  # the start
        xy = pose[:, :2]
        if len(xy) > 1:
            segs = np.stack([xy[:-1], xy[1:]], 1)
            lc = LineCollection(segs, cmap="viridis", linewidths=2.0)
            lc.set_array(np.arange(len(xy) - 1) * dt)
            ax.add_collection(lc)
        ax.add_patch(Circle(tuple(xy[-1]), 0.325, fill=False, color="tab:blue"))
        ax.add_patch(Circle(tuple(peds[-1, p]), 0.2, fill=False, color="tab:red"))
        ax.plot(xy[-1, 0], xy[-1, 1], "X", color="tab:red", ms=9)
        ax.set_title(f"{label} (t = {end * dt:.2f} s)", fontsize=10)
        ax.set_aspect("equal")
        if walls:
            xs = [w[0] for w in walls] + [w[2] for w in walls]
            ys = [w[1] for w in walls] + [w[3] for w in walls]
            ax.set_xlim(min(xs) - 0.5, max(xs) + 0.5)
            ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
        else:
            pts = np.concatenate([xy, peds[:, p]])
            lo, hi = pts.min(0), pts.max(0)
            ax.set_xlim(lo[0] - 2, hi[0] + 2)
            ax.set_ylim(lo[1] - 2, hi[1] + 2)
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m)")
    return figures._save(fig, path)


# -- the command ----------------------------------------------------------------------------------


def planner_keys(seed: int, n: int) -> jax.Array:
    """The planner keys of episodes 0..n-1 (those `shine bench` gives the same episodes)."""
    from shine_sim.scenarios import episode_keys

    return jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1), n)


def _numpy_tree(tree):
    return jax.tree.map(np.asarray, tree)


@dataclasses.dataclass
class Setup:
    """What one attack run is made of: the planner object, the nominal scenarios (E,), their
    planner keys (E, 2), the box and the Attack (its jitted functions)."""

    planner_name: str
    planner: Any
    scenarios: Scenario
    keys: jax.Array
    box: Box
    attack: Attack


def setup(tree, planner: str = "shine", config: AttackConfig = AttackConfig(),
          weights: str | None = None) -> Setup:
    """The Setup of a resolved config tree (scenario, episodes, seed, n_peds, env, planner):
    the planner as `shine bench` builds it (shine: the shipped all-scene network, or
    `weights`), episode e of (scenario, seed) and its `shine bench` planner key."""
    from shine_sim import bench

    if planner not in ATTACK_PLANNERS:
        raise ValueError(f"unknown planner {planner!r} for the attack; choose from "
                         f"{','.join(ATTACK_PLANNERS)}")
    robot = bench.make_planner(planner, tree.planner, weights=weights)
    scenarios = env_lib.make_scenarios(tree.scenario, tree.seed, tree.episodes, tree.n_peds,
                                       layout=tree.layout)
    box = make_box(scenarios, tree.scenario, config.box)
    return Setup(planner, robot, scenarios, planner_keys(tree.seed, tree.episodes), box,
                 Attack(robot, tree.env, config))


def _bar(progress: bool, total: int, desc: str, unit: str):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc)


def attack_loop(ctx: Setup, key: jax.Array, progress: bool = False) -> dict[str, Any]:
    """config.steps iterations of every slot (compiled ahead of time; compile time is kept
    apart): the emitted points (episode, u, kind, iteration), counters and timings, and the
    measured forward pass of the same batch (forward-equivalents per iteration)."""
    atk, sc, pk, box = ctx.attack, ctx.scenarios, ctx.keys, ctx.box
    steps = atk.config.steps
    state = atk.init(box)
    iterate, forward, compile_iterate, compile_forward = atk.compiled(sc, pk, box)
    jax.block_until_ready(forward(state.u, sc, pk, box))  # warm
    times = []
    for _ in range(2):  # the faster of two: k errs on the attack's expensive side
        t0 = time.time()
        jax.block_until_ready(forward(state.u, sc, pk, box))
        times.append(time.time() - t0)
    forward_s = min(times)
    episode, us, kind, when = [], [], [], []
    iter_s, finite_n, moving_n = [], 0, 0
    bar = _bar(progress, steps, f"attack {ctx.planner_name}", "step")
    for it in range(steps):
        t0 = time.time()
        state, o = iterate(state, jax.random.fold_in(key, it), sc, pk, box)
        o = _numpy_tree(jax.block_until_ready(o))
        iter_s.append(time.time() - t0)
        finite_n += int(o.finite.sum())
        moving_n += int((o.terms.collided_moving & o.finite).sum())
        hit = np.flatnonzero(o.emitted > 0)
        episode += hit.tolist()
        us += list(o.u[hit])
        kind += o.emitted[hit].tolist()
        when += [it] * len(hit)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(candidates=len(episode),
                            clearance=f"{float(np.median(o.terms.min_clearance)):.2f}")
    if bar is not None:
        bar.close()
    n = int(box.lo.shape[0])
    p = int(box.lo.shape[1])
    seconds = float(np.sum(iter_s))
    return {"episode": np.asarray(episode, np.int32),
            "u": np.stack(us) if us else np.zeros((0, p, _NV), np.float32),
            "kind": np.asarray(kind, np.int32), "iteration": np.asarray(when, np.int32),
            "proposals": steps * n, "finite": finite_n, "rejected": steps * n - finite_n,
            "restarts": int(np.asarray(state.restarts).sum()), "rollout_moving": moving_n,
            "seconds": seconds, "seconds_per_iteration": seconds / max(steps, 1),
            "forward_s": forward_s,
            "k": seconds / max(steps, 1) / max(forward_s, 1e-9),
            "compile_iterate_s": compile_iterate, "compile_forward_s": compile_forward}


def iid_draws(ctx: Setup, key: jax.Array, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n i.i.d. draws from the prior truncated to the box, rejection-sampled on plausibility;
    draw i perturbs episode i mod E: (episode (n,), u (n, P, 6), found (n,) bool)."""
    n_ep, p = (int(d) for d in ctx.box.lo.shape[:2])
    episode = (np.arange(n) % n_ep).astype(np.int32)
    if n == 0:
        return episode, np.zeros((0, p, _NV), np.float32), np.zeros((0,), bool)
    draw = jax.jit(jax.vmap(lambda k, b: sample_plausible(k, b, ctx.attack.box_config)))
    u, ok = draw(jax.random.split(key, n), take(ctx.box, jnp.asarray(episode)))
    return episode, np.asarray(u), np.asarray(ok)


def judge(ctx: Setup, replayer: Replayer, episode: np.ndarray, u: np.ndarray,
          config: AttackConfig, dt: float, *, keep: int = 0, progress: bool = False):
    """Replay points (episode (n,), u (n, P, 6)) in the full closed loop, chunk by chunk:
    (``failures`` dict of all n, {index: numpy Trajectory} of the failures among the first
    `keep` points)."""
    n = len(episode)
    parts, kept = [], {}
    bar = _bar(progress, n, "replays", "episode")
    for lo in range(0, n, replayer.chunk):
        idx = np.arange(lo, min(lo + replayer.chunk, n))
        sc = ctx.attack.materialize(jnp.asarray(u[idx]), jnp.asarray(episode[idx]),
                                    ctx.scenarios, ctx.box)
        traj = replayer(sc, ctx.keys[episode[idx]])
        found = failures(traj, moving_speed=config.moving_speed,
                         standing_speed=config.standing_speed, dt=dt)
        parts.append(found)
        for j in np.flatnonzero(found["failure"] & (idx < keep)):
            kept[int(idx[j])] = take(traj, int(j))
        if bar is not None:
            bar.update(len(idx))
    if bar is not None:
        bar.close()
    if not parts:
        return failures_empty(), kept
    return {k: np.concatenate([f[k] for f in parts]) for k in parts[0]}, kept


def run(tree, *, planner: str = "shine", out: str | os.PathLike = "out/attack",
        config: AttackConfig | None = None, iid_budget: int | None = None,
        chunk: int | None = None, weights: str | None = None, figure_rows: int = 4,
        progress: bool = True, log=print, prepared: Setup | None = None) -> dict[str, Any]:
    """`shine attack` on a resolved config tree (shine_cli.config.Config: scenario, episodes,
    seed, n_peds, env, planner): the attack on tree.episodes episodes (one slot each,
    config.steps iterations); then one stream of full closed-loop replays, in chunks of
    `chunk` (default min(episodes, 256)): the candidates (validation), then the i.i.d. draws
    at the attack's budget in closed-loop evaluations (capped at iid_budget when given);
    patterns; writes out/attack.json, failures.npz, iid_failures.npz, failures.png. Returns the
    attack.json document. config: the attack's settings (default: tree.attack); attack.json
    records the tree with them as its attack section. prepared: a ``setup`` to reuse (its
    settings win)."""
    from concurrent.futures import ThreadPoolExecutor

    from shine_sim.reports import write_json

    from shine_jax import overrides

    t_start = time.time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = prepared or setup(tree, planner, tree.attack if config is None else config, weights)
    config = ctx.attack.config
    tree = dataclasses.replace(tree, attack=config)
    n_ep, dt = tree.episodes, tree.env.control_dt
    chunk = chunk or min(n_ep, 256)
    replay_env = dataclasses.replace(tree.env, early_exit=True)
    replayer = Replayer(ctx.planner, replay_env, chunk)
    k_attack, k_iid = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(tree.seed),
                                                          0xA77AC))
    # Compile the attack and the replay side by side (XLA compiles outside the GIL).
    with ThreadPoolExecutor(2) as pool:
        jobs = [pool.submit(ctx.attack.compiled, ctx.scenarios, ctx.keys, ctx.box),
                pool.submit(replayer.prepare, ctx.scenarios, ctx.keys)]
        for job in jobs:
            job.result()
    a = attack_loop(ctx, k_attack, progress)
    n_cand = len(a["episode"])
    evals_fe = a["proposals"] * a["k"] + n_cand
    # The i.i.d. baseline: the same box and prior, the same budget in closed-loop evaluations.
    n_iid = int(math.ceil(evals_fe))
    capped = iid_budget is not None and iid_budget < n_iid
    n_iid = int(iid_budget) if capped else n_iid
    iid_episode, iid_u, iid_ok = iid_draws(ctx, k_iid, n_iid)
    # One replay stream: the candidates first, then the i.i.d. draws.
    found_all, kept = judge(ctx, replayer, np.concatenate([a["episode"], iid_episode]),
                            np.concatenate([a["u"], iid_u]), config, dt, keep=n_cand,
                            progress=progress)
    found = {k: v[:n_cand] for k, v in found_all.items()}
    iid_found = {k: v[n_cand:] for k, v in found_all.items()}
    iid_found["failure"] = iid_found["failure"] & iid_ok  # no plausible draw: never counted
    per_replay = replayer.seconds_per_episode
    evals_time = a["seconds"] / max(per_replay, 1e-9) + n_cand
    fail, ifail = found["failure"], iid_found["failure"]
    a_sel = {k: v[fail] for k, v in found.items()}
    i_sel = {k: v[ifail] for k, v in iid_found.items()}
    a_sel["episode"], i_sel["episode"] = a["episode"][fail], iid_episode[ifail]
    result = {
        "planner": ctx.planner_name, "scenario": tree.scenario,
        "run": {"support": support(tree.scenario), "episodes": n_ep, "chunk": chunk,
                "iid_budget_cap": iid_budget, "weights": weights,
                "validation_plant": replay_env.plant,
                "validation_steps": replay_env.timeout_steps},
        "config": overrides.to_dict(tree),
        "rates": {"attack": rate(int(fail.sum()), evals_fe),
                  "iid": rate(int(ifail.sum()), n_iid),
                  "attack_replay_time": rate(int(fail.sum()), evals_time)},
        "distinct": {"attack": distinct(a_sel["episode"], a_sel["pedestrian"], a_sel["pattern"]),
                     "iid": distinct(i_sel["episode"], i_sel["pedestrian"], i_sel["pattern"])},
        "patterns": {"attack": pattern_counts(a_sel["pattern"], a_sel["side"]),
                     "iid": pattern_counts(i_sel["pattern"], i_sel["side"]),
                     "comparison": compare(a_sel, evals_fe, i_sel, n_iid)},
        "accounting": {
            "unit": "one closed-loop evaluation = one forward episode; an attack iteration "
                    "costs k forward-equivalents per slot (measured), a validation replay 1",
            "iterations": config.steps, "slots": n_ep, "proposals": a["proposals"],
            "finite_proposals": a["finite"], "rejected_nonfinite": a["rejected"],
            "restarts": a["restarts"], "rollout_collisions_moving": a["rollout_moving"],
            "candidates": n_cand,
            "candidates_collision": int(np.sum(a["kind"] == 1)),
            "candidates_closest": int(np.sum(a["kind"] == 2)),
            "validated_failures": int(fail.sum()),
            "validated_collisions": int(found["collided"].sum()),
            "seconds_per_iteration": a["seconds_per_iteration"],
            "seconds_forward_pass": a["forward_s"],
            "forward_equivalents_per_iteration": a["k"],
            "seconds_per_replay_episode": per_replay,
            "evaluations_forward_equivalents": evals_fe,
            "evaluations_replay_time": evals_time,
            "iid_replays": n_iid, "iid_capped": capped,
            "iid_implausible_draws": int((~iid_ok).sum()),
            "iid_collisions": int(iid_found["collided"].sum()),
            "replayed_episodes_with_padding": replayer.episodes,
        },
        "wall_time": {"total_s": None, "compile_iterate_s": a["compile_iterate_s"],
                      "compile_forward_s": a["compile_forward_s"],
                      "compile_replay_s": replayer.compile_seconds, "attack_s": a["seconds"],
                      "replay_s": replayer.seconds, "device": jax.devices()[0].device_kind},
    }
    _write_files(out, ctx, tree, a, found, kept, iid_episode, iid_u, iid_found, figure_rows)
    result["wall_time"]["total_s"] = time.time() - t_start
    write_json(result, out / "attack.json")
    ra, ri = result["rates"]["attack"], result["rates"]["iid"]
    log(f"attack: {ra['failures']} validated failures in {ra['evaluations']:.0f} evaluations "
        f"= {ra['per_1000']:.1f} per 1,000 [{ra['per_1000_interval'][0]:.1f}, "
        f"{ra['per_1000_interval'][1]:.1f}]; iid: {ri['failures']} in {ri['evaluations']:.0f} "
        f"= {ri['per_1000']:.1f} per 1,000 [{ri['per_1000_interval'][0]:.1f}, "
        f"{ri['per_1000_interval'][1]:.1f}]" + (" (iid capped)" if capped else ""))
    log("patterns (attack / iid): " + ", ".join(
        f"{p} {result['patterns']['attack']['approach'][p]}/"
        f"{result['patterns']['iid']['approach'][p]}" for p in PATTERNS))
    log(f"wrote {out}/attack.json, failures.npz, iid_failures.npz, failures.png")
    return result


def _write_files(out: Path, ctx: Setup, tree, a, found, kept, iid_episode, iid_u, iid_found,
                 figure_rows: int) -> None:
    """failures.npz (the validated attack failures, replayable), iid_failures.npz, the
    figure."""
    meta = {"planner": ctx.planner_name, "scenario": tree.scenario, "seed": tree.seed}
    mat = lambda u, e: ctx.attack.materialize(jnp.asarray(u), jnp.asarray(e), ctx.scenarios,
                                              ctx.box)
    sel = np.flatnonzero(found["failure"])
    ep = a["episode"][sel]
    save_failures(out / "failures.npz", mat(a["u"][sel], ep), keys=ctx.keys[ep],
                  info={"episode": ep, "pattern": found["pattern"][sel],
                        "side": found["side"][sel], "pedestrian": found["pedestrian"][sel],
                        "end_step": found["end_step"][sel], "speed": found["speed"][sel],
                        "iteration": a["iteration"][sel], "u": a["u"][sel]},
                  meta={**meta, "source": "attack"})
    isel = np.flatnonzero(iid_found["failure"])
    iep = iid_episode[isel]
    save_failures(out / "iid_failures.npz", mat(iid_u[isel], iep), keys=ctx.keys[iep],
                  info={"episode": iep, "pattern": iid_found["pattern"][isel],
                        "side": iid_found["side"][isel],
                        "pedestrian": iid_found["pedestrian"][isel],
                        "end_step": iid_found["end_step"][isel],
                        "speed": iid_found["speed"][isel], "u": iid_u[isel]},
                  meta={**meta, "source": "iid"})
    rows, seen = [], set()
    for j in sel:  # one row per pattern first, then the rest
        if found["pattern"][j] not in seen:
            seen.add(found["pattern"][j])
            rows.append(int(j))
    rows = (rows + [int(j) for j in sel if j not in rows])[:figure_rows]
    failures_figure([kept[j] for j in rows],
                    [f"attack failure {i + 1}: episode {a['episode'][j]}, "
                     f"{PATTERNS[found['pattern'][j]]} ({SIDES[found['side'][j]]} side), robot "
                     f"{found['speed'][j]:.2f} m/s" for i, j in enumerate(rows)],
                    [int(found["pedestrian"][j]) for j in rows], out / "failures.png",
                    walls=tuple(ctx.scenarios.walls), dt=tree.env.control_dt)


def failures_empty() -> dict[str, np.ndarray]:
    """``failures``' dict with no episodes."""
    z = np.zeros((0,), np.int32)
    return {"failure": np.zeros((0,), bool), "collided": np.zeros((0,), bool),
            "speed": np.zeros((0,), np.float32), "pedestrian": z, "pattern": z, "side": z,
            "end_step": z}
