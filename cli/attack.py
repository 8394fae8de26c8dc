"""`shine attack`: crowd initial conditions that make a planner collide (docs/attack.md).

    shine attack [--planner shine] [--episodes 8] [--steps 30] [--horizon 400] [--out DIR]
                 [--arms gradient,iid,cem] [--iid-budget N] [--set KEY=VALUE] [--config FILE]
                 [--print-config]

The planner, the crowd, the scenario (corridor by default), the validation plant (planar MJX
by default) and the attack's own settings (the tree's `attack` section,
shine_lab.attack.AttackConfig: attack.FIELD, its box attack.box.FIELD, e.g. --set
attack.step_size=0.2 --set attack.box.position_x=3) come from the one config tree (--set,
--config, --print-config as in every command; `--config DIR/attack.json` repeats a run).
--steps, --horizon and --arms are attack.steps, attack.horizon and attack.arms (the arms at
one budget of closed-loop evaluations: gradient, iid, cem; docs/attack.md, "Arms").
Defaults are sized for a 2-core CPU: 8 episodes, 30 steps (lmpcc: about 5 minutes with the
i.i.d. baseline; shine: about 20); a GPU run: --episodes 1024 (docs/attack.md).
"""

from __future__ import annotations

import argparse
import sys

from shine_cli.options import positive_int
from shine_jax import overrides
from shine_jax.kinds import KINDS
from shine_sim import registry

DEFAULT_EPISODES = 8
PLANNERS = KINDS  # the planners `shine attack` can attack (shine_lab.attack.ATTACK_PLANNERS)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `attack` on the `shine` subparsers."""
    p = subparsers.add_parser(
        "attack", help="adversarial crowds: initial conditions that make the planner collide",
        description="Search crowd initial conditions (start positions, headings, speeds, Social "
        "Force desired speeds and lanes, inside a plausibility box around the scenario "
        "generator's sample, with a prior) that make the planner collide, by gradient descent "
        "with Langevin noise and restarts on the smooth collision margin of the differentiable "
        "closed loop; validate every candidate with the full closed loop (a collision while "
        "the robot moves counts), compare with i.i.d. sampling and a cross-entropy search of "
        "the same box at the same number of closed-loop evaluations (--arms), and classify the "
        "failures by passing pattern. "
        "Writes DIR/attack.json, DIR/failures.npz (replayable: shine bench --scenarios), "
        "DIR/cem_failures.npz, DIR/iid_failures.npz and DIR/failures.png.")
    p.add_argument("--planner", choices=PLANNERS, default="shine",
                   help="planner to attack (default: %(default)s)")
    p.add_argument("--episodes", type=positive_int, help="nominal episodes of the scenario, "
                   f"one attack slot each (default: {DEFAULT_EPISODES}; 1024 on a GPU)")
    p.add_argument("--seed", type=int, help="seed of the episodes and the attack (the tree's seed)")
    p.add_argument("--scenario", choices=[n for n, f in registry.SCENARIOS.items()
                                          if f.source != "recordings"],
                   help="scenario family (shine_sim.registry; the tree's scenario)")
    p.add_argument("--steps", type=positive_int, help="attack iterations per slot, one "
                   "forward + backward pass each: attack.steps")
    p.add_argument("--horizon", type=positive_int, help="control periods of the "
                   "differentiable rollout: attack.horizon")
    p.add_argument("--arms", metavar="A,B", help="comma-separated arms run at the same budget "
                   "of closed-loop evaluations: gradient (the attack), iid (i.i.d. prior "
                   "draws), cem (the cross-entropy method): attack.arms (default: all three)")
    p.add_argument("--iid-budget", type=positive_int, metavar="N", help="cap the i.i.d. "
                   "baseline at N replays (default: the attack's budget in closed-loop "
                   "evaluations; a cap is reported)")
    p.add_argument("--chunk", type=positive_int, metavar="V", help="episodes per validation "
                   "replay batch (default: min(episodes, 256))")
    p.add_argument("--weights", metavar="FILE", help="SHINE checkpoint (default: the shipped "
                   "all-scene model)")
    p.add_argument("--out", metavar="DIR", default="out/attack",
                   help="output directory (default: %(default)s)")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def base_tree():
    """The tree `shine attack` starts from: the benchmark's, with DEFAULT_EPISODES."""
    import dataclasses

    from shine_cli import config

    return dataclasses.replace(config.bench_base(), episodes=DEFAULT_EPISODES)


def run(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_lab import attack

    tree = config.resolve(args, base_tree(), values={
        "scenario": args.scenario, "episodes": args.episodes, "seed": args.seed,
        "planner.kind": args.planner, "attack.steps": args.steps,
        "attack.horizon": args.horizon, "attack.arms": None if args.arms is None else tuple(
            a.strip() for a in args.arms.split(","))})
    attack.run(tree, planner=args.planner, out=args.out, config=tree.attack,
               iid_budget=args.iid_budget, chunk=args.chunk, weights=args.weights,
               progress=sys.stderr.isatty())
    return 0
