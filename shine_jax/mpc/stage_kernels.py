"""The two stage recursions (mpc.riccati) as one GPU kernel each, the batch across threads.

``MPCConfig.stage_algebra = "kernel"``: the scalar algebra's stages (``riccati.riccati_stage``,
``riccati.forward_stage``: the same arithmetic, written once) run inside one Pallas kernel per
recursion, each thread one problem and the N stages a loop inside it, instead of one XLA loop
trip (a few kernels) per stage: on a GPU the recursion's depth was about 64 launches of ~4 us
each (docs/performance.md, "Change 3"). A kernel reads the solver's arrays where they are
(batch first: thread j reads problem j's entries of stage t, which share cache lines) and writes
its results in the same layout, so no transpose runs around it; the next stage's entries are
loaded before this stage's arithmetic (PREFETCH). Off a GPU the kernels run in Pallas's
interpreter (for tests).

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


def _padded(x, b_pad):
    """x (B, ...) padded to b_pad problems by repeating the last one (its lanes compute finite
    numbers that are thrown away); x itself when B is already a multiple of LANES."""
    pad = b_pad - x.shape[0]
    return jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1), mode="edge") if pad else x


def _call(kernel, ins, out_shapes):
    """pallas_call over B_pad // LANES programs on (B_pad, ...) arrays, a program's block LANES
    problems with all their entries: thread j of a program reads problem j's own entries
    (strided across a warp; a stage's entries share cache lines). Triton where the call is
    lowered for a GPU, Pallas's interpreter elsewhere (the platform is the lowering's, not the
    default backend's: a program placed on the CPU of a GPU machine interprets)."""
    b_pad = ins[0].shape[0]

    def spec(shape):
        rest = shape[1:]
        return pl.BlockSpec((LANES, *rest), lambda i, n=len(rest): (i, *([0] * n)))

    def call(interpret):
        return pl.pallas_call(
            kernel, grid=(b_pad // LANES,), in_specs=[spec(x.shape) for x in ins],
            out_specs=[spec(o.shape) for o in out_shapes], out_shape=out_shapes,
            interpret=interpret, name=kernel.__name__,
            # Triton (not Mosaic GPU, which stages whole blocks through shared memory): one
            # warp per 32 problems, loads straight from global memory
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


def _row(ref, t, width):
    """Stage t's first width entries of a (LANES, N, F) block, one (LANES,) vector each."""
    return tuple(ref[:, t, f] for f in range(width))


def _riccati_many(a, b, u, q, hq, lm, r_diag, hi):
    """riccati.riccati on a batch (every argument with a leading axis B)."""
    n_batch, n = u.shape[:2]
    b_pad = -(-n_batch // LANES) * LANES
    params = jnp.concatenate([lm[:, None], r_diag, hi], -1)  # (B, 5)
    ins = [_padded(x, b_pad) for x in (a.reshape(n_batch, n, 16), b.reshape(n_batch, n, 8), u,
                                       q, hq.reshape(n_batch, n, 16), params)]

    def riccati_kernel(a_ref, b_ref, u_ref, q_ref, hq_ref, p_ref, k_ref, g_ref):
        lm_e = p_ref[:, 0]
        r_e = [p_ref[:, 1], p_ref[:, 2]]
        r_lm_e, hi_e = [r_e[0] + lm_e, r_e[1] + lm_e], [p_ref[:, 3], p_ref[:, 4]]

        def load(t):  # stage t's entries: A (16), B (8), u (2), q and hq of stage t - 1 (20)
            own = jnp.maximum(t - 1, 0)
            return (_row(a_ref, t, 16) + _row(b_ref, t, 8) + _row(u_ref, t, 2)
                    + _row(q_ref, own, 4) + _row(hq_ref, own, 16))

        def stage(t, carry, e):
            first = t == 0  # stage 0 has no own terms (riccati.stage_inputs)
            zk = [[*e[4 * r_: 4 * r_ + 4], *e[16 + 2 * r_: 18 + 2 * r_]] for r_ in range(4)]
            uk = list(e[24:26])
            rk = [r_e[0] * uk[0], r_e[1] * uk[1]]
            own = [jnp.where(first, jnp.zeros_like(x), x) for x in e[26:46]]
            ah = [own[4 + 4 * r_: 8 + 4 * r_] for r_ in range(4)]
            (v, vv, p), (k, gain) = riccati.riccati_stage(
                riccati.carry_lists(carry), zk, uk, rk, own[0:4], ah, r_lm_e, hi_e)
            for j in range(2):
                k_ref[:, t, j] = k[j]
            for j, x in enumerate([*gain[0], *gain[1]]):
                g_ref[:, t, j] = x
            return tuple([*v, *(x for row in vv for x in row), *p])

        q_n = _row(q_ref, n - 1, 4)
        init = q_n + _row(hq_ref, n - 1, 16) + q_n  # v, V, p at x_N
        _stage_loop(n, True, load, stage, init)

    dtype = u.dtype
    k, gain = _call(riccati_kernel, ins, [jax.ShapeDtypeStruct((b_pad, n, 2), dtype),
                                          jax.ShapeDtypeStruct((b_pad, n, 8), dtype)])
    return k[:n_batch], gain[:n_batch].reshape(n_batch, n, 2, 4)


def _forward_many(alpha, states, u, k, gain, hi, dt):
    """riccati.forward on a batch (every array argument with a leading axis B; dt static)."""
    n_batch, n = u.shape[:2]
    b_pad = -(-n_batch // LANES) * LANES
    params = jnp.concatenate([alpha[:, None], hi], -1)  # (B, 3)
    ins = [_padded(x, b_pad) for x in (states, u, k, gain.reshape(n_batch, n, 8), params)]

    def forward_kernel(x_ref, u_ref, k_ref, g_ref, p_ref, xo_ref, uo_ref):
        alpha_e, hi_e = p_ref[:, 0], [p_ref[:, 1], p_ref[:, 2]]

        def load(t):  # stage t's old state (4), control (2), feedforward (2), gain (8)
            return (_row(x_ref, t, 4) + _row(u_ref, t, 2) + _row(k_ref, t, 2)
                    + _row(g_ref, t, 8))

        def stage(t, x, e):
            xn, un = riccati.forward_stage(list(x), list(e[0:4]), list(e[4:6]), list(e[6:8]),
                                           [list(e[8:12]), list(e[12:16])], alpha_e, hi_e, dt)
            for j in range(4):
                xo_ref[:, t + 1, j] = xn[j]
            for j in range(2):
                uo_ref[:, t, j] = un[j]
            return tuple(xn)

        x0 = _row(x_ref, 0, 4)
        for j in range(4):
            xo_ref[:, 0, j] = x0[j]
        _stage_loop(n, False, load, stage, x0)

    dtype = u.dtype
    xs, us = _call(forward_kernel, ins, [jax.ShapeDtypeStruct((b_pad, n + 1, 4), dtype),
                                         jax.ShapeDtypeStruct((b_pad, n, 2), dtype)])
    return xs[:n_batch], us[:n_batch]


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
