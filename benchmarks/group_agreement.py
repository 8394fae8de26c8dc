"""Social-force groups against pysocialforce 1.1.2: forces, trajectories and group widths.

    python -m benchmarks.group_agreement --out DIR [--seeds 5] [--seconds 10]
        [--dtypes float32,float64]

Initial conditions: the `groups` scenario (shine_sim.scenarios; 3 groups of 2-4 side by side,
head-on and across the corridor, plus singles; corridor walls), episodes 0..seeds-1 of seed 0,
present pedestrians only. pysocialforce's own simulator (its defaults with [scene] enable_group
= true: desired force, Moussaid social force, point walls and its three group forces; step
0.05 s; its numba kernels run as plain Python) and ours, `SocialForceConfig.pysocialforce(
group_model="moussaid")`, start from the same state. pysocialforce sets each pedestrian's
desired speed to 1.3 x its initial speed, so both start at the scenario's velocity / 1.3 (the
desired speed is the scenario's). The crossing groups' goal switch is applied to both at the
same step (pysocialforce's goals are overwritten in its state).

Reported (JSON via shine_sim.evaluation.metrics.write_json, DIR/group_agreement.json):
- force agreement: ours evaluated on every state of pysocialforce's trajectory against its
  forces there: max, p99 and the share above 1e-3 of |difference| over every component, for the
  group term (its three group forces) and for the total acceleration;
- trajectory gap: max over pedestrians of |ours - pysocialforce| (m) at 1, 2, 5 and 10 s,
  mean and max over the episodes;
- group width: the mean member distance to its group's centre (m) at 0, 2.5, 5, 7.5 and 10 s,
  averaged over groups and episodes, for pysocialforce, ours and ours without the group forces.
Each for ours in float32 and in float64 (`--dtypes`). In float64 everything agrees to rounding
(1e-14). In float32 the group forces agree to 1e-6, but a few total forces differ by up to the
size of the Moussaid social force's angular term: its sign(theta) jumps at theta = 0, where the
interaction direction is the direction to the other. Two members placed symmetrically about
the line to their shared goal (equally far from it, at the group's one speed) sit right there:
their velocity difference is parallel to their offset, theta is 0 up to rounding, and float32
rounding picks the other side of the jump from float64's; the trajectories then part by
centimetres within the first second.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DT = 0.05  # s
#: pysocialforce's config for the comparison: its defaults, the step of 0.05 s, groups on.
PSF_TOML = """
step_width = 0.05
tau = 0.5
agent_radius = 0.35
max_speed_multiplier = 1.3
resolution = 10.0
[scene]
enable_group = true
"""
WIDTH_TIMES = (0.0, 2.5, 5.0, 7.5, 10.0)  # s
GAP_TIMES = (1.0, 2.0, 5.0, 10.0)  # s


def import_pysocialforce():
    """pysocialforce with numba's JIT off and its import side effects (log file, root logger
    level and handlers) undone."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    env = os.environ.get("NUMBA_DISABLE_JIT")
    if "numba" not in sys.modules:
        os.environ["NUMBA_DISABLE_JIT"] = "1"
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)  # it opens ./file.log at import
        try:
            import pysocialforce
        finally:
            os.chdir(cwd)
            if env is None:
                os.environ.pop("NUMBA_DISABLE_JIT", None)
            for h in root.handlers:
                if h not in handlers:
                    root.removeHandler(h)
                    h.close()
            root.setLevel(level)
    return pysocialforce


def group_width(positions: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Mean member distance to the group centre (T,) m, averaged over the groups present.

    positions (T, P, 2) m; group (P,) ids, -1 alone."""
    widths = []
    for g in np.unique(group[group >= 0]):
        p = positions[:, group == g]
        widths.append(np.linalg.norm(p - p.mean(axis=1, keepdims=True), axis=-1).mean(axis=1))
    return np.mean(widths, axis=0) if widths else np.zeros(positions.shape[0])


def _episodes(n: int):
    """The first n `groups` episodes of seed 0, as numpy (present pedestrians only)."""
    import jax

    from shine_sim import env

    batch = jax.tree.map(np.asarray, env.make_scenarios("groups", seed=0, n_episodes=n,
                                                        n_peds=12))
    out = []
    for e in range(n):
        m = batch.crowd.mask[e]
        out.append({"positions": batch.crowd.positions[e, m].astype(np.float64),
                    "velocities": batch.crowd.velocities[e, m].astype(np.float64) / 1.3,
                    "goals": batch.crowd.goals[e, m].astype(np.float64),
                    "group": batch.crowd.group[e, m],
                    "switch_times": batch.switch_times[e, m, 0].astype(np.float64),
                    "switch_goals": batch.switch_goals[e, m, 0].astype(np.float64)})
    return out, batch.walls


def _goals_at(ep: dict, goals: np.ndarray, t: int) -> np.ndarray:
    due = ep["switch_times"] <= t * DT + 1e-4  # as scenarios.apply_goal_switches
    return np.where(due[:, None], ep["switch_goals"], goals)


def run_pysocialforce(psf, config_file: str, ep: dict, walls, n_steps: int) -> dict:
    """Its trajectory (T+1, P, 2), its states (T, P, 6) before each step, its total and group
    forces (T, P, 2) there, and the desired speeds (P,)."""
    state = np.hstack([ep["positions"], ep["velocities"], ep["goals"]])
    groups = [list(map(int, np.flatnonzero(ep["group"] == g)))
              for g in np.unique(ep["group"][ep["group"] >= 0])]
    obstacles = [(x0, x1, y0, y1) for x0, y0, x1, y1 in walls]  # its (x0, x1, y0, y1) order
    sim = psf.Simulator(state, groups=groups, obstacles=obstacles, config_file=config_file)
    states, total, group = [], [], []
    for t in range(n_steps):
        s = sim.peds.state
        s[:, 4:6] = _goals_at(ep, s[:, 4:6], t)
        states.append(s[:, :6].copy())
        forces = [f.get_force() for f in sim.forces]
        total.append(sum(forces))
        group.append(sum(forces[3:]))
        sim.peds.step(total[-1])
    traj = sim.get_states()[0][:, :, :2]
    return {"trajectory": traj, "states": np.stack(states), "total": np.stack(total),
            "group": np.stack(group), "desired_speed": sim.peds.max_speeds.copy()}


def run_ours(ep: dict, n_steps: int, config, dtype) -> np.ndarray:
    """Our trajectory (T+1, P, 2) from the same state, the same goal switches."""
    import jax
    import jax.numpy as jnp

    from shine_sim import social_force as sf

    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    crowd = sf.CrowdState(positions=a(ep["positions"]), velocities=a(ep["velocities"]),
                          goals=a(ep["goals"]),
                          desired_speed=a(1.3 * np.linalg.norm(ep["velocities"], axis=-1)),
                          mask=jnp.ones(len(ep["group"]), bool),
                          group=jnp.asarray(ep["group"], jnp.int32))
    times, goals = a(ep["switch_times"]), a(ep["switch_goals"])

    def body(c, t):
        due = times <= t * DT + 1e-4
        c = sf.step(c.replace(goals=jnp.where(due[:, None], goals, c.goals)), None, None, config)
        return c, c.positions

    _, traj = jax.jit(lambda c: jax.lax.scan(body, c, jnp.arange(n_steps)))(crowd)
    return np.concatenate([ep["positions"][None], np.asarray(traj, np.float64)])


def forces_on_states(ref: dict, group: np.ndarray, config, dtype) -> tuple[np.ndarray, ...]:
    """Our (total, group) accelerations (T, P, 2) on pysocialforce's states."""
    import jax
    import jax.numpy as jnp

    from shine_sim import social_force as sf

    def terms(s):
        crowd = sf.CrowdState(positions=s[:, 0:2], velocities=s[:, 2:4], goals=s[:, 4:6],
                              desired_speed=jnp.asarray(ref["desired_speed"], dtype),
                              mask=jnp.ones(s.shape[0], bool),
                              group=jnp.asarray(group, jnp.int32))
        f = sf.force_terms(crowd, None, None, config)
        return f.total, f.group

    total, grp = jax.jit(jax.vmap(terms))(jnp.asarray(ref["states"], dtype))
    return np.asarray(total, np.float64), np.asarray(grp, np.float64)


def _stats(diff: list[np.ndarray]) -> dict:
    d = np.abs(np.concatenate([x.ravel() for x in diff]))
    return {"max": float(d.max()), "p99": float(np.quantile(d, 0.99)), "n": int(d.size),
            "share_over_1e-3": float(np.mean(d > 1e-3))}


def compare(episodes: list[dict], walls, refs: list[dict], n_steps: int, dtype) -> dict:
    """Force agreement, trajectory gaps and group widths of ours in dtype against refs."""
    import dataclasses

    from shine_sim import social_force as sf

    config = sf.SocialForceConfig.pysocialforce(group_model="moussaid", walls=walls)
    plain = dataclasses.replace(config, group_model="none")
    d_total, d_group, gaps = [], [], []
    widths = {"pysocialforce": [], "ours": [], "ours_without_groups": []}
    for ep, ref in zip(episodes, refs, strict=True):
        total, grp = forces_on_states(ref, ep["group"], config, dtype)
        d_total.append(total - ref["total"])
        d_group.append(grp - ref["group"])
        ours = run_ours(ep, n_steps, config, dtype)
        gaps.append(np.linalg.norm(ours - ref["trajectory"], axis=-1).max(axis=1))
        widths["pysocialforce"].append(group_width(ref["trajectory"], ep["group"]))
        widths["ours"].append(group_width(ours, ep["group"]))
        widths["ours_without_groups"].append(group_width(run_ours(ep, n_steps, plain, dtype),
                                                         ep["group"]))
    gaps = np.stack(gaps)  # (E, T+1)
    steps = lambda ts: [round(t / DT) for t in ts if round(t / DT) <= n_steps]  # noqa: E731
    return {
        "force_agreement_m_s2": {"group": _stats(d_group), "total": _stats(d_total)},
        "trajectory_gap_m": {f"{k * DT:g}s": {"mean": float(gaps[:, k].mean()),
                                              "max": float(gaps[:, k].max())}
                             for k in steps(GAP_TIMES)},
        "group_width_m": {name: {f"{k * DT:g}s": float(np.mean([w[k] for w in rows]))
                                 for k in steps(WIDTH_TIMES)}
                          for name, rows in widths.items()},
    }


def run(n_episodes: int, seconds: float, *, dtypes=("float32", "float64")) -> dict:
    """The report (module docstring) over the first n_episodes `groups` episodes."""
    import jax

    episodes, walls = _episodes(n_episodes)  # float32 scenarios, drawn before any x64
    psf = import_pysocialforce()
    n_steps = round(seconds / DT)
    with tempfile.TemporaryDirectory() as tmp:
        config_file = Path(tmp) / "config.toml"
        config_file.write_text(PSF_TOML)
        refs = [run_pysocialforce(psf, str(config_file), ep, walls, n_steps) for ep in episodes]
    result = {
        "episodes": n_episodes, "seconds": seconds,
        "pedestrians": [len(ep["group"]) for ep in episodes],
        "group_sizes": [int((ep["group"] == g).sum()) for ep in episodes
                        for g in np.unique(ep["group"][ep["group"] >= 0])],
        "largest_group_force_m_s2": float(max(np.abs(r["group"]).max() for r in refs)),
    }
    for name in dtypes:
        if name == "float64":
            jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp

        result[name] = compare(episodes, walls, refs, n_steps, getattr(jnp, name))
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.group_agreement",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="directory of group_agreement.json")
    p.add_argument("--seeds", type=int, default=5, help="episodes of the groups scenario")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated time per episode")
    p.add_argument("--dtypes", default="float32,float64",
                   help="our precisions, comma-separated (float32 first: float64 turns on x64)")
    args = p.parse_args(argv)
    dtypes = tuple(args.dtypes.split(","))
    if args.seeds < 1 or args.seconds <= 0 or not set(dtypes) <= {"float32", "float64"}:
        p.error("--seeds must be >= 1, --seconds > 0, --dtypes of float32, float64")
    dtypes = tuple(sorted(set(dtypes), key=("float32", "float64").index))
    t0 = time.time()
    result = run(args.seeds, args.seconds, dtypes=dtypes)
    result["wall_seconds"] = round(time.time() - t0, 1)
    result["date"] = time.strftime("%Y-%m-%d")
    for name in dtypes:
        f, g = result[name]["force_agreement_m_s2"], result[name]["trajectory_gap_m"]
        print(f"[{name}] force |ours - pysocialforce|: group max {f['group']['max']:.2e} p99 "
              f"{f['group']['p99']:.2e}; total max {f['total']['max']:.2e} p99 "
              f"{f['total']['p99']:.2e} m/s^2")
        print(f"[{name}] trajectory gap (max over pedestrians), mean / max over episodes: "
              + ", ".join(f"{t} {v['mean']:.1e} / {v['max']:.1e} m" for t, v in g.items()))
        for who, row in result[name]["group_width_m"].items():
            print(f"[{name}] group width {who:<20} "
                  + ", ".join(f"{t} {v:.3f}" for t, v in row.items()))
    from shine_sim.evaluation import metrics

    metrics.write_json(result, args.out / "group_agreement.json")
    print(f"wrote {args.out}/group_agreement.json ({result['wall_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
