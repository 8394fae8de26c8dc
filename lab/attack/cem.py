"""The cross-entropy arm of `shine attack`: a gradient-free search of the same box.

Per slot (one nominal episode each, leading axis B) a diagonal Gaussian on the normalised box
coordinate u, started at the prior (mean u0, std sigma of ``Box``). Each iteration draws its
population from the prior's plausibility rule with the current mean and std (``sample_plausible``:
truncated to [0, 1], the first plausible of `tries` draws), scores every sample by one forward
rollout and moves mean and std towards the elite (the `elite_fraction` lowest scores):

    mean' = a mean_elite + (1 - a) mean,   std' = max(a std_elite + (1 - a) std, min_std sigma)

(a: CEMConfig.smoothing). The score of a sample (m, lower is closer to a failure) is the
attack's objective (``Terms.score``, AttackConfig.objective): by default the hard minimum over
the rows and pedestrians of the moving margin's terms (clearance + slow_weight x slow(v)); with
"slack" or "brake" the MPC's violations or the planner's first brake enter it
(``objective_score``); a plausible sample whose rollout collided while the robot
moved (``Terms.collided_moving``) is a candidate, goes to validation and scores
CANDIDATE_BONUS lower; an implausible or non-finite one scores +inf and is never in the elite.
The loop counts evaluations: one per rollout, one per candidate's validation, and stops when
the budget cannot pay for another batch of B rollouts (so it ends within one batch of the
budget: less than B under it, or over it by the last batch's validations, at most B).

    state = init_state(box); u, found = sample(key, state, box, box_config, n, tries)
    state = update(state, u, score, evaluated, box, config)            # jitted, vmapped
    out = cem_loop(evaluate, key, box, box_config, config, budget)     # the arm, host loop
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_lab.attack.box import Box, sample_plausible
from shine_lab.attack.config import N_VARIABLES, BoxConfig, CEMConfig

CANDIDATE_BONUS = 100.0  # m subtracted from a candidate's score: candidates lead the elite


@struct.dataclass
class CEMState:
    """Per slot: mean and std (B, P, 6) of the diagonal Gaussian on u."""

    mean: jax.Array
    std: jax.Array


def init_state(box: Box) -> CEMState:
    """The prior: mean u0, std sigma (B, P, 6)."""
    return CEMState(mean=box.u0, std=box.sigma)


def population_size(budget: int, slots: int, config: CEMConfig) -> int:
    """Samples per slot and iteration: the budget split over config.iterations (at least
    config.min_population)."""
    return max(config.min_population, int(budget) // max(int(slots) * config.iterations, 1))


def sample(key: jax.Array, state: CEMState, box: Box, box_config: BoxConfig, n: int,
           tries: int = 16) -> tuple[jax.Array, jax.Array]:
    """(u (B, n, P, 6), found (B, n) bool): n draws per slot from the slot's Gaussian truncated
    to the box, rejection-sampled on plausibility as the i.i.d. arm's (found False: none of the
    tries was plausible)."""

    def one_slot(k, mean, std, b):
        b = b.replace(u0=mean, sigma=std)
        return jax.vmap(lambda kk: sample_plausible(kk, b, box_config, tries))(
            jax.random.split(k, n))

    keys = jax.random.split(key, state.mean.shape[0])
    return jax.vmap(one_slot)(keys, state.mean, state.std, box)


def score(terms, found) -> tuple[jax.Array, jax.Array]:
    """(score (B,) m, candidate (B,) bool) of one batch of rollouts (``Terms``) of draws with
    plausibility flags found (B,): ``Terms.score`` (AttackConfig.objective's; the moving
    clearance by default), CANDIDATE_BONUS lower for a candidate, +inf where implausible or
    not finite."""
    finite = jnp.isfinite(terms.score) & jnp.isfinite(terms.margin)
    valid = finite & terms.plausible & found
    candidate = valid & terms.collided_moving
    s = terms.score - CANDIDATE_BONUS * candidate.astype(terms.margin.dtype)
    return jnp.where(valid, s, jnp.inf), candidate


def update(state: CEMState, u: jax.Array, scores: jax.Array, evaluated: jax.Array, box: Box,
           config: CEMConfig) -> CEMState:
    """The smoothed elite update of every slot: u (B, n, P, 6), scores (B, n) (+inf: never
    elite), evaluated (n,) bool (the samples this iteration paid for). A slot without a finite
    evaluated score keeps its Gaussian."""

    def one_slot(mean, std, uu, s, sigma):
        valid = evaluated & jnp.isfinite(s)
        n_elite = jnp.maximum(1, jnp.ceil(config.elite_fraction
                                          * jnp.sum(evaluated)).astype(jnp.int32))
        rank = jnp.argsort(jnp.argsort(jnp.where(valid, s, jnp.inf)))
        elite = valid & (rank < n_elite)
        count = jnp.sum(elite)
        w = (elite / jnp.maximum(count, 1)).astype(uu.dtype)[:, None, None]
        mu = jnp.sum(w * uu, 0)
        sd = jnp.sqrt(jnp.sum(w * (uu - mu) ** 2, 0))
        a = config.smoothing
        new_mean = jnp.clip(a * mu + (1 - a) * mean, 0.0, 1.0)
        new_std = jnp.maximum(a * sd + (1 - a) * std, config.min_std * sigma)
        keep = count == 0
        return jnp.where(keep, mean, new_mean), jnp.where(keep, std, new_std)

    mean, std = jax.vmap(one_slot)(state.mean, state.std, u, scores, box.sigma)
    return CEMState(mean=mean, std=std)


@functools.lru_cache(maxsize=16)
def _jitted(box_config: BoxConfig, config: CEMConfig, n: int):
    """(draw, step): ``sample`` and ``update`` jitted for these settings, once per process (a
    later round of the same search reuses their compilation)."""
    draw = jax.jit(lambda k, s, bx: sample(k, s, bx, box_config, n, config.tries))
    step = jax.jit(lambda s, u, sc, ev, bx: update(s, u, sc, ev, bx, config))
    return draw, step


def cem_loop(evaluate: Callable, key: jax.Array, box: Box, box_config: BoxConfig,
             config: CEMConfig, budget: int, *, validation_cost: int = 1, log=None,
             state: CEMState | None = None, start: int = 0,
             population: int | None = None) -> dict:
    """The cross-entropy arm at `budget` evaluations (closed-loop forward episodes).

    evaluate(u (B, P, 6), found (B,)) -> (score (B,), candidate (B,)), numpy or jax: one batch
    of rollouts, sample j of every slot (one evaluation each). Each candidate costs
    validation_cost more. The loop stops when fewer than B evaluations are left (the last
    iteration may be partial), so budget - B < evaluations <= budget + B x validation_cost.
    Returns the candidates (episode, u, iteration), evaluations (rollouts + validation_cost x
    candidates), unspent (budget - evaluations), rollouts, population, iterations run,
    seconds (rollouts and updates, no compilation of evaluate), per iteration the median over
    slots of the best score without the candidates' bonus (m) and the mean std (u units), and
    the final "state". state, start, population: continue a previous call (its "state", at
    iteration `start`: keys fold_in(key, iteration); its population, which otherwise is
    ``population_size(budget, ...)``), as the rounds of `shine attack --until-failures` do."""
    b, p = (int(d) for d in box.lo.shape[:2])
    n = population_size(budget, b, config) if population is None else int(population)
    draw, step = _jitted(box_config, config, n)
    state = init_state(box) if state is None else state
    used, it, rollouts = 0, int(start), 0
    episode, us, when, best, spread = [], [], [], [], []
    seconds = 0.0
    while budget - used >= b:
        t0 = time.time()
        u, found = draw(jax.random.fold_in(key, it), state, box)
        u, found = np.asarray(u), np.asarray(found)
        scores = np.full((b, n), np.inf, np.float32)
        hits = np.zeros((b, n), bool)
        evaluated = np.zeros((n,), bool)
        for j in range(n):
            if budget - used < b:
                break
            s, cand = evaluate(u[:, j], found[:, j])
            s, cand = np.asarray(s), np.asarray(cand, bool)
            scores[:, j], hits[:, j] = s, cand
            evaluated[j] = True
            rollouts += b
            hit = np.flatnonzero(cand)
            used += b + validation_cost * len(hit)
            episode += hit.tolist()
            us += list(u[hit, j])
            when += [it] * len(hit)
        state = step(state, jnp.asarray(u), jnp.asarray(scores), jnp.asarray(evaluated), box)
        jax.block_until_ready(state)
        seconds += time.time() - t0
        plain = scores + CANDIDATE_BONUS * hits  # the score without the candidates' bonus
        best.append(float(np.median(np.min(plain[:, evaluated], 1))))
        spread.append(float(np.mean(np.asarray(state.std))))
        if log is not None:
            log(f"cem iteration {it}: {int(evaluated.sum())} samples per slot, candidates "
                f"{len(episode)}, median best score {best[-1]:.3f} m")
        it += 1
    return {"episode": np.asarray(episode, np.int32),
            "u": np.stack(us) if us else np.zeros((0, p, N_VARIABLES), np.float32),
            "iteration": np.asarray(when, np.int32), "evaluations": int(used),
            "rollouts": int(rollouts), "candidates": len(episode), "population": n,
            "iterations": it - int(start), "seconds": seconds, "best_score": best,
            "mean_std": spread,
            "budget": int(budget), "unspent": int(budget - used), "state": state}


def expected_iterations(budget: int, slots: int, config: CEMConfig) -> int:
    """Iterations the loop runs at `budget` when no candidate is found."""
    n = population_size(budget, slots, config)
    return math.ceil((int(budget) // int(slots)) / n)
