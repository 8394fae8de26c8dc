"""`shine attack` on a resolved tree: setup, the attack loop, i.i.d. draws, judging, files."""

from __future__ import annotations

import dataclasses
import functools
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
from shine_lab.attack.validation import Replayer, failures, failures_empty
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


def attack_loop(ctx: Setup, key: jax.Array, progress: bool = False, *, state=None,
                start: int = 0, forward_s: float | None = None) -> dict[str, Any]:
    """config.steps iterations of every slot (compiled ahead of time; compile time is kept
    apart): the emitted points (episode, u, kind, iteration), counters and timings, and the
    measured forward pass of the same batch (forward-equivalents per iteration). state, start:
    continue a previous call's slots (its "state") at iteration `start` (the keys are
    fold_in(key, iteration), so rounds of a longer run draw what one long run would);
    forward_s: a previous call's forward timing (then not measured again)."""
    atk, sc, pk, box = ctx.attack, ctx.scenarios, ctx.keys, ctx.box
    steps = atk.config.steps
    state = atk.init(box) if state is None else state
    iterate, forward, compile_iterate, compile_forward = atk.compiled(sc, pk, box)
    if forward_s is None:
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
    for it in range(start, start + steps):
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
            "state": state,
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
    # Padded to a multiple of 256 draws (the padding repeats draw 0 and is dropped), so that
    # rounds of different sizes share one compilation.
    m = -(-n // 256) * 256
    keys = jax.random.split(key, n)
    keys = jnp.concatenate([keys, jnp.broadcast_to(keys[:1], (m - n,) + keys.shape[1:])])
    idx = np.concatenate([episode, np.zeros((m - n,), np.int32)])
    u, ok = _iid_draw(ctx.attack.box_config)(keys, take(ctx.box, jnp.asarray(idx)))
    return episode, np.asarray(u)[:n], np.asarray(ok)[:n]


@functools.lru_cache(maxsize=8)
def _iid_draw(box_config):
    """``sample_plausible`` vmapped over (keys, boxes) and jitted, once per box setting."""
    return jax.jit(jax.vmap(lambda k, b: sample_plausible(k, b, box_config)))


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
        full = np.resize(idx, replayer.chunk)  # one shape for every chunk (padding dropped)
        sc = ctx.attack.materialize(jnp.asarray(u[full]), jnp.asarray(episode[full]),
                                    ctx.scenarios, ctx.box)
        traj = take(replayer(sc, ctx.keys[episode[full]]), slice(0, len(idx)))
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


def cem_arm(ctx: Setup, key: jax.Array, budget: int, forward=None, log=None, **resume
            ) -> dict[str, Any]:
    """The cross-entropy arm (``shine_lab.attack.cem``) on every slot at `budget` closed-loop
    evaluations: each sample one forward rollout of the attack's differentiable loop
    (``Attack.forward``, compiled once; `forward`: run()'s compiled one), each candidate one
    validation. ``cem_loop``'s dict plus the compile seconds and the compiled "forward";
    resume: cem_loop's state, start,
    population (a later round of the same search)."""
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

    out = cem_loop(evaluate, key, box, atk.box_config, atk.config.cem, budget, log=log,
                   **resume)
    out["compile_s"] = compile_s
    out["forward"] = forward
    return out


def run(tree, *, planner: str = "shine", out: str | os.PathLike = "out/attack",
        config: AttackConfig | None = None, iid_budget: int | None = None,
        chunk: int | None = None, weights: str | None = None, figure_rows: int = 4,
        progress: bool = True, log=print, prepared: Setup | None = None,
        until_failures: int | None = None, max_evaluations: int | None = None
        ) -> dict[str, Any]:
    """`shine attack` on a resolved config tree (shine_cli.config.Config: scenario, episodes,
    seed, n_peds, env, planner): the arms of config.arms at one budget of closed-loop
    evaluations: the gradient attack on tree.episodes episodes (one slot each, config.steps
    iterations; its measured evaluations are the budget), the cross-entropy arm (the same
    slots) and i.i.d. draws (capped at iid_budget when given); without the gradient arm the
    budget is episodes x steps. Then one stream of full closed-loop replays, in chunks of
    `chunk` (default min(episodes, 256)): the gradient arm's candidates, the CEM arm's, the
    i.i.d. draws; patterns; rates with Wilson and exact intervals and Fisher's exact test of each
    arm against i.i.d., the rate ratio's exact interval and the target's verdict per search arm;
    writes out/attack.json, failures.npz (gradient), cem_failures.npz, iid_failures.npz (each
    arm that ran), failures.png. Returns the attack.json document.

    That is one round. With until_failures N and/or max_evaluations B, rounds of it follow
    (``rounds_loop``): the gradient slots and the CEM Gaussians continue from the previous
    round, the i.i.d. arm draws afresh, every arm gets the round's budget (the gradient arm's
    measured evaluations of the round), until every arm has N validated failures or the next
    round would take an arm past B evaluations; attack.json and the failures files are
    rewritten (atomically) after every round, with the counts so far and "rounds".
    config: the attack's settings (default: tree.attack); attack.json records the tree with
    them as its attack section. prepared: a ``setup`` to reuse (its settings win)."""
    from concurrent.futures import ThreadPoolExecutor

    from shine_lab.attack.rounds import ArmRecord, rounds_loop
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
    shape = tuple(int(d) for d in ctx.box.lo.shape[1:])
    rec = {name: ArmRecord(shape, keep=figure_rows) for name in ARMS if name in arms}
    # Running totals over the rounds (the gradient arm's accounting, the CEM arm's state).
    g = {"state": None, "forward_s": None, "kind": [], "proposals": 0, "finite": 0,
         "rejected": 0, "rollout_moving": 0, "seconds": 0.0, "iterations": 0, "restarts": 0,
         "compile_iterate_s": 0.0, "compile_forward_s": 0.0, "evaluations": 0.0}
    cm = {"state": None, "start": 0, "population": None, "carry": 0, "rollouts": 0,
          "candidates": 0, "iterations": 0, "seconds": 0.0, "compile_s": 0.0,
          "best_score": [], "mean_std": [], "evaluations": 0, "unspent": 0}
    totals = {"budget": 0, "iid": 0, "iid_implausible": 0}
    fw = ctx.attack.compiled(ctx.scenarios, ctx.keys, ctx.box)[1] if grad else None
    empty_u = np.zeros((0,) + shape, np.float32)

    def one_round(r: int) -> dict[str, Any]:
        nonlocal fw
        g_ep, g_u, g_it = np.zeros((0,), np.int32), empty_u, np.zeros((0,), np.int32)
        if grad:
            a = attack_loop(ctx, k_attack, progress, state=g["state"], start=r * config.steps,
                            forward_s=g["forward_s"])
            g_ep, g_u, g_it = a["episode"], a["u"], a["iteration"]
            g["state"], g["forward_s"] = a["state"], a["forward_s"]
            for name in ("proposals", "finite", "rejected", "rollout_moving", "seconds"):
                g[name] += a[name]
            g["kind"] += a["kind"].tolist()
            g["iterations"] += config.steps
            g["restarts"] = a["restarts"]
            g["compile_iterate_s"], g["compile_forward_s"] = (a["compile_iterate_s"],
                                                              a["compile_forward_s"])
            evals = a["proposals"] * a["k"] + len(g_ep)
            g["evaluations"] += evals
            rec["gradient"].evaluations += evals
            # One budget in closed-loop evaluations for every arm: the gradient arm's measured.
            budget = int(math.ceil(evals))
        else:
            budget = n_ep * config.steps
        totals["budget"] += budget
        c_ep, c_u, c_it = np.zeros((0,), np.int32), empty_u, np.zeros((0,), np.int32)
        if use_cem:
            c = cem_arm(ctx, k_cem, budget + cm["carry"], fw, log=log if progress else None,
                        state=cm["state"], start=cm["start"], population=cm["population"])
            fw = c["forward"]
            c_ep, c_u, c_it = c["episode"], c["u"], c["iteration"]
            cm["state"], cm["population"], cm["carry"] = c["state"], c["population"], c["unspent"]
            cm["start"] += c["iterations"]
            for name in ("rollouts", "candidates", "iterations", "seconds", "compile_s",
                         "evaluations"):
                cm[name] += c[name]
            cm["best_score"] += c["best_score"]
            cm["mean_std"] += c["mean_std"]
            cm["unspent"] = c["unspent"]
            rec["cem"].evaluations += c["evaluations"]
        # The i.i.d. baseline: the same box and prior, the same budget in evaluations.
        n_iid = budget if use_iid else 0
        if use_iid and iid_budget is not None:
            n_iid = max(min(n_iid, int(iid_budget) - totals["iid"]), 0)
        i_ep, i_u, i_ok = iid_draws(ctx, k_iid if r == 0 else jax.random.fold_in(k_iid, r),
                                    n_iid)
        totals["iid"] += n_iid
        totals["iid_implausible"] += int((~i_ok).sum())
        # One replay stream: the gradient arm's candidates, the CEM arm's, the i.i.d. draws.
        n_g, n_s = len(g_ep), len(g_ep) + len(c_ep)
        found, kept = judge(ctx, replayer, np.concatenate([g_ep, c_ep, i_ep]),
                            np.concatenate([g_u, c_u, i_u]), config, dt, keep=n_s,
                            progress=progress)
        part = lambda lo, hi: {k: v[lo:hi] for k, v in found.items()}
        new = {}
        if grad:
            new["gradient"] = rec["gradient"].add(g_ep, g_u, part(0, n_g), g_it,
                                                  trajectories={j: t for j, t in kept.items()
                                                                if j < n_g})
        if use_cem:
            new["cem"] = rec["cem"].add(c_ep, c_u, part(n_g, n_s), c_it,
                                        trajectories={j - n_g: t for j, t in kept.items()
                                                      if j >= n_g})
        if use_iid:
            f = part(n_s, None)
            f["failure"] = f["failure"] & i_ok  # no plausible draw: never counted
            rec["iid"].evaluations += n_iid
            new["iid"] = rec["iid"].add(i_ep, i_u, f, plausible=i_ok)
        if progress or r > 0 or until_failures is not None or max_evaluations is not None:
            log(f"round {r}: budget {budget}, validated failures "
                + ", ".join(f"{k} {rec[k].failures}" for k in rec))
        return {"budget": budget, "failures": new}

    def write(status: dict[str, Any]) -> None:
        final = status["stopped"] != "running"
        doc = _document(ctx, tree, rec, g, cm, totals, status, replayer, replay_env,
                        chunk=chunk, iid_budget=iid_budget, weights=weights, t_start=t_start)
        _write_files(out, ctx, tree, rec, figure_rows if final else 0)
        write_json(doc, out / "attack.json")
        write.doc = doc

    rounds_loop(one_round, target=until_failures, max_evaluations=max_evaluations,
                write=write)
    result = write.doc
    for name in ARMS:
        if name not in arms:
            continue
        r = result["arms"][name]
        test = r.get("fisher_vs_iid")
        capped = name == "iid" and result["accounting"]["iid_capped"]
        log(f"{name}: {r['failures']} validated failures in {r['evaluations']:.0f} evaluations "
            f"= {r['per_1000']:.1f} per 1,000 [exact {r['per_1000_exact_interval'][0]:.1f}, "
            f"{r['per_1000_exact_interval'][1]:.1f}]"
            + (f"; Fisher against iid p = {test['p_two_sided']:.3g} (two-sided), "
               f"{test['p_greater']:.3g} (greater)" if test else "")
            + (" (iid capped)" if capped else ""))
    if use_iid and (grad or use_cem):
        other = "attack" if grad else "cem"
        log(f"patterns ({other} / iid): " + ", ".join(
            f"{p} {result['patterns'][other]['approach'][p]}/"
            f"{result['patterns']['iid']['approach'][p]}" for p in PATTERNS))
        for v in result["verdict"].values():
            log(v["line"])
    files = (["failures.npz"] if grad else []) + (["cem_failures.npz"] if use_cem else []) + (
        ["iid_failures.npz"] if use_iid else []) + (
        ["failures.png"] if grad or use_cem else [])
    log(f"wrote {out}/attack.json" + "".join(f", {f}" for f in files))
    return result


def _document(ctx: Setup, tree, rec: dict, g: dict, cm: dict, totals: dict, status: dict,
              replayer: Replayer, replay_env, *, chunk: int, iid_budget, weights,
              t_start: float) -> dict[str, Any]:
    """attack.json from the arms' records (``ArmRecord``) and the running totals so far."""
    from shine_jax import overrides
    from shine_lab.attack.rates import verdict

    config = ctx.attack.config
    arms = tuple(config.arms)
    grad, use_cem, use_iid = "gradient" in arms, "cem" in arms, "iid" in arms
    n_ep = tree.episodes
    budget, n_iid = totals["budget"], totals["iid"]
    found = {name: r.found() for name, r in rec.items()}
    selected = {}
    for name, f in found.items():
        sel = {k: v[f["failure"]] for k, v in f.items()}
        sel["episode"] = rec[name].field("episode", np.zeros((0,), np.int32))[f["failure"]]
        selected[name] = sel
    n_fail = {name: int(sel["failure"].sum()) for name, sel in selected.items()}
    evaluations = {name: r.evaluations for name, r in rec.items()}
    iid_ref = (n_fail["iid"], n_iid) if use_iid and n_iid > 0 else None
    arm_docs = {name: {**arm_summary(n_fail[name], evaluations[name],
                                     None if name == "iid" else iid_ref),
                       "distinct": distinct(selected[name]["episode"],
                                            selected[name]["pedestrian"],
                                            selected[name]["pattern"]),
                       "patterns": pattern_counts(selected[name]["pattern"],
                                                  selected[name]["side"])}
                for name in ARMS if name in arms}
    capped = bool(use_iid and iid_budget is not None and n_iid < budget)
    per_replay = replayer.seconds_per_episode
    result = {
        "planner": ctx.planner_name, "scenario": tree.scenario,
        "run": {"support": support(tree.scenario), "episodes": n_ep, "chunk": chunk,
                "iid_budget_cap": iid_budget, "weights": weights, "arms": list(arms),
                "objective": config.objective,
                "validation_plant": replay_env.plant,
                "validation_steps": replay_env.timeout_steps},
        "config": overrides.to_dict(tree),
        "rounds": status,
        "arms": {"budget": budget,
                 "unit": "closed-loop evaluations: one forward episode each (a gradient "
                         "iteration: k measured forward-equivalents per slot; a CEM sample: 1; "
                         "an i.i.d. draw: 1; a validation replay: 1)", **arm_docs},
        "verdict": {}, "rates": {}, "distinct": {}, "patterns": {},
        "accounting": {
            "unit": "one closed-loop evaluation = one forward episode; an attack iteration "
                    "costs k forward-equivalents per slot (measured), a validation replay 1",
            "budget": budget, "slots": n_ep, "iid_replays": n_iid, "iid_capped": capped,
            "iid_implausible_draws": totals["iid_implausible"],
            "iid_collisions": int(found["iid"]["collided"].sum()) if use_iid else 0,
            "seconds_per_replay_episode": per_replay,
            "replayed_episodes_with_padding": replayer.episodes,
        },
        "wall_time": {"total_s": time.time() - t_start,
                      "compile_replay_s": replayer.compile_seconds,
                      "replay_s": replayer.seconds, "device": jax.devices()[0].device_kind},
    }
    rates, acc, wall = result["rates"], result["accounting"], result["wall_time"]
    if use_iid:
        rates["iid"] = rate(n_fail["iid"], n_iid)
        result["distinct"]["iid"] = arm_docs["iid"]["distinct"]
        result["patterns"]["iid"] = arm_docs["iid"]["patterns"]
    if grad:
        evals_fe = g["evaluations"]
        n_cand = rec["gradient"].n
        kind = np.asarray(g["kind"], np.int32)
        k = g["seconds"] / max(g["iterations"], 1) / max(g["forward_s"] or 0.0, 1e-9)
        evals_time = g["seconds"] / max(per_replay, 1e-9) + n_cand
        rates["attack"] = rate(n_fail["gradient"], evals_fe)
        rates["attack_replay_time"] = rate(n_fail["gradient"], evals_time)
        result["distinct"]["attack"] = arm_docs["gradient"]["distinct"]
        result["patterns"]["attack"] = arm_docs["gradient"]["patterns"]
        if use_iid:
            result["patterns"]["comparison"] = compare(selected["gradient"], evals_fe,
                                                       selected["iid"], n_iid)
            result["verdict"]["gradient"] = verdict("gradient", arm_docs["gradient"],
                                                    result["patterns"]["comparison"])
        acc.update({
            "iterations": g["iterations"], "proposals": g["proposals"],
            "finite_proposals": g["finite"], "rejected_nonfinite": g["rejected"],
            "restarts": g["restarts"], "rollout_collisions_moving": g["rollout_moving"],
            "candidates": n_cand,
            "candidates_collision": int(np.sum(kind == 1)),
            "candidates_closest": int(np.sum(kind == 2)),
            "validated_failures": n_fail["gradient"],
            "validated_collisions": int(found["gradient"]["collided"].sum()),
            "seconds_per_iteration": g["seconds"] / max(g["iterations"], 1),
            "seconds_forward_pass": g["forward_s"],
            "forward_equivalents_per_iteration": k,
            "evaluations_forward_equivalents": evals_fe,
            "evaluations_replay_time": evals_time})
        wall.update({"compile_iterate_s": g["compile_iterate_s"],
                     "compile_forward_s": g["compile_forward_s"], "attack_s": g["seconds"]})
    if use_cem:
        rates["cem"] = rate(n_fail["cem"], cm["evaluations"])
        result["distinct"]["cem"] = arm_docs["cem"]["distinct"]
        result["patterns"]["cem"] = arm_docs["cem"]["patterns"]
        if use_iid:
            result["patterns"]["comparison_cem"] = compare(selected["cem"], cm["evaluations"],
                                                           selected["iid"], n_iid)
            result["verdict"]["cem"] = verdict("cem", arm_docs["cem"],
                                               result["patterns"]["comparison_cem"])
        acc["cem"] = {"evaluations": cm["evaluations"], "rollouts": cm["rollouts"],
                      "candidates": cm["candidates"], "validated_failures": n_fail["cem"],
                      "validated_collisions": int(found["cem"]["collided"].sum()),
                      "population": cm["population"], "iterations": cm["iterations"],
                      "unspent": budget - cm["evaluations"], "best_score_m": cm["best_score"],
                      "mean_std": cm["mean_std"]}
        wall.update({"cem_s": cm["seconds"], "compile_cem_s": cm["compile_s"]})
    return result


def _write_files(out: Path, ctx: Setup, tree, rec: dict, figure_rows: int) -> None:
    """The validated failures of each arm, replayable: failures.npz (gradient), cem_failures.npz,
    iid_failures.npz (each arm in rec, ``ArmRecord``); with figure_rows > 0 the figure of the
    first search arm's (gradient, else cem)."""
    meta = {"planner": ctx.planner_name, "scenario": tree.scenario, "seed": tree.seed,
            "objective": ctx.attack.config.objective}
    mat = lambda u, e: ctx.attack.materialize(jnp.asarray(u), jnp.asarray(e), ctx.scenarios,
                                              ctx.box)
    shape = tuple(int(d) for d in ctx.box.lo.shape[1:])
    figure = None
    for arm in ("gradient", "cem", "iid"):
        if arm not in rec:
            continue
        r = rec[arm]
        found = r.found()
        episode = r.field("episode", np.zeros((0,), np.int32))
        u = r.field("u", np.zeros((0,) + shape, np.float32))
        sel = np.flatnonzero(found["failure"])
        ep = episode[sel]
        extra = {"iteration": r.field("iteration", np.zeros((0,), np.int32))[sel]} if (
            arm != "iid") else {}
        name = "failures.npz" if arm == "gradient" else f"{arm}_failures.npz"
        source = "attack" if arm == "gradient" else arm
        save_failures(out / name, mat(u[sel], ep), keys=ctx.keys[ep],
                      info={"episode": ep, "pattern": found["pattern"][sel],
                            "side": found["side"][sel], "pedestrian": found["pedestrian"][sel],
                            "end_step": found["end_step"][sel], "speed": found["speed"][sel],
                            **extra, "u": u[sel]},
                      meta={**meta, "source": source})
        if figure is None and arm != "iid":
            figure = (arm, episode, found, sel, r.kept)
    if figure is None or figure_rows <= 0:
        return
    arm, episode, found, sel, kept = figure
    rows, seen = [], set()
    for j in sel:  # one row per pattern first, then the rest
        if int(j) in kept and found["pattern"][j] not in seen:
            seen.add(found["pattern"][j])
            rows.append(int(j))
    rows = (rows + [int(j) for j in sel if int(j) in kept and j not in rows])[:figure_rows]
    label = "attack" if arm == "gradient" else arm
    failures_figure([kept[j] for j in rows],
                    [f"{label} failure {i + 1}: episode {episode[j]}, "
                     f"{PATTERNS[found['pattern'][j]]} ({SIDES[found['side'][j]]} side), robot "
                     f"{found['speed'][j]:.2f} m/s" for i, j in enumerate(rows)],
                    [int(found["pedestrian"][j]) for j in rows], out / "failures.png",
                    walls=tuple(ctx.scenarios.walls), dt=tree.env.control_dt)
