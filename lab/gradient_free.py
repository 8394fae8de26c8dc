"""Gradient-free searches over `shine tune`'s theta at a budget of forward-equivalents.

theta: {name: () float32 log value} (shine_lab.diff). problem: the tune's objective with
``f(theta, scenarios, keys) -> (mean objective (), terms)``, ``batch(seed, n) -> (scenarios,
keys)`` (the episodes of a seed) and ``bounds`` ({name: natural upper bound},
diff.upper_bounds); cfg: the tune section (train_seed, episodes, random_scale). One
forward-equivalent is one evaluation of f on a batch of cfg.episodes episodes.
"""

from __future__ import annotations

import math

import numpy as np


def run_es(problem, theta0, cfg, budget: float, *, seed: int = 0, progress=None) -> dict:
    """(1+1)-ES with the 1/5 success rule until `budget` forward-equivalents are spent
    (candidates projected onto diff.upper_bounds)."""
    import jax.numpy as jnp

    from shine_lab import diff

    rng = np.random.default_rng(seed)
    theta, scale = dict(theta0), cfg.random_scale
    history, cost, step = [], 0.0, 0
    while cost + 2.0 <= budget + 1e-9:
        scenarios, keys = problem.batch(cfg.train_seed + step, cfg.episodes)
        cand = diff.project({n: v + jnp.float32(scale * rng.standard_normal())
                             for n, v in theta.items()}, problem.bounds)
        j_inc = float(problem.f(theta, scenarios, keys)[0])
        j_cand = float(problem.f(cand, scenarios, keys)[0])
        cost += 2.0
        better = math.isfinite(j_cand) and j_cand < j_inc
        if better:
            theta = cand
        scale *= math.exp((1.0 if better else -0.25) / 3.0)  # 1/5 rule: stationary at p = 0.2
        history.append({"step": step, "objective": min(j_inc, j_cand) if better else j_inc,
                        "accepted": better, "cost": round(cost, 2), "scale": scale,
                        "theta": {n: float(jnp.exp(v)) for n, v in theta.items()}})
        step += 1
        if progress is not None:
            progress.update(1)
    return {"theta": theta, "history": history, "cost_forward_equivalents": cost}


def run_cma(problem, theta0, cfg, budget: float, *, seed: int = 0, progress=None) -> dict:
    """CMA-ES (pycma) from theta0 with step size cfg.random_scale (log space) and the
    parameters' upper bounds (diff.upper_bounds), until `budget` forward-equivalents are
    spent: generation g evaluates its population (one forward-equivalent each) on the
    episodes of seed train_seed + g (common random numbers within a generation). Returns the
    distribution's mean (pycma's xfavorite: on a noisy objective a better estimate than the
    best single evaluation) as theta, and the history per generation."""
    import cma
    import jax.numpy as jnp

    from shine_lab import diff

    names = list(theta0)
    x0 = np.array([float(theta0[n]) for n in names])
    upper = [math.log(problem.bounds[n]) if n in problem.bounds else np.inf for n in names]
    es = cma.CMAEvolutionStrategy(x0, cfg.random_scale,
                                  {"seed": seed + 1, "verbose": -9, "bounds": [None, upper]})

    def as_theta(x):
        return {n: jnp.float32(v) for n, v in zip(names, np.asarray(x, float), strict=True)}

    history, cost, generation = [], 0.0, 0
    while cost + es.popsize <= budget + 1e-9:
        scenarios, keys = problem.batch(cfg.train_seed + generation, cfg.episodes)
        population = es.ask()
        values = [float(problem.f(as_theta(x), scenarios, keys)[0]) for x in population]
        es.tell(population, [v if math.isfinite(v) else 1e30 for v in values])
        cost += es.popsize
        history.append({"step": generation, "objective": min(values), "accepted": True,
                        "cost": round(cost, 2), "scale": float(es.sigma),
                        "theta": {n: float(math.exp(v))
                                  for n, v in zip(names, es.result.xfavorite, strict=True)}})
        generation += 1
        if progress is not None:
            progress.update(1)
    theta = diff.project(as_theta(es.result.xfavorite), problem.bounds)
    return {"theta": theta, "history": history, "cost_forward_equivalents": cost,
            "population": int(es.popsize)}
