"""`shine branches`' run: decisions, branches and the oracle planner of a config tree, the
closed-loop Table I as markdown and a figure, and the files (shine_lab.branches has the
method, shine_lab.oracle_planner the headroom)."""

from __future__ import annotations

import jax
import numpy as np

from shine_lab.branches import Held, collect, run_branches, summarize
from shine_sim import env as env_lib


def _fmt(entry) -> str:
    if entry["rate"] is None:
        return "- (n = 0)"
    lo, hi = entry["ci95"]
    return f"{entry['rate']:.3f} [{lo:.3f}, {hi:.3f}] (n = {entry['n']})"


def markdown(result: dict) -> str:
    """The closed-loop Table I of a run (branches.json) as markdown."""
    t, cfg = result["table"], result["config"]
    lines = [f"# Counterfactual branches: {cfg['scenario']}, planner {result['run']['planner']}",
             "", f"{t['decisions']} sampled decisions ({result['run']['episodes']} episodes x "
             f"{cfg['branches']['decisions']} every {cfg['branches']['every']} s), branches of "
             f"{cfg['branches']['horizon']} s, class {cfg['branches']['hold']} after the forced "
             f"replan; device {result['run']['device']}.", "",
             f"- decisions with >= 2 classes: {_fmt(t['with_2_or_more_classes'])}",
             f"- of those, decisions that matter: {_fmt(t['matter'])}",
             f"- some class collides: {_fmt(t['branch_collisions']['any_class'])}; the oracle's "
             f"collides: {_fmt(t['branch_collisions']['oracle'])}; the planner's: "
             f"{_fmt(t['branch_collisions']['as_run'])}",
             *([f"- decisions whose branches drove >= 2 ways past the crowd (the forced class "
                f"realized): {_fmt(t['realized']['decisions_with_2_or_more_realized'])}; forced "
                f"branches that drove another way than the chosen one: "
                f"{_fmt(t['realized']['forced_branches_realized'])}"] if "realized" in t else []),
             "",
             "| selector | picks the oracle class (>= 2 classes) | on decisions that matter |",
             "|---|---|---|"]
    for name, row in t["selectors"].items():
        lines.append(f"| {name} | {_fmt(row['all'])} | {_fmt(row['matter'])} |")
    lines += ["", "Intervals: Wilson 95 %. Selectors whose intervals overlap are not told apart "
              "at this size (a tie)."]
    room = result.get("headroom")
    if room:
        name = result["run"]["planner"]
        verdict = ("a tie" if room["ci95"][0] <= 0.0 <= room["ci95"][1] else
                   "the oracle better" if room["difference"] > 0 else "the planner better")
        lines += ["", f"Headroom (the oracle planner against {name}, the same "
                  f"{room['oracle']['n']} episodes): success {_fmt(room['oracle'])} against "
                  f"{_fmt(room[name])}; difference {room['difference']:+.3f} "
                  f"[{room['ci95'][0]:+.3f}, {room['ci95'][1]:+.3f}], McNemar p = "
                  f"{room['mcnemar_p']:.3g}: {verdict}."]
    return "\n".join(lines) + "\n"


def figure(result: dict, path) -> None:
    """Bar chart: each selector's oracle rate on the decisions that matter, with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["table"]["selectors"]
    names = list(rows)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for i, key in enumerate(("all", "matter")):
        rates = [rows[n][key]["rate"] or 0.0 for n in names]
        lo = [r - (rows[n][key]["ci95"][0] or 0.0) for r, n in zip(rates, names, strict=True)]
        hi = [(rows[n][key]["ci95"][1] or 0.0) - r for r, n in zip(rates, names, strict=True)]
        ax.bar(np.arange(len(names)) + 0.4 * i - 0.2, rates, 0.4, yerr=[lo, hi], capsize=3,
               label={"all": ">= 2 classes", "matter": "decisions that matter"}[key])
    ax.set_xticks(np.arange(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("picks the oracle class")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{result['config']['scenario']}: {result['table']['decisions']} decisions")
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    from shine_jax import atomic

    atomic.write_with(path, lambda f: fig.savefig(f, format="png", dpi=120), binary=True)
    plt.close(fig)


def _run_oracle(held, scenarios, tree, keys, *, result: dict, out, progress: bool, log) -> None:
    """The oracle planner and the planner's own run on the same episodes, in chunks of
    branches.oracle_chunk episodes; after each chunk result["headroom"] holds the episodes so
    far ("episodes_done") and DIR/branches.json is rewritten, so a run cut short keeps them."""
    import time

    from shine_lab import oracle_planner
    from shine_sim.evaluation import metrics

    cfg = tree.branches
    n = int(keys.shape[0])
    batch = oracle_planner.oracle_batch(held, tree.env, config=cfg)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="episode", desc="oracle planner")
    t0, parts, own = time.time(), [], []
    take = lambda tree_, ix: jax.tree.map(lambda x: x[ix], tree_)
    for idx, real in oracle_planner.chunks(n, cfg.oracle_chunk):
        best = batch(take(scenarios, idx), keys[idx])
        mine = env_lib.run_batch(held, take(scenarios, idx), tree.env, keys=keys[idx])
        parts.append(jax.tree.map(lambda x, real=real: np.asarray(x)[:real], best))
        own.append(np.asarray(mine.reached_goal)[:real])
        merged = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
        room = oracle_planner.headroom(merged, np.concatenate(own), name=tree.planner.kind)
        room["episodes_done"] = int(merged.reached.shape[0])
        result["headroom"] = room
        result["run"]["timing"]["oracle_s"] = round(time.time() - t0, 2)
        metrics.write_json(result, out / "branches.json")
        if bar is not None:
            bar.update(real)
        else:
            log(f"oracle planner: {room['episodes_done']} / {n} episodes, "
                f"{time.time() - t0:.0f} s")
    if bar is not None:
        bar.close()


def run(tree, *, out, weights: str | None = None, progress: bool = True, log=print,
        oracle: bool = False) -> dict:
    """`shine branches` on a resolved config tree (its scenario, episodes, seed, env, planner
    and branches sections): decisions along the episodes, every class's branch, the closed-loop
    Table I; oracle: also the oracle planner (shine_lab.oracle_planner) on the same episodes
    against the planner's own, the headroom. Writes DIR/branches.json (with the tree),
    branches.md and branches.png."""
    import time
    from pathlib import Path

    from shine_jax import atomic, overrides
    from shine_sim import provenance
    from shine_sim.evaluation import bench, metrics
    from shine_sim.scenarios import episode_keys

    out = Path(out)
    cfg = tree.branches
    kind = tree.planner.kind
    held = Held(bench.make_planner(kind, tree.planner, weights=weights))
    scenarios = env_lib.make_scenarios(tree.scenario, tree.seed, tree.episodes, tree.pedestrians,
                                       layout=tree.layout)
    keys = jax.random.split(jax.random.fold_in(episode_keys(tree.seed, 1)[0], 1), tree.episodes)
    t0 = time.time()
    decisions = jax.tree.map(np.asarray, collect(held, scenarios, tree.env, keys, config=cfg))
    t_collect = time.time() - t0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(np.prod(decisions.valid.shape)), unit="branch", desc="branches")
    t0, timing = time.time(), {}
    outcomes = run_branches(held, scenarios, tree.env, decisions, config=cfg, progress=bar,
                            timing=timing)
    t_branches = time.time() - t0
    t_run = max(t_branches - timing["compile_s"], 1e-9)
    if bar is not None:
        bar.close()
    n_branches = int(np.prod(decisions.valid.shape))  # every slot runs, a masked one too
    n_valid = int(np.sum(decisions.valid & decisions.running[..., None]))  # feasible, running
    table = summarize(decisions, outcomes, config=cfg, kind=kind, seed=tree.seed)
    result = {"table": table, "config": overrides.to_dict(tree),
              "run": {"planner": kind, "episodes": tree.episodes,
                      "commit": provenance.commit(),
                      "device": jax.devices()[0].device_kind, "weights": weights,
                      "branches": n_branches, "valid_branches": n_valid,
                      "timing": {"collect_s": round(t_collect, 2),
                                 "branches_s": round(t_branches, 2),
                                 "branches_compile_s": round(timing["compile_s"], 2),
                                 "branches_per_minute": round(60 * n_branches / t_branches, 1),
                                 "branches_per_minute_compiled": round(
                                     60 * n_branches / t_run, 1),
                                 "valid_branches_per_minute_compiled": round(
                                     60 * n_valid / t_run, 1)}}}
    out.mkdir(parents=True, exist_ok=True)
    metrics.write_json(result, out / "branches.json")  # the table, before the oracle's hours
    if oracle:
        _run_oracle(held, scenarios, tree, keys, result=result, out=out, progress=progress,
                    log=log)
    metrics.write_json(result, out / "branches.json")
    text = markdown(result)
    atomic.write_text(out / "branches.md", text)
    figure(result, out / "branches.png")
    log(text)
    log(f"wrote {out}/branches.json, branches.md and branches.png")
    return result
