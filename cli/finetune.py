"""`shine finetune`: the SHINE cost trained on closed-loop outcomes (shine_lab.finetune)."""

from __future__ import annotations

import argparse
import sys

from shine_cli import options
from shine_cli.options import positive_int
from shine_cli.train import SCENES
from shine_jax import overrides

#: `--quick`: a smoke run (--set applies on top).
QUICK = {"episodes": 2, "branches.decisions": 3, "branches.horizon": 1.0, "finetune.rounds": 1,
         "finetune.steps": 5, "finetune.batch_size": 4, "finetune.imitation_problems": 0}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "finetune", help="train the SHINE cost on closed-loop outcomes (counterfactual branches)",
        description="Starts from the shipped imitation weights (or --weights). Each of "
        "finetune.rounds rounds runs episodes of the scenario with the current network (the "
        "planner `shine export` ships), branches every class of the sampled replans "
        "(`shine branches`), labels each decision that matters with its oracle-equivalent "
        "classes, adds it to the aggregate and takes finetune.steps Adam steps on the "
        "closed-loop term (-log of the softmax probability of the oracle-equivalent classes) "
        "plus finetune.imitation_weight x the imitation loss on finetune.imitation_problems "
        "ETH/UCY training problems (needs the data; 0: none; their candidates are built "
        "train.candidate_chunk problems per compiled call: on a CPU with little memory "
        "--set train.candidate_chunk=32, about 3.6 GB instead of about 23 GB at 256). "
        "Writes DIR/shine_finetuned.msgpack after every round (its meta and DIR/finetune.json "
        "say finished: false until the last) "
        "(run it: shine bench --weights DIR/shine_finetuned.msgpack) and DIR/finetune.json; "
        "with --fold SCENE, DIR/SCENE.msgpack and DIR/SCENE.finetune.json, so that the five "
        "folds in one DIR are a Table I checkpoint directory (shine evaluate-prediction "
        "--checkpoint-dir DIR).")
    p.add_argument("--scenario", help="scenario family (the tree's `scenario`; generated "
                   "families)")
    p.add_argument("--episodes", type=positive_int, help="episodes per round (the tree's "
                   "`episodes`)")
    p.add_argument("--rounds", type=positive_int, help="finetune.rounds")
    p.add_argument("--steps", type=positive_int, help="finetune.steps")
    p.add_argument("--seed", type=int, help="seed (the tree's `seed`)")
    p.add_argument("--weights", help="the imitation checkpoint to start from (default: the "
                   "shipped all-scene one)")
    p.add_argument("--fold", choices=SCENES, metavar="SCENE", help="fine-tune the Table I fold "
                   "that never saw SCENE: start from its shipped weights (unless --weights) and "
                   "draw the imitation problems from the other scenes only (one of "
                   f"{', '.join(SCENES)})")
    p.add_argument("--data-dir", metavar="D", help="ETH/UCY directory for the imitation term "
                   "(default: $SHINE_DATA)")
    p.add_argument("--imitation", metavar="FILE", help="the imitation term's problems and "
                   "candidates from an earlier run's DIR/imitation.npz (DIR/SCENE.imitation.npz "
                   "with --fold; every run writes one; refused in one line when it was made for "
                   "another problem count, seed, fold or label kind): skips building them, e.g. "
                   "build them on a CPU and carry the file to a GPU machine")
    p.add_argument("--quick", action="store_true", help="a tiny smoke run (2 episodes, one "
                   "round of 5 steps, no imitation term; --set on top)")
    p.add_argument("--out", default="out/finetune", help="output directory")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from shine_cli import config
    from shine_jax import checkpoint, overrides
    from shine_lab import finetune
    from shine_sim import registry
    from shine_sim.evaluation import metrics

    values = options.flag_values({
        "scenario": args.scenario, "episodes": args.episodes, "seed": args.seed,
        "finetune.rounds": args.rounds, "finetune.steps": args.steps,
        "planner.kind": "shine"}, QUICK if args.quick else None)
    tree = config.resolve(args, config.shipped_base(), values=values)
    if registry.family(tree.scenario).source == "recordings":
        raise overrides.ConfigError(f"shine finetune runs the generated families; "
                                    f"{tree.scenario!r} is built from recordings")
    start = args.fold or "all"
    params, _, start_meta = (checkpoint.load(args.weights) if args.weights
                             else checkpoint.load_shipped(start))
    if args.fold and start_meta.get("test_scene") != args.fold:
        raise checkpoint.CheckpointError(
            f"--fold {args.fold}: {args.weights} was trained with test scene "
            f"{start_meta.get('test_scene')!r}, not a clean leave-one-out of {args.fold}")
    imitation = None
    out = Path(args.out)
    if tree.finetune.imitation_problems > 0 and tree.finetune.imitation_weight > 0:
        n = tree.finetune.imitation_problems
        expect = finetune.imitation_meta(n, seed=tree.finetune.seed, config=tree.train,
                                         held_out=args.fold)
        if args.imitation:
            imitation = finetune.load_imitation(args.imitation, expect=expect)
            print(f"imitation term: {len(imitation[1]['valid'])} usable of {n} ETH/UCY problems "
                  f"from {args.imitation}", flush=True)
        else:
            print(f"imitation term: candidates for {n} ETH/UCY problems"
                  f"{f' (without {args.fold})' if args.fold else ''}", flush=True)
            imitation = finetune.imitation_data(n, seed=tree.finetune.seed,
                                                data_dir=args.data_dir,
                                                progress=sys.stderr.isatty(), config=tree.train,
                                                held_out=args.fold)
            name = f"{args.fold}.imitation.npz" if args.fold else "imitation.npz"
            written = finetune.save_imitation(out / name, imitation, meta=expect)
            print(f"wrote {written} (reuse it: --imitation {written})", flush=True)
    elif args.imitation:
        raise overrides.ConfigError("--imitation: this run has no imitation term "
                                    "(finetune.imitation_problems or imitation_weight is 0)")
    # The data lineage of the starting weights (which scene they never saw, on which
    # candidates), so that a fine-tuned fold is still a clean leave-one-out for Table I.
    lineage = {k: start_meta[k] for k in ("test_scene", "train_files", "candidates",
                                          "candidate_config") if k in start_meta}
    name = args.fold or "shine_finetuned"
    json_name = f"{args.fold}.finetune.json" if args.fold else "finetune.json"

    def save(params, report, *, finished: bool):
        meta = {**lineage, "finetuned_from": args.weights or f"shipped {start}",
                "scenario": tree.scenario, "fold": args.fold, "report": report,
                "finished": finished}
        checkpoint.save(out / f"{name}.msgpack", params, tree.planner.network, meta=meta)
        metrics.write_json({"report": report, "fold": args.fold, "finished": finished,
                            "config": overrides.to_dict(tree)}, out / json_name)

    # every round's weights are written as it ends (finished: false until the last), so that
    # a time limit leaves the last finished round
    params, report = finetune.finetune(
        tree, params=params, imitation=imitation, progress=sys.stderr.isatty(),
        on_round=lambda p, r: save(p, r, finished=False))
    save(params, report, finished=True)
    print(f"wrote {out}/{name}.msgpack and {json_name}")
    return 0
