"""The oracle planner: at every replan it runs the branches and follows the oracle class.

    result = oracle_episodes(held, scenarios, env_config, keys, config=BranchConfig())

An upper bound for class selection, not a planner for a robot (it sees the future of the
simulated crowd). Every `config.every` seconds the loop's state is branched exactly as
`shine_lab.branches` does (every candidate class of that replan forced and the whole loop
rolled on for `config.horizon` s), the oracle class by the same lexicographic rule is forced on
the replan and held until the next one (`ClassOverride(index, hold=True)`); between oracle
replans the planner runs as shipped. Its success against the planner's own on the same
episodes and seeds is the headroom: what any class selector could buy in that crowd.
Cost: per episode about (horizon / every) x K + 1 times the episode's control steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.planner import ClassOverride
from shine_lab import branches as br
from shine_sim import env as env_lib


@struct.dataclass
class OracleOutcome:
    """One episode of the oracle planner (leading axis E when batched): reached, collided,
    timed_out () bool; end_step () int32 (the row the episode ended on, T if none); replans ()
    int32 oracle replans with >= 2 classes; switched () int32 of those where the oracle class
    was not the planner's own choice."""

    reached: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    end_step: jax.Array
    replans: jax.Array
    switched: jax.Array


def _oracle_episode(held, scenario, env_config, key, *, config: br.BranchConfig
                    ) -> OracleOutcome:
    steps, every = config.steps(env_config.control_dt)
    t_max = env_config.timeout_steps
    plant0, crowd0, p0, coll0, goal0 = env_lib.episode_start(held, scenario, env_config, key)
    v_max = held.config.v_max

    def advance(carry, t):
        plant_s, crowd, ps, ended, end_step, collided, reached = carry
        running = ~ended & (t < t_max)
        plant_n, crowd_n, ps_n, _, info, coll, success = env_lib.advance(
            held, scenario, env_config, plant_s=plant_s, crowd=crowd, pstate=ps,
            running=running, t=t)
        new_end = (env_lib.episode_ends(scenario, running=running, collision=coll,
                                        success=success, t=t) | (running & (t + 1 >= t_max)))
        return (plant_n, crowd_n, ps_n, ended | new_end, jnp.where(new_end, t + 1, end_step),
                collided | (new_end & coll), reached | (new_end & success & ~coll)), info

    def block(state):
        b, carry, replans, switched = state
        plant_s, crowd, ps, ended = carry[:4]
        t0 = b * every
        # The replan as the planner would make it (its candidates and its choice) ...
        _, info = advance(carry, t0)
        valid = jnp.asarray(info.guidance_valid, bool)
        k = valid.shape[0]
        # ... every candidate's branch, and the oracle among them.
        outcomes = jax.vmap(lambda i: br.branch(
            held, scenario, env_config, plant_s, crowd, ps, t0, i, steps=steps,
            hold=config.hold == "held", v_max=v_max))(jnp.arange(k, dtype=jnp.int32))
        best, _ = br.oracle(outcomes, valid, config=config)
        counted = ~ended & (jnp.sum(valid) >= 2)
        forced = br.with_override(ps, ClassOverride(index=jnp.where(counted, best, -1),
                                                    hold=jnp.asarray(True)))
        carry = (plant_s, crowd, forced, *carry[3:])
        carry, _ = jax.lax.scan(lambda c, i: advance(c, t0 + i), carry,
                                jnp.arange(every, dtype=jnp.int32))
        return (b + 1, carry, replans + counted,
                switched + (counted & (best != info.class_index)))

    n_blocks = -(-t_max // every)
    init = (plant0, crowd0, p0, coll0 | goal0,
            jnp.where(coll0 | goal0, 0, t_max).astype(jnp.int32), coll0, goal0 & ~coll0)
    _, carry, replans, switched = jax.lax.while_loop(
        lambda s: (s[0] < n_blocks) & ~s[1][3], block,
        (jnp.zeros((), jnp.int32), init, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)))
    _, _, _, _, end_step, collided, reached = carry
    return OracleOutcome(reached=reached, collided=collided, timed_out=~(reached | collided),
                         end_step=end_step, replans=replans, switched=switched)


def oracle_batch(held: br.Held, env_config, *, config: br.BranchConfig):
    """jit(vmap) of one oracle-planner episode: f(scenarios (E,), keys (E,)) -> OracleOutcome
    (E,). Build it once and call it per chunk of the same size (one compilation)."""
    env_lib.make_plant(env_config.plant, env_config.plant_config)  # built outside the trace
    return jax.jit(jax.vmap(lambda s, k: _oracle_episode(held, s, env_config, k, config=config)))


def oracle_episodes(held: br.Held, scenarios, env_config, keys, *, config: br.BranchConfig
                    ) -> OracleOutcome:
    """OracleOutcome (E,) of the oracle planner on batched scenarios (E) with planner keys
    (E,) (the same keys as `shine bench`'s episodes pair them with the planner's own run)."""
    return oracle_batch(held, env_config, config=config)(scenarios, keys)


def chunks(n: int, size: int | None):
    """Index arrays covering 0..n-1 in chunks of `size` (None: one), each padded to `size` by
    repeating its own indices (one compiled shape), with the count of real entries."""
    import numpy as np

    size = n if size is None else min(size, n)
    for lo in range(0, n, size):
        real = min(size, n - lo)
        yield np.resize(np.arange(lo, lo + real), size), real


def headroom(oracle: OracleOutcome, own_success, *, name: str) -> dict:
    """The oracle planner's success against the planner's own on the same episodes: rates with
    Wilson intervals, the paired difference (Newcombe's interval) and McNemar's exact p.
    own_success (E,) bool: the planner's episodes (env.run_batch, same scenarios and keys)."""
    import numpy as np

    from shine_sim.evaluation import stats

    a = np.asarray(oracle.reached, bool)
    b = np.asarray(own_success, bool)
    pair = stats.paired_comparison(a, b)
    rate = lambda x: {"rate": float(np.mean(x)), "k": int(np.sum(x)), "n": int(x.size),
                      "ci95": list(stats.wilson_interval(int(np.sum(x)), int(x.size)))}
    replans = int(np.sum(oracle.replans))
    return {"oracle": rate(a), name: rate(b), "difference": pair["difference"],
            "ci95": pair["ci"], "only_oracle": pair["only_a"], f"only_{name}": pair["only_b"],
            "mcnemar_p": pair["mcnemar_p"],
            "oracle_collisions": rate(np.asarray(oracle.collided, bool)),
            "oracle_replans": replans,
            "oracle_switched": (int(np.sum(oracle.switched)) / replans) if replans else None}
