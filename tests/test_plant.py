"""shine_sim.plant: the MJX Jackal follows (v, omega) commands like a unicycle, without
sideways drift.

Tolerances (float32, 5 s = 100 control steps of 0.05 s, smooth profile |v| <= 1.2 m/s,
|omega| <= 1 rad/s, from rest):
- MJX planar plant vs `KinematicPlant` (same lagged midpoint unicycle): 1e-4 m, 1e-4 rad
  (measured 1.5e-6).
- MJX planar plant vs the ideal zero-lag unicycle fed the commands delayed by tau = 0.04 s (a
  first-order lag acts as a delay of tau on smooth signals), after a 0.5 s transient: 1 cm
  (measured 2.3 mm); vs the undelayed ideal unicycle: v_max tau + 1 cm = 5.8 cm (measured 4.8 cm).
- Lateral (sideways) body velocity in the heading frame of the motion: < 1e-4 m/s (measured 2e-7).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_sim.plant import KinematicPlant, PlantConfig, PlantState, asset_path, rollout

T_STEPS = 100
DT = 0.05


def _profile(phase: float = 0.0, scale: float = 1.0) -> np.ndarray:
    t = np.arange(T_STEPS) * DT
    v = scale * (0.8 + 0.4 * np.sin(0.7 * t + phase))
    w = np.sin(0.9 * t + 0.3 + phase)
    return np.stack([v, w], -1).astype(np.float32)


def _ideal_delayed(start, commands: np.ndarray, delay_steps: int) -> np.ndarray:
    """Zero-lag unicycle (1 ms midpoint steps) on commands upsampled to 0.01 s and delayed."""
    fine = np.repeat(commands, 5, axis=0)
    fine = np.concatenate([np.zeros((delay_steps, 2), np.float32), fine])[: len(fine)]
    cfg = PlantConfig(control_dt=0.01, timestep=0.001, tau_v=0.0, tau_omega=0.0)
    ideal = KinematicPlant(cfg)
    _, poses = rollout(ideal, ideal.reset(*start), jnp.asarray(fine))
    return np.asarray(poses)[::5]


@pytest.fixture(scope="module")
def planar():
    pytest.importorskip("mujoco")
    from shine_sim.plant import MJXPlant

    plant = MJXPlant("planar")
    traces = []

    def run(state: PlantState, commands):
        traces.append(1)

        def body(s, u):
            s = plant.step(s, u)
            return s, (s.pose, s.velocity, plant.body_velocity(s))

        final, (poses, vels, body_vels) = jax.lax.scan(body, state, commands)
        return final, jnp.concatenate([state.pose[None], poses]), vels, body_vels

    return plant, jax.jit(run), jax.jit(jax.vmap(run)), traces


def test_mjx_follows_unicycle_without_drift(planar):
    plant, run, _, traces = planar
    start = (1.0, -2.0, 0.7)
    cmds = _profile()
    final, poses, vels, body_vels = run(plant.reset(*start), jnp.asarray(cmds))
    poses = np.asarray(poses)
    assert np.all(np.isfinite(poses))

    kin = KinematicPlant(plant.config)
    _, kin_poses = rollout(kin, kin.reset(*start), jnp.asarray(cmds))
    np.testing.assert_allclose(poses, np.asarray(kin_poses), atol=1e-4)

    ideal = _ideal_delayed(start, cmds, delay_steps=4)  # tau = 0.04 s = 4 x 0.01 s
    err_delayed = np.linalg.norm(poses[10:, :2] - ideal[10:, :2], axis=-1).max()
    assert err_delayed < 0.01, err_delayed
    ideal0 = _ideal_delayed(start, cmds, delay_steps=0)
    err_raw = np.linalg.norm(poses[:, :2] - ideal0[:, :2], axis=-1).max()
    assert err_raw < plant.config.v_max * plant.config.tau_v + 0.01, err_raw

    body_vels = np.asarray(body_vels)
    assert np.abs(body_vels[:, 1]).max() < 1e-4  # no sideways drift
    np.testing.assert_allclose(np.asarray(vels)[-20:], cmds[-20:], atol=0.05)  # tracks commands
    # compile once: the state after a step has the same types as a fresh one (no retrace)
    run(final, jnp.asarray(cmds))
    assert len(traces) == 1


# Slow (13 s on 2 cores, 2026-12-24; cut for CI's budget): batched episodes against single
# ones in CI: tests/test_env.py's test_run_batch_equals_a_loop_of_run_episode.
@pytest.mark.slow
def test_mjx_vmap_equals_single_runs(planar):
    plant, run, run_batch, _ = planar
    starts = np.array([[0.0, 0.0, 0.0], [3.0, 1.0, -2.0], [-1.0, 4.0, 3.0]], np.float32)
    cmds = np.stack([_profile(0.0), _profile(1.0, 1.5), _profile(2.0, -0.5)])
    states = jax.vmap(plant.reset)(*starts.T)
    _, poses_b, vels_b, _ = run_batch(states, jnp.asarray(cmds))
    for i in range(len(starts)):
        _, poses, vels, _ = run(plant.reset(*starts[i]), jnp.asarray(cmds[i]))
        np.testing.assert_allclose(np.asarray(poses_b[i]), np.asarray(poses), atol=1e-5)
        np.testing.assert_allclose(np.asarray(vels_b[i]), np.asarray(vels), atol=1e-5)


def test_xml_defaults_match_config():
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_path(asset_path("planar"))
    cfg = PlantConfig()
    assert m.opt.timestep == pytest.approx(cfg.timestep)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    mass, izz = m.body_mass[1], m.body_inertia[1][2]
    assert mass == pytest.approx(16.5 + 4 * 0.477)
    np.testing.assert_allclose(m.actuator_gainprm[:3, 0],
                               [mass / cfg.tau_v, mass / cfg.tau_v, izz / cfg.tau_omega], rtol=1e-3)
    np.testing.assert_allclose(m.actuator_ctrlrange[[0, 2]], [[-2, 2], [-4, 4]])
    assert m.actuator_gainprm[0, 0] * cfg.timestep / mass < 2.0  # stable velocity servo


def test_kinematic_plant_clips_and_stays_straight():
    plant = KinematicPlant()
    cmds = jnp.tile(jnp.array([5.0, 0.0]), (40, 1))  # 5 m/s is clipped to v_max = 2
    final, poses = rollout(plant, plant.reset(0.0, 0.0, 0.5), cmds)
    assert final.velocity[0] == pytest.approx(2.0, abs=1e-3)
    along = np.asarray(poses[:, :2]) @ np.array([np.cos(0.5), np.sin(0.5)])
    across = np.asarray(poses[:, :2]) @ np.array([-np.sin(0.5), np.cos(0.5)])
    assert np.abs(across).max() < 1e-5
    assert along[-1] == pytest.approx(2.0 * 2.0 - 2.0 * 0.04, abs=0.02)  # 2 s at 2 m/s, lag tau
    assert final.time == pytest.approx(2.0, abs=1e-4)


def test_kinematic_plant_circle():
    """Constant (v, omega), no lag: a circle of radius v / omega.

    Midpoint rule; 5e-4 m (float32 rounding over 1000 substeps).
    """
    cfg = dataclasses.replace(PlantConfig(), tau_v=0.0, tau_omega=0.0)
    plant = KinematicPlant(cfg)
    v, w = 1.0, 0.5
    cmds = jnp.tile(jnp.array([v, w]), (200, 1))
    _, poses = rollout(plant, plant.reset(0.0, 0.0, 0.0), cmds)
    poses = np.asarray(poses)
    t = np.arange(201) * 0.05
    exact = np.stack([np.sin(w * t) * v / w, (1 - np.cos(w * t)) * v / w], -1)
    np.testing.assert_allclose(poses[:, :2], exact, atol=5e-4)
    np.testing.assert_allclose(poses[:, 2], w * t, atol=1e-4)


@pytest.mark.slow
def test_wheel_variant_drives_and_turns():
    pytest.importorskip("mujoco")
    from shine_sim.plant import MJXPlant

    plant = MJXPlant("wheels")
    cmds = jnp.concatenate([jnp.tile(jnp.array([1.0, 0.0]), (40, 1)),   # 2 s straight
                            jnp.tile(jnp.array([0.5, 1.0]), (40, 1))])  # 2 s left turn
    final, poses = rollout(plant, plant.reset(0.0, 0.0, 0.0), cmds)
    poses = np.asarray(poses)
    assert np.all(np.isfinite(poses))
    straight = poses[40]
    assert 1.5 < straight[0] < 2.1 and abs(straight[1]) < 0.05 and abs(straight[2]) < 0.05
    assert poses[-1, 2] > 0.8  # turned left (commanded 2 rad; skid-steer slips)
    assert poses[-1, 1] > 0.2
    assert abs(float(final.data.qpos[2])) < 0.02  # stays on the ground
