"""Gradient checks at scale (issue 25 targets): the MPC's implicit derivatives and the closed
loop's against central differences, and non-finite gradients over random scenes.

    python -m benchmarks.gradients --out DIR [--problems 64] [--nan-scenes 1000]
        [--loops 8] [--loop-steps 40] [--loop-planner lmpcc] [--eps 1e-3]

1. MPC (double precision, a converged solver budget: 40 outer iterations, no early stop): on
   --problems random brake-safe crowd problems (benchmarks.mpc_problems.random_problem, 6
   pedestrians), the jvp of controls, command and objective along a random direction of
   (state, goal, reference, obstacles, cost weights) against central differences of step
   --eps; relative errors (||jvp - fd|| / ||fd||) per output: median, 90th percentile, max,
   share <= 5 %, over the feasible non-degenerate problems (the active set, multipliers > 0 and
   controls at their bounds, is the same at theta and theta +- eps), and separately over the
   degenerate ones (where the derivative does not exist within the step).
2. Non-finite gradients: the reverse-mode gradient of a scalar of controls, command and
   objective w.r.t. the same arrays on --nan-scenes random scenes (float32, the default solver,
   not brake-safe: feasible or not), counted.
3. Closed loop (double precision, same budget): --loops episodes of --loop-steps control
   periods (the head-on scene with the pedestrian 4 m ahead and random offsets), the gradient
   of the episode objective w.r.t. every positive MPC weight and crowd.strength, crowd.range
   against central differences of step 1e-3 in log space.
Writes DIR/gradients.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from shine_jax.kinds import KINDS

FIELDS = ("state", "goal", "reference", "obstacles", "weights")


def _rel(a, b) -> float:
    a, b = np.ravel(np.asarray(a)), np.ravel(np.asarray(b))
    return float(np.linalg.norm(a - b) / (np.linalg.norm(b) + 1e-9))


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "median": float(np.median(x)),
            "p90": float(np.quantile(x, 0.9)), "max": float(np.max(x)),
            "share_le_5pct": float(np.mean(x <= 0.05))}


def mpc_check(n: int, eps: float, seed: int = 0) -> dict:
    import jax
    import jax.numpy as jnp

    from benchmarks.mpc_problems import random_problem
    from shine_jax import mpc

    cfg = mpc.MPCConfig(outer_iterations=40, early_stop_rtol=1e-12)
    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        problems = jax.vmap(lambda k: random_problem(k, cfg, n_pedestrians=6))(keys)
        problems = jax.tree.map(lambda x: x.astype(jnp.float64) if x.dtype == jnp.float32
                                else x, problems)
        weights = mpc.CostWeights.from_config(cfg, jnp.float64)
        problems = problems.replace(weights=jax.tree.map(lambda w: jnp.full((n,), w), weights))

        hi = jnp.array([cfg.a_max, cfg.w_max])

        def f(arrays, p):
            s = mpc.solve(p.replace(**dict(zip(FIELDS, arrays, strict=True))), cfg)
            active = jnp.concatenate([s.multipliers > 0,
                                      (jnp.abs(s.controls) >= hi - 1e-6).reshape(-1)])
            return s.controls, s.command, s.objective, s.feasible, active

        arrays = tuple(getattr(problems, k) for k in FIELDS)
        leaves, tree = jax.tree.flatten(arrays)
        dkeys = jax.random.split(jax.random.PRNGKey(seed + 1), len(leaves))
        d = jax.tree.unflatten(tree, [jax.random.normal(k, x.shape, x.dtype)
                                      for k, x in zip(dkeys, leaves, strict=True)])
        d = d[:4] + (jax.tree.map(lambda a, b: 0.3 * a * b, d[4], arrays[4]),)
        shift = lambda s: jax.tree.map(lambda a, b: a + s * eps * b, arrays, d)
        batched = jax.jit(jax.vmap(f))
        plus, minus = batched(shift(1.0), problems), batched(shift(-1.0), problems)
        tangents = jax.jit(jax.vmap(lambda a, da, p: jax.jvp(lambda x: f(x, p)[:3], (a,),
                                                             (da,))[1]))(arrays, d, problems)
        base = batched(arrays, problems)
        feasible = np.asarray(base[3])
        # Degenerate within the difference step: the active set (multipliers > 0, controls at
        # the input bounds) at theta +- eps differs from the one at theta.
        same = np.all((np.asarray(plus[4]) == np.asarray(base[4]))
                      & (np.asarray(minus[4]) == np.asarray(base[4])), -1)
        errors = {name: [] for name in ("controls", "command", "objective")}
        degenerate = {name: [] for name in errors}
        for i in np.flatnonzero(feasible):
            for j, name in enumerate(errors):
                fd = (plus[j][i] - minus[j][i]) / (2 * eps)
                (errors if same[i] else degenerate)[name].append(_rel(tangents[j][i], fd))
    return {"problems": n, "feasible": int(feasible.sum()),
            "non_degenerate": int(np.sum(same & feasible)), "eps": eps,
            "relative_error": {k: _stats(v) for k, v in errors.items()},
            "relative_error_degenerate": {k: _stats(v) for k, v in degenerate.items()}}


def nan_check(n: int, seed: int = 1, chunk: int = 250) -> dict:
    import jax
    import jax.numpy as jnp

    from benchmarks.mpc_problems import random_problem
    from shine_jax import mpc

    cfg = mpc.MPCConfig()

    def loss(arrays, p):
        s = mpc.solve(p.replace(**dict(zip(FIELDS[:4], arrays, strict=True))), cfg)
        return jnp.sum(s.controls) + jnp.sum(s.command) + s.objective, s.fallback

    grad = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))
    bad = fallbacks = 0
    for lo in range(0, n, chunk):
        m = min(chunk, n - lo)
        keys = jax.random.split(jax.random.PRNGKey(seed + lo), chunk)
        problems = jax.vmap(lambda k: random_problem(k, cfg, brake_safe=False))(keys)
        arrays = tuple(getattr(problems, k) for k in FIELDS[:4])
        (_, fb), g = grad(arrays, problems)
        finite = np.all(np.stack([np.all(np.isfinite(np.asarray(x)).reshape(chunk, -1), -1)
                                  for x in g]), 0)
        bad += int(np.sum(~finite[:m]))
        fallbacks += int(np.sum(np.asarray(fb)[:m]))
    return {"scenes": n, "non_finite_gradients": bad, "fallbacks": fallbacks}


def loop_check(n: int, steps: int, planner_kind: str, seed: int = 2) -> dict:
    import jax
    import jax.numpy as jnp

    from shine_lab import diff
    from shine_sim import env, scenarios
    from shine_sim.evaluation import bench

    cfg = bench.planner_config(planner_kind)
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, outer_iterations=40,
                                                           early_stop_rtol=1e-12))
    params = bench.make_planner(planner_kind).params
    names = diff.resolve_names("mpc.weights,crowd.strength,crowd.range", cfg)
    rows = []
    with jax.enable_x64(True):
        dc = diff.DiffConfig(steps=steps, window=0, float64=True)
        f = diff.make_objective(planner_config=cfg, params=params, env_config=env.EnvConfig(),
                                diff=dc)
        rng = np.random.default_rng(seed)
        base = scenarios.head_on_switch()
        batch = []
        for _ in range(n):
            pos = base.crowd.positions.at[0].set(jnp.array([4.0 + rng.uniform(-0.5, 0.5),
                                                            rng.uniform(-0.4, 0.4)]))
            batch.append(base.replace(crowd=base.crowd.replace(positions=pos)))
        sc = jax.tree.map(lambda *xs: jnp.stack(xs), *batch)
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        theta = diff.initial_theta(names, cfg, env.EnvConfig())
        fj = jax.jit(lambda th, s, k: f(th, s, k)[1].objective)
        grad = jax.jit(jax.vmap(jax.grad(lambda th, s, k: f(th, jax.tree.map(
            lambda x: x[None], s), k[None])[0]), in_axes=(None, 0, 0)))
        g = grad(theta, sc, keys)
        h = 1e-3
        for name in names:
            up = fj(dict(theta, **{name: theta[name] + h}), sc, keys)
            down = fj(dict(theta, **{name: theta[name] - h}), sc, keys)
            fd = np.asarray((up - down) / (2 * h))
            an = np.asarray(g[name])
            for i in range(n):
                rows.append({"param": name, "episode": i, "gradient": float(an[i]),
                             "central": float(fd[i]),
                             "relative_error": abs(float(an[i]) - float(fd[i]))
                             / (abs(float(fd[i])) + 1e-6)})
    errs = [r["relative_error"] for r in rows if abs(r["central"]) > 1e-4]
    return {"episodes": n, "steps": steps, "planner": planner_kind, "params": list(names),
            "relative_error": _stats(errs), "rows": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gradients",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--problems", type=int, default=64)
    p.add_argument("--nan-scenes", type=int, default=1000)
    p.add_argument("--loops", type=int, default=8)
    p.add_argument("--loop-steps", type=int, default=40)
    p.add_argument("--loop-planner", default="lmpcc", choices=KINDS)
    p.add_argument("--eps", type=float, default=1e-3)
    args = p.parse_args(argv)
    import jax

    result = {"device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d")}
    t0 = time.time()
    if args.problems:
        result["mpc"] = mpc_check(args.problems, args.eps)
        result["mpc"]["seconds"] = round(time.time() - t0, 1)
        print("mpc:", json.dumps(result["mpc"]["relative_error"]))
    t1 = time.time()
    if args.nan_scenes:
        result["nan"] = nan_check(args.nan_scenes)
        result["nan"]["seconds"] = round(time.time() - t1, 1)
        print("non-finite:", result["nan"])
    t2 = time.time()
    if args.loops:
        result["loop"] = loop_check(args.loops, args.loop_steps, args.loop_planner)
        result["loop"]["seconds"] = round(time.time() - t2, 1)
        print("closed loop:", json.dumps(result["loop"]["relative_error"]))
    from shine_sim.evaluation import metrics

    metrics.write_json(result, args.out / "gradients.json")
    print(f"wrote {args.out}/gradients.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
