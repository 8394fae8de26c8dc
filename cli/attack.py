"""`shine attack`: crowd initial conditions that make a planner collide (docs/attack.md).

    shine attack [--planner shine] [--episodes 8] [--steps 30] [--horizon 400] [--out DIR]
                 [--arms gradient,iid,cem] [--objective margin|slack|brake] [--iid-budget N]
                 [--until-failures N --max-evaluations B]
                 [--set KEY=VALUE] [--config FILE] [--print-config]

The planner, the crowd, the scenario (corridor by default), the validation plant (planar MJX
by default) and the attack's own settings (the tree's `attack` section,
shine_lab.attack.AttackConfig: attack.FIELD, its box attack.box.FIELD, e.g. --set
attack.step_size=0.2 --set attack.box.position_x=3) come from the one config tree (--set,
--config, --print-config as in every command; `--config DIR/attack.json` repeats a run).
--steps, --horizon, --arms and --objective are attack.steps, attack.horizon, attack.arms (the
arms at one budget of closed-loop evaluations: gradient, iid, cem; docs/attack.md, "Arms") and
attack.objective (what ranks a proposal: margin, slack, brake; docs/attack.md, "Objectives").
--until-failures N --max-evaluations B runs the arms in rounds of --steps iterations at equal
budget until every arm has N validated failures or B evaluations per arm would be passed,
rewriting attack.json after every round (docs/attack.md, "Until N failures").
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
    p.add_argument("--objective", metavar="NAME", help="what ranks a proposal for the CEM arm "
                   "and the gradient arm's validation choice: margin (the hard moving "
                   "clearance), slack (less the MPC's summed constraint violation), brake (the "
                   "moving clearance from the first fallback brake on): attack.objective "
                   "(default: margin)")
    p.add_argument("--until-failures", type=positive_int, metavar="N", help="run the arms in "
                   "rounds (of --steps iterations each, equal budget per round) until every "
                   "arm has N validated failures; needs --max-evaluations")
    p.add_argument("--max-evaluations", type=positive_int, metavar="B", help="rounds stop "
                   "before an arm would pass B closed-loop evaluations (alone: rounds until "
                   "then); attack.json is rewritten after every round")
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
        "attack.horizon": args.horizon, "attack.objective": args.objective,
        "attack.arms": None if args.arms is None else tuple(
            a.strip() for a in args.arms.split(","))})
    if args.until_failures is not None and args.max_evaluations is None:
        print("shine attack: error: --until-failures needs --max-evaluations (the budget per "
              "arm)", file=sys.stderr)
        return 2
    attack.run(tree, planner=args.planner, out=args.out, config=tree.attack,
               iid_budget=args.iid_budget, chunk=args.chunk, weights=args.weights,
               progress=sys.stderr.isatty(), until_failures=args.until_failures,
               max_evaluations=args.max_evaluations)
    return 0
