"""Guidance settings and result: GuidanceConfig, the TRAINING preset, GuidanceResult and the
status codes.
"""

from __future__ import annotations

import dataclasses

import jax
from flax import struct

#: Status codes of GuidanceResult.status (a higher code wins when several apply).
STATUS_OK = 0
STATUS_NO_PATH = 1
STATUS_GOAL_IN_COLLISION = 2
STATUS_START_IN_COLLISION = 3
STATUS_INVALID_INPUT = 4
STATUS_NAMES = ("ok", "no_path", "goal_in_collision", "start_in_collision", "invalid_input")

#: GuidanceConfig.candidate_order values.
CANDIDATE_ORDERS = ("cheapest", "longest")
#: GuidanceConfig.goal_rule values.
GOAL_RULES = ("best", "first")


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """Guidance planner settings; defaults: the closed-loop preset (docs/reference.md, 'Presets').

    Units: steps, seconds, metres. n_samples is the roadmap's sample budget; max_connectors,
    beam_width and max_hops bound the roadmap and the path search.
    """

    horizon_steps: int = 30  # N: the path has N+1 points
    dt: float = 0.2  # s per step
    n_samples: int = 64
    n_paths: int = 4  # K: classes returned
    max_velocity: float = 1.5  # m/s
    max_acceleration: float = 2.0  # m/s^2, checked at connectors
    robot_radius: float = 0.325  # m, added to every obstacle radius
    sample_margin: float = 2.0  # m around the bounding box of start and goals
    sample_retries: int = 8  # draws per sample before it is dropped
    spline_knots: int = 10
    max_guards: int = 4  # guards besides the start
    max_connectors: int = 16
    beam_width: int = 8
    max_hops: int = 3  # connectors per path
    bridge_partners: int = 1  # two-waypoint bridge paths per start-visible sample; 0: pure PRM
    clearance_margin: float = 1e-3  # m of extra inflation while planning (not when checking)
    #: Pedestrians (those whose wires come closest to the straight start-goal line) that get
    #: seed samples on both sides where the line passes them; 0: uniform samples only (the
    #: reference Visibility-PRM). The seeds take the first seed_share x n_samples sample slots.
    seed_pedestrians: int = 6
    seed_share: float = 0.75  #: share of n_samples given to seeds (split evenly per side)
    seed_partners: int = 4  #: bridges from each seed to random later seeds of other pedestrians
    #: Which member represents a class and which classes are kept: "cheapest" (each class by its
    #: cheapest candidate, the n_paths cheapest classes) or "longest" (the reference's candidate
    #: sort, 1000 x goal_cost - length ascending: each class by its longest candidate, classes in
    #: that order; see docs/reference_quirks.md).
    candidate_order: str = "cheapest"
    #: The straight start-goal segment is a candidate (the reference PRM has no such edge).
    direct_candidate: bool = True
    #: Which goal a connection (a goal connector, a bridge, the straight segment) goes to among
    #: the goals it sees within the limits: "best" (least distance + goal cost) or "first" (the
    #: first in list order, the reference's; see docs/reference_quirks.md).
    goal_rule: str = "best"
    #: The obstacles move at constant velocity over the horizon (row k = row 0 + k/N (row N -
    #: row 0)), so each wire is one straight space-time segment: the visibility and the class
    #: tests run once per wire instead of once per step (the same answers up to rounding; about
    #: N times fewer operations). Only true for such inputs: recorded futures are not straight.
    #: The planner sets it (PlannerConfig.straight_wires): its predictions are constant velocity.
    straight_wires: bool = False

    def __post_init__(self):
        if self.candidate_order not in CANDIDATE_ORDERS:
            raise ValueError(f"unknown candidate_order {self.candidate_order!r}; expected one of "
                             f"{CANDIDATE_ORDERS}")
        if self.goal_rule not in GOAL_RULES:
            raise ValueError(f"unknown goal_rule {self.goal_rule!r}; expected one of {GOAL_RULES}")
        for name in ("horizon_steps", "n_samples", "n_paths", "sample_retries", "spline_knots",
                     "beam_width", "max_hops"):
            if getattr(self, name) < 1:
                raise ValueError(f"GuidanceConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.seed_share <= 1.0:
            raise ValueError(f"GuidanceConfig.seed_share must be in [0, 1], got {self.seed_share}")
        for name in ("seed_pedestrians", "seed_partners", "bridge_partners", "max_guards",
                     "max_connectors"):
            if getattr(self, name) < 0:
                raise ValueError(f"GuidanceConfig.{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def training(cls) -> GuidanceConfig:
        """Training-data preset (SHINE): N = 12, dt = 0.4 s, v_max = 3, a_max = 3.

        The human playing the robot is a point (robot_radius 0): callers pass the pedestrian
        radius 0.45 m as the obstacle radius, which covers both bodies.
        """
        return cls(horizon_steps=12, dt=0.4, n_samples=256, max_velocity=3.0,
                   max_acceleration=3.0, robot_radius=0.0)


#: The training-data preset, GuidanceConfig.training().
TRAINING = GuidanceConfig.training()


@struct.dataclass
class GuidanceResult:
    """Up to K = n_paths guidance paths in distinct classes, cheapest class first.

    paths (K, N+1, 2) m; valid (K,) bool; h (K, M) H_ref of each path (0 for masked obstacles and
    invalid slots); length (K,) J_len m; acceleration (K,) J_acc m/s^2; goal_index (K,) int32;
    goal_cost (K,); smoothing (K,) a in [0, 1]: the path is pwl + a (spline - pwl), 1 the full
    spline, 0 piecewise linear; smoothed (K,) bool a > 0; n_valid () int32;
    status () int32 (STATUS_*); n_classes () int32 distinct classes among all candidate paths
    (may exceed K); n_guards, n_connectors () int32 roadmap size.
    """

    paths: jax.Array
    valid: jax.Array
    h: jax.Array
    length: jax.Array
    acceleration: jax.Array
    goal_index: jax.Array
    goal_cost: jax.Array
    smoothed: jax.Array
    smoothing: jax.Array
    n_valid: jax.Array
    status: jax.Array
    n_classes: jax.Array
    n_guards: jax.Array
    n_connectors: jax.Array
