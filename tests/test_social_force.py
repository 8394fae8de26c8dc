"""shine_sim.social_force: the Helbing elliptic-II crowd, cross-checked against independent
references.

- Default model (elliptic II + cosine anisotropy): against a float64 numpy reference written here
  from the potential V = A B exp(-b / B) by central differences (f = -grad V, times the weight w),
  rtol 1e-4 (float32 vs float64; measured 3e-6).
- Variants against pysocialforce 1.1.2 (PyPI `pysocialforce`, imported with NUMBA_DISABLE_JIT=1
  so that its numba kernels run as plain Python; skipped if it is not installed):
  elliptic I + field of view vs its PedPedPotential and FieldOfView (gradient by central
  differences here: its PedRepulsiveForce fails in 1.1.2), rtol 1e-4;
  the `SocialForceConfig.pysocialforce()` preset vs its default simulator's forces (desired +
  Moussaid social + point walls), rtol 1e-4 (walls atol 1e-4 on forces up to ~90 m/s^2), and vs
  its 20-step trajectories, 1e-4 m (measured 5e-7 m).
"""

from __future__ import annotations

import logging
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shine_sim import social_force as sf

force_terms = jax.jit(sf.force_terms, static_argnames="config")
step = jax.jit(sf.step, static_argnames="config")
rollout = jax.jit(sf.rollout, static_argnames=("config", "n_steps"))
DEFAULT = sf.SocialForceConfig()


P = 6  # pedestrian slots of most tests (fixed shapes: one compile per config)
NO_ROBOT = (jnp.zeros(2), jnp.zeros(2), jnp.asarray(False))


def _crowd(seed: int, n: int = P, n_masked: int = 0):
    """Random pedestrians in the corridor, walking +-x at about 1 m/s toward far goals."""
    rng = np.random.default_rng(seed)
    pos = np.stack([rng.uniform(0, 8, n), rng.uniform(-3, 3, n)], -1)
    direction = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    vel = np.stack([direction * rng.uniform(0.6, 1.4, n), rng.uniform(-0.3, 0.3, n)], -1)
    goals = np.stack([direction * 30.0, rng.uniform(-3, 3, n)], -1)
    speed = rng.uniform(1.0, 1.6, n)
    mask = np.arange(n) < n - n_masked
    return pos, vel, goals, speed, mask


def _state(pos, vel, goals, speed, mask=None, slots: int | None = P) -> sf.CrowdState:
    """CrowdState padded with masked pedestrians (far away) to `slots` (None: no padding)."""
    pos, vel, goals = (np.asarray(a, np.float64).reshape(-1, 2) for a in (pos, vel, goals))
    speed = np.asarray(speed, np.float64).reshape(-1)
    mask = np.ones(len(pos), bool) if mask is None else np.asarray(mask)
    pad = 0 if slots is None else slots - len(pos)
    if pad:
        far = 100.0 + np.arange(pad)[:, None] * np.ones(2)
        pos, goals = np.vstack([pos, far]), np.vstack([goals, far])
        vel, speed = np.vstack([vel, np.zeros((pad, 2))]), np.append(speed, np.ones(pad))
        mask = np.append(mask, np.zeros(pad, bool))
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return sf.CrowdState(positions=f32(pos), velocities=f32(vel), goals=f32(goals),
                         desired_speed=f32(speed), mask=jnp.asarray(mask))


def _robot(p, v):
    return jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32), jnp.asarray(True)


def _terms(state, robot=NO_ROBOT, config=DEFAULT) -> sf.ForceTerms:
    return force_terms(state, robot[0], robot[1], config, robot[2])


def _step(state, robot=NO_ROBOT, config=DEFAULT) -> sf.CrowdState:
    return step(state, robot[0], robot[1], config, robot[2])


# ---------------------------------------------------------------------------------------------
# independent float64 reference of the default (elliptic II) interaction


def _potential(d, y, a=3.0, b_range=0.5):
    n1, n2, ny = np.linalg.norm(d), np.linalg.norm(d - y), np.linalg.norm(y)
    b = 0.5 * np.sqrt((n1 + n2) ** 2 - ny**2)
    return a * b_range * np.exp(-b / b_range)


def _reference_social(pos, vel, goals, mask, robot_p, robot_v, lam=0.7, dt_e=0.05, h=1e-6):
    src_p, src_v = np.vstack([pos, robot_p]), np.vstack([vel, robot_v])
    src_m = np.append(mask, True)
    out = np.zeros_like(pos)
    for i in range(len(pos)):
        if not mask[i]:
            continue
        e = (goals[i] - pos[i]) / np.linalg.norm(goals[i] - pos[i])
        for j in range(len(src_p)):
            if j == i or not src_m[j]:
                continue
            d, y = pos[i] - src_p[j], (src_v[j] - vel[i]) * dt_e
            grad = np.array([(_potential(d + h * u, y) - _potential(d - h * u, y)) / (2 * h)
                             for u in np.eye(2)])
            cos_phi = e @ (src_p[j] - pos[i]) / np.linalg.norm(src_p[j] - pos[i])
            out[i] += (lam + (1 - lam) * (1 + cos_phi) / 2) * -grad
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_elliptic2_matches_numpy_gradient_reference(seed):
    pos, vel, goals, speed, mask = _crowd(seed, n_masked=1)
    robot_p, robot_v = np.array([4.0, 0.5]), np.array([0.8, 0.1])
    terms = _terms(_state(pos, vel, goals, speed, mask), _robot(robot_p, robot_v))
    ref = _reference_social(pos, vel, goals, mask, robot_p, robot_v)
    assert np.abs(ref).max() > 0.1  # the interactions are not negligible
    np.testing.assert_allclose(np.asarray(terms.social), ref, rtol=1e-4, atol=1e-5)
    # goal force and walls from their formulas
    e = (goals - pos) / np.linalg.norm(goals - pos, axis=-1, keepdims=True)
    goal_ref = np.where(mask[:, None], (speed[:, None] * e - vel) / 0.5, 0.0)
    np.testing.assert_allclose(np.asarray(terms.goal), goal_ref, rtol=1e-5, atol=1e-5)
    gap_low, gap_high = pos[:, 1] + 3.5, 3.5 - pos[:, 1]
    wall_ref = 50.0 * (np.exp(-gap_low / 0.2) - np.exp(-gap_high / 0.2))
    np.testing.assert_allclose(np.asarray(terms.walls)[mask, 1], wall_ref[mask], rtol=1e-4,
                               atol=1e-6)


def test_robot_acts_like_a_pedestrian():
    pos, vel, goals, speed, _ = _crowd(3, n=P - 1)
    robot_p, robot_v = np.array([3.0, 0.0]), np.array([1.0, 0.0])
    with_robot = _terms(_state(pos, vel, goals, speed), _robot(robot_p, robot_v))
    as_ped = _terms(_state(np.vstack([pos, robot_p]), np.vstack([vel, robot_v]),
                                np.vstack([goals, [30.0, 0.0]]), np.append(speed, 1.0)),
                    NO_ROBOT)
    np.testing.assert_allclose(np.asarray(with_robot.social)[: P - 1],
                               np.asarray(as_ped.social)[: P - 1], rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# behaviour (rollouts of 300 steps = 15 s, P slots, no robot)


def test_lone_pedestrian_walks_to_goal_at_desired_speed():
    s = _state([[0.0, 0.0]], [[0.0, 0.0]], [[10.0, 1.0]], [1.3])
    final, traj = rollout(s, None, None, config=DEFAULT, n_steps=300)
    traj = np.asarray(traj)[:, 0]
    speed = np.linalg.norm(np.diff(traj, axis=0), axis=-1) / 0.05
    assert np.abs(speed[40:120] - 1.3).max() < 0.02  # after 4 tau of acceleration
    assert speed.max() <= 1.3 * 1.3 + 1e-5
    assert np.linalg.norm(traj[-1] - [10.0, 1.0]) < DEFAULT.stop_radius  # arrived and stopped
    assert np.allclose(final.velocities[0], 0.0)


def test_head_on_pedestrians_avoid_each_other():
    """Offset 0.4 m = two body radii of 0.2 m: without interaction they would just touch."""
    s = _state([[0.0, 0.2], [10.0, -0.2]], [[1.3, 0.0], [-1.3, 0.0]],
               [[20.0, 0.2], [-10.0, -0.2]], [1.3, 1.3])
    _, traj = rollout(s, None, None, config=DEFAULT, n_steps=300)
    traj = np.asarray(traj)
    gap = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=-1)
    assert gap.min() > 0.42  # deflected apart: no contact
    assert traj[-1, 0, 0] > 15.0 and traj[-1, 1, 0] < -5.0  # both went on past each other
    assert traj[:, 0, 1].max() > 0.3 and traj[:, 1, 1].min() < -0.3  # by side-stepping


def test_walls_keep_pedestrians_inside():
    pos = [[0.0, 0.0], [5.0, 2.5], [10.0, -2.5], [20.0, 3.0], [30.0, -3.2]]
    vel = [[1.0, 1.0], [0.0, 1.8], [0.5, -1.8], [0.0, 0.0], [0.0, -2.0]]
    goals = [[10.0, 20.0], [5.0, 50.0], [10.0, -50.0], [40.0, 10.0], [0.0, -10.0]]
    s = _state(pos, vel, goals, [1.4, 1.8, 1.8, 1.2, 1.8])
    _, traj = rollout(s, None, None, config=DEFAULT, n_steps=300)
    y = np.abs(np.asarray(traj)[:, :5, 1])
    assert y[:, :4].max() < 3.5 - 0.2  # pushed at the wall by their goal force
    assert y[:, 4].max() < 3.5 - 0.1  # started 0.3 m from the wall at 2 m/s toward it


def test_masked_pedestrians_exert_and_feel_nothing():
    pos, vel, goals, speed, mask = _crowd(4, n_masked=2)
    s = _state(pos, vel, goals, speed, mask)
    robot = _robot([4.0, 0.0], [1.0, 0.0])
    full = _terms(s, robot)
    moved = s.replace(positions=s.positions.at[~mask].set(s.positions[0]),  # on top of ped 0
                      velocities=s.velocities.at[~mask].set(5.0))
    np.testing.assert_allclose(np.asarray(_terms(moved, robot).total),
                               np.asarray(full.total), rtol=1e-6)
    assert np.all(np.asarray(full.total)[~mask] == 0.0)
    nxt = _step(s, robot)
    np.testing.assert_array_equal(np.asarray(nxt.positions)[~mask], np.asarray(s.positions)[~mask])
    np.testing.assert_array_equal(np.asarray(nxt.velocities)[~mask],
                                  np.asarray(s.velocities)[~mask])
    # a masked robot exerts nothing either
    no_robot = _terms(s, (robot[0], robot[1], jnp.asarray(False)))
    far_robot = _terms(s, (jnp.array([500.0, 0.0]), robot[1], robot[2]))
    np.testing.assert_allclose(np.asarray(no_robot.total), np.asarray(far_robot.total), atol=1e-6)
    assert np.abs(np.asarray(no_robot.total) - np.asarray(full.total)).max() > 1e-3


def test_coincident_positions_are_finite():
    pos = [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 1.0]]
    vel = [[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]
    goals = [[1.0, 0.0], [5.0, 0.0], [-5.0, 0.0], [2.0, 1.0]]  # two sit on their goals
    s = _state(pos, vel, goals, [1.3, 1.3, 1.3, 0.0])
    robot = _robot([1.0, 0.0], [0.0, 0.0])  # the robot on top of them, at rest
    assert np.all(np.isfinite(np.asarray(_terms(s, robot).total)))
    for config in (DEFAULT, sf.SocialForceConfig.pysocialforce(),
                   sf.SocialForceConfig(ped_model="elliptic1", anisotropy="fov")):
        nxt = _step(s, robot, config)
        assert np.all(np.isfinite(np.asarray(nxt.velocities)))
        assert np.all(np.isfinite(np.asarray(nxt.positions)))
    speed_sum = lambda p: jnp.sum(sf.step(s.replace(positions=p), robot[0], robot[1], DEFAULT,
                                          robot[2]).velocities)
    grad = jax.jit(jax.grad(speed_sum))(s.positions)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_vmap_over_episodes_equals_single_runs():
    states = [_state(*_crowd(10 + k, n_masked=k % 2)) for k in range(3)]
    robot = jnp.stack([jnp.linspace(0.0, 2.0, 20), jnp.zeros(20)], -1)
    robot_v = jnp.tile(jnp.array([2.0, 0.0]), (20, 1))
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    run = lambda st, rp, rv: sf.rollout(st, rp, rv, config=DEFAULT)
    _, traj_b = jax.jit(jax.vmap(run, in_axes=(0, None, None)))(batch, robot, robot_v)
    for k, st in enumerate(states):
        _, traj = rollout(st, robot, robot_v, config=DEFAULT)
        np.testing.assert_allclose(np.asarray(traj_b[k]), np.asarray(traj), atol=1e-5)


# ---------------------------------------------------------------------------------------------
# pysocialforce cross-checks

PSF_TOML = """
step_width = 0.05
tau = 0.5
agent_radius = 0.35
max_speed_multiplier = 1.3
resolution = 10.0
[scene]
enable_group = false
[desired_force]
factor = 1.0
relaxation_time = 0.5
goal_threshold = 0.2
[social_force]
factor = 5.1
lambda_importance = 2.0
gamma = 0.35
n = 2
n_prime = 3
[obstacle_force]
factor = 10.0
sigma = 0.2
threshold = 3.0
[ped_repulsive_force]
factor = 1.0
v0 = 1.5
sigma = 0.5
fov_phi = 100.0
fov_factor = 0.5
"""


@pytest.fixture(scope="module")
def psf(tmp_path_factory):
    """pysocialforce with numba's JIT off (pure Python) and its import side effects undone."""
    tmp = tmp_path_factory.mktemp("pysocialforce")
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    env = os.environ.get("NUMBA_DISABLE_JIT")
    if "numba" not in sys.modules:
        os.environ["NUMBA_DISABLE_JIT"] = "1"
    cwd = os.getcwd()
    os.chdir(tmp)  # it opens ./file.log at import
    try:
        module = pytest.importorskip("pysocialforce")
    finally:
        os.chdir(cwd)
        if env is None:
            os.environ.pop("NUMBA_DISABLE_JIT", None)
        for h in root.handlers:
            if h not in handlers:
                root.removeHandler(h)
                h.close()
        root.setLevel(level)
    config_file = tmp / "config.toml"
    config_file.write_text(PSF_TOML)
    return module, str(config_file)


WALLS_PSF = [(-6.5, 39.5, -3.5, -3.5), (-6.5, 39.5, 3.5, 3.5)]  # its (x0, x1, y0, y1) order


def _psf_sim(psf, pos, vel, goals):
    module, config_file = psf
    state = np.hstack([pos, vel, goals]).astype(np.float64)
    return module.Simulator(state.copy(), obstacles=WALLS_PSF, config_file=config_file)


@pytest.mark.parametrize("seed", [0, 1])
def test_preset_forces_match_pysocialforce(psf, seed):
    pos, vel, goals, _, _ = _crowd(seed, n=8)
    pos[:, 1] *= 1.1  # some pedestrians within the walls' reach
    sim = _psf_sim(psf, pos, vel, goals)
    desired, social, walls = (f.get_force() for f in sim.forces[:3])
    speed = 1.3 * np.linalg.norm(vel, axis=-1)  # pysocialforce's desired speed
    terms = _terms(_state(pos, vel, goals, speed, slots=None), NO_ROBOT,
                   sf.SocialForceConfig.pysocialforce())
    np.testing.assert_allclose(np.asarray(terms.goal), desired, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(terms.social), social, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(terms.walls), walls, rtol=1e-4, atol=1e-4)
    assert np.abs(social).max() > 0.1 and np.abs(walls).max() > 0.1


def test_preset_trajectory_matches_pysocialforce(psf):
    pos, vel, goals, _, _ = _crowd(5, n=8)
    goals[0] = pos[0] + [0.6, 0.0]  # one arrives and stops within the 20 steps
    sim = _psf_sim(psf, pos, vel, goals).step(20)
    ref = sim.get_states()[0][:, :, :2]  # (21, P, 2)
    speed = 1.3 * np.linalg.norm(vel, axis=-1)
    _, traj = rollout(_state(pos, vel, goals, speed, slots=None), None, None,
                      config=sf.SocialForceConfig.pysocialforce(), n_steps=20)
    np.testing.assert_allclose(np.asarray(traj), ref, atol=1e-4)
    assert np.abs(ref[-1] - ref[0]).max() > 0.5


def test_elliptic1_fov_matches_pysocialforce_potential(psf):
    """pysocialforce's PedPedPotential (elliptic I) and FieldOfView, differentiated here.

    (Its own PedRepulsiveForce cannot run in 1.1.2: grad_r_ab passes the (directions, distances)
    tuple of desired_directions where the directions are expected.)
    """
    module, _ = psf
    stateutils = module.utils.stateutils
    pos, vel, goals, speed, _ = _crowd(7, n=8)
    robot_p, robot_v = np.array([4.0, 0.3]), np.array([0.9, -0.2])
    # the robot joins pysocialforce as a pedestrian heading along its velocity
    sim = _psf_sim(psf, np.vstack([pos, robot_p]), np.vstack([vel, robot_v]),
                   np.vstack([goals, robot_p + 100.0 * robot_v / np.linalg.norm(robot_v)]))
    state = sim.peds.state
    potential = module.PedPedPotential(0.05, v0=3.0 * 0.5, sigma=0.5)  # v0 = A B, sigma = B
    r_ab, speeds = potential.r_ab(state), stateutils.speeds(state)
    e = stateutils.desired_directions(state)[0]
    h = 1e-6
    grad = np.stack([(potential.value_r_ab(r_ab + h * u, speeds, e)
                      - potential.value_r_ab(r_ab - h * u, speeds, e)) / (2 * h)
                     for u in np.eye(2)], axis=-1)
    f_ab = -grad
    w = module.fieldofview.FieldOfView(phi=100.0, out_of_view_factor=0.5)(e, -f_ab)
    ref = np.sum(w[..., None] * f_ab, axis=1)[:8]
    config = sf.SocialForceConfig(ped_model="elliptic1", anisotropy="fov")
    ours = _terms(_state(pos, vel, goals, speed, slots=None), _robot(robot_p, robot_v),
                  config).social
    assert np.abs(ref).max() > 0.1
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-4, atol=1e-5)


def test_reference_robot_policy_matches_pysocialforce_potential(psf):
    """The Social Force robot's "reference" policy (shine_sim.baselines.REFERENCE_POLICY:
    elliptic I, v0 = 5, sigma = 1.5, step 0.25 s, 200 degree field of view) against
    pysocialforce's PedPedPotential and FieldOfView at those parameters, with every agent's goal
    at position + velocity as the policy sets the pedestrians' (the robot is agent 0)."""
    from shine_sim.baselines import REFERENCE_POLICY

    module, _ = psf
    stateutils = module.utils.stateutils
    rng = np.random.default_rng(11)
    pos = np.vstack([[0.0, 0.0], np.stack([rng.uniform(1, 6, 5), rng.uniform(-2, 2, 5)], -1)])
    vel = np.vstack([[1.2, 0.1], np.stack([rng.uniform(-1.5, 1.5, 5), rng.uniform(-.4, .4, 5)],
                                          -1)])
    goals = pos + vel
    sim = _psf_sim(psf, pos, vel, goals)
    state = sim.peds.state
    potential = module.PedPedPotential(0.25, v0=5.0, sigma=1.5)
    r_ab, speeds = potential.r_ab(state), stateutils.speeds(state)
    e = stateutils.desired_directions(state)[0]
    h = 1e-6
    grad = np.stack([(potential.value_r_ab(r_ab + h * u, speeds, e)
                      - potential.value_r_ab(r_ab - h * u, speeds, e)) / (2 * h)
                     for u in np.eye(2)], axis=-1)
    f_ab = -grad
    w = module.fieldofview.FieldOfView(phi=100.0, out_of_view_factor=0.5)(e, -f_ab)
    ref = np.sum(w[..., None] * f_ab, axis=1)
    ours = _terms(_state(pos, vel, goals, np.ones(6), slots=None), NO_ROBOT,
                  REFERENCE_POLICY).social
    assert np.abs(ref).max() > 0.3
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-4, atol=1e-5)
