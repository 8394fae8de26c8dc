"""The MPC's two stage recursions alone, in each stage algebra: the Riccati pass and the line
search's six rollouts on random Gauss-Newton stage models of the solver's shape, their largest
difference from the scalar algebra and their time per call (issue 40, Change 3:
mpc.stage_kernels).

    python -m benchmarks.stage_kernels --out DIR [--batches 4096 16384] [--repeats 20]

Writes DIR/stage_kernels.json (kind "stage_kernels"): per batch and algebra the median ms per
call of each recursion (compile excluded) and the largest difference from "scalar" relative to
the largest entry. Runs anywhere; on the CPU "kernel" runs in Pallas's interpreter (slow: use
small batches).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from benchmarks.common import write_report
from shine_jax import dynamics
from shine_jax.mpc import STAGE_ALGEBRAS, MPCConfig
from shine_jax.mpc.recursions import forward, riccati
from shine_jax.mpc.solver import _ALPHAS

KIND = "stage_kernels"


def random_stage_models(key, batch: int, dtype=jnp.float32, config: MPCConfig = MPCConfig()):
    """Random Gauss-Newton stage models shaped like the solver's (N = config.horizon_steps):
    Jacobians near the identity, PSD stage Hessians, and controls of which about a quarter sit
    on a bound (some of those with the gradient pointing outward: frozen), the rest inside.
    Returns riccati's arguments (a, b, u, q, hq, lm, r_diag, hi), each batched but r_diag, hi."""
    n = config.horizon_steps
    ks = jax.random.split(key, 7)
    hi = jnp.array([config.a_max, config.w_max], dtype)
    a = jnp.eye(4, dtype=dtype) + 0.2 * jax.random.normal(ks[0], (batch, n, 4, 4), dtype)
    b = 0.2 * jax.random.normal(ks[1], (batch, n, 4, 2), dtype)
    u = jax.random.uniform(ks[2], (batch, n, 2), dtype, -1.0, 1.0) * hi
    on_bound = jax.random.bernoulli(ks[3], 0.25, u.shape)
    u = jnp.where(on_bound, jnp.sign(u) * hi, u)
    q = jax.random.normal(ks[4], (batch, n, 4), dtype)
    h = jax.random.normal(ks[5], (batch, n, 4, 4), dtype)
    hq = 0.1 * jnp.einsum("bnij,bnkj->bnik", h, h)
    lm = jax.random.uniform(ks[6], (batch,), dtype, 1e-3, 10.0)
    return a, b, u, q, hq, lm, jnp.array([0.2, 0.5], dtype), hi


def _programs(algebra: str, r_diag, hi, dt: float):
    alphas = jnp.asarray(_ALPHAS, jnp.float32)
    ric = jax.jit(jax.vmap(lambda a, b, u, q, hq, lm: riccati(
        a, b, u, q, hq, lm, r_diag, hi, algebra=algebra, unroll=5)))
    fwd = jax.jit(jax.vmap(lambda s, u, k, g: jax.vmap(lambda al: forward(
        al, s, u, k, g, hi, dt, algebra=algebra, unroll=5))(alphas)))
    return ric, fwd


def _median_ms(fn, args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times)


def _rel(x, ref) -> float:
    return float(jnp.max(jnp.abs(x - ref)) / jnp.maximum(jnp.max(jnp.abs(ref)), 1e-30))


def _kernel_settings(variant: str) -> dict:
    """A kernel variant "LANES" or "LANES:noprefetch" as stage_kernels' settings."""
    lanes, _, flag = variant.partition(":")
    if not lanes.isdigit() or int(lanes) % 32 or flag not in ("", "noprefetch"):
        raise ValueError(f"kernel variant {variant!r}: LANES (a multiple of 32) or "
                         "LANES:noprefetch")
    return {"LANES": int(lanes), "PREFETCH": flag != "noprefetch"}


def measure(batch: int, repeats: int, algebras=STAGE_ALGEBRAS, seed: int = 0,
            kernel_variants=("128",)) -> list[dict]:
    """One row per algebra (and kernel variant) at this batch (see the module docstring)."""
    from shine_jax.mpc import stage_kernels

    config = MPCConfig()
    a, b, u, q, hq, lm, r_diag, hi = random_stage_models(jax.random.PRNGKey(seed), batch)
    states = jax.vmap(lambda x0, uu: dynamics.rollout(x0, uu, config.dt))(
        jnp.zeros((batch, 4)).at[:, 3].set(1.0), u)
    ref = None
    rows = []
    runs = [("scalar", None)] + [(x, None) for x in algebras if x not in ("scalar", "kernel")]
    if "kernel" in algebras:
        runs += [("kernel", v) for v in kernel_variants]
    defaults = {"LANES": stage_kernels.LANES, "PREFETCH": stage_kernels.PREFETCH}
    for alg, variant in runs:
        settings = _kernel_settings(variant) if variant else defaults
        for key, value in settings.items():
            setattr(stage_kernels, key, value)
        try:
            ric, fwd = _programs(alg, r_diag, hi, config.dt)
            k, g = ric(a, b, u, q, hq, lm)
            xs, us = fwd(states, u, k, g)
            if ref is None:
                ref = (k, g, xs, us)
            row = {"batch": batch, "algebra": alg, "variant": variant,
                   "riccati_ms": _median_ms(ric, (a, b, u, q, hq, lm), repeats),
                   "forward_ms": _median_ms(fwd, (states, u, ref[0], ref[1]), repeats),
                   "max_rel_diff_gains": max(_rel(k, ref[0]), _rel(g, ref[1])),
                   "max_rel_diff_rollouts": max(_rel(xs, ref[2]), _rel(us, ref[3]))}
            if alg == "kernel":  # the Riccati kernel alone, and its input layout alone
                wide = [jnp.broadcast_to(x, (batch, 2)) for x in (r_diag, hi)]
                layout = jax.jit(stage_kernels.riccati_layout)
                laid = layout(a, b, u, q, hq, lm, *wide)
                row["riccati_layout_ms"] = _median_ms(layout, (a, b, u, q, hq, lm, *wide),
                                                      repeats)
                row["riccati_kernel_ms"] = _median_ms(jax.jit(stage_kernels.riccati_call),
                                                      laid, repeats)
        finally:
            for key, value in defaults.items():
                setattr(stage_kernels, key, value)
        rows.append(row)
        extra = (f", of which layout {row['riccati_layout_ms']:.3f} / kernel "
                 f"{row['riccati_kernel_ms']:.3f} ms" if "riccati_kernel_ms" in row else "")
        print(f"batch {batch:>6} {alg:>7} {variant or '':>14}: riccati {row['riccati_ms']:.3f} "
              f"ms{extra}, forward x6 {row['forward_ms']:.3f} ms, rel. diff gains "
              f"{row['max_rel_diff_gains']:.1e}, rollouts {row['max_rel_diff_rollouts']:.1e}",
              flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.stage_kernels",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--batches", type=int, nargs="+", default=[4096, 16384])
    p.add_argument("--repeats", type=int, default=20, help="timed calls per row")
    p.add_argument("--algebras", default=",".join(STAGE_ALGEBRAS),
                   help="comma-separated stage algebras (scalar is always the reference)")
    p.add_argument("--kernel-variants", default="128",
                   help="comma-separated kernel settings, each LANES (problems per program, a "
                        "multiple of 32) or LANES:noprefetch, e.g. 128,128:noprefetch,32")
    args = p.parse_args(argv)
    algebras = [x for x in args.algebras.split(",") if x]
    variants = [x for x in args.kernel_variants.split(",") if x]
    bad = [x for x in algebras if x not in STAGE_ALGEBRAS]
    try:
        [_kernel_settings(v) for v in variants]
    except ValueError as e:
        print(f"benchmarks.stage_kernels: {e}", file=sys.stderr)
        return 2
    if bad or min(args.batches) < 1 or args.repeats < 1 or not variants:
        print(f"benchmarks.stage_kernels: unknown algebra {bad} (one of {STAGE_ALGEBRAS}), "
              "batches / repeats below 1, or no kernel variant", file=sys.stderr)
        return 2
    rows = []
    for batch in args.batches:  # the file rewritten after each batch: a time limit keeps rows
        rows += measure(batch, args.repeats, algebras, kernel_variants=variants)
        write_report(Path(args.out), "stage_kernels.json", {
            "kind": KIND, "device": str(jax.devices()[0].device_kind),
            "backend": jax.default_backend(), "jax": jax.__version__, "repeats": args.repeats,
            "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
