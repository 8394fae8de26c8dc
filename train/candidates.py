"""Candidate homology classes for planning problems, generated in batches with the guidance planner.

Each problem is planned with `shine_jax.guidance.plan` under the training preset (N = 12,
dt = 0.4 s), from the origin with the human's start velocity to its goal and the four goals
around it (goal cost: distance to the human's goal), around its neighbours' recorded futures
(radius 0.45 m). Problems are grouped by neighbour count into capacity buckets (neighbours are
stored nearest first, so cutting the slots is exact), and each bucket runs as fixed-size chunks of
one jitted vmap: one compilation per (bucket, chunk) shape.

Two generators (`CandidateConfig`): "ours" (the default, above) and "reference", which rebuilds
the reference implementation's candidate sets switch by switch (docs/reference_quirks.md):
longest member first, planning from rest, no straight or bridge candidates, equal goal costs,
uniform samples only, 1000 samples, each connection to the first goal it reaches in list order,
the start and the goals pushed out of the neighbours.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import guidance
from shine_jax.checkpoint import CANDIDATE_GENERATORS
from shine_train.problems import GOAL_OFFSETS, RADIUS, Problems, class_labels, human_h

BUCKETS = (8, 16, 32, 80)
#: The reference's push-outs (m from a neighbour's centre): the start at step 0, the goals at N.
START_PUSH_OUT = 0.495
GOAL_PUSH_OUT = 0.675
#: Candidate generators by name ("ours", "reference"); `CandidateConfig.named`.
GENERATORS = CANDIDATE_GENERATORS


@dataclasses.dataclass(frozen=True)
class CandidateConfig:
    """How the candidate sets of training and Table I problems are built.

    Each field is one difference between our generator and the reference implementation's
    (docs/reference_quirks.md); the reference's value is in brackets. Where the reference's
    behaviour is a bug (longest_first, start_at_rest), our default keeps it off.

    name: recorded in checkpoints and Table I ("ours", "reference", or anything for a mix).
    longest_first [True]: candidates sorted by 1000 x goal_cost - length ascending, so each
        class is represented by its longest member and, with more classes than slots, the
        shortest classes are cut (guidance candidate_order="longest"; a sign bug in the
        reference). False: each class by its cheapest member, the cheapest classes kept.
    start_at_rest [True]: plan from zero start velocity (the reference's learning server sent
        0 and discarded the velocity it computed): the splines are clamped to rest and J_acc is
        measured from rest. False: the human's start velocity (m/s).
    direct_and_bridges [False]: the straight start-goal segment and the bridge paths are
        candidates (not in the reference PRM, whose paths are start-connector(-guard-
        connector)-goal only).
    equal_goal_costs [True]: every goal (the human's end and the four corners at +-0.5 m) costs
        1. False: cost = distance (m) to the human's goal.
    seed_samples [False]: the training preset's structured seed samples beside the pedestrians
        the straight line passes (GuidanceConfig.seed_pedestrians; ours, not in the
        reference). False: uniform samples only (seed_pedestrians=0).
    n_samples [1000]: roadmap samples per plan; None: the training preset's (256).
    first_goal [True]: a connection goes to the first goal it reaches in list order (the
        human's end, then the corners; guidance goal_rule="first"). False: the one of least
        distance + goal cost (goal_rule="best").
    push_out [True]: the start is moved radially out to START_PUSH_OUT (0.495 m) from every
        neighbour closer than that at step 0, and each goal to GOAL_PUSH_OUT (0.675 m) from every
        neighbour closer at step N (push_out; one pass, nearest neighbour first). False: planned
        where they are (a start inside a neighbour's 0.45 m gives no candidates; such goals are
        unusable).
    """

    name: str = "ours"
    longest_first: bool = False
    start_at_rest: bool = False
    direct_and_bridges: bool = True
    equal_goal_costs: bool = False
    seed_samples: bool = True
    n_samples: int | None = None
    first_goal: bool = False
    push_out: bool = False

    def __post_init__(self):
        if self.n_samples is not None and self.n_samples < 1:
            raise ValueError(f"CandidateConfig.n_samples must be >= 1, got {self.n_samples}")

    @classmethod
    def ours(cls) -> CandidateConfig:
        """Our generator (the default): cheapest member per class, the human's velocity, the
        straight and bridge candidates, goal cost = distance to the human's goal, seeds."""
        return cls()

    @classmethod
    def reference(cls) -> CandidateConfig:
        """The reference implementation's candidate sets, every quirk switched on."""
        return cls(name="reference", longest_first=True, start_at_rest=True,
                   direct_and_bridges=False, equal_goal_costs=True, seed_samples=False,
                   n_samples=1000, first_goal=True, push_out=True)

    @classmethod
    def named(cls, name: str) -> CandidateConfig:
        """The preset of a generator name ("ours" or "reference"); ValueError otherwise."""
        if name not in GENERATORS:
            raise ValueError(f"unknown candidate generator {name!r} (expected one of "
                             f"{', '.join(GENERATORS)})")
        return cls.reference() if name == "reference" else cls.ours()

    def guidance(self, **overrides) -> guidance.GuidanceConfig:
        """The guidance config of this generator: the training preset with the switches applied,
        then overrides (GuidanceConfig fields)."""
        fields = {}
        if self.longest_first:
            fields["candidate_order"] = "longest"
        if not self.direct_and_bridges:
            fields.update(direct_candidate=False, bridge_partners=0, seed_partners=0)
        if not self.seed_samples:
            fields["seed_pedestrians"] = 0
        if self.n_samples is not None:
            fields["n_samples"] = self.n_samples
        if self.first_goal:
            fields["goal_rule"] = "first"
        return training_config(**{**fields, **overrides})

    def goal_costs(self) -> np.ndarray:
        """Costs (5,) of the goals at problems.GOAL_OFFSETS (the human's goal first)."""
        if self.equal_goal_costs:
            return np.ones(len(GOAL_OFFSETS), np.float32)
        return np.linalg.norm(GOAL_OFFSETS, axis=-1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Candidates:
    """Candidate classes of B problems: h (B, K, M), valid (B, K), length (B, K), acceleration
    (B, K) (J_len, J_acc), human_h (B, M), labels (B, K) (0 for the human's class; padded slots 0);
    paths (B, K, N+1, 2) m, the guidance paths, only when generated with keep_paths (else None).
    """

    h: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    acceleration: np.ndarray
    human_h: np.ndarray
    labels: np.ndarray
    paths: np.ndarray | None = None

    def take(self, index) -> Candidates:
        return Candidates(**{f.name: None if getattr(self, f.name) is None
                             else getattr(self, f.name)[index] for f in dataclasses.fields(self)})


def training_config(**overrides) -> guidance.GuidanceConfig:
    return dataclasses.replace(guidance.GuidanceConfig.training(), **overrides)


def push_out(points: jax.Array, centres: jax.Array, mask: jax.Array,
             distance: float) -> jax.Array:
    """points (P, 2) m, each moved radially out to `distance` m from every present centre
    (M, 2) m (mask (M,) bool) closer than that, one centre at a time in slot order (a later
    push may bring a point back near an earlier centre); a point on a centre moves along +x."""
    def push(p, centre_on):
        centre, on = centre_on
        d = p - centre
        r = jnp.sqrt(jnp.sum(d * d, axis=-1))
        unit = jnp.where((r > 1e-9)[:, None], d / jnp.maximum(r, 1e-9)[:, None],
                         jnp.array([1.0, 0.0], p.dtype))
        return jnp.where((on & (r < distance))[:, None], centre + distance * unit, p), None

    out, _ = jax.lax.scan(push, points, (centres, mask))
    return out


@functools.lru_cache(maxsize=8)
def _planner(config: guidance.GuidanceConfig, goal_costs: tuple[float, ...], at_rest: bool,
             pushed: bool):
    return jax.jit(_batched(config, goal_costs, at_rest, pushed))


@functools.lru_cache(maxsize=8)
def _batched(config: guidance.GuidanceConfig, goal_costs: tuple[float, ...], at_rest: bool,
             pushed: bool):
    """vmapped plan over problems; goal_costs (5,) per goal; at_rest: zero start velocity;
    pushed: the start and goals pushed out of the neighbours (CandidateConfig.push_out)."""
    costs = jnp.asarray(goal_costs, jnp.float32)

    def one(key, start_velocity, goals, obstacles, mask):
        radii = jnp.full(obstacles.shape[0], RADIUS, jnp.float32)
        v0 = jnp.zeros_like(start_velocity) if at_rest else start_velocity
        start = jnp.zeros(2)
        if pushed:
            start = push_out(start[None], obstacles[:, 0], mask, START_PUSH_OUT)[0]
            goals = push_out(goals, obstacles[:, -1], mask, GOAL_PUSH_OUT)
        r = guidance.plan(key, start=start, start_velocity=v0, goals=goals,
                          goal_costs=costs, obstacles=obstacles, obstacle_radii=radii,
                          config=config, obstacle_mask=mask)
        return r.h, r.valid, r.length, r.acceleration, r.paths

    return jax.vmap(one)


def generate(key: jax.Array, problems: Problems, config: guidance.GuidanceConfig | None = None,
             *, candidates: CandidateConfig | None = None, chunk: int = 256,
             label_kind: str = "mse", progress: bool = False,
             buckets: tuple[int, ...] = BUCKETS, device_list=None,
             keep_paths: bool = False) -> Candidates:
    """Candidates for every problem (fresh keys per problem from key).

    candidates: the generator (default CandidateConfig.ours()); config: its guidance config
    (default candidates.guidance()); candidates' start velocity, goal costs and push-outs apply
    either way.
    chunk: problems per jitted call; buckets: neighbour-slot capacities (one compilation each);
    device_list: split every chunk over these devices (shine_jax.sharding; same result).
    keep_paths: also return the guidance paths (Candidates.paths; about 100 floats per problem).
    """
    candidates = candidates or CandidateConfig.ours()
    config = config or candidates.guidance()
    plan_args = (config, tuple(float(x) for x in candidates.goal_costs()),
                 candidates.start_at_rest, candidates.push_out)
    n, m = problems.neighbour_mask.shape
    k = config.n_paths
    out_h = np.zeros((n, k, m), np.float32)
    out_valid = np.zeros((n, k), bool)
    out_len = np.zeros((n, k), np.float32)
    out_acc = np.zeros((n, k), np.float32)
    out_paths = np.zeros((n, k, config.horizon_steps + 1, 2), np.float32) if keep_paths else None
    if device_list is not None and len(device_list) > 1:
        from shine_jax import sharding

        batched = _batched(*plan_args)
        planner = functools.partial(sharding.sharded_call, batched, device_list=device_list)
    else:
        planner = _planner(*plan_args)
    keys = jax.random.split(key, max(n, 1))
    counts = problems.neighbour_mask.sum(1)
    buckets = [b for b in buckets if b < m] + [m]
    done = np.zeros(n, bool)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, unit="problem", desc="candidates", leave=False)
    for cap in buckets:
        idx = np.flatnonzero(~done & (counts <= cap))
        done[idx] = True
        for lo in range(0, len(idx), chunk):
            part = idx[lo:lo + chunk]
            pad = np.resize(part, chunk)  # fixed chunk shape: repeat indices, drop them after
            h, valid, length, acc, paths = planner(
                keys[pad], jnp.asarray(problems.start_velocity[pad]),
                jnp.asarray(problems.goals[pad]),
                jnp.asarray(problems.neighbour_future[pad, :cap]),
                jnp.asarray(problems.neighbour_mask[pad, :cap]))
            q = len(part)
            out_h[part, :, :cap] = np.asarray(h)[:q]
            out_valid[part] = np.asarray(valid)[:q]
            out_len[part] = np.asarray(length)[:q]
            out_acc[part] = np.asarray(acc)[:q]
            if keep_paths:
                out_paths[part] = np.asarray(paths)[:q]
            if bar is not None:
                bar.update(q)
    if bar is not None:
        bar.close()
    hh = np.asarray(human_h(problems))
    labels = np.asarray(class_labels(jnp.asarray(out_h), jnp.asarray(hh),
                                     jnp.asarray(problems.neighbour_mask), label_kind))
    labels = np.where(out_valid, labels, 0.0).astype(np.float32)
    return Candidates(out_h, out_valid, out_len, out_acc, hh, labels, out_paths)
