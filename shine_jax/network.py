"""The SHINE network: a learned cost per homology class (docs/reference.md, 'Learned cost
(SHINE network)').

Inputs are in the robot's own frame at the current step (origin at its position, heading +x):

- robot history (H, 8) and neighbour histories (M, H, 8) of states
  [x, y, vx, vy, ax, ay, sin a, cos a] (m, m/s, m/s^2), oldest first, the last row the current step;
- for each neighbour the number of shared recent steps (both present) and a mask for padding;
- candidates: reference H-signatures h (K, M) of up to K guidance paths, and their mask.

Architecture (about 67 k parameters): an LSTM (8 -> 32) encodes the robot history; an edge LSTM
(16 -> 32) encodes [neighbour state, robot state] over each neighbour's shared recent history,
scaled by 0.25 / 0.5 / 0.75 / 1 for 1 / 2 / 3 / 4+ shared steps. Per candidate, each neighbour's
edge code with its H value goes through Linear(33 -> 32) + ReLU; one-head attention with the history
code as query pools over neighbours (padding masked); [history code, pooled] (64) -> 256 -> 128 -> 1
with ReLU and dropout 0.1; dropout 0.25 on the LSTM and attention outputs. One cost per candidate:
the lowest is the predicted human-like class. Padded candidates get INVALID_COST; padded neighbours
and neighbour order do not change the result.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

STATE_DIM = 8
INVALID_COST = 1e6  #: cost given to padded candidates (finite, never the argmin of valid ones)
_EPS = 1e-9


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Sizes and dropout rates of the SHINE network (reference values)."""

    history_steps: int = 8
    hidden: int = 32
    mlp: tuple[int, ...] = (256, 128)
    dropout_mlp: float = 0.1
    dropout_encoder: float = 0.25
    dt: float = 0.4  #: seconds between history steps (for featurisation)


@struct.dataclass
class Features:
    """Network inputs for one planning problem (add leading batch axes with vmap).

    robot (H, 8); robot_present (H,) bool; neighbours (M, H, 8); shared_steps (M,) int, the
    number of most recent steps both were present; neighbour_mask (M,) bool; h (K, M) H_ref
    values; candidate_mask (K,) bool.
    """

    robot: jax.Array
    robot_present: jax.Array
    neighbours: jax.Array
    shared_steps: jax.Array
    neighbour_mask: jax.Array
    h: jax.Array
    candidate_mask: jax.Array


def _derivative(x: jax.Array, present: jax.Array, dt: float) -> tuple[jax.Array, jax.Array]:
    """Backward difference of x (..., H, 2) over dt where this and the previous step are present.

    Returns (derivative (..., H, 2), present (..., H)): zero where not available.
    """
    prev_ok = jnp.concatenate([jnp.zeros_like(present[..., :1]), present[..., :-1]], -1)
    ok = present & prev_ok
    diff = jnp.concatenate([jnp.zeros_like(x[..., :1, :]), jnp.diff(x, axis=-2)], -2) / dt
    return jnp.where(ok[..., None], diff, 0.0), ok


def state_features(positions: jax.Array, present: jax.Array, dt: float = 0.4) -> jax.Array:
    """States [x, y, vx, vy, ax, ay, sin a, cos a] (..., H, 8) from positions (..., H, 2).

    Velocity and acceleration by backward differences over dt (zero where the previous steps are
    missing); heading a from the velocity (a = 0 where the velocity is zero). Absent steps are 0.
    """
    positions = jnp.where(present[..., None], positions, 0.0)
    vel, vel_ok = _derivative(positions, present, dt)
    acc, _ = _derivative(vel, vel_ok, dt)
    speed = jnp.sqrt(jnp.sum(vel * vel, -1) + _EPS)
    moving = speed > 1e-3
    sin_a = jnp.where(moving, vel[..., 1] / speed, 0.0)
    cos_a = jnp.where(moving, vel[..., 0] / speed, 1.0)
    out = jnp.concatenate([positions, vel, acc, sin_a[..., None], cos_a[..., None]], -1)
    return jnp.where(present[..., None], out, 0.0)


def shared_recent_steps(robot_present: jax.Array, neighbour_present: jax.Array) -> jax.Array:
    """Number of most recent steps (M,) with both robot (H,) and neighbour (M, H) present."""
    both = robot_present[None, :] & neighbour_present
    # Count the trailing run of True values along H.
    run = jnp.cumprod(both[:, ::-1].astype(jnp.int32), axis=-1)
    return jnp.sum(run, axis=-1)


def featurize(robot_positions: jax.Array, robot_present: jax.Array, *,
              neighbour_positions: jax.Array, neighbour_present: jax.Array, h: jax.Array,
              candidate_mask: jax.Array, dt: float = 0.4) -> Features:
    """Features from agent-frame position histories.

    robot_positions (H, 2), robot_present (H,) bool; neighbour_positions (M, H, 2),
    neighbour_present (M, H) bool; h (K, M); candidate_mask (K,) bool. A neighbour counts when it
    is present at the current (last) step together with the robot.
    """
    shared = shared_recent_steps(robot_present, neighbour_present)
    mask = shared > 0
    return Features(
        robot=state_features(robot_positions, robot_present, dt),
        robot_present=robot_present,
        neighbours=state_features(neighbour_positions, neighbour_present, dt),
        shared_steps=shared,
        neighbour_mask=mask,
        h=jnp.where(mask[None, :], h, 0.0),
        candidate_mask=candidate_mask,
    )


class _MaskedLSTM(nn.Module):
    """LSTM over (H, D) inputs; masked steps leave the carry unchanged. Returns the hidden state."""

    hidden: int

    @nn.compact
    def __call__(self, inputs: jax.Array, mask: jax.Array) -> jax.Array:
        cell = nn.OptimizedLSTMCell(self.hidden)
        carry = cell.initialize_carry(jax.random.PRNGKey(0), inputs[..., 0, :].shape)

        def body(cell, carry, xs):
            x, m = xs
            new_carry, _ = cell(carry, x)
            carry = jax.tree.map(lambda n, o: jnp.where(m[..., None], n, o), new_carry, carry)
            return carry, None

        scan = nn.scan(body, variable_broadcast="params", split_rngs={"params": False},
                       in_axes=0, out_axes=0)
        carry, _ = scan(cell, carry, (jnp.moveaxis(inputs, -2, 0), jnp.moveaxis(mask, -1, 0)))
        return carry[1]


class ShineNetwork(nn.Module):
    """One cost per candidate class (K,) from Features (unbatched; vmap for batches)."""

    config: NetworkConfig = NetworkConfig()

    @nn.compact
    def __call__(self, f: Features, deterministic: bool = True) -> jax.Array:
        cfg = self.config
        steps = f.robot.shape[-2]
        drop_enc = nn.Dropout(cfg.dropout_encoder, deterministic=deterministic)

        history = _MaskedLSTM(cfg.hidden, name="history_lstm")(f.robot, f.robot_present)
        history = drop_enc(history)

        # Edge codes: [neighbour, robot] over the shared recent steps only.
        m = f.neighbours.shape[0]
        pair = jnp.concatenate([f.neighbours, jnp.broadcast_to(f.robot, (m, *f.robot.shape))], -1)
        step_mask = jnp.arange(steps)[None, :] >= steps - f.shared_steps[:, None]
        edge = nn.vmap(_MaskedLSTM, variable_axes={"params": None},
                       split_rngs={"params": False})(cfg.hidden, name="edge_lstm")(pair, step_mask)
        scale = jnp.clip(f.shared_steps, 0, 4).astype(edge.dtype) / 4.0
        edge = drop_enc(edge * scale[:, None])

        # Per candidate and neighbour: [edge code, H value] -> 32.
        k = f.h.shape[0]
        per = jnp.concatenate([jnp.broadcast_to(edge, (k, m, cfg.hidden)), f.h[..., None]], -1)
        per = nn.relu(nn.Dense(cfg.hidden, name="class_edge")(per))

        query = jnp.broadcast_to(history, (k, 1, cfg.hidden))
        attn_mask = f.neighbour_mask[None, None, None, :]  # (K, heads, q, kv) after broadcast
        pooled = nn.MultiHeadDotProductAttention(
            num_heads=1, qkv_features=cfg.hidden, out_features=cfg.hidden, name="attention")(
            query, per, mask=jnp.broadcast_to(attn_mask, (k, 1, 1, m)), deterministic=True)[:, 0]
        pooled = jnp.where(jnp.any(f.neighbour_mask), pooled, 0.0)  # nobody around: nothing pooled
        pooled = drop_enc(pooled)

        x = jnp.concatenate([jnp.broadcast_to(history, (k, cfg.hidden)), pooled], -1)
        for i, width in enumerate(cfg.mlp):
            x = nn.relu(nn.Dense(width, name=f"mlp_{i}")(x))
            x = nn.Dropout(cfg.dropout_mlp, deterministic=deterministic)(x)
        cost = nn.Dense(1, name="cost")(x)[:, 0]
        return jnp.where(f.candidate_mask, cost, INVALID_COST)


def init_params(key: jax.Array, config: NetworkConfig = NetworkConfig(), *,
                n_neighbours: int = 4, n_candidates: int = 4):
    """Fresh parameters (a pytree) for the given sizes (shapes do not depend on M or K)."""
    h = config.history_steps
    dummy = Features(jnp.zeros((h, STATE_DIM)), jnp.ones((h,), bool),
                     jnp.zeros((n_neighbours, h, STATE_DIM)),
                     jnp.zeros((n_neighbours,), jnp.int32), jnp.zeros((n_neighbours,), bool),
                     jnp.zeros((n_candidates, n_neighbours)), jnp.ones((n_candidates,), bool))
    return jax.jit(ShineNetwork(config).init)(key, dummy)["params"]


def cost(params, features: Features, config: NetworkConfig = NetworkConfig(), *,
         dropout_key: jax.Array | None = None) -> jax.Array:
    """Costs (K,) of the candidates: a pure function the jitted planner step can call.

    With dropout_key the network runs in training mode (dropout on).
    """
    model = ShineNetwork(config)
    if dropout_key is None:
        return model.apply({"params": params}, features, deterministic=True)
    return model.apply({"params": params}, features, deterministic=False,
                       rngs={"dropout": dropout_key})


def count_params(params) -> int:
    return sum(int(x.size) for x in jax.tree.leaves(params))
