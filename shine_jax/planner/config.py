"""PlannerConfig: the planner's static settings and the quantities its stages share."""

from __future__ import annotations

import dataclasses

from shine_jax import costs as costs_lib
from shine_jax import guidance, mpc, network, owned, prediction, selectors
from shine_jax.errors import check_choice
from shine_jax.kinds import KINDS

BACKUP_SCHEDULES = ("cond", "parallel")  # PlannerConfig.backup_schedule
MATMUL_PRECISIONS = (None, "default", "high", "highest")  # PlannerConfig.matmul_precision
#: How the previous class is recognised among the new candidates (see PlannerConfig.class_match).
CLASS_MATCHES = ("path", "h_ref")
#: gmpcc's class costs: the paper's heuristics and the two H-signature rules
HEURISTICS = costs_lib.HEURISTICS + selectors.H_RULES
#: When the previous path is re-added as a candidate (see PlannerConfig.keep_previous_path).
KEEP_PREVIOUS = ("never", "dwell", "always")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Static planner settings; SHINE's closed-loop defaults (docs/reference.md).

    The planner owns the quantities its stages share and fills them into its sections
    (shine_jax.owned; OWNED lists where each goes): the horizon (horizon_steps N, dt s), the
    speed and acceleration limits (v_max m/s, a_max m/s^2), the bodies (robot_radius m: one
    disc covering the robot; pedestrian_radius m: a pedestrian's body) and the allowance
    pedestrian_margin (m) for perception and tracking error (the guidance and the MPC keep
    robot_radius + planning_radius between centres; docs/config.md derives each number), the
    network's history (history_steps, and its
    spacing history_stride x control_period s) and the control period (s, the Kalman filter's
    step and the MPC's command timing). Set them here; a section built with a different value
    is adopted while the planner's field is at its default, and a contradiction is one
    ValueError.

    kind: one of KINDS. heuristic: the gmpcc cost ("length" = J_len, "acceleration", "mix"), or
    a rule on the candidates' H-signatures as the selector ("H0_rule": the H = 0 class where it
    is a candidate, else the shortest; "fewest_flips": the fewest present pedestrians passed on
    a non-zero side, ties by length; shine_jax.selectors).
    consistency: the previous class's cost is divided by it. Guidance goals: a grid of
    goal_grid = (longitudinal, lateral) points spaced over +-goal_spread = (along, across) m
    around a sub-goal on the line to the goal, at most subgoal_fraction x v_max x T ahead (the
    goal itself when nearer); goal cost = distance to the sub-goal. The network
    reads history_steps positions every history_stride control periods (8 x 0.05 s = 0.4 s, its
    training dt) and neighbours within neighbour_range m.

    class_match: how the class followed at the last replan is found among the new candidates, for
    the consistency factor and StepInfo.class_changed. "path" (default): a candidate continues it
    when it passes every pedestrian as the previous guidance path does, shifted by the elapsed time
    (homology.relative_h == 0); this follows the physical passing sides as the robot moves. "h_ref":
    equal H_ref (the reference's rule, docs/reference.md, 'Heuristic costs and selection'); H_ref is
    relative to the straight line from the robot's current position, which moves with the robot, so
    the same label can name the other physical side a few replans later (in the head-on switch the
    label stays 0 while the robot changes side). previous_max_age: control periods a previous path
    stays comparable while no class is found. keep_previous_path: when to re-add that path as a
    candidate if sampling missed its class (see previous_class). "never" (default); "always":
    whenever it is missed, which can hold on to closing gaps (docs/history/benchmarks-2026-12.md
    has the corridor
    collision rates); "dwell" only within min_dwell_steps of a class change, so that the dwell
    holds a fresh class even on replans whose samples miss it (True / False: "always" / "never").
    min_dwell_steps: for this many control periods after a class change, the new class is kept
    whenever a candidate continues it (0: the consistency factor alone, as in the reference). The
    learned cost can differ by orders of magnitude between classes and its H_ref input relabels a
    physical class when the straight line sweeps over a pedestrian, so without a dwell the followed
    class can flip back and forth within a few replans (the gentle head-on switch, switch_y=-4);
    0.5 s is shorter than a human side change.
    """

    kind: str = "shine"
    horizon_steps: int = 30
    dt: float = 0.2
    v_max: float = 1.5
    a_max: float = 2.0
    robot_radius: float = 0.325
    control_period: float = 0.05
    guidance: guidance.GuidanceConfig = guidance.GuidanceConfig()
    mpc: mpc.MPCConfig = mpc.MPCConfig()
    network: network.NetworkConfig = network.NetworkConfig()
    kalman: prediction.KalmanConfig = prediction.KalmanConfig()
    prediction: str = "observed"  #: "observed" | "kalman"
    heuristic: str = "length"
    consistency: float = 1.33
    mpc_all_classes: bool = False
    goal_grid: tuple[int, int] = (3, 5)
    goal_spread: tuple[float, float] = (1.0, 2.0)
    subgoal_fraction: float = 0.8
    pedestrian_radius: float = 0.2
    pedestrian_margin: float = 0.1
    #: Inflation by the prediction's uncertainty (prediction="kalman" only; 0: off, the
    #: reference's fixed radius). A pedestrian's allowance becomes the larger of
    #: pedestrian_margin and the radius of its filtered position's confidence circle at this
    #: confidence (prediction.position_uncertainty, column 0), at most inflation_max m: a
    #: steadily tracked person keeps the margin, a new, coasting or barely seen track is kept
    #: further away. docs/config.md gives the numbers.
    inflation_confidence: float = 0.0
    inflation_max: float = 0.3
    #: s ahead at which that confidence circle is read (rounded to whole MPC steps of dt; 0:
    #: the filtered estimate, column 0). Later columns add the filtered velocity's error times
    #: the lookahead and the process noise; whether a dropped track is still planned is decided
    #: on column 0 whatever the lookahead.
    inflation_lookahead: float = 0.0
    history_steps: int = 8
    history_stride: int = 8
    neighbour_range: float = 10.0
    class_match: str = "path"
    previous_max_age: int = 20
    keep_previous_path: str = "never"
    min_dwell_steps: int = 10
    #: When the guided MPC fails, also solve the unguided one (LMPCC's straight-line warm
    #: start) and follow it if it succeeds, instead of braking (T-MPC++'s non-guided planner).
    #: A lax.cond: one robot pays the second solve only at failures (under vmap: every step).
    #: It replaces brake steps by driving on where the guided problem is infeasible
    #: (docs/history/benchmarks-2026-12.md has the corridor's brake steps with and without it).
    unguided_backup: bool = True
    #: How the backup runs. "cond": only where the guided solve failed (a lax.cond; under vmap
    #: it becomes a select, so a batch pays both solves one after the other). "parallel": the
    #: guided and the unguided problem as one vmapped solve of two: the same results and twice
    #: the work for one robot, but half the sequential depth for a batch on a GPU.
    backup_schedule: str = "cond"
    #: Matmul precision inside the step (jax.default_matmul_precision while tracing it):
    #: "highest" keeps float32 matmuls (guidance interpolation, the network) on GPUs, whose
    #: default is TF32 (a 10-bit mantissa: about 2 cm at 40 m), so a GPU plans as the CPU does;
    #: None leaves the platform default. No effect on CPUs.
    matmul_precision: str | None = "highest"
    #: Both predictions (constant velocity, the filter's constant-velocity mean) are straight
    #: space-time lines, so the guidance tests each wire once as one segment instead of once per
    #: step (guidance.GuidanceConfig.straight_wires; the same classes and visibility up to
    #: rounding, about a third of the guidance's time on one CPU thread). False: the per-step
    #: tests (the previous path, kept for timing it against).
    straight_wires: bool = True

    #: Owned field -> the section fields it fills (one source per quantity).
    OWNED = {
        "horizon_steps": ("guidance.horizon_steps", "mpc.horizon_steps"),
        "dt": ("guidance.dt", "mpc.dt"),
        "v_max": ("guidance.max_velocity", "mpc.v_max"),
        "a_max": ("guidance.max_acceleration", "mpc.a_max"),
        "robot_radius": ("guidance.robot_radius", "mpc.robot_radius"),
        "history_steps": ("network.history_steps",),
        "control_period": ("mpc.control_period",),
        "straight_wires": ("guidance.straight_wires",),
    }

    def __post_init__(self):
        owned.fill(self, self.OWNED, extra={
            "network.dt": round(self.history_stride * self.control_period, 12),
            "mpc.pedestrian_radius": self.planning_radius})
        if isinstance(self.keep_previous_path, bool):
            object.__setattr__(self, "keep_previous_path",
                               "always" if self.keep_previous_path else "never")
        for value, valid, name in (
                (self.keep_previous_path, KEEP_PREVIOUS, "keep_previous_path"),
                (self.kind, KINDS, "planner kind"),
                (self.prediction, ("observed", "kalman"), "prediction"),
                (self.class_match, CLASS_MATCHES, "class_match"),
                (self.backup_schedule, BACKUP_SCHEDULES, "backup_schedule"),
                (self.matmul_precision, MATMUL_PRECISIONS, "matmul_precision"),
                (self.heuristic, HEURISTICS, "heuristic")):
            check_choice(value, valid, name=name)
        if not 0.0 <= self.inflation_confidence < 1.0:
            raise ValueError(f"inflation_confidence must be in [0, 1), got "
                             f"{self.inflation_confidence}")
        if not 0.0 <= self.inflation_lookahead <= self.horizon_steps * self.dt:
            raise ValueError(f"inflation_lookahead must be in [0, {self.horizon_steps * self.dt:g}]"
                             f" s (the horizon), got {self.inflation_lookahead}")
        if self.inflation_max < self.pedestrian_margin:
            raise ValueError(f"inflation_max ({self.inflation_max} m) must be at least "
                             f"pedestrian_margin ({self.pedestrian_margin} m)")

    @property
    def planning_radius(self) -> float:
        """m, the radius the guidance and the MPC keep around every pedestrian (plus the robot
        radius): the body and the allowance for perception and tracking error."""
        return round(self.pedestrian_radius + self.pedestrian_margin, 12)

    @property
    def inflates(self) -> bool:
        """Whether the pedestrians' radii grow with the filter's position uncertainty."""
        return self.prediction == "kalman" and self.inflation_confidence > 0.0

    @property
    def inflation_lookahead_steps(self) -> int:
        """MPC steps (of dt) ahead at which the inflation reads the uncertainty."""
        return int(round(self.inflation_lookahead / self.dt))

    @property
    def buffer_length(self) -> int:
        """Control periods kept in the history buffer (1 + (H - 1) x stride)."""
        return 1 + (self.history_steps - 1) * self.history_stride
