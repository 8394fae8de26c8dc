"""The SHINE network: sizes, featurisation, invariances, masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import network as net

H, M, K = 8, 5, 4
cost_jit = jax.jit(net.cost)


@pytest.fixture(scope="module")
def params():
    return net.init_params(jax.random.PRNGKey(0))


def scene(seed=0, m=M):
    rng = np.random.default_rng(seed)
    robot = jnp.asarray(np.cumsum(rng.normal(0.5, 0.1, (H, 2)), 0) - 4, jnp.float32)
    neigh = jnp.asarray(rng.normal(0, 3, (m, 1, 2)) + rng.normal(0, 0.4, (m, H, 2)), jnp.float32)
    present = jnp.asarray(rng.random((m, H)) > 0.2).at[:, -1].set(True)
    h = jnp.asarray(rng.integers(-1, 2, (K, m)), jnp.float32)
    return robot, jnp.ones(H, bool), neigh, present, h, jnp.array([True, True, True, False])


def _featurize(robot, robot_present, neighbours, present, h, candidate_mask):
    """net.featurize on a scene() tuple's order (its default dt)."""
    return net.featurize(robot, robot_present, neighbour_positions=neighbours,
                         neighbour_present=present, h=h, candidate_mask=candidate_mask)


def test_parameter_count_matches_reference(params):
    assert 60_000 < net.count_params(params) < 70_000  # reference: about 67 k


def test_state_features_constant_velocity():
    t = jnp.arange(H, dtype=jnp.float32)[:, None]
    pos = jnp.concatenate([0.4 * 1.2 * t, -0.4 * 0.5 * t], -1)  # vx 1.2, vy -0.5 m/s at dt 0.4
    f = net.state_features(pos, jnp.ones(H, bool), 0.4)
    np.testing.assert_allclose(f[1:, 2:4], np.tile([1.2, -0.5], (H - 1, 1)), atol=1e-5)
    np.testing.assert_allclose(f[2:, 4:6], 0.0, atol=1e-5)
    heading = np.arctan2(-0.5, 1.2)
    np.testing.assert_allclose(f[1:, 6], np.sin(heading), atol=1e-5)
    np.testing.assert_allclose(f[1:, 7], np.cos(heading), atol=1e-5)
    assert np.all(np.isfinite(f))


def test_shared_recent_steps():
    robot = jnp.array([True] * H)
    neigh = jnp.array([[True] * H, [False] * 5 + [True] * 3, [True] * 6 + [False, True],
                       [False] * H])
    np.testing.assert_array_equal(net.shared_recent_steps(robot, neigh), [8, 3, 1, 0])


def test_invariant_to_neighbour_order(params):
    robot, rp, neigh, present, h, cm = scene()
    base = cost_jit(params, _featurize(robot, rp, neigh, present, h, cm))
    perm = np.array([3, 1, 4, 0, 2])
    f = _featurize(robot, rp, neigh[perm], present[perm], h[:, perm], cm)
    permuted = cost_jit(params, f)
    np.testing.assert_allclose(permuted, base, rtol=1e-5, atol=1e-6)


def test_ignores_padded_neighbours_and_candidates(params):
    robot, rp, neigh, present, h, cm = scene()
    base = cost_jit(params, _featurize(robot, rp, neigh, present, h, cm))
    # Three padded neighbours with garbage positions and H values, never present.
    pad_pos = jnp.concatenate([neigh, 50 * jnp.ones((3, H, 2))], 0)
    pad_present = jnp.concatenate([present, jnp.zeros((3, H), bool)], 0)
    pad_h = jnp.concatenate([h, jnp.ones((K, 3))], 1)
    padded = cost_jit(params, _featurize(robot, rp, pad_pos, pad_present, pad_h, cm))
    np.testing.assert_allclose(padded, base, rtol=1e-5, atol=1e-6)
    # A padded candidate's H values do not affect the others; its cost is INVALID_COST.
    other = cost_jit(params, _featurize(robot, rp, neigh, present, h.at[3].set(-h[3] + 1), cm))
    np.testing.assert_allclose(other, base, rtol=1e-6)
    assert float(base[3]) == net.INVALID_COST


def test_no_neighbours_and_batches(params):
    robot, rp, neigh, present, h, cm = scene()
    empty = _featurize(robot, rp, neigh, jnp.zeros_like(present), h, cm)
    c = cost_jit(params, empty)
    assert np.all(np.isfinite(c))
    np.testing.assert_allclose(c[0], c[1])  # without neighbours the classes are indistinguishable
    feats = [_featurize(*scene(s)) for s in range(3)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *feats)
    batched = jax.jit(jax.vmap(net.cost, (None, 0)))(params, batch)
    for i, f in enumerate(feats):
        np.testing.assert_allclose(batched[i], cost_jit(params, f), rtol=1e-5, atol=1e-6)


def test_dropout_only_with_a_key_and_finite_gradients(params):
    f = _featurize(*scene())
    train_cost = jax.jit(lambda p, f, k: net.cost(p, f, dropout_key=k))
    a = train_cost(params, f, jax.random.PRNGKey(1))
    b = train_cost(params, f, jax.random.PRNGKey(2))
    assert not np.allclose(a[:3], b[:3])
    grads = jax.jit(jax.grad(lambda p: jnp.sum(net.cost(p, f)[:3])))(params)
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
