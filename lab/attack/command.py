"""`shine attack` on a resolved tree: setup, the attack loop, i.i.d. draws, judging, files."""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from shine_lab.attack.box import Box, make_box, sample_plausible, support, take
from shine_lab.attack.config import ATTACK_PLANNERS, N_VARIABLES, PATTERNS, SIDES, AttackConfig
from shine_lab.attack.figure import failures_figure
from shine_lab.attack.files import save_failures
from shine_lab.attack.rates import compare, distinct, pattern_counts, rate
from shine_lab.attack.search import Attack
from shine_lab.attack.validation import Replayer, failures
from shine_sim import env as env_lib
from shine_sim.scenarios import Scenario


def planner_keys(seed: int, n: int) -> jax.Array:
    """The planner keys of episodes 0..n-1 (those `shine bench` gives the same episodes)."""
    from shine_sim.scenarios import episode_keys

    return jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1), n)


def _numpy_tree(tree):
    return jax.tree.map(np.asarray, tree)


@dataclasses.dataclass
class Setup:
    """What one attack run is made of: the planner object, the nominal scenarios (E,), their
    planner keys (E, 2), the box and the Attack (its jitted functions)."""

    planner_name: str
    planner: Any
    scenarios: Scenario
    keys: jax.Array
    box: Box
    attack: Attack


def setup(tree, planner: str = "shine", config: AttackConfig = AttackConfig(),
          weights: str | None = None) -> Setup:
    """The Setup of a resolved config tree (scenario, episodes, seed, n_peds, env, planner):
    the planner as `shine bench` builds it (shine: the shipped all-scene network, or
    `weights`), episode e of (scenario, seed) and its `shine bench` planner key."""
    from shine_sim.evaluation import bench

    if planner not in ATTACK_PLANNERS:
        raise ValueError(f"unknown planner {planner!r} for the attack; choose from "
                         f"{','.join(ATTACK_PLANNERS)}")
    robot = bench.make_planner(planner, tree.planner, weights=weights)
    scenarios = env_lib.make_scenarios(tree.scenario, tree.seed, tree.episodes, tree.pedestrians,
                                       layout=tree.layout)
    box = make_box(scenarios, tree.scenario, config.box)
    return Setup(planner, robot, scenarios, planner_keys(tree.seed, tree.episodes), box,
                 Attack(robot, tree.env, config))


def _bar(progress: bool, total: int, desc: str, unit: str):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc)


def attack_loop(ctx: Setup, key: jax.Array, progress: bool = False) -> dict[str, Any]:
    """config.steps iterations of every slot (compiled ahead of time; compile time is kept
    apart): the emitted points (episode, u, kind, iteration), counters and timings, and the
    measured forward pass of the same batch (forward-equivalents per iteration)."""
    atk, sc, pk, box = ctx.attack, ctx.scenarios, ctx.keys, ctx.box
    steps = atk.config.steps
    state = atk.init(box)
    iterate, forward, compile_iterate, compile_forward = atk.compiled(sc, pk, box)
    jax.block_until_ready(forward(state.u, sc, pk, box))  # warm
    times = []
    for _ in range(2):  # the faster of two: k errs on the attack's expensive side
        t0 = time.time()
        jax.block_until_ready(forward(state.u, sc, pk, box))
        times.append(time.time() - t0)
    forward_s = min(times)
    episode, us, kind, when = [], [], [], []
    iter_s, finite_n, moving_n = [], 0, 0
    bar = _bar(progress, steps, f"attack {ctx.planner_name}", "step")
    for it in range(steps):
        t0 = time.time()
        state, o = iterate(state, jax.random.fold_in(key, it), sc, pk, box)
        o = _numpy_tree(jax.block_until_ready(o))
        iter_s.append(time.time() - t0)
        finite_n += int(o.finite.sum())
        moving_n += int((o.terms.collided_moving & o.finite).sum())
        hit = np.flatnonzero(o.emitted > 0)
        episode += hit.tolist()
        us += list(o.u[hit])
        kind += o.emitted[hit].tolist()
        when += [it] * len(hit)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(candidates=len(episode),
                            clearance=f"{float(np.median(o.terms.min_clearance)):.2f}")
    if bar is not None:
        bar.close()
    n = int(box.lo.shape[0])
    p = int(box.lo.shape[1])
    seconds = float(np.sum(iter_s))
    return {"episode": np.asarray(episode, np.int32),
            "u": np.stack(us) if us else np.zeros((0, p, N_VARIABLES), np.float32),
            "kind": np.asarray(kind, np.int32), "iteration": np.asarray(when, np.int32),
            "proposals": steps * n, "finite": finite_n, "rejected": steps * n - finite_n,
            "restarts": int(np.asarray(state.restarts).sum()), "rollout_moving": moving_n,
            "seconds": seconds, "seconds_per_iteration": seconds / max(steps, 1),
            "forward_s": forward_s,
            "k": seconds / max(steps, 1) / max(forward_s, 1e-9),
            "compile_iterate_s": compile_iterate, "compile_forward_s": compile_forward}


def iid_draws(ctx: Setup, key: jax.Array, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n i.i.d. draws from the prior truncated to the box, rejection-sampled on plausibility;
    draw i perturbs episode i mod E: (episode (n,), u (n, P, 6), found (n,) bool)."""
    n_ep, p = (int(d) for d in ctx.box.lo.shape[:2])
    episode = (np.arange(n) % n_ep).astype(np.int32)
    if n == 0:
        return episode, np.zeros((0, p, N_VARIABLES), np.float32), np.zeros((0,), bool)
    draw = jax.jit(jax.vmap(lambda k, b: sample_plausible(k, b, ctx.attack.box_config)))
    u, ok = draw(jax.random.split(key, n), take(ctx.box, jnp.asarray(episode)))
    return episode, np.asarray(u), np.asarray(ok)


def judge(ctx: Setup, replayer: Replayer, episode: np.ndarray, u: np.ndarray,
          config: AttackConfig, dt: float, *, keep: int = 0, progress: bool = False):
    """Replay points (episode (n,), u (n, P, 6)) in the full closed loop, chunk by chunk:
    (``failures`` dict of all n, {index: numpy Trajectory} of the failures among the first
    `keep` points)."""
    n = len(episode)
    parts, kept = [], {}
    bar = _bar(progress, n, "replays", "episode")
    for lo in range(0, n, replayer.chunk):
        idx = np.arange(lo, min(lo + replayer.chunk, n))
        sc = ctx.attack.materialize(jnp.asarray(u[idx]), jnp.asarray(episode[idx]),
                                    ctx.scenarios, ctx.box)
        traj = replayer(sc, ctx.keys[episode[idx]])
        found = failures(traj, moving_speed=config.moving_speed,
                         standing_speed=config.standing_speed, dt=dt)
        parts.append(found)
        for j in np.flatnonzero(found["failure"] & (idx < keep)):
            kept[int(idx[j])] = take(traj, int(j))
        if bar is not None:
            bar.update(len(idx))
    if bar is not None:
        bar.close()
    if not parts:
        return failures_empty(), kept
    return {k: np.concatenate([f[k] for f in parts]) for k in parts[0]}, kept


def run(tree, *, planner: str = "shine", out: str | os.PathLike = "out/attack",
        config: AttackConfig | None = None, iid_budget: int | None = None,
        chunk: int | None = None, weights: str | None = None, figure_rows: int = 4,
        progress: bool = True, log=print, prepared: Setup | None = None) -> dict[str, Any]:
    """`shine attack` on a resolved config tree (shine_cli.config.Config: scenario, episodes,
    seed, n_peds, env, planner): the attack on tree.episodes episodes (one slot each,
    config.steps iterations); then one stream of full closed-loop replays, in chunks of
    `chunk` (default min(episodes, 256)): the candidates (validation), then the i.i.d. draws
    at the attack's budget in closed-loop evaluations (capped at iid_budget when given);
    patterns; writes out/attack.json, failures.npz, iid_failures.npz, failures.png. Returns the
    attack.json document. config: the attack's settings (default: tree.attack); attack.json
    records the tree with them as its attack section. prepared: a ``setup`` to reuse (its
    settings win)."""
    from concurrent.futures import ThreadPoolExecutor

    from shine_jax import overrides
    from shine_sim.evaluation.reports import write_json

    t_start = time.time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = prepared or setup(tree, planner, tree.attack if config is None else config, weights)
    config = ctx.attack.config
    tree = dataclasses.replace(tree, attack=config)
    n_ep, dt = tree.episodes, tree.env.control_dt
    chunk = chunk or min(n_ep, 256)
    replay_env = dataclasses.replace(tree.env, early_exit=True)
    replayer = Replayer(ctx.planner, replay_env, chunk)
    k_attack, k_iid = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(tree.seed),
                                                          0xA77AC))
    # Compile the attack and the replay side by side (XLA compiles outside the GIL).
    with ThreadPoolExecutor(2) as pool:
        jobs = [pool.submit(ctx.attack.compiled, ctx.scenarios, ctx.keys, ctx.box),
                pool.submit(replayer.prepare, ctx.scenarios, ctx.keys)]
        for job in jobs:
            job.result()
    a = attack_loop(ctx, k_attack, progress)
    n_cand = len(a["episode"])
    evals_fe = a["proposals"] * a["k"] + n_cand
    # The i.i.d. baseline: the same box and prior, the same budget in closed-loop evaluations.
    n_iid = int(math.ceil(evals_fe))
    capped = iid_budget is not None and iid_budget < n_iid
    n_iid = int(iid_budget) if capped else n_iid
    iid_episode, iid_u, iid_ok = iid_draws(ctx, k_iid, n_iid)
    # One replay stream: the candidates first, then the i.i.d. draws.
    found_all, kept = judge(ctx, replayer, np.concatenate([a["episode"], iid_episode]),
                            np.concatenate([a["u"], iid_u]), config, dt, keep=n_cand,
                            progress=progress)
    found = {k: v[:n_cand] for k, v in found_all.items()}
    iid_found = {k: v[n_cand:] for k, v in found_all.items()}
    iid_found["failure"] = iid_found["failure"] & iid_ok  # no plausible draw: never counted
    per_replay = replayer.seconds_per_episode
    evals_time = a["seconds"] / max(per_replay, 1e-9) + n_cand
    fail, ifail = found["failure"], iid_found["failure"]
    a_sel = {k: v[fail] for k, v in found.items()}
    i_sel = {k: v[ifail] for k, v in iid_found.items()}
    a_sel["episode"], i_sel["episode"] = a["episode"][fail], iid_episode[ifail]
    result = {
        "planner": ctx.planner_name, "scenario": tree.scenario,
        "run": {"support": support(tree.scenario), "episodes": n_ep, "chunk": chunk,
                "iid_budget_cap": iid_budget, "weights": weights,
                "validation_plant": replay_env.plant,
                "validation_steps": replay_env.timeout_steps},
        "config": overrides.to_dict(tree),
        "rates": {"attack": rate(int(fail.sum()), evals_fe),
                  "iid": rate(int(ifail.sum()), n_iid),
                  "attack_replay_time": rate(int(fail.sum()), evals_time)},
        "distinct": {"attack": distinct(a_sel["episode"], a_sel["pedestrian"], a_sel["pattern"]),
                     "iid": distinct(i_sel["episode"], i_sel["pedestrian"], i_sel["pattern"])},
        "patterns": {"attack": pattern_counts(a_sel["pattern"], a_sel["side"]),
                     "iid": pattern_counts(i_sel["pattern"], i_sel["side"]),
                     "comparison": compare(a_sel, evals_fe, i_sel, n_iid)},
        "accounting": {
            "unit": "one closed-loop evaluation = one forward episode; an attack iteration "
                    "costs k forward-equivalents per slot (measured), a validation replay 1",
            "iterations": config.steps, "slots": n_ep, "proposals": a["proposals"],
            "finite_proposals": a["finite"], "rejected_nonfinite": a["rejected"],
            "restarts": a["restarts"], "rollout_collisions_moving": a["rollout_moving"],
            "candidates": n_cand,
            "candidates_collision": int(np.sum(a["kind"] == 1)),
            "candidates_closest": int(np.sum(a["kind"] == 2)),
            "validated_failures": int(fail.sum()),
            "validated_collisions": int(found["collided"].sum()),
            "seconds_per_iteration": a["seconds_per_iteration"],
            "seconds_forward_pass": a["forward_s"],
            "forward_equivalents_per_iteration": a["k"],
            "seconds_per_replay_episode": per_replay,
            "evaluations_forward_equivalents": evals_fe,
            "evaluations_replay_time": evals_time,
            "iid_replays": n_iid, "iid_capped": capped,
            "iid_implausible_draws": int((~iid_ok).sum()),
            "iid_collisions": int(iid_found["collided"].sum()),
            "replayed_episodes_with_padding": replayer.episodes,
        },
        "wall_time": {"total_s": None, "compile_iterate_s": a["compile_iterate_s"],
                      "compile_forward_s": a["compile_forward_s"],
                      "compile_replay_s": replayer.compile_seconds, "attack_s": a["seconds"],
                      "replay_s": replayer.seconds, "device": jax.devices()[0].device_kind},
    }
    _write_files(out, ctx, tree, a, found, kept, iid_episode, iid_u, iid_found, figure_rows)
    result["wall_time"]["total_s"] = time.time() - t_start
    write_json(result, out / "attack.json")
    ra, ri = result["rates"]["attack"], result["rates"]["iid"]
    log(f"attack: {ra['failures']} validated failures in {ra['evaluations']:.0f} evaluations "
        f"= {ra['per_1000']:.1f} per 1,000 [{ra['per_1000_interval'][0]:.1f}, "
        f"{ra['per_1000_interval'][1]:.1f}]; iid: {ri['failures']} in {ri['evaluations']:.0f} "
        f"= {ri['per_1000']:.1f} per 1,000 [{ri['per_1000_interval'][0]:.1f}, "
        f"{ri['per_1000_interval'][1]:.1f}]" + (" (iid capped)" if capped else ""))
    log("patterns (attack / iid): " + ", ".join(
        f"{p} {result['patterns']['attack']['approach'][p]}/"
        f"{result['patterns']['iid']['approach'][p]}" for p in PATTERNS))
    log(f"wrote {out}/attack.json, failures.npz, iid_failures.npz, failures.png")
    return result


def _write_files(out: Path, ctx: Setup, tree, a, found, kept, iid_episode, iid_u, iid_found,
                 figure_rows: int) -> None:
    """failures.npz (the validated attack failures, replayable), iid_failures.npz, the
    figure."""
    meta = {"planner": ctx.planner_name, "scenario": tree.scenario, "seed": tree.seed}
    mat = lambda u, e: ctx.attack.materialize(jnp.asarray(u), jnp.asarray(e), ctx.scenarios,
                                              ctx.box)
    sel = np.flatnonzero(found["failure"])
    ep = a["episode"][sel]
    save_failures(out / "failures.npz", mat(a["u"][sel], ep), keys=ctx.keys[ep],
                  info={"episode": ep, "pattern": found["pattern"][sel],
                        "side": found["side"][sel], "pedestrian": found["pedestrian"][sel],
                        "end_step": found["end_step"][sel], "speed": found["speed"][sel],
                        "iteration": a["iteration"][sel], "u": a["u"][sel]},
                  meta={**meta, "source": "attack"})
    isel = np.flatnonzero(iid_found["failure"])
    iep = iid_episode[isel]
    save_failures(out / "iid_failures.npz", mat(iid_u[isel], iep), keys=ctx.keys[iep],
                  info={"episode": iep, "pattern": iid_found["pattern"][isel],
                        "side": iid_found["side"][isel],
                        "pedestrian": iid_found["pedestrian"][isel],
                        "end_step": iid_found["end_step"][isel],
                        "speed": iid_found["speed"][isel], "u": iid_u[isel]},
                  meta={**meta, "source": "iid"})
    rows, seen = [], set()
    for j in sel:  # one row per pattern first, then the rest
        if found["pattern"][j] not in seen:
            seen.add(found["pattern"][j])
            rows.append(int(j))
    rows = (rows + [int(j) for j in sel if j not in rows])[:figure_rows]
    failures_figure([kept[j] for j in rows],
                    [f"attack failure {i + 1}: episode {a['episode'][j]}, "
                     f"{PATTERNS[found['pattern'][j]]} ({SIDES[found['side'][j]]} side), robot "
                     f"{found['speed'][j]:.2f} m/s" for i, j in enumerate(rows)],
                    [int(found["pedestrian"][j]) for j in rows], out / "failures.png",
                    walls=tuple(ctx.scenarios.walls), dt=tree.env.control_dt)


def failures_empty() -> dict[str, np.ndarray]:
    """``failures``' dict with no episodes."""
    z = np.zeros((0,), np.int32)
    return {"failure": np.zeros((0,), bool), "collided": np.zeros((0,), bool),
            "speed": np.zeros((0,), np.float32), "pedestrian": z, "pattern": z, "side": z,
            "end_step": z}
