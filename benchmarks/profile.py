"""Profile of the batched planner at the GPU's limits (issue 40): one run, one table.

    python -m benchmarks.profile --out DIR [--batches 256,4096,16384] [--repeats 3]
        [--parts guidance,mpc,mpc_step,step] [--planners shine,lmpcc]
        [--mpc-variants adaptive,fixed]
        [--phases | --no-phases] [--phase-batches B,...] [--no-time] [--no-ceilings]
        [--set KEY=VALUE ...] [--config FILE] [--print-config]

For each part and batch size B, a jit(vmap(...)) of
- guidance: ``guidance.plan`` (M = 12 pedestrians at constant velocity, the tree's
  planner.guidance: 64 samples; random crowds as in benchmarks.guidance, one goal);
- mpc:VARIANT: ``mpc.solve`` of random problems (benchmarks.mpc_problems.random_problem; the
  offline tree's planner.mpc, schedule "adaptive" = while_loops, "fixed" = the whole budget);
- mpc_step: one Gauss-Newton step of the fixed-schedule solver (benchmarks.mpc_pieces: the
  tree's planner.mpc, e.g. --set run.stage_unroll=5 --set run.stage_algebra=scalar) from the
  warm start of random problems; its phases are the step's pieces (rollout, jac, stage,
  riccati, forward, merit; one step is about 1/48 of a solve);
- step:PLANNER: one closed-loop control period ``shine_sim.env.advance`` (planner step behind
  the tracker, MJX plant, crowd) of the shipped tree (`shine bench`'s: corridor, seed 0), from
  the state after one period (warm starts in place);
it reports the compile seconds (lower + compile), the median of --repeats timed calls
(block_until_ready, inputs resident on the device, after one warm call), the rate (plans,
solves or steps per second), XLA's cost_analysis (FLOPs, bytes accessed: while bodies counted
ONCE, see benchmarks.hlo_stats), the op counts of the optimized HLO, the while loops with their
trip counts and a trip-count-weighted estimate of FLOPs, kernel launches and kernel-boundary
bytes (benchmarks.hlo_stats), and the two floors on the device: FLOPs / peak FP32 rate and
bytes / peak bandwidth, from the datasheet table PEAKS by ``device_kind`` (CPU: unknown) and
from ceilings measured in the same run (a device copy and an FMA chain; --no-ceilings skips).

Phases (--phases, on by default, at --phase-batches, default all): cumulative prefixes, each
jitted separately, so phase i's time is prefix i minus prefix i-1:
- guidance: sample (scene + phase 1), visibility (phases 2-3b: visibility rounds, node rules,
  bridges), classes (3c-d: fan H-signatures, connector admission), search (4: beam search,
  candidates, picking classes), smooth (5 and the result);
- mpc: warm_start (fit_obstacles, multi-start initial guess), solve (the AL-iLQR and the
  solution), besides problem (the random problems' generation, timed alone);
- step: planner (planner.step alone on the same observations), advance (the whole period:
  plant, crowd and events on top).
--no-time: only lower + compile + the static numbers (what the CPU can afford at big batches).
Writes DIR/profile.json after every row (partial results survive a timeout) and DIR/profile.md
(the table); prints the table last.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import platform
import sys
import time
from datetime import date
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, write_report

PARTS = ("guidance", "mpc", "mpc_step", "step")

#: Datasheet peaks: FP32 (non-tensor) FLOP/s and memory bytes/s, by jax device_kind prefix.
#: The planner's arithmetic is float32 elementwise, so the FP32 CUDA-core rate is the relevant
#: one (tensor cores only matter for dots, which the HLO hardly has). Leads, not measurements:
#: the run measures its own ceilings too (METHOD.md).
#: L2 of H100 and H200 (both 50 MB): a kernel whose operands and output fit can be served
#: from L2 when its producer ran just before (benchmarks.hlo_stats.cache_resident_fraction).
L2_BYTES = 50e6

PEAKS = {
    "NVIDIA H100 80GB HBM3": {"flops": 66.9e12, "bytes_per_s": 3.35e12, "card": "H100 SXM5"},
    "NVIDIA H100 PCIe": {"flops": 51.2e12, "bytes_per_s": 2.0e12, "card": "H100 PCIe"},
    "NVIDIA H100 NVL": {"flops": 60.0e12, "bytes_per_s": 3.9e12, "card": "H100 NVL"},
    "NVIDIA H200": {"flops": 66.9e12, "bytes_per_s": 4.8e12, "card": "H200 SXM"},
}


def peaks_for(kind: str) -> dict | None:
    """The PEAKS row of a device_kind (exact, then by prefix; H100 of unknown form: SXM)."""
    if kind in PEAKS:
        return PEAKS[kind]
    for name, row in PEAKS.items():
        if kind.startswith(name):
            return row
    if "H100" in kind:
        return PEAKS["NVIDIA H100 80GB HBM3"]
    if "H200" in kind:
        return PEAKS["NVIDIA H200"]
    return None


def _csv_ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.profile",
                                description="Profile of guidance, MPC and closed-loop step.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--batches", type=_csv_ints, default=[256, 4096, 16384])
    p.add_argument("--repeats", type=int, default=3, help="timed calls per row (median)")
    p.add_argument("--parts", default="guidance,mpc,step",
                   help="comma-separated from " + ",".join(PARTS))
    p.add_argument("--planners", default="shine,lmpcc", help="planners of the step part")
    p.add_argument("--mpc-variants", default="adaptive,fixed",
                   help="MPCConfig.schedule values of the mpc part")
    p.add_argument("--phases", action=argparse.BooleanOptionalAction, default=True,
                   help="per-phase prefixes (default on)")
    p.add_argument("--phase-batches", type=_csv_ints, default=None,
                   help="batch sizes with phases (default: all of --batches)")
    p.add_argument("--no-time", action="store_true", help="compile and analyse only")
    p.add_argument("--no-ceilings", action="store_true", help="skip the measured ceilings")
    p.add_argument("--pedestrians", type=int, default=12, help="guidance crowd size M")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--against", action="append", default=[], metavar="KEY=VALUE",
                   help="also profile every guidance, MPC and step row with this setting "
                   "changed (the old path a flag keeps, e.g. planner.straight_wires=false), "
                   "each right after its row in the same run: one table, part names marked "
                   "'(KEY=VALUE)'; repeatable: one variant with all of them")
    add_config_arguments(p)
    args = p.parse_args(argv)
    args.parts = [x for x in args.parts.split(",") if x]
    bad = [x for x in args.parts if x not in PARTS]
    if bad or not args.parts:
        p.error(f"unknown part(s) {bad}; use {','.join(PARTS)}")
    args.planners = [x for x in args.planners.split(",") if x]
    args.mpc_variants = [x for x in args.mpc_variants.split(",") if x]
    if not args.batches or min(args.batches) < 1 or args.repeats < 1:
        p.error("--batches and --repeats must be positive")
    if args.phase_batches is None:
        args.phase_batches = list(args.batches)
    return args


# --- inputs ---------------------------------------------------------------------------------

def guidance_scenes(rng, b: int, m: int, n: int, dt: float):
    """b random crowds (benchmarks.guidance.scene's distribution, vectorised): start (0, 0)
    moving at (1, 0) m/s, goal (6, 0); M pedestrians at constant velocity. Numpy arrays with a
    leading axis b: start, v0, goals (b, 1, 2), goal_costs (b, 1), obstacles (b, M, N+1, 2),
    radii (b, M)."""
    import numpy as np

    t = np.arange(n + 1) * dt
    p0 = rng.uniform([-1.0, -4.0], [9.0, 4.0], (b, m, 2))
    r = np.linalg.norm(p0, axis=-1, keepdims=True)
    p0 = np.where(r < 1.5, p0 + 1.5 * p0 / np.maximum(r, 1e-3), p0)
    heading = rng.uniform(-np.pi, np.pi, (b, m))
    speed = np.clip(rng.normal(1.3, 0.3, (b, m)), 0.3, 2.0)
    vel = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    obstacles = p0[:, :, None] + vel[:, :, None] * t[None, None, :, None]
    return (np.zeros((b, 2), np.float32), np.tile(np.float32([1.0, 0.0]), (b, 1)),
            np.tile(np.float32([[6.0, 0.0]]), (b, 1, 1)), np.zeros((b, 1), np.float32),
            obstacles.astype(np.float32), np.full((b, m), 0.3, np.float32))


def _leaves(x) -> list:
    """The arrays of a phase's result (dataclasses, tuples, arrays; static ints dropped)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return [y for f in dataclasses.fields(x) for y in _leaves(getattr(x, f.name))]
    if isinstance(x, (tuple, list)):
        return [y for z in x for y in _leaves(z)]
    return [x] if hasattr(x, "shape") else []


def guidance_prefixes(cfg) -> list[tuple[str, object]]:
    """[(phase, f(key, start, v0, goals, goal_costs, obstacles, radii))]: cumulative prefixes
    of guidance.plan (pipeline.plan's phase order), the last the whole plan."""
    from shine_jax import guidance
    from shine_jax.guidance import classes as gc
    from shine_jax.guidance import roadmap as rmap
    from shine_jax.guidance.sampling import draw_samples
    from shine_jax.guidance.scene import prepare_scene

    def upto(stage: int):
        def f(key, start, v0, goals, goal_costs, obstacles, radii):
            sc = prepare_scene(start, v0, goals, goal_costs, obstacles, radii, None, cfg)
            s = draw_samples(key, sc, cfg)
            if stage == 0:
                return _leaves(s)
            vis = rmap.visibility_rounds(sc, s, cfg)
            con = rmap.node_rules(sc, s, vis, cfg)
            br = rmap.draw_bridges(sc, s, vis, con, cfg)
            if stage == 1:
                return _leaves((vis, con, br))
            h_sub, h_poly, h_bridge = rmap.roadmap_classes(sc, s, con, br, cfg)
            rm = rmap.admit_connectors(sc, s, con, h_sub, h_poly, cfg)
            if stage == 2:
                return _leaves((vis, br, h_bridge, rm))
            done = rmap.beam_search(rm, cfg)
            cands = gc.waypoint_candidates(sc, vis, rm, br, h_bridge, *done, cfg)
            return _leaves(gc.pick_classes(sc, cands, cfg))
        return f

    def full(key, start, v0, goals, goal_costs, obstacles, radii):
        return guidance.plan(key, start=start, start_velocity=v0, goals=goals,
                             goal_costs=goal_costs, obstacles=obstacles, obstacle_radii=radii,
                             config=cfg)

    return [("sample", upto(0)), ("visibility", upto(1)), ("classes", upto(2)),
            ("search", upto(3)), ("smooth", full)]


def mpc_prefixes(config) -> list[tuple[str, object]]:
    """[(phase, f(problem))]: the warm start (as solve builds it) and the whole solve."""
    import jax

    from shine_jax import mpc
    from shine_jax.mpc.building import fit_obstacles

    def warm(problem):
        problem = fit_obstacles(problem, config)
        fixed = jax.lax.stop_gradient(problem)
        u = mpc.warm_start_from_path(fixed.state, fixed.reference, config)
        return mpc.clip_controls(mpc.initial_guess(fixed, config, u), config)

    return [("warm_start", warm), ("solve", lambda p: mpc.solve(p, config))]


# --- measuring ------------------------------------------------------------------------------

def _cost(compiled) -> dict:
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    ca = ca or {}
    return {"flops": float(ca.get("flops", 0.0)),
            "transcendentals": float(ca.get("transcendentals", 0.0)),
            "bytes_accessed": float(ca.get("bytes accessed", 0.0))}


def _memory(compiled) -> dict:
    """compiled.memory_analysis(): argument, output and temporary bytes (None if absent)."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001  (not every backend implements it)
        return {}
    return {k: int(getattr(m, k + "_size_in_bytes", 0) or 0)
            for k in ("argument", "output", "temp", "generated_code")} if m else {}


def analyse(fn, args, *, repeats: int, time_it: bool, time_args=None) -> dict:
    """Lower, compile, analyse and (time_it) time jit(fn)(*args); time_args(compiled), if
    given, returns the arguments to time with instead (the same shapes)."""
    import jax
    import numpy as np

    from benchmarks.hlo_stats import hlo_stats

    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    row = {"lower_s": round(t1 - t0, 3), "compile_s": round(t2 - t1, 3),
           "cost": _cost(compiled), "hlo": hlo_stats(compiled.as_text()),
           "memory": _memory(compiled),
           "stablehlo_ops": sum(1 for line in lowered.as_text().splitlines()
                                if " = " in line and "stablehlo." in line)}
    if time_it:
        if time_args is not None:
            args = time_args(compiled)
        jax.block_until_ready(compiled(*args))  # warm: first execution, buffers allocated
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
        row["seconds"] = float(np.median(times))
        row["seconds_all"] = [round(x, 6) for x in times]
    return row


def mpc_rows(args, variants, key0, record) -> None:
    """The mpc part: mpc.solve of random problems per --mpc-variants schedule, variant and
    batch (phases: warm_start, solve; the problems' generation timed alone)."""
    import jax
    import jax.numpy as jnp

    from benchmarks.mpc_problems import random_problem

    for variant, (label, tree, _) in itertools.product(args.mpc_variants, variants):
        config = dataclasses.replace(tree.planner.mpc, schedule=variant)
        gen = jax.vmap(lambda k, c=config: random_problem(k, c))
        variant = variant + label
        for b in args.batches:
            keys = jax.random.split(jax.random.fold_in(key0, b), b)
            phases = args.phases and b in args.phase_batches
            if phases:
                record(f"mpc:{variant}", "problem", b, gen, (keys,))
            problems = jax.block_until_ready(jax.jit(gen)(keys))
            todo = mpc_prefixes(config) if phases else mpc_prefixes(config)[-1:]
            for name, f in todo:
                extra = None
                if name == "solve" and not args.no_time:
                    sol = jax.jit(jax.vmap(f))(problems)
                    extra = {"feasible_rate": float(jnp.mean(sol.feasible)),
                             "iterations_mean": float(jnp.mean(sol.iterations)),
                             "iterations_max": int(jnp.max(sol.iterations))}
                record(f"mpc:{variant}", name, b, jax.vmap(f), (problems,), extra)


def mpc_step_rows(args, variants, key0, record) -> None:
    """The mpc_step part: one Gauss-Newton step's cumulative pieces (benchmarks.mpc_pieces) of
    each variant's planner.mpc at each batch, from the warm start of random problems."""
    import jax

    from benchmarks.mpc_pieces import gn_step_prefixes
    from benchmarks.mpc_problems import random_problem
    from shine_jax import mpc
    from shine_jax.mpc.building import fit_obstacles

    for label, tree, _ in variants:
        config = dataclasses.replace(tree.planner.mpc, schedule="fixed")

        def gen(k, c=config):
            p = fit_obstacles(random_problem(k, c), c)
            return p, mpc.clip_controls(mpc.warm_start_from_path(p.state, p.reference, c), c)

        for b in args.batches:
            keys = jax.random.split(jax.random.fold_in(key0, b), b)
            problems, controls = jax.block_until_ready(jax.jit(jax.vmap(gen))(keys))
            prefixes = gn_step_prefixes(config)
            todo = prefixes if args.phases and b in args.phase_batches else prefixes[-1:]
            for name, f in todo:
                record("mpc_step" + label, name if len(todo) > 1 else "gn_step", b,
                       jax.vmap(f), (problems, controls))


def ceilings(small: bool) -> dict:
    """Measured ceilings on the default device: copy bandwidth (x + 1 over a large array:
    bytes read + written) and an FP32 FMA chain (64 dependent FMAs per element, 128 FLOPs)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    n = (1 << 22) if small else (1 << 28)  # 16 MiB / 1 GiB of float32
    x = jax.device_put(jnp.asarray(np.random.default_rng(0).random(n, np.float32)))

    def med(f, *a, reps=5):
        jax.block_until_ready(f(*a))
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*a))
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts))

    copy = jax.jit(lambda v: v + 1.0)
    bw = 2 * 4 * n / med(copy, x)

    def chain(v):
        def body(_, y):
            return y * 0.999 + 0.001
        return jax.lax.fori_loop(0, 64, body, v, unroll=True)

    flops = 128 * n / med(jax.jit(chain), x)
    return {"copy_bytes_per_s": bw, "fma_flops": flops, "elements": n}


# --- the table ------------------------------------------------------------------------------

def _fmt(x, unit=""):
    if x is None:
        return "-"
    for scale, suffix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}{unit}"
    return f"{x:.3g}{unit}"


COLUMNS = ("part", "phase", "batch", "compile_s", "ms", "rate/s", "xla_flops/item",
           "xla_bytes/item", "est_flops/item", "est_bytes/item", "kernels_dyn", "while(trips)",
           "L2_fit", "temp/item", "floor_ms(flops|bytes)", "gap")


def table_rows(report: dict) -> list[list[str]]:
    rows = []
    for r in report["rows"]:
        b, h, c = r["batch"], r["hlo"], r["cost"]
        trips = h.get("while_trip_counts", [])
        known = [t for t in trips if t]
        whiles = (f"{h.get('while_loops', 0)}" + (f"({min(known)}-{max(known)}" if known else "(")
                  + (f",{h['while_unknown_trips']}?)" if h.get("while_unknown_trips") else ")"))
        floor = r.get("floor_ms")
        gap = (r["seconds"] * 1e3 / max(floor["flops"], floor["bytes"])
               if floor and "seconds" in r and max(floor["flops"], floor["bytes"]) > 0 else None)
        rows.append([
            r["part"], r["phase"], str(b), f"{r['lower_s'] + r['compile_s']:.1f}",
            f"{1e3 * r['seconds']:.2f}" if "seconds" in r else "-",
            _fmt(b / r["seconds"]) if "seconds" in r else "-",
            _fmt(c["flops"] / b), _fmt(c["bytes_accessed"] / b, "B"),
            _fmt(h.get("flops_est", 0) / b), _fmt(h.get("bytes_est", 0) / b, "B"),
            _fmt(h.get("kernels_dynamic")), whiles, f"{r['l2_resident_fraction']:.2f}",
            _fmt(r["memory"].get("temp", 0) / b, "B") if r.get("memory") else "-",
            f"{floor['flops']:.3g}|{floor['bytes']:.3g}" if floor else "unknown",
            f"{gap:.0f}x" if gap else "-"])
    return rows


def markdown(report: dict) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(report)]
    return "\n".join(lines) + "\n"


def plain(report: dict) -> str:
    rows = [list(COLUMNS)] + table_rows(report)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))
                     for r in rows)


# --- the run --------------------------------------------------------------------------------

def _against(args, base, values=None):
    """The tree of --against: base, the --config files, values, --set, then --against (one
    line on stderr and exit 2 when a key or value is bad)."""
    from shine_cli import config
    from shine_jax import overrides

    try:
        return config.resolve_against(args, base, values=values)
    except overrides.ConfigError as e:
        print(f"python -m benchmarks.profile: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def run(args) -> dict:
    """Profile as parse_args(argv) describes; returns (and writes) the report."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.common import resolve
    from shine_cli.config import offline_base, shipped_base

    dev = jax.devices()[0]
    peaks = peaks_for(dev.device_kind) if dev.platform == "gpu" else None
    offline = resolve(args, offline_base())
    variants = [("", offline, lambda values: resolve(args, shipped_base(), values=values))]
    if args.against:
        label = f" ({', '.join(args.against)})"
        variants.append((label, _against(args, offline_base()),
                         lambda values: _against(args, shipped_base(), values)))
    report = {"date": date.today().isoformat(), "jax": jax.__version__,
              "python": platform.python_version(), "device": str(dev),
              "device_kind": dev.device_kind, "platform": dev.platform,
              "batches": args.batches, "repeats": args.repeats, "parts": args.parts,
              "peaks": peaks, "ceilings": None, "config": config_dict(offline),
              "note": "cost.flops / cost.bytes_accessed are XLA's cost_analysis, which counts "
                      "each while-loop body once; hlo.*_est weight loops by known trip counts "
                      "(benchmarks.hlo_stats)", "rows": []}
    if not args.no_ceilings and not args.no_time:
        report["ceilings"] = ceilings(small=dev.platform != "gpu")
        print(f"ceilings: copy {report['ceilings']['copy_bytes_per_s'] / 1e9:.0f} GB/s, "
              f"fma {report['ceilings']['fma_flops'] / 1e12:.2f} TFLOP/s", flush=True)

    def record(part, phase, batch, fn, xs, extra=None, time_args=None):
        row = {"part": part, "phase": phase, "batch": batch,
               **analyse(fn, xs, repeats=args.repeats, time_it=not args.no_time,
                         time_args=time_args),
               **(extra or {})}
        from benchmarks.hlo_stats import cache_resident_fraction

        row["l2_resident_fraction"] = cache_resident_fraction(row["hlo"], L2_BYTES)
        flops = max(row["cost"]["flops"], row["hlo"].get("flops_est", 0.0))
        nbytes = max(row["cost"]["bytes_accessed"], row["hlo"].get("bytes_est", 0.0))
        if peaks:
            row["floor_ms"] = {"flops": 1e3 * flops / peaks["flops"],
                               "bytes": 1e3 * nbytes / peaks["bytes_per_s"]}
        if report["ceilings"]:
            row["floor_measured_ms"] = {
                "flops": 1e3 * flops / report["ceilings"]["fma_flops"],
                "bytes": 1e3 * nbytes / report["ceilings"]["copy_bytes_per_s"]}
        report["rows"].append(row)
        ms = f"{1e3 * row['seconds']:.2f} ms" if "seconds" in row else "untimed"
        print(f"{part}/{phase} x{batch}: {ms}, compile {row['compile_s']:.1f} s, "
              f"xla flops/item {row['cost']['flops'] / batch:.3g}, "
              f"bytes/item {row['cost']['bytes_accessed'] / batch:.3g}, "
              f"kernels {row['hlo'].get('kernels_dynamic', 0):.0f}", flush=True)
        write_report(args.out, "profile.json", report)
        return row

    rng = np.random.default_rng(args.seed)
    key0 = jax.random.PRNGKey(args.seed)

    if "guidance" in args.parts:
        cfg = offline.planner.guidance
        big = guidance_scenes(rng, max(args.batches), args.pedestrians, cfg.horizon_steps,
                              cfg.dt)
        for b in args.batches:
            xs = (jax.random.split(key0, b), *(jnp.asarray(a[:b]) for a in big))
            for label, tree, _ in variants:
                prefixes = guidance_prefixes(tree.planner.guidance)
                todo = prefixes if args.phases and b in args.phase_batches else prefixes[-1:]
                for name, f in todo:
                    record("guidance" + label, name if len(todo) > 1 else "plan", b,
                           jax.vmap(f), xs)

    if "mpc" in args.parts:
        mpc_rows(args, variants, key0, record)

    if "mpc_step" in args.parts:
        mpc_step_rows(args, variants, key0, record)

    if "step" in args.parts:
        from shine_sim import env
        from shine_sim.evaluation import bench
        from shine_sim.scenarios import episode_keys

        trees = [(label, make({"seed": args.seed})) for label, _, make in variants]
        tree = trees[0][1]
        config, pcfg = tree.env, tree.planner
        report["step_config"] = {"plant": config.plant, "perception": config.perception,
                                 "mpc_schedule": pcfg.mpc.schedule,
                                 "backup_schedule": pcfg.backup_schedule,
                                 "outer_iterations": pcfg.mpc.outer_iterations,
                                 "on_failure": pcfg.mpc.on_failure,
                                 "keep_previous_path": pcfg.keep_previous_path}
        for name, (label, vtree) in itertools.product(args.planners, trees):
            planner = bench.make_planner(name, vtree.planner, robot=vtree.social_force_robot,
                                         drl=vtree.drl)
            name, config = name + label, vtree.env
            seen = env.seen_by(planner, config)
            env.make_plant(config.plant, config.plant_config)

            def adv(s, plant_s, crowd, pstate, t, planner=planner, config=config):
                out = env.advance(planner, s, config, plant_s=plant_s, crowd=crowd,
                                  pstate=pstate, running=jnp.ones((), bool), t=t)
                return out[0], out[1], out[2], out[3]

            def pstep(pstate, plant_s, crowd, goal, seen=seen):
                return seen.step(pstate, env.observe(plant_s, crowd, goal))

            for b in args.batches:
                scen = env.make_scenarios(tree.scenario, tree.seed, b, tree.pedestrians,
                                          layout=tree.layout)
                keys = jax.random.split(jax.random.fold_in(episode_keys(tree.seed, 1)[0], 1),
                                        b)
                start = jax.jit(jax.vmap(
                    lambda s, k, planner=planner, config=config:
                    env.episode_start(planner, s, config, k)))
                plant0, crowd0, p0, _, _ = start(scen, keys)
                t0 = jnp.zeros((b,), jnp.int32)
                after_one = {}

                def second_period(compiled, xs0=(scen, plant0, crowd0, p0, t0),
                                  keep=after_one):
                    # Timed from the state after one period (warm starts in place), with
                    # the program compiled once.
                    plant1, crowd1, p1, _ = compiled(*xs0)
                    keep["state"] = (plant1, crowd1, p1)
                    return xs0[0], plant1, crowd1, p1, xs0[4] + 1

                record(f"step:{name}", "advance", b, jax.vmap(adv),
                       (scen, plant0, crowd0, p0, t0), time_args=second_period)
                if args.phases and b in args.phase_batches and "state" in after_one:
                    plant1, crowd1, p1 = after_one["state"]
                    record(f"step:{name}", "planner", b, jax.vmap(pstep),
                           (p1, plant1, crowd1, scen.goal))

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "profile.md").write_text(markdown(report))
    write_report(args.out, "profile.json", report)
    return report


def main(argv=None) -> int:
    args = parse_args(argv)
    report = run(args)
    print(plain(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
