"""Training the SHINE network with optax on ETH/UCY planning problems (clean leave-one-out).

The test scene's files never enter training, validation or candidate generation. Loss: mean
squared error between the network's cost and the label y_g over the valid candidates of each
problem. Optimiser (docs/reference.md, 'Training recipe'): gradients clipped by value (0.909),
L2 weight decay 1e-5 added to the gradients (PyTorch Adam's weight_decay), Adam decayed by x0.9999
per step, batch 32, 10 epochs. Training adds Gaussian noise (std 0.57 m by default) to every past
position but the current one, robot and neighbours.

Defaults that differ from the paper's fold recipe, chosen by measurement (see
docs/history/benchmarks-2026-12.md,
section "Training recipe and time per fold", for the validation accuracies of each choice): the
regression target is the public code's sqrt-L1 label (the paper's MSE label is still what accuracy
is measured against) and the learning rate is 1e-3 (the reference's rate for its all-scene model)
for every fold. MSE labels divided by the neighbour count are tiny (1/40 for one flipped
pedestrian), so their signal drowns in the history noise.

Candidates: `candidate_sets=3` (default) plans three sets with fresh keys once and cycles through
them over the epochs; `candidate_sets=None` regenerates every epoch (the reference's choice: fresh
guidance samples act as augmentation; 10 plans of the training set instead of 3). The parameters
with the best validation accuracy are kept.

Candidate generator: `candidates` (shine_train.candidates.CandidateConfig; "ours" by default, or the
reference implementation's sets); the checkpoint's meta records it as "candidates" (its name) and
"candidate_config" (every switch).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from shine_jax import network
from shine_train import candidates as cand
from shine_train import eth_ucy, problems


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 10
    batch_size: int = 32
    learning_rate: float = 1e-3
    lr_decay: float = 0.9999  #: multiplied into the learning rate every step
    weight_decay: float = 1e-5
    clip_value: float = 0.909
    history_noise: float = 0.57  #: m, Gaussian noise on past positions (not the current one)
    label_kind: str = "sqrt_l1"  #: regression target; "mse" is the paper's label
    candidate_sets: int | None = 3  #: None: regenerate every epoch
    max_problems: int | None = None  #: cap on training problems (quick runs)
    max_val_problems: int | None = 2000
    candidate_chunk: int = 256  #: problems per jitted guidance call
    #: neighbour-slot capacities of candidate generation (one compilation each)
    candidate_buckets: tuple[int, ...] = cand.BUCKETS
    seed: int = 0

    def __post_init__(self):
        if self.label_kind not in ("mse", "sqrt_l1"):
            raise ValueError(f"unknown label_kind {self.label_kind!r}; expected one of "
                             "('mse', 'sqrt_l1')")
        for name in ("epochs", "batch_size", "candidate_chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")


def load_problems(ranges, data_dir=None, max_problems: int | None = None, seed: int = 0
                  ) -> problems.Problems:
    """Problems of (file, first frame, stop frame) ranges, optionally a random subset.

    With max_problems, only the picked problems are built (the same pick as building all of them
    and taking a sorted random subset).
    """
    recs = [(eth_ucy.load_recording(name, data_dir), name, (lo, hi)) for name, lo, hi in ranges]
    counts = [problems.count_problems(rec, frames) for rec, _, frames in recs]
    total = sum(counts)
    pick = None
    if max_problems is not None and total > max_problems:
        pick = np.sort(np.random.default_rng(seed).choice(total, max_problems, replace=False))
    parts, offset = [], 0
    for (rec, name, frames), n in zip(recs, counts, strict=True):
        select = None if pick is None else pick[(pick >= offset) & (pick < offset + n)] - offset
        offset += n
        parts.append(problems.from_recording(rec, index=eth_ucy.FILES.index(name),
                                             frames=frames, select=select))
    return problems.Problems.concatenate(parts)


def batch_features(p: dict, c: dict, noise_key: jax.Array | None, noise: float):
    """Network features for a batch of problems (dicts of arrays with a leading batch axis)."""
    hist, nhist = p["robot_history"], p["neighbour_history"]
    present = jnp.ones(hist.shape[:2], bool)
    if noise_key is not None and noise > 0:
        k1, k2 = jax.random.split(noise_key)
        past = (jnp.arange(hist.shape[1]) < hist.shape[1] - 1)[:, None]
        hist = hist + noise * past * jax.random.normal(k1, hist.shape)
        nhist = nhist + noise * past * jax.random.normal(k2, nhist.shape)
    return jax.vmap(_featurize, (0, 0, 0, 0, 0, 0, None))(
        hist, present, nhist, p["neighbour_present"], c["h"], c["valid"], 0.4)


def _featurize(robot, robot_present, neighbours, neighbour_present, h, candidate_mask, dt):
    """network.featurize with positional arguments, for vmap's in_axes."""
    return network.featurize(robot, robot_present, neighbour_positions=neighbours,
                             neighbour_present=neighbour_present, h=h,
                             candidate_mask=candidate_mask, dt=dt)


def regression_loss(params, feats, labels, valid, dropout_key, net_config):
    """The imitation loss: squared error of the costs against the labels over valid
    candidates (dropout on with dropout_key)."""
    keys = jax.random.split(dropout_key, labels.shape[0])
    costs = jax.vmap(lambda f, k: network.cost(params, f, net_config, dropout_key=k))(feats, keys)
    err = jnp.where(valid, costs - labels, 0.0)
    n = jnp.maximum(jnp.sum(valid), 1)
    return jnp.sum(err**2) / n


def accuracy(costs, labels, valid) -> tuple[np.ndarray, np.ndarray]:
    """Per problem: (correct, counted). Counted: more than one valid class. Correct: the lowest
    cost candidate has the lowest label (the human's class, or the closest one to it)."""
    costs = np.where(valid, costs, np.inf)
    chosen = np.argmin(costs, -1)
    best = np.min(np.where(valid, labels, np.inf), -1)
    correct = np.take_along_axis(labels, chosen[:, None], -1)[:, 0] <= best + 1e-6
    return correct, valid.sum(-1) > 1


#: The keys of as_dicts' two batch dicts (problems, candidates).
BATCH_KEYS = (("robot_history", "neighbour_history", "neighbour_present"),
              ("h", "valid", "labels"))


def as_dicts(p: problems.Problems, c: cand.Candidates, index):
    """The batch dicts (problems, candidates) of the problems at index, as jnp arrays."""
    pd = {k: jnp.asarray(getattr(p, k)[index]) for k in BATCH_KEYS[0]}
    cd = {k: jnp.asarray(getattr(c, k)[index]) for k in BATCH_KEYS[1]}
    return pd, cd


@functools.lru_cache(maxsize=8)
def _predictor(net_config: network.NetworkConfig):
    """Jitted batched network costs for one config (cached: compiled once per batch shape)."""
    return jax.jit(lambda prm, pd, cd: jax.vmap(lambda f: network.cost(prm, f, net_config))(
        batch_features(pd, cd, None, 0.0)))


def predict(params, p: problems.Problems, c: cand.Candidates,
            net_config: network.NetworkConfig, batch: int = 512) -> np.ndarray:
    """Network costs (B, K) for problems and their candidates (deterministic)."""
    fn = _predictor(net_config)
    out = []
    for lo in range(0, len(p), batch):
        idx = np.arange(lo, min(lo + batch, len(p)))
        pad = np.resize(idx, batch)
        pd, cd = as_dicts(p, c, pad)
        out.append(np.asarray(fn(params, pd, cd))[:len(idx)])
    return np.concatenate(out) if out else np.zeros((0, c.valid.shape[1]), np.float32)


def make_optimiser(config: TrainConfig) -> optax.GradientTransformation:
    schedule = optax.exponential_decay(config.learning_rate, 1, config.lr_decay)
    return optax.chain(optax.clip(config.clip_value),
                       optax.add_decayed_weights(config.weight_decay), optax.adam(schedule))


def make_step(optimiser, config: TrainConfig, net_config: network.NetworkConfig):
    """Jitted (params, opt_state, problems dict, candidates dict, key) -> (params, state, loss)."""

    @jax.jit
    def step(params, opt_state, pd, cd, k):
        k_noise, k_drop = jax.random.split(k)
        feats = batch_features(pd, cd, k_noise, config.history_noise)
        loss, grads = jax.value_and_grad(regression_loss)(params, feats, cd["labels"],
                                                          cd["valid"], k_drop, net_config)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return step


def mean_loss(params, p: problems.Problems, c: cand.Candidates,
              net_config: network.NetworkConfig) -> float:
    """Deterministic training loss (no noise, no dropout) over valid candidates."""
    costs = predict(params, p, c, net_config)
    err = np.where(c.valid, costs - c.labels, 0.0)
    return float(np.sum(err**2) / max(1, c.valid.sum()))


def train(test_scene: str | None, config: TrainConfig = TrainConfig(), data_dir=None, *,
          net_config: network.NetworkConfig = network.NetworkConfig(),
          guidance_config=None, candidates: cand.CandidateConfig | None = None,
          progress: bool = True, log=print, device_list=None):
    """Train on every file outside test_scene (None: all scenes). Returns (params, meta).

    candidates: the candidate generator (default ours); guidance_config: its guidance config
    (default candidates.guidance()). device_list: split candidate generation over these devices
    (shine_jax.sharding).
    """
    candidates = candidates or cand.CandidateConfig.ours()
    split = eth_ucy.leave_one_out(test_scene)
    t0 = time.time()
    train_p = load_problems(split.train, data_dir, config.max_problems, config.seed)
    val_p = load_problems(split.val, data_dir, config.max_val_problems, config.seed + 1)
    log(f"problems: {len(train_p)} train, {len(val_p)} val (test scene {test_scene or 'none'})")
    key = jax.random.PRNGKey(config.seed)
    key, k_init, k_val = jax.random.split(key, 3)
    gcfg = guidance_config or candidates.guidance()
    generate = lambda k, p: cand.generate(  # noqa: E731
        k, p, gcfg, candidates=candidates, chunk=config.candidate_chunk,
        label_kind=config.label_kind,
        progress=progress, buckets=config.candidate_buckets, device_list=device_list)
    val_c = generate(k_val, val_p)
    pool = [generate(jax.random.fold_in(key, 10_000 + i), train_p)
            for i in range(config.candidate_sets or 0)]

    params = network.init_params(k_init, net_config)
    optimiser = make_optimiser(config)
    opt_state = optimiser.init(params)
    step = make_step(optimiser, config, net_config)

    best = (-1.0, params, 0)
    history = []
    n_batches = len(train_p) // config.batch_size
    if n_batches == 0:
        raise ValueError(f"only {len(train_p)} training problems: fewer than one batch")
    for epoch in range(config.epochs):
        key, k_epoch, k_cand = jax.random.split(key, 3)
        c = pool[epoch % len(pool)] if pool else generate(k_cand, train_p)
        usable = np.flatnonzero(c.valid.any(-1))
        order = np.random.default_rng(config.seed + epoch).permutation(usable)
        n_batches = max(1, len(order) // config.batch_size)
        losses = []
        batches = range(n_batches)
        if progress:
            from tqdm import tqdm
            batches = tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch",
                           leave=False)
        for b in batches:
            idx = np.resize(order[b * config.batch_size:(b + 1) * config.batch_size],
                            config.batch_size)
            pd, cd = as_dicts(train_p, c, idx)
            params, opt_state, loss = step(params, opt_state, pd, cd,
                                           jax.random.fold_in(k_epoch, b))
            losses.append(float(loss))
            if progress and b % 20 == 0:
                batches.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        val_costs = predict(params, val_p, val_c, net_config)
        correct, counted = accuracy(val_costs, val_c.labels, val_c.valid)
        val_acc = float(correct[counted].mean()) if counted.any() else float("nan")
        history.append({"epoch": epoch + 1, "loss": float(np.mean(losses)),
                        "val_accuracy": val_acc})
        log(f"epoch {epoch + 1}/{config.epochs}: loss {np.mean(losses):.4f}, "
            f"val accuracy {val_acc:.3f} ({int(counted.sum())} problems)")
        if not np.isnan(val_acc) and val_acc > best[0]:
            best = (val_acc, params, epoch + 1)
    meta = {
        "test_scene": test_scene, "train_files": sorted({n for n, _, _ in split.train}),
        "n_train": len(train_p), "n_val": len(val_p), "best_epoch": best[2],
        "val_accuracy": best[0], "history": history, "seconds": round(time.time() - t0, 1),
        "device": jax.devices()[0].device_kind, "config": dataclasses.asdict(config),
        "guidance": dataclasses.asdict(gcfg), "candidates": candidates.name,
        "candidate_config": dataclasses.asdict(candidates),
    }
    return (best[1] if best[0] >= 0 else params), meta
