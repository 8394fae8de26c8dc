"""Class selectors: rules that pick one of a replan's K guidance candidates.

    index = selectors.choose("fewest_flips", valid=v, lengths=l, accelerations=a, h=h)

Every rule sees the candidates' validity (K,) bool, J_len lengths (K,) m, J_acc accelerations
(K,) and H-signatures h (K, P) (H_ref per pedestrian: 0 passes as the straight start-goal line
does, +-1 on the other side; 0 for absent pedestrians), and returns the index () int32 of a
valid candidate (0 when none is valid):

- "J_len", "J_acc", "J_mix": the paper's heuristics (shine_jax.costs.heuristic);
- "H0_rule": the H = 0 class (passes everybody as the straight line does) where it is among
  the candidates, else the shortest;
- "fewest_flips": the fewest pedestrians passed on a non-zero side, ties by length (the rule
  that "H = 0 where possible" becomes when the H = 0 class is missing);
- "random": a uniformly random valid candidate (needs a PRNG key).

Pure jnp on fixed shapes: jit and vmap over replans.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import costs

SELECTORS = ("J_len", "J_acc", "J_mix", "H0_rule", "fewest_flips", "random")
#: the deterministic rules on the H-signatures (a planner's `heuristic` may name them)
H_RULES = ("H0_rule", "fewest_flips")
#: m: a flip outweighs any path length (guidance paths are a few tens of metres at most)
_FLIP_COST = 1e4


def flips(h: jax.Array, present: jax.Array | None = None) -> jax.Array:
    """Pedestrians (...,) int32 passed on a non-zero side: h (..., P) H vectors, present
    (..., P) bool broadcastable to h (None: all). numpy or jax arrays."""
    nonzero = jnp.abs(jnp.asarray(h)) > 0.5
    if present is not None:
        nonzero = nonzero & jnp.asarray(present, bool)
    return jnp.sum(nonzero, axis=-1).astype(jnp.int32)


def rule_costs(name: str, *, lengths: jax.Array, accelerations: jax.Array | None,
               h: jax.Array, present: jax.Array | None = None) -> jax.Array:
    """Costs (K,) of a deterministic rule (lower is better; SELECTORS except "random");
    present (P,) bool: the pedestrians the H rules count (None: all; h is 0 for absent ones in
    the planner's own candidates); accelerations: J_acc and J_mix only."""
    lengths = jnp.asarray(lengths)
    if name in ("J_len", "J_acc", "J_mix"):
        heuristic = {"J_len": "length", "J_acc": "acceleration", "J_mix": "mix"}[name]
        return costs.heuristic(heuristic, lengths, jnp.asarray(accelerations))
    n_flips = flips(h, present).astype(lengths.dtype)
    if name == "H0_rule":
        return lengths + _FLIP_COST * (n_flips > 0)
    if name == "fewest_flips":
        return lengths + _FLIP_COST * n_flips
    raise ValueError(f"unknown selector {name!r}; choose from {', '.join(SELECTORS)}")


def argmin_valid(cost: jax.Array, valid: jax.Array) -> jax.Array:
    """Index () int32 of the least finite cost among valid candidates (NaN and inf rank last;
    the first valid one when none is finite; 0 when none is valid)."""
    valid = jnp.asarray(valid, bool)
    key = jnp.where(valid & ~jnp.isnan(cost), cost, jnp.inf)
    index = jnp.where(jnp.any(key < jnp.inf), jnp.argmin(key), jnp.argmax(valid))
    return index.astype(jnp.int32)


def choose(name: str, *, valid: jax.Array, lengths: jax.Array, accelerations: jax.Array | None,
           h: jax.Array, present: jax.Array | None = None, key: jax.Array | None = None
           ) -> jax.Array:
    """The candidate () int32 a selector picks (module docstring); present as in rule_costs;
    key: "random"'s PRNG key."""
    valid = jnp.asarray(valid, bool)
    if name == "random":
        if key is None:
            raise ValueError("the random selector needs a PRNG key")
        noise = jax.random.uniform(key, valid.shape)
        return argmin_valid(noise, valid)
    return argmin_valid(rule_costs(name, lengths=lengths, accelerations=accelerations, h=h,
                                   present=present), valid)
