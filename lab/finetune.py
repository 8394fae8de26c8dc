"""The SHINE cost trained on closed-loop outcomes (DAgger on counterfactual branches).

    params, report = finetune(tree, params=shipped, progress=True)

Start from the imitation weights. Each round: run episodes with the current network (the
planner `shine bench` runs), sample decisions and branch every class (shine_lab.branches),
label each decision that matters with its oracle-equivalent classes, add it to the aggregate,
and take `finetune.steps` Adam steps on

    loss = closed-loop term + imitation_weight x imitation term,

where the closed-loop term is -log of the probability the network's softmax over the valid
candidates (p_k proportional to exp(-cost_k)) gives the oracle-equivalent set, and the
imitation term is the imitation training's own loss (shine_train.fit: costs regressed on the
candidates' labels) on ETH/UCY training problems, so that the network stays human-like. The
decisions that do not matter carry no label (every class is as good) and are left out.
"""

from __future__ import annotations

import dataclasses
import io
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from shine_jax import atomic, network
from shine_jax import planner as pl
from shine_jax.errors import UserError
from shine_lab import branches as br
from shine_sim import env as env_lib
from shine_sim.perception import Perceived, PerceivedState


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
    """rounds: DAgger rounds (collect with the current network, label, aggregate, retrain);
    steps: Adam steps per round; batch_size: labelled decisions per step; learning_rate;
    imitation_weight: the imitation term's weight (0: closed-loop outcomes only);
    imitation_problems: ETH/UCY training problems for it (0: none, no data needed); seed."""

    rounds: int = 3
    steps: int = 200
    batch_size: int = 64
    learning_rate: float = 1e-4
    imitation_weight: float = 1.0
    imitation_problems: int = 2048
    seed: int = 0

    def __post_init__(self):
        if min(self.rounds, self.steps, self.batch_size) < 1:
            raise ValueError("finetune.rounds, finetune.steps and finetune.batch_size must be "
                             ">= 1")
        if self.learning_rate <= 0 or self.imitation_weight < 0 or self.imitation_problems < 0:
            raise ValueError("finetune.learning_rate must be > 0, imitation_weight and "
                             "imitation_problems >= 0")


def decision_features(held: br.Held, env_config, scenario, plant, crowd, pstate
                      ) -> network.Features:
    """The network's input at a kept decision (one episode; the loop's carry before the
    replan): the observation the planner got (through the tracker, with its key), its
    prediction and guidance candidates (the same key as the step's), as in the step."""
    obs = env_lib.observe(plant, crowd, scenario.goal)
    if isinstance(pstate, PerceivedState):
        _, k_see = jax.random.split(pstate.key)
        obs, _ = Perceived(held, env_config.tracker).see(k_see, pstate.tracker, obs)
        pstate = pstate.planner
    state = pstate.planner
    cfg = held.config
    with jax.default_matmul_precision(cfg.matmul_precision or "default"):
        predicted = jax.lax.stop_gradient(pl.predict(cfg, state, obs))
        _, k_plan = jax.random.split(state.key)
        guided = pl.guide(cfg, state, predicted, key=k_plan)
        return pl.features(cfg, guided.result, predicted)


def labelled(held, scenarios, env_config, decisions: br.Decisions, outcomes: br.Outcome, *,
             config: br.BranchConfig) -> tuple[network.Features, np.ndarray, np.ndarray]:
    """(features (D, ...), valid (D, K), target (D, K) oracle-equivalent) of the D decisions
    that matter, flattened over episodes and decisions."""
    valid = np.asarray(decisions.valid, bool)
    _, equivalent = br.oracle(outcomes, valid, config=config)
    equivalent = np.asarray(equivalent)
    matters = (np.asarray(decisions.running) & (valid.sum(-1) >= 2)
               & np.any(valid & ~equivalent, -1))
    e, s = valid.shape[:2]
    episode = np.repeat(np.arange(e), s)
    flat = jax.tree.map(lambda x: np.asarray(x).reshape((e * s,) + np.shape(x)[2:]),
                        (decisions.plant, decisions.crowd, decisions.pstate))
    take = np.flatnonzero(matters.reshape(-1))
    if take.size == 0:
        return None, np.zeros((0,) + valid.shape[2:], bool), np.zeros((0,) + valid.shape[2:],
                                                                      bool)
    pick = lambda tree, ix: jax.tree.map(lambda x: x[ix], tree)
    feats = jax.jit(jax.vmap(lambda sc, p, c, ps: decision_features(
        held, env_config, sc, p, c, ps)))(pick(scenarios, episode[take]),
                                          *pick(flat, take))
    return (jax.tree.map(np.asarray, feats), valid.reshape(e * s, -1)[take],
            equivalent.reshape(e * s, -1)[take])


def closed_loop_loss(params, feats, valid, target, net_config) -> jax.Array:
    """Mean over decisions of -log sum_{k in target} softmax(-cost)_k over the valid k."""
    costs = jax.vmap(lambda f: network.cost(params, f, net_config))(feats)
    logits = jnp.where(valid, -costs, -jnp.inf)
    logp = jax.nn.log_softmax(logits, axis=-1)
    hit = jax.nn.logsumexp(jnp.where(target & valid, logp, -jnp.inf), axis=-1)
    return -jnp.mean(hit)


def uniform_loss(valid, target) -> float:
    """closed_loop_loss of a selector that picks uniformly among the valid classes: the mean of
    -log(|target & valid| / |valid|), the figure a trained network must go below."""
    valid, target = np.asarray(valid, bool), np.asarray(target, bool)
    return float(np.mean(-np.log((target & valid).sum(-1) / valid.sum(-1))))


def _concat(parts):
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)


def finetune(tree, *, params, progress: bool = True, log=print, imitation=None,
             on_round=None) -> tuple:
    """DAgger rounds on the tree's scenario (episodes, seed, env, planner, branches,
    finetune sections) from `params`. imitation: (problems dict, candidates dict) of ETH/UCY
    training problems for the imitation term (shine_train.fit's batch dicts; None: none).
    on_round(params, report): called after every round with the weights and the report so far
    (e.g. to write them, so that a time limit leaves the last finished round).
    Returns (params, report)."""
    from shine_sim.scenarios import episode_keys
    from shine_train import fit

    cfg, bcfg = tree.finetune, tree.branches
    net_config = tree.planner.network
    optimiser = optax.adam(cfg.learning_rate)
    opt_state = optimiser.init(params)
    rng = np.random.default_rng(cfg.seed)
    w_imit = cfg.imitation_weight if imitation is not None else 0.0

    @jax.jit
    def step(params, opt_state, feats, valid, target, pd, cd, key):
        def loss_fn(prm):
            closed = closed_loop_loss(prm, feats, valid, target, net_config)
            if pd is None:
                return closed, (closed, jnp.zeros(()))
            imit = fit.regression_loss(prm, fit.batch_features(pd, cd, None, 0.0),
                                       cd["labels"], cd["valid"], key, net_config)
            return closed + w_imit * imit, (closed, imit)

        (loss, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, parts

    data, rounds = [], []
    t0 = time.time()
    report = lambda: {"rounds": rounds, "seconds": round(time.time() - t0, 1),
                      "imitation": imitation is not None}
    for r in range(cfg.rounds):
        held = br.Held(pl.Planner(dataclasses.replace(tree.planner, kind="shine"), params))
        seed = tree.seed + 1000 * r  # fresh episodes each round
        scenarios = env_lib.make_scenarios(tree.scenario, seed, tree.episodes,
                                           tree.pedestrians, layout=tree.layout)
        keys = jax.random.split(jax.random.fold_in(episode_keys(seed, 1)[0], 1),
                                tree.episodes)
        log(f"round {r + 1}: collecting decisions from {tree.episodes} episodes "
            f"({time.time() - t0:.0f} s in)")
        decisions = jax.tree.map(np.asarray, br.collect(held, scenarios, tree.env, keys,
                                                        config=bcfg))
        log(f"round {r + 1}: branching every class of them ({time.time() - t0:.0f} s in)")
        outcomes = br.run_branches(held, scenarios, tree.env, decisions, config=bcfg)
        feats, valid, target = labelled(held, scenarios, tree.env, decisions, outcomes,
                                        config=bcfg)
        log(f"round {r + 1}: training ({time.time() - t0:.0f} s in)")
        if feats is not None:
            data.append((feats, valid, target))
        n = sum(len(v) for _, v, _ in data)
        if n == 0:
            rounds.append({"round": r + 1, "labelled": 0, "loss": None})
            log(f"round {r + 1}: no decision that matters yet")
            if on_round is not None:
                on_round(params, report())
            continue
        all_feats, all_valid, all_target = _concat(data)
        before = float(closed_loop_loss(params, all_feats, all_valid, all_target, net_config))
        losses = []
        for i in range(cfg.steps):
            idx = rng.integers(0, n, cfg.batch_size)
            pd = cd = None
            if imitation is not None:
                j = rng.integers(0, len(imitation[1]["valid"]), cfg.batch_size)
                pd = {k: v[j] for k, v in imitation[0].items()}
                cd = {k: v[j] for k, v in imitation[1].items()}
            params, opt_state, loss, _ = step(
                params, opt_state, jax.tree.map(lambda x, ix=idx: x[ix], all_feats), all_valid[idx],
                all_target[idx], pd, cd, jax.random.PRNGKey(cfg.seed * 7919 + i))
            losses.append(float(loss))
        after = float(closed_loop_loss(params, all_feats, all_valid, all_target, net_config))
        rounds.append({"round": r + 1, "labelled": int(n), "new": int(len(valid)),
                       "closed_loop_loss_before": before, "closed_loop_loss_after": after,
                       "closed_loop_loss_uniform": uniform_loss(all_valid, all_target),
                       "mean_step_loss": float(np.mean(losses))})
        log(f"round {r + 1}: {n} labelled decisions ({len(valid)} new); closed-loop loss "
            f"{before:.4f} -> {after:.4f} (a uniform pick among the valid classes: "
            f"{rounds[-1]['closed_loop_loss_uniform']:.4f}; {time.time() - t0:.0f} s in)")
        if on_round is not None:
            on_round(params, report())
    return params, report()


def imitation_data(n_problems: int, *, seed: int = 0, data_dir=None, progress: bool = False,
                   config=None, held_out: str | None = None):
    """(problems dict, candidates dict) of n_problems ETH/UCY training problems (every scene, or
    every scene but held_out: a Table I fold's training split; our candidates with the imitation
    training's labels) for the imitation term. config: the
    tree's `train` section (shine_train.fit.TrainConfig; None: its defaults), whose
    candidate_chunk problems go through the guidance per compiled call (at most n_problems; on
    the CPU a chunk of 256 peaks near 23 GB, one of 32 near 3.6 GB: docs/branches.md)."""
    from shine_train import candidates as cand
    from shine_train import eth_ucy, fit

    config = fit.TrainConfig() if config is None else config
    split = eth_ucy.leave_one_out(held_out)
    problems = fit.load_problems(split.train, data_dir, n_problems, seed)
    generator = cand.CandidateConfig.ours()
    c = cand.generate(jax.random.PRNGKey(seed), problems, generator.guidance(),
                      candidates=generator, chunk=max(1, min(config.candidate_chunk, n_problems)),
                      label_kind=config.label_kind, progress=progress)
    usable = np.flatnonzero(np.asarray(c.valid).any(-1))
    pd, cd = fit.as_dicts(problems, c, usable)
    return ({k: np.asarray(v) for k, v in pd.items()}, {k: np.asarray(v) for k, v in cd.items()})


def imitation_meta(n_problems: int, *, seed: int, config=None, held_out: str | None) -> dict:
    """What determines imitation_data's output (its arguments, the train section's label kind):
    a saved file is reused only where these match."""
    from shine_train import fit

    config = fit.TrainConfig() if config is None else config
    return {"problems": int(n_problems), "seed": int(seed), "held_out": held_out,
            "label_kind": config.label_kind, "candidates": "ours"}


def save_imitation(path, imitation, *, meta: dict):
    """Write imitation_data's (problems dict, candidates dict) and its meta as one .npz
    (atomically: a temporary file, then a rename)."""
    problems, candidates = imitation
    arrays = {**{f"problems/{k}": np.asarray(v) for k, v in problems.items()},
              **{f"candidates/{k}": np.asarray(v) for k, v in candidates.items()}}
    buf = io.BytesIO()
    np.savez_compressed(buf, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    return atomic.write_bytes(path, buf.getvalue())


def load_imitation(path, *, expect: dict):
    """The (problems dict, candidates dict) save_imitation wrote. UserError (one line) when the
    file is missing or not one, or when its meta differ from expect (another problem count,
    seed, fold or label kind than the run asks for)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            parts = ({}, {})
            for name in z.files:
                part, _, key = name.partition("/")
                if part in ("problems", "candidates"):
                    parts[part == "candidates"][key] = z[name]
    except FileNotFoundError:
        raise UserError(f"--imitation {path}: no such file") from None
    except (OSError, ValueError, KeyError) as e:
        raise UserError(f"--imitation {path}: not an imitation file written by shine finetune "
                        f"({type(e).__name__})") from None
    differ = {k: (meta.get(k), v) for k, v in expect.items() if meta.get(k) != v}
    if differ:
        said = ", ".join(f"{k} {a!r} where this run asks for {b!r}" for k, (a, b) in
                         differ.items())
        raise UserError(f"--imitation {path}: made for another run ({said})")
    from shine_train import fit

    if any(set(d) != set(keys) for d, keys in zip(parts, fit.BATCH_KEYS, strict=True)):
        raise UserError(f"--imitation {path}: its arrays are not the imitation term's")
    return parts
