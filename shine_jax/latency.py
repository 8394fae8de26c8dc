"""Latency of the full planner step, in process and through the exported artifact (the
library side of `shine latency`; the command lives in shine_cli.export).

    result = measure("shine", repeats=200, single_thread=True)

Nothing heavy is imported at module level, so `--single-thread` can still reach XLA: its XLA_FLAGS
("--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1", one CPU thread) only take
effect when set before jax first initialises a backend, i.e. before the first array or device
query of the process. `measure(single_thread=True)` sets them and reports in
result["single_thread"] whether that was still possible.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shine_jax import kinds
from shine_jax.errors import ShineError
from shine_jax.kinds import KINDS

SINGLE_THREAD_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a private API: assume the worst
        return True


def limit_to_one_thread() -> bool:
    """Add the one-thread XLA_FLAGS; True if they are in force.

    They are when added before jax started its backend, or when they were already set when
    this module was imported. After the backend started, setting them changes nothing.
    """
    global _in_force
    if not _backend_started():
        flags = os.environ.get("XLA_FLAGS", "")
        if SINGLE_THREAD_FLAGS not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_FLAGS}".strip()
        _in_force = True
    return _in_force


_in_force = SINGLE_THREAD_FLAGS in os.environ.get("XLA_FLAGS", "") and not _backend_started()


def _stats(seconds: Sequence[float]) -> dict[str, float]:
    import numpy as np

    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "min_ms": float(ms.min()), "max_ms": float(ms.max())}


#: Calls per block of the interleaved timing; the paired ratio needs MIN_BLOCKS blocks.
BLOCK = 10
MIN_BLOCKS = 10


def paired_p50_ratio(a: Sequence[float], b: Sequence[float], *, block: int = BLOCK,
                     resamples: int = 2000, level: float = 0.95, seed: int = 0) -> dict:
    """p50(a) / p50(b) of two paths timed in alternating blocks of `block` calls, with a paired
    block-bootstrap interval: blocks are resampled with replacement, the same block indices for
    both paths (block k of a and of b ran next to each other, so a slow minute of the machine
    falls on both). {"ratio", "ci": [lo, hi], "tie": lo <= 1 <= hi, "blocks"}. Deterministic
    (seed)."""
    import numpy as np

    n = min(len(a), len(b)) // block * block
    if n < MIN_BLOCKS * block:
        raise ValueError(f"paired_p50_ratio needs at least {MIN_BLOCKS} blocks of {block} "
                         f"calls, got {n}")
    xa = np.asarray(a[:n]).reshape(-1, block)
    xb = np.asarray(b[:n]).reshape(-1, block)
    idx = np.random.default_rng(seed).integers(0, xa.shape[0], (resamples, xa.shape[0]))
    ratios = (np.median(xa[idx].reshape(resamples, -1), 1)
              / np.median(xb[idx].reshape(resamples, -1), 1))
    lo, hi = np.quantile(ratios, [(1 - level) / 2, (1 + level) / 2])
    return {"ratio": float(np.median(xa) / np.median(xb)), "ci": [float(lo), float(hi)],
            "tie": bool(lo <= 1.0 <= hi), "blocks": int(xa.shape[0])}


def _time_interleaved(calls: Sequence[tuple], repeats: int, warmup: int,
                      block: int = BLOCK) -> list[list[float]]:
    """Seconds per call of each (fn, args) in calls, `repeats` timed calls each, after `warmup`
    untimed ones: in alternating blocks of `block` calls, so that a change of the machine's
    speed during the run (other jobs, clocks) falls on every path alike rather than on the one
    timed last."""
    import jax

    for fn, args in calls:
        for _ in range(warmup):
            jax.block_until_ready(fn(*args))
    out: list[list[float]] = [[] for _ in calls]
    while len(out[0]) < repeats:
        for (fn, args), times in zip(calls, out, strict=True):
            for _ in range(min(block, repeats - len(times))):
                t = time.perf_counter()
                jax.block_until_ready(fn(*args))
                times.append(time.perf_counter() - t)
    return out


def measure(kind: str = "shine", *, repeats: int = 200, warmup: int = 5,
            single_thread: bool = False, device: str | None = None, params: Any = None,
            n_pedestrians: int = 12, config_overrides: dict | None = None,
            against_overrides: dict | None = None, against_label: str = "against") -> dict:
    """Latency of one full step (ms) on the example scene (export.example_inputs), after
    compilation, in process (jax.jit) and through an exported artifact loaded by the runtime.

    The same inputs every repeat (one scene); the exported path pays the runtime's input checks
    as a robot's loop does (the observation checked every call; the planner state, which the
    loop feeds back from the step's outputs, trusted after its first check: runtime.LoadedStep).
    The paths are timed in alternating blocks of BLOCK steps (``_time_interleaved``):
    timed one after the other, the second path took 1-2 ms more on the shared 2-core machine
    (2026-12-24) though both run the same compiled program. params: as export.build_planner
    (None: the shipped weights for shine, random with a note while they are missing; the
    timing does not depend on the values). device: "cpu",
    "gpu" or None (jax's default). Returns {"planner", "device", "device_kind",
    "single_thread", "repeats", "warmup", "pedestrians", "weights", "jax_version", "timing",
    "compile_cache" (the persistent cache's directory, None: off; with it on, "compile_s" of a
    hit is its load time), "in_process": {"compile_s", "p50_ms", "p99_ms", "mean_ms",
    "min_ms", "max_ms"}, "exported": {"export_s", "compile_s", ...the same},
    "exported_over_in_process" (paired_p50_ratio, from MIN_BLOCKS blocks on)}.
    against_overrides: a second planner config (build_planner keywords, e.g. the same tree
    with one setting changed), timed in process in the same interleaved blocks on the same
    inputs: the result gains "against"
    {"label": against_label, "compile_s", ...}, "ratio_p50" (in-process p50 / against p50) and
    "against_over_in_process" (paired), so that an A/B of one setting is measured on the same
    machine in the same minutes.
    """
    if kind not in KINDS:
        raise ShineError(f"unknown planner kind {kind!r}; expected one of {', '.join(KINDS)}")
    if repeats < 1 or warmup < 0:
        raise ShineError(f"need repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    threaded = limit_to_one_thread() if single_thread else False
    import jax

    from shine_jax import checkpoint, export, runtime

    weights = None
    if kind in kinds.LEARNED:
        weights = "given" if params is not None else "shipped all"
        if params is None and not checkpoint.shipped_path("all").is_file():
            params, weights = "random", "random (shipped weights missing)"
        elif isinstance(params, str) and params == "random":
            weights = "random"
    planner = export.build_planner(kind, params=params, **(config_overrides or {}))
    dev = runtime._resolve_device(device)
    with jax.default_device(dev):
        obs0 = export.blank_observation(n_pedestrians)
        state0 = planner.init(obs0)
        t = time.perf_counter()
        compiled = jax.jit(planner.step).lower(state0, obs0).compile()
        compile_s = time.perf_counter() - t
        state, obs = export.example_inputs(seed=0, planner=planner, n_pedestrians=n_pedestrians,
                                           step=compiled)
        state, obs = jax.device_put((state, obs), dev)
        platform = "cpu" if dev.platform == "cpu" else "cuda"
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            path = export.write_artifact(Path(tmp) / "step.shine", planner, example_state=state,
                                         example_observation=obs, platforms=(platform,))
            export_s = time.perf_counter() - t
            step = runtime.load(path, device=dev)
        flat = runtime.flatten_inputs(state, obs)
        t = time.perf_counter()
        jax.block_until_ready(step(*flat))
        exported_compile_s = time.perf_counter() - t
        calls = [(compiled, (state, obs)), (step, flat)]
        if against_overrides is not None:
            other = export.build_planner(kind, params=params, **against_overrides)
            t = time.perf_counter()
            other_step = jax.jit(other.step).lower(state0, obs0).compile()
            against_compile_s = time.perf_counter() - t
            calls.append((other_step, (state, obs)))
        times = _time_interleaved(calls, repeats, warmup)
        in_process = {"compile_s": compile_s, **_stats(times[0])}
        exported = {"export_s": export_s, "compile_s": exported_compile_s, **_stats(times[1])}
    result = {"planner": kind, "device": dev.platform, "device_kind": dev.device_kind,
              "single_thread": bool(threaded), "repeats": repeats, "warmup": warmup,
              "pedestrians": n_pedestrians, "weights": weights, "jax_version": jax.__version__,
              "timing": f"interleaved blocks of {BLOCK} steps",
              "compile_cache": jax.config.jax_compilation_cache_dir or None,
              "in_process": in_process, "exported": exported}
    paired = repeats >= MIN_BLOCKS * BLOCK
    if paired:
        result["exported_over_in_process"] = paired_p50_ratio(times[1], times[0])
    if against_overrides is not None:
        result["against"] = {"label": against_label, "compile_s": against_compile_s,
                             **_stats(times[2])}
        result["ratio_p50"] = in_process["p50_ms"] / result["against"]["p50_ms"]
        if paired:
            result["against_over_in_process"] = paired_p50_ratio(times[2], times[0])
    return result


def table(result: dict) -> str:
    """A small text table of a measure() result."""
    lines = [f"{result['planner']} step on {result['device_kind']} ({result['pedestrians']} "
             f"pedestrians, {result['repeats']} repeats"
             f"{', one thread' if result['single_thread'] else ''})",
             f"{'path':<12}{'compile s':>10}{'p50 ms':>9}{'p99 ms':>9}{'mean ms':>9}"]
    for name in ("in_process", "exported", "against"):
        if name not in result:
            continue
        r = result[name]
        lines.append(f"{name.replace('_', '-'):<12}{r['compile_s']:>10.1f}{r['p50_ms']:>9.2f}"
                     f"{r['p99_ms']:>9.2f}{r['mean_ms']:>9.2f}")
    if "against" in result:
        lines.append(f"against: in process with {result['against']['label']}")
    for key, what in (("exported_over_in_process", "exported"),
                      ("against_over_in_process", "against")):
        if key in result:
            r = result[key]
            lines.append(f"{what} p50 / in-process p50 = {r['ratio']:.3f} [{r['ci'][0]:.3f}, "
                         f"{r['ci'][1]:.3f}] (paired over {r['blocks']} blocks"
                         f"{'; a tie' if r['tie'] else ''})")
    return "\n".join(lines)
