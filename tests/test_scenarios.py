"""shine_sim.scenarios: seeded, fixed-shape episode setups (docs/reference.md; paper Figs. 3-4).

- Determinism: a scenario is a function of its key only (bit for bit per execution mode; eager,
  jit and vmap agree to rounding, 1e-6 relative), and
  episode e of a seed is the same whatever the number of episodes drawn.
- Corridor constraints on 64 episodes: boxes, goals x = +-30 m at the start y, speeds in
  [0.5, 2.0], starts >= 2 m from the robot and from each other; odd crowds split ceil/floor.
- Crossflow: pedestrians from both sides cross y = 0 inside [3, 17] m, timed to meet the robot.
- Padding: masked slots stand far away; fixed scenarios pad to a common P and stack.
- Goal switches: the head-on pedestrian keeps its lane until the switch, then crosses the robot's
  line ahead of the robot's start; the crossing pedestrians keep their speeds and cross y = 0
  between the robot's start and goal.
- Groups: ids in consecutive slots (3 groups of 2-4, then up to 3 singles, then masked
  padding), one goal, speed and switch per group, neighbours 0.6-0.8 m apart (exactly abreast
  with v_depth 0), head-on and crossing groups as laid out, no overlapping starts (members
  >= 0.6 m, others >= 1.5 m, robot >= 2 m), cut groups walk alone, pad keeps the ids.
- Circle crossing: on the 4 m circle within the noise, goals the antipodes, 1 m/s from rest, no
  start within 0.6 m of another start, goal or the robot's start and goal; the DRL training
  world's placement; default counts and the layout.groups / layout.circle_crossing sections.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_sim import scenarios as sc
from shine_sim import social_force as sf
from shine_sim.env import make_scenarios

corridor = jax.jit(sc.corridor, static_argnums=(1, 2))


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _assert_tree_equal(a, b):
    jax.tree.map(np.testing.assert_array_equal, _np(a), _np(b))


def test_corridor_is_a_function_of_its_key():
    key = jax.random.PRNGKey(7)
    a = corridor(key, 12)
    _assert_tree_equal(a, corridor(key, 12))
    _assert_tree_equal(sc.corridor(key, 12), sc.corridor(key, 12))  # eager, too
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6), _np(a),
                 _np(sc.corridor(key, 12)))  # eager vs jit: equal up to rounding
    keys = sc.episode_keys(3, 4)
    batch = jax.jit(jax.vmap(lambda k: sc.corridor(k, 12)))(keys)
    for e in range(4):
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6),
                     _np(jax.tree.map(lambda x, e=e: x[e], batch)), _np(corridor(keys[e], 12)))
    assert not np.array_equal(batch.crowd.positions[0], batch.crowd.positions[1])


def test_episode_e_does_not_depend_on_the_number_of_episodes():
    np.testing.assert_array_equal(sc.episode_keys(5, 3), sc.episode_keys(5, 8)[:3])
    assert not np.array_equal(sc.episode_keys(5, 2), sc.episode_keys(6, 2))
    small = make_scenarios("corridor", seed=5, n_episodes=2, n_peds=6)
    large = make_scenarios("corridor", seed=5, n_episodes=5, n_peds=6)
    _assert_tree_equal(small, jax.tree.map(lambda x: x[:2], large))


def test_corridor_constraints():
    batch = _np(make_scenarios("corridor", seed=0, n_episodes=64, n_peds=12))
    c = batch.crowd
    pos, goals, speed = c.positions, c.goals, c.desired_speed
    assert pos.shape == (64, 12, 2) and c.mask.all()
    fwd, bwd = slice(0, 6), slice(6, 12)
    assert (pos[:, fwd, 0] >= 4).all() and (pos[:, fwd, 0] <= 12).all()
    assert (pos[:, bwd, 0] >= 20).all() and (pos[:, bwd, 0] <= 35).all()
    assert (np.abs(pos[..., 1]) <= 3).all()
    np.testing.assert_array_equal(goals[:, fwd, 0], 30.0)
    np.testing.assert_array_equal(goals[:, bwd, 0], -30.0)
    np.testing.assert_array_equal(goals[..., 1], pos[..., 1])
    assert (speed >= 0.5).all() and (speed <= 2.0).all()
    assert 1.3 < speed.mean() < 1.5 and 0.15 < speed.std() < 0.35
    # Start walking at the desired speed along +-x.
    np.testing.assert_allclose(np.linalg.norm(c.velocities, axis=-1), speed, rtol=1e-5)
    assert (c.velocities[:, fwd, 0] > 0).all() and (c.velocities[:, bwd, 0] < 0).all()
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + 1e3 * np.eye(12)
    assert d.min() >= 2.0
    assert np.linalg.norm(pos - batch.robot_start[:, None, :2], axis=-1).min() >= 2.0
    np.testing.assert_array_equal(batch.robot_start, np.zeros((64, 3)))
    assert batch.use_success_x.all() and (batch.success_x == 25.0).all()
    assert batch.walls == sf.CORRIDOR_WALLS
    assert (batch.switch_times >= sc.NEVER).all()

    odd = _np(corridor(jax.random.PRNGKey(1), 5))
    assert ((odd.crowd.goals[:, 0] > 0).sum(), (odd.crowd.goals[:, 0] < 0).sum()) == (3, 2)


def test_crossflow_constraints():
    cfg = sc.CrossflowConfig()
    batch = _np(make_scenarios("crossflow", seed=0, n_episodes=64, n_peds=12))
    c = batch.crowd
    pos, goals, vel, speed = c.positions, c.goals, c.velocities, c.desired_speed
    assert pos.shape == (64, 12, 2) and c.mask.all() and batch.walls == ()
    # Even slots come from the robot's right walking +y, odd ones from its left walking -y.
    assert (pos[:, 0::2, 1] < 0).all() and (vel[:, 0::2, 1] > 0).all()
    assert (pos[:, 1::2, 1] > 0).all() and (vel[:, 1::2, 1] < 0).all()
    # Straight lines from start to goal cross y = 0 inside cross_x, at most 25 degrees off.
    d = goals - pos
    x_cross = pos[..., 0] - pos[..., 1] * d[..., 0] / d[..., 1]
    assert (x_cross >= cfg.cross_x[0] - 1e-3).all() and (x_cross <= cfg.cross_x[1] + 1e-3).all()
    assert (np.abs(np.arctan2(d[..., 0], np.abs(d[..., 1]))) <= cfg.max_angle + 1e-5).all()
    # Timed to meet the robot: at the desired speed they reach y = 0 about when it reaches x_cross.
    t_cross = np.abs(pos[..., 1]) / np.abs(vel[..., 1])
    lag = t_cross - x_cross / cfg.robot_speed
    assert (lag >= -cfg.time_jitter - 1e-3).all() and (lag <= cfg.time_jitter + 1e-3).all()
    assert (speed >= 0.5).all() and (speed <= 2.0).all()
    dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + 1e3 * np.eye(12)
    assert dist.min() >= 2.0 and np.linalg.norm(pos, axis=-1).min() >= 2.0
    assert batch.use_success_x.all() and (batch.success_x == cfg.success_x).all()
    again = _np(make_scenarios("crossflow", seed=0, n_episodes=2, n_peds=12))
    _assert_tree_equal(again, jax.tree.map(lambda x: x[:2], batch))


def test_padding_and_common_slots():
    fixed = [sc.SCENARIOS[name](jax.random.PRNGKey(0), 12) for name in ("head_on", "crossing")]
    padded = [sc.pad(s, 4, 2) for s in fixed]
    for s, orig in zip(padded, fixed, strict=True):
        p = orig.n_slots
        assert s.n_slots == 4 and s.switch_times.shape == (4, 2)
        assert s.crowd.mask[:p].all() and not s.crowd.mask[p:].any()
        assert (np.linalg.norm(np.asarray(s.crowd.positions[p:]), axis=-1) > 500).all()
        assert (s.switch_times[:, 1] >= sc.NEVER).all()
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(s))
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *padded)
    assert stacked.crowd.positions.shape == (2, 4, 2)
    batch = sc.pad(make_scenarios("corridor", 0, 3, 2), 5)
    assert batch.crowd.mask.shape == (3, 5) and int(batch.crowd.mask.sum()) == 6
    with pytest.raises(ValueError):
        sc.pad(fixed[1], 1)


def _crowd_only(scenario: sc.Scenario, n_steps: int) -> np.ndarray:
    """Pedestrian positions (n_steps + 1, P, 2) without a robot, goal switches applied."""
    cfg = scenario.social_force_config()

    def body(crowd, t):
        crowd = crowd.replace(goals=sc.apply_goal_switches(scenario, crowd.goals, t * 0.05))
        crowd = sf.step(crowd, None, None, cfg)
        return crowd, crowd.positions

    _, traj = jax.jit(lambda c: jax.lax.scan(body, c, jnp.arange(n_steps)))(scenario.crowd)
    return np.concatenate([np.asarray(scenario.crowd.positions)[None], np.asarray(traj)])


def test_head_on_pedestrian_switches_side():
    s = sc.head_on_switch()
    assert s.n_slots == 1 and not s.use_success_x
    switch_step = round(float(s.switch_times[0, 0]) / 0.05)
    g = sc.apply_goal_switches(s, s.crowd.goals, (switch_step - 1) * 0.05)
    np.testing.assert_array_equal(g, s.crowd.goals)
    g = sc.apply_goal_switches(s, s.crowd.goals, switch_step * 0.05)
    np.testing.assert_array_equal(g, s.switch_goals[:, 0])
    y = _crowd_only(s, 160)[:, 0]
    np.testing.assert_allclose(y[: switch_step + 1, 1], 0.3, atol=1e-6)  # its lane until then
    crossed = int(np.argmax(y[:, 1] < 0.0))
    assert crossed > switch_step and y[crossed, 0] > 4.0  # other side, well ahead of x = 0
    assert y[-1, 1] < -0.5


def test_crossing_fast_and_slow():
    s = sc.crossing_fast_slow()
    np.testing.assert_allclose(s.crowd.desired_speed, [1.8, 0.8])
    traj = _crowd_only(s, 200)
    speed = np.linalg.norm(np.diff(traj, axis=0), axis=-1) / 0.05
    np.testing.assert_allclose(speed.mean(0), [1.8, 0.8], rtol=0.02)
    for p in range(2):
        k = int(np.argmax(np.sign(traj[:, p, 1]) != np.sign(traj[0, p, 1])))
        assert k > 0 and 0.0 < traj[k, p, 0] < float(s.goal[0])


def test_layouts_are_in_the_config_tree():
    """layout.corridor.* / layout.crossflow.* reach the generated episodes; the default layout
    draws the episodes it drew before it was a config section; a bad layout is one line."""
    import dataclasses

    import jax
    import numpy as np

    from shine_cli import config
    from shine_jax.overrides import ConfigError
    from shine_sim import env
    from shine_sim.scenarios import SCENARIOS, episode_keys

    plain = env.make_scenarios("corridor", 3, 4, 6)
    direct = jax.jit(jax.vmap(lambda k: SCENARIOS["corridor"](k, 6)))(episode_keys(3, 4))
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(direct), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    tree = config.resolve_tree(config.bench_base(), assignments=[
        "layout.corridor.success_x=20", "layout.corridor.speed_range=1.0,1.0",
        "layout.crossflow.goal=30,0"])
    corridor = env.make_scenarios("corridor", 3, 4, 6, layout=tree.layout)
    assert np.all(np.asarray(corridor.success_x) == 20.0)
    np.testing.assert_allclose(np.asarray(corridor.crowd.desired_speed), 1.0)
    np.testing.assert_array_equal(np.asarray(corridor.crowd.positions),
                                  np.asarray(plain.crowd.positions))  # same draw otherwise
    crossflow = env.make_scenarios("crossflow", 0, 2, 4, layout=tree.layout)
    np.testing.assert_array_equal(np.asarray(crossflow.goal), [[30.0, 0.0]] * 2)
    assert dataclasses.replace(tree.layout).corridor.walls == plain.walls
    with pytest.raises(ConfigError) as e:
        config.resolve_tree(config.bench_base(), assignments=["layout.corridor.start_y=3,-3"])
    assert "start_y" in str(e.value) and "\n" not in str(e.value)


# -- groups and circle crossing ----------------------------------------------------------------

groups = jax.jit(sc.groups, static_argnums=(1, 2))


def _units(crowd):
    """Per episode and slot a unit id: the group id, or a distinct id per single (E, P)."""
    p = crowd.group.shape[-1]
    return np.where(crowd.group >= 0, crowd.group, 100 + np.arange(p))


def test_groups_layout():
    cfg = sc.GroupsConfig()
    batch = _np(make_scenarios("groups", seed=0, n_episodes=64, n_peds=12))
    c = batch.crowd
    assert c.positions.shape == (64, 12, 2) and c.group.dtype == np.int32
    assert batch.walls == sf.CORRIDOR_WALLS and batch.use_success_x.all()
    assert (batch.success_x == 25.0).all()
    for e in range(64):
        gid, mask = c.group[e], c.mask[e]
        n_present = int(mask.sum())
        assert mask[:n_present].all() and not mask[n_present:].any()  # padding at the end
        sizes = [int((gid == g).sum()) for g in range(cfg.n_groups)]
        assert all(2 <= n <= 4 for n in sizes)  # 3 groups of 2-4 always fit 12 slots
        # members in consecutive slots, groups first, then the singles (up to 3), then padding
        np.testing.assert_array_equal(gid[: sum(sizes)], np.repeat(np.arange(3), sizes))
        assert n_present == min(12, sum(sizes) + cfg.n_singles)
        assert (gid[sum(sizes):] == -1).all()
        for g in range(cfg.n_groups):
            m = gid == g
            # one goal, one speed, one switch per group
            assert (c.goals[e, m] == c.goals[e, m][0]).all()
            assert (c.desired_speed[e, m] == c.desired_speed[e, m][0]).all()
            assert (batch.switch_times[e, m] == batch.switch_times[e, m][0]).all()
            # neighbours 0.6-0.8 m apart abreast, inner members at most 0.3 m back (V)
            p = c.positions[e, m]
            step = np.linalg.norm(np.diff(p, axis=0), axis=-1)
            assert (step >= 0.6 - 1e-4).all() and (step <= np.hypot(0.8, 0.3) + 1e-4).all()
            if g % 2 == 0:  # head-on: walking -x to x = -30
                assert (c.velocities[e, m, 0] < 0).all() and (c.goals[e, m, 0] == -30.0).all()
                assert (batch.switch_times[e, m] >= sc.NEVER).all()
            else:  # across: to the far side, then along it to x = -30
                vy = c.velocities[e, m, 1]
                assert (np.abs(vy) > 0.05).all() and len(np.unique(np.sign(vy))) == 1
                assert np.sign(c.positions[e, m, 1]).tolist() == (-np.sign(vy)).tolist()
                assert (batch.switch_times[e, m] < 30.0).all()
                assert (batch.switch_goals[e, m, 0, 0] == -30.0).all()
                assert np.sign(batch.switch_goals[e, m, 0, 1][0]) == np.sign(vy[0])
        np.testing.assert_allclose(np.linalg.norm(c.velocities[e, mask], axis=-1),
                                   c.desired_speed[e, mask], rtol=1e-5)
    present = c.mask
    assert (np.abs(c.positions[..., 1])[present] <= 3.0 + 1e-5).all()
    assert (np.linalg.norm(c.positions, axis=-1)[present] >= cfg.robot_separation).all()
    # no overlapping starts: members >= 0.6 m apart, other groups and singles >= 1.5 m
    units = _units(c)
    d = np.linalg.norm(c.positions[:, :, None] - c.positions[:, None], axis=-1)
    both = present[:, :, None] & present[:, None] & ~np.eye(12, dtype=bool)
    same = units[:, :, None] == units[:, None]
    assert d[both & same].min() >= 0.6 - 1e-4 and d[both & ~same].min() >= 1.5
    assert (np.linalg.norm(c.positions[~present], axis=-1) > 500).all()
    assert (c.velocities[~present] == 0).all() and (c.group[~present] == -1).all()
    # crossings: the straight line of an odd group's centre meets y = 0 at x >= 3, ahead
    odd = (c.group == 1)
    centre = np.stack([(c.positions[e, odd[e]]).mean(0) for e in range(64)])
    goal = np.stack([c.goals[e, odd[e]][0] for e in range(64)])
    d = goal - centre
    x_cross = centre[:, 0] - centre[:, 1] * d[:, 0] / d[:, 1]
    assert (x_cross >= 3.0 - 0.05).all()
    angle = np.arctan2(-d[:, 0], np.abs(d[:, 1]))  # off the perpendicular, toward -x
    assert angle.min() > -0.05 and angle.max() < 1.25 and angle.max() > 0.8


def test_groups_abreast_spacing_and_slots():
    """v_depth (0, 0): head-on members stand exactly abreast (same x), equally spaced in
    [0.6, 0.8] m. Fewer slots cut the last groups (a group cut to one member walks alone: id
    -1); pad keeps the ids and pads with -1."""
    key = jax.random.PRNGKey(3)
    abreast = groups(key, 12, sc.GroupsConfig(v_depth=(0.0, 0.0)))
    c = _np(abreast.crowd)
    for g in (0, 2):
        p = c.positions[c.group == g]
        np.testing.assert_array_equal(p[:, 0], p[0, 0])
        gaps = np.diff(p[:, 1])
        np.testing.assert_allclose(gaps, gaps[0], atol=1e-5)
        assert 0.6 - 1e-6 <= abs(gaps[0]) <= 0.8 + 1e-6
    # the group sizes do not depend on v_depth: the same draw in 5 slots
    sizes = [int((c.group == g).sum()) for g in range(3)]
    small = _np(groups(key, 5).crowd)
    expected = np.concatenate([np.full(n, g) for g, n in enumerate(sizes)] + [[-1] * 3])[:5]
    expected[[(expected == g).sum() == 1 for g in expected]] = -1
    assert small.mask.all()
    np.testing.assert_array_equal(small.group, expected)
    padded = sc.pad(abreast, 15)
    np.testing.assert_array_equal(padded.crowd.group[:12], abreast.crowd.group)
    assert (np.asarray(padded.crowd.group[12:]) == -1).all()
    assert sc.pad(sc.crossing_fast_slow(), 4).crowd.group is None


def test_circle_crossing_layout():
    from shine_sim import circle_crossing as world

    batch = _np(make_scenarios("circle_crossing", seed=0, n_episodes=64, n_peds=10))
    c = batch.crowd
    assert c.positions.shape == (64, 10, 2) and c.mask.all() and c.group is None
    np.testing.assert_array_equal(batch.robot_start, [[0.0, -4.0, np.float32(np.pi / 2)]] * 64)
    np.testing.assert_array_equal(batch.goal, [[0.0, 4.0]] * 64)
    assert not batch.use_success_x.any() and (batch.goal_radius == np.float32(0.3)).all()
    assert batch.walls == ()
    # on the 4 m circle with +-0.5 m per coordinate, walking to the antipode at 1 m/s from rest
    r = np.linalg.norm(c.positions, axis=-1)
    assert r.min() >= 4.0 - 0.5 * np.sqrt(2) and r.max() <= 4.0 + 0.5 * np.sqrt(2)
    assert r.min() < 3.6 and r.max() > 4.4  # the noise is there
    np.testing.assert_array_equal(c.goals, -c.positions)
    assert (c.desired_speed == 1.0).all() and (c.velocities == 0.0).all()
    # no start within 0.3 + 0.3 + 0.2 m of another's start or goal, or of the robot's start and
    # goal (CrowdNav's rule; 64 candidates leave a crowded draw its best one: rare at 10 humans)
    p = c.positions
    eye = 1e3 * np.eye(10)
    assert (np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + eye).min() >= 0.8
    assert (np.linalg.norm(p[:, :, None] + p[:, None], axis=-1) + eye).min() >= 0.8
    robot = np.array([[0.0, -4.0], [0.0, 4.0]])
    assert np.linalg.norm(p[:, :, None] - robot, axis=-1).min() >= 0.8
    # the DRL training world's placement
    key = sc.episode_keys(0, 1)[0]
    ref = world.reset(key, world.CircleCrossingConfig()).crowd
    np.testing.assert_array_equal(c.positions[0], np.asarray(ref.positions))


def test_new_families_are_functions_of_their_key():
    """Bit for bit per execution mode; make_scenarios' episode e is the generator on episode e's
    key (jit vs vmap: equal up to rounding)."""
    for name, n in (("groups", 12), ("circle_crossing", 10)):
        make = groups if name == "groups" else jax.jit(sc.circle_crossing, static_argnums=1)
        keys = sc.episode_keys(0, 3)
        _assert_tree_equal(make(keys[1], n), make(keys[1], n))
        batch = _np(make_scenarios(name, seed=0, n_episodes=64, n_peds=n))  # as the tests above
        for e in range(3):
            jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6),
                         _np(jax.tree.map(lambda x, e=e: x[e], batch)), _np(make(keys[e], n)))
        assert not np.array_equal(batch.crowd.positions[0], batch.crowd.positions[1])


def test_default_counts_and_layout_sections():
    import inspect

    from shine_cli import config
    from shine_jax.overrides import ConfigError

    assert set(sc.DEFAULT_N_PEDS) == set(sc.SCENARIOS)
    for name, n in sc.DEFAULT_N_PEDS.items():
        default = inspect.signature(sc.SCENARIOS[name]).parameters["n_peds"].default
        assert default == n, name
    assert sc.DEFAULT_N_PEDS["circle_crossing"] == 10 and sc.DEFAULT_N_PEDS["groups"] == 12
    tree = config.resolve_tree(config.bench_base(), assignments=[
        "layout.groups.n_singles=0", "layout.groups.group_size=2,2",
        "layout.circle_crossing.goal_radius=0.5", "layout.circle_crossing.start_at_rest=false"])
    g = make_scenarios("groups", 0, 2, 12, layout=tree.layout)
    assert np.asarray(g.crowd.mask).sum(axis=1).tolist() == [6, 6]
    cc = make_scenarios("circle_crossing", 0, 2, 10, layout=tree.layout)
    assert np.all(np.asarray(cc.goal_radius) == 0.5)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(cc.crowd.velocities), axis=-1), 1.0,
                               rtol=1e-5)
    for bad in ("layout.groups.group_size=1,3", "layout.groups.spacing=0.8,0.6",
                "layout.circle_crossing.circle_radius=0"):
        with pytest.raises(ConfigError) as e:
            config.resolve_tree(config.bench_base(), assignments=[bad])
        assert "\n" not in str(e.value)
