"""Train the five leave-one-out folds per candidate generator on a GPU, then Table I for each.

    python -m benchmarks.train_folds --out DIR [--generators ours reference] [--parallel 5]
        [--scenes eth,hotel,univ,zara1,zara2] [--with-all] [--chunk 1024]
        [--len-errors-subset 1000] [--install reference] [--dry-run] [--set KEY=VALUE ...]
        [--config FILE] [--print-config] [-- EXTRA shine train FLAGS]

For each generator G and scene S: `shine train --test-scene S --candidates G --chunk C --set
train.candidate_buckets= --out DIR/G/S.msgpack` (plus every --set / --config given here, e.g.
--set train.epochs=10) (log in DIR/G/S.log), up to --parallel processes at once on the default
device (docs/history/benchmarks-2026-12.md, "Training recipe": six 256-sample folds shared
one H200 in 170 s; the
reference's 1000 samples cost about 4x in candidate planning). Then, per generator,
`shine evaluate-prediction --candidates G --checkpoint-dir DIR/G --chunk C --buckets
--len-errors-subset 1000 --out DIR/table1_G`, and the cross check
DIR/table1_reference_on_ours (the reference's candidate sets scored with the folds trained on
ours). --install G copies G's folds to the shipped locations (shine_jax/weights/reference/ for
"reference"; "ours" overwrites the shipped default folds, so it must be named explicitly).
DIR/train_folds.json records every command, its exit status, seconds and each fold's best
validation accuracy.

--dry-run prints the command lines and runs nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
GENERATORS = ("ours", "reference")


def train_command(scene: str | None, generator: str, out: Path, *, chunk: int,
                  epochs: int | None, extra: list[str]) -> list[str]:
    """shine train for one fold (scene None: the all-scene model) of one generator."""
    which = ["--all"] if scene is None else ["--test-scene", scene]
    cmd = [sys.executable, "-m", "shine_cli", "train", *which, "--candidates", generator,
           "--chunk", str(chunk), "--set", "train.candidate_buckets=", "--out", str(out)]
    return cmd + (["--set", f"train.epochs={epochs}"] if epochs else []) + extra


def table_command(generator: str, checkpoint_dir: Path, out: Path, scenes, *, chunk: int,
                  hard_subset: int) -> list[str]:
    """shine evaluate-prediction of one generator's candidate sets with a folder of folds."""
    return [sys.executable, "-m", "shine_cli", "evaluate-prediction", "--scenes",
            ",".join(scenes), "--candidates", generator, "--checkpoint-dir", str(checkpoint_dir),
            "--chunk", str(chunk), "--buckets", "--len-errors-subset", str(hard_subset),
            "--out", str(out)]


def _run_all(jobs: list[tuple[str, list[str], Path]], parallel: int, log=print) -> dict:
    """Run (name, command, log file) jobs, at most `parallel` at once. {name: {rc, seconds}}."""
    pending, running, done = list(jobs), {}, {}
    while pending or running:
        while pending and len(running) < parallel:
            name, cmd, log_path = pending.pop(0)
            log_path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(log_path, "w")  # noqa: SIM115 (closed when the process ends)
            proc = subprocess.Popen(cmd, stdout=handle, stderr=subprocess.STDOUT,
                                    env={**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"})
            running[name] = (proc, handle, time.time(), cmd)
            log(f"started {name}: {shlex.join(cmd)}")
        for name, (proc, handle, t0, cmd) in list(running.items()):
            if proc.poll() is not None:
                handle.close()
                done[name] = {"command": shlex.join(cmd), "rc": proc.returncode,
                              "seconds": round(time.time() - t0, 1)}
                log(f"finished {name}: rc {proc.returncode}, {done[name]['seconds']:.0f} s")
                del running[name]
        time.sleep(2)
    return done


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.train_folds", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--generators", nargs="+", choices=GENERATORS, default=list(GENERATORS))
    parser.add_argument("--scenes", default=",".join(SCENES), help="comma-separated test scenes")
    parser.add_argument("--with-all", action="store_true", help="also the all-scene model")
    parser.add_argument("--parallel", type=int, default=5, help="training processes at once "
                        "(default %(default)s; 1 for sequential)")
    parser.add_argument("--chunk", type=int, default=1024, help="problems per jitted candidate "
                        "batch (default %(default)s)")
    parser.add_argument("--len-errors-subset", "--hard-subset", dest="hard_subset", type=int,
                        default=1000, help="Table I subset of J_len's errors: its size per "
                        "scene (default %(default)s; --hard-subset: the old name)")
    parser.add_argument("--install", nargs="*", choices=GENERATORS, default=[],
                        help="copy these generators' folds to the shipped weights")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    add_config_arguments(parser)  # passed on to every `shine train`
    args, extra = parser.parse_known_args(argv)
    extra = [e for e in extra if e != "--"]
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())
    extra = [*(x for s in args.set for x in ("--set", s)),
             *(x for f in args.config_files for x in ("--config", f)), *extra]
    args.epochs = None
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    bad = [s for s in scenes if s not in SCENES]
    if bad or args.parallel < 1:
        parser.error(f"unknown scene(s) {', '.join(bad)}" if bad else "--parallel must be >= 1")

    folds: list[str | None] = [*scenes, *([None] if args.with_all else [])]
    train_jobs = []
    for g in args.generators:
        for s in folds:
            name = s or "all"
            out = args.out / g / f"{name}.msgpack"
            train_jobs.append((f"train {g} {name}", train_command(
                s, g, out, chunk=args.chunk, epochs=args.epochs, extra=extra),
                args.out / g / f"{name}.log"))
    table_jobs = [(f"table1 {g}", table_command(g, args.out / g, args.out / f"table1_{g}",
                                                 scenes, chunk=args.chunk,
                                                 hard_subset=args.hard_subset),
                   args.out / f"table1_{g}.log") for g in args.generators]
    if set(GENERATORS) <= set(args.generators):
        table_jobs.append(("table1 reference on ours", table_command(
            "reference", args.out / "ours", args.out / "table1_reference_on_ours", scenes,
            chunk=args.chunk, hard_subset=args.hard_subset),
            args.out / "table1_reference_on_ours.log"))
    if args.dry_run:
        for name, cmd, _ in train_jobs + table_jobs:
            print(f"# {name}\n{shlex.join(cmd)}")
        return 0

    args.out.mkdir(parents=True, exist_ok=True)
    report = {"config": config_dict(tree), "train": _run_all(train_jobs, args.parallel)}
    report["table1"] = _run_all(table_jobs, 1)
    from shine_jax import checkpoint

    report["folds"] = {}
    for g in args.generators:
        for s in folds:
            path = args.out / g / f"{s or 'all'}.msgpack"
            if path.is_file():
                meta = checkpoint.load(path)[2]
                report["folds"][f"{g}/{s or 'all'}"] = {
                    k: meta.get(k) for k in ("val_accuracy", "best_epoch", "seconds", "device",
                                             "candidates", "n_train")}
    for g in args.install:
        for s in folds:
            src = args.out / g / f"{s or 'all'}.msgpack"
            if src.is_file():
                dest = checkpoint.shipped_path(s or "all", g)
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dest)
                print(f"installed {src} -> {dest}")
    (args.out / "train_folds.json").write_text(json.dumps(report, indent=2) + "\n")
    failed = [n for part in ("train", "table1") for n, r in report[part].items() if r["rc"]]
    print(f"wrote {args.out / 'train_folds.json'}" + (f"; failed: {', '.join(failed)}"
                                                      if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
