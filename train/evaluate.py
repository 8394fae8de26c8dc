"""Table I: accuracy of homology-class prediction, leave-one-out over the five ETH/UCY scenes.

For each test scene: every full-window problem (8 history, 12 future observations) gets one
candidate set from the guidance planner (fixed key; generator "ours" or "reference",
shine_train.candidates.CandidateConfig); problems with more than one valid class are counted,
the same
problems for every row. Each cost (J_len, J_acc, J_mix and the network J_theta of the fold that
never saw the scene) picks its lowest-cost candidate on the same candidate sets (exact ties: the
first index); the pick is correct when its label is the lowest among the candidates (the human's
own class when the planner found it, as it does for nearly all problems; `human_class_found`
reports how often).

Extra rows (not in the paper):
- H0_rule: the candidate whose H is 0 for every present pedestrian (the straight line's class)
  where there is one, else the shortest.
- J_theta_hard: J_theta on the "hard" problems, those where the shortest candidate is not the
  human's class (J_len scores 0 there by definition); with its 95 % Wilson interval and n_hard.
- confusion_hard: on the hard problems, the human's H pattern ("H = 0", "one flip": one present
  pedestrian with H != 0, "more") against the pattern of the network's pick and of the shortest.
- hard_subset (with hard_subset=N): every row again on up to N random hard problems of the scene.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from shine_jax import atomic, checkpoint
from shine_sim import stats
from shine_train import candidates as cand
from shine_train import eth_ucy, fit

PAPER = {
    "eth": {"J_len": 0.770, "J_acc": 0.623, "J_mix": 0.730, "J_theta": 0.984},
    "hotel": {"J_len": 0.808, "J_acc": 0.617, "J_mix": 0.797, "J_theta": 0.951},
    "univ": {"J_len": 0.730, "J_acc": 0.625, "J_mix": 0.729, "J_theta": 0.942},
    "zara1": {"J_len": 0.786, "J_acc": 0.516, "J_mix": 0.779, "J_theta": 0.955},
    "zara2": {"J_len": 0.767, "J_acc": 0.645, "J_mix": 0.758, "J_theta": 0.925},
    "avg": {"J_len": 0.772, "J_acc": 0.605, "J_mix": 0.759, "J_theta": 0.951},
}
COSTS = ("J_len", "J_acc", "J_mix", "J_theta")
#: Rows of table1.json per scene, besides "n_hard" and "n" (a public contract).
ROWS = (*COSTS, "H0_rule", "J_theta_hard")
#: H patterns of a class against the straight line's: how many present pedestrians have H != 0.
PATTERNS = ("H = 0", "one flip", "more")
_NOT_H0 = 1e6  # m added to the length of candidates that are not the H = 0 class


def wilson(k: int, n: int) -> list[float] | None:
    """95 % Wilson score interval [lo, hi] of the rate k / n (shine_sim.stats); None when
    n = 0 (JSON-able)."""
    return list(stats.wilson_interval(k, n)) if n > 0 else None


def h_pattern(h: np.ndarray, neighbour_mask: np.ndarray) -> np.ndarray:
    """Pattern index (...) into PATTERNS of H vectors h (..., M) with present pedestrians
    neighbour_mask (broadcastable to h): 0 all H = 0, 1 one H != 0, 2 more."""
    flips = np.sum((np.abs(h) > 0.5) & neighbour_mask, axis=-1)
    return np.minimum(flips, 2)


def h0_rule_cost(c: cand.Candidates, neighbour_mask: np.ndarray) -> np.ndarray:
    """H0_rule's cost (B, K): J_len, plus _NOT_H0 for candidates not in the H = 0 class (so the
    H = 0 candidate wins where there is one, the shortest otherwise). neighbour_mask (B, M)."""
    h0 = h_pattern(c.h, neighbour_mask[:, None, :]) == 0
    return c.length + np.where(h0, 0.0, _NOT_H0)


def _confusion(rows: np.ndarray, cols: np.ndarray) -> list[list[int]]:
    out = np.zeros((len(PATTERNS), len(PATTERNS)), np.int64)
    np.add.at(out, (rows, cols), 1)
    return out.tolist()


def score(c: cand.Candidates, neighbour_mask: np.ndarray, theta: np.ndarray, *,
          hard_subset: int | None = None, seed: int = 0) -> dict:
    """Table I rows of one scene from its candidate sets c (B problems, K slots), neighbour_mask
    (B, M) and the network's costs theta (B, K).

    Returns {J_len, J_acc, J_mix, J_theta, H0_rule: accuracy over the n counted problems (more
    than one valid class), J_theta_hard (None when n_hard = 0), J_theta_hard_ci, n_hard, n,
    confusion_hard, J_theta_hard_picked_shortest}, plus "hard_subset" (the same rows on up to
    hard_subset random hard problems, drawn with seed) when hard_subset is given.
    """
    costs = {"J_len": c.length, "J_acc": c.acceleration, "J_mix": c.length + c.acceleration,
             "J_theta": theta, "H0_rule": h0_rule_cost(c, neighbour_mask)}
    correct = {}
    for name, cost in costs.items():
        correct[name], counted = fit.accuracy(cost, c.labels, c.valid)
    picks = {name: np.argmin(np.where(c.valid, costs[name], np.inf), -1)
             for name in ("J_len", "J_theta")}
    hard = counted & ~correct["J_len"]
    human = h_pattern(c.human_h, neighbour_mask)
    picked = {name: h_pattern(np.take_along_axis(c.h, i[:, None, None], 1)[:, 0], neighbour_mask)
              for name, i in picks.items()}
    same_pick = picks["J_theta"] == picks["J_len"]

    def rows(counted, hard) -> dict:
        n, n_hard = int(counted.sum()), int(hard.sum())
        out = {name: float(correct[name][counted].mean()) if n else None for name in costs}
        k = int(correct["J_theta"][hard].sum())
        out.update({
            "J_theta_hard": k / n_hard if n_hard else None, "J_theta_hard_ci": wilson(k, n_hard),
            "n_hard": n_hard, "n": n,
            "J_theta_hard_picked_shortest": float(same_pick[hard].mean()) if n_hard else None,
            "confusion_hard": {"rows": "human", "labels": list(PATTERNS),
                               "network": _confusion(human[hard], picked["J_theta"][hard]),
                               "shortest": _confusion(human[hard], picked["J_len"][hard])},
        })
        return out

    out = rows(counted, hard)
    if hard_subset is not None:
        pool = np.flatnonzero(hard)
        pick = np.random.default_rng(seed).choice(pool, min(hard_subset, len(pool)),
                                                  replace=False)
        sub = np.zeros_like(hard)
        sub[pick] = True
        out["hard_subset"] = rows(sub, sub)
    return out


def evaluate_scene(scene: str, params, net_config, *, data_dir=None,
                   max_samples: int | None = None, seed: int = 0,
                   candidates: cand.CandidateConfig | None = None, guidance_config=None,
                   progress: bool = False, chunk: int | None = None,
                   buckets: tuple[int, ...] | None = None, hard_subset: int | None = None) -> dict:
    """One Table I column (see score) plus n_samples (= n), n_problems, human_class_found and
    seconds. candidates: the generator (default ours); guidance_config: its guidance config
    (default candidates.guidance()). chunk / buckets: candidate batch shape (default: 256
    problems per call and cand.BUCKETS; 64 and a single shape for runs of at most 256 problems)."""
    t0 = time.time()
    split = eth_ucy.leave_one_out(scene)
    p = fit.load_problems(split.test, data_dir, max_samples, seed)
    small = len(p) <= 256  # small runs: one compiled shape instead of one per bucket
    chunk = chunk or (64 if small else 256)
    buckets = buckets if buckets is not None else (() if small else cand.BUCKETS)
    c = cand.generate(jax.random.PRNGKey(seed), p, guidance_config, candidates=candidates,
                      chunk=chunk, progress=progress, buckets=buckets)
    theta = fit.predict(params, p, c, net_config)
    row = score(c, p.neighbour_mask, theta, hard_subset=hard_subset, seed=seed)
    best = np.min(np.where(c.valid, c.labels, np.inf), -1)
    row["n_samples"] = row["n"]
    row["n_problems"] = len(p)
    row["human_class_found"] = float(np.mean(best[c.valid.any(-1)] == 0)) if len(p) else 0.0
    row["seconds"] = round(time.time() - t0, 1)
    return row


def _average(rows: list[dict]) -> dict:
    """Mean of each row over scenes (skipping None), n and n_hard summed, J_theta_hard pooled."""
    out = {}
    for name in ROWS:
        vals = [r[name] for r in rows if r.get(name) is not None]
        out[name] = float(np.mean(vals)) if vals else None
    out["n"] = out["n_samples"] = int(sum(r["n"] for r in rows))
    out["n_hard"] = n_hard = int(sum(r["n_hard"] for r in rows))
    k = int(round(sum((r["J_theta_hard"] or 0.0) * r["n_hard"] for r in rows)))
    out["J_theta_hard_pooled"] = k / n_hard if n_hard else None
    out["J_theta_hard_ci"] = wilson(k, n_hard)
    return out


def scene_keys(result: dict) -> list[str]:
    """The scene columns of a Table I result (and "avg"), in table order."""
    return [k for k in (*eth_ucy.SCENES, "avg") if k in result]


def table(scenes, checkpoints: dict, *, data_dir=None, max_samples=None, seed=0,
          candidates: cand.CandidateConfig | None = None, guidance_config=None,
          hard_subset: int | None = None, progress=False, log=print, chunk=None,
          buckets=None) -> dict:
    """{"candidates": generator name, "candidate_config", "weights": {scene: generator that
    trained the fold}, scene: {J_len, ..., n_hard, n, ...}, "avg": {...}}."""
    candidates = candidates or cand.CandidateConfig.ours()
    out = {"candidates": candidates.name, "candidate_config": dataclasses.asdict(candidates),
           "guidance": dataclasses.asdict(guidance_config or candidates.guidance()),
           "weights": {}}
    for scene in scenes:
        params, net_config, meta = checkpoints[scene]
        if meta.get("test_scene") != scene:
            raise ValueError(f"checkpoint for {scene} was trained with test scene "
                             f"{meta.get('test_scene')!r}: not a clean leave-one-out")
        out["weights"][scene] = checkpoint.generator(meta)
        out[scene] = evaluate_scene(scene, params, net_config, data_dir=data_dir,
                                    max_samples=max_samples, seed=seed, candidates=candidates,
                                    guidance_config=guidance_config, progress=progress,
                                    chunk=chunk, buckets=buckets, hard_subset=hard_subset)
        log(f"{scene}: " + ", ".join(f"{k} {_fmt(out[scene][k])}" for k in ROWS)
            + f" ({out[scene]['n_hard']} hard of {out[scene]['n']} counted, "
            f"{out[scene]['seconds']:.0f} s)")
    out["avg"] = _average([out[s] for s in scenes])
    if hard_subset is not None:
        out["avg"]["hard_subset"] = _average([out[s]["hard_subset"] for s in scenes])
    return out


def _fmt(x, ci=None) -> str:
    if x is None:
        return "-"
    text = f"{x:.3f}"
    return text + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")


def _rows_markdown(columns: dict, paper: bool) -> list[str]:
    lines = ["| row | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for name in ROWS:
        cells = []
        for scene, row in columns.items():
            value = row.get(name)
            if name == "J_theta_hard" and scene == "avg":
                value = row.get("J_theta_hard_pooled")
            text = _fmt(value, row.get("J_theta_hard_ci") if name == "J_theta_hard" else None)
            ref = PAPER.get(scene, {}).get(name) if paper else None
            cells.append(text + (f" ({ref:.3f})" if ref is not None else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| n_hard | " + " | ".join(str(r["n_hard"]) for r in columns.values()) + " |")
    lines.append("| n (counted) | " + " | ".join(str(r["n"]) for r in columns.values()) + " |")
    return lines


def markdown(result: dict) -> str:
    """Table I as markdown, ours beside the paper's; the hard subset and, where J_theta_hard is
    below 0.5, the confusion of H patterns on the hard problems."""
    keys = scene_keys(result)
    columns = {k: result[k] for k in keys}
    weights = sorted(set(result.get("weights", {}).values())) or ["?"]
    lines = [f"Candidates: {result.get('candidates', 'ours')} (docs/reference_quirks.md); "
             f"J_theta: folds trained on {', '.join(weights)} candidates.", ""]
    lines += _rows_markdown(columns, paper=True)
    lines += ["", "Ours, the paper's value in parentheses. Every row counts the same problems "
              "(more than one class). H0_rule: the H = 0 class where present, else the shortest. "
              "J_theta_hard: J_theta where the shortest candidate is not the human's class (J_len "
              "scores 0 there), 95 % Wilson interval; avg: pooled over scenes."]
    subsets = {k: r["hard_subset"] for k, r in columns.items() if "hard_subset" in r}
    if subsets:
        lines += ["", "Hard subset: the same rows on up to the requested number of random hard "
                  "problems per scene.", ""]
        lines += _rows_markdown(subsets, paper=False)
    low = [k for k in keys if k != "avg" and result[k].get("J_theta_hard") is not None
           and result[k]["J_theta_hard"] < 0.5]
    for scene in low:
        conf = result[scene]["confusion_hard"]
        lines += ["", f"{scene}: hard problems (J_theta_hard {_fmt(result[scene]['J_theta_hard'])}"
                  f", n_hard {result[scene]['n_hard']}), the human's H pattern (rows) against the "
                  "network's pick / the shortest candidate's (columns).", "",
                  "| human \\ picked | " + " | ".join(PATTERNS) + " |",
                  "|---" * (len(PATTERNS) + 1) + "|"]
        for i, label in enumerate(PATTERNS):
            cells = [f"{conf['network'][i][j]} / {conf['shortest'][i][j]}"
                     for j in range(len(PATTERNS))]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write(result: dict, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    js, md = out_dir / "table1.json", out_dir / "table1.md"
    atomic.write_text(js, json.dumps(result, indent=2) + "\n")
    atomic.write_text(md, "# Table I: homology-class prediction accuracy\n\n" + markdown(result))
    return js, md


def load_checkpoints(scenes, checkpoint_dir=None, *, weights: str | None = None) -> dict:
    """Fold checkpoints: from checkpoint_dir/<scene>.msgpack, else the shipped ones trained on
    the candidates of generator `weights` ("ours" or "reference"; None: "ours")."""
    out = {}
    for scene in scenes:
        if checkpoint_dir:
            out[scene] = checkpoint.load(Path(checkpoint_dir) / f"{scene}.msgpack")
        else:
            out[scene] = checkpoint.load_shipped(scene, weights or "ours")
    return out


def shipped_weights_for(scenes, candidates: str, log=None) -> str:
    """The shipped weight set to evaluate generator `candidates` with: its own where every fold
    is shipped, else "ours" (noted through log, default stderr)."""
    if candidates == "ours" or all(checkpoint.shipped_path(s, candidates).is_file()
                                   for s in scenes):
        return candidates
    note = log or (lambda text: print(text, file=sys.stderr))
    note(f"note: no shipped {candidates}-candidate weights yet; J_theta uses the shipped 'ours' "
         "folds")
    return "ours"
