"""Gradient estimators (shine_lab.estimators): on a jump the pathwise gradient is wrong and the
smoothed one right; the mixed one picks the smoothed there and the pathwise one on a smooth
quadratic."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.stats import norm

from shine_lab import estimators

SLOPE, SIGMA = -0.1, 0.3


def jump(theta, key):
    """A gentle downhill slope with a unit step up at 0: f = SLOPE x + 1[x > 0] (its key
    unused). Its pathwise derivative is SLOPE everywhere: it says "increase x" right before a
    jump that makes things worse."""
    del key
    x = theta["x"]
    return SLOPE * x + jnp.where(x > 0.0, 1.0, 0.0)


def jump_smoothed_slope(x):
    """d/dx E f(x + SIGMA w) = SLOPE + phi(x / SIGMA) / SIGMA (the exact smoothed slope)."""
    return SLOPE + norm.pdf(x / SIGMA) / SIGMA


A = jnp.array([[2.0, 0.3, 0.0], [0.3, 1.0, -0.2], [0.0, -0.2, 0.5]])
B = jnp.array([0.5, -1.0, 0.2])


def quadratic(theta, key):
    del key
    return 0.5 * theta @ A @ theta + B @ theta


def test_pathwise_is_wrong_and_smoothed_is_right_on_a_jump():
    theta, key = {"x": jnp.asarray(-0.1)}, jax.random.PRNGKey(3)
    exact = float(jump_smoothed_slope(-0.1))  # about +1.16: the jump ahead matters
    pathwise = float(estimators.pathwise_gradient(jump, theta, key)["x"])
    assert pathwise == pytest.approx(SLOPE)  # wrong sign
    smoothed = jax.jit(functools.partial(estimators.smoothed_gradient, jump, sigma=SIGMA,
                                         samples=512))(theta, key)
    g = float(smoothed["x"])
    assert g > 0 and g == pytest.approx(exact, rel=0.15), (g, exact)


def test_smoothed_gradient_is_unbiased_on_a_quadratic_and_reports_its_error():
    theta = jnp.array([0.3, -0.2, 1.0])
    exact = A @ theta + B
    g, stderr = estimators.smoothed_gradient(quadratic, theta, jax.random.PRNGKey(0),
                                             sigma=0.5, samples=4096, with_stderr=True)
    assert g.shape == (3,) and stderr.shape == (3,)
    np.testing.assert_allclose(g, exact, atol=float(5 * jnp.max(stderr)))
    assert float(jnp.max(stderr)) < 0.05
    sequential = estimators.smoothed_gradient(quadratic, theta, jax.random.PRNGKey(0),
                                              sigma=0.5, samples=4096, sequential=True)
    np.testing.assert_allclose(sequential, g, rtol=1e-5, atol=1e-6)  # same draws
    with pytest.raises(ValueError, match="sigma > 0"):
        estimators.smoothed_gradient(quadratic, theta, jax.random.PRNGKey(0), sigma=0.0)


def test_smoothed_gradient_uses_common_random_numbers_per_pair():
    """An objective with its own noise: each antithetic pair shares its key, so additive
    noise cancels and the estimate is exact for a linear objective."""
    def noisy_linear(theta, key):
        return jnp.dot(B, theta) + jax.random.normal(key, ())

    g = estimators.smoothed_gradient(noisy_linear, jnp.zeros(3), jax.random.PRNGKey(1),
                                     sigma=0.2, samples=2000)
    np.testing.assert_allclose(g, B, atol=0.1)


def test_mixed_picks_the_smoothed_gradient_at_a_jump_and_the_pathwise_on_a_quadratic():
    mixed = jax.jit(functools.partial(estimators.mixed_gradient, jump, sigma=SIGMA,
                                      samples=512))
    g, info = mixed({"x": jnp.asarray(-0.1)}, jax.random.PRNGKey(3))
    assert not bool(info["agree"]) and float(info["cosine"]) < 0
    assert float(g["x"]) == float(info["smoothed"]["x"]) > 0

    theta = jnp.array([0.3, -0.2, 1.0])
    g, info = jax.jit(functools.partial(estimators.mixed_gradient, quadratic, sigma=0.1,
                                        samples=64))(theta, jax.random.PRNGKey(2))
    assert bool(info["agree"]) and float(info["cosine"]) > 0.9
    np.testing.assert_allclose(g, A @ theta + B, rtol=1e-6)  # exactly the pathwise one


def test_agreement_rule():
    one = {"a": jnp.array([1.0, 0.0])}
    assert bool(estimators.agreement(one, {"a": jnp.array([1.2, 0.1])})["agree"])
    assert not bool(estimators.agreement(one, {"a": jnp.array([0.0, 1.0])})["agree"])  # cosine
    assert not bool(estimators.agreement(one, {"a": jnp.array([3.0, 0.0])})["agree"])  # norm
    zero = {"a": jnp.zeros(2)}
    assert not bool(estimators.agreement(zero, one)["agree"])
