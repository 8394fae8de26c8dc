"""The two stage recursions (mpc.riccati) as one GPU kernel each, the batch across threads.

``MPCConfig.stage_algebra = "kernel"``: the scalar algebra's stages (``riccati.riccati_stage``,
``riccati.forward_stage``: the same arithmetic, written once) run inside one Pallas kernel per
recursion, each thread one problem and the N stages a loop inside it, instead of one XLA loop
trip (a few kernels) per stage: on a GPU the recursion's depth was about 64 launches of ~4 us
each (docs/performance.md, "Change 3"). Around a kernel the batch is laid out last (one XLA
transpose in, one out), so that a warp's 32 loads of one entry are one contiguous read, and the
next stage's entries are loaded before this stage's arithmetic (PREFETCH). Off a GPU the kernels
run in Pallas's interpreter (for tests).

The functions here take one problem's arrays, like mpc.riccati's, and are batched by
``jax.custom_batching.custom_vmap``: however many vmaps wrap a call (problems, line-search step
sizes), it lands in one kernel launch over the flattened batch, padded to a multiple of LANES.
They have no derivative rule: the solver's implicit derivative never differentiates through
them; ``MPCConfig`` refuses "kernel" with ``derivative="unrolled"``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

from shine_jax.mpc import riccati

LANES = 128  # problems per kernel program (one per thread; LANES // 32 warps)
#: Load a stage's inputs one stage ahead (carried through the stage loop), so that their
#: memory latency overlaps the current stage's arithmetic instead of adding to it.
PREFETCH = True


def _batched_rule(batched_fn):
    """A function of one problem's arrays whose every vmap (nested or not) calls batched_fn
    (all arguments with one leading batch axis B, outputs too) once on the flattened batch."""

    def broadcast(axis_size, in_batched, args):
        return [x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))
                for x, b in zip(args, in_batched, strict=True)]

    @custom_vmap
    def many(*args):
        return batched_fn(*args)

    @many.def_vmap
    def _many_rule(axis_size, in_batched, *args):
        args = broadcast(axis_size, in_batched, args)
        flat = [x.reshape(axis_size * x.shape[1], *x.shape[2:]) for x in args]
        out = many(*flat)
        out = jax.tree.map(lambda o: o.reshape(axis_size, -1, *o.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    @custom_vmap
    def one(*args):
        out = many(*[jnp.asarray(x)[None] for x in args])
        return jax.tree.map(lambda o: o[0], out)

    @one.def_vmap
    def _one_rule(axis_size, in_batched, *args):
        out = many(*broadcast(axis_size, in_batched, args))
        return out, jax.tree.map(lambda _: True, out)

    return one


def _lanes_last(x, b_pad):
    """(B, ...) -> (..., B_pad): the batch on the last axis, padded by repeating the last
    problem (so padded lanes compute finite numbers that are thrown away)."""
    x = jnp.moveaxis(x, 0, -1)
    pad = b_pad - x.shape[-1]
    return jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, pad)], mode="edge") if pad else x


def _lanes_first(out, n_batch):
    """A kernel's (..., B_pad) output -> (B, ...) without the padded lanes."""
    return jnp.moveaxis(out[..., :n_batch], -1, 0)


def _padded(b: int) -> int:
    return -(-b // LANES) * LANES


def _call(kernel, ins, out_shapes, b_pad):
    """pallas_call over b_pad // LANES programs; ins and outs are (..., b_pad) arrays whose
    program block is every leading entry x LANES lanes. Triton where the call is lowered for a
    GPU, Pallas's interpreter elsewhere (the platform is the lowering's, not the default
    backend's: a program placed on the CPU of a GPU machine interprets)."""

    def spec(shape):
        lead = shape[:-1]
        return pl.BlockSpec((*lead, LANES), lambda i, n=len(lead): (*([0] * n), i))

    def call(interpret):
        return pl.pallas_call(
            kernel, grid=(b_pad // LANES,), in_specs=[spec(x.shape) for x in ins],
            out_specs=[spec(s.shape) for s in out_shapes], out_shape=out_shapes,
            interpret=interpret, name=kernel.__name__,
            # Triton (not Mosaic GPU, which stages whole blocks through shared memory): one
            # warp per 32 lanes, loads straight from global memory
            compiler_params=pl_triton.CompilerParams(num_warps=max(1, LANES // 32),
                                                     num_stages=1))

    return jax.lax.platform_dependent(*ins, cuda=lambda *x: call(False)(*x),
                                      default=lambda *x: call(True)(*x))


def _stage_loop(n, reverse, load, body, carry):
    """fori_loop over the n stages (reverse: n-1 down to 0); body(t, carry, entries) -> carry,
    entries = load(t). With PREFETCH the next stage's entries are loaded before this stage's
    arithmetic and carried."""
    order = (lambda i: n - 1 - i) if reverse else (lambda i: i)
    if not PREFETCH:
        return jax.lax.fori_loop(0, n, lambda i, c: body(order(i), c, load(order(i))), carry)

    def step(i, c):
        c, entries = c
        following = load(order(jnp.minimum(i + 1, n - 1)))
        return body(order(i), c, entries), following

    return jax.lax.fori_loop(0, n, step, (carry, load(order(0))))[0]


def riccati_layout(a, b, u, q, hq, lm, r_diag, hi):
    """The Riccati kernel's inputs from a batch of riccati's arguments (every one with a
    leading axis B): the stages (48, N, B_pad), the initial carry (24, B_pad) and the
    parameters (4, B_pad) [regularised control Hessian diagonal, bounds]."""
    z, r, add_q, add_h, init, r_lm = jax.vmap(riccati.stage_inputs)(a, b, u, q, hq, lm, r_diag)
    n_batch, n = u.shape[:2]
    b_pad = _padded(n_batch)
    # per stage 48 entries: [A B] row-major (24), u (2), r (2), own gradient (4), Hessian (16)
    stages = jnp.concatenate([z.reshape(n_batch, n, 24), u, r, add_q,
                              add_h.reshape(n_batch, n, 16)], -1)
    stages = _lanes_last(jnp.moveaxis(stages, 2, 1), b_pad)  # (48, N, B_pad)
    params = _lanes_last(jnp.concatenate([r_lm, hi], -1), b_pad)  # (4, B_pad)
    return stages, _lanes_last(init, b_pad), params  # init: (24, B_pad)


def _riccati_many(a, b, u, q, hq, lm, r_diag, hi):
    """riccati.riccati on a batch (every argument with a leading axis B)."""
    stages, init, params = riccati_layout(a, b, u, q, hq, lm, r_diag, hi)
    n_batch, n = u.shape[:2]
    out = riccati_call(stages, init, params)
    out = _lanes_first(out, n_batch)  # (B, 10, N)
    return jnp.swapaxes(out[:, :2], 1, 2), jnp.moveaxis(out[:, 2:], 1, -1).reshape(
        n_batch, n, 2, 4)


def riccati_call(stages, init, params):
    """The Riccati kernel on riccati_layout's arrays: (10, N, B_pad) [k (2), gain (8)]."""
    n, b_pad = stages.shape[1:]

    def riccati_kernel(s_ref, init_ref, p_ref, o_ref):
        r_lm_e, hi_e = [p_ref[0], p_ref[1]], [p_ref[2], p_ref[3]]

        def stage(t, carry, e):
            zk = [list(e[6 * r_: 6 * r_ + 6]) for r_ in range(4)]
            ah = [list(e[32 + 4 * r_: 32 + 4 * r_ + 4]) for r_ in range(4)]
            (v, vv, p), (k, gain) = riccati.riccati_stage(
                riccati.carry_lists(carry), zk, list(e[24:26]), list(e[26:28]), list(e[28:32]),
                ah, r_lm_e, hi_e)
            for j, x in enumerate([*k, *gain[0], *gain[1]]):
                o_ref[j, t] = x
            return tuple([*v, *(x for row in vv for x in row), *p])

        _stage_loop(n, True, lambda t: tuple(s_ref[f, t] for f in range(48)), stage,
                    tuple(init_ref[f] for f in range(24)))

    (out,) = _call(riccati_kernel, [stages, init, params],
                   [jax.ShapeDtypeStruct((10, n, b_pad), stages.dtype)], b_pad)
    return out


def _forward_many(alpha, states, u, k, gain, hi, dt):
    """riccati.forward on a batch (every array argument with a leading axis B; dt static)."""
    n_batch, n = u.shape[:2]
    b_pad = _padded(n_batch)
    dtype = u.dtype
    # per stage 16 entries: the old state (4), control (2), feedforward (2), gain row-major (8)
    stages = jnp.concatenate([states[:, :-1], u, k, gain.reshape(n_batch, n, 8)], -1)
    stages = _lanes_last(jnp.moveaxis(stages, 2, 1), b_pad)  # (16, N, B_pad)
    params = _lanes_last(jnp.concatenate([alpha[:, None], hi, states[:, 0]], -1), b_pad)

    def forward_kernel(s_ref, p_ref, o_ref):
        alpha_e, hi_e = p_ref[0], [p_ref[1], p_ref[2]]

        def stage(t, x, e):
            xn, un = riccati.forward_stage(list(x), list(e[0:4]), list(e[4:6]), list(e[6:8]),
                                           [list(e[8:12]), list(e[12:16])], alpha_e, hi_e, dt)
            for j, y in enumerate([*xn, *un]):
                o_ref[j, t] = y
            return tuple(xn)

        _stage_loop(n, False, lambda t: tuple(s_ref[f, t] for f in range(16)), stage,
                    tuple(p_ref[3 + i] for i in range(4)))

    (out,) = _call(forward_kernel, [stages, params],
                   [jax.ShapeDtypeStruct((6, n, b_pad), dtype)], b_pad)
    out = _lanes_first(out, n_batch)  # (B, 6, N)
    xs = jnp.concatenate([states[:, :1], jnp.swapaxes(out[:, :4], 1, 2)], 1)
    return xs, jnp.swapaxes(out[:, 4:], 1, 2)


_riccati_one = _batched_rule(_riccati_many)


@functools.cache
def _forward_one(dt: float):
    return _batched_rule(lambda *args: _forward_many(*args, dt))


def riccati_kernel(a, b, u, q, hq, lm, r_diag, hi):
    """riccati.riccati (algebra "scalar") as one kernel; the same arguments and results."""
    return _riccati_one(a, b, u, q, hq, jnp.asarray(lm, u.dtype), r_diag, hi)


def forward_kernel(alpha, states, u, k, gain, hi, dt):
    """riccati.forward (algebra "scalar") as one kernel; the same arguments and results."""
    return _forward_one(float(dt))(jnp.asarray(alpha, u.dtype), states, u, k, gain, hi)
