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
- Groups (group_model="moussaid"): hand-computed pairs side by side (coherence and repulsion
  along the line between them, pysocialforce's zero-distance coherence too), the gaze force of a
  member ahead of its group's centre and of one behind it, zero for singletons and masked
  members, finite for coincident members (forces and gradients), vmap; against pysocialforce's
  GroupCoherenceForceAlt, GroupRepulsiveForce and GroupGazeForceAlt one by one (max abs
  difference < 1e-5, float32 vs float64) and its full simulator with groups over 20 steps
  (1e-4 m).
"""

from __future__ import annotations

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
    from benchmarks.group_agreement import import_pysocialforce

    module = import_pysocialforce()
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


# ---------------------------------------------------------------------------------------------
# groups (Moussaid et al. 2010 as pysocialforce's simulator has them)

GROUPS = sf.SocialForceConfig(group_model="moussaid")


def _grouped(pos, vel, goals, group, mask=None, slots: int | None = P) -> sf.CrowdState:
    """_state with group ids (padding: -1)."""
    s = _state(pos, vel, goals, np.ones(len(pos)), mask, slots)
    gid = np.full(s.mask.shape[0], -1, np.int32)
    gid[: len(group)] = group
    return s.replace(group=jnp.asarray(gid))


def test_group_pair_side_by_side_coherence_and_repulsion():
    """Two pairs walking +x abreast, 0.4 m and 0.8 m apart (n = 2: threshold (n - 1) / 2 = 0.5 m).

    0.4 m: the centre is 0.2 m away, coherence (tanh(0.2 - 0.5) + 1) / 2 x 0.2 = 0.0708687 toward
    the partner, repulsion 0.4 away from it (0.4 <= 0.55): net 0.3291313 apart. 0.8 m: coherence
    (tanh(0.4 - 0.5) + 1) / 2 x 0.4 = 0.1800664 toward the partner, no repulsion (0.8 > 0.55).
    The gaze term is zero: the partner is abeam (e . (o - r) = 0).
    """
    pos = [[0.0, 0.0], [0.0, 0.4], [20.0, 0.0], [20.0, 0.8]]
    goals = [[10.0, 0.0], [10.0, 0.4], [30.0, 0.0], [30.0, 0.8]]
    s = _grouped(pos, [[1.0, 0.0]] * 4, goals, [0, 0, 1, 1])
    g = np.asarray(_terms(s, NO_ROBOT, GROUPS).group)
    near = 0.5 * (np.tanh(0.2 - 0.5) + 1.0) * 0.2 - 0.4
    far = 0.5 * (np.tanh(0.4 - 0.5) + 1.0) * 0.4
    assert abs(near + 0.3291313) < 1e-6 and abs(far - 0.1800664) < 1e-6  # the numbers above
    expected = np.zeros((P, 2))
    expected[:4, 1] = [near, -near, far, -far]
    np.testing.assert_allclose(g, expected, atol=2e-6)
    # pysocialforce 1.1.2's coherence: tanh at distance 0, gain (tanh(-0.5) + 1) / 2 = 0.2689414
    quirk = sf.SocialForceConfig(group_model="moussaid", group_coherence_distance=False)
    g = np.asarray(_terms(s, NO_ROBOT, quirk).group)
    np.testing.assert_allclose(g[:4, 1], [0.0537883 - 0.4, 0.4 - 0.0537883, 0.1075766,
                                          -0.1075766], atol=2e-6)
    # The default ("auto") applies them to a crowd with group ids; "none" never does.
    assert np.any(np.asarray(_terms(s, NO_ROBOT, DEFAULT).group) != 0.0)
    for config in (sf.SocialForceConfig(group_model="none"),
                   sf.SocialForceConfig.pysocialforce(group_model="none")):
        assert np.all(np.asarray(_terms(s, NO_ROBOT, config).group) == 0.0)


def test_group_gaze_slows_the_member_ahead():
    """Gaze alone (k_c = k_r = 0): a walks +x toward (5, 0), 5 m away; the others' centre is at
    ((-1, 2) + (-3, 0)) / 2 = (-2, 1), behind it: e . (o - r) = -2, force -2 / 5 = -0.4 m/s^2
    along +x. With k_g = 2.5 it is -1.0. The member at (-3, 0) (goal (5, 0), 8 m) sees the others'
    centre at (-0.5, 1) - (-3, 0) = (2.5, 1) ahead: +2.5 / 8 = +0.3125."""
    pos = [[0.0, 0.0], [-1.0, 2.0], [-3.0, 0.0]]
    goals = [[5.0, 0.0], [5.0, 2.0], [5.0, 0.0]]
    s = _grouped(pos, [[1.0, 0.0]] * 3, goals, [4, 4, 4])
    gaze_only = sf.SocialForceConfig(group_model="moussaid", group_coherence=0.0,
                                     group_repulsion=0.0)
    g = np.asarray(_terms(s, NO_ROBOT, gaze_only).group)
    np.testing.assert_allclose(g[0], [-0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(g[2], [0.3125, 0.0], atol=1e-6)
    import dataclasses

    doubled = dataclasses.replace(gaze_only, group_gaze=2.5)
    np.testing.assert_allclose(np.asarray(_terms(s, NO_ROBOT, doubled).group)[0], [-1.0, 0.0],
                               atol=1e-6)


def test_singletons_and_masked_members_feel_no_group_force():
    """A pedestrian alone (-1) beside a pair, a group whose other member is masked, and the
    masked one itself: zero group force; the masked member exerts none on the pair either."""
    pos = [[0.0, 0.0], [0.0, 0.4], [0.0, -0.3], [5.0, 0.0], [5.0, 0.3]]
    goals = [[10.0, 0.0], [10.0, 0.4], [10.0, -0.3], [15.0, 0.0], [15.0, 0.3]]
    mask = [True, True, True, True, False]
    s = _grouped(pos, [[1.0, 0.0]] * 5, goals, [0, 0, -1, 1, 1], mask)
    g = np.asarray(_terms(s, NO_ROBOT, GROUPS).group)
    assert np.all(g[2:] == 0.0)  # the single, the lone member of group 1, the masked member
    assert np.abs(g[:2]).max() > 0.3
    # the same pair without the others: the same force
    pair = _grouped(pos[:2], [[1.0, 0.0]] * 2, goals[:2], [0, 0])
    np.testing.assert_allclose(g[:2], np.asarray(_terms(pair, NO_ROBOT, GROUPS).group)[:2],
                               atol=1e-7)


def test_group_term_is_in_the_total_and_the_step():
    pos, vel, goals, speed, mask = _crowd(8, n_masked=1)
    s = _state(pos, vel, goals, speed, mask).replace(
        group=jnp.asarray([0, 0, 0, 1, 1, 1], jnp.int32))
    s = s.replace(positions=s.positions.at[1].set(s.positions[0] + 0.5))  # a close pair
    off = sf.SocialForceConfig(group_model="none")
    plain, grouped = _terms(s, NO_ROBOT, off), _terms(s, NO_ROBOT, GROUPS)
    np.testing.assert_array_equal(np.asarray(grouped.social), np.asarray(plain.social))
    np.testing.assert_allclose(np.asarray(grouped.total),
                               np.asarray(plain.total) + np.asarray(grouped.group), atol=1e-6)
    assert np.abs(np.asarray(grouped.group)).max() > 0.1
    dv = np.asarray(_step(s, NO_ROBOT, GROUPS).velocities - _step(s, NO_ROBOT, off).velocities)
    np.testing.assert_allclose(dv[mask], 0.05 * np.asarray(grouped.group)[mask], atol=1e-5)


def test_coincident_members_are_finite():
    """Two members on the same spot (no direction between them) and one on its goal."""
    pos = [[1.0, 0.0], [1.0, 0.0], [1.0, 0.2]]
    goals = [[5.0, 0.0], [5.0, 0.0], [1.0, 0.2]]
    s = _grouped(pos, [[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]], goals, [2, 2, 2])
    g = np.asarray(_terms(s, NO_ROBOT, GROUPS).group)
    # n = 3 (threshold 1 m). Members 0 and 1: centre (0, 0.2 / 3) away, repulsion 0.2 from the
    # third (none from each other: no direction), gaze 0 (the others' centre is abeam). The
    # third, on its goal: centre (0, -0.4 / 3), repulsion 0.2 + 0.2, no gaze.
    soft = lambda d: 0.5 * (np.tanh(d - 1.0) + 1.0)
    low = soft(0.2 / 3) * 0.2 / 3 - 0.2
    np.testing.assert_allclose(g[:3], [[0.0, low], [0.0, low],
                                       [0.0, 0.4 - soft(0.4 / 3) * 0.4 / 3]], atol=2e-6)
    speed_sum = lambda p: jnp.sum(sf.step(s.replace(positions=p), None, None, GROUPS).velocities)
    grad = jax.jit(jax.grad(speed_sum))(s.positions)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_groups_vmap_over_episodes_equals_single_runs():
    states = [_state(*_crowd(20 + k)).replace(group=jnp.asarray(ids, jnp.int32))
              for k, ids in enumerate(([0, 0, 1, 1, 1, -1], [-1, 3, 3, -1, 5, 5]))]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    run = lambda st: sf.rollout(st, None, None, config=GROUPS, n_steps=20)
    _, traj_b = jax.jit(jax.vmap(run))(batch)
    for k, st in enumerate(states):
        _, traj = rollout(st, None, None, config=GROUPS, n_steps=20)
        np.testing.assert_allclose(np.asarray(traj_b[k]), np.asarray(traj), atol=1e-5)


PSF_GROUP_IDS = [0, 0, 0, 1, 1, 2, 2, 2, 2, -1]


def _group_crowd(seed: int):
    """Ten pedestrians: groups of 3, 2 and 4 (members within about 1 m) and a single."""
    rng = np.random.default_rng(seed)
    gid = np.asarray(PSF_GROUP_IDS)
    centre = np.stack([rng.uniform(0, 8, 4), rng.uniform(-2.5, 2.5, 4)], -1)
    pos = centre[np.where(gid < 0, 3, gid)] + rng.uniform(-0.5, 0.5, (10, 2))
    direction = np.where(rng.random(4) < 0.5, 1.0, -1.0)[np.where(gid < 0, 3, gid)]
    vel = np.stack([direction * rng.uniform(0.6, 1.4, 10), rng.uniform(-0.3, 0.3, 10)], -1)
    goals = np.stack([direction * 12.0 + rng.uniform(-1, 1, 10), rng.uniform(-3, 3, 10)], -1)
    return pos, vel, goals


@pytest.fixture(scope="module")
def psf_groups(psf, tmp_path_factory):
    """pysocialforce with its group forces on (enable_group = true; the rest as PSF_TOML)."""
    module, _ = psf
    config_file = tmp_path_factory.mktemp("pysocialforce_groups") / "config.toml"
    config_file.write_text(PSF_TOML.replace("enable_group = false", "enable_group = true"))
    return module, str(config_file)


def _psf_groups(ids):
    return [list(np.flatnonzero(np.asarray(ids) == g)) for g in sorted(set(ids) - {-1})]


@pytest.mark.parametrize("seed", [0, 1])
def test_group_forces_match_pysocialforce(psf_groups, seed):
    """Each of the three group forces alone (the others' factors 0) against pysocialforce's
    GroupCoherenceForceAlt, GroupRepulsiveForce and GroupGazeForceAlt, float32 vs float64."""
    module, config_file = psf_groups
    pos, vel, goals = _group_crowd(seed)
    sim = module.Simulator(np.hstack([pos, vel, goals]), groups=_psf_groups(PSF_GROUP_IDS),
                           obstacles=WALLS_PSF, config_file=config_file)
    names = [type(f).__name__ for f in sim.forces[3:]]
    assert names == ["GroupCoherenceForceAlt", "GroupRepulsiveForce", "GroupGazeForceAlt"]
    refs = [f.get_force() for f in sim.forces[3:]]
    state = _grouped(pos, vel, goals, PSF_GROUP_IDS, slots=None)
    import dataclasses

    base = sf.SocialForceConfig.pysocialforce(group_model="moussaid")
    for k, ref in enumerate(refs):
        factors = dict(group_coherence=0.0, group_repulsion=0.0, group_gaze=0.0)
        factors[("group_coherence", "group_repulsion", "group_gaze")[k]] = 1.0
        ours = np.asarray(_terms(state, NO_ROBOT, dataclasses.replace(base, **factors)).group)
        assert np.abs(ref).max() > 0.02, names[k]  # every term acts on this crowd
        assert np.abs(ours - ref).max() < 1e-5, names[k]
    full = np.asarray(_terms(state, NO_ROBOT, base).group)
    assert np.abs(full - sum(refs)).max() < 1e-5
    assert np.all(full[-1] == 0.0)  # the single


def test_group_trajectory_matches_pysocialforce(psf_groups):
    """pysocialforce's full simulator with groups vs the preset with group_model = "moussaid":
    20 steps of 0.05 s, 1e-4 m."""
    module, config_file = psf_groups
    pos, vel, goals = _group_crowd(3)
    sim = module.Simulator(np.hstack([pos, vel, goals]), groups=_psf_groups(PSF_GROUP_IDS),
                           obstacles=WALLS_PSF, config_file=config_file).step(20)
    ref = sim.get_states()[0][:, :, :2]
    speed = 1.3 * np.linalg.norm(vel, axis=-1)
    state = _grouped(pos, vel, goals, PSF_GROUP_IDS, slots=None).replace(
        desired_speed=jnp.asarray(speed, jnp.float32))
    config = sf.SocialForceConfig.pysocialforce(group_model="moussaid")
    _, traj = rollout(state, None, None, config=config, n_steps=20)
    np.testing.assert_allclose(np.asarray(traj), ref, atol=1e-4)
    _, ungrouped = rollout(state, None, None,
                           config=sf.SocialForceConfig.pysocialforce(group_model="none"),
                           n_steps=20)
    assert np.abs(np.asarray(ungrouped) - ref).max() > 1e-2  # the groups made a difference
