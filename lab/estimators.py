"""Gradient estimators of a scalar objective f(theta, key) that see discrete events.

    g = pathwise_gradient(f, theta, key)                                  # jax.grad
    g = smoothed_gradient(f, theta, key, sigma=0.1, samples=16)           # zeroth order
    g, info = mixed_gradient(f, theta, key, sigma=0.1, samples=16)        # the one that fits

theta is any pytree of float arrays (a dict of () log values in `shine tune`); f(theta, key)
returns a () float; key is a PRNG key (2,) that f may use for its own randomness. Every
estimator returns a pytree shaped like theta. All are pure and jit-able (f is a static
argument: wrap them in jax.jit with a closure, or pass f through functools.partial).

- pathwise: the derivative of f itself at theta. Blind to discrete events: where f jumps (a
  collision, a class switch, an active-set change) it is zero or points the wrong way.
- smoothed (randomised smoothing, Gaussian perturbation): an unbiased estimate of the gradient of
  f_sigma(theta) = E_w f(theta + sigma w), w ~ N(0, I) over every element of theta, by
  antithetic pairs on common random numbers,
      g = 1 / (2 sigma n) sum_i [f(theta + sigma w_i, k_i) - f(theta - sigma w_i, k_i)] w_i,
  n = samples pairs (2 n evaluations of f, no derivative of f needed). It sees jumps within
  about sigma, at the price of variance (which grows with the dimension of theta) and the bias
  of smoothing (f_sigma is not f).
- mixed: Suh et al. (ICML 2022, "Do differentiable simulators give better policy
  gradients?") combine the two. Here with a simple agreement rule, not their variance-weighted
  alpha-order mix: the pathwise gradient where it agrees with the smoothed one (cosine >=
  min_cosine and norm ratio within [1 / max_norm_ratio, max_norm_ratio]), else the smoothed one.
  Cost: one value-and-gradient plus 2 n evaluations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

ESTIMATORS = ("pathwise", "smoothed", "mixed")

Objective = Callable[[Any, jax.Array], jax.Array]


def pathwise_gradient(objective: Objective, theta, key: jax.Array):
    """jax.grad of objective(theta, key) w.r.t. theta (a pytree like theta)."""
    return jax.grad(objective)(theta, key)


def smoothed_gradient(objective: Objective, theta, key: jax.Array, *, sigma: float = 0.1,
                      samples: int = 16, sequential: bool = False, with_stderr: bool = False):
    """The antithetic Gaussian-smoothing gradient of objective at theta (module docstring).

    sigma: the perturbation's standard deviation, in theta's units (log units in `shine tune`);
    samples: antithetic pairs n (2 n evaluations); key: splits into the perturbations w (n, D)
    and the objective's keys k_i (each pair shares its k_i: common random numbers); sequential:
    evaluate the pairs one after another (lax.map: the memory of one evaluation) instead of
    vmapped at once. Returns a pytree like theta; with with_stderr, (that, the standard error
    of its flattened estimate (D,), from the pairs' spread)."""
    if sigma <= 0 or samples < 1:
        raise ValueError(f"smoothed_gradient needs sigma > 0 and samples >= 1, got {sigma}, "
                         f"{samples}")
    flat, unravel = ravel_pytree(theta)
    key_noise, key_objective = jax.random.split(key)
    noise = jax.random.normal(key_noise, (samples,) + flat.shape, flat.dtype)
    keys = jax.random.split(key_objective, samples)

    def pair(inputs):
        w, k = inputs
        up = objective(unravel(flat + sigma * w), k)
        down = objective(unravel(flat - sigma * w), k)
        return (up - down) / (2.0 * sigma) * w  # (D,)

    per_pair = (jax.lax.map(pair, (noise, keys)) if sequential
                else jax.vmap(lambda w, k: pair((w, k)))(noise, keys))  # (n, D)
    estimate = jnp.mean(per_pair, 0)
    if not with_stderr:
        return unravel(estimate)
    stderr = jnp.std(per_pair, 0, ddof=1 if samples > 1 else 0) / jnp.sqrt(samples)
    return unravel(estimate), stderr


def agreement(pathwise, smoothed, *, min_cosine: float = 0.7, max_norm_ratio: float = 2.0
              ) -> dict[str, jax.Array]:
    """Whether two gradient pytrees agree: {"agree": () bool, "cosine": (), "norm_ratio": ()
    (|pathwise| / |smoothed|)}. Agree: cosine >= min_cosine and the norm ratio within
    [1 / max_norm_ratio, max_norm_ratio]; a zero gradient agrees with nothing nonzero."""
    p, _ = ravel_pytree(pathwise)
    s, _ = ravel_pytree(smoothed)
    norm_p, norm_s = jnp.linalg.norm(p), jnp.linalg.norm(s)
    tiny = jnp.finfo(p.dtype).tiny
    cosine = jnp.dot(p, s) / jnp.maximum(norm_p * norm_s, tiny)
    ratio = norm_p / jnp.maximum(norm_s, tiny)
    agree = ((cosine >= min_cosine) & (ratio >= 1.0 / max_norm_ratio) & (ratio <= max_norm_ratio)
             & jnp.all(jnp.isfinite(p)))
    return {"agree": agree, "cosine": cosine, "norm_ratio": ratio}


def mixed_gradient(objective: Objective, theta, key: jax.Array, *, sigma: float = 0.1,
                   samples: int = 16, min_cosine: float = 0.7, max_norm_ratio: float = 2.0,
                   sequential: bool = False, pathwise=None):
    """The pathwise gradient where it agrees with the smoothed one (``agreement``), else the
    smoothed one. pathwise: a precomputed pathwise gradient (None: jax.grad of objective at
    (theta, key)). Returns (gradient like theta, {"agree", "cosine", "norm_ratio",
    "pathwise", "smoothed"}); the choice is jnp.where, so it traces under jit."""
    if pathwise is None:
        pathwise = pathwise_gradient(objective, theta, key)
    smoothed = smoothed_gradient(objective, theta, key, sigma=sigma, samples=samples,
                                 sequential=sequential)
    info = agreement(pathwise, smoothed, min_cosine=min_cosine, max_norm_ratio=max_norm_ratio)
    chosen = jax.tree.map(lambda p, s: jnp.where(info["agree"], p, s), pathwise, smoothed)
    return chosen, {**info, "pathwise": pathwise, "smoothed": smoothed}
