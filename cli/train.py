"""`shine train` and `shine evaluate-prediction`: the SHINE network and Table I."""

from __future__ import annotations

import argparse
import sys

from shine_cli.options import positive_int as _positive_int
from shine_jax import overrides
from shine_jax.errors import UserError

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")


def _scene_list(text: str) -> list[str]:
    scenes = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes:
        raise argparse.ArgumentTypeError(f"unknown scene(s) {', '.join(bad) or text!r}; "
                                         f"choose from {','.join(SCENES)}")
    return scenes


def _require_data_dir(data_dir) -> None:
    from shine_train import eth_ucy

    root = eth_ucy.resolve_data_dir(data_dir)
    if not root.is_dir():
        raise UserError(f"data directory {root} not found (set --data-dir or SHINE_DATA, or run "
                        "`shine data fetch`)")


#: `shine train --quick`: a tiny smoke run (train fields; --set applies on top).
QUICK = {"epochs": 1, "max_problems": 256, "max_val_problems": 128, "candidate_sets": 1,
         "candidate_chunk": 64, "candidate_buckets": ()}


def _offline_base(args: argparse.Namespace, quick: bool = False):
    """The tree training and evaluation start from: --candidates' generator (and --quick)."""
    import dataclasses

    from shine_cli import config
    from shine_train.candidates import CandidateConfig

    base = config.offline_base()
    base = dataclasses.replace(base, candidates=CandidateConfig.named(args.candidates))
    if quick:
        base = dataclasses.replace(base, train=dataclasses.replace(base.train, **QUICK))
    return base


def _train(args: argparse.Namespace) -> int:
    import dataclasses

    from shine_cli import config
    from shine_jax import checkpoint
    from shine_train import fit

    def quick_cap(tree):  # --quick validates on at most min(128, max_problems) problems
        train = tree.train
        if args.quick and train.max_val_problems == QUICK["max_val_problems"]:
            cap = min(QUICK["max_val_problems"], train.max_problems or QUICK["max_problems"])
            tree = dataclasses.replace(tree, train=dataclasses.replace(
                train, max_val_problems=cap))
        return tree

    tree = config.resolve(args, _offline_base(args, args.quick), adjust=quick_cap,
                          values={"train.seed": args.seed, "train.candidate_chunk": args.chunk})
    _require_data_dir(args.data_dir)
    scene = None if args.all else args.test_scene
    sub = "" if args.candidates == "ours" else f"{args.candidates}/"
    out = args.out or f"checkpoints/{sub}{scene or 'all'}.msgpack"
    generator = tree.candidates
    from shine_jax import sharding

    if args.distributed:
        sharding.initialize_distributed()
    params, meta = fit.train(scene, tree.train, args.data_dir,
                             guidance_config=generator.guidance(), candidates=generator,
                             progress=sys.stderr.isatty(),
                             device_list=sharding.devices(args.devices) if args.devices else None)
    from shine_jax.network import NetworkConfig

    path = checkpoint.save(out, params, NetworkConfig(), meta=meta)
    print(f"saved {path} (best val accuracy {meta['val_accuracy']:.3f} at epoch "
          f"{meta['best_epoch']}, {meta['seconds']:.0f} s on {meta['device']}, "
          f"{meta['candidates']} candidates)")
    return 0


def _evaluate_prediction(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_train import evaluate

    tree = config.resolve(args, _offline_base(args), values={"seed": args.seed})
    _require_data_dir(args.data_dir)
    weights = args.weights
    if weights is None and not args.checkpoint_dir:
        weights = evaluate.shipped_weights_for(args.scenes, args.candidates)
    ckpts = evaluate.load_checkpoints(args.scenes, args.checkpoint_dir, weights=weights)
    generator = tree.candidates
    result = evaluate.table(args.scenes, ckpts, data_dir=args.data_dir,
                            max_samples=args.max_samples, seed=tree.seed, candidates=generator,
                            guidance_config=generator.guidance(),
                            len_errors_subset=args.len_errors_subset,
                            progress=sys.stderr.isatty(), chunk=args.chunk,
                            buckets=None if args.buckets is None else tuple(args.buckets))
    result["config"] = config.config_dict(tree)
    js, md = evaluate.write(result, args.out)
    print(evaluate.markdown(result))
    print(f"wrote {js} and {md}")
    return 0


CANDIDATE_CHOICES = ("ours", "reference")  # == shine_jax.checkpoint.CANDIDATE_GENERATORS


def _add_candidate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--candidates", choices=CANDIDATE_CHOICES, default="ours",
                        help="candidate generator: ours, or the reference implementation's sets "
                        "(longest member first, from rest, no straight or bridge paths, equal "
                        "goal costs, 1000 uniform samples; docs/reference_quirks.md): the "
                        "preset of the candidates section, --set candidates.KEY on top "
                        "(default: %(default)s)")


def add_parser(sub) -> None:
    """Add this module's subcommands to the `shine` subparsers."""
    tr = sub.add_parser(
        "train", help="train the SHINE network on ETH/UCY (leave-one-out or all scenes)",
        description="Train the SHINE cost network with optax on planning problems from every "
        "ETH/UCY file outside the test scene (a clean leave-one-out: the test scene is never "
        "seen), with candidates from the guidance planner (--candidates: ours or the reference "
        "implementation's). Writes a checkpoint with its config and candidate generator.")
    which = tr.add_mutually_exclusive_group(required=True)
    which.add_argument("--test-scene", choices=SCENES, help="held-out scene of the fold")
    which.add_argument("--all", action="store_true", help="train on every scene (the deployment "
                       "model)")
    tr.add_argument("--data-dir", metavar="D", help="ETH/UCY directory (default: $SHINE_DATA)")
    tr.add_argument("--out", metavar="FILE", help="checkpoint path (default: "
                    "checkpoints/SCENE.msgpack, checkpoints/reference/SCENE.msgpack for "
                    "--candidates reference)")
    _add_candidate_arguments(tr)
    tr.add_argument("--chunk", type=_positive_int, metavar="N", help="problems per jitted "
                    "candidate batch: train.candidate_chunk (larger on a GPU)")
    tr.add_argument("--devices", type=_positive_int, metavar="N", help="split candidate "
                    "generation over the first N devices (default: one)")
    tr.add_argument("--distributed", action="store_true", help="multi-host: call "
                    "jax.distributed.initialize() first (cluster from the environment)")
    tr.add_argument("--seed", type=int, help="random seed: train.seed")
    tr.add_argument("--quick", action="store_true", help="a tiny smoke run (1 epoch, 256 "
                    "problems; --set on top)")
    overrides.add_arguments(tr)
    tr.set_defaults(func=_train)

    ev = sub.add_parser(
        "evaluate-prediction", help="Table I: homology-class prediction accuracy per scene",
        description="Evaluate J_len, J_acc, J_mix and the network J_theta on the same candidate "
        "sets of each test scene (full 8/12 windows, more than one class), each network being "
        "the fold that never saw that scene, beside the rules it must beat (the H = 0 class, the "
        "fewest flips) on every problem and on those where the human's class is not H = 0. "
        "Writes DIR/table1.json and DIR/table1.md and prints the table beside the paper's.")
    ev.add_argument("--scenes", type=_scene_list, default=list(SCENES), metavar="LIST",
                    help="comma-separated scenes (default: %(default)s)")
    ev.add_argument("--data-dir", metavar="D", help="ETH/UCY directory (default: $SHINE_DATA)")
    ev.add_argument("--out", metavar="DIR", default="out/table1", help="output directory "
                    "(default: %(default)s)")
    ckpt = ev.add_mutually_exclusive_group()
    ckpt.add_argument("--checkpoint-dir", metavar="D", help="fold checkpoints SCENE.msgpack "
                      "(default: the ones shipped in the package)")
    ckpt.add_argument("--weights", choices=CANDIDATE_CHOICES, help="shipped folds trained on "
                      "these candidates (default: those of --candidates where shipped, else "
                      "ours)")
    _add_candidate_arguments(ev)
    ev.add_argument("--len-errors-subset", "--hard-subset", type=_positive_int, metavar="N",
                    help="also every row on up to N random problems per scene where J_len errs "
                    "(the shortest candidate is not the human's class; --hard-subset: the old "
                    "name)")
    ev.add_argument("--max-samples", type=_positive_int, metavar="N", help="evaluate a random "
                    "subset of N problems per scene")
    ev.add_argument("--seed", type=int, help="candidate planning seed: seed")
    ev.add_argument("--chunk", type=_positive_int, metavar="N", help="problems per jitted "
                    "candidate batch: train.candidate_chunk")
    ev.add_argument("--buckets", type=_positive_int, nargs="*", metavar="M", help="neighbour-slot "
                    "capacities, one compilation each (default 8 16 32 80; none: one shape)")
    overrides.add_arguments(ev)
    ev.set_defaults(func=_evaluate_prediction)
