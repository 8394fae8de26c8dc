"""What an MPC problem is: the static settings (MPCConfig), the cost weights as a pytree, one
problem's data (Problem) and the solver's answer (Solution), with the package's constants."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.errors import check_choice

NORM_EPS = 1e-9  #: added inside square roots of squared distances (numerics.smooth_norm)
NORM_TINY = 1e-24  #: squared norms at or below it count as 0 (numerics.norm)
SCHEDULES = ("adaptive", "fixed")  # MPCConfig.schedule
ON_FAILURE = ("brake", "least_violation")  # MPCConfig.on_failure
PENALTY_UPDATES = ("violated", "all")  # MPCConfig.penalty_update
DERIVATIVES = ("implicit", "unrolled")  # MPCConfig.derivative
STAGE_ALGEBRAS = ("matrix", "scalar", "kernel")  # MPCConfig.stage_algebra (mpc.riccati)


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
    #: How the two stage recursions (mpc.riccati) write a stage's small matrices: "matrix"
    #: (arrays and reductions) or "scalar" (one array per entry, elementwise only: a stage
    #: fuses into one GPU kernel). The same arithmetic up to the order of sums. "kernel": the
    #: scalar algebra's stages inside one kernel per recursion (mpc.stage_kernels: Pallas,
    #: Triton on a GPU, its interpreter elsewhere; no derivative through it, so not with
    #: derivative="unrolled").
    stage_algebra: str = "matrix"
    #: The command when no feasible plan is found. "brake" (the reference): decelerate at
    #: brake_deceleration, omega = 0. "least_violation": follow the solver's infeasible plan
    #: when its predicted constraint violation over the first failure_stages stages (1 s) is
    #: smaller than that of braking at a_max, else brake: with v_min = 0 a stopped robot
    #: cannot get out of a pedestrian's way, and in the corridor most collisions of the MPC
    #: planners are pedestrians walking into a robot that braked
    #: (docs/history/benchmarks-2026-12.md).
    on_failure: str = "brake"
    failure_stages: int = 5
    #: Which quantity the solution's derivatives are of. "implicit" (default): of the KKT point
    #: the solver converges to (``mpc.implicit``: the implicit function theorem at the returned
    #: iterate's active set; free unless differentiated). It is not the derivative of the
    #: iterate returned when the budget or the early stop ends the solve before convergence
    #: (benchmarks/derivative_check.py measures the gap; docs/differentiable.md, "Which
    #: derivative"). "unrolled": of the returned iterate itself, by differentiating through
    #: the solver's iterations (run with the "fixed" schedule, which gives the same iterates:
    #: reverse mode cannot pass a while_loop); memory and time grow with the budget.
    derivative: str = "implicit"

    def __post_init__(self):
        for name, valid in (("schedule", SCHEDULES), ("on_failure", ON_FAILURE),
                            ("stage_algebra", STAGE_ALGEBRAS),
                            ("penalty_update", PENALTY_UPDATES), ("derivative", DERIVATIVES)):
            check_choice(getattr(self, name), valid, name=f"MPCConfig.{name}")
        if not 1 <= self.failure_stages <= self.horizon_steps:
            raise ValueError("failure_stages must be in 1..horizon_steps")
        if self.stage_unroll < 1:
            raise ValueError("stage_unroll must be at least 1")
        if self.stage_algebra == "kernel" and self.derivative == "unrolled":
            raise ValueError('MPCConfig.stage_algebra="kernel" has no derivative: use "scalar" '
                             'with derivative="unrolled"')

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
        """The config's default weights as () arrays of dtype."""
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
    #: () m/s: the speed limit in place of config.v_max (an array, so that it can be
    #: differentiated: the v <= v_max constraints, the command's clip, the warm starts and the
    #: straight reference follow it); None: config.v_max
    v_max: jax.Array | None = None


@struct.dataclass
class Solution:
    """``solve``'s answer for one problem (N stages, C = config.n_constraints_per_stage)."""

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
