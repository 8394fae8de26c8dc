"""The guidance's class deduplication, packed integer keys against the pairwise test (issue 40).

    python -m benchmarks.dedup --out DIR [--repeats N] [--single-thread] [--batch B]
                               [--guidance-batches B,B,...] [--guidance-only]

`shine_jax.homology.same_class_matrix` and `first_of_class` (what ships: each H vector packed
into ceil(M / 6) int32 keys, K x K key comparisons; the guidance's class deduplication and its
connector replacement) against `same_class_matrix_pairwise` / `first_of_class_pairwise` (the
definitions and the versions before: K x K x M rounded comparisons), in the shipped SHINE step
on the example scene (export.example_inputs, 12 pedestrians, shipped weights). The pairwise
versions are patched into the guidance modules for the second compiled step, so the two
programs differ in those functions only. Checks that every output of the step is the same,
times the two in alternating blocks (shine_jax.latency's method, paired p50 ratio) and records
XLA's cost analysis (FLOPs, bytes) per step at batch 1 and per item at --batch. Writes
DIR/latency.json in `shine latency --against`'s schema ("in_process": keys, "against":
pairwise) plus "identical" and "cost".
--guidance-batches: also the guidance plan alone, vmapped over that many random crowds
(benchmarks.profile's scenes, M = 12), both versions interleaved: "guidance" in the JSON, ms per
batch and plans per second (a GPU's figure for issue 40's guidance row); --guidance-only skips
the step (its four compiles are most of a GPU call's time).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.dedup", description=__doc__.split(
        "\n")[0])
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--repeats", type=int, default=400, help="timed steps per version")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps per version")
    p.add_argument("--batch", type=int, default=256, help="batch of the per-item cost analysis")
    p.add_argument("--guidance-batches", default="",
                   help="comma-separated batches of the guidance-alone timing (default: none)")
    p.add_argument("--guidance-only", action="store_true",
                   help="time the guidance plan alone (needs --guidance-batches)")
    p.add_argument("--single-thread", action="store_true",
                   help="one XLA CPU thread (set before jax starts)")
    args = p.parse_args(argv)
    if args.repeats < 100 or args.warmup < 0 or args.batch < 1:
        p.error("need --repeats >= 100 (the paired ratio's blocks), --warmup >= 0, --batch >= 1")
    try:
        args.guidance_batches = [int(b) for b in args.guidance_batches.split(",") if b]
    except ValueError:
        p.error(f"--guidance-batches: comma-separated integers, got {args.guidance_batches!r}")
    if any(b < 1 for b in args.guidance_batches):
        p.error("--guidance-batches must be >= 1")
    if args.guidance_only and not args.guidance_batches:
        p.error("--guidance-only needs --guidance-batches")
    return args


def _guidance_rows(batches: list[int], repeats: int, warmup: int) -> list[dict]:
    """The guidance plan alone at each batch, keys against pairwise, interleaved."""
    import jax
    import numpy as np

    from benchmarks.profile import guidance_scenes
    from shine_jax import guidance, latency
    from shine_jax.guidance.config import GuidanceConfig

    cfg = GuidanceConfig()
    plan = lambda key, s, v, g, c, o, r: guidance.plan(  # noqa: E731
        key, start=s, start_velocity=v, goals=g, goal_costs=c, obstacles=o, obstacle_radii=r,
        config=cfg)
    rows = []
    for b in batches:
        args = jax.device_put(guidance_scenes(np.random.default_rng(b), b, 12, cfg.horizon_steps,
                                              cfg.dt))
        keys = jax.random.split(jax.random.PRNGKey(0), b)
        shipped, pairwise, outputs = _both(jax.vmap(plan), keys, *args)
        same = all(outputs)
        t = latency._time_interleaved([(shipped, (keys, *args)), (pairwise, (keys, *args))],
                                      repeats, warmup)
        row = {"batch": b, "identical": same,
               "keys_ms": float(np.median(t[0]) * 1e3), "pairwise_ms": float(np.median(t[1]) * 1e3),
               "pairwise_over_keys": latency.paired_p50_ratio(t[1], t[0])}
        row["keys_plans_per_s"] = b / row["keys_ms"] * 1e3
        row["pairwise_plans_per_s"] = b / row["pairwise_ms"] * 1e3
        print(f"guidance x{b}: keys {row['keys_ms']:.3f} ms ({row['keys_plans_per_s']:,.0f} "
              f"plans/s), pairwise {row['pairwise_ms']:.3f} ms; identical: {same}")
        rows.append(row)
    return rows


def _both(fn, *args):
    """fn compiled twice on args: as shipped and with the pairwise versions patched in (each a
    fresh trace); plus whether every output of the two is the same."""
    import jax
    import numpy as np

    shipped = jax.jit(lambda *a: fn(*a)).lower(*args).compile()
    undo = _patch_pairwise()
    try:
        pairwise = jax.jit(lambda *a: fn(*a)).lower(*args).compile()
    finally:
        undo()
    same = [bool(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True))
            for x, y in zip(jax.tree.leaves(shipped(*args)), jax.tree.leaves(pairwise(*args)),
                            strict=True)]
    return shipped, pairwise, same


def _patch_pairwise():
    """Put the pairwise versions into the guidance modules; returns a function that undoes it."""
    from shine_jax import homology
    from shine_jax.guidance import classes, roadmap, smoothing

    saved = classes.first_of_class, smoothing.first_of_class, roadmap.same_class_matrix
    classes.first_of_class = smoothing.first_of_class = homology.first_of_class_pairwise
    roadmap.same_class_matrix = homology.same_class_matrix_pairwise

    def undo():
        classes.first_of_class, smoothing.first_of_class, roadmap.same_class_matrix = saved
    return undo


def _cost(compiled) -> dict:
    """XLA's FLOP and byte estimates of a compiled program."""
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return {"flops": float(ca.get("flops", 0.0)), "bytes": float(ca.get("bytes accessed", 0.0))}


def main(argv=None) -> int:
    args = parse_args(argv)
    from shine_jax import latency

    threaded = latency.limit_to_one_thread() if args.single_thread else False
    import jax
    import jax.numpy as jnp

    from benchmarks.common import write_report
    from shine_jax import export

    if args.guidance_only:
        dev = jax.devices()[0]
        rows = _guidance_rows(args.guidance_batches, args.repeats, args.warmup)
        write_report(args.out, "guidance.json", {
            "device": dev.platform, "device_kind": dev.device_kind, "jax_version": jax.__version__,
            "timing": f"interleaved blocks of {latency.BLOCK} calls", "guidance": rows,
            "identical": all(r["identical"] for r in rows)})
        return 0 if all(r["identical"] for r in rows) else 1
    planner = export.build_planner("shine", params=None)
    state, obs = export.example_inputs(seed=0, planner=planner)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch,) + x.shape), (state, obs))
    shipped, pairwise, same = _both(planner.step, state, obs)
    wide = _both(jax.vmap(planner.step), *batched)
    cost = {name: {"batch_1": _cost(one), f"batch_{args.batch}": _cost(many)}
            for name, one, many in (("keys", shipped, wide[0]), ("pairwise", pairwise, wide[1]))}
    times = latency._time_interleaved([(shipped, (state, obs)), (pairwise, (state, obs))],
                                      args.repeats, args.warmup)
    dev = jax.devices()[0]
    result = {"planner": "shine", "device": dev.platform, "device_kind": dev.device_kind,
              "single_thread": bool(threaded), "repeats": args.repeats, "warmup": args.warmup,
              "pedestrians": 12, "weights": "shipped all", "jax_version": jax.__version__,
              "timing": f"interleaved blocks of {latency.BLOCK} steps",
              "in_process": latency._stats(times[0]),
              "against": {"label": "the pairwise class test (before)",
                          **latency._stats(times[1])},
              "against_over_in_process": latency.paired_p50_ratio(times[1], times[0]),
              "identical": all(same), "outputs": len(same), "cost": cost}
    if args.guidance_batches:
        result["guidance"] = _guidance_rows(args.guidance_batches, args.repeats, args.warmup)
        result["identical"] = result["identical"] and all(r["identical"]
                                                          for r in result["guidance"])
    for name, key in (("keys (shipped)", "in_process"), ("pairwise (before)", "against")):
        c = cost["keys" if key == "in_process" else "pairwise"]
        print(f"{name:18s} p50 {result[key]['p50_ms']:.3f} ms  "
              f"{c['batch_1']['flops'] / 1e6:.2f} MFLOP, {c['batch_1']['bytes'] / 1e6:.2f} MB "
              f"per step")
    r = result["against_over_in_process"]
    print(f"pairwise p50 / keys p50 = {r['ratio']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]; "
          f"identical outputs: {result['identical']} ({len(same)} leaves)")
    write_report(args.out, "latency.json", result)
    return 0 if result["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
