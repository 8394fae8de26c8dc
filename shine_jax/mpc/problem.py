"""The optimisation problem as functions of the controls: the model (rollout), the stage costs
and constraints, their hand-derived Gauss-Newton blocks for the solver, and the public
``objective`` and ``constraints``.

Costs and constraints are evaluated per stage from a ``SolverContext`` (the problem's data arranged
by stage, with the solver's safety margin or none); the underscored names are shared with the
solver within the package.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import dynamics
from shine_jax.mpc.building import check_problem, fit_obstacles
from shine_jax.mpc.config import NORM_EPS, NORM_TINY, CostWeights, MPCConfig, Problem
from shine_jax.numerics import norm, smooth_norm

MASKED = -1.0  # value of constraints of padding pedestrians (and of degenerate half-planes)


def rollout(state: jax.Array, controls: jax.Array, config: MPCConfig) -> jax.Array:
    """States (N+1, 4) from state (4,) under controls (N, 2) (RK4, stage length config.dt)."""
    return dynamics.rollout(state, controls, config.dt, unroll=config.stage_unroll)


def _weights(problem: Problem, config: MPCConfig) -> CostWeights:
    if problem.weights is not None:
        return problem.weights
    return CostWeights.from_config(config, jnp.result_type(problem.state.dtype, jnp.float32))


def speed_limit(problem: Problem, config: MPCConfig):
    """The problem's speed limit (m/s): Problem.v_max where set, else config.v_max."""
    return config.v_max if problem.v_max is None else problem.v_max


def reference_tangents(reference: jax.Array) -> jax.Array:
    """Unit tangents (N+1, 2) of a reference path (forward differences, last one backward)."""
    d = jnp.concatenate([reference[1:] - reference[:-1], reference[-1:] - reference[-2:-1]], 0)
    n = norm(d, keepdims=True, tiny=NORM_TINY)
    fallback = jnp.broadcast_to(jnp.array([1.0, 0.0], reference.dtype), d.shape)
    return jnp.where(n > 1e-6, d / jnp.where(n > 1e-6, n, 1.0), fallback)


@struct.dataclass
class Stages:
    """Problem data of stages 1..N (leading axis N; a scan slices it per stage)."""

    ref: jax.Array  # (N, 2) reference point
    tangent: jax.Array  # (N, 2) unit tangent of the reference
    obst: jax.Array  # (N, M, 2) pedestrian positions
    normal: jax.Array  # (N, M, 2) half-plane normals (pedestrian -> reference), unit
    plane_on: jax.Array  # (N, M) bool, half-plane active (unmasked, non-degenerate)


@struct.dataclass
class SolverContext:
    """Everything the stage functions need besides the state."""

    stages: Stages
    goal: jax.Array  # (2,)
    weights: CostWeights
    clear: jax.Array  # (M,) r_i + robot_radius (+ safety margin inside the solver)
    mask: jax.Array  # (M,) bool
    margin: jax.Array  # () safety margin (0 for the public constraints)
    v_max: jax.Array  # () speed limit (m/s; speed_limit)


def solver_context(problem: Problem, config: MPCConfig, margin: float) -> SolverContext:
    obst = jnp.swapaxes(problem.obstacles[:, 1:], 0, 1)  # (N, M, 2)
    ref = problem.reference[1:]
    d = ref[:, None, :] - obst
    n = norm(d, keepdims=True, tiny=NORM_TINY)
    normal = d / jnp.where(n > 1e-6, n, 1.0)
    plane_on = (n[..., 0] > 1e-6) & problem.obstacle_mask[None, :]
    if problem.plane_mask is not None:
        plane_on = plane_on & problem.plane_mask[None, :]
    stages = Stages(ref=ref, tangent=reference_tangents(problem.reference)[1:], obst=obst,
                     normal=normal, plane_on=plane_on)
    dtype = problem.obstacles.dtype
    return SolverContext(stages=stages, goal=problem.goal, weights=_weights(problem, config),
                    clear=problem.obstacle_radii + config.robot_radius + margin,
                    mask=problem.obstacle_mask, margin=jnp.asarray(margin, dtype),
                    v_max=jnp.asarray(speed_limit(problem, config), dtype))


def state_cost(x, st: Stages, ctx: SolverContext):
    """Stage cost of states x (..., 4) with stage data st (same leading dims); convex in x."""
    w = ctx.weights
    e = x[..., :2] - ctx.goal
    goal_cost = w.goal_delta**2 * (jnp.sqrt(1.0 + jnp.sum(e * e, -1) / w.goal_delta**2) - 1.0)
    r = x[..., :2] - st.ref
    t = st.tangent
    e_lag = t[..., 0] * r[..., 0] + t[..., 1] * r[..., 1]
    e_cont = t[..., 0] * r[..., 1] - t[..., 1] * r[..., 0]
    return (w.w_goal * goal_cost + w.w_contour * e_cont**2 + w.w_lag * e_lag**2
            + w.w_velocity * (x[..., 3] - w.reference_velocity) ** 2)


def constraint_values(x, st: Stages, ctx: SolverContext, config: MPCConfig):
    """Constraints (..., C) of states x (..., 4): collisions (M), [half-planes (M)], v_min,
    v_max."""
    d = x[..., None, :2] - st.obst  # (..., M, 2)
    parts = [jnp.where(ctx.mask, ctx.clear - smooth_norm(d, NORM_EPS), MASKED)]
    if config.half_planes:
        parts.append(jnp.where(st.plane_on, ctx.clear - jnp.sum(st.normal * d, -1), MASKED))
    v = x[..., 3:4]
    parts += [config.v_min - v, v - ctx.v_max + ctx.margin]  # stopping stays exact
    return jnp.concatenate(parts, -1)


def _outer2(a, b):
    return a[..., :, None] * b[..., None, :]


def stage_model(x, st: Stages, ctx: SolverContext, lam, mu, config: MPCConfig):
    """Gradient and Gauss-Newton Hessian of the stage merit (state cost + AL penalty) at x (N, 4).

    Costs and constraints couple position and speed only through their sum (nothing depends on
    the heading), so the model is returned in blocks: g_p (N, 2), g_v (N,), H_pp (N, 2, 2),
    H_vv (N,). The cost part is exact (convex); the penalty part is the Gauss-Newton term
    mu * active * grad(c) grad(c)^T with gradient max(0, lam + mu c) grad(c).
    """
    w = ctx.weights
    e = x[..., :2] - ctx.goal
    s = jnp.sqrt(1.0 + jnp.sum(e * e, -1) / w.goal_delta**2)[..., None]
    t = st.tangent
    n = jnp.stack([-t[..., 1], t[..., 0]], -1)
    r = x[..., :2] - st.ref
    e_lag = jnp.sum(t * r, -1, keepdims=True)
    e_cont = jnp.sum(n * r, -1, keepdims=True)
    g_p = w.w_goal * e / s + 2.0 * w.w_contour * e_cont * n + 2.0 * w.w_lag * e_lag * t
    h_pp = (w.w_goal * (jnp.eye(2, dtype=x.dtype) / s[..., None]
                        - _outer2(e, e) / (w.goal_delta**2 * s[..., None] ** 3))
            + 2.0 * w.w_contour * _outer2(n, n) + 2.0 * w.w_lag * _outer2(t, t))
    g_v = 2.0 * w.w_velocity * (x[..., 3] - w.reference_velocity)
    h_v = jnp.broadcast_to(2.0 * w.w_velocity, g_v.shape)
    # Augmented-Lagrangian penalty.
    c = constraint_values(x, st, ctx, config)
    y = jnp.maximum(0.0, lam + mu * c)
    act = jnp.where(y > 0.0, mu, 0.0)
    m = config.max_obstacles
    d = x[..., None, :2] - st.obst
    normals = [d / smooth_norm(d, NORM_EPS)[..., None]]  # grad_p of -c_collision
    if config.half_planes:
        normals.append(st.normal)  # grad_p of -c_half-plane
    for i, nrm in enumerate(normals):
        sl = slice(i * m, (i + 1) * m)
        g_p = g_p - jnp.sum(y[..., sl, None] * nrm, -2)
        h_pp = h_pp + jnp.sum(act[..., sl, None, None] * _outer2(nrm, nrm), -3)
    g_v = g_v - y[..., -2] + y[..., -1]
    h_v = h_v + act[..., -2] + act[..., -1]
    return g_p, g_v, h_pp, h_v


def stage_model_full(x, st: Stages, ctx: SolverContext, lam, mu, config: MPCConfig):
    """stage_model as a full gradient (N, 4) and Hessian (N, 4, 4) (heading entries zero)."""
    g_p, g_v, h_pp, h_v = stage_model(x, st, ctx, lam, mu, config)
    z = jnp.zeros_like(g_v)
    grad = jnp.stack([g_p[..., 0], g_p[..., 1], z, g_v], -1)
    rows = [jnp.stack([h_pp[..., 0, 0], h_pp[..., 0, 1], z, z], -1),
            jnp.stack([h_pp[..., 1, 0], h_pp[..., 1, 1], z, z], -1),
            jnp.stack([z, z, z, z], -1), jnp.stack([z, z, z, h_v], -1)]
    return grad, jnp.stack(rows, -2)


def control_cost(controls, w: CostWeights):
    return w.w_a * jnp.sum(controls[..., 0] ** 2) + w.w_omega * jnp.sum(controls[..., 1] ** 2)


def objective(controls: jax.Array, problem: Problem, config: MPCConfig) -> jax.Array:
    """Scalar cost of controls (N, 2) (the pedestrians do not enter it; any M)."""
    check_problem(problem, config)
    ctx = solver_context(problem, config, 0.0)
    states = rollout(problem.state, controls, config)
    return jnp.sum(state_cost(states[1:], ctx.stages, ctx)) + control_cost(controls, ctx.weights)


def constraints(controls: jax.Array, problem: Problem, config: MPCConfig) -> jax.Array:
    """Constraint vector (N * C,), stage-major; feasible iff all <= 0 (input bounds excluded).

    Per stage k = 1..N: M collision constraints, [M half-planes], v_min - v_k, v_k - v_max, with
    M = config.max_obstacles slots of ``fit_obstacles(problem, config)``."""
    problem = fit_obstacles(problem, config)
    ctx = solver_context(problem, config, 0.0)
    states = rollout(problem.state, controls, config)
    return constraint_values(states[1:], ctx.stages, ctx, config).reshape(-1)
