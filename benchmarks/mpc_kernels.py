"""Where the MPC's kernels are: the static kernel count (trip-weighted, benchmarks.hlo_stats) of
the whole fixed-schedule solve and of cumulative pieces of one Gauss-Newton step
(benchmarks.mpc_pieces: rollout, the dynamics Jacobians, the stage model, the Riccati
recursion, the line search's six rollouts, their merits), at batch 256. Timed on a device:
`python -m benchmarks.profile --parts mpc_step`.

    python -m benchmarks.mpc_kernels [STAGE_UNROLL] [STAGE_ALGEBRA]

STAGE_ALGEBRA: MPCConfig.stage_algebra (matrix, the default, or scalar).

Compiles on the default backend and analyses its optimized HLO (no timing; the CPU's fusion
differs from a GPU's, so the counts are the structure's, docs/performance.md reads them).
"""
import dataclasses
import sys

import jax
import jax.numpy as jnp

from benchmarks.hlo_stats import hlo_stats
from benchmarks.mpc_pieces import gn_step_prefixes
from benchmarks.mpc_problems import random_problem
from shine_cli.config import offline_base
from shine_jax import mpc
from shine_jax.mpc import solver as S
from shine_jax.mpc.building import fit_obstacles


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    unroll = int(argv[0]) if argv else 1
    algebra = argv[1] if len(argv) > 1 else "matrix"
    cfg = dataclasses.replace(offline_base().planner.mpc, schedule="fixed", stage_unroll=unroll,
                              stage_algebra=algebra)
    B = 256
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    probs = jax.jit(jax.vmap(lambda k: fit_obstacles(random_problem(k, cfg), cfg)))(keys)

    def count(name, f, *args):
        c = jax.jit(jax.vmap(f)).lower(*args).compile()
        st = hlo_stats(c.as_text())
        print(f"{name:28s} kernels_dyn {st['kernels_dynamic']:8.0f} static "
              f"{st['kernels_static']:5d} flops/item {st['flops_est'] / B:10.3g} bytes/item "
              f"{st['bytes_est'] / B:10.3g}", flush=True)
        return st

    count("solve (whole, fixed)", lambda p: mpc.solve(p, cfg).command, probs)
    u = jnp.zeros((B, cfg.horizon_steps, 2))
    for name, fn in gn_step_prefixes(cfg):
        count(f"cumulative: {name}", fn, probs, u)
    print("Gauss-Newton steps per solve:", cfg.outer_iterations * cfg.inner_iterations,
          "line-search step sizes:", len(S._ALPHAS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
