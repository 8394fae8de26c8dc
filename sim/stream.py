"""A continuously refilled batch of episodes: throughput without waiting for the slowest one.

    result = run_stream(planner, make_scenarios("corridor", 0, 4 * 4096), EnvConfig(),
                        slots=4096, max_steps=1200)
    rate = 60 * result.finished.sum() / seconds

`env.run_batch` runs E episodes side by side until the slowest one ends, so every slot idles
after its own episode has finished (the corridor: about 350 steps on average; a batch runs as
long as its slowest episode, up to the 600-step timeout). Here S slots draw episodes from a pool
of N in order: when a slot's episode ends (collision, success or timeout, as in
`env.run_episode`) the next episode of the pool starts in that slot at the following step. The
loop stops after max_steps control periods or once the pool is used up and every slot is idle.
Nothing but each episode's outcome is kept (no trajectories), so memory does not grow with the
pool.

Each episode's outcome depends only on its scenario and planner key, not on its slot or start
step: the same (reached_goal, collided, timed_out, end_step) as `run_batch` gives for it. Beside
the outcome, each episode records whether every command, robot state and pedestrian state it went
through was finite (`finite`) and the largest |v| and |omega| it commanded, so that long runs
(benchmarks/long_run.py) can check that nothing diverges without keeping the trajectories.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from shine_sim.env import EnvConfig, _ByIdentity, _prepare, advance, episode_start
from shine_sim.scenarios import Scenario


@struct.dataclass
class StreamResult:
    """Outcomes of the pool's N episodes: started, finished, reached_goal, collided,
    timed_out, finite (N,) bool; end_step (N,) int32 (the row that ended the episode, as in
    Trajectory); max_speed, max_turn_rate (N,) float: the largest |v| (m/s) and |omega| (rad/s)
    commanded; steps () int32: control periods the stream ran."""

    started: jax.Array
    finished: jax.Array
    reached_goal: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    end_step: jax.Array
    finite: jax.Array
    max_speed: jax.Array
    max_turn_rate: jax.Array
    steps: jax.Array


class _Slots(NamedTuple):
    """The stream's carry: per slot (leading S axis) its scenario, plant, crowd and planner
    state, step t within its episode, pool index (-1: idle) and whether it runs; the pool's next
    index and the outcomes so far (dict of (N,) arrays, StreamResult's fields); per slot whether
    its episode stayed finite so far and its largest |v| and |omega| commands."""

    scenario: Any
    plant: Any
    crowd: Any
    planner: Any
    t: jax.Array
    index: jax.Array
    alive: jax.Array
    next_index: jax.Array
    results: dict
    finite: jax.Array
    max_speed: jax.Array
    max_turn_rate: jax.Array


def _all_finite(*trees) -> jax.Array:
    """(S,) bool: every floating leaf of the trees (leading S axis) is finite in that slot."""
    flags = [jnp.all(jnp.isfinite(x).reshape(x.shape[0], -1), axis=1)
             for t in trees for x in jax.tree.leaves(t)
             if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack(flags), axis=0)


def _take(tree, index):
    return jax.tree.map(lambda x: x[index], tree)


def _stream(planner: Any, pool: Scenario, keys: jax.Array, config: EnvConfig, slots: int,
            max_steps: int) -> StreamResult:
    n = keys.shape[0]
    t_max = config.timeout_steps
    start = jax.vmap(lambda s, k: episode_start(planner, s, config, k))
    step = jax.vmap(lambda s, p, c, q, r, t: advance(planner, s, config, plant_s=p, crowd=c,
                                                     pstate=q, running=r, t=t))

    def record(results, where, index, **values):
        """Outcomes of the slots flagged `where` into their pool entries."""
        target = jnp.where(where, index, n)  # index n: dropped
        return {**results, **{f: results[f].at[target].set(v, mode="drop")
                              for f, v in values.items()}}

    def load(c: _Slots, free) -> _Slots:
        """Start the pool's next episodes in the `free` slots (in slot order)."""
        new_index = c.next_index + jnp.cumsum(free) - 1
        take = free & (new_index < n)
        safe = jnp.clip(new_index, 0, n - 1)
        scen = _take(pool, safe)
        plant0, crowd0, pstate0, coll0, goal0 = start(scen, keys[safe])
        ended0 = coll0 | goal0  # ended at row 0: recorded now, the slot is free again
        finite0 = _all_finite(plant0, crowd0)
        results = record(c.results, take, new_index, started=take, finite=finite0)
        results = record(results, take & ended0, new_index, finished=ended0,
                         reached_goal=goal0 & ~coll0, collided=coll0,
                         timed_out=jnp.zeros_like(coll0), end_step=jnp.zeros_like(new_index))
        keep = lambda new, old: _where_slots(take, new, old)  # noqa: E731
        return _Slots(keep(scen, c.scenario), keep(plant0, c.plant), keep(crowd0, c.crowd),
                      keep(pstate0, c.planner), jnp.where(take, 0, c.t),
                      jnp.where(take, new_index, jnp.where(free, -1, c.index)),
                      jnp.where(take, ~ended0, c.alive & ~free),
                      jnp.minimum(c.next_index + jnp.sum(free), n), results,
                      jnp.where(take, finite0, c.finite),
                      jnp.where(take, 0.0, c.max_speed), jnp.where(take, 0.0, c.max_turn_rate))

    def body(state):
        k, c = state
        plant_n, crowd_n, pstate_n, command, _, coll, success = step(
            c.scenario, c.plant, c.crowd, c.planner, c.alive, c.t)
        t_n = c.t + 1
        end = c.alive & (coll | success | (t_n >= t_max))
        finite = c.finite & _all_finite(command, plant_n, crowd_n)
        max_speed = jnp.maximum(c.max_speed, jnp.abs(command[:, 0]))
        max_turn_rate = jnp.maximum(c.max_turn_rate, jnp.abs(command[:, 1]))
        results = record(c.results, end, c.index, finished=end, reached_goal=success & ~coll,
                         collided=coll, timed_out=~coll & ~success,
                         end_step=jnp.where(coll | success, t_n, t_max), finite=finite,
                         max_speed=max_speed, max_turn_rate=max_turn_rate)
        c = c._replace(plant=plant_n, crowd=crowd_n, planner=pstate_n, t=t_n,
                       alive=c.alive & ~end, results=results, finite=finite,
                       max_speed=max_speed, max_turn_rate=max_turn_rate)
        return k + 1, load(c, ~c.alive)

    def running(state):
        k, c = state
        return (k < max_steps) & (jnp.any(c.alive) | (c.next_index < n))

    results = {f: jnp.zeros((n,), bool) for f in ("started", "finished", "reached_goal",
                                                    "collided", "timed_out")}
    results["end_step"] = jnp.zeros((n,), jnp.int32)
    zeros = jnp.zeros((slots,), jnp.int32)
    first = _take(pool, zeros)  # placeholders of the right shapes, replaced by load
    plant0, crowd0, pstate0, _, _ = start(first, keys[zeros])
    dtype = plant0.pose.dtype
    results["finite"] = jnp.zeros((n,), bool)
    results["max_speed"] = jnp.zeros((n,), dtype)
    results["max_turn_rate"] = jnp.zeros((n,), dtype)
    c = _Slots(first, plant0, crowd0, pstate0, zeros, zeros - 1, zeros.astype(bool),
               jnp.zeros((), jnp.int32), results, jnp.ones((slots,), bool),
               jnp.zeros((slots,), dtype), jnp.zeros((slots,), dtype))
    k, c = jax.lax.while_loop(running, body, (jnp.zeros((), jnp.int32),
                                              load(c, jnp.ones((slots,), bool))))
    # Episodes still running when the stream stops: their flags so far.
    results = record(c.results, c.alive, c.index, finite=c.finite, max_speed=c.max_speed,
                     max_turn_rate=c.max_turn_rate)
    return StreamResult(steps=k, **results)


def _where_slots(flag, new, old):
    """Per slot: new where flag (S,), else old; leaves with a leading S axis."""
    return jax.tree.map(
        lambda a, b: jnp.where(flag.reshape(flag.shape + (1,) * (a.ndim - 1)), a, b), new, old)


@functools.lru_cache(maxsize=16)
def _jitted(planner: _ByIdentity, config: EnvConfig, slots: int, max_steps: int):
    return jax.jit(lambda pool, keys: _stream(planner.obj, pool, keys, config, slots,
                                              max_steps))


def run_stream(planner: Any, pool: Scenario, config: EnvConfig = EnvConfig(), *,
               keys: jax.Array | None = None, slots: int = 64, max_steps: int = 1200
               ) -> StreamResult:
    """Run the pool's episodes (leading axis N) through `slots` parallel slots for at most
    max_steps control periods (module docstring). keys (N,): planner keys (default: those of
    run_batch for N episodes)."""
    if slots < 1 or max_steps < 1:
        raise ValueError("slots and max_steps must be positive")
    wrapped, keys = _prepare(planner, pool, config, keys)
    return _jitted(wrapped, config, slots, max_steps)(pool, keys)


def compile_stream(planner: Any, pool: Scenario, config: EnvConfig = EnvConfig(), *,
                   keys: jax.Array | None = None, slots: int = 64, max_steps: int = 1200):
    """run_stream compiled ahead of time for these shapes: returns f(pool, keys)."""
    wrapped, keys = _prepare(planner, pool, config, keys)
    return _jitted(wrapped, config, slots, max_steps).lower(pool, keys).compile()
