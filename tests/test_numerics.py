"""shine_jax.numerics.inverse: equal to LAPACK's inverse, differentiable, batched, and free of
jaxlib 0.10's CPU LAPACK deadlock."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax.numerics import _gauss_jordan_inverse, inverse


def _matrices(n=6, batch=(3,), seed=0):
    a = np.random.default_rng(seed).normal(size=batch + (n, n))
    return jnp.asarray(a + 2.0 * np.eye(n), jnp.float32)


def test_inverse_matches_numpy_batched():
    a = _matrices(batch=(2, 3))
    np.testing.assert_allclose(np.asarray(inverse(a)), np.linalg.inv(np.asarray(a, float)),
                               rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(inverse))(a)),
                               np.asarray(inverse(a)), rtol=1e-6, atol=1e-6)


def test_pivoting_handles_a_zero_leading_entry_and_singular_is_non_finite():
    perm = jnp.array([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [4.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(_gauss_jordan_inverse(perm)),
                               np.linalg.inv(np.asarray(perm)), atol=1e-7)
    singular = jnp.array([[1.0, 2.0], [2.0, 4.0]])
    assert not np.all(np.isfinite(np.asarray(_gauss_jordan_inverse(singular))))


def test_inverse_derivative_is_minus_a_inv_da_a_inv():
    a = _matrices(n=4, batch=())[...]
    da = _matrices(n=4, batch=(), seed=1)
    _, t = jax.jvp(inverse, (a,), (da,))
    ai = np.linalg.inv(np.asarray(a, float))
    np.testing.assert_allclose(np.asarray(t), -ai @ np.asarray(da, float) @ ai, rtol=1e-3,
                               atol=1e-4)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the deadlock is the CPU's")
def test_concurrent_batched_inverses_finish():
    """Three independent batched inverses in one program (XLA runs them at once): with
    jnp.linalg.inv this never returned on a 2-core machine (jaxlib 0.10.2)."""
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp
        from shine_jax.numerics import inverse
        a = jax.random.normal(jax.random.PRNGKey(0), (64, 40, 40)) + 8 * jnp.eye(40)
        f = jax.jit(lambda a, s: (inverse(a * s), inverse(a.mT * s), inverse(a + s)))
        for i in range(20):
            jax.block_until_ready(f(a, 1.0 + 1e-3 * i))
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
