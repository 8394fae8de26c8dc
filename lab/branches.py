"""Counterfactual branches: what a class choice can buy, measured in the closed loop.

    decisions = collect(held, scenarios, env_config, keys, config=BranchConfig())
    outcomes = run_branches(held, scenarios, env_config, decisions, config=BranchConfig())
    table = summarize(decisions, outcomes, config=BranchConfig())

Along each episode (the planner, the crowd and the plant exactly as `shine bench` runs them),
`config.decisions` replans are sampled every `config.every` seconds. From each one, every
candidate class k of that replan is forced (`shine_jax.planner.ClassOverride`) and the whole
loop rolled on for `config.horizon` seconds: the planner then holds the class where a candidate
continues it (`hold="held"`, the default) or chooses freely again (`hold="free"`), the reactive
crowd and the MJX plant respond. Each branch's outcome: a collision within the horizon, the
minimum centre distance to a pedestrian (m), the progress toward the goal (m), the time lost
(elapsed time minus progress / v_max, s) and the RMS jerk of the speed (m/s^3).

The oracle class of a decision is the best valid branch by a lexicographic rule: no collision
first, then a minimum distance at or above `clearance_target`, then the most progress. Classes
within `progress_tolerance` of the oracle's progress with the same first two keys are
equivalent to it; a decision "matters" when some valid class is not. A selector "picks the
oracle" when its choice is equivalent to the oracle class. Selectors compared: the heuristics
and rules of shine_jax.selectors, the planner's own learned cost (argmin of its class costs,
J_theta for shine) and the planner as run (with the consistency factor and the dwell).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_jax import homology, kinds, selectors
from shine_jax.errors import check_choice
from shine_jax.planner import ClassOverride
from shine_sim import env as env_lib
from shine_sim.perception import PerceivedState

HOLDS = ("held", "free")


@dataclasses.dataclass(frozen=True)
class BranchConfig:
    """horizon s: each branch's length T; every s: the spacing of the sampled decisions along
    an episode (the first at every - one control period); decisions: how many per episode;
    hold: "held" (the class is held after the forced replan wherever a candidate continues it)
    or "free" (only the decision is forced); clearance_target m: the centre distance the oracle
    prefers (the bodies touch at env.robot_radius + env.pedestrian_radius); progress_tolerance
    m: branches whose progress is this close to the best one's are equivalent; chunk: branches
    per compiled batch (None: all); oracle_chunk: episodes per compiled batch of the oracle
    planner (`shine branches --oracle` writes the headroom after each; None: all at once)."""

    horizon: float = 4.0
    every: float = 1.0
    decisions: int = 12
    hold: str = "held"
    clearance_target: float = 0.55
    progress_tolerance: float = 0.25
    chunk: int | None = None
    oracle_chunk: int | None = 256

    def __post_init__(self):
        check_choice(self.hold, HOLDS, name="branches.hold")
        if self.horizon <= 0 or self.every <= 0 or self.decisions < 1:
            raise ValueError("branches.horizon and branches.every must be > 0 and "
                             "branches.decisions >= 1")
        if self.progress_tolerance < 0 or any(c is not None and c < 1
                                              for c in (self.chunk, self.oracle_chunk)):
            raise ValueError("branches.progress_tolerance must be >= 0, branches.chunk and "
                             "branches.oracle_chunk >= 1")

    def steps(self, control_dt: float) -> tuple[int, int]:
        """(control periods per branch, control periods between decisions)."""
        return (max(1, round(self.horizon / control_dt)), max(1, round(self.every / control_dt)))


# -- a planner whose class choice can be imposed ------------------------------------------------


@struct.dataclass
class HeldState:
    """The planner's state and the override of its next step (ClassOverride)."""

    planner: Any
    override: ClassOverride


class Held:
    """A guided Planner (PlannerLike) that applies the ClassOverride carried in its state: the
    forced index on the next step only, hold on every step. With ClassOverride.none() it is
    the planner itself, step for step."""

    def __init__(self, planner):
        if not kinds.guided(getattr(getattr(planner, "config", None), "kind", None)):
            raise ValueError(f"branches need a guided planner ({', '.join(kinds.GUIDED)})")
        self.inner = planner

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def init(self, observation, key=None):
        return HeldState(planner=self.inner.init(observation, key), override=ClassOverride.none())

    def step(self, state: HeldState, observation):
        command, inner, info = self.inner.step(state.planner, observation,
                                               override=state.override)
        after = state.override.replace(index=jnp.full_like(state.override.index, -1))
        return command, HeldState(planner=inner, override=after), info


def with_override(pstate, override: ClassOverride):
    """The loop's planner state (HeldState, or PerceivedState around it) with override set."""
    if isinstance(pstate, PerceivedState):
        return pstate.replace(planner=pstate.planner.replace(override=override))
    return pstate.replace(override=override)


# -- decisions along episodes -------------------------------------------------------------------


@struct.dataclass
class Decisions:
    """Sampled replans, leading axes (E, S) (S = config.decisions). state: the loop's carry
    before the replan (plant, crowd, planner state, t); running () bool: the episode was still
    on; valid (K,), lengths (K,) m, accelerations (K,), h (K, P), class_costs (K,) the planner's
    class costs, chosen () int32 the class it followed (-1: none); goal_distance () m."""

    plant: Any
    crowd: Any
    pstate: Any
    t: jax.Array
    running: jax.Array
    valid: jax.Array
    lengths: jax.Array
    accelerations: jax.Array
    h: jax.Array
    class_costs: jax.Array
    chosen: jax.Array
    goal_distance: jax.Array


def _episode_decisions(held, scenario, env_config, key, *, every: int, count: int) -> Decisions:
    plant0, crowd0, p0, coll0, goal0 = env_lib.episode_start(held, scenario, env_config, key)

    def advance(carry, t):
        plant_s, crowd, ps, ended = carry
        running = ~ended
        plant_n, crowd_n, ps_n, _, info, coll, success = env_lib.advance(
            held, scenario, env_config, plant_s=plant_s, crowd=crowd, pstate=ps,
            running=running, t=t)
        return (plant_n, crowd_n, ps_n, ended | env_lib.episode_ends(
            scenario, running=running, collision=coll, success=success, t=t)), info

    def block(carry, j):
        t0 = j * every
        carry, _ = jax.lax.scan(lambda c, i: (advance(c, t0 + i)[0], None), carry,
                                jnp.arange(every - 1, dtype=jnp.int32))
        t = t0 + every - 1
        plant_s, crowd, ps, ended = carry
        carry, info = advance(carry, t)
        dist = jnp.linalg.norm(plant_s.pose[:2] - scenario.goal)
        valid = jnp.asarray(info.guidance_valid, bool)
        record = dict(plant=plant_s, crowd=crowd, pstate=ps, t=jnp.asarray(t, jnp.int32),
                      running=~ended, valid=valid, lengths=info.class_lengths,
                      accelerations=info.class_accelerations, h=info.class_h,
                      class_costs=info.class_costs, chosen=info.class_index, goal_distance=dist)
        return carry, record

    _, rows = jax.lax.scan(block, (plant0, crowd0, p0, coll0 | goal0),
                           jnp.arange(count, dtype=jnp.int32))
    return Decisions(**rows)


def collect(held: Held, scenarios, env_config, keys, *, config: BranchConfig) -> Decisions:
    """Decisions (E, S) along the episodes of batched scenarios (E) with planner keys (E,)."""
    _, every = config.steps(env_config.control_dt)
    env_lib.make_plant(env_config.plant, env_config.plant_config)  # built outside the trace
    fn = jax.jit(jax.vmap(lambda s, k: _episode_decisions(held, s, env_config, k, every=every,
                                                          count=config.decisions)))
    return fn(scenarios, keys)


# -- branches -----------------------------------------------------------------------------------


@struct.dataclass
class Outcome:
    """One branch (any leading axes): collided, reached () bool; min_distance () m; progress
    () m toward the goal; time_lost () s; jerk () m/s^3 (RMS of the speed's second
    derivative); elapsed () s until the branch ended (collision, goal) or the horizon;
    end_pose (3,) the robot's pose then; realized (P,) the H-signature of the path the robot
    actually drove over the branch against the crowd's actual tracks (homology.h_signature:
    per pedestrian slot 0 / +-1, absent slots 0): which way it really passed each person."""

    collided: jax.Array
    reached: jax.Array
    min_distance: jax.Array
    progress: jax.Array
    time_lost: jax.Array
    jerk: jax.Array
    elapsed: jax.Array
    end_pose: jax.Array
    realized: jax.Array


def branch(held, scenario, env_config, plant, crowd, pstate, t0, index, *, steps: int,
            hold: bool, v_max: float) -> Outcome:
    dt = env_config.control_dt
    pstate = with_override(pstate, ClassOverride(index=jnp.asarray(index, jnp.int32),
                                                 hold=jnp.asarray(hold)))

    def distance(pose, crowd):
        d = jnp.linalg.norm(crowd.positions - pose[:2], axis=-1)
        return jnp.min(jnp.where(crowd.mask, d, jnp.inf))

    def body(carry, i):
        plant_s, crowd_s, ps, ended, collided, reached, min_d, n_run = carry
        running = ~ended
        t = t0 + i
        plant_n, crowd_n, ps_n, _, _, coll, success = env_lib.advance(
            held, scenario, env_config, plant_s=plant_s, crowd=crowd_s, pstate=ps,
            running=running, t=t)
        new_end = env_lib.episode_ends(scenario, running=running, collision=coll,
                                       success=success, t=t)
        min_d = jnp.where(running, jnp.minimum(min_d, distance(plant_n.pose, crowd_n)), min_d)
        carry = (plant_n, crowd_n, ps_n, ended | new_end, collided | (new_end & coll),
                 reached | (new_end & success & ~coll), min_d, n_run + running)
        return carry, (plant_n.velocity[0], running, plant_n.pose[:2], crowd_n.positions,
                       crowd_n.mask)

    init = (plant, crowd, pstate, jnp.zeros((), bool), jnp.zeros((), bool), jnp.zeros((), bool),
            distance(plant.pose, crowd), jnp.zeros((), jnp.int32))
    (plant_e, _, _, _, collided, reached, min_d, n_run), (speeds, running, xy, peds, here) = (
        jax.lax.scan(body, init, jnp.arange(steps, dtype=jnp.int32)))
    progress = (jnp.linalg.norm(plant.pose[:2] - scenario.goal)
                - jnp.linalg.norm(plant_e.pose[:2] - scenario.goal))
    elapsed = n_run * dt
    v = jnp.concatenate([plant.velocity[:1], speeds])
    ok = jnp.concatenate([jnp.ones((1,), bool), running])
    second = (v[2:] - 2.0 * v[1:-1] + v[:-2]) / dt**2
    both = ok[2:]  # rows i-1, i, i+1 all active (activity only ends)
    jerk = jnp.sqrt(jnp.sum(jnp.where(both, second**2, 0.0)) / jnp.maximum(jnp.sum(both), 1))
    # The class actually driven: the robot's path (held where the branch ended) against the
    # crowd's tracks, the slots present throughout (others count 0).
    path = jnp.concatenate([plant.pose[None, :2], xy])  # (steps+1, 2)
    wires = jnp.concatenate([crowd.positions[None], peds]).swapaxes(0, 1)  # (P, steps+1, 2)
    present = crowd.mask & jnp.all(here, axis=0)
    realized = jnp.where(present, homology.h_signature(path, wires), 0.0)
    return Outcome(collided=collided, reached=reached, min_distance=min_d, progress=progress,
                   time_lost=elapsed - progress / v_max, jerk=jerk, elapsed=elapsed,
                   end_pose=plant_e.pose, realized=realized)


def run_branches(held: Held, scenarios, env_config, decisions: Decisions, *,
                 config: BranchConfig, progress=None, timing: dict | None = None) -> Outcome:
    """Outcomes (E, S, K) of forcing every class k of every decision (invalid classes and
    ended episodes are run too, as padding: mask them with decisions.valid / running).
    timing: a dict to receive "compile_s", the seconds of compiling the chunk's program (done
    once, before the first chunk runs)."""
    steps, _ = config.steps(env_config.control_dt)
    env_lib.make_plant(env_config.plant, env_config.plant_config)  # built outside the trace
    e, s, k = decisions.valid.shape
    flat = jax.tree.map(lambda x: x.reshape((e * s,) + x.shape[2:]), decisions)
    episode = np.repeat(np.arange(e), s * k)
    snap = np.repeat(np.arange(e * s), k)
    index = np.tile(np.arange(k), e * s)
    n = e * s * k
    chunk = min(config.chunk or n, n)
    v_max = held.config.v_max

    def one(scen, plant, crowd, pstate, t, idx):
        return branch(held, scen, env_config, plant, crowd, pstate, t, idx, steps=steps,
                       hold=config.hold == "held", v_max=v_max)

    def chunk_args(lo):
        sel = np.resize(np.arange(lo, min(lo + chunk, n)), chunk)
        take = lambda tree, ix: jax.tree.map(lambda x: x[ix], tree)
        return (take(scenarios, episode[sel]), take(flat.plant, snap[sel]),
                take(flat.crowd, snap[sel]), take(flat.pstate, snap[sel]),
                flat.t[snap[sel]], jnp.asarray(index[sel]))

    start = time.perf_counter()
    batch = jax.jit(jax.vmap(one)).lower(*chunk_args(0)).compile()
    if timing is not None:
        timing["compile_s"] = time.perf_counter() - start

    parts = []
    for lo in range(0, n, chunk):
        out = batch(*chunk_args(lo))
        q = min(chunk, n - lo)
        parts.append(jax.tree.map(lambda x, q=q: np.asarray(x)[:q], out))
        if progress is not None:
            progress.update(q)
    merged = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    return jax.tree.map(lambda x: x.reshape((e, s, k) + x.shape[1:]), merged)


# -- the oracle and the selectors ----------------------------------------------------------------


def oracle(outcomes: Outcome, valid, *, config: BranchConfig) -> tuple[jax.Array, jax.Array]:
    """(oracle index (...,) int32, equivalent (..., K) bool) over the last axis (K classes):
    the lexicographic rule of the module docstring; equivalent marks the valid classes with the
    oracle's first two keys and progress within progress_tolerance of it. jnp (jit-able; numpy
    inputs work too)."""
    valid = jnp.asarray(valid, bool)
    safe = ~jnp.asarray(outcomes.collided, bool)
    clear = jnp.asarray(outcomes.min_distance) >= config.clearance_target
    prog = jnp.asarray(outcomes.progress)
    key = jnp.where(valid, safe * 1e6 + clear * 1e3 + jnp.clip(prog, -100.0, 100.0), -jnp.inf)
    best = jnp.argmax(key, axis=-1).astype(jnp.int32)
    pick = lambda a: jnp.take_along_axis(a, best[..., None], -1)
    equivalent = (valid & (safe == pick(safe)) & (clear == pick(clear))
                  & (prog >= pick(prog) - config.progress_tolerance))
    return best, equivalent


def selector_picks(decisions: Decisions, *, kind: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Each selector's choice (E, S) at the decisions: shine_jax.selectors' rules, the
    planner's learned cost ("J_theta" for shine; gmpcc's class costs are J_len) and the planner
    as run (its kind's name: with the consistency factor and the dwell)."""
    valid = jnp.asarray(decisions.valid)
    e, s, k = valid.shape
    flat = lambda x: jnp.asarray(x).reshape((e * s,) + jnp.shape(x)[2:])
    args = dict(valid=flat(valid), lengths=flat(decisions.lengths),
                accelerations=flat(decisions.accelerations), h=flat(decisions.h))
    keys = jax.random.split(jax.random.PRNGKey(seed), e * s)
    picks = {}
    for name in selectors.SELECTORS:
        fn = jax.vmap(lambda v, length, a, h, key, name=name: selectors.choose(
            name, valid=v, lengths=length, accelerations=a, h=h, key=key))
        picks[name] = np.asarray(fn(args["valid"], args["lengths"], args["accelerations"],
                                    args["h"], keys)).reshape(e, s)
    if kind in kinds.LEARNED:
        picks["J_theta"] = np.asarray(jax.vmap(selectors.argmin_valid)(
            flat(decisions.class_costs), args["valid"])).reshape(e, s)
    picks[kind] = np.asarray(decisions.chosen).reshape(e, s)
    return picks


def summarize(decisions: Decisions, outcomes: Outcome, *, config: BranchConfig, kind: str,
              seed: int = 0) -> dict:
    """The closed-loop Table I: counts, the share of decisions with >= 2 classes, the share
    that matter, and per selector how often it picks the oracle class (on every counted
    decision and on those that matter), with Wilson 95 % intervals."""
    from shine_sim.evaluation import stats

    valid = np.asarray(decisions.valid, bool)
    running = np.asarray(decisions.running, bool)
    n_valid = valid.sum(-1)
    sampled = running & (n_valid >= 1)
    counted = running & (n_valid >= 2)
    best, equivalent = (np.asarray(x) for x in oracle(outcomes, valid, config=config))
    matters = counted & np.any(valid & ~equivalent, -1)

    def rate(hits, where):
        k, n = int(np.sum(hits & where)), int(np.sum(where))
        lo, hi = stats.wilson_interval(k, n) if n else (None, None)
        return {"rate": (k / n) if n else None, "k": k, "n": n, "ci95": [lo, hi]}

    table = {"decisions": int(sampled.sum()), "with_2_or_more_classes": rate(counted, sampled),
             "matter": rate(matters, counted), "selectors": {}}
    for name, pick in selector_picks(decisions, kind=kind, seed=seed).items():
        ok = (pick >= 0) & (pick < valid.shape[-1])
        hit = ok & np.take_along_axis(equivalent, np.clip(pick, 0, None)[..., None], -1)[..., 0]
        table["selectors"][name] = {"all": rate(hit, counted), "matter": rate(hit, matters)}
    safe = ~np.asarray(outcomes.collided, bool)
    oracle_safe = np.take_along_axis(safe, best[..., None], -1)[..., 0]
    chosen = np.asarray(decisions.chosen)
    chosen_safe = np.take_along_axis(safe, np.clip(chosen, 0, None)[..., None], -1)[..., 0]
    table["branch_collisions"] = {
        "any_class": rate(np.any(valid & ~safe, -1), counted),
        "oracle": rate(~oracle_safe, counted),
        "as_run": rate(~chosen_safe & (chosen >= 0), counted)}
    table["realized"] = realized_classes(decisions, outcomes, counted=counted, rate=rate)
    return table


def realized_classes(decisions: Decisions, outcomes: Outcome, *, counted, rate) -> dict:
    """How often forcing a class makes the robot pass the crowd another way: per counted
    decision, whether the valid branches drove >= 2 distinct realized classes (Outcome.realized),
    and per forced branch (a valid class other than the one chosen) whether it drove a class
    other than the chosen branch's. Where a forced class is not realized the MPC (or its
    backup) went the chosen way anyway, and no selector's choice could change that pass."""
    valid = np.asarray(decisions.valid, bool)
    h = np.asarray(outcomes.realized)  # (E, S, K, P)
    chosen = np.clip(np.asarray(decisions.chosen), 0, valid.shape[-1] - 1)
    mine = np.take_along_axis(h, chosen[..., None, None], -2)  # (E, S, 1, P)
    other = np.any(h != mine, -1)  # (E, S, K): drove another way than the chosen branch
    forced = valid & counted[..., None] & (np.arange(valid.shape[-1]) != chosen[..., None])
    return {"decisions_with_2_or_more_realized": rate(np.any(valid & other, -1), counted),
            "forced_branches_realized": rate(other, forced)}
