"""A continuously refilled batch of episodes: throughput without waiting for the slowest one.

    result = run_stream(planner, make_scenarios("corridor", 0, 4 * 4096), EnvConfig(),
                        slots=4096, max_steps=1200)
    rate = 60 * result.finished.sum() / seconds

`env.run_batch` runs E episodes side by side until the slowest one ends, so every slot idles
after its own episode has finished (the corridor: about 350 steps on average, the batch about
450). Here S slots draw episodes from a pool of N in order: when a slot's episode ends (collision,
success or timeout, as in `env.run_episode`) the next episode of the pool starts in that slot at
the following step. The loop stops after max_steps control periods or once the pool is used up
and every slot is idle. Nothing but each episode's outcome is kept (no trajectories), so memory
does not grow with the pool.

Each episode's outcome depends only on its scenario and planner key, not on its slot or start
step: the same (reached_goal, collided, timed_out, end_step) as `run_batch` gives for it.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from sim.env import EnvConfig, _ByIdentity, _prepare, advance, episode_start
from sim.scenarios import Scenario


@struct.dataclass
class StreamResult:
    """Outcomes of the pool's N episodes: started, finished, reached_goal, collided,
    timed_out (N,) bool; end_step (N,) int32 (the row that ended the episode, as in
    Trajectory); steps () int32: control periods the stream ran."""

    started: jax.Array
    finished: jax.Array
    reached_goal: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    end_step: jax.Array
    steps: jax.Array


def _take(tree, index):
    return jax.tree.map(lambda x: x[index], tree)


def _stream(planner: Any, pool: Scenario, keys: jax.Array, config: EnvConfig, slots: int,
            max_steps: int) -> StreamResult:
    n = keys.shape[0]
    t_max = config.timeout_steps
    start = jax.vmap(lambda s, k: episode_start(planner, s, config, k))
    step = jax.vmap(lambda s, p, c, q, r, t: advance(planner, s, config, p, c, q, r, t))

    def record(results, where, idx, reached, collided, timed_out, end_step):
        target = jnp.where(where, idx, n)  # index n: dropped
        fields = ("finished", "reached_goal", "collided", "timed_out", "end_step")
        values = (jnp.ones_like(where), reached, collided, timed_out, end_step)
        return {**results, **{f: results[f].at[target].set(v, mode="drop")
                              for f, v in zip(fields, values, strict=True)}}

    def load(carry, free):
        """Start the pool's next episodes in the `free` slots (in slot order)."""
        scen, plant_s, crowd, pstate, t, idx, alive, counter, results = carry
        new_idx = counter + jnp.cumsum(free) - 1
        take = free & (new_idx < n)
        safe = jnp.clip(new_idx, 0, n - 1)
        new_scen = _take(pool, safe)
        plant0, crowd0, pstate0, coll0, goal0 = start(new_scen, keys[safe])
        ended0 = coll0 | goal0
        results = record(results, take & ended0, new_idx, goal0 & ~coll0, coll0,
                         jnp.zeros_like(coll0), jnp.zeros_like(new_idx))
        results = {**results, "started": results["started"].at[
            jnp.where(take, new_idx, n)].set(True, mode="drop")}
        keep = lambda new, old: _where_slots(take, new, old)  # noqa: E731
        carry = (keep(new_scen, scen), keep(plant0, plant_s), keep(crowd0, crowd),
                 keep(pstate0, pstate), jnp.where(take, 0, t),
                 jnp.where(take, new_idx, jnp.where(free, -1, idx)),
                 jnp.where(take, ~ended0, alive & ~free),
                 jnp.minimum(counter + jnp.sum(free), n), results)
        return carry

    def body(state):
        k, carry = state
        scen, plant_s, crowd, pstate, t, idx, alive, counter, results = carry
        plant_n, crowd_n, pstate_n, _, _, coll, success = step(scen, plant_s, crowd, pstate,
                                                               alive, t)
        t_n = t + 1
        end = alive & (coll | success | (t_n >= t_max))
        results = record(results, end, idx, success & ~coll, coll, ~coll & ~success,
                         jnp.where(coll | success, t_n, t_max))
        carry = (scen, plant_n, crowd_n, pstate_n, t_n, idx, alive & ~end, counter, results)
        return k + 1, load(carry, ~carry[6])

    def running(state):
        k, carry = state
        return (k < max_steps) & (jnp.any(carry[6]) | (carry[7] < n))

    results = {f: jnp.zeros((n,), bool) for f in ("started", "finished", "reached_goal",
                                                    "collided", "timed_out")}
    results["end_step"] = jnp.zeros((n,), jnp.int32)
    first = _take(pool, jnp.zeros((slots,), jnp.int32))
    plant0, crowd0, pstate0, _, _ = start(first, keys[jnp.zeros((slots,), jnp.int32)])
    carry = (first, plant0, crowd0, pstate0, jnp.zeros((slots,), jnp.int32),
             jnp.full((slots,), -1, jnp.int32), jnp.zeros((slots,), bool),
             jnp.zeros((), jnp.int32), results)
    carry = load(carry, jnp.ones((slots,), bool))
    k, carry = jax.lax.while_loop(running, body, (jnp.zeros((), jnp.int32), carry))
    return StreamResult(steps=k, **carry[-1])


def _where_slots(flag, new, old):
    """Per slot: new where flag (S,), else old; leaves with a leading S axis."""
    return jax.tree.map(
        lambda a, b: jnp.where(flag.reshape(flag.shape + (1,) * (a.ndim - 1)), a, b), new, old)


@functools.lru_cache(maxsize=16)
def _jitted(planner: _ByIdentity, config: EnvConfig, slots: int, max_steps: int):
    return jax.jit(lambda pool, keys: _stream(planner.obj, pool, keys, config, slots,
                                              max_steps))


def run_stream(planner: Any, pool: Scenario, config: EnvConfig = EnvConfig(),
               keys: jax.Array | None = None, slots: int = 64, max_steps: int = 1200
               ) -> StreamResult:
    """Run the pool's episodes (leading axis N) through `slots` parallel slots for at most
    max_steps control periods (module docstring). keys (N,): planner keys (default: those of
    run_batch for N episodes)."""
    if slots < 1 or max_steps < 1:
        raise ValueError("slots and max_steps must be positive")
    wrapped, keys = _prepare(planner, pool, config, keys)
    return _jitted(wrapped, config, slots, max_steps)(pool, keys)


def compile_stream(planner: Any, pool: Scenario, config: EnvConfig = EnvConfig(),
                   keys: jax.Array | None = None, slots: int = 64, max_steps: int = 1200):
    """run_stream compiled ahead of time for these shapes: returns f(pool, keys)."""
    wrapped, keys = _prepare(planner, pool, config, keys)
    return _jitted(wrapped, config, slots, max_steps).lower(pool, keys).compile()
