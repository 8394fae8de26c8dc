"""Gradient-based model-predictive local planner (the LMPCC / T-MPC role), pure JAX.

Problem (docs/reference.md, 'Local planner'). Unicycle state x = [x, y, psi, v], inputs
u = [a, omega], RK4 with stage length dt over N stages (``shine_jax.dynamics``). Decision
variables: the N controls.

    minimise   sum_k  w_a a_k^2 + w_omega omega_k^2                              (k = 0..N-1)
             + sum_k  w_goal H(|p_k - goal|) + w_contour e_c,k^2 + w_lag e_l,k^2
                      + w_velocity (v_k - v_ref)^2                                (k = 1..N)
    subject to (r_i + robot_radius) - |p_k - o_i,k| <= 0     per stage k >= 1, pedestrian i
               v_min - v_k <= 0,  v_k - v_max <= 0            per stage k >= 1
               [T-MPC, optional] (r_i + robot_radius) - n_i,k . (p_k - o_i,k) <= 0
               u in [-a_max, a_max] x [-w_max, w_max]         (by construction: projection)

H is a pseudo-Huber of the distance, delta^2 (sqrt(1 + d^2 / delta^2) - 1): a smooth function of the
squared distance, quadratic (d^2 / 2) within delta of the goal and linear (delta d) beyond. e_c and
e_l are the lateral and longitudinal errors to the reference point of stage k along the reference's
tangent. The T-MPC half-plane of pedestrian i at stage k has its normal n_i,k pointing from the
pedestrian to the guidance path's point of the same stage, so the solution stays on the guidance's
side of every pedestrian. Masked (padding) pedestrians give the constant constraint value -1.

Solver (``_al_solve``): augmented Lagrangian (Powell-Hestenes-Rockafellar) around an iLQR-style
inner solver, all in fixed-shape lax loops. Each inner iteration linearises the dynamics (batched
autodiff of ``dynamics.rk4_step``), builds the stage model analytically (exact Hessian of the
convex state costs plus the Gauss-Newton term mu * active * grad(c) grad(c)^T of the penalty),
runs a backward Riccati recursion with Levenberg-Marquardt damping on the control Hessian, and a
forward rollout u = clip(u_bar + alpha k + K (x - x_bar)) with backtracking over a fixed list of
step sizes (accept the first decrease of the merit; the damping shrinks after full steps and grows
otherwise). Box bounds on u hold by construction (clip) and are treated as in Bertsekas' projected
Newton: a control at a bound whose gradient points outward is frozen in the recursion. After every
``inner_iterations`` steps the multipliers are updated and the penalty grows (per constraint, only
where still violated). The loop stops early once the true constraints hold within tolerance / 2 and
the merit has settled, else after ``outer_iterations`` blocks: the budget is fixed, there are no
host callbacks, and ``solve`` works under jit, vmap and lax.scan. Internally the clearances and
v_max are tightened by ``safety_margin`` so that the result is strictly feasible. ``solve`` starts
from the best of a few scored candidates (``initial_guess``: the given warm start, the reference
shifted sideways, braking) unless ``multi_start=False``. Why this design: the feedback rollout
keeps iterates near the dynamics' manifold, so it needs fewer iterations than a dense projected
Gauss-Newton on the controls (about 13 vs 27 on random crowds, measured), and per iteration it is
O(N) with 4 x 4 algebra; on CPU the small matrix products are written as broadcast-multiply-reduce
because dot kernels inside scans dominate otherwise.

Differentiation: ``Solution.objective`` carries envelope-theorem gradients. The solver itself runs
under stop_gradient; the objective returned is J(u*) with the derivative of the Lagrangian
J(u*, theta) + lambda*^T g(u*, theta) with respect to the problem data theta (cost weights in
``Problem.weights``, pedestrian positions and radii, goal, initial state), which is the derivative
of the optimal value for a local optimum with strict complementarity.

Warm starts and shifting: ``warm_start_from_path`` tracks a guidance path (position, heading and
speed per stage) with the model; ``shift`` moves a previous solution forward by whole or fractional
stages (a 20 Hz control period is 0.05 / 0.2 = 0.25 stage): new control j is the time-average of the
old piecewise-constant controls over [j + s, j + 1 + s] stages, the last control repeated.

On failure (max violation > tolerance at the end) the command is the brake rule of
docs/reference.md, 'Local planner' (v - 3 m/s^2 * 0.05 s, omega = 0) and ``Solution.fallback`` is
set; ``controls`` and ``states`` remain the solver's last iterate (useful as the next warm start).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_jax import dynamics
from shine_jax.homology import match_class

_EPS = 1e-9  # inside square roots of squared distances (safe norms)
_MASKED = -1.0  # value of constraints of padding pedestrians (and of degenerate half-planes)
_ALPHAS = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)  # backtracking line-search step sizes
SCHEDULES = ("adaptive", "fixed")  # MPCConfig.schedule
ON_FAILURE = ("brake", "least_violation")  # MPCConfig.on_failure


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Static MPC settings (hashable); defaults from docs/reference.md, 'Local planner'."""

    horizon_steps: int = 30
    dt: float = 0.2
    v_min: float = 0.0
    v_max: float = 1.5
    w_max: float = 1.1
    a_max: float = 2.0
    #: Robot radius (m); a pedestrian's clearance is robot_radius + its obstacle radius (0.3 m).
    robot_radius: float = 0.25
    pedestrian_radius: float = 0.3
    max_obstacles: int = 12
    # Default cost weights (``CostWeights.from_config``); pass ``Problem.weights`` to differentiate.
    w_a: float = 0.1
    w_omega: float = 0.25
    w_goal: float = 2.0
    goal_delta: float = 1.0
    w_contour: float = 0.0
    w_lag: float = 0.0
    w_velocity: float = 0.0
    reference_velocity: float = 1.5
    #: Extra starting points scored by ``initial_guess`` (lateral offsets of the reference, m;
    #: a braking start). Used by ``solve(..., multi_start=True)``.
    warm_start_offsets: tuple = (-1.0, 1.0)
    warm_start_brake: bool = True
    #: T-MPC half-plane constraints w.r.t. the reference (guidance) path.
    half_planes: bool = False
    # Solver budget: outer (multiplier updates) x inner (projected Gauss-Newton steps).
    outer_iterations: int = 16
    inner_iterations: int = 3
    mu_init: float = 200.0
    mu_growth: float = 4.0
    mu_max: float = 1e4
    #: "all": the penalty grows for every constraint after each outer iteration; "violated": only
    #: for constraints still violated (per-constraint penalties).
    penalty_update: str = "violated"
    # Levenberg-Marquardt damping of the control Hessian, adapted per step (a large start keeps
    # the first steps local, so a warm start's homotopy class is kept).
    lm_init: float = 30.0
    lm_decrease: float = 0.3
    lm_increase: float = 3.0
    lm_min: float = 1e-4
    lm_max: float = 1e6
    #: Stop early once max violation <= tolerance / 2 and the AL merit changed by < this (relative).
    early_stop_rtol: float = 1e-4
    #: Feasibility tolerance on the true constraints (m, m/s).
    tolerance: float = 1e-3
    #: Extra clearance used inside the solver (m) so that the result is strictly feasible.
    safety_margin: float = 2e-3
    # Closed loop (docs/reference.md, 'Local planner'): 20 Hz control, brake at 3 m/s^2 on failure.
    control_period: float = 0.05
    brake_deceleration: float = 3.0
    #: T-MPC / SHINE consistency: the previous class's cost is divided by this factor.
    consistency: float = 1.33
    #: How the solver's loops run; the iterates are the same either way (up to rounding).
    #: "adaptive": the outer loop stops at convergence and the line search at the first
    #: accepted step (while_loops; best for one problem, e.g. on the robot's CPU). "fixed": the
    #: full outer budget with converged problems frozen and every step size tried at once: no
    #: data-dependent loop and fewer sequential kernels, for large batches on a GPU (a vmapped
    #: while_loop runs until its slowest problem anyway). stage_unroll: lax.scan unroll of the
    #: stage recursions (rollouts, Riccati); larger is fewer GPU kernel launches, longer
    #: compiles.
    schedule: str = "adaptive"
    stage_unroll: int = 1
    #: The command when no feasible plan is found. "brake" (the reference): decelerate at
    #: brake_deceleration, omega = 0. "least_violation": follow the solver's infeasible plan
    #: when its predicted constraint violation over the first failure_stages stages (1 s) is
    #: smaller than that of braking at a_max, else brake: with v_min = 0 a stopped robot
    #: cannot get out of a pedestrian's way, and in the corridor most collisions of the MPC
    #: planners are pedestrians walking into a robot that braked (BENCHMARKS.md).
    on_failure: str = "brake"
    failure_stages: int = 5

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown MPC schedule {self.schedule!r}; use one of {SCHEDULES}")
        if self.on_failure not in ON_FAILURE:
            raise ValueError(f"unknown on_failure {self.on_failure!r}; use one of {ON_FAILURE}")
        if not 1 <= self.failure_stages <= self.horizon_steps:
            raise ValueError("failure_stages must be in 1..horizon_steps")
        if self.stage_unroll < 1:
            raise ValueError("stage_unroll must be at least 1")

    @property
    def n_constraints_per_stage(self) -> int:
        return self.max_obstacles * (2 if self.half_planes else 1) + 2


@struct.dataclass
class CostWeights:
    """Cost weights as arrays (a pytree), so that they can be differentiated or vmapped."""

    w_a: jax.Array
    w_omega: jax.Array
    w_goal: jax.Array
    goal_delta: jax.Array
    w_contour: jax.Array
    w_lag: jax.Array
    w_velocity: jax.Array
    reference_velocity: jax.Array

    @classmethod
    def from_config(cls, config: MPCConfig, dtype=jnp.float32) -> CostWeights:
        return cls(**{f.name: jnp.asarray(getattr(config, f.name), dtype)
                      for f in dataclasses.fields(cls)})


@struct.dataclass
class Problem:
    """One MPC problem. obstacles (M, N+1, 2) are predicted pedestrian positions at every stage.

    Any M >= 0: the solver has config.max_obstacles pedestrian slots, and ``solve`` /
    ``constraints`` fit the problem to them first (``fit_obstacles``: fewer are padded with
    masked slots, more keep the max_obstacles nearest the reference over the horizon). Wrong
    shapes raise a ValueError naming the expected one.
    """

    state: jax.Array  # (4,) [x, y, psi, v]
    goal: jax.Array  # (2,)
    reference: jax.Array  # (N+1, 2) guidance path (warm start, contouring, half-planes)
    obstacles: jax.Array  # (M, N+1, 2)
    obstacle_radii: jax.Array  # (M,) pedestrian radii (m), without the robot radius
    obstacle_mask: jax.Array  # (M,) bool, True for real pedestrians
    weights: CostWeights | None = None  # None: the config's defaults
    #: (M,) bool: pedestrians whose half-plane applies (config.half_planes); None: all of them
    plane_mask: jax.Array | None = None


@struct.dataclass
class Solution:
    controls: jax.Array  # (N, 2) optimised [a, omega] (the solver's iterate, also on fallback)
    states: jax.Array  # (N+1, 4)
    objective: jax.Array  # () J(controls); gradients by the envelope theorem
    max_violation: jax.Array  # () max over the constraints (<= 0 when strictly feasible)
    feasible: jax.Array  # () bool, max_violation <= tolerance
    fallback: jax.Array  # () bool, the command is the brake
    iterations: jax.Array  # () Gauss-Newton iterations used
    #: (2,) [v, omega] to send: (v one control period into the plan, omega at stage 0) or the
    #: brake. The reference sent v at stage 1 (0.2 s ahead); against a fast speed servo that
    #: accelerates at dt / control_period x a (4 x a_max), so we send v0 + a0 control_period.
    command: jax.Array
    multipliers: jax.Array  # (N * C,) constraint multipliers, same order as ``constraints``


# ----------------------------------------------------------------------------------------------
# Model, cost and constraints


def rollout(state: jax.Array, controls: jax.Array, config: MPCConfig) -> jax.Array:
    """States (N+1, 4) from state (4,) under controls (N, 2) (RK4, stage length config.dt)."""
    return dynamics.rollout(state, controls, config.dt, config.stage_unroll)


def _weights(problem: Problem, config: MPCConfig) -> CostWeights:
    if problem.weights is not None:
        return problem.weights
    return CostWeights.from_config(config, jnp.result_type(problem.state.dtype, jnp.float32))


def _safe_norm(d: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(d * d, -1) + _EPS)


def _norm(d: jax.Array, keepdims: bool = False) -> jax.Array:
    """Euclidean norm over the last axis, exactly 0 at 0 with a finite (zero) gradient there."""
    n2 = jnp.sum(d * d, -1, keepdims=keepdims)
    pos = n2 > 1e-24
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


def _tangents(reference: jax.Array) -> jax.Array:
    """Unit tangents (N+1, 2) of a reference path (forward differences, last one backward)."""
    d = jnp.concatenate([reference[1:] - reference[:-1], reference[-1:] - reference[-2:-1]], 0)
    n = _norm(d, keepdims=True)
    fallback = jnp.broadcast_to(jnp.array([1.0, 0.0], reference.dtype), d.shape)
    return jnp.where(n > 1e-6, d / jnp.where(n > 1e-6, n, 1.0), fallback)


@struct.dataclass
class _Stages:
    """Problem data of stages 1..N (leading axis N; a scan slices it per stage)."""

    ref: jax.Array  # (N, 2) reference point
    tangent: jax.Array  # (N, 2) unit tangent of the reference
    obst: jax.Array  # (N, M, 2) pedestrian positions
    normal: jax.Array  # (N, M, 2) half-plane normals (pedestrian -> reference), unit
    plane_on: jax.Array  # (N, M) bool, half-plane active (unmasked, non-degenerate)


@struct.dataclass
class _Context:
    """Everything the stage functions need besides the state."""

    stages: _Stages
    goal: jax.Array  # (2,)
    weights: CostWeights
    clear: jax.Array  # (M,) r_i + robot_radius (+ safety margin inside the solver)
    mask: jax.Array  # (M,) bool
    margin: jax.Array  # () safety margin (0 for the public constraints)


def _context(problem: Problem, config: MPCConfig, margin: float) -> _Context:
    obst = jnp.swapaxes(problem.obstacles[:, 1:], 0, 1)  # (N, M, 2)
    ref = problem.reference[1:]
    d = ref[:, None, :] - obst
    n = _norm(d, keepdims=True)
    normal = d / jnp.where(n > 1e-6, n, 1.0)
    plane_on = (n[..., 0] > 1e-6) & problem.obstacle_mask[None, :]
    if problem.plane_mask is not None:
        plane_on = plane_on & problem.plane_mask[None, :]
    stages = _Stages(ref=ref, tangent=_tangents(problem.reference)[1:], obst=obst,
                     normal=normal, plane_on=plane_on)
    dtype = problem.obstacles.dtype
    return _Context(stages=stages, goal=problem.goal, weights=_weights(problem, config),
                    clear=problem.obstacle_radii + config.robot_radius + margin,
                    mask=problem.obstacle_mask, margin=jnp.asarray(margin, dtype))


def _state_cost(x, st: _Stages, ctx: _Context):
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


def _constraint_values(x, st: _Stages, ctx: _Context, config: MPCConfig):
    """Constraints (..., C) of states x (..., 4): collisions (M), [half-planes (M)], v_min,
    v_max."""
    d = x[..., None, :2] - st.obst  # (..., M, 2)
    parts = [jnp.where(ctx.mask, ctx.clear - _safe_norm(d), _MASKED)]
    if config.half_planes:
        parts.append(jnp.where(st.plane_on, ctx.clear - jnp.sum(st.normal * d, -1), _MASKED))
    v = x[..., 3:4]
    parts += [config.v_min - v, v - config.v_max + ctx.margin]  # stopping stays exact
    return jnp.concatenate(parts, -1)


def _outer2(a, b):
    return a[..., :, None] * b[..., None, :]


def _stage_model(x, st: _Stages, ctx: _Context, lam, mu, config: MPCConfig):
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
    c = _constraint_values(x, st, ctx, config)
    y = jnp.maximum(0.0, lam + mu * c)
    act = jnp.where(y > 0.0, mu, 0.0)
    m = config.max_obstacles
    d = x[..., None, :2] - st.obst
    normals = [d / _safe_norm(d)[..., None]]  # grad_p of -c_collision
    if config.half_planes:
        normals.append(st.normal)  # grad_p of -c_half-plane
    for i, nrm in enumerate(normals):
        sl = slice(i * m, (i + 1) * m)
        g_p = g_p - jnp.sum(y[..., sl, None] * nrm, -2)
        h_pp = h_pp + jnp.sum(act[..., sl, None, None] * _outer2(nrm, nrm), -3)
    g_v = g_v - y[..., -2] + y[..., -1]
    h_v = h_v + act[..., -2] + act[..., -1]
    return g_p, g_v, h_pp, h_v


def _stage_model_full(x, st: _Stages, ctx: _Context, lam, mu, config: MPCConfig):
    """_stage_model as a full gradient (N, 4) and Hessian (N, 4, 4) (heading entries zero)."""
    g_p, g_v, h_pp, h_v = _stage_model(x, st, ctx, lam, mu, config)
    z = jnp.zeros_like(g_v)
    grad = jnp.stack([g_p[..., 0], g_p[..., 1], z, g_v], -1)
    rows = [jnp.stack([h_pp[..., 0, 0], h_pp[..., 0, 1], z, z], -1),
            jnp.stack([h_pp[..., 1, 0], h_pp[..., 1, 1], z, z], -1),
            jnp.stack([z, z, z, z], -1), jnp.stack([z, z, z, h_v], -1)]
    return grad, jnp.stack(rows, -2)


def _control_cost(controls, w: CostWeights):
    return w.w_a * jnp.sum(controls[..., 0] ** 2) + w.w_omega * jnp.sum(controls[..., 1] ** 2)


def objective(controls: jax.Array, problem: Problem, config: MPCConfig) -> jax.Array:
    """Scalar cost of controls (N, 2) (the pedestrians do not enter it; any M)."""
    check_problem(problem, config)
    ctx = _context(problem, config, 0.0)
    states = rollout(problem.state, controls, config)
    return jnp.sum(_state_cost(states[1:], ctx.stages, ctx)) + _control_cost(controls, ctx.weights)


def constraints(controls: jax.Array, problem: Problem, config: MPCConfig) -> jax.Array:
    """Constraint vector (N * C,), stage-major; feasible iff all <= 0 (input bounds excluded).

    Per stage k = 1..N: M collision constraints, [M half-planes], v_min - v_k, v_k - v_max, with
    M = config.max_obstacles slots of ``fit_obstacles(problem, config)``."""
    problem = fit_obstacles(problem, config)
    ctx = _context(problem, config, 0.0)
    states = rollout(problem.state, controls, config)
    return _constraint_values(states[1:], ctx.stages, ctx, config).reshape(-1)


# ----------------------------------------------------------------------------------------------
# Warm starts


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def clip_controls(controls: jax.Array, config: MPCConfig) -> jax.Array:
    hi = jnp.array([config.a_max, config.w_max], controls.dtype)
    return jnp.clip(controls, -hi, hi)


def warm_start_from_path(state: jax.Array, path: jax.Array, config: MPCConfig) -> jax.Array:
    """Controls (N, 2) whose rollout follows path (N+1, 2) (stage k at t = k dt).

    Closed-loop tracking with the model: at each stage the heading is turned toward the next path
    point (at most w_max) and the speed is set so that the average speed over the stage covers the
    remaining distance (slower when the heading error is large), within the bounds.
    """
    dt = config.dt

    def step(s, target):
        d = target - s[:2]
        dist = _norm(d)
        far = dist > 1e-4
        d = jnp.where(far, d, jnp.stack([jnp.cos(s[2]), jnp.sin(s[2])]))
        err = _wrap(jnp.arctan2(d[1], d[0]) - s[2])
        omega = jnp.clip(err / dt, -config.w_max, config.w_max)
        v_des = dist / dt * jnp.maximum(jnp.cos(err), 0.0)
        v_next = jnp.clip(2.0 * v_des - s[3], config.v_min, config.v_max)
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


def straight_reference(state: jax.Array, goal: jax.Array, config: MPCConfig,
                       speed: float | None = None) -> jax.Array:
    """Path (N+1, 2) from the robot toward the goal at constant speed (v_max), stopping there."""
    speed = config.v_max if speed is None else speed
    d = goal - state[:2]
    dist = _norm(d)
    direction = jnp.where(dist > 1e-6, d / jnp.where(dist > 1e-6, dist, 1.0),
                          jnp.stack([jnp.cos(state[2]), jnp.sin(state[2])]))
    s = jnp.minimum(speed * config.dt * jnp.arange(config.horizon_steps + 1), dist)
    return state[:2] + s[:, None] * direction


# ----------------------------------------------------------------------------------------------
# Problem construction


def _shape_error(name: str, expected: str, got) -> ValueError:
    return ValueError(f"{name} must have shape {expected}, got {tuple(got)}")


def check_problem(problem: Problem, config: MPCConfig) -> int:
    """Check the shapes of problem against config (static, at trace time); returns M.

    state (4,), goal (2,), reference (N+1, 2), obstacles (M, N+1, 2), obstacle_radii (M,),
    obstacle_mask (M,), plane_mask (M,) or None, with N = config.horizon_steps and any M >= 0.
    Raises a one-line ValueError naming the expected shape.
    """
    n1 = config.horizon_steps + 1
    shape = lambda a: tuple(jnp.shape(a))
    for name, got, want, text in (("state", shape(problem.state), (4,), "(4,)"),
                                  ("goal", shape(problem.goal), (2,), "(2,)"),
                                  ("reference", shape(problem.reference), (n1, 2),
                                   f"(N+1, 2) = ({n1}, 2)")):
        if got != want:
            raise _shape_error(f"Problem.{name}", text, got)
    obst = shape(problem.obstacles)
    if len(obst) != 3 or obst[1:] != (n1, 2):
        raise _shape_error("Problem.obstacles", f"(M, N+1, 2) = (M, {n1}, 2)", obst)
    m = obst[0]
    per_ped = [("obstacle_radii", problem.obstacle_radii), ("obstacle_mask", problem.obstacle_mask)]
    if problem.plane_mask is not None:
        per_ped.append(("plane_mask", problem.plane_mask))
    for name, a in per_ped:
        if shape(a) != (m,):
            raise _shape_error(f"Problem.{name}", f"(M,) = ({m},) (one per obstacle)", shape(a))
    return m


def fit_obstacles(problem: Problem, config: MPCConfig) -> Problem:
    """problem with exactly config.max_obstacles pedestrian slots (the solver's capacity).

    M == max_obstacles: problem itself, unchanged. Fewer: masked slots (1 km away, radius 0)
    appended. More: the max_obstacles most relevant are kept, ordered by relevance: the smallest
    stage-matched gap min_k |o_i,k - reference_k| - r_i over stages k = 0..N (m; reference_0 is
    normally the robot, so pedestrians near it now count too); masked pedestrians come last.
    Shapes are checked first (``check_problem``).
    """
    m, cap = check_problem(problem, config), config.max_obstacles
    if m == cap:
        return problem
    obst, radii, mask, planes = (problem.obstacles, problem.obstacle_radii,
                                 problem.obstacle_mask, problem.plane_mask)
    if m < cap:
        pad = cap - m
        far = jnp.broadcast_to((problem.state[:2] + 1e3).astype(obst.dtype),
                               (pad,) + obst.shape[1:])
        obst = jnp.concatenate([obst, far], 0)
        radii = jnp.concatenate([radii, jnp.zeros((pad,), radii.dtype)])
        mask = jnp.concatenate([mask, jnp.zeros((pad,), bool)])
        if planes is not None:
            planes = jnp.concatenate([planes, jnp.zeros((pad,), bool)])
    else:
        gap = jnp.min(_safe_norm(obst - problem.reference[None].astype(obst.dtype)), -1) - radii
        _, idx = jax.lax.top_k(-jnp.where(mask, gap, jnp.inf), cap)
        obst, radii, mask = obst[idx], radii[idx], mask[idx]
        planes = None if planes is None else planes[idx]
    return problem.replace(obstacles=obst, obstacle_radii=radii, obstacle_mask=mask,
                           plane_mask=planes)


def nearest_obstacles(state, positions, radii, mask, max_obstacles: int):
    """The max_obstacles pedestrians nearest the robot now (stage 0), padded and masked.

    positions (P, N+1, 2), radii (P,), mask (P,) bool -> (M, N+1, 2), (M,), (M,) with M =
    max_obstacles; distance counts from the disk's edge; masked and padding entries come last.
    """
    p = positions.shape[0]
    if p < max_obstacles:
        pad = max_obstacles - p
        far = jnp.broadcast_to((state[:2] + 1e3).astype(positions.dtype),
                               (pad,) + positions.shape[1:])
        positions = jnp.concatenate([positions, far], 0)
        radii = jnp.concatenate([radii, jnp.zeros((pad,), radii.dtype)])
        mask = jnp.concatenate([mask, jnp.zeros((pad,), bool)])
    gap = _safe_norm(positions[:, 0] - state[:2]) - radii
    gap = jnp.where(mask, gap, jnp.inf)
    _, idx = jax.lax.top_k(-gap, max_obstacles)
    return positions[idx], radii[idx], mask[idx]


def make_problem(state, goal, positions, config: MPCConfig, radii=None, mask=None,
                 reference=None, weights: CostWeights | None = None) -> Problem:
    """Problem from P >= 0 pedestrians' predictions (P, N+1, 2) (m; an empty array: none).

    The problem has config.max_obstacles slots: with more pedestrians, the max_obstacles nearest
    the robot now (stage 0, from the disk's edge) are kept; with fewer, the rest are masked
    padding (``nearest_obstacles``). radii (P,) default to config.pedestrian_radius, mask (P,)
    to all True, reference (N+1, 2) to the straight line to the goal at v_max. Wrong shapes
    raise a one-line ValueError.
    """
    n1 = config.horizon_steps + 1
    state = jnp.asarray(state)
    goal = jnp.asarray(goal, state.dtype)
    positions = jnp.asarray(positions, state.dtype)
    if positions.size == 0:
        positions = positions.reshape(0, n1, 2)
    if positions.ndim != 3 or positions.shape[1:] != (n1, 2):
        raise _shape_error("make_problem positions", f"(P, N+1, 2) = (P, {n1}, 2)",
                           positions.shape)
    n = positions.shape[0]
    radii = (jnp.full((n,), config.pedestrian_radius, state.dtype) if radii is None
             else jnp.asarray(radii, state.dtype))
    mask = jnp.ones((n,), bool) if mask is None else jnp.asarray(mask, bool)
    for name, a in (("radii", radii), ("mask", mask)):
        if a.shape != (n,):
            raise _shape_error(f"make_problem {name}", f"(P,) = ({n},)", a.shape)
    if n == 0:
        positions = jnp.zeros((1, config.horizon_steps + 1, 2), state.dtype)
        radii, mask = jnp.zeros((1,), state.dtype), jnp.zeros((1,), bool)
    obst, r, m = nearest_obstacles(state, positions, radii, mask, config.max_obstacles)
    ref = straight_reference(state, goal, config) if reference is None else reference
    problem = Problem(state, goal, jnp.asarray(ref, state.dtype), obst, r, m, weights)
    check_problem(problem, config)
    return problem


def constant_velocity(positions: jax.Array, velocities: jax.Array, config: MPCConfig) -> jax.Array:
    """Constant-velocity predictions (P, N+1, 2) from positions and velocities (P, 2)."""
    t = config.dt * jnp.arange(config.horizon_steps + 1, dtype=positions.dtype)
    return positions[:, None, :] + t[None, :, None] * velocities[:, None, :]


# ----------------------------------------------------------------------------------------------
# Solver


def _al_penalty(c, lam, mu):
    """PHR augmented-Lagrangian term for c <= 0, summed over the last axis:
    (max(0, lam + mu c)^2 - lam^2) / (2 mu), written without cancellation (lam can be large)."""
    on = lam + mu * c > 0.0
    return jnp.sum(jnp.where(on, lam * c + 0.5 * mu * c * c, -0.5 * lam * lam / mu), -1)


# Small dense algebra written as broadcast-multiply-reduce: inside scan bodies on CPU, dot ops on
# 4 x 4 matrices are separate, comparatively slow, kernels; these fuse.
def _mv(m, v):
    return jnp.sum(m * v[..., None, :], -1)


def _mm(a, b):
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], -2)


def _inv2(m):
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return jnp.stack([jnp.stack([m[1, 1], -m[0, 1]]), jnp.stack([-m[1, 0], m[0, 0]])]) / det


def _riccati(a, b, u, q, hq, lm, r_diag, hi, unroll=1):
    """Backward Riccati recursion of the Gauss-Newton (Levenberg-Marquardt) model.

    a (N, 4, 4), b (N, 4, 2): dynamics Jacobians; u (N, 2) controls; q (N, 4), hq (N, 4, 4):
    gradient / Hessian of the stage terms at states 1..N; lm: damping added to the control Hessian.
    Controls at a bound whose gradient points outward are frozen (projected Newton): their
    feedforward and feedback are zero. Returns feedforward (N, 2) and gains (N, 2, 4).
    """
    dtype = u.dtype
    z = jnp.concatenate([a, b], -1)  # (N, 4, 6): [A B]
    zt = jnp.swapaxes(z, -1, -2)
    r = r_diag * u
    add_q = jnp.concatenate([jnp.zeros((1, 4), dtype), q[:-1]], 0)  # stage k's own terms
    add_h = jnp.concatenate([jnp.zeros((1, 4, 4), dtype), hq[:-1]], 0)
    reg = jnp.diag(r_diag) + lm * jnp.eye(2, dtype=dtype)

    def body(carry, inp):
        v, vv, p = carry  # value gradient and Hessian, cost adjoint, at x_{k+1}
        zk, ztk, uk, rk, aq, ah = inp
        m = _mm(ztk, _mm(vv, zk))  # (6, 6): [[A'VA, A'VB], [B'VA, B'VB]]
        g = _mm(ztk, jnp.stack([v, p], -1))  # (6, 2): Z'v, Z'p
        qu, grad_u = rk + g[4:, 0], rk + g[4:, 1]  # grad_u: exact gradient w.r.t. u_k
        qux = m[4:, :4]
        frozen = ((uk <= -hi + 1e-6) & (grad_u > 0)) | ((uk >= hi - 1e-6) & (grad_u < 0))
        free = 1.0 - frozen.astype(dtype)
        inv = _inv2((m[4:, 4:] + reg) * (free[:, None] * free[None, :]) + jnp.diag(1.0 - free))
        inv = inv * (free[:, None] * free[None, :])
        k = -_mv(inv, qu)
        gain = -_mm(inv, qux)
        v_new = g[:4, 0] + _mv(qux.T, k) + aq
        vv_new = m[:4, :4] + _mm(qux.T, gain) + ah
        return (v_new, 0.5 * (vv_new + vv_new.T), g[:4, 1] + aq), (k, gain)

    init = (q[-1], hq[-1], q[-1])
    _, (k, gain) = jax.lax.scan(body, init, (z, zt, u, r, add_q, add_h), reverse=True,
                                unroll=unroll)
    return k, gain


def _al_solve(u0, problem: Problem, config: MPCConfig):
    """Augmented Lagrangian; inner steps: box-projected Gauss-Newton by a Riccati recursion.

    Returns (controls, multipliers (N, C), Gauss-Newton iterations)."""
    dtype = u0.dtype
    dt = config.dt
    ctx = _context(problem, config, config.safety_margin)
    st = ctx.stages
    w = ctx.weights
    hi = jnp.array([config.a_max, config.w_max], dtype)
    r_diag = jnp.stack([2.0 * w.w_a, 2.0 * w.w_omega]).astype(dtype)
    alphas = jnp.asarray(_ALPHAS, dtype)
    margins = jnp.full((config.n_constraints_per_stage,), config.safety_margin, dtype)
    margins = margins.at[-2].set(0.0)  # v_min carries no margin
    step_jac = jax.vmap(jax.jacfwd(lambda x, u: dynamics.rk4_step(x, u, dt), (0, 1)))

    def merit(states, u, lam, mu):
        x = states[1:]
        per_stage = _state_cost(x, st, ctx) + _al_penalty(
            _constraint_values(x, st, ctx, config), lam, mu)
        return jnp.sum(per_stage) + _control_cost(u, w)

    def forward(alpha, states, u, k, gain):
        def body(x, inp):
            xb, ub, kk, gk = inp
            un = jnp.clip(ub + alpha * kk + _mv(gk, x - xb), -hi, hi)
            xn = dynamics.rk4_step(x, un, dt)
            return xn, (xn, un)

        _, (xs, us) = jax.lax.scan(body, states[0], (states[:-1], u, k, gain),
                                   unroll=config.stage_unroll)
        return jnp.concatenate([states[:1], xs], 0), us

    def line_search_sequential(states, u, m0, k, gain, lam, mu):
        def try_alpha(c):
            i, _, xs, us, m = c
            xs_new, us_new = forward(alphas[i], states, u, k, gain)
            m_new = merit(xs_new, us_new, lam, mu)
            ok = m_new < m0
            return (i + 1, ok, jnp.where(ok, xs_new, xs), jnp.where(ok, us_new, us),
                    jnp.where(ok, m_new, m))

        return jax.lax.while_loop(lambda c: (c[0] < alphas.shape[0]) & ~c[1], try_alpha,
                                  (jnp.asarray(0), jnp.asarray(False), states, u, m0))

    def line_search_parallel(states, u, m0, k, gain, lam, mu):
        # Every step size at once; the first that lowers the merit wins (as in the sequential
        # search, which would have stopped there).
        xs_all, us_all = jax.vmap(lambda a: forward(a, states, u, k, gain))(alphas)
        m_all = jax.vmap(lambda xs, us: merit(xs, us, lam, mu))(xs_all, us_all)
        accepted = m_all < m0
        ok = jnp.any(accepted)
        first = jnp.argmax(accepted)
        i = jnp.where(ok, first + 1, alphas.shape[0])
        return (i, ok, jnp.where(ok, xs_all[first], states), jnp.where(ok, us_all[first], u),
                jnp.where(ok, m_all[first], m0))

    line_search = line_search_parallel if config.schedule == "fixed" else line_search_sequential

    def gn_step(carry, lam, mu):
        states, u, m0, lm = carry
        a, b = step_jac(states[:-1], u)
        q, hq = _stage_model_full(states[1:], st, ctx, lam, mu, config)
        k, gain = _riccati(a, b, u, q, hq, lm, r_diag, hi, config.stage_unroll)
        i, ok, states_new, u_new, m_new = line_search(states, u, m0, k, gain, lam, mu)
        # Levenberg-Marquardt: relax after a full step, stiffen after a shortened or failed one.
        lm = jnp.where(ok & (i == 1), lm * config.lm_decrease,
                       jnp.where(ok, lm * config.lm_increase, lm * config.lm_increase**2))
        lm = jnp.clip(lm, config.lm_min, config.lm_max)
        return states_new, u_new, m_new, lm

    def outer(carry):
        states, u, lm, lam, mu, it, _, prev = carry
        m0 = merit(states, u, lam, mu)

        def inner(c, _):
            return gn_step(c, lam, mu), None

        (states, u, m, lm), _ = jax.lax.scan(inner, (states, u, m0, lm), None,
                                             length=config.inner_iterations)
        c = _constraint_values(states[1:], st, ctx, config)
        lam = jnp.maximum(0.0, lam + mu * c)
        viol = jnp.max(c - margins)  # violation of the true constraints
        converged = (viol <= 0.5 * config.tolerance) & (
            jnp.abs(prev - m) <= config.early_stop_rtol * (1.0 + jnp.abs(m)))
        if config.penalty_update == "violated":  # per constraint: grow where still violated
            mu = jnp.where(c > 0.0, jnp.minimum(mu * config.mu_growth, config.mu_max), mu)
        else:
            mu = jnp.minimum(mu * config.mu_growth, config.mu_max)
        return states, u, lm, lam, mu, it + 1, converged, m

    states0 = rollout(problem.state, u0, config)
    lam0 = jnp.zeros((config.horizon_steps, config.n_constraints_per_stage), dtype)
    init = (states0, u0, jnp.asarray(config.lm_init, dtype), lam0,
            jnp.full(lam0.shape, config.mu_init, dtype), jnp.asarray(0), jnp.asarray(False),
            jnp.asarray(jnp.inf, dtype))
    if config.schedule == "fixed":  # the whole budget; a converged problem stays frozen
        def outer_frozen(carry, _):
            return _where(carry[6], carry, outer(carry)), None

        (_, u, _, lam, _, it, _, _), _ = jax.lax.scan(outer_frozen, init, None,
                                                     length=config.outer_iterations)
    else:
        _, u, _, lam, _, it, _, _ = jax.lax.while_loop(
            lambda c: (c[5] < config.outer_iterations) & ~c[6], outer, init)
    return u, lam, it * config.inner_iterations


def _failure_command(plan_command, g, problem: Problem, config: MPCConfig) -> jax.Array:
    """The command of an infeasible solve (config.on_failure): the brake, or the plan's first
    command where the plan's constraints g (N * C,) are violated less than braking's over the
    first failure_stages stages."""
    brake = _brake_command(problem.state, config)
    if config.on_failure == "brake":
        return brake
    c, k = config.n_constraints_per_stage, config.failure_stages
    g_brake = constraints(brake_controls(problem.state, config), problem, config)
    near = lambda x: jnp.max(x.reshape(config.horizon_steps, c)[:k])
    return jnp.where(near(g) < near(g_brake), plan_command, brake)


def _where(flag, a, b):
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)


def _brake_command(state: jax.Array, config: MPCConfig) -> jax.Array:
    v = jnp.maximum(state[3] - config.brake_deceleration * config.control_period, config.v_min)
    return jnp.stack([v, jnp.zeros_like(v)])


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
    state, ref = problem.state, problem.reference
    if init_controls is None:
        init_controls = warm_start_from_path(state, ref, config)
    cands = [clip_controls(jnp.asarray(init_controls, state.dtype), config)]
    if config.warm_start_offsets:
        tang = _tangents(ref)
        normal = jnp.stack([-tang[:, 1], tang[:, 0]], -1)
        ramp = jnp.minimum(1.0, jnp.arange(ref.shape[0], dtype=ref.dtype) / 10.0)[:, None]
        paths = jnp.stack([ref + d * ramp * normal for d in config.warm_start_offsets])
        cands += list(jax.vmap(lambda p: warm_start_from_path(state, p, config))(paths))
    if config.warm_start_brake:
        cands.append(brake_controls(state, config))
    if len(cands) == 1:
        return cands[0]
    cands = jnp.stack(cands)

    def score(u):
        return objective(u, problem, config) + 1e3 * jnp.sum(
            jnp.maximum(constraints(u, problem, config), 0.0))

    return cands[jnp.argmin(jax.vmap(score)(cands))]


def solve(problem: Problem, config: MPCConfig = MPCConfig(), init_controls=None,
          multi_start: bool = True) -> Solution:
    """Solve one MPC problem; warm start init_controls (N, 2), default: track problem.reference.

    With multi_start, the start is the best of init_controls and the extra candidates of
    ``initial_guess`` (config.warm_start_offsets, config.warm_start_brake); without it, exactly
    init_controls. jit with config static. Gradients of ``objective`` w.r.t. problem data follow
    the envelope theorem (see module docstring); nothing is differentiated through the iterations.

    Any number M >= 0 of pedestrians: the problem is first fitted to the config.max_obstacles
    constraint slots (``fit_obstacles``: padding with masked slots, or keeping the pedestrians
    nearest problem.reference over the horizon; M = 0 is a free-space solve). Solution.multipliers
    follow the fitted slots. Wrong shapes raise a one-line ValueError (``check_problem``).
    """
    problem = fit_obstacles(problem, config)
    n = config.horizon_steps
    if init_controls is not None and jnp.shape(init_controls) != (n, 2):
        raise _shape_error("solve init_controls", f"(N, 2) = ({n}, 2)", jnp.shape(init_controls))
    fixed = jax.lax.stop_gradient(problem)
    dtype = jnp.result_type(fixed.state.dtype, jnp.float32)
    if init_controls is None:
        init_controls = warm_start_from_path(fixed.state, fixed.reference, config)
    init_controls = jax.lax.stop_gradient(jnp.asarray(init_controls, dtype))
    if multi_start:
        init_controls = initial_guess(fixed, config, init_controls)
    u0 = clip_controls(init_controls, config)
    u, lam, iterations = _al_solve(u0, fixed, config)
    u = jax.lax.stop_gradient(u)
    lam = jax.lax.stop_gradient(lam.reshape(-1))
    states = rollout(fixed.state, u, config)
    g = constraints(u, fixed, config)
    max_violation = jnp.max(g)
    feasible = max_violation <= config.tolerance
    # Envelope theorem: value J(u*), derivative of the Lagrangian at (u*, lambda*).
    lagrangian = objective(u, problem, config) + jnp.dot(lam, constraints(u, problem, config))
    value = objective(u, fixed, config) + lagrangian - jax.lax.stop_gradient(lagrangian)
    v_cmd = jnp.clip(fixed.state[3] + u[0, 0] * config.control_period, config.v_min,
                     config.v_max)
    plan_command = jnp.stack([v_cmd, u[0, 1]])
    command = jnp.where(feasible, plan_command, _failure_command(plan_command, g, fixed, config))
    return Solution(controls=u, states=states, objective=value, max_violation=max_violation,
                    feasible=feasible, fallback=~feasible, iterations=iterations,
                    command=command, multipliers=lam)


# ----------------------------------------------------------------------------------------------
# Guidance classes in parallel (T-MPC)


@struct.dataclass
class ClassSolution:
    best: Solution  # the selected class's solution (its command is the one to send)
    index: jax.Array  # () selected class
    found: jax.Array  # () bool, some class was valid and feasible (else best.fallback is set)
    costs: jax.Array  # (K,) objectives after the consistency factor, inf where not eligible
    objectives: jax.Array  # (K,)
    feasible: jax.Array  # (K,) bool
    h: jax.Array  # (M,) H of the selected class (zeros without h_ref), for the next step
    solutions: Solution  # all K solutions, stacked


def solve_classes(problem: Problem, references: jax.Array, ref_valid: jax.Array,
                  config: MPCConfig = MPCConfig(), h_ref: jax.Array | None = None,
                  previous_h: jax.Array | None = None, previous_found=False,
                  init_controls: jax.Array | None = None) -> ClassSolution:
    """Solve one MPC per guidance class in parallel and select the cheapest feasible one.

    references (K, N+1, 2) guidance paths, ref_valid (K,), h_ref (K, M) their H-signatures w.r.t.
    problem.obstacles (same pedestrian order as previous_h). Each class is warm-started from its
    path (or from init_controls (K, N, 2)) and, with config.half_planes, constrained to its side of
    every pedestrian. The class matching previous_h (when previous_found) has its cost divided by
    config.consistency. If no class is valid and feasible, the cheapest valid class's solution is
    returned with the failure command (config.on_failure) and fallback set.

    Any M >= 0 pedestrians (h_ref, previous_h and ClassSolution.h keep the caller's M): every class
    is solved on the same config.max_obstacles slots, ``fit_obstacles`` w.r.t. problem.reference.
    """
    m = check_problem(problem, config)
    n1 = config.horizon_steps + 1
    if references.ndim != 3 or references.shape[1:] != (n1, 2):
        raise _shape_error("solve_classes references", f"(K, N+1, 2) = (K, {n1}, 2)",
                           references.shape)
    k = references.shape[0]
    for name, a, want in (("ref_valid", ref_valid, (k,)), ("h_ref", h_ref, (k, m)),
                          ("previous_h", previous_h, (m,)),
                          ("init_controls", init_controls, (k, n1 - 1, 2))):
        if a is not None and tuple(jnp.shape(a)) != want:
            raise _shape_error(f"solve_classes {name}", str(want), jnp.shape(a))
    mask = problem.obstacle_mask  # the caller's pedestrians (for the class match)
    problem = fit_obstacles(problem, config)

    def one(ref, init):
        p = problem.replace(reference=ref)
        return solve(p, config, init, multi_start=False)

    if init_controls is None:
        sols = jax.vmap(lambda r: one(r, None))(references)
    else:
        sols = jax.vmap(one)(references, init_controls)
    objectives = sols.objective
    factor = jnp.ones((k,), objectives.dtype)
    if h_ref is not None and previous_h is not None:
        idx, hit = match_class(previous_h, h_ref, ref_valid, mask)
        matched = hit & jnp.asarray(previous_found)
        factor = jnp.where(matched & (jnp.arange(k) == idx), 1.0 / config.consistency, 1.0)
    eligible = ref_valid & sols.feasible
    costs = jnp.where(eligible, objectives * factor, jnp.inf)
    found = jnp.any(eligible)
    backup = jnp.argmin(jnp.where(ref_valid, objectives, jnp.inf))
    index = jnp.where(found, jnp.argmin(costs), backup)
    best = jax.tree_util.tree_map(lambda a: a[index], sols)
    failed = (best.command if config.on_failure == "least_violation"  # its own failure rule
              else _brake_command(problem.state, config))
    best = best.replace(command=jnp.where(found, best.command, failed), fallback=~found)
    h = (jnp.zeros(mask.shape, objectives.dtype) if h_ref is None
         else h_ref[index])
    return ClassSolution(best=best, index=index, found=found, costs=costs, objectives=objectives,
                         feasible=sols.feasible, h=h, solutions=sols)


# ----------------------------------------------------------------------------------------------
# Random crowd problems and the quality check against a general NLP solver (scipy SLSQP)


def random_problem(key: jax.Array, config: MPCConfig = MPCConfig(), n_pedestrians: int = 12,
                   min_start_distance: float = 1.2, brake_safe: bool = True,
                   tries: int = 8) -> Problem:
    """A random crowd problem (for tests and benchmarks).

    Robot at the origin with heading in [-0.5, 0.5] rad and speed in [0, v_max], goal 6-12 m ahead
    (bearing within 0.4 rad); pedestrians in a 16 x 8 m area at least min_start_distance from the
    robot, walking at constant velocity (0.5-1.6 m/s, any direction). The reference is the straight
    line to the goal. With brake_safe, every pedestrian is drawn (up to ``tries`` times, else
    masked) so that its prediction keeps 0.05 m more than the clearance from the robot braking at
    a_max: the problem then has a feasible solution (the brake), i.e. collisions are avoidable.
    """
    ks = jax.random.split(key, 7)
    speed0 = jax.random.uniform(ks[0], (), minval=0.0, maxval=config.v_max)
    psi0 = jax.random.uniform(ks[1], (), minval=-0.5, maxval=0.5)
    state = jnp.stack([0.0, 0.0, psi0, speed0])
    goal_dist = jax.random.uniform(ks[2], (), minval=6.0, maxval=12.0)
    goal_ang = jax.random.uniform(ks[3], (), minval=-0.4, maxval=0.4)
    goal = goal_dist * jnp.stack([jnp.cos(goal_ang), jnp.sin(goal_ang)])
    shape = (tries, n_pedestrians)
    pos = jax.random.uniform(ks[4], shape + (2,), minval=jnp.array([-2.0, -4.0]),
                             maxval=jnp.array([14.0, 4.0]))
    r = _safe_norm(pos)
    pos = jnp.where((r < min_start_distance)[..., None],
                    pos / r[..., None] * min_start_distance, pos)
    heading = jax.random.uniform(ks[5], shape, minval=-jnp.pi, maxval=jnp.pi)
    speed = jax.random.uniform(ks[6], shape, minval=0.5, maxval=1.6)
    vel = speed[..., None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    paths = jax.vmap(lambda p, v: constant_velocity(p, v, config))(pos, vel)  # (T, P, N+1, 2)
    mask = jnp.ones((n_pedestrians,), bool)
    if brake_safe:
        brake = rollout(state, brake_controls(state, config), config)[1:, :2]
        gap = jnp.min(_safe_norm(paths[:, :, 1:] - brake), -1)
        ok = gap >= config.pedestrian_radius + config.robot_radius + 0.05  # (T, P)
        first = jnp.argmax(ok, 0)
        paths = jnp.take_along_axis(paths, first[None, :, None, None], 0)[0]
        mask = jnp.any(ok, 0)
    else:
        paths = paths[0]
    return make_problem(state, goal, paths, config, mask=mask)


def _to_float64(tree):
    return jax.tree_util.tree_map(
        lambda a: jnp.asarray(np.asarray(a), jnp.float64) if np.asarray(a).dtype.kind == "f"
        else jnp.asarray(a), tree)


def compare_with_slsqp(problems: Problem, config: MPCConfig = MPCConfig(),
                       solutions: Solution | None = None, maxiter: int = 200,
                       feasibility_tol: float = 1e-6) -> dict:
    """Quality of ``solve`` against scipy's SLSQP (float64) started from our solution.

    problems: a batch (leading axis) of Problem; solutions: their ``solve`` results (computed in
    one vmapped call if None). SLSQP minimises the same ``objective`` subject to the same
    ``constraints`` and input bounds, with jax (float64) gradients and constraint Jacobians. The gap
    (J_ours - J_slsqp) / |J_ours| is taken where both are feasible (SLSQP within feasibility_tol);
    a positive gap means SLSQP improved on us. Returns rates, gap statistics and iteration counts.
    Needs scipy (a dev dependency); runs on the host, one problem at a time.
    """
    import time

    from scipy.optimize import minimize

    if solutions is None:
        solutions = jax.jit(jax.vmap(lambda p: solve(p, config)))(problems)
    n = problems.state.shape[0]
    shape = (config.horizon_steps, 2)
    bounds = [(-config.a_max, config.a_max), (-config.w_max, config.w_max)] * shape[0]
    gaps, iters, feasible, seconds = [], [], [], []
    enable_x64 = (jax.enable_x64 if hasattr(jax, "enable_x64")
                  else jax.experimental.enable_x64)  # older jax
    with enable_x64(True):
        fun = jax.jit(lambda u, p: objective(u.reshape(shape), p, config))
        grad = jax.jit(jax.grad(lambda u, p: objective(u.reshape(shape), p, config)))
        cons = jax.jit(lambda u, p: -constraints(u.reshape(shape), p, config))  # SLSQP: >= 0
        jac = jax.jit(jax.jacfwd(lambda u, p: -constraints(u.reshape(shape), p, config)))
        for i in range(n):
            p = _to_float64(jax.tree_util.tree_map(lambda a, i=i: a[i], problems))
            u0 = np.asarray(solutions.controls[i], np.float64).reshape(-1)
            j_ours = float(fun(u0, p))
            t0 = time.perf_counter()
            res = minimize(
                lambda u, p=p: float(fun(u, p)), u0, jac=lambda u, p=p: np.asarray(grad(u, p)),
                method="SLSQP", bounds=bounds, options={"maxiter": maxiter, "ftol": 1e-10},
                constraints=[{"type": "ineq", "fun": lambda u, p=p: np.asarray(cons(u, p)),
                              "jac": lambda u, p=p: np.asarray(jac(u, p))}])
            seconds.append(time.perf_counter() - t0)
            ok = float(np.max(-np.asarray(cons(res.x, p)))) <= feasibility_tol
            feasible.append(ok)
            iters.append(int(res.nit))
            if ok and bool(solutions.feasible[i]):
                gaps.append((j_ours - float(res.fun)) / max(abs(j_ours), 1e-9))
    gaps = np.asarray(gaps)
    stat = lambda f: float(f(gaps)) if gaps.size else float("nan")
    its = np.asarray(solutions.iterations)
    return {
        "n_problems": int(n),
        "feasible_rate": float(np.mean(np.asarray(solutions.feasible))),
        "max_violation_max": float(np.max(np.asarray(solutions.max_violation))),
        "iterations_mean": float(its.mean()),
        "iterations_p99": float(np.percentile(its, 99)),
        "iterations_max": int(its.max()),
        "slsqp_feasible_rate": float(np.mean(feasible)),
        "n_compared": int(gaps.size),
        "gap_median": stat(np.median),
        "gap_p95": stat(lambda g: np.percentile(g, 95)),
        "gap_max": stat(np.max),
        "frac_gap_le_2pct": stat(lambda g: np.mean(g <= 0.02)),
        "slsqp_iterations_mean": float(np.mean(iters)),
        "slsqp_seconds_mean": float(np.mean(seconds)),
    }
