"""Guidance planner: a space-time Visibility-PRM that returns paths in distinct homology classes.

Points are (x, y, k) with k the step index 0..N (t = k dt). The robot starts at k = 0; goals are
2-D points with costs, all at k = N; pedestrians are disks with N+1 predicted positions, linear in
time between steps, inflated by the robot radius (docs/reference.md, 'Guidance planner').

Algorithm (fixed shapes and capacities, no Python loops over samples or pedestrians):

1. Samples: n_samples points, x, y uniform in the bounding box of start and goals plus
   sample_margin, k uniform in 1..N-1. A draw is kept when it is collision-free at its step and
   inside the speed cones of the start and of some goal (|p - start| <= v_max k dt,
   |p - goal| <= v_max (N - k) dt); each sample takes the first of sample_retries draws that
   passes, or is dropped. Uniforms come from a counter-based hash of the key (see hashed_uniforms).
   Seeds (not in the reference PRM; seed_pedestrians=0 turns them off): the first
   seed_share x n_samples slots draw beside the seed_pedestrians wires that come closest to the
   straight start-goal line, half on the far side of each wire from the line (where the class
   of that pedestrian flips) and half on the near side, at random steps around the closest
   approach and random distances (_seed_draws). Classes split at pedestrians, so uniform samples
   find them slowly: in a 12-pedestrian crowd most uniform samples lie where nothing splits.
2. Visibility of two space-time points: different steps, speed <= v_max and the straight segment
   clear of every inflated disk, checked exactly: on each step interval the relative motion is
   linear and its closest approach is the minimum of a quadratic in t. Checked in two vectorised
   rounds: every sample (and the start) against the start and the goals; then every sample
   against the first max_guards "shadow" samples (those that see neither) and its bridge partners.
3. Node rules in sample order: a sample that sees no guard and no goal becomes a guard (the start
   is a guard; a lax.scan over the shadow samples; shadow samples beyond max_guards are
   discarded); one that sees exactly two guards, lies strictly between them in time and meets the
   acceleration limit at itself (|dv| <= a_max * mean duration of its two legs) connects them;
   one that sees one earlier guard and a goal connects that guard to its best visible goal (least
   distance + goal cost among those meeting the acceleration limit; goal_rule="first": the first
   such goal in list order, the reference's); anything else is discarded.
   Class-aware replacement: connectors between the same guards whose guard-connector-guard
   sub-paths have the same H-signature form one class, of which the smoothest (least |dv|) is
   kept; classes are admitted in order of first appearance up to max_connectors. This equals the
   sequential replace-if-smoother rule, evaluated in parallel.
4. Candidates: (a) a beam search from the start over connectors, forward in time, up to max_hops
   connectors, beam_width partial and beam_width complete paths by polyline length + goal cost;
   (b) the straight start-goal segment; (c) bridges (not in the reference PRM; bridge_partners=0
   turns them off): start -> sample -> partner -> goal, where the sample sees the start, the
   partner is a random later sample that sees a goal, and the middle segment is visible; each
   seed also bridges to seed_partners random later seeds beside other pedestrians (so two seeds
   combine two flips). Sorted by cost and deduplicated by class (homology.first_of_class), the
   n_paths cheapest classes are kept (each by its cheapest member; candidate_order="longest" is
   the reference's sort instead), resampled at every step (exact: waypoints are at integer steps).
5. Smoothing: a cubic spline through spline_knots knots of the path (clamped to the start velocity,
   natural at the end), sampled at every step. The returned path is the strongest blend
   pwl + a (spline - pwl), a in (1, 0.7, 0.4, 0), that is collision-free at every step (distance
   >= radius + robot_radius from every unmasked obstacle at the same step), within the speed
   limit and in the class of the piecewise-linear path pwl (splines overshoot the speed of paths
   that run at v_max). It is checked again, and its h is homology.h_signature of the path.

Classes inside the roadmap are computed without angles: the loop "chord, then the path backwards"
is spanned by a fan of triangles, and its linking number with a wire is the signed number of wire
segments piercing the fan (pierce_counts; equal to h_signature, see the tests). A searched path's
class is the sum of per-connector terms, so only 4 triangles per sample are ever tested.

Bad input, inside jit (never NaN in the outputs, which stay finite): a non-finite start, start
velocity, goal or goal cost, or an unmasked obstacle with a non-finite position or a non-finite or
negative radius gives status INVALID_INPUT and no valid path (masked obstacles' data is ignored,
and may be NaN padding). Goals inside an inflated obstacle at step N are unusable; if all are, the
status is GOAL_IN_COLLISION. A start inside an inflated obstacle gives START_IN_COLLISION. Unused
slots are copies of the start with valid False.

Approximations relative to the reference: the acceleration limit is checked at connectors and
bridge waypoints only (not where two connectors meet at a guard, nor against the start velocity);
sample draws outside the speed cones are redrawn rather than kept; guards and connectors have
fixed capacities and the beam may drop classes in large roadmaps.

Modules, one idea each (phases in the order plan runs them): ``config`` (GuidanceConfig, the
TRAINING preset, GuidanceResult, the status codes), ``geometry`` (exact segment visibility, the
acceptance test, resampling), ``scene`` (sanitised inputs and their flags), ``sampling`` (phase
1: uniforms, samples, seeds), ``fan`` (classes by fan piercing counts), ``roadmap`` (phases 2-4a:
visibility, node rules, bridges, roadmap classes, connector admission, beam search), ``classes``
(phases 4b-c: candidates and picking distinct classes), ``smoothing`` (phase 5), ``pipeline``
(``plan``, composing the phases) and ``checks`` (``path_clear``, ``with_path``).
"""

from __future__ import annotations

from shine_jax.guidance.checks import path_clear, with_path
from shine_jax.guidance.config import (
    CANDIDATE_ORDERS,
    GOAL_RULES,
    STATUS_GOAL_IN_COLLISION,
    STATUS_INVALID_INPUT,
    STATUS_NAMES,
    STATUS_NO_PATH,
    STATUS_OK,
    STATUS_START_IN_COLLISION,
    TRAINING,
    GuidanceConfig,
    GuidanceResult,
)
from shine_jax.guidance.fan import fan_classes
from shine_jax.guidance.geometry import resample, segment_clear
from shine_jax.guidance.pipeline import plan

__all__ = [
    "CANDIDATE_ORDERS", "GOAL_RULES", "STATUS_GOAL_IN_COLLISION", "STATUS_INVALID_INPUT",
    "STATUS_NAMES", "STATUS_NO_PATH", "STATUS_OK", "STATUS_START_IN_COLLISION", "TRAINING",
    "GuidanceConfig", "GuidanceResult", "fan_classes", "path_clear", "plan", "resample",
    "segment_clear", "with_path",
]
