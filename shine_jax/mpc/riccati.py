"""The Gauss-Newton step's two stage recursions: the backward Riccati recursion (feedforward and
feedback gains) and the forward rollout under them, each in two algebras of the same arithmetic
(``MPCConfig.stage_algebra``).

"matrix": a stage's small matrices as arrays ((4, 6), (6, 6), ...) and their products as
broadcast-multiply-and-sum reductions. "scalar": every entry of every small matrix is its own
array, so a stage is written in elementwise operations only (no reductions; its carry and its
outputs are stacked into one array each); under vmap a stage is one elementwise program over
the batch, which a GPU compiler can fuse into a few kernels (docs/performance.md, "Change 2").
The two differ only in the order of floating-point sums (the scalar one sums in index order).

"kernel" (mpc.stage_kernels, chosen in mpc.recursions): the scalar algebra's stages
(riccati_stage, forward_stage) inside one kernel per recursion.

Shapes: N stages, state x = [px, py, psi, v] (4), control u = [a, omega] (2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import dynamics

_BOUND_TOL = 1e-6  # a control within this of its bound counts as at the bound


def _mv(m, v):
    return jnp.sum(m * v[..., None, :], -1)


def _mm(a, b):
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], -2)


def _inv2(m):
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return jnp.stack([jnp.stack([m[1, 1], -m[0, 1]]), jnp.stack([-m[1, 0], m[0, 0]])]) / det


def _frozen(uk, grad_u, hi):
    """Controls at a bound whose gradient points outward (projected Newton: held there)."""
    return ((uk <= -hi + _BOUND_TOL) & (grad_u > 0)) | ((uk >= hi - _BOUND_TOL) & (grad_u < 0))


def _stage_inputs(a, b, u, q, hq, r_diag):
    dtype = u.dtype
    z = jnp.concatenate([a, b], -1)  # (N, 4, 6): [A B]
    r = r_diag * u
    add_q = jnp.concatenate([jnp.zeros((1, 4), dtype), q[:-1]], 0)  # stage k's own terms
    add_h = jnp.concatenate([jnp.zeros((1, 4, 4), dtype), hq[:-1]], 0)
    return z, r, add_q, add_h


def _riccati_matrix(a, b, u, q, hq, lm, r_diag, hi, unroll):
    dtype = u.dtype
    z, r, add_q, add_h = _stage_inputs(a, b, u, q, hq, r_diag)
    zt = jnp.swapaxes(z, -1, -2)
    reg = jnp.diag(r_diag) + lm * jnp.eye(2, dtype=dtype)

    def body(carry, inp):
        v, vv, p = carry  # value gradient and Hessian, cost adjoint, at x_{k+1}
        zk, ztk, uk, rk, aq, ah = inp
        m = _mm(ztk, _mm(vv, zk))  # (6, 6): [[A'VA, A'VB], [B'VA, B'VB]]
        g = _mm(ztk, jnp.stack([v, p], -1))  # (6, 2): Z'v, Z'p
        qu, grad_u = rk + g[4:, 0], rk + g[4:, 1]  # grad_u: exact gradient w.r.t. u_k
        qux = m[4:, :4]
        free = 1.0 - _frozen(uk, grad_u, hi).astype(dtype)
        inv = _inv2((m[4:, 4:] + reg) * (free[:, None] * free[None, :]) + jnp.diag(1.0 - free))
        inv = inv * (free[:, None] * free[None, :])
        k = -_mv(inv, qu)
        gain = -_mm(inv, qux)
        v_new = g[:4, 0] + _mv(qux.T, k) + aq
        vv_new = m[:4, :4] + _mm(qux.T, gain) + ah
        return (v_new, 0.5 * (vv_new + vv_new.T), g[:4, 1] + aq), (k, gain)

    init = (q[-1], hq[-1], q[-1])
    _, (k, gain) = jax.lax.scan(body, init, (z, zt, u, r, add_q, add_h), reverse=True,
                                unroll=unroll)
    return k, gain


def _entries(x, shape):
    """A small array's entries as nested Python lists of arrays (static slices)."""
    if len(shape) == 1:
        return [x[..., i] for i in range(shape[0])]
    return [[x[..., i, j] for j in range(shape[1])] for i in range(shape[0])]


def _dot(xs, ys):
    total = xs[0] * ys[0]
    for x, y in zip(xs[1:], ys[1:], strict=True):
        total = total + x * y
    return total


def riccati_stage(carry, zk, uk, rk, aq, ah, r_lm, hi):
    """One backward stage of the scalar algebra, every entry its own array (any shape).

    carry: (v [4], V [4][4], p [4]) at x_{k+1}; zk [4][6]: [A B]; uk, rk [2]: the controls and
    the control cost's gradient; aq [4], ah [4][4]: the stage's own terms; r_lm [2]: the
    regularised control Hessian's diagonal; hi [2]: the bounds. Returns the carry at x_k and
    (k [2], gain [2][4]). Shared by the scan below and the kernel (mpc.stage_kernels)."""
    v, vv, p = carry
    one = jnp.ones_like(uk[0])
    col = [[zk[i][j] for i in range(4)] for j in range(6)]  # columns of Z
    w = [[_dot(vv[i], col[j]) for j in range(6)] for i in range(4)]  # V Z (4, 6)
    wcol = [[w[i][j] for i in range(4)] for j in range(6)]
    m = [[_dot(col[i], wcol[j]) for j in range(6)] for i in range(6)]  # Z' V Z
    g0 = [_dot(col[j], v) for j in range(6)]  # Z' v
    g1 = [_dot(col[j], p) for j in range(6)]  # Z' p
    u0, u1 = uk
    qu0, qu1 = rk[0] + g0[4], rk[1] + g0[5]
    gu0, gu1 = rk[0] + g1[4], rk[1] + g1[5]
    f0 = one - _frozen(u0, gu0, hi[0]).astype(one.dtype)
    f1 = one - _frozen(u1, gu1, hi[1]).astype(one.dtype)
    h00 = (m[4][4] + r_lm[0]) * (f0 * f0) + (one - f0)
    h01 = m[4][5] * (f0 * f1)
    h10 = m[5][4] * (f1 * f0)
    h11 = (m[5][5] + r_lm[1]) * (f1 * f1) + (one - f1)
    det = h00 * h11 - h01 * h10
    i00, i01 = h11 / det * (f0 * f0), -h01 / det * (f0 * f1)
    i10, i11 = -h10 / det * (f1 * f0), h00 / det * (f1 * f1)
    qux = [m[4][:4], m[5][:4]]  # (2, 4)
    k0 = -(i00 * qu0 + i01 * qu1)
    k1 = -(i10 * qu0 + i11 * qu1)
    gain = [[-(i00 * qux[0][j] + i01 * qux[1][j]) for j in range(4)],
            [-(i10 * qux[0][j] + i11 * qux[1][j]) for j in range(4)]]
    v_new = [g0[i] + (qux[0][i] * k0 + qux[1][i] * k1) + aq[i] for i in range(4)]
    x = [[m[i][j] + (qux[0][i] * gain[0][j] + qux[1][i] * gain[1][j]) + ah[i][j]
          for j in range(4)] for i in range(4)]
    vv_new = [[0.5 * (x[i][j] + x[j][i]) for j in range(4)] for i in range(4)]
    p_new = [g1[i] + aq[i] for i in range(4)]
    return (v_new, vv_new, p_new), ([k0, k1], gain)


def stage_inputs(a, b, u, q, hq, lm, r_diag):
    """What the backward stages read, from riccati's arguments: [A B] (N, 4, 6), the control
    cost's gradient (N, 2), stage k's own gradient (N, 4) and Hessian (N, 4, 4) (zero at
    stage 0), the initial carry (24,) [v, V row-major, p] at x_N and the regularised control
    Hessian's diagonal (2,)."""
    z, r, add_q, add_h = _stage_inputs(a, b, u, q, hq, r_diag)
    init = jnp.concatenate([q[-1], hq[-1].reshape(16), q[-1]], -1)
    return z, r, add_q, add_h, init, r_diag + lm


def carry_lists(flat):
    """The 24 carry entries [v, V row-major, p] (a sequence) as riccati_stage's lists."""
    return (list(flat[0:4]), [list(flat[4 + 4 * i: 8 + 4 * i]) for i in range(4)],
            list(flat[20:24]))


def carry_entries(c):
    """The (..., 24) carry array as riccati_stage's lists."""
    return carry_lists([c[..., i] for i in range(24)])


def _riccati_scalar(a, b, u, q, hq, lm, r_diag, hi, unroll):
    z, r, add_q, add_h, init, r_lm = stage_inputs(a, b, u, q, hq, lm, r_diag)
    r_lm, hi = _entries(r_lm, (2,)), _entries(hi, (2,))

    def body(carry, inp):
        # carry (24,): one array, so that a stage reads and writes one buffer
        zk, uk, rk, aq, ah = inp
        (v, vv, p), (k, gain) = riccati_stage(
            carry_entries(carry), _entries(zk, (4, 6)), _entries(uk, (2,)),
            _entries(rk, (2,)), _entries(aq, (4,)), _entries(ah, (4, 4)), r_lm, hi)
        flat = [*v, *(x for row in vv for x in row), *p]
        return jnp.stack(flat, -1), jnp.stack([*k, *gain[0], *gain[1]], -1)  # (10,)

    _, out = jax.lax.scan(body, init, (z, u, r, add_q, add_h), reverse=True, unroll=unroll)
    return out[:, :2], out[:, 2:].reshape(-1, 2, 4)


def riccati(a, b, u, q, hq, lm, r_diag, hi, *, algebra: str = "matrix", unroll: int = 1):
    """Backward Riccati recursion of the Gauss-Newton (Levenberg-Marquardt) model.

    a (N, 4, 4), b (N, 4, 2): dynamics Jacobians; u (N, 2) controls; q (N, 4), hq (N, 4, 4):
    gradient / Hessian of the stage terms at states 1..N; lm: damping added to the control
    Hessian; r_diag (2,): the control cost's Hessian diagonal; hi (2,): the input bounds.
    Controls at a bound whose gradient points outward are frozen (projected Newton): their
    feedforward and feedback are zero. Returns feedforward (N, 2) and gains (N, 2, 4).
    """
    if algebra == "scalar":
        return _riccati_scalar(a, b, u, q, hq, lm, r_diag, hi, unroll)
    return _riccati_matrix(a, b, u, q, hq, lm, r_diag, hi, unroll)


def forward_stage(x, xb, ub, kk, gk, alpha, hi, dt):
    """One stage of the rollout in the scalar algebra (lists of arrays of any shape): the
    control clip(ub + alpha kk + gk (x - xb), -hi, hi) [2] and the next state [4] from x [4]."""
    dx = [x[i] - xb[i] for i in range(4)]
    un = [jnp.clip(ub[j] + alpha * kk[j] + _dot(gk[j], dx), -hi[j], hi[j]) for j in range(2)]
    return dynamics.rk4_step_entries(x, un, dt), un


def forward(alpha, states, u, k, gain, hi, dt, *, algebra: str = "matrix", unroll: int = 1):
    """The rollout of the step alpha (): controls clip(u + alpha k + K (x - x_old), -hi, hi)
    from states[0]; states (N+1, 4) and u (N, 2) the current iterate, k (N, 2), gain (N, 2, 4).
    Returns the new states (N+1, 4) and controls (N, 2)."""
    if algebra == "scalar":
        hi_e = _entries(hi, (2,))

        def body(x, inp):
            xb, ub, kk, gk = inp
            xn, un = forward_stage(x, _entries(xb, (4,)), _entries(ub, (2,)), _entries(kk, (2,)),
                                   _entries(gk, (2, 4)), alpha, hi_e, dt)
            return xn, (xn, un)

        _, (xs, us) = jax.lax.scan(body, _entries(states[0], (4,)),
                                   (states[:-1], u, k, gain), unroll=unroll)
        xs, us = jnp.stack(xs, -1), jnp.stack(us, -1)
    else:
        def body(x, inp):
            xb, ub, kk, gk = inp
            un = jnp.clip(ub + alpha * kk + _mv(gk, x - xb), -hi, hi)
            xn = dynamics.rk4_step(x, un, dt)
            return xn, (xn, un)

        _, (xs, us) = jax.lax.scan(body, states[0], (states[:-1], u, k, gain), unroll=unroll)
    return jnp.concatenate([states[:1], xs], 0), us
