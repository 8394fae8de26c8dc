"""Guidance planner (shine_jax.guidance): classes found, path validity, bad input, determinism.

All planner calls share one config and one padded shape (M = 8 obstacles, G = 3 goals), so the
planner compiles once batched and once unbatched; many keys are planned in one vmapped call.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import costs, guidance
from shine_jax.guidance import GuidanceConfig
from shine_jax.homology import h_signature

CFG = GuidanceConfig()
N, DT = CFG.horizon_steps, CFG.dt
T = np.arange(N + 1) * DT
M, G = 8, 3
FIELDS = ("start", "start_velocity", "goals", "goal_costs", "obstacles", "obstacle_radii",
          "obstacle_mask")


def _plan(key, start, start_velocity, goals, goal_costs, obstacles, radii, mask):
    return guidance.plan(key, start=start, start_velocity=start_velocity, goals=goals,
                         goal_costs=goal_costs, obstacles=obstacles, obstacle_radii=radii,
                         config=CFG, obstacle_mask=mask)


plan_one = jax.jit(_plan)
plan_many = jax.jit(jax.vmap(_plan))
h_many = jax.jit(h_signature)


def walker(p0, v):
    """Positions (N+1, 2) of a pedestrian at constant velocity v from p0."""
    return np.asarray(p0, float) + np.asarray(v, float) * T[:, None]


def make_scene(peds=(), radius=0.3, goal=(6.0, 0.0), start=(0.0, 0.0), v0=(1.0, 0.0)):
    """A scene dict padded to M obstacles (masked) and G goals (the goal, +-0.5 m lateral)."""
    obstacles = np.zeros((M, N + 1, 2), np.float32)
    mask = np.zeros(M, bool)
    for i, p in enumerate(peds):
        obstacles[i], mask[i] = p, True
    goal = np.asarray(goal, np.float32)
    return {
        "start": np.asarray(start, np.float32),
        "start_velocity": np.asarray(v0, np.float32),
        "goals": (goal + np.array([[0, 0], [0, 0.5], [0, -0.5]])).astype(np.float32),
        "goal_costs": np.array([0.0, 0.5, 0.5], np.float32),
        "obstacles": obstacles,
        "obstacle_radii": np.full(M, radius, np.float32),
        "obstacle_mask": mask,
    }


def stack(scenes):
    return {f: np.stack([s[f] for s in scenes]) for f in FIELDS}


BATCH = 100  # every batched call has this size (padded), so plan_many compiles once


def run_many(keys, scenes):
    """Plan each (key, scene) pair in one vmapped call; returns numpy results."""
    n = len(scenes)
    assert 0 < n <= BATCH
    keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], BATCH - n, axis=0)])
    batch = stack(list(scenes) + [scenes[-1]] * (BATCH - n))
    res = plan_many(keys, *(jnp.asarray(batch[f]) for f in FIELDS))
    take = lambda x: np.asarray(x)[:n]
    return jax.tree_util.tree_map(take, res), {f: v[:n] for f, v in batch.items()}


def run_keys(scene, n_keys, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n_keys)
    return run_many(keys, [scene] * n_keys)


HEAD_ON = make_scene([walker((6.0, 0.1), (-1.0, 0.0))])
CROSSING = make_scene([walker((1.7, -2.2), (0.0, 1.0)), walker((3.3, 3.8), (0.0, -1.0))],
                      goal=(5.0, 0.0))


def assert_valid_results(res, batch):
    """Every returned path obeys the contract; unused slots are finite copies of the start."""
    for leaf in jax.tree_util.tree_leaves(res):
        assert np.all(np.isfinite(leaf))
    valid, paths = res.valid, res.paths
    start = batch["start"][:, None, None]
    goal = np.take_along_axis(batch["goals"], res.goal_index[..., None], axis=1)  # (B, K, 2)
    np.testing.assert_allclose(np.where(valid[..., None], paths[:, :, 0], 0),
                               np.where(valid[..., None], batch["start"][:, None], 0), atol=1e-5)
    np.testing.assert_allclose(np.where(valid[..., None], paths[:, :, -1], 0),
                               np.where(valid[..., None], goal, 0), atol=1e-4)
    assert np.all(np.where(valid[..., None, None], 0, paths - start) == 0)
    # Collision-free at every step against every unmasked obstacle.
    dist = np.linalg.norm(paths[:, :, None] - batch["obstacles"][:, None], axis=-1)  # (B,K,M,N+1)
    reach = (batch["obstacle_radii"] + CFG.robot_radius)[:, None, :, None]
    hit = (dist < reach - 1e-5) & batch["obstacle_mask"][:, None, :, None]
    assert not np.any(hit & valid[..., None, None])
    speed = np.linalg.norm(np.diff(paths, axis=2), axis=-1) / DT
    assert np.all(np.where(valid[..., None], speed, 0) <= CFG.max_velocity * (1 + 1e-3))
    # h is h_signature of each path (masked obstacles zeroed); classes are distinct.
    h = np.asarray(h_many(jnp.asarray(paths), jnp.asarray(batch["obstacles"][:, None])))
    h = h * batch["obstacle_mask"][:, None]
    np.testing.assert_array_equal(np.where(valid[..., None], h, 0), res.h)
    for b in range(valid.shape[0]):
        rows = [tuple(r) for r in res.h[b][valid[b]]]
        assert len(set(rows)) == len(rows)
    assert np.all(res.n_valid == valid.sum(-1))
    np.testing.assert_allclose(res.length, np.where(valid, np.sum(
        np.linalg.norm(np.diff(paths, axis=2), axis=-1), -1), 0), rtol=1e-4, atol=1e-4)
    assert np.all(res.acceleration >= 0)


# --- classes found -------------------------------------------------------------------------------


def test_head_on_yields_both_sides():
    res, batch = run_keys(HEAD_ON, 100)
    assert_valid_results(res, batch)
    sides = [len({float(h) for h in res.h[b, res.valid[b], 0]}) for b in range(100)]
    assert np.mean(np.array(sides) >= 2) >= 0.95


def test_two_crossing_pedestrians_yield_all_four_classes():
    """Before or after each of two crossing pedestrians: four classes, found at the default
    budget thanks to the seed samples beside the wires (uniform samples alone: about half)."""
    res, batch = run_keys(CROSSING, 100, seed=1)
    assert_valid_results(res, batch)
    assert np.all(res.n_valid[:5] == 4)  # a fixed set of keys
    assert np.mean(res.n_valid >= 3) >= 0.95
    assert np.mean(res.n_valid == 4) >= 0.85


@pytest.mark.slow  # 15 s of CI; the goal rule: test_goal_rule.py
def test_candidate_switches():
    """direct_candidate=False drops the straight segment; candidate_order="longest" represents
    a class by its longest member (the reference's sort); bad option values are rejected."""
    small = GuidanceConfig(horizon_steps=10, n_samples=32, n_paths=2)
    empty = make_scene(goal=(2.5, 0.0))  # within reach of N = 10 steps
    obstacles = np.zeros((M, small.horizon_steps + 1, 2), np.float32)
    args = [jnp.asarray(empty[f]) for f in ("start", "start_velocity")] + [
        jnp.asarray(empty["goals"][:1]), jnp.zeros(1), jnp.asarray(obstacles),
        jnp.full(M, 0.3), jnp.zeros(M, bool)]
    keys = jax.random.split(jax.random.PRNGKey(0), 8)

    def lengths(**kw):
        cfg = dataclasses.replace(small, **kw)
        scene = dict(zip(FIELDS, args, strict=True))
        f = jax.vmap(lambda k: guidance.plan(k, **scene, config=cfg))
        res = jax.jit(f)(keys)
        assert np.all(np.asarray(res.valid[:, 0]))
        return np.asarray(res.length[:, 0])

    straight = float(np.linalg.norm(empty["goals"][0] - empty["start"]))
    np.testing.assert_allclose(lengths(), straight, rtol=1e-5)
    via_sample = lengths(direct_candidate=False)  # one compile per config
    assert np.all(via_sample > straight + 1e-4)  # via a sample
    assert np.all(lengths(candidate_order="longest") > via_sample - 1e-5)
    with pytest.raises(ValueError, match="candidate_order"):
        GuidanceConfig(candidate_order="shortest")
    with pytest.raises(ValueError, match="seed_share"):
        GuidanceConfig(seed_share=1.5)


def expected_status(batch):
    """Each scene's status from its inputs alone (numpy): START_IN_COLLISION when the start is
    inside an unmasked obstacle inflated by the robot radius (and the planning margin) at step
    0, else GOAL_IN_COLLISION when every goal is at step N, else -1 (OK or NO_PATH); and
    which goals are blocked (B, G)."""
    reach = batch["obstacle_radii"] + CFG.robot_radius + CFG.clearance_margin  # (B, M)
    mask = batch["obstacle_mask"]
    d0 = np.linalg.norm(batch["start"][:, None] - batch["obstacles"][:, :, 0], axis=-1)
    start_hit = np.any(mask & (d0 < reach), -1)
    dn = np.linalg.norm(batch["goals"][:, :, None] - batch["obstacles"][:, None, :, -1], axis=-1)
    goal_hit = np.any(mask[:, None] & (dn < reach[:, None]), -1)  # (B, G)
    return np.where(start_hit, guidance.STATUS_START_IN_COLLISION,
                    np.where(goal_hit.all(-1), guidance.STATUS_GOAL_IN_COLLISION, -1)), goal_hit


def test_random_crowds_obey_the_contract():
    """On random crowds (some with a pedestrian on the start or on every goal, all with junk in
    their masked slots): every valid path starts at the start, ends at a goal that is clear,
    is collision-free against every inflated unmasked obstacle at every step, keeps the speed
    limit, and distinct paths have distinct H vectors (assert_valid_results); unused slots are
    masked (start copies, h = 0, length 0); the status is the one the inputs imply, OK exactly
    when a path was returned, and every class found up to K is returned."""
    rng = np.random.default_rng(7)
    scenes = []
    for i in range(48):
        m = rng.integers(0, M + 1)
        peds = [walker(rng.uniform([0, -3], [7, 3]), rng.normal(0, 1, 2)) for _ in range(m)]
        goal = np.array([rng.uniform(4, 8), rng.uniform(-1, 1)])
        if i % 8 == 1:  # a pedestrian standing on the start
            peds = [walker((0.1, 0.0), (0.0, 0.0)), *peds][:M]
        elif i % 8 == 2:  # one reaching every goal at step N (0.3 + 0.325 m > 0.5 m)
            peds = [walker(goal - 0.8 * T[-1] * np.array([1.0, 0.0]), (0.8, 0.0)), *peds][:M]
        scene = make_scene(peds, goal=goal, v0=rng.normal(0, 0.7, 2))
        scene["obstacles"][len(peds):] = rng.normal(0.0, 1.0, (M - len(peds), N + 1, 2))
        scenes.append(scene)
    keys = jax.random.split(jax.random.PRNGKey(3), len(scenes))
    res, batch = run_many(keys, scenes)
    assert_valid_results(res, batch)
    status, goal_hit = expected_status(batch)
    decided = status >= 0
    np.testing.assert_array_equal(res.status[decided], status[decided])
    ok = res.status == guidance.STATUS_OK
    np.testing.assert_array_equal(ok, res.n_valid > 0)
    np.testing.assert_array_equal(res.status[~decided & ~ok], guidance.STATUS_NO_PATH)
    assert not np.any(res.valid[decided])  # no path from a blocked start or to blocked goals
    # Valid paths end at a goal that is clear at step N.
    chosen_hit = np.take_along_axis(goal_hit, res.goal_index, axis=1)
    assert not np.any(chosen_hit & res.valid)
    # Unused slots (assert_valid_results: copies of the start, h = 0): no length either.
    assert not res.length[~res.valid].any()
    # The crowds exercise every branch: blocked starts, blocked goals, plans with 1 to K paths.
    assert {guidance.STATUS_START_IN_COLLISION, guidance.STATUS_GOAL_IN_COLLISION} <= set(
        res.status.tolist())
    assert 0.5 < np.mean(ok) < 1.0
    assert {1, CFG.n_paths} <= set(res.n_valid.tolist())
    # The roadmap's candidates are feasible by construction: every class found up to K is
    # returned as a valid path.
    assert np.all(res.n_valid == np.minimum(res.n_classes, CFG.n_paths))


# --- determinism and batching ------------------------------------------------------------------


def test_same_key_same_result_and_vmap_matches_single():
    scenes = [HEAD_ON, CROSSING, make_scene(), make_scene([walker((3, 1), (0, -0.5))])]
    keys = jax.random.split(jax.random.PRNGKey(11), len(scenes))
    res, _ = run_many(keys, scenes)
    again, _ = run_many(keys, scenes)
    for a, b in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(again),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    for i, scene in enumerate(scenes):
        one = plan_one(keys[i], *(jnp.asarray(scene[f]) for f in FIELDS))
        one = jax.tree_util.tree_map(np.asarray, one)
        for name in ("valid", "h", "goal_index", "status", "n_valid", "smoothed"):
            np.testing.assert_array_equal(getattr(one, name), getattr(res, name)[i])
        np.testing.assert_allclose(one.paths, res.paths[i], atol=1e-5)
    other, _ = run_many(jax.random.split(jax.random.PRNGKey(12), len(scenes)), scenes)
    assert not np.array_equal(other.paths, res.paths)


def test_masked_obstacle_slots_change_nothing():
    """Capacity buckets rely on this: extra masked slots, junk inside, leave the plan as is."""
    key = jax.random.PRNGKey(5)
    wide = dict(CROSSING)
    wide["obstacles"] = CROSSING["obstacles"].copy()
    wide["obstacles"][2:] = np.random.default_rng(0).normal(2.0, 1.0, (M - 2, N + 1, 2))
    narrow = {f: (v[:2] if f in ("obstacles", "obstacle_radii", "obstacle_mask") else v)
              for f, v in CROSSING.items()}
    a = plan_one(key, *(jnp.asarray(wide[f]) for f in FIELDS))
    b = plan_one(key, *(jnp.asarray(narrow[f]) for f in FIELDS))
    for name in ("valid", "goal_index", "status", "n_valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(np.asarray(a.h)[:, :2], b.h)
    assert not np.asarray(a.h)[:, 2:].any()
    np.testing.assert_allclose(a.paths, b.paths, atol=1e-5)


# --- special scenes ----------------------------------------------------------------------------


def test_no_pedestrians_gives_a_straight_path():
    scene = make_scene()
    scene["obstacles"][:] = np.nan  # masked data is ignored, NaN included
    res, batch = run_many(jax.random.split(jax.random.PRNGKey(0), 1), [scene])
    assert_valid_results(res, {**batch, "obstacles": np.zeros_like(batch["obstacles"])})
    assert res.status[0] == guidance.STATUS_OK and res.n_valid[0] == 1
    path = res.paths[0, np.argmax(res.valid[0])]
    assert res.goal_index[0, 0] == 0
    np.testing.assert_allclose(path[:, 1], 0.0, atol=1e-5)  # on the line y = 0
    assert np.all(np.diff(path[:, 0]) >= -1e-6)
    assert res.length[0, 0] == pytest.approx(6.0, rel=1e-4)


def test_blocked_scenes_give_clear_status():
    ring = [walker(np.array([6.0, 0.0]) + [np.cos(a), np.sin(a)], (0, 0))
            for a in np.linspace(0, 2 * np.pi, M, endpoint=False)]
    surrounded = make_scene(ring)
    on_goal = make_scene([walker((6.0, 0.0), (0, 0))], radius=1.0)
    on_start = make_scene([walker((0.2, 0.0), (0, 0))])
    res, _ = run_many(jax.random.split(jax.random.PRNGKey(0), 3), [surrounded, on_goal, on_start])
    for leaf in jax.tree_util.tree_leaves(res):
        assert np.all(np.isfinite(leaf))
    assert not res.valid.any()
    assert res.status.tolist() == [guidance.STATUS_NO_PATH, guidance.STATUS_GOAL_IN_COLLISION,
                                   guidance.STATUS_START_IN_COLLISION]


def _bad_scenes():
    good = make_scene([walker((3.0, 0.5), (0.0, -0.3))])
    cases = {
        "start nan": ("start", (0,), np.nan),
        "start inf": ("start", (1,), np.inf),
        "velocity nan": ("start_velocity", (0,), np.nan),
        "goal nan": ("goals", (1, 0), np.nan),
        "goal cost inf": ("goal_costs", (2,), np.inf),
        "obstacle nan": ("obstacles", (0, 5, 1), np.nan),
        "obstacle inf": ("obstacles", (0, 0, 0), -np.inf),
        "negative radius": ("obstacle_radii", (0,), -0.1),
        "radius nan": ("obstacle_radii", (0,), np.nan),
    }
    scenes = {}
    for name, (field, index, value) in cases.items():
        scene = {k: v.copy() for k, v in good.items()}
        scene[field][index] = value
        scenes[name] = scene
    return good, scenes


def test_bad_input_is_flagged_never_nan():
    good, bad = _bad_scenes()
    masked = {k: v.copy() for k, v in good.items()}
    masked["obstacles"][5] = np.nan  # a masked obstacle's garbage is ignored
    masked["obstacle_radii"][5] = -1.0
    scenes = [*bad.values(), good, masked]
    keys = jnp.repeat(jax.random.PRNGKey(0)[None], len(scenes), axis=0)
    res, _ = run_many(keys, scenes)
    for leaf in jax.tree_util.tree_leaves(res):
        assert np.all(np.isfinite(leaf))
    n_bad = len(bad)
    assert np.all(res.status[:n_bad] == guidance.STATUS_INVALID_INPUT)
    assert not res.valid[:n_bad].any()
    assert np.all(res.status[n_bad:] == guidance.STATUS_OK)
    np.testing.assert_array_equal(res.paths[-1], res.paths[-2])


# --- building blocks ---------------------------------------------------------------------------


def test_fan_classes_equal_h_signature():
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.uniform(-3, 3, (M, 1, 2)) + rng.normal(0, 0.3, (M, N + 1, 2)).cumsum(1),
                      jnp.float32)
    ks = np.stack([np.sort(rng.choice(np.arange(1, N), 3, replace=False)) for _ in range(128)])
    way_k = np.concatenate([np.zeros((128, 1)), ks, np.full((128, 1), N)], 1).astype(np.float32)
    way_p = rng.uniform(-4, 4, (128, 5, 2)).astype(np.float32)
    way_p[:, 0], way_p[:, -1] = [-4, 0], [4, 0]

    @jax.jit
    def both(way_p, way_k):
        paths = jax.vmap(guidance.resample, in_axes=(0, 0, None))(way_k, way_p, N)
        return guidance.fan_classes(way_p, way_k, obs), h_signature(paths, obs)

    fan, h = both(jnp.asarray(way_p), jnp.asarray(way_k))
    np.testing.assert_array_equal(np.asarray(fan), np.asarray(h))
    assert np.abs(np.asarray(fan)).max() >= 1  # the test exercises nonzero classes


def test_segment_visibility_is_exact():
    rng = np.random.default_rng(1)
    obs = rng.uniform(-2, 2, (M, 1, 2)) + rng.normal(0, 0.4, (M, N + 1, 2)).cumsum(1)
    radius = np.full(M, 0.6)
    n_seg = 256
    ka = rng.integers(0, N, n_seg)
    kb = np.minimum(ka + rng.integers(1, 12, n_seg), N)
    pa, pb = rng.uniform(-4, 4, (n_seg, 2)), rng.uniform(-4, 4, (n_seg, 2))
    clear = np.asarray(jax.jit(guidance.segment_clear)(
        jnp.asarray(pa, jnp.float32), ka, jnp.asarray(pb, jnp.float32), kb,
        jnp.asarray(obs, jnp.float32), jnp.asarray(radius**2, jnp.float32)))
    fine = np.linspace(0, 1, 801)
    for i in range(n_seg):
        t = ka[i] + fine * (kb[i] - ka[i])
        robot = pa[i] + fine[:, None] * (pb[i] - pa[i])
        ped = np.stack([np.interp(t, np.arange(N + 1), obs[j, :, d]) for j in range(M)
                        for d in range(2)]).reshape(M, 2, -1).transpose(0, 2, 1)
        gap = np.min(np.linalg.norm(robot[None] - ped, axis=-1)) - radius[0]
        if clear[i]:
            assert gap >= -1e-4
        else:
            assert gap < 1e-2  # the exact check may find a closer approach between samples
    assert 0.1 < clear.mean() < 0.9


def _straight_wires(rng, m):
    """m walkers at constant velocity (straight space-time wires), (m, N+1, 2) float32."""
    p0, v = rng.uniform(-3, 3, (m, 2)), rng.normal(0, 1.0, (m, 2))
    return jnp.asarray(p0[:, None] + T[None, :, None] * v[:, None], jnp.float32)


def test_straight_wire_visibility_equals_the_per_step_test():
    """GuidanceConfig.straight_wires: one test per wire gives the per-step answer on constant-
    velocity wires, including masked wires (clear2 < 0), zero spans and reversed segments."""
    rng = np.random.default_rng(5)
    obs = _straight_wires(rng, M)
    clear2 = jnp.asarray(np.where(np.arange(M) < M - 2, 0.6**2, -1.0), jnp.float32)
    n_seg = 512
    ka = rng.integers(0, N + 1, n_seg)
    kb = np.where(rng.uniform(size=n_seg) < 0.1, ka, rng.integers(0, N + 1, n_seg))
    pa = jnp.asarray(rng.uniform(-4, 4, (n_seg, 2)), jnp.float32)
    pb = jnp.asarray(rng.uniform(-4, 4, (n_seg, 2)), jnp.float32)
    per_step, straight = (np.asarray(jax.jit(guidance.segment_clear, static_argnames="straight")(
        pa, ka, pb, kb, obs, clear2, straight=s)) for s in (False, True))
    np.testing.assert_array_equal(straight, per_step)
    assert 0.2 < straight.mean() < 0.8 and straight[ka == kb].all()
    # A wire that bends is outside the flag's contract: the per-step test sees the bend.
    bent = obs.at[0, N // 2:].set(obs[0, N // 2])
    assert not np.array_equal(*(np.asarray(guidance.segment_clear(
        pa, ka, pb, kb, bent, clear2, straight=s)) for s in (False, True)))


def test_straight_wire_classes_equal_the_per_step_fan():
    rng = np.random.default_rng(6)
    obs = _straight_wires(rng, M)
    ks = np.stack([np.sort(rng.choice(np.arange(1, N), 3, replace=False)) for _ in range(128)])
    way_k = jnp.asarray(np.concatenate([np.zeros((128, 1)), ks, np.full((128, 1), N)], 1),
                        jnp.float32)
    way_p = rng.uniform(-4, 4, (128, 5, 2)).astype(np.float32)
    way_p[:, 0], way_p[:, -1] = [-4, 0], [4, 0]
    fan = jax.jit(guidance.fan_classes, static_argnames="straight")
    per_step, straight = (np.asarray(fan(jnp.asarray(way_p), way_k, obs, straight=s))
                          for s in (False, True))
    np.testing.assert_array_equal(straight, per_step)
    assert np.abs(straight).max() >= 1


@pytest.mark.slow  # CI: the two kernel tests above (visibility, fan) cover the flag's parts
def test_straight_wires_plan_what_the_per_step_tests_plan():
    rng = np.random.default_rng(7)
    b = 32
    obstacles = jnp.stack([_straight_wires(rng, M) + jnp.array([4.0, 0.0]) for _ in range(b)])
    mask = jnp.asarray(rng.uniform(size=(b, M)) < 0.8)

    def plan(cfg):
        one = lambda k, o, m: guidance.plan(  # noqa: E731
            k, start=jnp.zeros(2), start_velocity=jnp.array([1.0, 0.0]),
            goals=jnp.array([[8.0, 0.0], [8.0, 1.5], [8.0, -1.5]]), goal_costs=jnp.zeros(G),
            obstacles=o, obstacle_radii=jnp.full(M, 0.3), config=cfg, obstacle_mask=m)
        return jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(3), b), obstacles,
                                      mask)

    a, s = plan(CFG), plan(dataclasses.replace(CFG, straight_wires=True))
    for name in ("paths", "valid", "h", "status", "n_classes", "n_connectors"):
        np.testing.assert_array_equal(np.asarray(getattr(s, name)), np.asarray(getattr(a, name)),
                                      err_msg=name)
    assert np.sum(np.asarray(a.n_valid) >= 2) >= b // 4  # several classes in many scenes


def test_training_preset():
    tr = guidance.TRAINING
    assert tr == GuidanceConfig.training()
    assert (tr.horizon_steps, tr.dt, tr.max_velocity, tr.max_acceleration, tr.robot_radius) == (
        12, 0.4, 3.0, 3.0, 0.0)
    assert hash(tr) != hash(CFG) and dataclasses.replace(tr) == tr
    t = np.arange(tr.horizon_steps + 1) * tr.dt
    peds = np.stack([np.stack([4 + 0 * t, -3 + t], -1), np.stack([8 + 0 * t, 3 - t], -1)])
    res = jax.jit(guidance.plan, static_argnames="config")(
        jax.random.PRNGKey(0), start=jnp.zeros(2), start_velocity=jnp.array([1.0, 0.0]),
        goals=jnp.array([[12.0, 0.0]]), goal_costs=jnp.zeros(1),
        obstacles=jnp.asarray(peds, jnp.float32), obstacle_radii=jnp.full(2, 0.45), config=tr)
    assert int(res.status) == guidance.STATUS_OK and int(res.n_valid) >= 2
    paths = np.asarray(res.paths)[np.asarray(res.valid)]
    dist = np.linalg.norm(paths[:, None] - peds[None], axis=-1)
    assert dist.min() >= 0.45 - 1e-5


def test_returned_costs_match_costs_module():
    res, _ = run_keys(HEAD_ON, 1)
    k = res.valid[0]
    path = jnp.asarray(res.paths[0][k])
    np.testing.assert_allclose(res.length[0][k], np.asarray(costs.path_length(path)), rtol=1e-5)
    acc = costs.acceleration_cost(path, DT, jnp.asarray(HEAD_ON["start_velocity"]))
    np.testing.assert_allclose(res.acceleration[0][k], np.asarray(acc), rtol=1e-4, atol=1e-6)


def test_with_path_adds_a_candidate_and_path_clear_checks_it():
    """A path added to a result takes the first free slot (else the last, most expensive one),
    with its J_len and J_acc; path_clear is plan's acceptance test."""
    cfg = guidance.GuidanceConfig(horizon_steps=10, dt=0.2, n_paths=3)
    t = jnp.arange(11.0)[:, None] * 0.2
    straight = jnp.concatenate([1.0 * t, 0.0 * t], -1)
    k, m = 3, 2
    base = guidance.GuidanceResult(
        paths=jnp.zeros((k, 11, 2)), valid=jnp.array([True, False, False]),
        h=jnp.zeros((k, m)), length=jnp.ones(k), acceleration=jnp.ones(k),
        goal_index=jnp.zeros(k, jnp.int32), goal_cost=jnp.zeros(k), smoothed=jnp.zeros(k, bool),
        smoothing=jnp.zeros(k), n_valid=jnp.ones((), jnp.int32), status=jnp.zeros((), jnp.int32),
        n_classes=jnp.ones((), jnp.int32), n_guards=jnp.ones((), jnp.int32),
        n_connectors=jnp.zeros((), jnp.int32))
    h = jnp.array([1.0, 0.0])
    out, slot = guidance.with_path(base, straight, h, start_velocity=jnp.array([1.0, 0.0]),
                                   config=cfg, insert=jnp.array(True))
    assert int(slot) == 1 and int(out.n_valid) == 2
    np.testing.assert_array_equal(out.valid, [True, True, False])
    np.testing.assert_allclose(out.length[1], 2.0, atol=1e-5)
    np.testing.assert_allclose(out.acceleration[1], 0.0, atol=1e-4)
    np.testing.assert_array_equal(out.h[1], h)
    full = base.replace(valid=jnp.ones(k, bool))
    assert int(guidance.with_path(full, straight, h, start_velocity=jnp.zeros(2), config=cfg,
                                  insert=jnp.array(True))[1]) == 2
    same, none = guidance.with_path(base, straight, h, start_velocity=jnp.zeros(2), config=cfg,
                                    insert=jnp.array(False))
    assert int(none) == -1 and bool(jnp.all(same.valid == base.valid))

    peds = jnp.stack([jnp.broadcast_to(jnp.array([1.0, 0.2]), (11, 2)),
                      jnp.broadcast_to(jnp.array([1.0, 5.0]), (11, 2))])
    radii = jnp.array([0.3, 0.3])
    assert not bool(guidance.path_clear(straight, peds, radii, config=cfg))
    assert bool(guidance.path_clear(straight, peds, radii, config=cfg,
                                    obstacle_mask=jnp.array([False, True])))
    too_fast = straight * 2.0
    assert not bool(guidance.path_clear(too_fast, peds, radii, config=cfg,
                                        obstacle_mask=jnp.array([False, True])))
