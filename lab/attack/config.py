"""The attack's constants and settings: the variables, patterns, BoxConfig and AttackConfig."""

from __future__ import annotations

import dataclasses

import numpy as np

from shine_jax.kinds import KINDS

VARIABLES = ("x", "y", "heading", "speed", "desired_speed", "lane")
PATTERNS = ("head_on", "crossing_from_left", "crossing_from_right", "overtaking", "from_behind",
            "standing")
SIDES = ("left", "right")
ARMS = ("gradient", "iid", "cem")  # the search arms of `shine attack` (docs/attack.md, "Arms")
#: What ranks a proposal (AttackConfig.objective; ``shine_lab.attack.objective_score``).
OBJECTIVES = ("margin", "slack", "brake")
ATTACK_PLANNERS = KINDS
FORMAT = "shine-jax failures v1"
N_VARIABLES = len(VARIABLES)
SCENARIO_FIELDS = ("robot_start", "goal", "success_x", "goal_radius", "use_success_x",
                    "switch_times", "switch_goals")
CROWD_FIELDS = ("positions", "velocities", "goals", "desired_speed", "mask")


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
class CEMConfig:
    """The cross-entropy arm: a diagonal Gaussian on u per slot, truncated to the box.

    The arm's budget (the gradient arm's evaluations) is split over `iterations`; each draws
    budget / (episodes x iterations) samples per slot (at least min_population: a smaller
    budget runs fewer, the last one partial) from the prior's plausibility
    rule (``sample_plausible``) with the current mean and std, and moves both towards the
    `elite_fraction` lowest scores: new = smoothing x elite + (1 - smoothing) x old. Defaults
    as in the rare-event CEM literature (de Boer et al. 2005: elite fraction 0.01-0.2,
    smoothing 0.7)."""

    iterations: int = 5  # the budget is split over this many iterations
    min_population: int = 10  # samples per slot and iteration at least (>= 2)
    elite_fraction: float = 0.2  # share of each iteration's samples that form the elite
    smoothing: float = 0.7  # alpha of the mean and std updates (1: no smoothing)
    min_std: float = 0.05  # floor of the std, as a fraction of the prior's std
    tries: int = 16  # rejection-sampling tries per sample (as the i.i.d. arm's)

    def __post_init__(self):
        if self.iterations < 1:
            raise ValueError(f"attack.cem.iterations must be >= 1, got {self.iterations}")
        if self.min_population < 2:
            raise ValueError(f"attack.cem.min_population must be >= 2, got "
                             f"{self.min_population}")
        if self.tries < 1:
            raise ValueError(f"attack.cem.tries must be >= 1, got {self.tries}")
        if not 0 < self.elite_fraction <= 1:
            raise ValueError(f"attack.cem.elite_fraction must be in (0, 1], got "
                             f"{self.elite_fraction}")
        if not 0 < self.smoothing <= 1:
            raise ValueError(f"attack.cem.smoothing must be in (0, 1], got {self.smoothing}")
        if not 0 <= self.min_std <= 1:
            raise ValueError(f"attack.cem.min_std must be in [0, 1], got {self.min_std}")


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
    validate_margin: float = -1.0  # m: a restart's lowest objective score below it: validated
    through_planner: bool = False  # True: the gradient also flows through the planner's MPC
    arms: tuple[str, ...] = ("gradient", "iid", "cem")  # the arms `shine attack` runs (ARMS)
    #: The ranking score (m, lower = closer to a failure; ``objective_score``): "margin" the
    #: hard moving clearance; "slack" that less slack_weight x the MPC's summed constraint
    #: violation; "brake" the moving clearance from the planner's first fallback (brake) on,
    #: brake_offset higher without one. It ranks the CEM arm's samples and the gradient arm's
    #: validation choice; the gradient arm's descent keeps the margin energy.
    objective: str = "margin"
    slack_weight: float = 1.0  # "slack": m of score per m (or m/s) of summed violation
    brake_offset: float = 1.0  # m: "brake": added to the score of an episode without a brake
    box: BoxConfig = BoxConfig()  # the plausibility box and its prior
    cem: CEMConfig = CEMConfig()  # the cross-entropy arm

    def __post_init__(self):
        for name in ("horizon", "steps", "restart_steps", "max_rejections"):
            if getattr(self, name) < 1:
                raise ValueError(f"attack {name} must be >= 1, got {getattr(self, name)}")
        for name in ("step_size", "margin_tau", "margin_scale"):
            if getattr(self, name) <= 0:
                raise ValueError(f"attack {name} must be > 0, got {getattr(self, name)}")
        if self.temperature < 0:
            raise ValueError(f"attack temperature must be >= 0, got {self.temperature}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"attack.objective must be one of {', '.join(OBJECTIVES)}, got "
                             f"{self.objective!r}")
        for name in ("slack_weight", "brake_offset"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"attack.{name} must be >= 0, got {getattr(self, name)}")
        arms = tuple(self.arms)
        bad = [a for a in arms if a not in ARMS]
        if bad or not arms or len(set(arms)) != len(arms):
            raise ValueError(f"attack.arms must be distinct names from {','.join(ARMS)}, got "
                             f"{','.join(map(str, arms)) or 'none'}")
