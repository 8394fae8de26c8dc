"""Which of the reference's candidate-set quirks moves Table I's J_len, one switch at a time.

    python -m benchmarks.candidate_ablation --out DIR [--scenes eth,hotel,univ,zara1,zara2]
        [--max-problems N] [--settings LIST] [--seed S]

Settings (shine_train.candidates.CandidateConfig; docs/reference_quirks.md): "ours" (the
default generator), each switch alone on top of ours (longest_first, start_at_rest,
no_direct = direct_and_bridges False, first_goal = the goal rule "first", equal_goal_costs,
push_out = the start and goal push-outs), the reference's goal handling as a pair
(equal_costs_first_goal: equal goal costs and the first goal; with our distance costs the two
goal rules differ only where the human's end is out of reach), and "reference" (every switch,
uniform samples only, 1000 samples). For every setting and scene (the whole test scene of its
leave-one-out split, or a random subset of --max-problems problems, the same problems for every
setting), one candidate set per problem (shine_train.candidates.generate, fixed key) scored
as Table I scores it (shine_train.evaluate.score) on the problems with more than one valid
class:

- J_len: accuracy of "take the shortest candidate", with its 95 % Wilson interval and n (the
  problems counted);
- n_len_errors: the problems where J_len is wrong (the subset Table I calls J_len's errors,
  "n_hard" in files from before the rename);
- multi_class: the share of all problems with at least two classes (n / problems, Wilson).

Pooled rows sum the counts over the scenes. Writes DIR/candidate_ablation.json (the git commit,
the settings, per-scene and pooled rows) and DIR/candidate_ablation.md (the table, also printed).
Needs the ETH/UCY data (--data-dir or $SHINE_DATA).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from shine_cli.options import positive_int
from shine_train.eth_ucy import SCENES

#: Each setting's CandidateConfig fields on top of ours ("reference": the reference preset).
SWITCHES = {
    "ours": {},
    "longest_first": {"longest_first": True},
    "start_at_rest": {"start_at_rest": True},
    "no_direct": {"direct_and_bridges": False},
    "first_goal": {"first_goal": True},
    "equal_goal_costs": {"equal_goal_costs": True},
    "push_out": {"push_out": True},
    "equal_costs_first_goal": {"equal_goal_costs": True, "first_goal": True},
    "reference": None,
}
#: Keys of every row of candidate_ablation.json (per scene and pooled).
ROW_FIELDS = ("setting", "scene", "J_len", "J_len_ci", "n", "n_len_errors", "problems",
              "multi_class", "multi_class_ci", "mean_classes", "seconds")


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a bad flag or value reported on one line (exit 2, no usage block)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _names(allowed, kind):
    def parse(text: str) -> list[str]:
        names = [s.strip() for s in text.split(",") if s.strip()]
        bad = [s for s in names if s not in allowed]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"unknown {kind} {', '.join(bad) or repr(text)}; "
                                             f"choose from {','.join(allowed)}")
        return names
    return parse


def setting_config(name: str):
    """The CandidateConfig of setting `name` (SWITCHES), named after it."""
    from shine_train.candidates import CandidateConfig

    if SWITCHES[name] is None:
        return CandidateConfig.reference()
    return dataclasses.replace(CandidateConfig.ours(), name=name, **SWITCHES[name])


def row(setting: str, scene: str, c, neighbour_mask, seconds: float = 0.0) -> dict:
    """One ablation row (ROW_FIELDS) from candidate sets c (shine_train.candidates.Candidates,
    B problems) and neighbour_mask (B, M): Table I's J_len on the counted problems
    (shine_train.evaluate.score; the network's cost is unused here)."""
    import numpy as np

    from shine_train import evaluate

    scored = evaluate.score(c, neighbour_mask, c.length)
    n, n_err, problems = scored["n"], scored["n_len_errors"], len(c.valid)
    classes = c.valid.sum(-1)
    return {"setting": setting, "scene": scene,
            "J_len": (n - n_err) / n if n else None, "J_len_ci": evaluate.wilson(n - n_err, n),
            "n": n, "n_len_errors": n_err, "problems": problems,
            "multi_class": n / problems if problems else None,
            "multi_class_ci": evaluate.wilson(n, problems),
            "mean_classes": float(np.mean(classes)) if problems else None,
            "seconds": round(seconds, 1)}


def pooled(setting: str, rows: list[dict]) -> dict:
    """The rows of one setting over several scenes, counts summed (scene "pooled")."""
    from shine_train import evaluate

    n = sum(r["n"] for r in rows)
    n_err = sum(r["n_len_errors"] for r in rows)
    problems = sum(r["problems"] for r in rows)
    classes = sum((r["mean_classes"] or 0.0) * r["problems"] for r in rows)
    return {"setting": setting, "scene": "pooled",
            "J_len": (n - n_err) / n if n else None, "J_len_ci": evaluate.wilson(n - n_err, n),
            "n": n, "n_len_errors": n_err, "problems": problems,
            "multi_class": n / problems if problems else None,
            "multi_class_ci": evaluate.wilson(n, problems),
            "mean_classes": classes / problems if problems else None,
            "seconds": round(sum(r["seconds"] for r in rows), 1)}


def _fmt(x, ci=None) -> str:
    if x is None:
        return "-"
    return f"{x:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")


def markdown(result: dict) -> str:
    """The ablation as markdown: one table per scene column group (J_len [95 % Wilson] / n /
    n_len_errors / multi_class), a row per setting."""
    scenes = [*result["scenes"], "pooled"]
    lines = [f"Candidate ablation: {result['max_problems'] or 'all'} problems per scene "
             f"(seed {result['seed']}), commit {result['commit']}.", "",
             "| setting | scene | J_len [95 % Wilson] | n | n_len_errors | multi_class "
             "[95 % Wilson] | mean classes |", "|---|---|---|---|---|---|---|"]
    for scene in scenes:
        for r in (r for r in result["rows"] if r["scene"] == scene):
            lines.append(f"| {r['setting']} | {scene} | {_fmt(r['J_len'], r['J_len_ci'])} | "
                         f"{r['n']} | {r['n_len_errors']} | "
                         f"{_fmt(r['multi_class'], r['multi_class_ci'])} | "
                         f"{_fmt(r['mean_classes'])} |")
    lines += ["", "J_len: accuracy of the shortest candidate on the problems with more than one "
              "class (n of them); n_len_errors: those where it is not the human's class; "
              "multi_class: share of all problems with more than one class. pooled: counts "
              "summed over the scenes. Settings: ours, each switch alone on top of ours, the "
              "reference preset (docs/reference_quirks.md)."]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m benchmarks.candidate_ablation", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="writes DIR/candidate_ablation.json and DIR/candidate_ablation.md")
    p.add_argument("--scenes", type=_names(tuple(SCENES), "scene(s)"), default=list(SCENES),
                   metavar="LIST", help="comma-separated test scenes (default: all five)")
    p.add_argument("--settings", type=_names(tuple(SWITCHES), "setting(s)"),
                   default=list(SWITCHES), metavar="LIST",
                   help=f"comma-separated settings (default: all: {', '.join(SWITCHES)})")
    p.add_argument("--max-problems", type=positive_int, metavar="N",
                   help="a random subset of N problems per scene (default: every problem)")
    p.add_argument("--seed", type=int, default=0, help="problem subset and planning key "
                   "(default: %(default)s)")
    p.add_argument("--chunk", type=positive_int, default=64, metavar="N",
                   help="problems per jitted candidate batch (default: %(default)s)")
    p.add_argument("--data-dir", metavar="D", help="ETH/UCY directory (default: $SHINE_DATA)")
    return p


def run(args: argparse.Namespace, log=print) -> dict:
    """The ablation result (see the module docstring) for parsed arguments."""
    import jax

    from shine_sim import provenance
    from shine_train import candidates as cand
    from shine_train import eth_ucy, fit

    result = {"commit": provenance.commit(), "device": jax.devices()[0].device_kind,
              "scenes": args.scenes, "max_problems": args.max_problems, "seed": args.seed,
              "settings": {s: dataclasses.asdict(setting_config(s)) for s in args.settings},
              "rows": []}
    problems = {s: fit.load_problems(eth_ucy.leave_one_out(s).test, args.data_dir,
                                     args.max_problems, args.seed) for s in args.scenes}
    t_all = time.time()
    for setting in args.settings:
        config = setting_config(setting)
        rows = []
        for scene, p in problems.items():
            t0 = time.time()
            c = cand.generate(jax.random.PRNGKey(args.seed), p, candidates=config,
                              chunk=args.chunk, buckets=(cand.BUCKETS if len(p) > 256 else ()))
            rows.append(row(setting, scene, c, p.neighbour_mask, time.time() - t0))
            r = rows[-1]
            log(f"{setting} {scene}: J_len {_fmt(r['J_len'], r['J_len_ci'])}, n {r['n']}, "
                f"n_len_errors {r['n_len_errors']}, multi_class {_fmt(r['multi_class'])} "
                f"({r['seconds']:.0f} s)")
        result["rows"] += rows + [pooled(setting, rows)]
    result["seconds"] = round(time.time() - t_all, 1)
    return result


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from shine_train import eth_ucy

    root = eth_ucy.resolve_data_dir(args.data_dir)
    if not (root / "biwi_eth.txt").is_file():
        print(f"python -m benchmarks.candidate_ablation: error: ETH/UCY data not found in {root} "
              "(set --data-dir or SHINE_DATA)", file=sys.stderr)
        return 2
    result = run(args)
    from benchmarks.common import write_report
    from shine_jax.atomic import write_text

    write_report(args.out, "candidate_ablation.json", result)
    text = markdown(result)
    write_text(args.out / "candidate_ablation.md", "# Candidate ablation\n\n" + text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
