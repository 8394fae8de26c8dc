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

Solver (``solver``): augmented Lagrangian (Powell-Hestenes-Rockafellar) around an iLQR-style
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
Gauss-Newton on the controls (see docs/history/benchmarks-2026-12.md, section "MPC"), and per
iteration it is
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

Modules, one idea each: ``config`` (MPCConfig, CostWeights, Problem, Solution), ``building``
(make_problem, fit_obstacles, check_problem, ...), ``problem`` (objective, constraints and their
stage model), ``warm_start`` (starting points, shift) and ``solver`` (the AL-iLQR, ``solve``).
"""

from __future__ import annotations

from shine_jax.mpc.building import (
    check_problem,
    fit_obstacles,
    make_problem,
    nearest_obstacles,
    straight_reference,
)
from shine_jax.mpc.config import (
    DERIVATIVES,
    ON_FAILURE,
    PENALTY_UPDATES,
    SCHEDULES,
    STAGE_ALGEBRAS,
    CostWeights,
    MPCConfig,
    Problem,
    Solution,
)
from shine_jax.mpc.problem import constraints, objective, rollout
from shine_jax.mpc.solver import brake_command, solve
from shine_jax.mpc.warm_start import (
    brake_controls,
    clip_controls,
    initial_guess,
    shift,
    warm_start_from_path,
)

__all__ = [
    "DERIVATIVES", "ON_FAILURE", "PENALTY_UPDATES", "SCHEDULES", "STAGE_ALGEBRAS", "CostWeights",
    "MPCConfig",
    "Problem", "Solution", "brake_command", "brake_controls", "check_problem", "clip_controls",
    "constraints", "fit_obstacles", "initial_guess", "make_problem", "nearest_obstacles",
    "objective", "rollout", "shift", "solve", "straight_reference", "warm_start_from_path",
]
