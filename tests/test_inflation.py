"""Inflation by the prediction's uncertainty (PlannerConfig.inflation_confidence): a steadily
tracked pedestrian keeps the fixed margin; a fresh track, or one the tracker missed this step
(a dropout, which the filter predicts on), is kept further away, never beyond inflation_max, and
a track missed for too long leaves the plan. Off by default and without the Kalman filter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import planner as pl


def _observation(positions, mask):
    p = len(positions)
    return pl.Observation(
        robot_pose=jnp.zeros(3), robot_velocity=jnp.zeros(2), goal=jnp.array([10.0, 0.0]),
        pedestrian_positions=jnp.asarray(positions, jnp.float32),
        pedestrian_velocities=jnp.zeros((p, 2)), pedestrian_mask=jnp.asarray(mask))


def _run(cfg, seen_b, steps: int = 80):
    """Slot 0 walks steadily at 1 m/s; slot 1 stands at (4, 0), seen at steps k where
    seen_b(k). Per step: (radius of slot 0, radius of slot 1, slot 1 planned)."""
    predict = jax.jit(lambda s, o: pl.predict(cfg, s, o))
    state = pl.initial_state(cfg, _observation([[0.0, 3.0], [4.0, 0.0]], [True, True]))
    out = []
    for k in range(steps):
        t = k * cfg.control_period
        predicted = predict(state, _observation([[t, 3.0], [4.0, 0.0]], [True, seen_b(k)]))
        state = state.replace(kalman=predicted.kalman)
        out.append((float(predicted.radii[0]), float(predicted.radii[1]),
                    bool(predicted.mask[1])))
    return out


CFG = pl.PlannerConfig(kind="lmpcc", prediction="kalman", inflation_confidence=0.95,
                       inflation_max=0.3)


def test_steady_keeps_the_margin_a_fresh_track_is_inflated():
    out = _run(CFG, lambda k: k == 79)
    body, margin = CFG.pedestrian_radius, CFG.pedestrian_margin
    steady, fresh, planned = out[-1]
    assert steady == pytest.approx(body + margin)  # the filter's 95 % circle is inside it
    assert planned and body + margin + 0.01 < fresh <= body + CFG.inflation_max


def test_a_dropout_stays_planned_growing_then_leaves_the_plan():
    out = _run(CFG, lambda k: k < 40)
    missed = [(r, planned) for _, r, planned in out[40:]]
    kept = [r for r, planned in missed if planned]
    assert missed[0][1] and len(kept) >= 5  # kept through a short dropout
    assert np.all(np.diff(kept) >= -1e-6) and kept[-1] > kept[0] + 0.1  # growing
    assert max(kept) <= CFG.pedestrian_radius + CFG.inflation_max + 1e-6
    assert not missed[-1][1]  # gone once its circle exceeds inflation_max
    capped = _run(pl.PlannerConfig(kind="lmpcc", prediction="kalman",
                                   inflation_confidence=0.95, inflation_max=0.11),
                  lambda k: k == 79)
    assert capped[-1][1] == pytest.approx(CFG.pedestrian_radius + 0.11)


def test_off_by_default_and_without_the_filter():
    for cfg in (pl.PlannerConfig(kind="lmpcc", prediction="kalman"),
                pl.PlannerConfig(kind="lmpcc", inflation_confidence=0.95)):
        out = _run(cfg, lambda k: k < 40, steps=45)
        assert all(r0 == r1 == pytest.approx(cfg.planning_radius) for r0, r1, _ in out)
        assert not out[-1][2]  # a missed pedestrian is not planned around


def test_bad_settings_are_one_error():
    with pytest.raises(ValueError, match="inflation_confidence"):
        pl.PlannerConfig(inflation_confidence=1.0)
    with pytest.raises(ValueError, match="inflation_max"):
        pl.PlannerConfig(inflation_max=0.05)


def test_a_lookahead_reads_the_circle_later_and_keeps_the_dropout_rule():
    """inflation_lookahead: the allowance is the circle that far ahead (never smaller than
    now's, never above inflation_max); which dropped tracks stay planned does not change."""
    later = pl.PlannerConfig(kind="lmpcc", prediction="kalman", inflation_confidence=0.95,
                             inflation_max=0.3, inflation_lookahead=1.0)
    assert later.inflation_lookahead_steps == 5  # 1 s of 0.2 s steps
    now, ahead = _run(CFG, lambda k: k < 40), _run(later, lambda k: k < 40)
    cap = CFG.pedestrian_radius + CFG.inflation_max + 1e-6
    for (n0, n1, _), (a0, a1, _) in zip(now, ahead, strict=True):
        assert n0 - 1e-6 <= a0 <= cap and n1 - 1e-6 <= a1 <= cap
    assert ahead[39][0] > now[39][0] + 0.01  # the steady walker: its velocity error, 1 s on
    assert [n[2] for n in now] == [a[2] for a in ahead]
    for bad in (-0.1, 6.5):  # the horizon is 30 x 0.2 s
        with pytest.raises(ValueError, match="inflation_lookahead"):
            pl.PlannerConfig(inflation_lookahead=bad)
