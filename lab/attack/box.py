"""The plausibility box: its support per variable, the prior, sampling and the crowd it builds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_jax.numerics import smooth_norm
from shine_lab.attack.config import N_VARIABLES, BoxConfig
from shine_sim.scenarios import CorridorConfig, Scenario
from shine_sim.social_force import CrowdState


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
    hw = np.broadcast_to(config.half_widths(), (e, p, N_VARIABLES))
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
