"""Starting points of the solver: tracking a guidance path with the model
(``warm_start_from_path``), shifting the previous solution forward (``shift``), braking
(``brake_controls``), the input box (``clip_controls``) and the multi-start choice among these
(``initial_guess``)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from shine_jax import dynamics
from shine_jax.mpc.config import NORM_TINY, MPCConfig, Problem
from shine_jax.mpc.problem import constraints, objective, reference_tangents
from shine_jax.numerics import norm, wrap_angle


def clip_controls(controls: jax.Array, config: MPCConfig) -> jax.Array:
    """controls (..., 2) [a (m/s^2), omega (rad/s)] clipped to the input box
    [-a_max, a_max] x [-w_max, w_max]."""
    hi = jnp.array([config.a_max, config.w_max], controls.dtype)
    return jnp.clip(controls, -hi, hi)


def warm_start_from_path(state: jax.Array, path: jax.Array, config: MPCConfig, *,
                         v_max=None) -> jax.Array:
    """Controls (N, 2) whose rollout follows path (N+1, 2) (stage k at t = k dt); v_max: the
    speed limit (m/s; None: config.v_max, an array: Problem.v_max).

    Closed-loop tracking with the model: at each stage the heading is turned toward the next path
    point (at most w_max) and the speed is set so that the average speed over the stage covers the
    remaining distance (slower when the heading error is large), within the bounds.
    """
    dt = config.dt
    v_max = config.v_max if v_max is None else v_max

    def step(s, target):
        d = target - s[:2]
        dist = norm(d, tiny=NORM_TINY)
        far = dist > 1e-4
        d = jnp.where(far, d, jnp.stack([jnp.cos(s[2]), jnp.sin(s[2])]))
        err = wrap_angle(jnp.arctan2(d[1], d[0]) - s[2])
        omega = jnp.clip(err / dt, -config.w_max, config.w_max)
        v_des = dist / dt * jnp.maximum(jnp.cos(err), 0.0)
        v_next = jnp.clip(2.0 * v_des - s[3], config.v_min, v_max)
        a = jnp.clip((v_next - s[3]) / dt, -config.a_max, config.a_max)
        u = jnp.stack([a, omega])
        return dynamics.rk4_step(s, u, dt), u

    _, controls = jax.lax.scan(step, state, path[1:], unroll=config.stage_unroll)
    return controls


def shift(controls: jax.Array, config: MPCConfig, periods: float = 1.0) -> jax.Array:
    """Previous solution moved forward by ``periods`` control periods (config.control_period).

    With s = periods * control_period / dt stages (0.25 at 20 Hz and dt 0.2 s), new control j is the
    average of the old piecewise-constant controls over stages [j + s, j + 1 + s]; beyond the
    horizon the last control is held.
    """
    n = controls.shape[0]
    s = periods * config.control_period / config.dt
    whole = int(math.floor(s))
    frac = s - whole
    idx = jnp.arange(n) + whole
    first = controls[jnp.minimum(idx, n - 1)]
    second = controls[jnp.minimum(idx + 1, n - 1)]
    return (1.0 - frac) * first + frac * second


def brake_controls(state: jax.Array, config: MPCConfig) -> jax.Array:
    """Controls (N, 2) that brake at a_max to v_min and go straight."""

    def step(v, _):
        a = jnp.clip((config.v_min - v) / config.dt, -config.a_max, 0.0)
        return v + a * config.dt, jnp.stack([a, jnp.zeros_like(a)])

    return jax.lax.scan(step, state[3], None, length=config.horizon_steps,
                        unroll=config.stage_unroll)[1]


def initial_guess(problem: Problem, config: MPCConfig, init_controls=None) -> jax.Array:
    """Pick the solver's starting point among a few cheap candidates (multi-start by scoring).

    Candidates: init_controls (default: tracking problem.reference), tracking the reference shifted
    sideways by each of config.warm_start_offsets (ramped in over the first 2 s), and braking
    (config.warm_start_brake). Score: objective + 1e3 * total constraint violation.
    """
    state, ref, v_max = problem.state, problem.reference, problem.v_max
    if init_controls is None:
        init_controls = warm_start_from_path(state, ref, config, v_max=v_max)
    cands = [clip_controls(jnp.asarray(init_controls, state.dtype), config)]
    if config.warm_start_offsets:
        tang = reference_tangents(ref)
        normal = jnp.stack([-tang[:, 1], tang[:, 0]], -1)
        ramp = jnp.minimum(1.0, jnp.arange(ref.shape[0], dtype=ref.dtype) / 10.0)[:, None]
        paths = jnp.stack([ref + d * ramp * normal for d in config.warm_start_offsets])
        cands += list(jax.vmap(lambda p: warm_start_from_path(state, p, config, v_max=v_max))(
            paths))
    if config.warm_start_brake:
        cands.append(brake_controls(state, config))
    if len(cands) == 1:
        return cands[0]
    cands = jnp.stack(cands)

    def score(u):
        return objective(u, problem, config) + 1e3 * jnp.sum(
            jnp.maximum(constraints(u, problem, config), 0.0))

    return cands[jnp.argmin(jax.vmap(score)(cands))]
