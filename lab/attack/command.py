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
from shine_lab.attack.cem import cem_loop
from shine_lab.attack.cem import score as cem_score
from shine_lab.attack.config import (
    ARMS,
    ATTACK_PLANNERS,
    N_VARIABLES,
    PATTERNS,
    SIDES,
    AttackConfig,
)
from shine_lab.attack.figure import failures_figure
from shine_lab.attack.files import save_failures
from shine_lab.attack.rates import arm_summary, compare, distinct, pattern_counts, rate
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


def cem_arm(ctx: Setup, key: jax.Array, budget: int, forward=None, log=None
            ) -> dict[str, Any]:
    """The cross-entropy arm (``shine_lab.attack.cem``) on every slot at `budget` closed-loop
    evaluations: each sample one forward rollout of the attack's differentiable loop
    (``Attack.forward``, compiled once; `forward`: run()'s compiled one), each candidate one
    validation. ``cem_loop``'s dict plus the compile seconds."""
    atk, sc, pk, box = ctx.attack, ctx.scenarios, ctx.keys, ctx.box
    compile_s = 0.0
    if forward is None:
        t0 = time.time()
        forward = atk.forward.lower(box.u0, sc, pk, box).compile()
        compile_s = time.time() - t0
    score = jax.jit(cem_score)

    def evaluate(u, found):
        _, terms = forward(jnp.asarray(u), sc, pk, box)
        return score(terms, jnp.asarray(found))

    out = cem_loop(evaluate, key, box, atk.box_config, atk.config.cem, budget, log=log)
    out["compile_s"] = compile_s
    return out


def run(tree, *, planner: str = "shine", out: str | os.PathLike = "out/attack",
        config: AttackConfig | None = None, iid_budget: int | None = None,
        chunk: int | None = None, weights: str | None = None, figure_rows: int = 4,
        progress: bool = True, log=print, prepared: Setup | None = None) -> dict[str, Any]:
    """`shine attack` on a resolved config tree (shine_cli.config.Config: scenario, episodes,
    seed, n_peds, env, planner): the arms of config.arms at one budget of closed-loop
    evaluations: the gradient attack on tree.episodes episodes (one slot each, config.steps
    iterations; its measured evaluations are the budget), the cross-entropy arm (the same
    slots) and i.i.d. draws (capped at iid_budget when given); without the gradient arm the
    budget is episodes x steps. Then one stream of full closed-loop replays, in chunks of
    `chunk` (default min(episodes, 256)): the gradient arm's candidates, the CEM arm's, the
    i.i.d. draws; patterns; rates with Wilson and exact intervals and Fisher's exact test of each
    arm against i.i.d.; writes out/attack.json, failures.npz (gradient), cem_failures.npz,
    iid_failures.npz (each arm that ran), failures.png. Returns the attack.json document.
    config: the attack's settings (default: tree.attack); attack.json records the tree with
    them as its attack section. prepared: a ``setup`` to reuse (its settings win)."""
    from concurrent.futures import ThreadPoolExecutor

    from shine_jax import overrides
    from shine_sim.evaluation.reports import write_json

    t_start = time.time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = prepared or setup(tree, planner, tree.attack if config is None else config, weights)
    config = ctx.attack.config
    arms = tuple(config.arms)
    tree = dataclasses.replace(tree, attack=config)
    n_ep, dt = tree.episodes, tree.env.control_dt
    chunk = chunk or min(n_ep, 256)
    replay_env = dataclasses.replace(tree.env, early_exit=True)
    replayer = Replayer(ctx.planner, replay_env, chunk)
    k_attack, k_iid = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(tree.seed),
                                                          0xA77AC))
    k_cem = jax.random.fold_in(jax.random.PRNGKey(tree.seed), 0xCE3)
    grad, use_cem, use_iid = "gradient" in arms, "cem" in arms, "iid" in arms
    # Compile the attack and the replay side by side (XLA compiles outside the GIL).
    with ThreadPoolExecutor(2) as pool:
        jobs = [pool.submit(replayer.prepare, ctx.scenarios, ctx.keys)]
        if grad:
            jobs.append(pool.submit(ctx.attack.compiled, ctx.scenarios, ctx.keys, ctx.box))
        for job in jobs:
            job.result()
    a = attack_loop(ctx, k_attack, progress) if grad else None
    n_cand = len(a["episode"]) if grad else 0
    evals_fe = a["proposals"] * a["k"] + n_cand if grad else math.nan
    # One budget in closed-loop evaluations for every arm: the gradient arm's measured one.
    budget = int(math.ceil(evals_fe)) if grad else n_ep * config.steps
    c = None
    if use_cem:
        fw = ctx.attack.compiled(ctx.scenarios, ctx.keys, ctx.box)[1] if grad else None
        c = cem_arm(ctx, k_cem, budget, fw, log=log if progress else None)
    n_cem = len(c["episode"]) if use_cem else 0
    c_episode = c["episode"] if use_cem else np.zeros((0,), np.int32)
    c_u = c["u"] if use_cem else np.zeros((0,) + ctx.box.lo.shape[1:], np.float32)
    g_episode = a["episode"] if grad else np.zeros((0,), np.int32)
    g_u = a["u"] if grad else np.zeros((0,) + ctx.box.lo.shape[1:], np.float32)
    # The i.i.d. baseline: the same box and prior, the same budget in closed-loop evaluations.
    n_iid = budget if use_iid else 0
    capped = use_iid and iid_budget is not None and iid_budget < n_iid
    n_iid = int(iid_budget) if capped else n_iid
    iid_episode, iid_u, iid_ok = iid_draws(ctx, k_iid, n_iid)
    # One replay stream: the gradient arm's candidates, the CEM arm's, then the i.i.d. draws.
    n_search = n_cand + n_cem
    found_all, kept = judge(ctx, replayer, np.concatenate([g_episode, c_episode, iid_episode]),
                            np.concatenate([g_u, c_u, iid_u]), config, dt, keep=n_search,
                            progress=progress)
    found = {k: v[:n_cand] for k, v in found_all.items()}
    cem_found = {k: v[n_cand:n_search] for k, v in found_all.items()}
    iid_found = {k: v[n_search:] for k, v in found_all.items()}
    iid_found["failure"] = iid_found["failure"] & iid_ok  # no plausible draw: never counted
    per_replay = replayer.seconds_per_episode
    selected = {}
    for name, f, ep in (("gradient", found, g_episode), ("cem", cem_found, c_episode),
                        ("iid", iid_found, iid_episode)):
        sel = {k: v[f["failure"]] for k, v in f.items()}
        sel["episode"] = ep[f["failure"]]
        selected[name] = sel
    n_fail = {name: int(sel["failure"].sum()) for name, sel in selected.items()}
    evaluations = {"gradient": evals_fe, "cem": c["evaluations"] if use_cem else 0,
                   "iid": n_iid}
    iid_ref = (n_fail["iid"], n_iid) if use_iid and n_iid > 0 else None
    arm_docs = {name: {**arm_summary(n_fail[name], evaluations[name],
                                     None if name == "iid" else iid_ref),
                       "distinct": distinct(selected[name]["episode"],
                                            selected[name]["pedestrian"],
                                            selected[name]["pattern"]),
                       "patterns": pattern_counts(selected[name]["pattern"],
                                                  selected[name]["side"])}
                for name in ARMS if name in arms}
    result = {
        "planner": ctx.planner_name, "scenario": tree.scenario,
        "run": {"support": support(tree.scenario), "episodes": n_ep, "chunk": chunk,
                "iid_budget_cap": iid_budget, "weights": weights, "arms": list(arms),
                "validation_plant": replay_env.plant,
                "validation_steps": replay_env.timeout_steps},
        "config": overrides.to_dict(tree),
        "arms": {"budget": budget,
                 "unit": "closed-loop evaluations: one forward episode each (a gradient "
                         "iteration: k measured forward-equivalents per slot; a CEM sample: 1; "
                         "an i.i.d. draw: 1; a validation replay: 1)", **arm_docs},
        "rates": {}, "distinct": {}, "patterns": {},
        "accounting": {
            "unit": "one closed-loop evaluation = one forward episode; an attack iteration "
                    "costs k forward-equivalents per slot (measured), a validation replay 1",
            "budget": budget, "slots": n_ep, "iid_replays": n_iid, "iid_capped": capped,
            "iid_implausible_draws": int((~iid_ok).sum()),
            "iid_collisions": int(iid_found["collided"].sum()),
            "seconds_per_replay_episode": per_replay,
            "replayed_episodes_with_padding": replayer.episodes,
        },
        "wall_time": {"total_s": None, "compile_replay_s": replayer.compile_seconds,
                      "replay_s": replayer.seconds, "device": jax.devices()[0].device_kind},
    }
    rates, acc, wall = result["rates"], result["accounting"], result["wall_time"]
    if use_iid:
        rates["iid"] = rate(n_fail["iid"], n_iid)
        result["distinct"]["iid"] = arm_docs["iid"]["distinct"]
        result["patterns"]["iid"] = arm_docs["iid"]["patterns"]
    if grad:
        evals_time = a["seconds"] / max(per_replay, 1e-9) + n_cand
        rates["attack"] = rate(n_fail["gradient"], evals_fe)
        rates["attack_replay_time"] = rate(n_fail["gradient"], evals_time)
        result["distinct"]["attack"] = arm_docs["gradient"]["distinct"]
        result["patterns"]["attack"] = arm_docs["gradient"]["patterns"]
        if use_iid:
            result["patterns"]["comparison"] = compare(selected["gradient"], evals_fe,
                                                       selected["iid"], n_iid)
        acc.update({
            "iterations": config.steps, "proposals": a["proposals"],
            "finite_proposals": a["finite"], "rejected_nonfinite": a["rejected"],
            "restarts": a["restarts"], "rollout_collisions_moving": a["rollout_moving"],
            "candidates": n_cand,
            "candidates_collision": int(np.sum(a["kind"] == 1)),
            "candidates_closest": int(np.sum(a["kind"] == 2)),
            "validated_failures": n_fail["gradient"],
            "validated_collisions": int(found["collided"].sum()),
            "seconds_per_iteration": a["seconds_per_iteration"],
            "seconds_forward_pass": a["forward_s"],
            "forward_equivalents_per_iteration": a["k"],
            "evaluations_forward_equivalents": evals_fe,
            "evaluations_replay_time": evals_time})
        wall.update({"compile_iterate_s": a["compile_iterate_s"],
                     "compile_forward_s": a["compile_forward_s"], "attack_s": a["seconds"]})
    if use_cem:
        rates["cem"] = rate(n_fail["cem"], c["evaluations"])
        result["distinct"]["cem"] = arm_docs["cem"]["distinct"]
        result["patterns"]["cem"] = arm_docs["cem"]["patterns"]
        if use_iid:
            result["patterns"]["comparison_cem"] = compare(selected["cem"], c["evaluations"],
                                                           selected["iid"], n_iid)
        acc["cem"] = {"evaluations": c["evaluations"], "rollouts": c["rollouts"],
                      "candidates": n_cem, "validated_failures": n_fail["cem"],
                      "validated_collisions": int(cem_found["collided"].sum()),
                      "population": c["population"], "iterations": c["iterations"],
                      "unspent": c["unspent"], "best_score_m": c["best_score"],
                      "mean_std": c["mean_std"]}
        wall.update({"cem_s": c["seconds"], "compile_cem_s": c["compile_s"]})
    search = ([("gradient", g_episode, g_u, found, a["iteration"], 0)] if grad else []) + (
        [("cem", c_episode, c_u, cem_found, c["iteration"], n_cand)] if use_cem else [])
    _write_files(out, ctx, tree, search, kept,
                 (iid_episode, iid_u, iid_found) if use_iid else None, figure_rows)
    result["wall_time"]["total_s"] = time.time() - t_start
    write_json(result, out / "attack.json")
    for name in ARMS:
        if name not in arms:
            continue
        r = arm_docs[name]
        test = r.get("fisher_vs_iid")
        log(f"{name}: {r['failures']} validated failures in {r['evaluations']:.0f} evaluations "
            f"= {r['per_1000']:.1f} per 1,000 [exact {r['per_1000_exact_interval'][0]:.1f}, "
            f"{r['per_1000_exact_interval'][1]:.1f}]"
            + (f"; Fisher against iid p = {test['p_two_sided']:.3g} (two-sided), "
               f"{test['p_greater']:.3g} (greater)" if test else "")
            + (" (iid capped)" if name == "iid" and capped else ""))
    if use_iid and (grad or use_cem):
        other = "attack" if grad else "cem"
        log(f"patterns ({other} / iid): " + ", ".join(
            f"{p} {result['patterns'][other]['approach'][p]}/"
            f"{result['patterns']['iid']['approach'][p]}" for p in PATTERNS))
    files = (["failures.npz"] if grad else []) + (["cem_failures.npz"] if use_cem else []) + (
        ["iid_failures.npz"] if use_iid else []) + (["failures.png"] if search else [])
    log(f"wrote {out}/attack.json" + "".join(f", {f}" for f in files))
    return result


def _write_files(out: Path, ctx: Setup, tree, search, kept, iid, figure_rows: int) -> None:
    """The validated failures of each arm, replayable: failures.npz (gradient), cem_failures.npz,
    iid_failures.npz; the figure of the first search arm's. search: [(arm, episode, u, found,
    iteration, offset into kept)]; iid: (episode, u, found) or None."""
    meta = {"planner": ctx.planner_name, "scenario": tree.scenario, "seed": tree.seed}
    mat = lambda u, e: ctx.attack.materialize(jnp.asarray(u), jnp.asarray(e), ctx.scenarios,
                                              ctx.box)

    def save(name, source, episode, u, found, extra):
        sel = np.flatnonzero(found["failure"])
        ep = episode[sel]
        save_failures(out / name, mat(u[sel], ep), keys=ctx.keys[ep],
                      info={"episode": ep, "pattern": found["pattern"][sel],
                            "side": found["side"][sel], "pedestrian": found["pedestrian"][sel],
                            "end_step": found["end_step"][sel], "speed": found["speed"][sel],
                            **{k: v[sel] for k, v in extra.items()}, "u": u[sel]},
                      meta={**meta, "source": source})
        return sel

    figure = None
    for arm, episode, u, found, iteration, offset in search:
        name = "failures.npz" if arm == "gradient" else f"{arm}_failures.npz"
        source = "attack" if arm == "gradient" else arm
        sel = save(name, source, episode, u, found, {"iteration": iteration})
        if figure is None:
            figure = (arm, episode, found, sel, offset)
    if iid is not None:
        save("iid_failures.npz", "iid", iid[0], iid[1], iid[2], {})
    if figure is None:
        return
    arm, episode, found, sel, offset = figure
    rows, seen = [], set()
    for j in sel:  # one row per pattern first, then the rest
        if found["pattern"][j] not in seen:
            seen.add(found["pattern"][j])
            rows.append(int(j))
    rows = (rows + [int(j) for j in sel if j not in rows])[:figure_rows]
    label = "attack" if arm == "gradient" else arm
    failures_figure([kept[offset + j] for j in rows],
                    [f"{label} failure {i + 1}: episode {episode[j]}, "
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
