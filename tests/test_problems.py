"""Planning problems from a slice of a real scene: shapes, agent frame, masks, labels."""

import jax.numpy as jnp
import numpy as np
import pytest

from shine_train import eth_ucy, problems


@pytest.fixture(scope="module")
def hotel(data_dir):
    rec = eth_ucy.load_recording("biwi_hotel.txt", data_dir)
    return rec, problems.from_recording(rec, index=1, frames=(100, 400))


def test_shapes_and_masks(hotel):
    rec, p = hotel
    b, m = len(p), 80
    assert b > 20
    assert p.robot_history.shape == (b, 8, 2) and p.robot_future.shape == (b, 13, 2)
    assert p.neighbour_history.shape == (b, m, 8, 2) and p.neighbour_present.shape == (b, m, 8)
    assert p.neighbour_future.shape == (b, m, 13, 2) and p.neighbour_mask.shape == (b, m)
    assert p.goals.shape == (b, 5, 2)
    assert np.all((p.source[:, 1] >= 100) & (p.source[:, 1] < 400))
    # Padded slots are zero; present neighbours are present at the current step, within 10 m.
    assert np.all(p.neighbour_future[~p.neighbour_mask] == 0)
    assert np.all(p.neighbour_present[..., -1] == p.neighbour_mask)
    dist = np.linalg.norm(p.neighbour_future[:, :, 0], axis=-1)
    assert np.all(dist[p.neighbour_mask] < 10.0)
    both = p.neighbour_mask[:, 1:] & p.neighbour_mask[:, :-1]
    assert np.all(np.diff(dist, axis=1)[both] >= -1e-5)  # nearest first


def test_agent_frame(hotel):
    rec, p = hotel
    np.testing.assert_allclose(p.robot_history[:, -1], 0.0, atol=1e-6)
    np.testing.assert_allclose(p.robot_future[:, 0], 0.0, atol=1e-6)
    moving = np.linalg.norm(p.start_velocity, axis=-1) > 0.05
    np.testing.assert_allclose(p.start_velocity[moving, 1], 0.0, atol=1e-5)
    assert np.all(p.start_velocity[moving, 0] > 0)
    np.testing.assert_allclose(p.goals[:, 0], p.robot_future[:, -1], atol=1e-6)
    # Distances are preserved by the change of frame.
    i = 0
    t = int(np.searchsorted(rec.frames, p.source[i, 1]))
    track = int(np.searchsorted(rec.track_ids, p.source[i, 2]))
    world = rec.positions[t - 7:t + 13, track]
    local = np.concatenate([p.robot_history[i], p.robot_future[i, 1:]])
    np.testing.assert_allclose(np.linalg.norm(np.diff(local, axis=0), axis=-1),
                               np.linalg.norm(np.diff(world, axis=0), axis=-1), atol=1e-4)


def test_label_is_zero_for_the_humans_own_class(hotel):
    _, p = hotel
    h_h = problems.human_h(p)
    mask = jnp.asarray(p.neighbour_mask)
    # Candidates: the human's own path, and one that flips the class of the nearest neighbour.
    flipped = h_h.at[:, 0].set(jnp.where(h_h[:, 0] == 0, 1.0, 0.0))
    cands = jnp.stack([h_h, flipped], axis=1)
    for kind in ("mse", "sqrt_l1"):
        y = np.asarray(problems.class_labels(cands, h_h, mask, kind))
        np.testing.assert_array_equal(y[:, 0], 0.0)
        has = np.asarray(mask[:, 0])
        assert np.all(y[has, 1] > 0)
    with pytest.raises(ValueError, match="unknown label kind"):
        problems.class_labels(cands, h_h, mask, "l2")


def test_constant_velocity_fill():
    pos = np.array([[[0, 0], [1, 0], [2, 0], [0, 0], [0, 0]]], float)
    present = np.array([[True, True, True, False, False]])
    filled = problems._fill_constant_velocity(pos, present)
    np.testing.assert_allclose(filled[0, :, 0], [0, 1, 2, 3, 4])


def test_no_problems_selected(hotel):
    rec, _ = hotel
    p = problems.from_recording(rec, index=1, frames=(100, 400), select=np.zeros(0, np.int64))
    assert len(p) == 0 and p.neighbour_future.shape == (0, 80, 13, 2)
