import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax.dynamics import rk4_step, rollout

DT, N = 0.2, 30


def closed_form(state, control, t):
    """Exact unicycle state at times t under a constant control, float64 numpy."""
    x0, y0, psi0, v0 = np.asarray(state, np.float64)
    a, w = np.asarray(control, np.float64)
    t = np.asarray(t, np.float64)
    psi, v = psi0 + w * t, v0 + a * t
    if abs(w) < 1e-6:  # straight line (series error O(w t^3) below 1e-9 here)
        dx = (v0 * t + 0.5 * a * t**2) * np.cos(psi0)
        dy = (v0 * t + 0.5 * a * t**2) * np.sin(psi0)
    else:  # antiderivatives of (v0 + a s)(cos, sin)(psi0 + w s)
        dx = (v * np.sin(psi) - v0 * np.sin(psi0)) / w + a * (np.cos(psi) - np.cos(psi0)) / w**2
        dy = (v0 * np.cos(psi0) - v * np.cos(psi)) / w + a * (np.sin(psi) - np.sin(psi0)) / w**2
    return np.stack([x0 + dx, y0 + dy, psi, v], axis=-1)


rollout_jit = jax.jit(rollout, static_argnames="dt")


@pytest.mark.parametrize("control", [(0.0, 0.0), (0.5, 0.0), (-0.3, 0.8), (1.0, -1.1), (0.2, 1e-3)])
def test_rk4_matches_closed_form_for_constant_inputs(control):
    state = jnp.array([0.3, -1.2, 0.7, 0.9])
    states = rollout_jit(state, jnp.tile(jnp.array(control), (N, 1)), DT)
    assert states.shape == (N + 1, 4)
    exact = closed_form(state, control, DT * np.arange(N + 1))
    np.testing.assert_allclose(np.asarray(states, np.float64), exact, atol=1e-5, rtol=0)


def test_rk4_step_batches():
    states = jnp.zeros((5, 4)).at[:, 3].set(1.0)
    controls = jnp.ones((5, 2))
    out = rk4_step(states, controls, DT)
    assert out.shape == (5, 4)
    np.testing.assert_allclose(out, jax.vmap(rk4_step, (0, 0, None))(states, controls, DT),
                               atol=1e-6)
