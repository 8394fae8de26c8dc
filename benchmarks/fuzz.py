"""Fuzz the planner step with random and degenerate observations (issue 27, item 2).

    python -m benchmarks.fuzz --out DIR [--scenes 10000] [--planners lmpcc gmpcc shine]
        [--seed 0] [--chunk 1000] [--steps 1] [--prediction kalman|observed]
        [--guidance-samples N]

Every planner kind is built as the robot runs it (``shine_jax.export.build_planner``: Kalman
prediction by default, shine with the shipped "all" weights, P = 12 pedestrian slots, the shape
of the export; on a GPU the batch schedules of ``shine_sim.bench.batch_schedules``). Each scene is
``Planner.init`` then ``--steps`` steps in one lax.scan with the state carried, vmapped over
``--chunk`` scenes per jitted call. Between steps the robot drives its command for one control
period (unicycle; its measured velocity becomes the command) and the pedestrians move at their
observed velocities; non-finite values stay non-finite.

Scene kinds (SCENE_KINDS; assigned round robin, so every kind appears once N >= 15): crowd
(0 to 12 pedestrians present through the mask, random pose, speed and goal ahead), overlapping
(2+ pedestrians at one point), robot_in_pedestrian, pedestrian_on_goal, goal_behind,
goal_at_robot (exactly, or 1e-6 m away), zero_speed (robot and pedestrians at rest),
huge_speed (robot v or omega, or pedestrian velocities, of 1e3), reverse_speed (robot v < 0),
nonfinite_robot (NaN / +-inf in the pose, velocity or goal), nonfinite_pedestrian (in tracked
slots: positions or velocities), nonfinite_masked (in untracked slots only), nonfinite_anywhere
(each entry of the observation non-finite with probability 0.15), far_10km (the whole scene
10 km from the origin), far_10km_nonfinite_pedestrian.

Checks per step (limits from MPCConfig: v_min, v_max, w_max, brake_deceleration,
control_period; ``mpc._brake_command``):
- nonfinite: a command entry is not finite.
- out_of_limits: not (v_min <= v <= v_max and |omega| <= w_max), except the brake: with
  info.fallback set the command may be [max(v_seen - brake_deceleration x control_period,
  v_min), 0] with v_seen the measured speed (0 when that is not finite), which exceeds v_max
  when the robot is measured faster than that (huge_speed: counted as brake_above_v_max).
- contract (the planner module docstring: "bad pedestrian entries are dropped (masked), a bad
  robot state or goal gives the brake command with info.invalid_input set"):
  invalid_flag: info.invalid_input != (pose, velocity or goal not all finite);
  invalid_not_brake: an invalid input without info.fallback or without the brake command;
  fallback_not_brake: info.fallback with a command other than the brake (on_failure="brake");
  plan_nonfinite: info.plan not finite while info.fallback is clear (a non-finite solve turned
  into the brake without the flag);
  pedestrian_drop: a scene with non-finite entries in tracked slots gives commands different
  (beyond 1e-5, any step) from its twin (``drop_twin``): slots with a non-finite position
  untracked and zeroed; a finite position with a non-finite velocity kept with the velocity
  zeroed (``--velocity-rule zero``, the code's rule and the only one that matters under
  prediction="kalman", which ignores velocities) or untracked (``drop``: "dropped (masked)"
  read literally; under prediction="observed" the planner does not do that).
The benchmark always exits 0 (it reports); tests/test_fuzz.py asserts on a subset.
Writes DIR/fuzz.json (strict JSON; per planner and per scene kind: counts, shares, violations
and up to MAX_EXAMPLES failing inputs, non-finite values written as the strings "nan", "inf",
"-inf") and prints the table.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np

PROG = "python -m benchmarks.fuzz"
P = 12  #: pedestrian slots (the exported planner's shape)
SCENE_KINDS = ("crowd", "overlapping", "robot_in_pedestrian", "pedestrian_on_goal",
               "goal_behind", "goal_at_robot", "zero_speed", "huge_speed", "reverse_speed",
               "nonfinite_robot", "nonfinite_pedestrian", "nonfinite_masked",
               "nonfinite_anywhere", "far_10km", "far_10km_nonfinite_pedestrian")
CONTRACT = ("invalid_flag", "invalid_not_brake", "fallback_not_brake", "plan_nonfinite",
            "pedestrian_drop")
FIELDS = ("robot_pose", "robot_velocity", "goal", "pedestrian_positions",
          "pedestrian_velocities", "pedestrian_mask")
HUGE = 1e3  #: m/s (and rad/s) of huge_speed
FAR = 1e4  #: m of far_10km
MAX_EXAMPLES = 3
DROP_ATOL = 1e-5
VELOCITY_RULES = ("zero", "drop")  #: see drop_twin


# ----------------------------------------------------------------------------------------------
# Scenes (numpy, seeded)

def _bad_values(rng, n):
    return rng.choice(np.array([np.nan, np.inf, -np.inf], np.float32), n)


def _spoil(rng, a: np.ndarray, n_max: int = 3) -> None:
    """Set 1..n_max random entries of a (in place) to NaN / +-inf."""
    flat = a.reshape(-1)
    k = rng.integers(1, min(n_max, flat.size) + 1)
    flat[rng.choice(flat.size, k, replace=False)] = _bad_values(rng, k)


def _scene(rng, kind: str) -> dict:
    psi = rng.uniform(-np.pi, np.pi)
    pose = np.array([*rng.uniform(-5, 5, 2), psi], np.float32)
    vel = np.array([rng.uniform(0, 1.5), rng.uniform(-1.1, 1.1)], np.float32)
    ang = psi + rng.uniform(-np.pi / 2, np.pi / 2)
    dist = rng.uniform(3, 25)
    goal = (pose[:2] + dist * np.array([np.cos(ang), np.sin(ang)])).astype(np.float32)
    n_min = {"overlapping": 2, "robot_in_pedestrian": 1, "pedestrian_on_goal": 1,
             "nonfinite_pedestrian": 1, "far_10km_nonfinite_pedestrian": 1}.get(kind, 0)
    n_max = P - 1 if kind == "nonfinite_masked" else P
    n = int(rng.integers(n_min, n_max + 1))
    mask = np.zeros(P, bool)
    mask[rng.choice(P, n, replace=False)] = True
    mid = (pose[:2] + goal) / 2
    pos = (mid + rng.uniform(-1, 1, (P, 2)) * (dist / 2 + 3)).astype(np.float32)
    pvel = rng.normal(0, 0.8, (P, 2)).astype(np.float32)
    present = np.flatnonzero(mask)
    if kind == "overlapping":
        k = rng.integers(2, n + 1)
        on_line = pose[:2] + rng.uniform(1, dist) * (goal - pose[:2]) / dist
        pos[present[:k]] = on_line + rng.choice([0.0, 1e-6, 0.05]) * rng.normal(size=(k, 2))
    elif kind == "robot_in_pedestrian":
        pos[present[0]] = pose[:2] + rng.uniform(-0.2, 0.2, 2) * rng.integers(0, 2)
    elif kind == "pedestrian_on_goal":
        pos[present[0]] = goal + rng.uniform(-0.1, 0.1, 2) * rng.integers(0, 2)
        pvel[present[0]] = 0.0
    elif kind == "goal_behind":
        back = psi + np.pi + rng.uniform(-np.pi / 2, np.pi / 2)
        goal = (pose[:2] + dist * np.array([np.cos(back), np.sin(back)])).astype(np.float32)
    elif kind == "goal_at_robot":
        goal = pose[:2] + rng.choice([0.0, 1e-6]) * np.array([1.0, 0.0], np.float32)
    elif kind == "zero_speed":
        vel[:] = 0.0
        pvel[:] = 0.0
    elif kind == "huge_speed":
        which = rng.random(3) < 0.5
        which[rng.integers(3)] = True
        if which[0]:
            vel[0] = HUGE
        if which[1]:
            vel[1] = rng.choice([-HUGE, HUGE])
        if which[2]:
            pvel[:] = HUGE * rng.choice([-1.0, 1.0], (P, 2))
    elif kind == "reverse_speed":
        vel[0] = -rng.uniform(0.1, 3.0)
    elif kind == "nonfinite_robot":
        robot = np.concatenate([pose, vel, goal])
        _spoil(rng, robot)
        pose, vel, goal = robot[:3], robot[3:5], robot[5:]
    elif kind in ("nonfinite_pedestrian", "far_10km_nonfinite_pedestrian"):
        slots = rng.choice(present, rng.integers(1, n + 1), replace=False)
        for s in slots:
            _spoil(rng, pos[s] if rng.random() < 0.5 else pvel[s], 2)
    elif kind == "nonfinite_masked":
        absent = np.flatnonzero(~mask)
        for s in rng.choice(absent, rng.integers(1, absent.size + 1), replace=False):
            _spoil(rng, pos[s] if rng.random() < 0.5 else pvel[s], 2)
    elif kind == "nonfinite_anywhere":
        for a in (pose, vel, goal, pos, pvel):
            bad = rng.random(a.shape) < 0.15
            a[bad] = _bad_values(rng, int(bad.sum()))
    if kind.startswith("far_10km"):
        ang_far = rng.uniform(-np.pi, np.pi)
        shift = (FAR * np.array([np.cos(ang_far), np.sin(ang_far)])).astype(np.float32)
        pose = pose.copy()
        pose[:2] += shift
        goal = goal + shift
        pos = pos + shift
    return {"robot_pose": pose.astype(np.float32), "robot_velocity": vel.astype(np.float32),
            "goal": np.asarray(goal, np.float32), "pedestrian_positions": pos.astype(np.float32),
            "pedestrian_velocities": pvel.astype(np.float32), "pedestrian_mask": mask}


def generate(n: int, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """n scenes: (observation arrays with a leading scene axis, kind labels (n,) str). Kinds
    round robin over SCENE_KINDS; scene i depends only on (seed, i)."""
    kinds = np.array([SCENE_KINDS[i % len(SCENE_KINDS)] for i in range(n)])
    scenes = [_scene(np.random.default_rng([seed, i]), str(kinds[i])) for i in range(n)]
    obs = {f: np.stack([s[f] for s in scenes]) if n else np.zeros((0,)) for f in FIELDS}
    return obs, kinds


def robot_invalid(obs: dict[str, np.ndarray]) -> np.ndarray:
    """(n,) bool: the pose, velocity or goal has a non-finite entry (invalid_input expected)."""
    return ~(np.isfinite(obs["robot_pose"]).all(-1) & np.isfinite(obs["robot_velocity"]).all(-1)
             & np.isfinite(obs["goal"]).all(-1))


def drop_twin(obs: dict[str, np.ndarray], velocity_rule: str = "zero"
              ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """What the planner must see instead of the non-finite pedestrian entries, and (n,) bool:
    scenes with a tracked slot holding one.

    A tracked slot with a non-finite position is untracked and zeroed ("dropped (masked)", the
    planner module docstring). One with a finite position and a non-finite velocity: with
    velocity_rule "drop" the same (the docstring read literally), with "zero" it stays tracked
    with the velocity zeroed (what Planner._step does; prediction="kalman" ignores velocities,
    so there either rule's twin is the same observation for the planner except for the mask).
    """
    if velocity_rule not in VELOCITY_RULES:
        raise ValueError(f"velocity_rule must be one of {VELOCITY_RULES}")
    bad_pos = ~np.isfinite(obs["pedestrian_positions"]).all(-1)
    bad_vel = ~np.isfinite(obs["pedestrian_velocities"]).all(-1)
    drop = bad_pos | (bad_vel if velocity_rule == "drop" else False)
    twin = {f: obs[f].copy() for f in FIELDS}
    twin["pedestrian_positions"][drop] = 0.0
    twin["pedestrian_velocities"][drop | bad_vel] = 0.0
    twin["pedestrian_mask"] = obs["pedestrian_mask"] & ~drop
    return twin, (obs["pedestrian_mask"] & (bad_pos | bad_vel)).any(-1)


# ----------------------------------------------------------------------------------------------
# The planner runs (jax)

def build(kind: str, prediction: str = "kalman", guidance_samples: int | None = None,
          unguided_backup: bool = True):
    """The planner of one kind as exported (shine: shipped "all" weights), batch schedules of
    this backend."""
    from shine_sim.bench import batch_schedules

    from shine_jax import export

    schedule, backup, unroll = batch_schedules()
    overrides = {"mpc": {"schedule": schedule, "stage_unroll": unroll},
                 "backup_schedule": backup, "unguided_backup": unguided_backup}
    if guidance_samples is not None:
        overrides["guidance"] = {"n_samples": guidance_samples}
    return export.build_planner(kind, prediction=prediction, **overrides)


def _checks(obs, command, info, mcfg):
    import jax.numpy as jnp

    fin = lambda a: jnp.all(jnp.isfinite(a))
    robot_ok = fin(obs.robot_pose) & fin(obs.robot_velocity) & fin(obs.goal)
    v, w = command[0], command[1]
    v0 = obs.robot_velocity[0]
    v_seen = jnp.where(jnp.isfinite(v0), v0, 0.0)
    brake_v = jnp.maximum(v_seen - mcfg.brake_deceleration * mcfg.control_period, mcfg.v_min)
    is_brake = (jnp.abs(v - brake_v) <= 1e-6 * jnp.maximum(1.0, jnp.abs(brake_v))) & (w == 0)
    finite = fin(command)
    eps = 1e-6
    in_box = (v >= mcfg.v_min - eps) & (v <= mcfg.v_max + eps) & (jnp.abs(w) <= mcfg.w_max + eps)
    in_limits = finite & (in_box | (info.fallback & is_brake))
    out = {"nonfinite": ~finite, "out_of_limits": ~in_limits,
           "fallback": info.fallback, "invalid_input": info.invalid_input,
           "brake_above_v_max": info.fallback & is_brake & (v > mcfg.v_max + eps),
           "invalid_flag": info.invalid_input != ~robot_ok,
           "invalid_not_brake": ~robot_ok & ~(info.fallback & is_brake),
           "plan_nonfinite": ~info.fallback & ~fin(info.plan)}
    out["fallback_not_brake"] = (info.fallback & ~is_brake if mcfg.on_failure == "brake"
                                 else jnp.zeros((), bool))
    return out


def _advance(obs, command, dt):
    import jax.numpy as jnp

    x, y, psi = obs.robot_pose[0], obs.robot_pose[1], obs.robot_pose[2]
    v, w = command[0], command[1]
    pose = jnp.stack([x + v * jnp.cos(psi) * dt, y + v * jnp.sin(psi) * dt, psi + w * dt])
    # A non-finite velocity moves nobody (the twin of drop_twin zeroes it): positions stay
    # comparable; a non-finite position stays non-finite.
    vel_ok = jnp.all(jnp.isfinite(obs.pedestrian_velocities), -1, keepdims=True)
    ped_vel = jnp.where(vel_ok, obs.pedestrian_velocities, 0.0)
    return obs.replace(robot_pose=pose, robot_velocity=command,
                       pedestrian_positions=obs.pedestrian_positions + dt * ped_vel)


def make_runner(planner, steps: int = 1):
    """jit(vmap(scene)): (observation batch, keys (B, 2)) -> (commands (B, S, 2), checks
    {name: (B, S) bool}); scene = init, then steps steps in a lax.scan, state carried."""
    import jax

    mcfg = planner.config.mpc

    def scene(obs, key):
        state = planner.init(obs, key=key)

        def body(carry, _):
            state, obs = carry
            command, state, info = planner.step(state, obs)
            out = (command, _checks(obs, command, info, mcfg))
            return (state, _advance(obs, command, mcfg.control_period)), out

        return jax.lax.scan(body, (state, obs), None, length=steps)[1]

    return jax.jit(jax.vmap(scene))


def run_planner(planner, obs: dict[str, np.ndarray], steps: int = 1, chunk: int = 1000,
                progress: str | None = None, key_ids: np.ndarray | None = None
                ) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Every scene through the planner, chunk scenes per jitted call (the last chunk padded),
    scene i with the guidance key PRNGKey(key_ids[i]) (default i): (commands (n, S, 2), checks
    {name: (n, S) bool}, seconds of the first (compiling) call)."""
    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from shine_jax.planner import Observation

    n = len(obs["pedestrian_mask"])
    chunk = max(1, min(chunk, n))
    runner = make_runner(planner, steps)
    key_ids = np.arange(n) if key_ids is None else np.asarray(key_ids)
    keys = np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.asarray(key_ids)))
    commands, checks, first = [], [], 0.0
    bar = tqdm(range(0, n, chunk), desc=progress, unit="chunk", disable=progress is None)
    for start in bar:
        idx = np.minimum(np.arange(start, start + chunk), n - 1)
        batch = Observation(**{f: jnp.asarray(obs[f][idx]) for f in FIELDS})
        t0 = time.perf_counter()
        c, k = jax.block_until_ready(runner(batch, jnp.asarray(keys[idx])))
        if start == 0:
            first = time.perf_counter() - t0
        real = min(chunk, n - start)
        commands.append(np.asarray(c)[:real])
        checks.append({name: np.asarray(v)[:real] for name, v in k.items()})
    return (np.concatenate(commands),
            {name: np.concatenate([c[name] for c in checks]) for name in checks[0]}, first)


# ----------------------------------------------------------------------------------------------
# Evaluation and report

def _plain(a: np.ndarray):
    """JSON-ready list of an array, non-finite floats as "nan" / "inf" / "-inf"."""
    if a.dtype == bool:
        return a.tolist()
    return [_plain(x) for x in a] if a.ndim else (
        float(a) if np.isfinite(a) else ("nan" if np.isnan(a) else ("inf" if a > 0 else "-inf")))


def evaluate(planner, obs: dict[str, np.ndarray], kinds: np.ndarray, steps: int = 1,
             chunk: int = 1000, progress: str | None = None,
             velocity_rule: str = "zero") -> dict:
    """Run the scenes (and the pedestrian-drop twins of those with non-finite tracked slots)
    and return {"per_scene": {check: (n,) bool, any step}, "commands", "shares": {fallback,
    invalid_input: (n,) mean over steps}, "seconds", "compile_seconds"}."""
    twin, has_bad = drop_twin(obs, velocity_rule)
    bad = np.flatnonzero(has_bad)
    both = {f: np.concatenate([obs[f], twin[f][bad]]) for f in FIELDS}
    t0 = time.perf_counter()
    key_ids = np.concatenate([np.arange(len(kinds)), bad])  # a twin plans with its scene's key
    commands, checks, first = run_planner(planner, both, steps, chunk, progress, key_ids)
    seconds = time.perf_counter() - t0
    n = len(kinds)
    per_scene = {name: checks[name][:n].any(-1) for name in checks
                 if name not in ("fallback", "invalid_input")}
    drop = np.zeros(n, bool)
    if bad.size:
        a, b = commands[bad], commands[n:]
        same = np.isclose(a, b, rtol=0, atol=DROP_ATOL) | (np.isnan(a) & np.isnan(b))
        drop[bad] = ~same.all((-1, -2))
    per_scene["pedestrian_drop"] = drop
    shares = {name: checks[name][:n].mean(-1) for name in ("fallback", "invalid_input")}
    return {"per_scene": per_scene, "commands": commands[:n], "shares": shares,
            "seconds": seconds, "compile_seconds": first}


def _examples(idx, obs, kinds, result, seed):
    out = []
    for i in idx[:MAX_EXAMPLES]:
        failed = [k for k, v in result["per_scene"].items() if v[i] and k != "brake_above_v_max"]
        out.append({"scene": int(i), "kind": str(kinds[i]), "failed": failed,
                    "regenerate": f"benchmarks.fuzz.generate({int(i) + 1}, seed={seed})[0] "
                                  f"row {int(i)}",
                    "observation": {f: _plain(obs[f][i]) for f in FIELDS},
                    "commands": _plain(result["commands"][i])})
    return out


def summarize(obs, kinds, result, seed: int = 0) -> dict:
    """{kind or "all": row} with count, nonfinite_commands, out_of_limit_commands,
    fallback_share, invalid_input_share, brake_above_v_max, contract_violations {name: count},
    contract_violations_total, failing (scenes with any failure), examples."""
    ps = result["per_scene"]
    fail = ps["nonfinite"] | ps["out_of_limits"]
    for name in CONTRACT:
        fail = fail | ps[name]
    rows = {}
    for label in (*SCENE_KINDS, "all"):
        sel = np.ones(len(kinds), bool) if label == "all" else kinds == label
        if not sel.any():
            continue
        viol = {name: int(ps[name][sel].sum()) for name in CONTRACT}
        rows[label] = {
            "count": int(sel.sum()), "nonfinite_commands": int(ps["nonfinite"][sel].sum()),
            "out_of_limit_commands": int(ps["out_of_limits"][sel].sum()),
            "fallback_share": float(result["shares"]["fallback"][sel].mean()),
            "invalid_input_share": float(result["shares"]["invalid_input"][sel].mean()),
            "brake_above_v_max": int(ps["brake_above_v_max"][sel].sum()),
            "contract_violations": viol, "contract_violations_total": int(sum(viol.values())),
            "failing": int((fail & sel).sum()),
            "examples": [] if label == "all" else _examples(np.flatnonzero(fail & sel), obs,
                                                            kinds, result, seed)}
    return rows


def table(report: dict) -> str:
    lines = ["| planner | scene kind | scenes | non-finite | out of limits | fallback | "
             "invalid_input | contract violations | brake > v_max |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, entry in report["planners"].items():
        for kind, r in entry["kinds"].items():
            viol = ", ".join(f"{k} {v}" for k, v in r["contract_violations"].items() if v) or "0"
            lines.append(f"| {name} | {kind} | {r['count']} | {r['nonfinite_commands']} | "
                         f"{r['out_of_limit_commands']} | {r['fallback_share']:.3f} | "
                         f"{r['invalid_input_share']:.3f} | {viol} | {r['brake_above_v_max']} |")
    return "\n".join(lines) + "\n"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--scenes", type=int, default=10000)
    p.add_argument("--planners", nargs="+", choices=("lmpcc", "gmpcc", "shine"),
                   default=["lmpcc", "gmpcc", "shine"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=1000, help="scenes per jitted batch")
    p.add_argument("--steps", type=int, default=1, help="steps per scene (lax.scan)")
    p.add_argument("--prediction", choices=("kalman", "observed"), default="kalman",
                   help="PlannerConfig.prediction (kalman: the export's)")
    p.add_argument("--velocity-rule", choices=VELOCITY_RULES, default="zero",
                   help="pedestrian_drop's twin for a tracked slot with a finite position and a "
                        "non-finite velocity: zero (kept, velocity 0: the code) or drop "
                        "(masked: the docstring read literally); see drop_twin")
    p.add_argument("--guidance-samples", type=int, default=None,
                   help="GuidanceConfig.n_samples (default: the config's, 64)")
    args = p.parse_args(argv)
    for name in ("scenes", "chunk", "steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    obs, kinds = generate(args.scenes, args.seed)
    report = {
        "benchmark": "fuzz", "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind, "backend": jax.default_backend(),
        "jax": jax.__version__, "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "pedestrian_slots": P, "scene_kinds": list(SCENE_KINDS),
        "expected_invalid_scenes": int(robot_invalid(obs).sum()),
        "definitions": {"counts": "scenes with the failure at any step",
                        "shares": "mean over scenes and steps",
                        "checks": "see the benchmarks.fuzz module docstring"},
        "planners": {}}
    for name in args.planners:
        planner = build(name, args.prediction, args.guidance_samples)
        m = planner.config.mpc
        result = evaluate(planner, obs, kinds, args.steps, args.chunk, progress=name,
                          velocity_rule=args.velocity_rule)
        report["planners"][name] = {
            "limits": {"v_min": m.v_min, "v_max": m.v_max, "w_max": m.w_max,
                       "brake_deceleration": m.brake_deceleration,
                       "control_period": m.control_period, "on_failure": m.on_failure},
            "seconds": result["seconds"], "first_call_seconds": result["compile_seconds"],
            "kinds": summarize(obs, kinds, result, args.seed)}
    from benchmarks.common import write_report

    write_report(args.out, "fuzz.json", report)
    print(table(report), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
