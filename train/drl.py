"""Training the DRL baseline (SG-D3QN) in JAX: vmapped circle-crossing episodes, a JAX replay
buffer, double DQN targets with a target network, RE3 exploration, one-step lookahead.

    params, meta = train(DRLConfig(), DRLTrainConfig(), out="checkpoints/drl.msgpack")
    runs = train_seeds(DRLConfig(), DRLTrainConfig(), (0, 1, 2), out_dir="checkpoints/seeds")

train_seeds runs the same loop over a leading seed axis (seed_programs: the jitted pieces
vmapped), each seed with the keys train() derives from its seed (docs/drl.md, "Seeds").

Schedule (docs/drl.md). The reference runs one episode, then 50 batches of 100, 10,000 times.
Here a round runs n_envs episodes side by side (vmap; each to its end or the time limit, a
lax.scan of time_limit / model_dt steps, ended episodes frozen), writes their transitions into
the buffer and then takes batches_per_episode x n_envs gradient steps (a lax.scan), so the
ratio of gradient steps to episodes and to environment steps is the reference's. The first
warmup_episodes only fill the buffer; the target network is the online one copied every
target_update_episodes; the policy is evaluated greedily on eval_episodes fixed episodes every
eval_interval_episodes (and before training). One round is one jitted call.

Behaviour: the lookahead policy itself (shine_sim.baselines.drl.act; epsilon-greedy on top of it
only if epsilon_start > 0: the reference's epsilon is 0). Each gradient step samples batch_size
transitions uniformly and minimises, with one Adam (learning_rate) over both networks:

- the Q loss: mean (Q(s, a) - y)^2, y = r + beta r_RE3 + gamma' (1 - terminal) Q_target(s',
  argmax_a' Q(s', a')) (double DQN; terminal: collision or arrival, a timeout bootstraps);
- the motion loss: mean squared error of the motion predictor against each present human's
  displacement and next velocity (shine_sim.baselines.drl.motion_targets).

RE3 (Seo et al. 2021): a graph encoder with random weights, never trained, embeds s' in
re3_dim (128) dimensions; within the batch, r_RE3 = log(1 + distance to the re3_k-th nearest
other embedding) (the distance, not its index). With re3_normalize it is standardised by its
running mean and standard deviation over all batches so far (Chan's exact merge of batch
moments); the zero mean keeps the bonus from paying the robot to stay out of terminal states.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from shine_sim import circle_crossing as cc
from shine_sim.baselines import drl
from shine_train import replay
from shine_train.drl_recipe import DRLTrainConfig  # noqa: F401 (re-exported)


class RandomEncoder(nn.Module):
    """RE3's fixed random embedding of a state: a graph encoder's robot row, then a linear map."""

    x_dim: int = 32
    hidden: int = 64
    out: int = 128

    @nn.compact
    def __call__(self, robot, humans, mask):
        h = drl.GraphEncoder(self.x_dim, self.hidden, name="graph")(robot, humans, mask)[0]
        return drl.Dense(self.out, name="out")(h)


@struct.dataclass
class TrainState:
    """params ({"q", "motion"}), target (Q parameters), opt_state, re3_params (fixed),
    re3_stats (3,) [count, mean, M2] of the raw bonus, buffer, key."""

    params: Any
    target: Any
    opt_state: Any
    re3_params: Any
    re3_stats: jax.Array
    buffer: replay.Buffer
    key: jax.Array


def _item(world: drl.World) -> dict:
    """One buffer item's layout (for replay.init)."""
    return {"robot": world.robot, "humans": world.humans, "mask": world.mask,
            "action": jnp.zeros((), jnp.int32), "reward": jnp.zeros(()),
            "terminal": jnp.zeros((), bool), "next_robot": world.robot,
            "next_humans": world.humans}


def _where(flag, a, b):
    return jax.tree.map(lambda x, y: jnp.where(
        flag.reshape(flag.shape + (1,) * (x.ndim - flag.ndim)), x, y), a, b)


def rollout(drl_config: drl.DRLConfig, config: DRLTrainConfig, params, keys: jax.Array,
            epsilon, discount):
    """len(keys) episodes side by side: (Transition with axes (T, N), active (T, N), summary
    {name: (N,)}: return, success, collision, timeout, length)."""
    env = config.env
    n = keys.shape[0]
    k_reset = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    k_steps = jax.random.split(jax.random.fold_in(keys[0], 1), env.max_steps(drl_config.model_dt))
    states = jax.vmap(lambda k: cc.reset(k, env))(k_reset)
    policy = jax.vmap(lambda w: drl.act(drl_config, params, w, discount)[0])

    def body(carry, key):
        states, done = carry
        worlds = jax.vmap(lambda s: cc.observe(s, env))(states)
        action = policy(worlds)
        k_e, k_a = jax.random.split(key)
        explore = jax.random.uniform(k_e, (n,)) < epsilon
        action = jnp.where(explore, jax.random.randint(k_a, (n,), 0, drl_config.n_actions),
                           action)
        nxt, tr = jax.vmap(lambda s, a: cc.step(s, a, drl_config, env))(states, action)
        active = ~done
        states = _where(done, states, nxt)
        done = done | tr.collision | tr.reached | tr.timeout
        return (states, done), (tr, active)

    (_, _), (trs, active) = jax.lax.scan(body, (states, jnp.zeros((n,), bool)), k_steps)
    summary = {"return": jnp.sum(jnp.where(active, trs.reward, 0.0), 0),
               "success": jnp.any(active & trs.reached, 0),
               "collision": jnp.any(active & trs.collision, 0),
               "length": jnp.sum(active, 0)}
    summary["timeout"] = ~(summary["success"] | summary["collision"])
    return trs, active, summary


def _merge_moments(stats: jax.Array, x: jax.Array) -> jax.Array:
    """[count, mean, M2] of everything so far merged with the batch x (Chan et al.)."""
    n_a, mean_a, m2_a = stats[0], stats[1], stats[2]
    n_b = jnp.asarray(x.size, stats.dtype)
    mean_b = jnp.mean(x)
    m2_b = jnp.sum((x - mean_b) ** 2)
    n = n_a + n_b
    delta = mean_b - mean_a
    return jnp.stack([n, mean_a + delta * n_b / n, m2_a + m2_b + delta**2 * n_a * n_b / n])


def re3_bonus(embeddings: jax.Array, k: int) -> jax.Array:
    """log(1 + distance to the k-th nearest other row) for each row of embeddings (B, D)."""
    d2 = jnp.sum((embeddings[:, None, :] - embeddings[None, :, :]) ** 2, -1)
    dist = jnp.sqrt(jnp.maximum(d2, 0.0))
    kth = -jax.lax.top_k(-dist, k + 1)[0][:, k]  # the row itself (distance 0) comes first
    return jnp.log1p(kth)


def make_update(drl_config: drl.DRLConfig, config: DRLTrainConfig, optimiser, discount):
    """One gradient step: (carry (params, target, opt_state, re3_stats), key, buffer, re3
    params) -> (carry, metrics). The features of s and s' are computed once, and Q(s') and
    Q_target(s') are one pass vmapped over both parameter sets (fewer kernels: a step is
    latency-bound on a GPU)."""
    qnet, mnet = drl.q_network(drl_config), drl.motion_network(drl_config)
    encoder = RandomEncoder(drl_config.x_dim, drl_config.embed_hidden, config.re3_dim)
    features = jax.vmap(lambda w: drl.features(w, drl_config))

    def batched(net, p, robot, humans, mask):
        return jax.vmap(lambda r, h, m: net.apply({"params": p}, r, h, m))(robot, humans, mask)

    def worlds(batch, prefix=""):
        return drl.World(robot=batch[prefix + "robot"], humans=batch[prefix + "humans"],
                         mask=batch["mask"])

    def loss_fn(params, robot, humans, mask, action, y, moved):
        q = batched(qnet, params["q"], robot, humans, mask)
        q_sa = jnp.take_along_axis(q, action[:, None], 1)[:, 0]
        loss_q = jnp.mean((q_sa - y) ** 2)
        pred = batched(mnet, params["motion"], robot, humans, mask)
        present = jnp.broadcast_to(mask[..., None], pred.shape)
        loss_m = jnp.sum(jnp.where(present, (pred - moved) ** 2, 0.0)) / jnp.maximum(
            jnp.sum(present), 1)
        return loss_q + loss_m, (loss_q, loss_m, jnp.mean(q_sa))

    def update(carry, key, buffer, re3_params):
        params, target, opt_state, stats = carry
        batch = replay.sample(buffer, key, config.batch_size)
        w, w2 = worlds(batch), worlds(batch, "next_")
        mask = batch["mask"]
        (robot, humans), (robot2, humans2) = features(w), features(w2)
        nets = jax.tree.map(lambda a, b: jnp.stack([a, b]), params["q"], target)
        q_next, q_next_target = jax.vmap(lambda p: batched(qnet, p, robot2, humans2, mask))(nets)
        best = jnp.argmax(q_next, -1)
        bootstrap = jnp.take_along_axis(q_next_target, best[:, None], 1)[:, 0]
        reward = batch["reward"]
        bonus = jnp.zeros_like(reward)
        if config.re3:
            raw = re3_bonus(batched(encoder, re3_params, robot2, humans2, mask), config.re3_k)
            stats = _merge_moments(stats, raw)
            if config.re3_normalize:
                std = jnp.sqrt(stats[2] / jnp.maximum(stats[0], 1.0))
                bonus = (raw - stats[1]) / (std + 1e-6)
            else:
                bonus = raw
            reward = reward + config.re3_beta * bonus
        y = jax.lax.stop_gradient(
            reward + discount * (1.0 - batch["terminal"].astype(reward.dtype)) * bootstrap)
        moved = jax.vmap(drl.motion_targets)(w, w2)
        (_, (loss_q, loss_m, q_mean)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, robot, humans, mask, batch["action"], y, moved)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, target, opt_state, stats), {
            "loss_q": loss_q, "loss_motion": loss_m, "q": q_mean, "bonus": jnp.mean(bonus)}

    return update


@dataclasses.dataclass(frozen=True)
class Programs:
    """The jitted pieces of a round (one compile each per config and shape)."""

    rollout: Any  # (params, keys, epsilon) -> (transitions, active, summary)
    store: Any  # (buffer, transitions, active) -> buffer (donated)
    updates: Any  # (carry, buffer, re3_params, key) -> (carry, metrics): a round's updates
    optimiser: Any
    #: whether every argument but epsilon has a leading seed axis (seed_programs)
    seeds: bool = False


@functools.lru_cache(maxsize=8)
def programs(drl_config: drl.DRLConfig, config: DRLTrainConfig, discount: float) -> Programs:
    """The jitted rollout, buffer write and gradient-step scan of these configs (cached)."""
    optimiser = optax.adam(config.learning_rate)
    update = make_update(drl_config, config, optimiser, discount)

    def store(buffer, trs, active):
        items = {"robot": trs.world.robot, "humans": trs.world.humans, "mask": trs.world.mask,
                 "action": trs.action, "reward": trs.reward,
                 "terminal": trs.collision | trs.reached, "next_robot": trs.next_world.robot,
                 "next_humans": trs.next_world.humans}
        flat = jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), items)
        return replay.add(buffer, flat, active.reshape(-1))

    unroll = config.update_unroll or (4 if jax.default_backend() == "gpu" else 1)

    def updates(carry, buffer, re3_params, key):
        carry, m = jax.lax.scan(lambda c, k: update(c, k, buffer, re3_params), carry,
                                jax.random.split(key, config.updates_per_round), unroll=unroll)
        return carry, {k: jnp.mean(v) for k, v in m.items()}

    return Programs(
        rollout=jax.jit(lambda params, keys, eps: rollout(drl_config, config, params, keys, eps,
                                                          discount)),
        store=jax.jit(store, donate_argnums=0), updates=jax.jit(updates, donate_argnums=0),
        optimiser=optimiser)


@functools.lru_cache(maxsize=8)
def seed_programs(drl_config: drl.DRLConfig, config: DRLTrainConfig,
                  discount: float) -> Programs:
    """programs() with a leading seed axis S on every argument and result but epsilon (vmap,
    then jit): S independent runs as one program each, about the cost of one on a GPU, where a
    gradient step of batch 100 is bound by kernel latency."""
    one = programs(drl_config, config, discount)
    return Programs(rollout=jax.jit(jax.vmap(one.rollout, in_axes=(0, 0, None))),
                    store=jax.jit(jax.vmap(one.store), donate_argnums=0),
                    updates=jax.jit(jax.vmap(one.updates), donate_argnums=0),
                    optimiser=one.optimiser, seeds=True)


def run_round(prog: Programs, config: DRLTrainConfig, state: TrainState, epsilon: float, *,
              do_update: bool) -> tuple[TrainState, dict]:
    """One round: n_envs episodes into the buffer, then (do_update) a round's gradient steps.
    Returns the new state and the round's metrics (device scalars). With seed_programs, state
    and metrics have a leading seed axis and each seed splits its own key as one run would."""
    split3 = lambda k: jax.random.split(k, 3)  # noqa: E731
    envs = lambda k: jax.random.split(k, config.n_envs)  # noqa: E731
    if prog.seeds:
        split3, envs = jax.vmap(split3), jax.vmap(envs)
    parts = split3(state.key)
    key, k_roll, k_upd = (parts[..., i, :] for i in range(3))
    keys = envs(k_roll)
    trs, active, summary = prog.rollout(state.params, keys, jnp.float32(epsilon))
    buffer = prog.store(state.buffer, trs, active)
    axes = (-1,) if prog.seeds else None  # over the episodes ([T,] N); per seed
    metrics = {k: jnp.mean(v.astype(jnp.float32), axis=axes) for k, v in summary.items()}
    metrics["env_steps"] = jnp.sum(active, axis=(-2, -1) if prog.seeds else None)
    state = state.replace(buffer=buffer, key=key)
    if do_update:
        carry = (state.params, state.target, state.opt_state, state.re3_stats)
        (params, target, opt_state, stats), m = prog.updates(carry, buffer, state.re3_params,
                                                             k_upd)
        state = state.replace(params=params, target=target, opt_state=opt_state,
                              re3_stats=stats)
        metrics.update(m)
    return state, metrics


def init_state(drl_config: drl.DRLConfig, config: DRLTrainConfig, key: jax.Array,
               optimiser) -> TrainState:
    """The state before training: fresh networks (the target a copy), the RE3 encoder, an
    empty buffer."""
    return _init_state(drl_config, config, optimiser)(key)


@functools.lru_cache(maxsize=8)
def _init_state(drl_config: drl.DRLConfig, config: DRLTrainConfig, optimiser):
    encoder = RandomEncoder(drl_config.x_dim, drl_config.embed_hidden, config.re3_dim)

    @jax.jit
    def make(key):
        k_params, k_re3, key = jax.random.split(key, 3)
        params = drl.init_params(k_params, drl_config)
        example = cc.observe(cc.reset(jax.random.PRNGKey(0), config.env), config.env)
        shapes = jax.eval_shape(lambda: encoder.init(
            jax.random.PRNGKey(0), *drl.features(example, drl_config), example.mask))
        re3_params = drl.uniform_init(k_re3, shapes["params"])
        return TrainState(params=params, target=jax.tree.map(jnp.copy, params["q"]),
                          opt_state=optimiser.init(params), re3_params=re3_params,
                          re3_stats=jnp.zeros(3),
                          buffer=replay.init(_item(example), config.buffer_size), key=key)

    return make


def evaluation_summary(summary: dict, model_dt: float) -> dict:
    """Rates and means of an evaluation's per-episode summary (numpy)."""
    s = {k: np.asarray(v) for k, v in summary.items()}
    ok = s["success"].astype(bool)
    return {"success_rate": float(ok.mean()), "collision_rate": float(s["collision"].mean()),
            "timeout_rate": float(s["timeout"].mean()), "return": float(s["return"].mean()),
            "time_to_goal": float(s["length"][ok].mean() * model_dt) if ok.any() else None}


def train(drl_config: drl.DRLConfig = drl.DRLConfig(),
          config: DRLTrainConfig = DRLTrainConfig(), *, out: str | Path | None = None,
          progress: bool = True, log=print) -> tuple[Any, dict]:
    """Train; returns (params, meta). out: checkpoint written (atomically) after each
    evaluation and at the end. meta: the schedule, timing, device and the evaluation history."""
    [(params, meta)] = _train(drl_config, config, (config.seed,), [out], vmapped=False,
                              progress=progress, log=log)
    return params, meta


#: train_seeds' summary beside the checkpoints (benchmarks.drl_seeds writes drl_seeds.json)
SEEDS_FILE = "drl_seeds_train.json"


def seed_checkpoint(out_dir: str | Path, seed: int) -> Path:
    """Where train_seeds writes seed's checkpoint: out_dir/drl_seed{seed}.msgpack."""
    return Path(out_dir) / f"drl_seed{seed}.msgpack"


def check_seeds(seeds) -> tuple[int, ...]:
    """The seeds as a tuple of ints; ValueError (one line) when empty, negative, repeated or not
    integers."""
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("seeds: none given")
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int | np.integer)]
    if bad:
        raise ValueError(f"seeds must be integers, got {bad[0]!r}")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {min(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds repeat: {', '.join(map(str, seeds))}")
    return tuple(int(s) for s in seeds)


def train_seeds(drl_config: drl.DRLConfig = drl.DRLConfig(),
                config: DRLTrainConfig = DRLTrainConfig(), seeds=(0, 1, 2), *,
                out_dir: str | Path | None = None, progress: bool = True, log=print,
                record: dict | None = None) -> list[tuple[Any, dict]]:
    """train() for several seeds at once: one program over a leading seed axis (seed_programs),
    so S seeds cost about one on a GPU. Seed s gets exactly the keys train() derives from
    config.seed = s (its networks, episodes, batches and evaluation episodes), so each equals
    train() of that seed up to float reassociation. Returns [(params, meta)] in seed order, each
    meta as train()'s (drl_train.seed = s) plus "seed" and "trained_with_seeds".

    out_dir: after every evaluation, each seed's checkpoint out_dir/drl_seed{s}.msgpack
    (drl.save, atomically) and out_dir/drl_seeds_train.json (SEEDS_FILE: per seed its final
    evaluation, history, checkpoint and steps; the wall time, device and `record`, e.g. the
    command and the config tree; "complete" false until the last round), so a stopped run
    leaves its last evaluation.
    """
    seeds = check_seeds(seeds)
    outs = [None if out_dir is None else seed_checkpoint(out_dir, s) for s in seeds]
    t0 = time.time()

    def summary(metas, complete):
        from shine_jax.atomic import write_text
        from shine_sim.evaluation.metrics import json_safe

        doc = {"seeds": list(seeds), "complete": complete,
               "wall_s": round(time.time() - t0, 1), "device": jax.devices()[0].device_kind,
               **(record or {}),
               "drl": _to_dict(drl_config), "drl_train": _to_dict(config),
               "runs": {str(s): {"checkpoint": outs[i].name, "final": m["history"][-1],
                                 "history": m["history"], "episodes": m["episodes"],
                                 "gradient_steps": m["gradient_steps"],
                                 "env_steps": m["env_steps"], "seconds": m["seconds"]}
                        for i, (s, m) in enumerate(zip(seeds, metas, strict=True))}}
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_text(Path(out_dir) / SEEDS_FILE,
                   json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n")

    results = _train(drl_config, config, seeds, outs, vmapped=True, progress=progress, log=log,
                     on_checkpoint=None if out_dir is None else summary)
    for _, meta in results:
        meta.update(seed=meta["drl_train"]["seed"], trained_with_seeds=list(seeds))
    return results


def _to_dict(config):
    from shine_jax import overrides

    return overrides.to_dict(config)


def _train(drl_config, config, seeds, outs, *, vmapped, progress, log, on_checkpoint=None):
    """The training loop of train() (one seed, unbatched programs) and train_seeds() (a leading
    seed axis): [(params, meta)] per seed. on_checkpoint(metas, complete) after each
    evaluation's checkpoints are written."""
    discount = drl_config.discount(config.env.v_pref)
    common = dataclasses.replace(config, seed=0)  # the programs never read the seed: one cache
    prog = (seed_programs if vmapped else programs)(drl_config, common, discount)
    init = _init_state(drl_config, common, prog.optimiser)
    keys = [jax.random.PRNGKey(s) for s in seeds]
    eval_keys = [jax.random.split(jax.random.PRNGKey(s + 1), config.eval_episodes)
                 for s in seeds]
    if vmapped:
        state = _vmapped(init)(jnp.stack(keys))
        eval_keys = jnp.stack(eval_keys)
        pick = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    else:
        state, eval_keys = init(keys[0]), eval_keys[0]
        pick = lambda tree, i: tree  # noqa: E731
    configs = [dataclasses.replace(config, seed=s) for s in seeds]
    n = len(seeds)
    histories, curves = [[] for _ in seeds], [[] for _ in seeds]
    env_steps = [0] * n
    t0 = time.time()
    gradient_steps = 0
    metas: list[dict] = [{} for _ in seeds]
    name = (lambda i: "") if n == 1 else (lambda i: f"seed {seeds[i]}: ")

    def run_eval(episode: int):
        summary = jax.tree.map(np.asarray, prog.rollout(state.params, eval_keys,
                                                        jnp.float32(0.0))[2])
        for i in range(n):
            ev = evaluation_summary(pick(summary, i), drl_config.model_dt)
            ev.update(episode=episode, gradient_steps=gradient_steps,
                      seconds=round(time.time() - t0, 1))
            histories[i].append(ev)
            line = (f"{name(i)}episode {episode}: eval success {ev['success_rate']:.2f}, "
                    f"collision {ev['collision_rate']:.2f}, timeout {ev['timeout_rate']:.2f}, "
                    f"return {ev['return']:.3f} ({gradient_steps} gradient steps, "
                    f"{ev['seconds']:.0f} s)")
            (bar.write if bar is not None else log)(line)

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=config.rounds * config.n_envs, unit="episode",
                   desc="train-drl" if n == 1 else f"train-drl x{n} seeds")
    run_eval(0)
    for r in range(config.rounds):
        if r % config.target_rounds == 0:
            state = state.replace(target=jax.tree.map(jnp.copy, state.params["q"]))
        episode = r * config.n_envs
        state, m = run_round(prog, config, state, config.epsilon(episode),
                             do_update=r >= config.warmup_rounds)
        m = {k: np.atleast_1d(np.asarray(v, np.float64)) for k, v in m.items()}  # (S,)
        for i in range(n):
            env_steps[i] += int(m["env_steps"][i])
        if r >= config.warmup_rounds:
            gradient_steps += config.updates_per_round
        for i in range(n):
            curves[i].append({"episode": episode + config.n_envs,
                              **{k: round(float(v[i]), 5) for k, v in m.items()
                                 if k != "env_steps"}})
        if bar is not None:
            bar.update(config.n_envs)
            each = lambda k: "/".join(f"{v:.2g}" for v in m[k]) if k in m else "nan"  # noqa
            bar.set_postfix(ret=each("return"), success=each("success"), loss=each("loss_q"))
        if (r + 1) % config.eval_rounds == 0 or r + 1 == config.rounds:
            run_eval(episode + config.n_envs)
            metas = [_meta(drl_config, configs[i], discount, histories[i], curves[i],
                           gradient_steps, env_steps[i], time.time() - t0) for i in range(n)]
            for i, out in enumerate(outs):
                if out is not None:
                    drl.save(out, pick(state.params, i), drl_config, meta=metas[i])
            if on_checkpoint is not None:
                on_checkpoint(metas, r + 1 == config.rounds)
    if bar is not None:
        bar.close()
    return [(pick(state.params, i), metas[i]) for i in range(n)]


@functools.lru_cache(maxsize=8)
def _vmapped(fn):
    return jax.jit(jax.vmap(fn))


def _meta(drl_config, config, discount, history, curve, gradient_steps, env_steps, seconds):
    from shine_jax import overrides

    return {"discount": discount, "episodes": config.rounds * config.n_envs,
            "gradient_steps": gradient_steps, "env_steps": env_steps,
            "seconds": round(seconds, 1), "device": jax.devices()[0].device_kind,
            "history": history, "curve": curve, "drl": overrides.to_dict(drl_config),
            "drl_train": overrides.to_dict(config),
            "estimated_full_gradient_steps": DRLTrainConfig().gradient_steps}


def time_per_step(drl_config: drl.DRLConfig = drl.DRLConfig(),
                  config: DRLTrainConfig = DRLTrainConfig(), *, rounds: int = 2) -> dict:
    """Seconds per round and per gradient step of this config (compile excluded): runs the
    warm-up collection once, then `rounds` rounds with updates. For sizing the full run."""
    discount = drl_config.discount(config.env.v_pref)
    prog = programs(drl_config, config, discount)
    state = init_state(drl_config, config, jax.random.PRNGKey(config.seed), prog.optimiser)

    def timed(do_update):
        nonlocal state
        t0 = time.time()
        state, m = run_round(prog, config, state, 0.0, do_update=do_update)
        jax.block_until_ready(m)
        return time.time() - t0

    timed(False)  # compile
    collect_s = timed(False)
    timed(True)  # compile
    round_s = sum(timed(True) for _ in range(rounds)) / rounds
    per_update = max(round_s - collect_s, 0.0) / config.updates_per_round
    return {"collect_s": collect_s, "round_s": round_s, "update_s": per_update,
            "device": jax.devices()[0].device_kind,
            "estimate_s": config.rounds * collect_s + config.gradient_steps * per_update}
