"""Fuzz the planner step with random and degenerate observations (issue 27, item 2).

    python -m benchmarks.fuzz --out DIR [--scenes 10000] [--planners lmpcc gmpcc shine]
        [--seed 0] [--slot-shapes 0,12,64] [--exported 1000] [--chunk 1000] [--steps 1]
        [--set KEY=VALUE ...] [--config FILE] [--print-config]

(the planner is the config tree's, docs/config.md: e.g. --set planner.prediction=observed,
--set planner.guidance.n_samples=N)

Every planner kind is built as the robot runs it (``shine_jax.export.build_planner``: Kalman
prediction by default, shine with the shipped "all" weights; on a GPU the batch schedules of
``shine_sim.evaluation.bench.batch_schedules``). Each scene is ``Planner.init`` then ``--steps``
steps in one lax.scan with the state carried, vmapped over ``--chunk`` scenes per jitted call.
Between steps the robot drives its command for one control period (unicycle; its measured velocity
becomes the command) and the pedestrians move at their observed velocities; non-finite values
stay non-finite.

Pedestrian slots: scenes come in a few fixed slot counts P (``--slot-shapes``, SLOT_SHAPES =
0, 12, 64; 12 is the export's default), so that each planner compiles once per shape; scene i
is of kind SCENE_KINDS[i % 15] with shape (i // 15) % len(shapes) (``layout``: every kind meets
every shape once N >= 15 x len(shapes)), and depends only on (seed, i) (``scene``). 0 to P
pedestrians are tracked (the mask); a kind that needs more pedestrians than P allows (or, for
nonfinite_masked, a free slot) is the plain scene of its kind (with P = 0: no pedestrian
edit; huge_speed then speeds up the robot).

The exported step (``--exported N``, 0 = off): per planner and shape the step is exported
(``export.write_artifact`` into a temporary directory, this backend's platforms) and loaded
back (``runtime.load``); the first N scenes of each shape (and their pedestrian-drop twins) go
through it one at a time (``LoadedStep.init(observation, seed=scene id)``, then one call), with
the checks below for one step, reported under planners.NAME.exported. Each command is compared
with Planner.step's first command for the scene (the vmapped run above: command_max_abs_diff,
commands_differing beyond 1e-5); the scenes differing beyond 1e-5 are stepped again with
jit(Planner.step) one scene at a time (unbatched_max_abs_diff): vmap may reorder float
operations, and an ill-conditioned solve (overlapping pedestrians) amplifies that.

Scene kinds (SCENE_KINDS; assigned round robin): crowd
(0 to P pedestrians present through the mask, random pose, speed and goal ahead), overlapping
(2+ pedestrians at one point), robot_in_pedestrian, pedestrian_on_goal, goal_behind,
goal_at_robot (exactly, or 1e-6 m away), zero_speed (robot and pedestrians at rest),
huge_speed (robot v or omega, or pedestrian velocities, of 1e3), reverse_speed (robot v < 0),
nonfinite_robot (NaN / +-inf in the pose, velocity or goal), nonfinite_pedestrian (in tracked
slots: positions or velocities), nonfinite_masked (in untracked slots only), nonfinite_anywhere
(each entry of the observation non-finite with probability 0.15), far_10km (the whole scene
10 km from the origin), far_10km_nonfinite_pedestrian.

Checks per step (limits from MPCConfig: v_min, v_max, w_max, brake_deceleration,
control_period; ``mpc.brake_command``):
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
Writes DIR/fuzz.json (strict JSON; per planner, per scene kind ("kinds") and per slot shape
("shapes"): counts, shares, violations and (per kind) up to MAX_EXAMPLES failing inputs,
non-finite values written as the strings "nan", "inf", "-inf"; the same under "exported") and
prints the tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import time
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np

from benchmarks.common import add_config_arguments, config_dict, resolve
from shine_jax.kinds import KINDS

PROG = "python -m benchmarks.fuzz"
SLOT_SHAPES = (0, 12, 64)  #: pedestrian slot counts (each compiles once per planner)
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


def _scene(rng, kind: str, p: int) -> dict:
    psi = rng.uniform(-np.pi, np.pi)
    pose = np.array([*rng.uniform(-5, 5, 2), psi], np.float32)
    vel = np.array([rng.uniform(0, 1.5), rng.uniform(-1.1, 1.1)], np.float32)
    ang = psi + rng.uniform(-np.pi / 2, np.pi / 2)
    dist = rng.uniform(3, 25)
    goal = (pose[:2] + dist * np.array([np.cos(ang), np.sin(ang)])).astype(np.float32)
    n_min = {"overlapping": 2, "robot_in_pedestrian": 1, "pedestrian_on_goal": 1,
             "nonfinite_pedestrian": 1, "far_10km_nonfinite_pedestrian": 1}.get(kind, 0)
    n_max = max(p - 1, 0) if kind == "nonfinite_masked" else p
    n = int(rng.integers(min(n_min, n_max), n_max + 1))
    mask = np.zeros(p, bool)
    mask[rng.choice(p, n, replace=False)] = True
    mid = (pose[:2] + goal) / 2
    pos = (mid + rng.uniform(-1, 1, (p, 2)) * (dist / 2 + 3)).astype(np.float32)
    pvel = rng.normal(0, 0.8, (p, 2)).astype(np.float32)
    present = np.flatnonzero(mask)
    # A kind that needs more pedestrians (or a free slot) than there are slots is the plain
    # scene of its kind: no pedestrian edits.
    if kind == "overlapping" and n >= 2:
        k = rng.integers(2, n + 1)
        on_line = pose[:2] + rng.uniform(1, dist) * (goal - pose[:2]) / dist
        pos[present[:k]] = on_line + rng.choice([0.0, 1e-6, 0.05]) * rng.normal(size=(k, 2))
    elif kind == "robot_in_pedestrian" and n:
        pos[present[0]] = pose[:2] + rng.uniform(-0.2, 0.2, 2) * rng.integers(0, 2)
    elif kind == "pedestrian_on_goal" and n:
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
        which[rng.integers(3 if p else 2)] = True
        which[2] &= p > 0  # no pedestrian to speed up: the robot's speed is huge
        if which[0]:
            vel[0] = HUGE
        if which[1]:
            vel[1] = rng.choice([-HUGE, HUGE])
        if which[2]:
            pvel[:] = HUGE * rng.choice([-1.0, 1.0], (p, 2))
    elif kind == "reverse_speed":
        vel[0] = -rng.uniform(0.1, 3.0)
    elif kind == "nonfinite_robot":
        robot = np.concatenate([pose, vel, goal])
        _spoil(rng, robot)
        pose, vel, goal = robot[:3], robot[3:5], robot[5:]
    elif kind in ("nonfinite_pedestrian", "far_10km_nonfinite_pedestrian") and n:
        slots = rng.choice(present, rng.integers(1, n + 1), replace=False)
        for s in slots:
            _spoil(rng, pos[s] if rng.random() < 0.5 else pvel[s], 2)
    elif kind == "nonfinite_masked" and n < p:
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


def layout(n: int, slot_shapes: tuple[int, ...] = SLOT_SHAPES) -> tuple[np.ndarray, np.ndarray]:
    """(kinds (n,) str, slots (n,) int) of scenes 0..n-1: scene i is of kind
    SCENE_KINDS[i % K] with slot_shapes[(i // K) % len(slot_shapes)] pedestrian slots (K kinds),
    so every kind meets every shape once n >= K x len(slot_shapes)."""
    i = np.arange(n)
    k = len(SCENE_KINDS)
    kinds = np.array(SCENE_KINDS, dtype=object)[i % k].astype(str)
    return kinds, np.asarray(slot_shapes, int)[(i // k) % len(slot_shapes)]


def scene(i: int, seed: int = 0, slot_shapes: tuple[int, ...] = SLOT_SHAPES
          ) -> tuple[dict[str, np.ndarray], str]:
    """Scene i alone: (observation arrays, kind); it depends only on (seed, i) and the shapes."""
    kinds, slots = layout(i + 1, slot_shapes)
    return _scene(np.random.default_rng([seed, i]), str(kinds[i]), int(slots[i])), str(kinds[i])


class Group(NamedTuple):
    """The scenes of one slot shape: global scene ids (m,), kinds (m,), observation arrays with
    a leading scene axis."""

    index: np.ndarray
    kinds: np.ndarray
    obs: dict[str, np.ndarray]


def generate(n: int, seed: int = 0, slot_shapes: tuple[int, ...] = SLOT_SHAPES
             ) -> dict[int, Group]:
    """n scenes (``layout``; scene i depends only on (seed, i)), grouped by slot shape:
    {slots: Group}, shapes with no scene left out."""
    kinds, slots = layout(n, slot_shapes)
    groups = {}
    for p in dict.fromkeys(int(s) for s in slot_shapes):
        index = np.flatnonzero(slots == p)
        if not index.size:
            continue
        scenes = [_scene(np.random.default_rng([seed, int(i)]), str(kinds[i]), p)
                  for i in index]
        groups[p] = Group(index, kinds[index],
                          {f: np.stack([s[f] for s in scenes]) for f in FIELDS})
    return groups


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
          unguided_backup: bool = True, *, config=None):
    """The planner of one kind as exported (shine: shipped "all" weights), batch schedules of
    this backend; config: a resolved PlannerConfig instead (every field but kind and network,
    which come from kind and the checkpoint)."""
    from shine_jax import export
    from shine_sim.evaluation.bench import batch_schedules

    if config is not None:
        return export.build_planner(kind, **{f.name: getattr(config, f.name)
                                             for f in dataclasses.fields(config)
                                             if f.name not in ("kind", "network")})
    schedule, backup, unroll, algebra = batch_schedules()
    overrides = {"mpc": {"schedule": schedule, "stage_unroll": unroll, "stage_algebra": algebra},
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
             chunk: int = 1000, progress: str | None = None, velocity_rule: str = "zero",
             index: np.ndarray | None = None) -> dict:
    """Run the scenes (one slot shape; index: their global ids, the guidance key ids, default
    0..n-1) and the pedestrian-drop twins of those with non-finite tracked slots; return
    {"index", "per_scene": {check: (n,) bool, any step}, "commands" (n, S, 2), "shares":
    {fallback, invalid_input: (n,) mean over steps}, "seconds", "compile_seconds"}."""
    n = len(kinds)
    index = np.arange(n) if index is None else np.asarray(index)
    twin, has_bad = drop_twin(obs, velocity_rule)
    bad = np.flatnonzero(has_bad)
    both = {f: np.concatenate([obs[f], twin[f][bad]]) for f in FIELDS}
    t0 = time.perf_counter()
    key_ids = np.concatenate([index, index[bad]])  # a twin plans with its scene's key
    commands, checks, first = run_planner(planner, both, steps, chunk, progress, key_ids)
    return _result(index, commands, checks, bad, time.perf_counter() - t0, first)


def _result(index, commands, checks, bad, seconds, first) -> dict:
    """evaluate's dict from the runs of n scenes followed by the twins of the scenes bad."""
    n = len(index)
    per_scene = {name: checks[name][:n].any(-1) for name in checks
                 if name not in ("fallback", "invalid_input")}
    drop = np.zeros(n, bool)
    if bad.size:
        a, b = commands[bad], commands[n:]
        same = np.isclose(a, b, rtol=0, atol=DROP_ATOL) | (np.isnan(a) & np.isnan(b))
        drop[bad] = ~same.all((-1, -2))
    per_scene["pedestrian_drop"] = drop
    shares = {name: checks[name][:n].mean(-1) for name in ("fallback", "invalid_input")}
    return {"index": index, "per_scene": per_scene, "commands": commands[:n], "shares": shares,
            "seconds": seconds, "compile_seconds": first}


def concat(results: list[dict]) -> dict:
    """evaluate's dicts of several groups as one (scenes in the order given; seconds summed)."""
    cat = lambda get: np.concatenate([get(r) for r in results])
    return {"index": cat(lambda r: r["index"]),
            "per_scene": {k: cat(lambda r, k=k: r["per_scene"][k])
                          for k in results[0]["per_scene"]},
            "commands": cat(lambda r: r["commands"]),
            "shares": {k: cat(lambda r, k=k: r["shares"][k]) for k in results[0]["shares"]},
            "seconds": sum(r["seconds"] for r in results),
            "compile_seconds": sum(r["compile_seconds"] for r in results)}


# ----------------------------------------------------------------------------------------------
# The exported step (shine_jax.export / shine_jax.runtime)

def export_step(planner, slots: int, directory: str | os.PathLike):
    """The planner's step exported (export.write_artifact, this backend's platforms) for slots
    pedestrian slots into directory, loaded back: a runtime.LoadedStep."""
    from shine_jax import export, runtime

    obs = export.blank_observation(slots)
    path = Path(directory) / f"{planner.config.kind}-{slots}.step"
    export.write_artifact(path, planner, example_state=planner.init(obs), example_observation=obs)
    return runtime.load(path)


def make_checker(planner):
    """jit(vmap(checks)) of Planner.step's runs applied to outputs gathered elsewhere:
    (observation batch, commands (B, 2), fallback (B,), invalid_input (B,), plan (B, ...)) ->
    {name: (B,) bool}."""
    import jax

    mcfg = planner.config.mpc

    def one(obs, command, fallback, invalid_input, plan):
        info = SimpleNamespace(fallback=fallback, invalid_input=invalid_input, plan=plan)
        return _checks(obs, command, info, mcfg)

    return jax.jit(jax.vmap(one))


def evaluate_exported(loaded, planner, obs: dict[str, np.ndarray], kinds: np.ndarray, *,
                      index: np.ndarray | None = None, velocity_rule: str = "zero",
                      progress: str | None = None) -> dict:
    """evaluate for one step through the exported step (loaded: runtime.LoadedStep), scene by
    scene: loaded.init(observation, seed=scene id), then loaded(state, observation); the
    pedestrian-drop twins too. Same dict as evaluate (S = 1)."""
    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from shine_jax.planner import Observation

    n = len(kinds)
    index = np.arange(n) if index is None else np.asarray(index)
    twin, has_bad = drop_twin(obs, velocity_rule)
    bad = np.flatnonzero(has_bad)
    both = {f: np.concatenate([obs[f], twin[f][bad]]) for f in FIELDS}
    key_ids = np.concatenate([index, index[bad]])
    out = {"command": [], "fallback": [], "invalid_input": [], "plan": []}
    t0 = time.perf_counter()
    first = 0.0
    for j in tqdm(range(len(key_ids)), desc=progress, unit="scene", disable=progress is None):
        o = {f: both[f][j] for f in FIELDS}
        o["pedestrian_new_track"] = np.zeros(len(o["pedestrian_mask"]), bool)  # slots kept
        command, _, info = loaded(loaded.init(o, seed=int(key_ids[j])), o)
        out["command"].append(np.asarray(command))
        for name in ("fallback", "invalid_input", "plan"):
            out[name].append(np.asarray(info[name]))
        if j == 0:
            first = time.perf_counter() - t0
    out = {k: np.stack(v) for k, v in out.items()}
    batch = Observation(**{f: jnp.asarray(both[f]) for f in FIELDS})
    checks = jax.device_get(make_checker(planner)(
        batch, *(jnp.asarray(out[k]) for k in ("command", "fallback", "invalid_input", "plan"))))
    checks = {k: np.asarray(v)[:, None] for k, v in checks.items()}
    return _result(index, out["command"][:, None], checks, bad, time.perf_counter() - t0, first)


def command_difference(exported: dict, stepped: dict) -> np.ndarray:
    """(m,) max |exported command - Planner.step's first command| per exported scene (matched
    by scene id; NaN where either command is not finite)."""
    row = {int(g): k for k, g in enumerate(stepped["index"])}
    a = exported["commands"][:, 0]
    b = stepped["commands"][[row[int(g)] for g in exported["index"]], 0]
    ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
    return np.where(ok, np.abs(a - b).max(-1, initial=0.0), np.nan)


def unbatched_difference(planner, obs: dict[str, np.ndarray], exported: dict,
                         difference: np.ndarray) -> np.ndarray:
    """(m,) max |exported command - jit(Planner.step)'s, one scene at a time| for the scenes
    whose difference to the vmapped run exceeds DROP_ATOL (NaN elsewhere): vmap may reorder
    float operations, which an ill-conditioned solve (overlapping pedestrians) amplifies.
    obs: the exported scenes' observation arrays (rows as in exported)."""
    import jax
    import jax.numpy as jnp

    from shine_jax import export
    from shine_jax.planner import Observation

    out = np.full(len(difference), np.nan)
    step = export.jitted_step(planner)
    for k in np.flatnonzero(difference > DROP_ATOL):
        o = Observation(**{f: jnp.asarray(obs[f][k]) for f in FIELDS})
        state = planner.init(o, key=jax.random.PRNGKey(int(exported["index"][k])))
        out[k] = np.abs(np.asarray(step(state, o)[0]) - exported["commands"][k, 0]).max()
    return out


# ----------------------------------------------------------------------------------------------
# Evaluation and report

def _plain(a: np.ndarray):
    """JSON-ready list of an array, non-finite floats as "nan" / "inf" / "-inf"."""
    if a.dtype == bool:
        return a.tolist()
    return [_plain(x) for x in a] if a.ndim else (
        float(a) if np.isfinite(a) else ("nan" if np.isnan(a) else ("inf" if a > 0 else "-inf")))


def _examples(idx, result, kinds, seed, slot_shapes):
    out = []
    for k in idx[:MAX_EXAMPLES]:
        i = int(result["index"][k])
        obs, _ = scene(i, seed, slot_shapes)
        failed = [c for c, v in result["per_scene"].items() if v[k] and c != "brake_above_v_max"]
        out.append({"scene": i, "kind": str(kinds[k]), "slots": len(obs["pedestrian_mask"]),
                    "failed": failed,
                    "regenerate": f"benchmarks.fuzz.scene({i}, seed={seed}, "
                                  f"slot_shapes={tuple(slot_shapes)})",
                    "observation": {f: _plain(obs[f]) for f in FIELDS},
                    "commands": _plain(result["commands"][k])})
    return out


def summarize(result: dict, *, seed: int = 0, slot_shapes: tuple[int, ...] = SLOT_SHAPES,
              difference: np.ndarray | None = None, unbatched: np.ndarray | None = None
              ) -> dict:
    """{"kinds": {kind or "all": row}, "shapes": {str(slots): row}} of evaluate's (or concat's)
    result; the scenes' kinds and shapes come from layout. A row: count, nonfinite_commands,
    out_of_limit_commands, fallback_share, invalid_input_share, brake_above_v_max,
    contract_violations {name: count}, contract_violations_total, failing (scenes with any
    failure), examples (per kind); with difference ((n,), command_difference) and unbatched
    ((n,), unbatched_difference) also command_max_abs_diff (finite pairs), commands_differing
    (beyond DROP_ATOL), unbatched_max_abs_diff (over those scenes, against the unbatched
    step) and commands_differing_unbatched."""
    index = result["index"]
    all_kinds, all_slots = layout(int(index.max()) + 1 if index.size else 0, slot_shapes)
    kinds, slots = all_kinds[index], all_slots[index]
    ps = result["per_scene"]
    fail = ps["nonfinite"] | ps["out_of_limits"]
    for name in CONTRACT:
        fail = fail | ps[name]

    def row(sel, examples):
        viol = {name: int(ps[name][sel].sum()) for name in CONTRACT}
        r = {"count": int(sel.sum()), "nonfinite_commands": int(ps["nonfinite"][sel].sum()),
             "out_of_limit_commands": int(ps["out_of_limits"][sel].sum()),
             "fallback_share": float(result["shares"]["fallback"][sel].mean()),
             "invalid_input_share": float(result["shares"]["invalid_input"][sel].mean()),
             "brake_above_v_max": int(ps["brake_above_v_max"][sel].sum()),
             "contract_violations": viol, "contract_violations_total": int(sum(viol.values())),
             "failing": int((fail & sel).sum())}
        if difference is not None:
            d = difference[sel]
            d = d[np.isfinite(d)]
            r["command_max_abs_diff"] = float(d.max()) if d.size else None
            r["commands_differing"] = int((d > DROP_ATOL).sum())
            u = unbatched[sel]
            u = u[np.isfinite(u)]
            r["unbatched_max_abs_diff"] = float(u.max()) if u.size else None
            r["commands_differing_unbatched"] = int((u > DROP_ATOL).sum())
        if examples:
            r["examples"] = _examples(np.flatnonzero(fail & sel), result, kinds, seed,
                                      slot_shapes)
        return r

    out = {"kinds": {}, "shapes": {}}
    for label in (*SCENE_KINDS, "all"):
        sel = np.ones(len(kinds), bool) if label == "all" else kinds == label
        if sel.any():
            out["kinds"][label] = row(sel, label != "all")
    for p in dict.fromkeys(int(s) for s in slot_shapes):
        sel = slots == p
        if sel.any():
            out["shapes"][str(p)] = row(sel, False)
    return out


def table(report: dict) -> str:
    """Markdown tables of a report: per planner a row per scene kind and per slot shape, then
    the exported step's rows (per shape) with the largest command difference to Planner.step."""
    lines = ["| planner | scenes of | scenes | non-finite | out of limits | fallback | "
             "invalid_input | contract violations | brake > v_max |",
             "|---|---|---|---|---|---|---|---|---|"]

    def line(name, label, r, exported=False):
        viol = ", ".join(f"{k} {v}" for k, v in r["contract_violations"].items() if v) or "0"
        if exported:
            e = lambda x: "-" if x is None else f"{x:.1e}"
            last = (f"{e(r['command_max_abs_diff'])} | {r['commands_differing']} | "
                    f"{e(r['unbatched_max_abs_diff'])}")
        else:
            last = str(r["brake_above_v_max"])
        return (f"| {name} | {label} | {r['count']} | {r['nonfinite_commands']} | "
                f"{r['out_of_limit_commands']} | {r['fallback_share']:.3f} | "
                f"{r['invalid_input_share']:.3f} | {viol} | {last} |")

    for name, entry in report["planners"].items():
        lines += [line(name, kind, r) for kind, r in entry["kinds"].items()]
        lines += [line(name, f"{p} slots", r) for p, r in entry["shapes"].items()]
    exported = {n: e["exported"] for n, e in report["planners"].items() if e.get("exported")}
    if exported:
        lines += ["", "| planner (exported step) | scenes of | scenes | non-finite | "
                  "out of limits | fallback | invalid_input | contract violations | "
                  "max abs diff to Planner.step (vmapped) | differing > 1e-5 | "
                  "their max abs diff to the unbatched step |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, e in exported.items():
            lines += [line(name, f"{p} slots", r, True) for p, r in e["shapes"].items()]
            lines.append(line(name, "all", e["kinds"]["all"], True))
    return "\n".join(lines) + "\n"


def _slot_shapes(text: str) -> tuple[int, ...]:
    try:
        shapes = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}"
                                         ) from None
    if not shapes or min(shapes) < 0 or len(set(shapes)) != len(shapes):
        raise argparse.ArgumentTypeError(f"need distinct non-negative slot counts: {text!r}")
    return shapes


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--scenes", type=int, default=10000)
    p.add_argument("--planners", nargs="+", choices=KINDS, default=list(KINDS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--slot-shapes", type=_slot_shapes, default=SLOT_SHAPES, metavar="P,P,...",
                   help="pedestrian slot counts, assigned round robin after the scene kinds "
                        f"(default {','.join(map(str, SLOT_SHAPES))})")
    p.add_argument("--exported", type=int, default=1000, metavar="N",
                   help="the first N scenes of each slot shape also through the exported step "
                        "(export.write_artifact, runtime.load), one step; 0: off")
    p.add_argument("--chunk", type=int, default=1000, help="scenes per jitted batch")
    p.add_argument("--steps", type=int, default=1, help="steps per scene (lax.scan)")
    p.add_argument("--velocity-rule", choices=VELOCITY_RULES, default="zero",
                   help="pedestrian_drop's twin for a tracked slot with a finite position and a "
                        "non-finite velocity: zero (kept, velocity 0: the code) or drop "
                        "(masked: the docstring read literally); see drop_twin")
    add_config_arguments(p)
    args = p.parse_args(argv)
    for name in ("scenes", "chunk", "steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    if args.exported < 0:
        p.error("--exported must be >= 0")
    return args


def run_kind(planner, groups: dict[int, Group], args: argparse.Namespace,
             directory: str | os.PathLike) -> dict:
    """One planner's report entry: its limits, Planner.step over every group, and (with
    args.exported) the exported step over the first args.exported scenes of each group."""
    name, m = planner.config.kind, planner.config.mpc
    shapes = tuple(args.slot_shapes)
    stepped = {p: evaluate(planner, g.obs, g.kinds, args.steps, args.chunk,
                           progress=f"{name} {p} slots", velocity_rule=args.velocity_rule,
                           index=g.index) for p, g in groups.items()}
    result = concat(list(stepped.values()))
    entry = {"limits": {"v_min": m.v_min, "v_max": m.v_max, "w_max": m.w_max,
                        "brake_deceleration": m.brake_deceleration,
                        "control_period": m.control_period, "on_failure": m.on_failure},
             "seconds": result["seconds"],
             "first_call_seconds": {str(p): r["compile_seconds"] for p, r in stepped.items()},
             **summarize(result, seed=args.seed, slot_shapes=shapes)}
    if not args.exported:
        return entry
    runs, export_seconds = [], {}
    for p, g in groups.items():
        t0 = time.perf_counter()
        loaded = export_step(planner, p, directory)
        export_seconds[str(p)] = time.perf_counter() - t0
        k = slice(0, args.exported)
        runs.append(evaluate_exported(loaded, planner, {f: a[k] for f, a in g.obs.items()},
                                      g.kinds[k], index=g.index[k],
                                      velocity_rule=args.velocity_rule,
                                      progress=f"{name} exported {p} slots"))
    exported = concat(runs)
    difference = [command_difference(r, stepped[p]) for r, p in zip(runs, groups, strict=True)]
    unbatched = [unbatched_difference(planner, {f: a[:args.exported] for f, a in g.obs.items()},
                                      r, d)
                 for r, d, g in zip(runs, difference, groups.values(), strict=True)]
    entry["exported"] = {"scenes_per_shape": args.exported, "steps": 1,
                         "seconds": exported["seconds"], "export_seconds": export_seconds,
                         **summarize(exported, seed=args.seed, slot_shapes=shapes,
                                     difference=np.concatenate(difference),
                                     unbatched=np.concatenate(unbatched))}
    return entry


def main(argv=None) -> int:
    args = parse_args(argv)
    from shine_cli.config import Config
    from shine_jax.planner import PlannerConfig

    # the export's planner (Kalman prediction) with this backend's batch schedules
    tree = resolve(args, Config(planner=PlannerConfig(prediction="kalman")))
    import tempfile

    import jax

    groups = generate(args.scenes, args.seed, args.slot_shapes)
    report = {
        "benchmark": "fuzz", "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind, "backend": jax.default_backend(),
        "jax": jax.__version__, "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "config": config_dict(tree), "pedestrian_slots": list(args.slot_shapes),
        "scenes_per_shape": {str(p): len(g.index) for p, g in groups.items()},
        "scene_kinds": list(SCENE_KINDS),
        "expected_invalid_scenes": int(sum(robot_invalid(g.obs).sum()
                                           for g in groups.values())),
        "definitions": {"counts": "scenes with the failure at any step",
                        "shares": "mean over scenes and steps",
                        "exported": "the first scenes_per_shape scenes of each shape, one step "
                                    "through the exported step (runtime.load)",
                        "command_max_abs_diff": "max |exported - Planner.step| over the "
                                                "exported scenes' first commands (finite pairs; "
                                                "Planner.step vmapped as above)",
                        "unbatched_max_abs_diff": "the same against jit(Planner.step) one "
                                                  "scene at a time, over the scenes differing "
                                                  "beyond 1e-5 from the vmapped run",
                        "checks": "see the benchmarks.fuzz module docstring"},
        "planners": {}}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="shine-fuzz-") as directory:
        for name in args.planners:
            report["planners"][name] = run_kind(build(name, config=tree.planner), groups, args,
                                                directory)
    report["seconds"] = time.perf_counter() - t0
    from benchmarks.common import write_report

    write_report(args.out, "fuzz.json", report)
    print(table(report), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
