"""ORCA agreement: shine_sim.orca (JAX) against an independent float64 numpy ORCA written here.

    python -m benchmarks.orca_agreement --out DIR [--seeds 10] [--humans 10] [--duration 25]
        [--x64] [--set KEY=VALUE] [--config FILE]

The numpy side shares nothing with sim/orca.py but the definition of the step. Its half-planes
come from the geometry of the truncated velocity obstacle: the closest point to the relative
velocity over the three pieces of the boundary (the two legs as rays from their tangent points
on the cut-off circle, and the arc of that circle between them), with the outward normal there;
an overlapping pair uses the circle of one step. Its programs are solved by enumeration, not
incrementally: the new velocity is the candidate nearest the preferred velocity among the
feasible ones of {the preferred velocity, its radial projection on the speed circle, its
projections on each line, every pairwise line intersection, every line-circle intersection};
when none is feasible, the least-penetration velocity is the best of {the point of the circle
deepest into each half-plane, the circle's intersections with the lines of equal penetration of
each pair, the points of equal penetration of each triple inside the disc}. Both are exact for
these convex programs (an optimum has at most two, resp. three, active constraints); they are
independent of the neighbours' order, where RVO2's incremental solver is not up to ties. Two
conventions for exact ties are sim/orca.py's, as they must be for the two to agree: the right
leg when the relative velocity lies on the axis, and coincident agents at equal velocities
pushed along +x (lower index) and -x.

Scenario: CrowdNav's circle crossing, n humans on a circle of radius 4 m, each start jittered by
U(-0.5, 0.5) m per axis and drawn again while closer than 0.3 + 0.3 + 0.2 m (radii plus
CrowdNav's discomfort distance) to a placed human's start or goal or to the robot's start
(0, -4) or goal (0, 4) (robot radius 0.3 m); goal = -start, at rest, v_pref 1 m/s. The robot
is invisible (absent).

Reported, over `--seeds` scenes of `--duration` s at the config's dt:
(a) one step: from the same states (those of the numpy trajectory), |v_jax - v_numpy| over
    agents and steps: max, p99 and the share within 1e-4 m/s (float32 JAX against float64 numpy;
    --x64 runs JAX in float64), split by whether the program was feasible, and for the
    agent-steps over 1e-4 m/s how close to contact their nearest neighbour was;
(b) trajectories, each model run on its own from the same start: the largest position gap and
    the first time a gap exceeds 1 cm. ORCA's choices are discontinuous (which leg, which
    constraint is active), so a rounding difference grows into a different trajectory: the
    gap measures chaos, not a bug;
(c) the smallest human-human centre distance in both (CrowdNav's humans: 2 x 0.3 m means
    contact; ORCA keeps 2 x 0.31 m up to one step's overlap).
Writes DIR/orca_agreement.json (with "config", the resolved tree; the humans: env.orca) and
prints a short table.
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from pathlib import Path

import numpy as np

TOL = 1e-9  # feasibility slack of the enumeration (float64)


# ----------------------------------------------------------------------------- scenario


def circle_crossing(seed: int, n: int, *, radius: float = 4.0, noise: float = 0.5,
                    human_radius: float = 0.3, robot_radius: float = 0.3,
                    discomfort: float = 0.2) -> np.ndarray:
    """CrowdNav's circle-crossing starts (n, 2) m (goals are -starts), by rejection."""
    rng = np.random.default_rng(seed)
    robot = np.array([[0.0, -radius], [0.0, radius]])
    starts: list[np.ndarray] = []
    while len(starts) < n:
        angle = rng.random() * 2 * math.pi
        p = radius * np.array([math.cos(angle), math.sin(angle)]) + rng.uniform(-noise, noise, 2)
        near_robot = np.min(np.linalg.norm(robot - p, axis=1)) < human_radius + robot_radius \
            + discomfort
        others = np.array(starts + [-s for s in starts]).reshape(-1, 2)
        near_human = len(starts) > 0 and np.min(np.linalg.norm(others - p, axis=1)) < \
            2 * human_radius + discomfort
        if not (near_robot or near_human):
            starts.append(p)
    return np.array(starts)


# ----------------------------------------------------------------------------- numpy ORCA


def _rot(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _closest_on_circle(y: np.ndarray, centre: np.ndarray, r: float, fallback: np.ndarray):
    """(closest point of the circle to y, outward unit normal there)."""
    d = y - centre
    n = np.linalg.norm(d)
    normal = d / n if n > 0 else fallback
    return centre + r * normal, normal


def half_plane(rel_pos, rel_vel, velocity, combined_radius, *, tau, dt, tie):
    """(n, c): permitted velocities n . v >= c for agent a against b.

    rel_pos = p_b - p_a, rel_vel = v_a - v_b; the closest point q of the truncated velocity
    obstacle's boundary to rel_vel, u = q - rel_vel, n the outward normal at q,
    c = n . (velocity + u / 2). tie: +-1, the x direction for coincident agents."""
    x, y, big_r = np.asarray(rel_pos, float), np.asarray(rel_vel, float), float(combined_radius)
    dist = float(np.linalg.norm(x))
    fallback = np.array([float(tie), 0.0])
    if dist <= big_r:  # overlapping: the disc (x / dt, R / dt)
        q, n = _closest_on_circle(y, x / dt, big_r / dt, fallback)
    else:
        alpha = math.asin(big_r / dist)
        axis = x / dist
        centre, r = x / tau, big_r / tau
        tangent_len = math.sqrt(dist * dist - big_r * big_r) / tau
        best = None
        # right leg first: on an exact tie (rel_vel on the axis) RVO2 takes the right leg
        for sign in (-1.0, 1.0):
            leg = _rot(axis, sign * alpha)
            start = tangent_len * leg
            s = max(0.0, float(np.dot(y - start, leg)))
            q_leg = start + s * leg
            normal = _rot(leg, sign * math.pi / 2)  # away from the cone's axis
            gap = float(np.linalg.norm(y - q_leg))
            if best is None or gap < best[0]:
                best = (gap, q_leg, normal)
        # the arc: directions from the centre within (pi/2 - alpha) of -axis
        d = y - centre
        nd = np.linalg.norm(d)
        direction = d / nd if nd > 0 else -axis
        if float(np.dot(direction, -axis)) > math.cos(math.pi / 2 - alpha):
            q_arc = centre + r * direction
            gap = float(np.linalg.norm(y - q_arc))
            if gap < best[0]:
                best = (gap, q_arc, direction)
        _, q, n = best
    u = q - y
    return n, float(np.dot(n, np.asarray(velocity, float) + 0.5 * u))


def _feasible(v: np.ndarray, normals: np.ndarray, offsets: np.ndarray, vmax: float):
    """Boolean (M,) of candidates v (M, 2) inside every half-plane and the disc."""
    inside = np.all(v @ normals.T >= offsets[None, :] - TOL * (1 + np.abs(offsets)), axis=1)
    return inside & (np.linalg.norm(v, axis=1) <= vmax * (1 + TOL) + TOL)


def _line_circle(normals, offsets, vmax):
    """Intersections of the lines n . v = c with |v| = vmax; (M, 2)."""
    out = []
    for n, c in zip(normals, offsets, strict=True):
        if abs(c) <= vmax:
            h = math.sqrt(vmax * vmax - c * c)
            perp = np.array([-n[1], n[0]])
            out += [c * n + h * perp, c * n - h * perp]
    return np.array(out).reshape(-1, 2)


def _pair_intersections(normals, offsets):
    out = []
    for i, j in itertools.combinations(range(len(offsets)), 2):
        a = np.array([normals[i], normals[j]])
        if abs(np.linalg.det(a)) > 1e-12:
            out.append(np.linalg.solve(a, [offsets[i], offsets[j]]))
    return np.array(out).reshape(-1, 2)


def solve_enumerated(normals: np.ndarray, offsets: np.ndarray, preferred: np.ndarray,
                     vmax: float) -> tuple[np.ndarray, bool]:
    """(velocity (2,), feasible): nearest to `preferred` in {n . v >= c} and |v| <= vmax, else
    argmin over the disc of max_j (c_j - n_j . v). normals (K, 2) unit, offsets (K,)."""
    pref = np.asarray(preferred, float)
    speed = np.linalg.norm(pref)
    cands = [pref[None], (pref * (vmax / speed) if speed > 0 else pref)[None]]
    if len(offsets):
        proj = pref[None] + (offsets - normals @ pref)[:, None] * normals
        cands += [proj, _pair_intersections(normals, offsets),
                  _line_circle(normals, offsets, vmax)]
    cands = np.concatenate(cands)
    ok = _feasible(cands, normals, offsets, vmax)
    if np.any(ok):
        good = cands[ok]
        return good[np.argmin(np.linalg.norm(good - pref, axis=1))], True
    # least penetration: candidates with one, two (on the circle) or three active planes
    cands = [vmax * normals]
    for i, j in itertools.combinations(range(len(offsets)), 2):
        dn = normals[i] - normals[j]
        ln = np.linalg.norm(dn)
        if ln > 1e-12:
            cands.append(_line_circle((dn / ln)[None], np.array([(offsets[i] - offsets[j]) / ln]),
                                      vmax))
    for i, j, k in itertools.combinations(range(len(offsets)), 3):
        a = np.column_stack([normals[[i, j, k]], np.ones(3)])
        if abs(np.linalg.det(a)) > 1e-12:
            sol = np.linalg.solve(a, offsets[[i, j, k]])
            if np.linalg.norm(sol[:2]) <= vmax * (1 + TOL):
                cands.append(sol[None, :2])
    cands = np.concatenate(cands)
    penetration = np.max(offsets[None, :] - cands @ normals.T, axis=1)
    return cands[np.argmin(penetration)], False


def numpy_velocities(pos, vel, goals, v_pref, config) -> tuple[np.ndarray, np.ndarray]:
    """The ORCA velocities (P, 2) and whether each agent's program was feasible (P,)."""
    n_agents = len(pos)
    out = np.zeros((n_agents, 2))
    feasible = np.ones(n_agents, bool)
    radius = config.radius + config.radius_margin
    for a in range(n_agents):
        dist = np.linalg.norm(pos - pos[a], axis=1)
        others = [b for b in np.argsort(dist, kind="stable")
                  if b != a and dist[b] < config.neighbour_distance][:config.max_neighbours]
        planes = [half_plane(pos[b] - pos[a], vel[a] - vel[b], vel[a], 2 * radius,
                             tau=config.time_horizon, dt=config.dt, tie=1.0 if a < b else -1.0)
                  for b in others]
        normals = np.array([p[0] for p in planes]).reshape(-1, 2)
        offsets = np.array([p[1] for p in planes])
        d = goals[a] - pos[a]
        pref = v_pref[a] * d / max(float(np.linalg.norm(d)), config.goal_stop_radius)
        out[a], feasible[a] = solve_enumerated(normals, offsets, pref,
                                               config.max_speed_factor * v_pref[a])
    return out, feasible


# ----------------------------------------------------------------------------- runs


def _min_distance(traj: np.ndarray) -> float:
    """Smallest centre distance between two humans over a trajectory (T, P, 2)."""
    d = np.linalg.norm(traj[:, :, None] - traj[:, None], axis=-1)
    i, j = np.triu_indices(traj.shape[1], 1)
    return float(np.min(d[:, i, j]))


def run_seed(seed: int, n_humans: int, n_steps: int, config, jax_velocities) -> dict:
    """Both trajectories and the one-step errors along the numpy one, for one scene."""
    start = circle_crossing(seed, n_humans)
    goals, v_pref = -start, np.ones(n_humans)
    pos, vel = start.copy(), np.zeros_like(start)
    traj_np, errors, feasible_all, contact = [pos.copy()], [], [], []
    combined = 2 * (config.radius + config.radius_margin)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        v_np, feasible = numpy_velocities(pos, vel, goals, v_pref, config)
        v_jx = jax_velocities(pos, vel, goals, v_pref)
        errors.append(np.linalg.norm(v_jx - v_np, axis=1))
        feasible_all.append(feasible)
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        dist[np.arange(n_humans), np.arange(n_humans)] = np.inf
        contact.append(np.min(np.abs(dist - combined), axis=1))
        vel = v_np
        pos = pos + config.dt * vel
        traj_np.append(pos.copy())
    numpy_s = time.perf_counter() - t0
    pos, vel = start.copy(), np.zeros_like(start)
    traj_jx = [pos.copy()]
    for _ in range(n_steps):
        vel = jax_velocities(pos, vel, goals, v_pref)
        pos = pos + config.dt * vel
        traj_jx.append(pos.copy())
    traj_np, traj_jx = np.array(traj_np), np.array(traj_jx)
    gap = np.max(np.linalg.norm(traj_np - traj_jx, axis=-1), axis=1)  # (T + 1,)
    over = np.flatnonzero(gap > 0.01)
    feasible_all = np.concatenate(feasible_all)
    return {"seed": seed, "errors": np.concatenate(errors), "feasible": feasible_all,
            "contact_gap": np.concatenate(contact),
            "infeasible_agent_steps": int(np.sum(~feasible_all)),
            "max_gap_m": float(np.max(gap)),
            "first_gap_over_1cm_s": None if len(over) == 0 else float(over[0] * config.dt),
            "min_distance_numpy_m": _min_distance(traj_np),
            "min_distance_jax_m": _min_distance(traj_jx), "numpy_s": numpy_s}


def main(argv=None) -> dict:
    from shine_cli.config import add_config_arguments, config_dict, resolve

    parser = argparse.ArgumentParser(prog="python -m benchmarks.orca_agreement",
                                     description=__doc__.split("\n\n")[0],
                                     epilog="the ORCA humans are the config tree's env.orca "
                                     "(e.g. --set env.orca.time_horizon=3)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seeds", type=int, default=10, help="scenes (seeds 0..N-1)")
    parser.add_argument("--humans", type=int, default=10, help="humans per scene")
    parser.add_argument("--duration", type=float, default=25.0, help="s per scene")
    parser.add_argument("--x64", action="store_true", help="run the JAX side in float64")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    tree = resolve(args)

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from shine_sim import orca
    from shine_sim.evaluation.metrics import write_json
    from shine_sim.social_force import CrowdState

    config = tree.env.orca
    dtype = jnp.float64 if args.x64 else jnp.float32
    velocities = jax.jit(orca.new_velocities, static_argnames="config")

    def jax_velocities(pos, vel, goals, v_pref):
        state = CrowdState(positions=jnp.asarray(pos, dtype), velocities=jnp.asarray(vel, dtype),
                           goals=jnp.asarray(goals, dtype),
                           desired_speed=jnp.asarray(v_pref, dtype),
                           mask=jnp.ones(len(pos), bool))
        return np.asarray(velocities(state, config=config), np.float64)

    n_steps = int(round(args.duration / config.dt))
    combined = 2 * (config.radius + config.radius_margin)
    t0 = time.perf_counter()
    runs = [run_seed(s, args.humans, n_steps, config, jax_velocities) for s in range(args.seeds)]
    wall = time.perf_counter() - t0
    err = np.concatenate([r.pop("errors") for r in runs])
    feasible = np.concatenate([r.pop("feasible") for r in runs])
    contact = np.concatenate([r.pop("contact_gap") for r in runs])
    outlier = err > 1e-4

    def summary(e):
        return {"agent_steps": int(e.size), "max_m_per_s": float(np.max(e, initial=0.0)),
                "p99_m_per_s": float(np.quantile(e, 0.99)) if e.size else None,
                "share_within_1e-4": float(np.mean(e <= 1e-4)) if e.size else None}

    firsts = [r["first_gap_over_1cm_s"] for r in runs]
    report = {
        "scenario": {"name": "circle_crossing", "humans": args.humans, "circle_radius_m": 4.0,
                     "noise_m": 0.5, "seeds": list(range(args.seeds)),
                     "duration_s": n_steps * config.dt, "steps": n_steps},
        "jax_dtype": "float64" if args.x64 else "float32",
        "one_step": {**summary(err), "feasible": summary(err[feasible]),
                     "infeasible": summary(err[~feasible]),
                     "over_1e-4": {"agent_steps": int(np.sum(outlier)),
                                   "max_contact_gap_m": float(np.max(contact[outlier],
                                                                     initial=0.0))}},
        "trajectory": {"max_gap_m": max(r["max_gap_m"] for r in runs),
                       "first_gap_over_1cm_s": firsts,
                       "note": "independent runs diverge chaotically (discrete choices of "
                               "active constraints); the gap is not an error bound"},
        "min_distance_m": {"numpy": min(r["min_distance_numpy_m"] for r in runs),
                           "jax": min(r["min_distance_jax_m"] for r in runs)},
        "per_seed": runs, "wall_s": wall, "config": config_dict(tree),
    }
    out = args.out / "orca_agreement.json"
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(report, out)
    one, tr = report["one_step"], report["trajectory"]
    print(f"ORCA agreement: {args.seeds} circle-crossing scenes x {args.humans} humans x "
          f"{n_steps} steps ({report['jax_dtype']} JAX vs float64 numpy), {wall:.1f} s")
    print(f"  one step   max {one['max_m_per_s']:.2e}  p99 {one['p99_m_per_s']:.2e} m/s  "
          f"within 1e-4: {one['share_within_1e-4']:.4f} of {one['agent_steps']}")
    for kind in ("feasible", "infeasible"):
        part = one[kind]
        if part["agent_steps"]:
            print(f"    {kind:10s} max {part['max_m_per_s']:.2e}  p99 "
                  f"{part['p99_m_per_s']:.2e} m/s  within 1e-4: "
                  f"{part['share_within_1e-4']:.4f} of {part['agent_steps']}")
    if one["over_1e-4"]["agent_steps"]:
        print(f"    the {one['over_1e-4']['agent_steps']} agent-steps over 1e-4 m/s all have a "
              f"neighbour within {one['over_1e-4']['max_contact_gap_m']:.1e} m of contact "
              f"(centre distance {combined:.2f} m): the legs' direction rests on "
              f"|x|^2 - R^2 ~ 0, which float32 positions resolve poorly")
    fmt = ", ".join("-" if f is None else f"{f:.2f}" for f in firsts)
    print(f"  trajectory max gap {tr['max_gap_m']:.3f} m; first gap > 1 cm at [{fmt}] s")
    print(f"  min human-human distance  numpy {report['min_distance_m']['numpy']:.4f} m  "
          f"jax {report['min_distance_m']['jax']:.4f} m")
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main()
