"""The Gauss-Newton step's two stage recursions in the algebra ``MPCConfig.stage_algebra`` names:
"matrix" and "scalar" (mpc.riccati), "kernel" (mpc.stage_kernels). Same arguments and results
as mpc.riccati's functions."""

from __future__ import annotations

from shine_jax.mpc import riccati as _riccati
from shine_jax.mpc import stage_kernels


def riccati(a, b, u, q, hq, lm, r_diag, hi, *, algebra: str = "matrix", unroll: int = 1):
    """mpc.riccati.riccati in the named algebra (unroll: the scans' only)."""
    if algebra == "kernel":
        return stage_kernels.riccati_kernel(a, b, u, q, hq, lm, r_diag, hi)
    return _riccati.riccati(a, b, u, q, hq, lm, r_diag, hi, algebra=algebra, unroll=unroll)


def forward(alpha, states, u, k, gain, hi, dt, *, algebra: str = "matrix", unroll: int = 1):
    """mpc.riccati.forward in the named algebra (unroll: the scans' only)."""
    if algebra == "kernel":
        return stage_kernels.forward_kernel(alpha, states, u, k, gain, hi, dt)
    return _riccati.forward(alpha, states, u, k, gain, hi, dt, algebra=algebra, unroll=unroll)
