"""Does the MPC command's reverse-mode derivative agree with central differences at the
configuration the planner ships? (issue 39, item 1)

    python -m benchmarks.derivative_check --out DIR [--problems 64] [--pedestrians 12]
        [--directions 3] [--tolerance 0.1] [--seed 0]

On --problems random crowd problems (benchmarks.mpc_problems.random_problem, brake-safe,
--pedestrians pedestrians) solved with the MPC of the shipped planner
(shine_cli.config.robot_planner().mpc: 16 outer x 3 inner iterations, early stop at a relative
merit change of 1e-4), the derivative of the first command (v m/s, omega rad/s) with respect to
the pedestrians' predicted positions (Problem.obstacles, (M, N+1, 2) m) by jax.jacrev, projected
on --directions random unit directions of the present pedestrians' positions, is compared with
central differences of the same command along the same directions.

Three derivatives: "shipped_f32" (the planner's precision, float32), "shipped_f64" and
"converged_f64" (40 outer iterations, no early stop). Two references, both in float64 (the
differences only; x64 is enabled for them): the central difference of the command the shipped
solver returns ("returned") and of the converged solver's command ("converged"). Each central
difference is taken at the eps of a stable plateau: at every eps in EPS (a step along a unit
direction, m), the pair of neighbouring eps whose differences change least is chosen, and the
problem counts as "unstable" where even that pair differs by more than PLATEAU_TOL (the
command jumps within every step: an active-set change, a changed iteration count).

Relative error per problem: ||D - F|| / max(||F||, FLOOR) over the (directions x 2) matrix of
projected derivatives D against central differences F; a problem agrees when it is <=
--tolerance. Each disagreeing problem gets one reason (REASONS, first that applies).

"unrolled_f32" / "unrolled_f64": MPCConfig(derivative="unrolled"), the returned iterate's own
derivative (through the solver's iterations), the fix for the "returned" reference.

Writes DIR/derivative_check.json: the figures per comparison (share agreeing, median and 90th
percentile relative error, per output too; "figures" over all problems, "figures_nontrivial"
over those where the command moves with the obstacles, |derivative| > FLOOR: elsewhere both
are 0), the reasons, per-problem rows, the git commit,
device, date and seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

#: Central-difference steps along a unit direction (m), largest first.
EPS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5)
#: Neighbouring central differences that differ by less than this (relative) form a plateau.
PLATEAU_TOL = 0.02
#: Derivative norms below this (m/s per m, rad/s per m) count as zero in relative errors.
FLOOR = 1e-3
#: Why a problem disagrees (the first that applies, in this order).
REASONS = {
    "fallback": "the shipped solve is infeasible: the command is the failure rule's, whose "
                "derivative is zero by design",
    "unstable": "no central-difference plateau at the shipped budget: the returned command "
                "jumps within every step (an iteration count or active set that changes)",
    "not_converged": "the derivative agrees with the converged solution's central difference "
                     "but not with the returned command's: the solver stopped before "
                     "convergence and the implicit derivative is the KKT point's",
    "active_set_change": "the active set (multipliers > 0, controls at a bound) changes within "
                         "the plateau's step: no derivative there",
    "other": "none of the above",
}
#: (derivative, reference) pairs reported; the first is the headline.
COMPARISONS = (("shipped_f32", "returned"), ("shipped_f64", "returned"),
               ("shipped_f64", "converged"), ("converged_f64", "converged"),
               ("unrolled_f32", "returned"), ("unrolled_f64", "returned"))


def converged_config(config):
    """config with a converged budget: 40 outer iterations, no early stop."""
    return dataclasses.replace(config, outer_iterations=40, early_stop_rtol=1e-12)


def relative_error(derivative: np.ndarray, reference: np.ndarray, floor: float = FLOOR
                   ) -> float:
    """||derivative - reference|| / max(||reference||, floor) (any equal shapes)."""
    d, r = np.ravel(derivative), np.ravel(reference)
    return float(np.linalg.norm(d - r) / max(float(np.linalg.norm(r)), floor))


def plateau(differences: np.ndarray, floor: float = FLOOR) -> tuple[np.ndarray, int, float]:
    """The stable central difference of one problem: differences (len(EPS), ...) at each eps;
    returns (the mean of the neighbouring pair that changes least, the index of its smaller
    eps, that pair's relative change)."""
    change = [relative_error(differences[i], differences[i + 1], floor)
              for i in range(len(differences) - 1)]
    i = int(np.argmin(change))
    return 0.5 * (differences[i] + differences[i + 1]), i + 1, float(change[i])


def random_directions(key, problems, k: int):
    """k unit directions (E, k, M, N+1, 2) of the present pedestrians' predicted positions."""
    import jax
    import jax.numpy as jnp

    shape = (problems.obstacles.shape[0], k) + problems.obstacles.shape[1:]
    d = jax.random.normal(key, shape, problems.obstacles.dtype)
    d = d * problems.obstacle_mask[:, None, :, None, None]
    norm = jnp.sqrt(jnp.sum(d**2, axis=(2, 3, 4), keepdims=True))
    return d / jnp.maximum(norm, 1e-12)


def make_problems(key, config, n: int, pedestrians: int):
    """n random brake-safe crowd problems (float64; x64 must be on)."""
    import jax

    from benchmarks.mpc_problems import random_problem

    return jax.vmap(lambda k: random_problem(k, config, n_pedestrians=pedestrians))(
        jax.random.split(key, n))


def reverse_mode(problems, directions, config):
    """jax.jacrev of the command w.r.t. the obstacles, projected: (E, k, 2)."""
    import jax
    import jax.numpy as jnp

    from shine_jax import mpc

    def one(p, d):
        jac = jax.jacrev(lambda o: mpc.solve(p.replace(obstacles=o), config).command)(
            p.obstacles)  # (2, M, N+1, 2)
        return jnp.einsum("jmsx,kmsx->kj", jac, d.astype(jac.dtype))

    return np.asarray(jax.jit(jax.vmap(one))(problems, directions), np.float64)


def solve_summary(problems, config):
    """Per problem: command (E, 2), controls (E, N, 2), feasible, iterations, active set."""
    import jax
    import jax.numpy as jnp

    from shine_jax import mpc

    hi = jnp.array([config.a_max, config.w_max])

    def one(p):
        s = mpc.solve(p, config)
        at_bound = (jnp.abs(s.controls) >= hi - 1e-6).reshape(-1)
        return (s.command, s.controls, s.feasible, s.iterations,
                jnp.concatenate([s.multipliers > 0, at_bound]))

    return tuple(np.asarray(x) for x in jax.jit(jax.vmap(one))(problems))


def central_differences(problems, directions, config, eps=EPS):
    """Central differences of the command along each direction at each eps (float64):
    (E, len(eps), k, 2), and whether the active set or the iteration count at theta +- eps
    differs from theta's: (E, len(eps)) bool each."""
    import jax
    import jax.numpy as jnp

    from shine_jax import mpc

    hi = jnp.array([config.a_max, config.w_max])
    steps = jnp.asarray(eps, jnp.float64)

    def solve_at(p, obstacles):
        s = mpc.solve(p.replace(obstacles=obstacles), config)
        at_bound = (jnp.abs(s.controls) >= hi - 1e-6).reshape(-1)
        return s.command, jnp.concatenate([s.multipliers > 0, at_bound]), s.iterations

    def one(p, d):
        base = solve_at(p, p.obstacles)

        def at(h, dk):
            up, down = solve_at(p, p.obstacles + h * dk), solve_at(p, p.obstacles - h * dk)
            diff = (up[0] - down[0]) / (2 * h)
            active = jnp.any(up[1] != base[1]) | jnp.any(down[1] != base[1])
            iters = (up[2] != base[2]) | (down[2] != base[2])
            return diff, active, iters

        diff, active, iters = jax.vmap(lambda h: jax.vmap(lambda dk: at(h, dk))(d))(steps)
        return diff, jnp.any(active, -1), jnp.any(iters, -1)

    out = jax.jit(jax.vmap(one))(problems, directions)
    return tuple(np.asarray(x) for x in out)


def _stats(errors, agree) -> dict:
    errors = np.asarray(errors, float)
    if errors.size == 0:
        return {"n": 0}
    return {"n": int(errors.size), "share_agreeing": float(np.mean(agree)),
            "agreeing": int(np.sum(agree)), "median_relative_error": float(np.median(errors)),
            "p90_relative_error": float(np.quantile(errors, 0.9))}


def check(*, problems: int = 64, pedestrians: int = 12, directions: int = 3,
          tolerance: float = 0.1, seed: int = 0, config=None) -> dict:
    """The measurement (see the module docstring); config: the MPCConfig (default: the
    shipped planner's). Returns the report dict (no file written)."""
    import jax

    from shine_cli.config import robot_planner
    from shine_jax.numerics import cast_floats

    config = robot_planner().mpc if config is None else config
    converged = converged_config(config)
    unrolled = dataclasses.replace(  # the stage kernels have no derivative: their arithmetic
        config, derivative="unrolled",
        stage_algebra="scalar" if config.stage_algebra == "kernel" else config.stage_algebra)
    key_problems, key_directions = jax.random.split(jax.random.PRNGKey(seed))
    with jax.enable_x64(True):
        batch = make_problems(key_problems, config, problems, pedestrians)
        dirs = random_directions(key_directions, batch, directions)
        import jax.numpy as jnp

        derivative = {
            "shipped_f32": reverse_mode(cast_floats(batch, jnp.float32), dirs, config),
            "shipped_f64": reverse_mode(batch, dirs, config),
            "converged_f64": reverse_mode(batch, dirs, converged),
            "unrolled_f32": reverse_mode(cast_floats(batch, jnp.float32), dirs, unrolled),
            "unrolled_f64": reverse_mode(batch, dirs, unrolled),
        }
        shipped = solve_summary(batch, config)
        iterations_f32 = solve_summary(cast_floats(batch, jnp.float32), config)[3]
        conv = solve_summary(batch, converged)
        fd = {"returned": central_differences(batch, dirs, config),
              "converged": central_differences(batch, dirs, converged)}
    references, chosen = {}, {}
    for name, (diffs, active, iters) in fd.items():
        rows = [plateau(diffs[i]) for i in range(problems)]
        references[name] = np.stack([r[0] for r in rows])
        chosen[name] = {"eps_index": [r[1] for r in rows], "spread": [r[2] for r in rows],
                        "active_change": [bool(active[i, r[1]] | active[i, r[1] - 1])
                                          for i, r in enumerate(rows)],
                        "iterations_change": [bool(iters[i, r[1]] | iters[i, r[1] - 1])
                                              for i, r in enumerate(rows)]}
    errors = {f"{d}_vs_{r}": np.array([relative_error(derivative[d][i], references[r][i])
                                       for i in range(problems)])
              for d, r in COMPARISONS}
    per_output = {f"{d}_vs_{r}": {out: np.array([relative_error(derivative[d][i][:, j],
                                                                references[r][i][:, j])
                                                 for i in range(problems)])
                                  for j, out in enumerate(("v", "omega"))}
                  for d, r in COMPARISONS}
    # Problems where the command moves with the obstacles at all (a pedestrian constraint is
    # active and the command is not at a bound: some derivative or difference > FLOOR); the
    # rest agree trivially (0 = 0). One mask for every comparison.
    moves = np.array([max(max(np.linalg.norm(x[i]) for x in references.values()),
                          max(np.linalg.norm(x[i]) for x in derivative.values())) > FLOOR
                      for i in range(problems)])
    feasible = shipped[2].astype(bool)
    budget = config.outer_iterations * config.inner_iterations
    head = f"{COMPARISONS[0][0]}_vs_{COMPARISONS[0][1]}"
    reasons, rows = [], []
    for i in range(problems):
        agree = errors[head][i] <= tolerance
        reason = None
        if not agree:
            ret = chosen["returned"]
            if not feasible[i]:
                reason = "fallback"
            elif ret["spread"][i] > PLATEAU_TOL:
                reason = "unstable"
            elif (errors["converged_f64_vs_converged"][i] <= tolerance
                  and errors["shipped_f64_vs_converged"][i] <= tolerance):
                reason = "not_converged"
            elif ret["active_change"][i]:
                reason = "active_set_change"
            else:
                reason = "other"
            reasons.append(reason)
        rows.append({
            "problem": i, "agrees": bool(agree), "reason": reason, "moves": bool(moves[i]),
            "relative_error": {k: float(v[i]) for k, v in errors.items()},
            "feasible": bool(feasible[i]), "iterations": int(shipped[3][i]),
            "iterations_f32": int(iterations_f32[i]),
            "budget_exhausted": bool(shipped[3][i] >= budget),
            "active_set_as_converged": bool(np.all(shipped[4][i] == conv[4][i])),
            "controls_gap_to_converged": float(np.max(np.abs(shipped[1][i] - conv[1][i]))),
            "command_gap_to_converged": [float(x) for x in np.abs(shipped[0][i] - conv[0][i])],
            "eps_returned": EPS[chosen["returned"]["eps_index"][i]],
            "plateau_spread_returned": chosen["returned"]["spread"][i],
            "eps_converged": EPS[chosen["converged"]["eps_index"][i]],
            "plateau_spread_converged": chosen["converged"]["spread"][i],
            "derivative_shipped_f32": derivative["shipped_f32"][i].tolist(),
            "central_returned": references["returned"][i].tolist(),
        })
    figures, nontrivial_figures = {}, {}
    for d, r in COMPARISONS:
        k = f"{d}_vs_{r}"
        e = errors[k]
        figures[k] = _stats(e, e <= tolerance)
        figures[k]["per_output_median"] = {o: float(np.median(x))
                                           for o, x in per_output[k].items()}
        # Problems where the command moves with the obstacles at all (a pedestrian constraint
        # is active and the command is not at a bound): the rest agree trivially (0 = 0).
        nontrivial_figures[k] = _stats(e[moves], e[moves] <= tolerance)
        if moves.any():
            nontrivial_figures[k]["per_output_median"] = {
                o: float(np.median(x[moves])) for o, x in per_output[k].items()}
    return {
        "question": "reverse-mode d(command)/d(predicted pedestrian positions) of mpc.solve "
                    "at the shipped MPCConfig against stable central differences",
        "headline": head, "tolerance": tolerance, "floor": FLOOR, "eps": list(EPS),
        "plateau_tol": PLATEAU_TOL, "problems": problems, "pedestrians": pedestrians,
        "directions": directions, "seed": seed, "feasible": int(feasible.sum()),
        "budget_exhausted": int(np.sum(shipped[3] >= budget)), "moving": int(moves.sum()),
        "mpc_config": dataclasses.asdict(config),
        "figures": figures,
        "figures_nontrivial": nontrivial_figures,
        "reasons": {r: reasons.count(r) for r in REASONS},
        "reason_meaning": REASONS,
        "rows": rows,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.derivative_check",
        description="Check the MPC command's reverse-mode derivative with respect to the "
                    "pedestrians' predicted positions against stable central differences "
                    "(float64), at the shipped planner's MPC configuration, on random crowd "
                    "problems; writes DIR/derivative_check.json.",
        epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--problems", type=int, default=64, help="random crowd problems")
    p.add_argument("--pedestrians", type=int, default=12, help="pedestrians per problem")
    p.add_argument("--directions", type=int, default=3,
                   help="random unit directions of the obstacles per problem")
    p.add_argument("--tolerance", type=float, default=0.1,
                   help="relative error at which a problem agrees")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.problems < 1 or args.directions < 1 or args.pedestrians < 1:
        p.error("--problems, --directions and --pedestrians must be >= 1")
    import jax

    from benchmarks.common import write_report
    from shine_sim import provenance

    t0 = time.time()
    report = check(problems=args.problems, pedestrians=args.pedestrians,
                   directions=args.directions, tolerance=args.tolerance, seed=args.seed)
    report.update({"commit": provenance.commit(), "date": time.strftime("%Y-%m-%d"),
                   "device": f"{jax.devices()[0].device_kind}, {os.cpu_count()} CPU cores",
                   "command": "python -m benchmarks.derivative_check "
                              + " ".join(argv if argv is not None else sys.argv[1:]),
                   "seconds": round(time.time() - t0, 1)})
    h = report["figures"][report["headline"]]
    print(f"{report['headline']}: {h['agreeing']}/{h['n']} agree within "
          f"{args.tolerance:.0%} (median relative error {h['median_relative_error']:.3g}); "
          f"reasons {report['reasons']}")
    for k, v in report["figures"].items():
        w = report["figures_nontrivial"][k]
        print(f"  {k}: share {v['share_agreeing']:.2f}, median {v['median_relative_error']:.3g}"
              f"; where the command moves ({w['n']}): share {w.get('share_agreeing', 0):.2f},"
              f" median {w.get('median_relative_error', 0):.3g},"
              f" per output {w.get('per_output_median')}")
    write_report(args.out, "derivative_check.json", report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
