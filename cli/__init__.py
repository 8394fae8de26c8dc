"""The `shine` command line.

    shine data check [--data-dir D]          verify the ETH/UCY files (presence, SHA256, parsing)
    shine data fetch [--dest D] [--url-base URL]   download and verify them
    shine train --test-scene SCENE | --all [--candidates ours|reference]
                                              train the SHINE network (clean leave-one-out)
    shine evaluate-prediction [--scenes ...] [--candidates ours|reference]
                                              Table I: accuracy of every cost per scene
    shine bench [--scenario S] [--episodes E] [--planners LIST]   Tables II and III
    shine export | latency [--planner KIND]      the robot's planner step
    shine attack [--planner shine] [--episodes E] [--steps N] [--out DIR]
                                              crowds that make the planner collide

Every command that runs the planner, the simulator or training takes the same config options
(shine_cli.config; docs/config.md): --set KEY=VALUE (dotted keys into the one config tree,
repeatable), --config FILE (JSON or TOML, a partial tree or a result file with the tree under
"config") and --print-config; a bad key or value is one line naming the nearest keys, exit 2.

User errors print one line `shine: error: ...` to stderr and exit non-zero, without a traceback.
Heavy imports (jax, the planner) happen inside the subcommands, so `--help` is instant.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from shine_cli.options import positive_int as _positive_int
from shine_jax import overrides
from shine_jax.errors import ShineError, UserError
from shine_sim import registry


def _data_check(args: argparse.Namespace) -> int:
    from shine_train import eth_ucy

    root = eth_ucy.resolve_data_dir(args.data_dir)
    problems, counts = eth_ucy.check(root)
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print(f"shine: error: {len(problems)} problem(s) in {root}", file=sys.stderr)
        return 1
    summary = eth_ucy.scene_summary(root)
    print(f"{root}: all {len(counts)} files present, checksums match, "
          f"{sum(counts.values())} rows parse")
    print(f"{'scene':<8}{'rows':>8}{'frames':>8}{'tracks':>8}{'seconds':>9}")
    for scene, s in summary.items():
        print(f"{scene:<8}{s['rows']:>8}{s['frames']:>8}{s['tracks']:>8}{s['seconds']:>9.1f}")
    return 0


def _data_fetch(args: argparse.Namespace) -> int:
    from shine_train import eth_ucy, fetch

    dest = eth_ucy.resolve_data_dir(args.dest)
    status = fetch.fetch(dest, args.url_base, timeout=args.timeout,
                         show_progress=sys.stderr.isatty())
    kept = sum(v == "kept" for v in status.values())
    print(f"{dest}: {len(status) - kept} downloaded, {kept} already present; all verified")
    return 0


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


def _planner_list(text: str) -> list[str]:
    PLANNERS = registry.PLANNERS
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in PLANNERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown planner(s) {', '.join(bad) or text!r}; "
                                         f"choose from {','.join(PLANNERS)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"planner listed twice in {text!r}")
    return names


def _bench(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_jax import sharding
    from shine_sim.evaluation import bench

    if args.distributed:  # before anything starts a jax backend
        sharding.initialize_distributed()
    base = config.bench_base() if args.exact else config.shipped_base()
    tree = config.resolve(args, base, values={
        "scenario": args.scenario, "episodes": args.episodes, "seed": args.seed})
    replay = None
    if args.scenarios:
        from shine_lab import attack

        replay = (args.scenarios, attack.load_failures(args.scenarios),
                  attack.load_failure_keys(args.scenarios))
    elif tree.scenario == "replay":
        import dataclasses

        from shine_train import replay_scenarios

        episodes = replay_scenarios.sample(replay_scenarios.SCENES, tree.episodes, tree.seed,
                                           config=tree.replay)
        scenarios = replay_scenarios.to_scenarios(episodes)
        steps = int(scenarios.recorded.present.shape[-1]) - 1
        if tree.env.timeout_steps < steps:  # the episodes' own deadlines end them earlier
            tree = dataclasses.replace(tree, env=dataclasses.replace(tree.env,
                                                                     timeout_steps=steps))
        counts = {s: int(sum(1 for x in episodes.scene if x == s))
                  for s in replay_scenarios.SCENES}
        per_scene = ", ".join(f"{s} {n}" for s, n in counts.items())
        passed = sum(c["accepted"] for c in episodes.screen.values())
        print(f"replay: {len(episodes)} episodes ({per_scene}) of {passed} that pass the screen",
              file=sys.stderr)
        replay = ("ETH/UCY replays", scenarios, None)
    bench.run(tree, planners=args.planners, out=args.out, chunk=args.chunk,
              devices=args.devices, weights=args.weights, progress=sys.stderr.isatty(),
              replay=replay)
    return 0


def _planner_command(handler_name: str):
    """`shine export` / `shine latency`: resolve the tree (--planner is planner.kind), then
    the shine_cli.export handler with its planner config."""
    def handler(args: argparse.Namespace) -> int:
        from shine_cli import config
        from shine_cli import export as latency

        tree = config.resolve(args, config.planner_base(args.planner),
                              values={"planner.kind": args.planner})
        args.planner_config = tree.planner
        args.config_tree = config.config_dict(tree)
        return getattr(latency, handler_name)(args)
    return handler


def build_parser() -> argparse.ArgumentParser:
    from shine_train.fetch import DEFAULT_URL_BASE

    parser = argparse.ArgumentParser(
        prog="shine",
        description="SHINE social navigation in JAX: data, training, evaluation, benchmarks.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    data = sub.add_parser("data", help="ETH/UCY data: check or fetch",
                          description="Manage the ETH/UCY pedestrian data (never shipped with "
                          "the package). The data directory is --data-dir / --dest, else "
                          "$SHINE_DATA, else ~/.cache/shine-jax/eth_ucy.")
    data_sub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    check = data_sub.add_parser(
        "check", help="verify presence, SHA256 and parsing of the eight files",
        description="Check that every expected ETH/UCY file is present, has its known SHA256 and "
        "that every line parses; print scene sizes. On failure: one line per problem (file and "
        "line number) and exit status 1.")
    check.add_argument("--data-dir", metavar="D", help="data directory (default: $SHINE_DATA, "
                       "else ~/.cache/shine-jax/eth_ucy)")
    check.set_defaults(func=_data_check)

    fetch = data_sub.add_parser(
        "fetch", help="download the eight files from a public mirror and verify them",
        description="Download the missing ETH/UCY files, verify each SHA256 and move them into "
        "place atomically; on any failure nothing is left behind. Files already present and "
        "valid are kept (no network needed).")
    fetch.add_argument("--dest", metavar="D", help="destination directory (default: "
                       "$SHINE_DATA, else ~/.cache/shine-jax/eth_ucy)")
    fetch.add_argument("--url-base", metavar="URL", default=DEFAULT_URL_BASE,
                       help="mirror holding the files (http(s):// or file://); default: "
                       "%(default)s")
    fetch.add_argument("--timeout", type=float, default=60.0, metavar="S",
                       help="per-file network timeout in seconds (default: %(default)s)")
    fetch.set_defaults(func=_data_fetch)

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

    be = sub.add_parser(
        "bench", help="closed-loop benchmark: Tables II and III (the main job)",
        description="Run every planner on the same seeded episodes of a scenario, all episodes "
        "of a planner as one batched JAX program (planner + MJX Jackal + Social Force crowd, "
        "lax.scan over time, vmap over episodes). Prints Tables II and III beside the paper's "
        "and writes DIR/metrics.json, metrics.csv, tables.md and figures (trajectories, metric "
        "bars, guidance classes).")
    be.add_argument("--scenario", choices=list(registry.SCENARIOS), help="scenario family: "
                    + "; ".join(f"{f.name}: {f.help}" for f in registry.SCENARIOS.values())
                    + " (the tree's scenario)")
    be.add_argument("--episodes", type=_positive_int,
                    help="episodes per planner (the tree's episodes)")
    be.add_argument("--seed", type=int, help="seed: episode e of seed s is fully determined "
                    "(the tree's seed)")
    be.add_argument("--planners", type=_planner_list, default=",".join(registry.PLANNERS),
                    metavar="LIST", help="comma-separated planners (default: %(default)s)")
    be.add_argument("--out", metavar="DIR", default="out/bench", help="output directory "
                    "(default: %(default)s)")
    be.add_argument("--chunk", type=_positive_int, metavar="E", help="episodes per compiled "
                    "batch (default: min(episodes, 50))")
    be.add_argument("--devices", type=_positive_int, metavar="N", help="split episodes over "
                    "the first N local devices (default: one device)")
    be.add_argument("--distributed", action="store_true", help="multi-host: call "
                    "jax.distributed.initialize() first; --devices then counts all hosts' devices")
    be.add_argument("--weights", metavar="FILE", help="SHINE checkpoint (default: the shipped "
                    "all-scene model)")
    be.add_argument("--exact", action="store_true", help="exact observations: every "
                    "pedestrian's true position and velocity, constant-velocity prediction "
                    "(default: what `shine export` ships, the Kalman filter on the tracker "
                    "model's noisy slots; env.perception, env.tracker.*)")
    be.add_argument("--scenarios", metavar="FILE", help="replay the episodes of a failures "
                    "file (shine attack's failures.npz) with their planner keys, instead of "
                    "--scenario/--episodes/--seed")
    overrides.add_arguments(be)
    be.set_defaults(func=_bench)

    from shine_cli import export as latency

    exp = sub.add_parser(
        "export", help="serialise the planner step (weights included) for the robot",
        description="Export the jitted planner step (prediction, guidance, cost, selection, MPC) "
        "with jax.export, weights included, as one artifact that shine_jax.runtime.load runs "
        "with only jax imported (no flax, no mujoco). CPU, plus CUDA when a GPU is visible.")
    latency.add_export_arguments(exp)
    overrides.add_arguments(exp)
    exp.set_defaults(func=_planner_command("run_export"))

    lat = sub.add_parser(
        "latency", help="p50/p99 ms of the full planner step for one scene",
        description="Time the full planner step for one realistic scene (a dozen pedestrians) "
        "after compilation, in process and through the exported artifact; writes "
        "DIR/latency.json.")
    latency.add_latency_arguments(lat)
    overrides.add_arguments(lat)
    lat.set_defaults(func=_planner_command("run_latency"))

    from shine_cli import train_drl
    train_drl.add_parser(sub)
    from shine_cli import attack, branches, finetune, sensitivity, tune
    tune.add_parser(sub)
    sensitivity.add_parser(sub)
    attack.add_parser(sub)
    branches.add_parser(sub)
    finetune.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ShineError, ValueError) as e:
        print(f"shine: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("shine: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
