"""The perception model: cut-offs, slot identity, coasting, new tracks, noise."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_sim import perception as per

EXACT = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=4)
KEY = jax.random.key(0)


def polar(r, deg, origin=(0.0, 0.0)):
    a = math.radians(deg)
    return [origin[0] + r * math.cos(a), origin[1] + r * math.sin(a)]


def step(state, positions, *, mask=None, velocities=None, pose=(0.0, 0.0, 0.0), key=KEY,
         config=EXACT):
    positions = jnp.asarray(positions, jnp.float32).reshape(-1, 2)
    p = positions.shape[0]
    velocities = jnp.zeros((p, 2)) if velocities is None else jnp.asarray(velocities, jnp.float32)
    mask = jnp.ones(p, bool) if mask is None else jnp.asarray(mask)
    return observe_jit(key, state, robot_pose=jnp.asarray(pose, jnp.float32), positions=positions,
                       velocities=velocities, mask=mask, config=config)


observe_jit = jax.jit(per.observe, static_argnames="config")


def test_range_and_field_of_view_cut_offs_centred_on_the_heading():
    heading = 90.0  # facing +y: the 270 deg view spans bearings -45 .. 225 deg (world)
    origin = (1.0, -2.0)
    people = [polar(9.9, 90, origin), polar(10.1, 90, origin),  # range
              polar(2.0, 90 + 130, origin), polar(2.0, 90 + 140, origin),  # left edge +-135
              polar(2.5, 90 - 130, origin), polar(2.5, 90 - 140, origin),  # right edge
              polar(2.0, 270, origin),  # straight behind
              polar(1.0, 0, origin)]  # near but masked
    mask = [True] * 7 + [False]
    cfg = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=8)
    tracked, _ = step(per.init(8), people, mask=mask, pose=(*origin, math.radians(heading)),
                      config=cfg)
    assert sorted(int(s) for s in tracked.source if s >= 0) == [0, 2, 4]
    # Nearest first: 2 m, 2.5 m, 9.9 m.
    assert tracked.source.tolist() == [2, 4, 0, -1, -1, -1, -1, -1]
    assert tracked.mask.tolist() == [True] * 3 + [False] * 5
    wide = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=8,
                                fov_deg=360.0)
    tracked, _ = step(per.init(8), people, mask=mask, pose=(*origin, 1.0), config=wide)
    assert sorted(int(s) for s in tracked.source if s >= 0) == [0, 2, 3, 4, 5, 6]


def test_exact_values_without_noise_and_dropout():
    pos = [[1.0, 0.5], [3.0, -1.0], [-4.0, 0.0]]
    vel = [[0.3, -0.2], [1.0, 0.0], [0.0, 0.0]]
    tracked, state = step(per.init(4), pos, velocities=vel, pose=(0.0, 0.0, 0.0))
    # Slot order = distance order: 1.118 m, 3.162 m; (-4, 0) is behind (bearing 180 deg).
    assert tracked.source.tolist() == [0, 1, -1, -1]
    f32 = lambda x: np.asarray(x, np.float32)
    np.testing.assert_array_equal(tracked.positions, f32(pos[:2] + [[0, 0]] * 2))
    np.testing.assert_array_equal(tracked.velocities, f32(vel[:2] + [[0, 0]] * 2))
    assert tracked.new_track.tolist() == [True, True, False, False]
    assert tracked.track_id.tolist() == [0, 1, -1, -1]
    assert int(state.next_id) == 2


def test_slots_stay_with_their_people_while_they_move():
    start = np.array([[6.0, 0.0], [2.0, 1.0], [4.0, -1.0]])
    vel = np.array([[-0.8, 0.0], [0.8, 0.0], [0.0, 0.1]])  # 0 and 1 swap distance order
    state = per.init(4)
    sources, ids, news = [], [], []
    for t in range(60):
        pos = start + 0.05 * t * vel
        tracked, state = step(state, pos, velocities=vel)
        sources.append(tracked.source.tolist())
        ids.append(tracked.track_id.tolist())
        news.append(tracked.new_track.tolist())
        np.testing.assert_array_equal(tracked.positions[:3], pos[[1, 2, 0]].astype(np.float32))
    assert all(s == [1, 2, 0, -1] for s in sources)
    assert all(i == [0, 1, 2, -1] for i in ids)
    assert news[0] == [True, True, True, False] and not np.any(news[1:])
    assert int(state.next_id) == 3


def test_leaving_range_coasts_then_frees_the_slot_for_a_newcomer():
    cfg = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=1,
                               coast_steps=5)
    state = per.init(1)
    tracked, state = step(state, [[5.0, 0.0], [12.0, 0.0]], config=cfg)
    assert tracked.source.tolist() == [0] and tracked.track_id.tolist() == [0]
    rows = []
    for _ in range(8):  # person 0 leaves range, person 1 enters it
        tracked, state = step(state, [[15.0, 0.0], [8.0, 0.0]], config=cfg)
        rows.append((int(tracked.source[0]), bool(tracked.mask[0]), bool(tracked.new_track[0]),
                     int(tracked.track_id[0])))
    assert rows[:5] == [(0, False, False, 0)] * 5  # coasting 5 steps with mask False
    assert rows[5] == (1, True, True, 1)  # freed on the 6th miss, given to the newcomer
    assert rows[6:] == [(1, True, False, 1)] * 2
    np.testing.assert_array_equal(tracked.positions, [[8.0, 0.0]])


def test_a_person_missed_briefly_keeps_slot_and_id():
    cfg = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=2)
    state = per.init(2)
    tracked, state = step(state, [[2.0, 0.0], [3.0, 0.0]], config=cfg)
    for _ in range(3):  # person 0 is masked (occluded) for 3 steps
        tracked, state = step(state, [[2.0, 0.0], [3.0, 0.0]], mask=[False, True], config=cfg)
        assert tracked.mask.tolist() == [False, True] and tracked.source.tolist() == [0, 1]
    tracked, state = step(state, [[2.0, 0.0], [3.0, 0.0]], config=cfg)
    assert tracked.mask.tolist() == [True, True] and tracked.new_track.tolist() == [False, False]
    assert tracked.track_id.tolist() == [0, 1] and int(state.next_id) == 2


def test_the_nearest_are_kept_when_more_than_n_slots_are_visible():
    dist = [7.0, 1.5, 9.0, 3.0, 0.5, 5.0]
    people = [[d, 0.1 * i] for i, d in enumerate(dist)]
    cfg = per.PerceptionConfig(position_std=0.0, velocity_std=0.0, dropout=0.0, n_slots=3)
    tracked, _ = step(per.init(3), people, config=cfg)
    assert tracked.source.tolist() == [4, 1, 3]
    assert tracked.mask.all() and tracked.new_track.all()


def test_no_people_jit_vmap_and_seeded_determinism():
    cfg = per.PerceptionConfig(n_slots=3)
    tracked, state = step(per.init(3), np.zeros((0, 2)), config=cfg)
    assert tracked.positions.shape == (3, 2) and not tracked.mask.any()
    assert tracked.source.tolist() == [-1, -1, -1] and int(state.next_id) == 0

    pos = jnp.array([[[1.0, 0.0], [2.0, 0.0]], [[0.0, 3.0], [-1.0, 0.0]]])
    poses = jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2]])
    keys = jax.random.split(jax.random.key(3), 2)
    states = jax.vmap(lambda _: per.init(3))(jnp.arange(2))
    batched = jax.jit(jax.vmap(lambda k, s, x, q: per.observe(
        k, s, robot_pose=q, positions=x, velocities=jnp.zeros_like(x),
        mask=jnp.ones(2, bool), config=cfg)))
    out, _ = batched(keys, states, pos, poses)
    for e in range(2):
        one, _ = step(per.init(3), pos[e], pose=poses[e], key=keys[e], config=cfg)
        row = jax.tree.map(lambda x, e=e: x[e], out)
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(row), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-6)
    again, _ = batched(keys, states, pos, poses)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    other, _ = batched(jax.random.split(jax.random.key(4), 2), states, pos, poses)
    assert not np.array_equal(other.positions, out.positions)
    with pytest.raises(ValueError):
        per.PerceptionConfig(dropout=1.0)


def test_noise_and_dropout_statistics_match_the_config():
    cfg = per.PerceptionConfig(dropout=0.2, n_slots=4)  # position 0.05 m, velocity 0.1 m/s
    pos = jnp.array([[1.0, 0.0], [2.0, 1.0], [3.0, -1.0], [4.0, 0.0]])
    vel = jnp.array([[0.5, 0.0], [0.0, 0.0], [-1.0, 0.2], [0.0, 1.0]])
    draws = jax.jit(jax.vmap(lambda k: per.observe(
        k, per.init(4), robot_pose=jnp.zeros(3), positions=pos, velocities=vel,
        mask=jnp.ones(4, bool), config=cfg)[0]))(jax.random.split(jax.random.key(7), 2500))
    seen = np.asarray(draws.mask)
    assert abs(seen.mean() - 0.8) < 0.03  # 10,000 Bernoulli draws: sd 0.004
    src = np.asarray(draws.source)[seen]
    pos_err = np.asarray(draws.positions)[seen] - np.asarray(pos)[src]
    vel_err = np.asarray(draws.velocities)[seen] - np.asarray(vel)[src]
    # About 16,000 samples per quantity: the std is known to about 0.6 %; allow 5 %.
    np.testing.assert_allclose(pos_err.std(0), [0.05, 0.05], rtol=0.05)
    np.testing.assert_allclose(vel_err.std(0), [0.1, 0.1], rtol=0.05)
    assert np.all(np.abs(pos_err.mean(0)) < 0.003) and np.all(np.abs(vel_err.mean(0)) < 0.006)
