"""`shine tune`: planner parameters tuned by gradient on the differentiable closed loop.

    result = tune(tree, out="out/tune")     # tree: a resolved shine_cli.config.Config

Training: optax Adam on theta (log values of ``tree.tune.params``, ``shine_lab.diff``) against
the mean episode objective of ``tree.diff`` over ``tree.tune.episodes`` fresh training episodes
per step (``tree.scenario``, seeds train_seed + step; the kinematic plant). A parameter without a
pathwise derivative (the consistency factor: it only enters the class choice, an argmin) gets a
central difference of step fd_step in log space on the same episodes (common random numbers).
A step whose gradient is not finite is rejected (theta kept, counted). ``tune.estimator`` picks
the gradient (shine_lab.estimators): "pathwise" (the above), "smoothed" (antithetic Gaussian
smoothing of every parameter, scale smoothing_sigma in log space, smoothing_samples pairs on the
step's episodes) or "mixed" (the pathwise gradient where it agrees with the smoothed one).
Cost accounting: every step is counted in forward-equivalents, the backward pass at its
measured cost (the wall time of value-and-gradient over that of the objective alone, both
compiled, on the same batch), a smoothing pair as 2.

Comparison (compare_random; shine_lab.gradient_free): a (1+1) evolution strategy with the
1/5 success rule at the same cost in forward-equivalents: each iteration evaluates the
incumbent and one Gaussian perturbation (scale random_scale in log space) on the same fresh
episodes; and (compare_cma) CMA-ES (pycma) at the same cost, each generation's population on
one fresh batch.

Held-out: the full closed loop (``tree.env``: the planar MJX plant by default, whole episodes)
on eval_episodes episodes of eval_seed, before and after (and with the gradient-free runs' thetas),
paired by seed: success, collision, time to goal and jerk with 95 % intervals, success changes
by McNemar, time to goal (on the episodes that succeed both times, and censored: a failure
counted at the episode's length) and jerk as paired mean differences with t intervals, and a
verdict per run against the issue's target (``verdict``: time to goal -10 % at no significant
loss of success, or success +1 point at McNemar p < 0.01).

What is tuned (``tune.params``, shine_lab.diff.PARAMETERS): by default the MPC's cost weights,
the consistency factor, the planning radius's allowance around pedestrians
(planner.pedestrian_margin) and the speed limit (planner.v_max); the objective is
``tree.diff``'s (``diff.objective = "pareto"``: soft collisions + lambda x soft time to goal
over whole episodes with ``diff.steps = 0``).

Writes DIR/tune.json (theta before / after, the objective per step, held-out figures and the
paired test, the accounting, the config tree with the tuned values: ``shine bench --config
DIR/tune.json`` replays them) and DIR/tune.png.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from shine_jax import kinds
from shine_jax.errors import check_choice
from shine_lab import gradient_free

METHODS = ("adam", "random")
#: Adam's gradient (shine_lab.estimators.ESTIMATORS; here so that the config needs no jax).
ESTIMATORS = ("pathwise", "smoothed", "mixed")
#: Parameters that enter only discrete decisions: their slope comes from central differences.
NON_SMOOTH = ("consistency",)


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """`shine tune` settings (theta is in log space: step sizes are relative changes)."""

    #: comma-separated shine_lab.diff.PARAMETERS (planner ones; crowd.* are refused)
    params: str = "mpc.weights,consistency,pedestrian_margin,v_max"
    steps: int = 50  # optimiser steps
    episodes: int = 256  # training episodes per step (fresh seeds every step)
    learning_rate: float = 0.05  # Adam, per step in log space
    fd_step: float = 0.1  # central-difference step (log space) for NON_SMOOTH parameters
    train_seed: int = 1000  # step s trains on the episodes of seed train_seed + s
    eval_seed: int = 2000  # held-out episodes (disjoint from the training seeds)
    eval_episodes: int = 1000
    eval_chunk: int = 1024  # held-out episodes per compiled batch (GPU: one batch is one pass)
    method: str = "adam"  # "adam" | "random" (the (1+1)-ES alone)
    compare_random: bool = True  # also the (1+1)-ES at equal cost
    #: also CMA-ES (pycma's ask/tell in log space, step size random_scale, its default
    #: population 4 + 3 ln n) at equal cost, each generation on one fresh batch of episodes
    compare_cma: bool = False
    random_scale: float = 0.2  # initial perturbation scale of the (1+1)-ES, log space
    #: Adam's gradient (shine_lab.estimators): "pathwise" (jax.grad; central differences for
    #: NON_SMOOTH parameters), "smoothed" (antithetic Gaussian smoothing of every parameter,
    #: 2 x smoothing_samples objective evaluations, sees discrete events), "mixed" (the
    #: pathwise one where it agrees with the smoothed one, else the smoothed one).
    estimator: str = "pathwise"
    smoothing_sigma: float = 0.05  # the smoothing's standard deviation, log space
    smoothing_samples: int = 8  # antithetic pairs per step (same episodes: common numbers)

    def __post_init__(self):
        check_choice(self.method, METHODS, name="tune.method")
        check_choice(self.estimator, ESTIMATORS, name="tune.estimator")
        if self.smoothing_sigma <= 0 or self.smoothing_samples < 1:
            raise ValueError("tune.smoothing_sigma must be > 0 and smoothing_samples >= 1")
        for name in ("steps", "episodes", "eval_episodes", "eval_chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"tune.{name} must be >= 1, got {getattr(self, name)}")
        if self.fd_step <= 0 or self.learning_rate <= 0 or self.random_scale <= 0:
            raise ValueError("tune.fd_step, learning_rate and random_scale must be > 0")
        if self.eval_seed in range(self.train_seed, self.train_seed + 4 * self.steps):
            raise ValueError(f"tune.eval_seed {self.eval_seed} is among the training seeds "
                             f"{self.train_seed}..{self.train_seed + 4 * self.steps - 1}")


def check_params(spec: str, planner_config) -> tuple[str, ...]:
    """The parameter names of a tune (shine_lab.diff.resolve_names), planner parameters only:
    tuning the crowd would change the test, not the planner (crowd.* are for `shine
    sensitivity` and `shine attack`). Bad names: a one-line ValueError."""
    from shine_lab import diff

    names = diff.resolve_names(spec, planner_config)
    crowd = [n for n in names if n.startswith("crowd.")]
    if crowd:
        raise ValueError(f"tune optimises the planner; {', '.join(crowd)} would change the "
                         "crowd it is tested on (use them with shine sensitivity)")
    return names


def planner_keys(seed: int, n: int):
    """The planners' PRNG keys (n, 2) of the episodes of `seed`, as `shine bench` draws them."""
    import jax

    from shine_sim.scenarios import episode_keys

    return jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1), n)


def _batch(tree, seed: int, n: int):
    from shine_sim import env

    scenarios = env.make_scenarios(tree.scenario, seed, n, tree.pedestrians, layout=tree.layout)
    return scenarios, planner_keys(seed, n)


def _timed(fn, *args):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def _terms_mean(terms) -> dict[str, float]:
    return {k: float(np.mean(np.asarray(v))) for k, v in
            dataclasses.asdict(terms).items()}


class _Problem:
    """The compiled objective and its gradient for one tree (one compilation per batch size)."""

    def __init__(self, tree, params):
        import jax

        from shine_lab import diff, estimators

        self.tree = tree
        self.names = check_params(tree.tune.params, tree.planner)
        self.batch = lambda seed, n: _batch(tree, seed, n)  # (scenarios, keys) of a seed
        self.bounds = diff.upper_bounds(self.names, tree.env)
        f = diff.make_objective(planner_config=tree.planner, params=params,
                                env_config=tree.env, diff=tree.diff)
        self.f = jax.jit(f)
        smooth = [n for n in self.names if n not in NON_SMOOTH]

        def loss(smooth_theta, rest, scenarios, keys):
            return f({**smooth_theta, **rest}, scenarios, keys)

        self.value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
        cfg = tree.tune

        def smoothed(theta, scenarios, keys, key):
            return estimators.smoothed_gradient(
                lambda th, _key: f(th, scenarios, keys)[0], theta, key,
                sigma=cfg.smoothing_sigma, samples=cfg.smoothing_samples, sequential=True)

        self.smoothed = jax.jit(smoothed)
        self.smooth, self.rough = smooth, [n for n in self.names if n in NON_SMOOTH]
        self.backward_cost = None  # forward-equivalents of one value-and-gradient

    def gradient(self, theta, scenarios, keys, fd_step, *, estimator: str = "pathwise",
                 key=None):
        """(objective, EpisodeTerms, gradient dict, forward-equivalents used, info) by the
        estimator (TuneConfig.estimator; key: the smoothing's PRNG key); info: {"estimator"}
        and for "mixed" whether the pathwise gradient was kept, the cosine and norm ratio."""
        import jax.numpy as jnp

        from shine_lab import estimators

        info = {"estimator": estimator}
        if estimator == "pathwise":
            return (*self.pathwise(theta, scenarios, keys, fd_step), info)
        pairs_cost = 2.0 * self.tree.tune.smoothing_samples
        smoothed = self.smoothed(theta, scenarios, keys, key)
        if estimator == "smoothed":
            value, terms = self.f(theta, scenarios, keys)
            return value, terms, smoothed, 1.0 + pairs_cost, info
        value, terms, pathwise, cost = self.pathwise(theta, scenarios, keys, fd_step)
        test = estimators.agreement(pathwise, smoothed)
        keep = bool(test["agree"])
        info.update(pathwise_kept=keep, cosine=float(test["cosine"]),
                    norm_ratio=float(test["norm_ratio"]))
        grads = {n: jnp.asarray(pathwise[n] if keep else smoothed[n], jnp.float32)
                 for n in self.names}
        return value, terms, grads, cost + pairs_cost, info

    def pathwise(self, theta, scenarios, keys, fd_step):
        """(objective, EpisodeTerms, gradient dict, forward-equivalents used): jax.grad, and
        central differences for the NON_SMOOTH parameters."""
        import jax.numpy as jnp

        sm = {n: theta[n] for n in self.smooth}
        rest = {n: theta[n] for n in self.rough}
        grads = {}
        if sm:
            ((value, terms), g), t_vg = _timed(self.value_and_grad, sm, rest, scenarios, keys)
            grads.update(g)
            if self.backward_cost is None:  # measure once, both compiled, same batch
                _timed(self.f, theta, scenarios, keys)  # compile
                _, t_vg = _timed(self.value_and_grad, sm, rest, scenarios, keys)
                _, t_f = _timed(self.f, theta, scenarios, keys)
                self.backward_cost = max(1.0, t_vg / max(t_f, 1e-9))
            cost = self.backward_cost
        else:
            (value, terms) = self.f(theta, scenarios, keys)
            cost = 1.0
        for n in self.rough:
            up = dict(theta, **{n: theta[n] + fd_step})
            down = dict(theta, **{n: theta[n] - fd_step})
            grads[n] = (self.f(up, scenarios, keys)[0] - self.f(down, scenarios, keys)[0]) / (
                2 * fd_step)
            cost += 2.0
        grads = {n: jnp.asarray(grads[n], jnp.float32) for n in self.names}
        return value, terms, grads, cost


def run_adam(problem: _Problem, theta0, cfg: TuneConfig, *, progress=None, log=None) -> dict:
    """Adam on theta, projected onto the parameters' bounds (diff.upper_bounds) after each
    step; returns the history and the final theta."""
    import jax
    import jax.numpy as jnp
    import optax

    from shine_lab import diff

    opt = optax.adam(cfg.learning_rate)
    theta = dict(theta0)
    state = opt.init(theta)
    history, rejected, cost = [], 0, 0.0
    for step in range(cfg.steps):
        scenarios, keys = problem.batch(cfg.train_seed + step, cfg.episodes)
        value, terms, grads, c, info = problem.gradient(
            theta, scenarios, keys, cfg.fd_step, estimator=cfg.estimator,
            key=jax.random.fold_in(jax.random.PRNGKey(cfg.train_seed), step))
        cost += c
        ok = bool(jnp.isfinite(value)) and all(bool(jnp.isfinite(g)) for g in grads.values())
        if ok:
            updates, state = opt.update(grads, state, theta)
            theta = diff.project(optax.apply_updates(theta, updates), problem.bounds)
        else:
            rejected += 1
        history.append({"step": step, "objective": float(value), "accepted": ok,
                        "cost": round(cost, 2),
                        "gradient": {n: float(g) for n, g in grads.items()},
                        "estimator": info,
                        "theta": {n: float(jnp.exp(v)) for n, v in theta.items()},
                        "terms": _terms_mean(terms)})
        if progress is not None:
            progress.update(1)
            progress.set_postfix(J=f"{float(value):.3f}")
        elif log is not None:
            log(f"adam step {step + 1}/{cfg.steps}: objective {float(value):.4f}"
                f"{'' if ok else ' (non-finite gradient: step rejected)'}")
    return {"theta": jax.device_get(theta), "history": history, "rejected_steps": rejected,
            "cost_forward_equivalents": cost}


def _gradient_free(run, problem: _Problem, theta0, cfg: TuneConfig, budget: float, *,
                   progress: bool, desc: str, unit: str, total: int | None = None):
    """(result, seconds) of a gradient-free run (gradient_free.run_es, run_cma) at `budget`
    forward-equivalents, with a progress bar when asked."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit=unit, desc=desc)
    t0 = time.time()
    out = run(problem, theta0, cfg, budget, progress=bar)
    if bar is not None:
        bar.close()
    return out, time.time() - t0


def tuned_tree(tree, theta, derived=None):
    """tree with theta's values in place of the configured ones (the same keys as --set;
    derived: the tree's derived keys, shine_cli.config.DERIVED)."""
    from shine_jax import overrides
    from shine_lab import diff

    return overrides.resolve(tree, values=diff.config_overrides(theta, tree.planner),
                             derived=derived)


class HeldOut:
    """The full closed loop (``tree.env``, whole episodes) of tree.planner on the held-out
    episodes as a function of theta: one compilation serves every theta (before, Adam's, the
    ES's), since theta enters as arrays (``shine_jax.planner.Tunable``) rather than as config
    values. Runs in chunks of min(eval_episodes, tune.eval_chunk)."""

    def __init__(self, tree, params):
        import jax

        from shine_jax.planner import Planner
        from shine_lab import diff
        from shine_sim import env

        self.tree = tree
        self.scenarios, self.keys = _batch(tree, tree.tune.eval_seed, tree.tune.eval_episodes)
        self.chunk = min(tree.tune.eval_episodes, tree.tune.eval_chunk)

        def episodes(theta, scenarios, keys):
            tunable, env_config = diff.apply_theta(theta, tree.planner, tree.env)
            planner = Planner(tree.planner, params, tunable=tunable)
            return jax.vmap(lambda s, k: env.run_episode(planner, s, env_config, k))(
                scenarios, keys)

        self._run = jax.jit(episodes)

    def __call__(self, theta, *, progress=None) -> dict[str, np.ndarray]:
        """Per-episode metrics (EPISODE_KEYS) of the held-out episodes under theta."""
        import jax.numpy as jnp

        from shine_sim.evaluation import bench, metrics

        theta = {n: jnp.asarray(v, jnp.float32) for n, v in theta.items()}  # one signature
        tree = self.tree
        traj, _, _ = bench.run_planner(None, self.scenarios, tree.env, keys=self.keys,
                                       chunk=self.chunk, progress=progress,
                                       run=lambda s, k: self._run(theta, s, k))
        return metrics.batch_metrics(traj, tree.env.control_dt, tree.metrics)


def _summary(per_episode) -> dict:
    from shine_sim.evaluation import stats

    n = int(np.asarray(per_episode["success"]).size)
    out = {"episodes": n}
    for key in ("success", "collision"):
        k = int(np.sum(np.asarray(per_episode[key], bool)))
        out[key] = {"rate": k / n, "interval": list(stats.wilson_interval(k, n))}
    mean, ci = stats.mean_interval(np.asarray(per_episode["avg_jerk"]))
    out["jerk"] = {"mean": mean, "interval": list(ci)}
    ok = np.asarray(per_episode["success"], bool)
    mean, ci = stats.mean_interval(np.asarray(per_episode["time_to_goal"], float)[ok])
    out["time_to_goal"] = {"mean": mean, "interval": list(ci), "episodes": int(ok.sum())}
    return out


#: The issue's targets (issue 39): time to goal -10 % at no significant loss of success, or
#: success +1 point at McNemar p < 0.01.
TIME_TARGET = -0.10
SUCCESS_TARGET, SUCCESS_P = 0.01, 0.01
LOSS_P = 0.05  # a success loss with McNemar p below this is significant


def _paired_change(after, before) -> dict:
    from shine_sim.evaluation import stats

    delta = np.asarray(after, float) - np.asarray(before, float)
    mean, ci = stats.mean_interval(delta)
    base = float(np.mean(np.asarray(before, float))) if delta.size else math.nan
    rel = (lambda x: x / base if base else math.nan)
    return {"mean": mean, "interval": list(ci), "relative": rel(mean),
            "relative_interval": [rel(ci[0]), rel(ci[1])], "episodes": int(delta.size)}


def paired(before, after) -> dict:
    """Success, time to goal and jerk after vs before on the same episodes: McNemar's exact
    test and the paired success change; the paired time-to-goal change (s) on the episodes
    that succeed both times, and with every failure counted at the episode's full length
    (time_to_goal is the episode's duration); the paired jerk change; each with a 95 % t
    interval and relative to before's mean."""
    from shine_sim.evaluation import stats

    a = np.asarray(before["success"], bool)
    b = np.asarray(after["success"], bool)
    fixed, broken = int(np.sum(~a & b)), int(np.sum(a & ~b))
    n = a.size
    diff = b.astype(float) - a.astype(float)
    d_mean, d_ci = stats.mean_interval(diff)
    t_a = np.asarray(before["time_to_goal"], float)
    t_b = np.asarray(after["time_to_goal"], float)
    both = a & b
    horizon = float(max(np.max(t_a, initial=0.0), np.max(t_b, initial=0.0)))
    return {"episodes": n, "fixed": fixed, "broken": broken,
            "mcnemar_p": stats.mcnemar_p(fixed, broken),
            "success_change": {"mean": d_mean, "interval": list(d_ci)},
            "time_change": _paired_change(t_b[both], t_a[both]),
            "time_change_censored": _paired_change(np.where(b, t_b, horizon),
                                                   np.where(a, t_a, horizon)),
            "jerk_change": _paired_change(after["avg_jerk"], before["avg_jerk"])}


def verdict(p: dict) -> dict:
    """The issue's target on one paired comparison (``paired``): {"met": bool, "line": str}.
    Met: the time to goal (episodes that succeed both times) falls by >= 10 % with its interval
    below 0 and no significant success loss (McNemar p >= LOSS_P or no loss), or success rises by
    >= 1 point with McNemar p < 0.01."""
    s, t = p["success_change"], p["time_change"]
    loss = s["mean"] < 0 and p["mcnemar_p"] < LOSS_P
    faster = (t["relative"] <= TIME_TARGET and t["interval"][1] < 0) if t["episodes"] > 1 \
        else False
    better = s["mean"] >= SUCCESS_TARGET and p["mcnemar_p"] < SUCCESS_P
    met = (faster and not loss) or better
    why = ("time to goal -10 % at no significant loss of success" if faster and not loss else
           "success +1 point at McNemar p < 0.01" if better else "neither target")
    line = (f"{'MET' if met else 'NOT MET'} ({why}): time to goal {t['relative']:+.1%} "
            f"[{t['relative_interval'][0]:+.1%}, {t['relative_interval'][1]:+.1%}] on "
            f"{t['episodes']} episodes that succeed both times; success "
            f"{s['mean']:+.3f} [{s['interval'][0]:+.3f}, {s['interval'][1]:+.3f}], McNemar p "
            f"{p['mcnemar_p']:.3g} ({p['fixed']} fixed, {p['broken']} broken); jerk "
            f"{p['jerk_change']['relative']:+.1%}")
    return {"met": bool(met), "line": line}


def figure(result: dict, path: Path) -> Path:
    """tune.png: the objective per step (Adam and the (1+1)-ES against forward-equivalents)
    and the parameters' relative change."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, run in result["runs"].items():
        h = run["history"]
        ax1.plot([r["cost"] for r in h], [r["objective"] for r in h], label=name)
    ax1.set_xlabel("simulator cost (forward-equivalents)")
    ax1.set_ylabel("training objective (batch mean)")
    ax1.legend()
    before = result["theta_before"]
    for name, run in result["runs"].items():
        after = run["theta_after"]
        ax2.bar([f"{n}\n{name}" for n in after], [after[n] / before[n] for n in after],
                alpha=0.7, label=name)
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.set_ylabel("after / before")
    ax2.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def tune(tree, *, out: str | Path, weights: str | None = None, derived=None,
         progress: bool = True, evaluate: bool = True, log=print) -> dict:
    """Run `shine tune` for a resolved tree (shine_cli.config.Config: its tune, diff, planner,
    env, scenario sections; derived: its DERIVED keys); writes DIR/tune.json and DIR/tune.png
    and returns the result."""
    import jax

    from shine_jax import overrides
    from shine_lab import diff
    from shine_sim.evaluation import bench

    out = Path(out)
    cfg = tree.tune
    t_start = time.time()
    params = bench.make_planner(tree.planner.kind, tree.planner, weights=weights).params \
        if tree.planner.kind in kinds.LEARNED else None
    problem = _Problem(tree, params)
    theta0 = diff.initial_theta(problem.names, tree.planner, tree.env)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.steps, unit="step", desc=f"tune {cfg.method}")
    runs = {}
    if cfg.method == "adam":
        adam = run_adam(problem, theta0, cfg, progress=bar, log=log)
        runs["adam"] = adam
        budget = adam["cost_forward_equivalents"]
    else:
        budget = 2.0 * cfg.steps
    if bar is not None:
        bar.close()
    if cfg.method == "random" or cfg.compare_random:
        runs["random"], seconds = _gradient_free(gradient_free.run_es, problem, theta0, cfg, budget,
                                                 progress=progress, desc="tune (1+1)-ES",
                                                 unit="iter", total=int(budget // 2))
        log(f"(1+1)-ES: {len(runs['random']['history'])} iterations, "
            f"{runs['random']['cost_forward_equivalents']:.1f} forward-equivalents "
            f"({seconds:.0f} s)")
    if cfg.compare_cma:
        runs["cma"], seconds = _gradient_free(gradient_free.run_cma, problem, theta0, cfg, budget,
                                              progress=progress, desc="tune CMA-ES",
                                              unit="generation")
        log(f"CMA-ES: {len(runs['cma']['history'])} generations of {runs['cma']['population']}, "
            f"{runs['cma']['cost_forward_equivalents']:.1f} forward-equivalents "
            f"({seconds:.0f} s)")
    t_train = time.time() - t_start
    # The final thetas on one common batch of held-out-seed episodes (the training objective).
    scenarios, keys = _batch(tree, cfg.eval_seed, cfg.episodes)
    final_objective = {"before": float(problem.f(theta0, scenarios, keys)[0])}
    for name, run in runs.items():
        final_objective[name] = float(problem.f(run["theta"], scenarios, keys)[0])
    result: dict[str, Any] = {
        "params": list(problem.names),
        "estimator": cfg.estimator,
        "theta_before": diff.natural(theta0),
        "backward_cost_forward_equivalents": problem.backward_cost,
        "objective_on_eval_seed": final_objective,
        "runs": {name: {"theta_after": diff.natural(run["theta"]),
                        "history": run["history"],
                        "cost_forward_equivalents": run["cost_forward_equivalents"],
                        **{k: run[k] for k in ("rejected_steps", "population") if k in run}}
                 for name, run in runs.items()},
        "train_seconds": round(t_train, 1),
    }
    best = "adam" if "adam" in runs else "random"
    tuned = tuned_tree(tree, runs[best]["theta"], derived)
    from shine_sim.evaluation import metrics

    out.mkdir(parents=True, exist_ok=True)
    if evaluate:  # the training's figures first, in case the held-out loop is cut off
        metrics.write_json({**result, "config": overrides.to_dict(tuned),
                            "held_out": "not yet run"}, out / "tune.json")
    if evaluate:
        bar = None
        n_eval = 1 + len(runs)
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=cfg.eval_episodes * n_eval, unit="episode", desc="held-out")
        t_eval = time.time()
        evaluate_theta = HeldOut(tree, params)
        per = {}
        for name, theta in [("before", theta0)] + [(n, r["theta"]) for n, r in runs.items()]:
            per[name] = evaluate_theta(theta, progress=bar)
            if bar is None:
                log(f"held-out {name}: success {np.mean(per[name]['success']):.3f} over "
                    f"{cfg.eval_episodes} episodes ({time.time() - t_eval:.0f} s)")
        if bar is not None:
            bar.close()
        result["held_out"] = {name: _summary(p) for name, p in per.items()}
        result["paired"] = {name: paired(per["before"], per[name]) for name in runs}
        result["verdict"] = {name: verdict(p) for name, p in result["paired"].items()}
        result["held_out_seconds"] = round(time.time() - t_eval, 1)
    result["seconds"] = round(time.time() - t_start, 1)
    result["device"] = jax.devices()[0].device_kind
    result["config"] = overrides.to_dict(tuned)
    result["config_before"] = overrides.to_dict(tree)
    metrics.write_json(result, out / "tune.json")
    figure(result, out / "tune.png")
    log(f"theta before: {result['theta_before']}")
    for name, run in result["runs"].items():
        log(f"{name}: theta after {run['theta_after']} "
            f"(objective {final_objective['before']:.4f} -> {final_objective[name]:.4f} on the "
            f"eval seed; cost {run['cost_forward_equivalents']:.1f} forward-equivalents)")
    if evaluate:
        for name, p in result["paired"].items():
            h = result["held_out"]
            log(f"held-out ({p['episodes']} episodes) {name}: success "
                f"{h['before']['success']['rate']:.3f} -> {h[name]['success']['rate']:.3f} "
                f"(change {p['success_change']['mean']:+.3f} "
                f"[{p['success_change']['interval'][0]:+.3f}, "
                f"{p['success_change']['interval'][1]:+.3f}], McNemar p {p['mcnemar_p']:.3g}); "
                f"time to goal {p['time_change']['relative']:+.1%}; "
                f"jerk {p['jerk_change']['relative']:+.1%}")
            log(f"verdict {name}: {result['verdict'][name]['line']}")
    log(f"wrote {out}/tune.json and tune.png ({result['seconds']:.0f} s)")
    return result
