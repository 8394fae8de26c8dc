"""Which truncation window the whole-episode tune needs: the gradient at diff.window = 0 (no
truncation) against windows 50 and 100, measured (issue 39 item 3).

    python -m benchmarks.tune_window --out DIR [--planner shine] [--episodes 8]
        [--windows 0,50,100] [--steps 0] [--params mpc.weights,pedestrian_margin,v_max]
        [--objective pareto] [--samples 32] [--sigma 0.05] [--seed 1000] [--set KEY=VALUE ...]

On --episodes training episodes of `shine tune` (the benchmark scenario, seed --seed, the tune's
planner keys; --steps control periods, 0: whole episodes of env.timeout_steps) the pathwise
gradient of the batch-mean objective (``diff.objective``, default here "pareto") with respect to
the smooth tune parameters (log space; the NON_SMOOTH consistency factor has none) is taken at
every window of --windows, and the antithetic smoothed gradient (shine_lab.estimators,
--samples pairs of scale --sigma on the same episodes) once, as the reference where the
untruncated gradient explodes. Per window: the gradient, its norm, whether it is finite, the
cosine, norm ratio and relative error ||g_w - g_ref|| / ||g_ref|| against the untruncated
gradient and against the smoothed one, the median per-episode cosine against the untruncated
per-episode gradient, and the compiled wall time.

The reference is the untruncated gradient when it is finite and its norm is at most
EXPLODED x the smoothed gradient's, else the smoothed one. The recommended window is 0 when the
reference is the untruncated gradient (no truncation is needed), else the window whose gradient
is closest to the smoothed one (highest cosine); the truncation's bias is the relative error
of that window against the reference. Writes DIR/tune_window.json (kind "tune_window" for
benchmarks.report).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from shine_jax.kinds import KINDS

EXPLODED = 10.0  # an untruncated gradient this many times the smoothed one's norm has exploded


def _vec(g: dict, names) -> np.ndarray:
    return np.array([float(g[n]) for n in names], float)


def compare(g: np.ndarray, ref: np.ndarray) -> dict:
    """{"cosine", "norm_ratio" (|g| / |ref|), "relative_error" (|g - ref| / |ref|)}; None
    entries where either is not finite or ref is 0."""
    nr = float(np.linalg.norm(ref))
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(ref))) or nr == 0.0:
        return {"cosine": None, "norm_ratio": None, "relative_error": None}
    ng = float(np.linalg.norm(g))
    return {"cosine": float(np.dot(g, ref) / max(ng * nr, 1e-300)), "norm_ratio": ng / nr,
            "relative_error": float(np.linalg.norm(g - ref) / nr)}


def choose(windows: list[dict], smoothed_norm: float) -> dict:
    """The reference and the recommended window from the rows of ``run`` (module docstring)."""
    untruncated = next((w for w in windows if w["window"] == 0), None)
    if smoothed_norm == 0.0 and all(w["norm"] == 0.0 for w in windows):
        return {"reference": None, "recommended_window": None,
                "reason": "every gradient is 0 at this size (no episode comes near a goal or a "
                          "pedestrian within the rows): no information", "bias_of_recommended":
                None}
    if (untruncated is not None and untruncated["finite"]
            and untruncated["norm"] <= EXPLODED * max(smoothed_norm, 1e-300)):
        return {"reference": "untruncated", "recommended_window": 0,
                "reason": f"the untruncated gradient is finite and within {EXPLODED:g}x the "
                          "smoothed one's norm: no truncation needed",
                "bias_of_recommended": 0.0}
    scored = [w for w in windows if w["window"] and w["vs_smoothed"]["cosine"] is not None]
    if not scored:
        return {"reference": "smoothed", "recommended_window": None,
                "reason": "no truncated window gave a finite gradient", "bias_of_recommended":
                None}
    best = max(scored, key=lambda w: w["vs_smoothed"]["cosine"])
    return {"reference": "smoothed", "recommended_window": best["window"],
            "reason": "the untruncated gradient is not finite or exploded; the window closest "
                      "to the smoothed gradient (cosine)",
            "bias_of_recommended": best["vs_smoothed"]["relative_error"]}


def run(tree, *, windows, samples: int, sigma: float, seed: int, weights=None,
        log=print) -> dict:
    """The measurement (module docstring) for a resolved tree; returns the result dict."""
    import jax

    from shine_lab import diff, estimators
    from shine_lab.tune import NON_SMOOTH, _batch, check_params
    from shine_sim.evaluation import bench

    params = (bench.make_planner("shine", tree.planner, weights=weights).params
              if tree.planner.kind == "shine" else None)
    names = [n for n in check_params(tree.tune.params, tree.planner) if n not in NON_SMOOTH]
    theta = diff.initial_theta(names, tree.planner, tree.env)
    scenarios, keys = _batch(tree, seed, tree.episodes)
    rows, per_episode = [], {}
    for w in windows:
        cfg = dataclasses.replace(tree.diff, window=w)
        f = diff.make_objective(planner_config=tree.planner, params=params,
                                env_config=tree.env, diff=cfg)
        one = lambda th, s, k, f=f: f(th, jax.tree.map(lambda x: x[None], s), k[None])[0]
        grads = jax.jit(jax.vmap(jax.grad(one), in_axes=(None, 0, 0)))
        jax.block_until_ready(grads(theta, scenarios, keys))  # compile
        t0 = time.perf_counter()
        g = jax.device_get(jax.block_until_ready(grads(theta, scenarios, keys)))
        seconds = time.perf_counter() - t0
        per_episode[w] = np.stack([np.asarray(g[n], float) for n in names], -1)  # (E, D)
        mean = per_episode[w].mean(0)
        rows.append({"window": w, "gradient": dict(zip(names, mean.tolist(), strict=True)),
                     "norm": float(np.linalg.norm(mean)),
                     "finite": bool(np.all(np.isfinite(per_episode[w]))),
                     "episodes_finite": int(np.sum(np.all(np.isfinite(per_episode[w]), -1))),
                     "seconds": round(seconds, 2)})
        log(f"window {w}: |g| {rows[-1]['norm']:.3g}, finite {rows[-1]['finite']} "
            f"({seconds:.1f} s)")
    f = diff.make_objective(planner_config=tree.planner, params=params, env_config=tree.env,
                            diff=dataclasses.replace(tree.diff, window=0))
    smoothed = jax.jit(lambda th, key: estimators.smoothed_gradient(
        lambda t, _k: f(t, scenarios, keys)[0], th, key, sigma=sigma, samples=samples,
        sequential=True, with_stderr=True))
    t0 = time.perf_counter()
    s_grad, s_err = jax.device_get(smoothed(theta, jax.random.PRNGKey(seed)))
    s_seconds = time.perf_counter() - t0
    s_vec = _vec(s_grad, names)
    untruncated = per_episode.get(0)
    for row in rows:
        g = _vec(row["gradient"], names)
        row["vs_smoothed"] = compare(g, s_vec)
        if untruncated is not None:
            row["vs_untruncated"] = compare(g, untruncated.mean(0))
            cos = [compare(a, b)["cosine"] for a, b in
                   zip(per_episode[row["window"]], untruncated, strict=True)]
            cos = [c for c in cos if c is not None]
            row["episode_cosine_vs_untruncated_median"] = (float(np.median(cos)) if cos
                                                           else None)
    result = {"params": names, "theta": diff.natural(theta), "episodes": tree.episodes,
              "steps": diff.episode_steps(tree.diff, tree.env).steps,
              "objective": tree.diff.objective, "windows": rows,
              "smoothed": {"gradient": dict(zip(names, s_vec.tolist(), strict=True)),
                           "stderr": np.asarray(s_err, float).tolist(),
                           "norm": float(np.linalg.norm(s_vec)), "samples": samples,
                           "sigma": sigma, "seconds": round(s_seconds, 2)}}
    result.update(choose(rows, result["smoothed"]["norm"]))
    return result


def main(argv=None) -> int:
    from benchmarks import common

    p = argparse.ArgumentParser(prog="python -m benchmarks.tune_window",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--planner", default="shine", choices=KINDS)
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--windows", default="0,50,100",
                   help="comma-separated diff.window values (0: untruncated)")
    p.add_argument("--steps", type=int, default=0, help="diff.steps (0: whole episodes)")
    p.add_argument("--params", default="mpc.weights,pedestrian_margin,v_max",
                   help="tune.params (NON_SMOOTH ones are skipped)")
    p.add_argument("--objective", default="pareto", help="diff.objective")
    p.add_argument("--samples", type=int, default=32, help="smoothing pairs")
    p.add_argument("--sigma", type=float, default=0.05, help="smoothing scale, log space")
    p.add_argument("--seed", type=int, default=1000, help="episode seed (tune's first step)")
    p.add_argument("--weights", help="a SHINE checkpoint (default: the shipped network)")
    common.add_config_arguments(p)
    args = p.parse_args(argv)
    try:
        windows = [int(w) for w in args.windows.split(",") if w.strip()]
        if not windows or min(windows) < 0 or args.episodes < 1 or args.samples < 1 \
                or args.sigma <= 0:
            raise ValueError
    except ValueError:
        p.error("--windows must be integers >= 0; --episodes, --samples >= 1; --sigma > 0")
    import jax

    from shine_cli import config

    tree = common.resolve(args, config.bench_base(), values={
        "planner.kind": args.planner, "episodes": args.episodes, "diff.steps": args.steps,
        "diff.objective": args.objective, "tune.params": args.params})
    t0 = time.time()
    result = run(tree, windows=windows, samples=args.samples, sigma=args.sigma,
                 seed=args.seed, weights=args.weights)
    result.update(kind="tune_window", planner=args.planner,
                  command="python -m benchmarks.tune_window " + " ".join(
                      argv if argv is not None else __import__("sys").argv[1:]),
                  device=jax.devices()[0].device_kind, date=time.strftime("%Y-%m-%d"),
                  seconds=round(time.time() - t0, 1), config=common.config_dict(tree))
    print(f"reference: {result['reference']}; recommended diff.window = "
          f"{result['recommended_window']} ({result['reason']})")
    common.write_report(args.out, "tune_window.json", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
