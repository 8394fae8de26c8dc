"""The planner step: every kind runs jitted with fixed shapes, vmaps over scenes, handles bad
input without NaN, and changes class once when a pedestrian switches side."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import guidance, network
from shine_jax import planner as pl

SMALL = guidance.GuidanceConfig(n_samples=24)


def observation(seed=0, p=6):
    rng = np.random.default_rng(seed)
    return pl.Observation(
        robot_pose=jnp.array([0.0, 0.0, 0.1]), robot_velocity=jnp.array([1.0, 0.0]),
        goal=jnp.array([25.0, 0.0]),
        pedestrian_positions=jnp.asarray(rng.uniform([2, -3], [10, 3], (p, 2)), jnp.float32),
        pedestrian_velocities=jnp.asarray(rng.normal(0, 1, (p, 2)), jnp.float32),
        pedestrian_mask=jnp.asarray(np.arange(p) < p - 1))


@pytest.fixture(scope="module")
def planners():
    params = network.init_params(jax.random.PRNGKey(0))
    out = {}
    for kind in pl.KINDS:
        # The backup's second solve is tested on its own; without it the step compiles faster.
        planner = pl.Planner(pl.PlannerConfig(kind=kind, guidance=SMALL, unguided_backup=False),
                             params if kind == "shine" else None)
        out[kind] = (planner, jax.jit(planner.step))
    return out


@pytest.mark.parametrize("kind", pl.KINDS)
def test_step_shapes_and_state(planners, kind):
    planner, step = planners[kind]
    obs = observation()
    state = planner.init(obs)
    command, state2, info = step(state, obs)
    assert command.shape == (2,) and bool(jnp.all(jnp.isfinite(command)))
    assert 0.0 <= float(command[0]) <= 1.5 and abs(float(command[1])) <= 1.1
    assert jax.tree.structure(state2) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(state2), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert info.h.shape == (6,) and info.plan.shape == (31, 2)
    assert not bool(info.invalid_input)
    lengths = np.asarray(info.class_lengths)
    assert lengths.shape == info.guidance_valid.shape == info.class_costs.shape
    valid = np.asarray(info.guidance_valid)
    assert np.isfinite(lengths[valid]).all() and np.isinf(lengths[~valid]).all()
    if kind == "lmpcc":
        assert int(info.class_index) == -1 and not bool(info.has_class)
        assert lengths.shape == (1,)
    else:
        assert bool(info.has_class) and int(info.n_classes) >= 1
        assert float(info.h[5]) == 0.0  # the masked pedestrian never counts
        assert (lengths[valid] > 0).all()
    if kind == "gmpcc":  # its selection cost is J_len itself
        np.testing.assert_array_equal(lengths, np.asarray(info.class_costs))
    _, _, again = step(state2, obs)  # the state round-trips through the step
    assert bool(jnp.all(jnp.isfinite(again.plan)))


@pytest.mark.parametrize("rule", ["H0_rule", "fewest_flips"])
def test_gmpcc_with_an_h_rule_scores_its_candidates_by_that_rule(planners, rule):
    """Stage 3 with planner.heuristic an H rule gives shine_jax.selectors' costs of the step's
    own candidates (the gmpcc step of the fixture; the score stage alone, not compiled)."""
    import types

    from shine_jax import selectors
    from shine_jax.planner import stages
    planner, step = planners["gmpcc"]
    obs = observation(seed=3)
    _, _, info = step(planner.init(obs), obs)
    valid = np.asarray(info.guidance_valid)
    assert valid.sum() >= 2 and np.abs(np.asarray(info.class_h)[valid]).sum() > 0
    g = types.SimpleNamespace(length=info.class_lengths, acceleration=info.class_accelerations,
                              h=info.class_h, valid=info.guidance_valid)
    cfg = dataclasses.replace(planner.config, heuristic=rule)
    got = np.asarray(stages.score(cfg, g, types.SimpleNamespace(mask=obs.pedestrian_mask)))
    want = np.asarray(selectors.rule_costs(rule, lengths=info.class_lengths, accelerations=None,
                                           h=info.class_h, present=obs.pedestrian_mask))
    np.testing.assert_array_equal(got[valid], want[valid])
    flips = np.asarray(selectors.flips(info.class_h, obs.pedestrian_mask))[valid]
    lengths = np.asarray(info.class_lengths)[valid]
    best = int(np.argmin(got[valid]))
    assert flips[best] == (flips.min() if rule == "fewest_flips" else
                           (0 if (flips == 0).any() else flips[np.argmin(lengths)]))


# Slow: about 19 s on 2 cores (a vmapped gmpcc step compile). Vmapped against single steps in
# CI: tests/test_fuzz.py's test_exported_step (lmpcc's vmapped step against the exported
# single-scene step) and tests/test_guidance.py's vmap test (the guidance planner).
@pytest.mark.slow
def test_vmap_equals_single(planners):
    planner, step = planners["gmpcc"]
    obs = [observation(s) for s in range(2)]
    states = [planner.init(o) for o in obs]
    batched = jax.jit(jax.vmap(planner.step))(
        jax.tree.map(lambda *x: jnp.stack(x), *states), jax.tree.map(lambda *x: jnp.stack(x), *obs))
    for i in range(2):
        c, _, info = step(states[i], obs[i])
        np.testing.assert_allclose(batched[0][i], c, atol=1e-4)
        np.testing.assert_array_equal(batched[2].h[i], info.h)


@pytest.mark.parametrize("kind", ["gmpcc", "shine"])
def test_nan_input_is_masked_and_flagged(planners, kind):
    planner, step = planners[kind]
    obs = observation()
    state = planner.init(obs)
    bad_ped = obs.replace(pedestrian_positions=obs.pedestrian_positions.at[0].set(jnp.nan))
    command, _, info = step(state, bad_ped)
    assert bool(jnp.all(jnp.isfinite(command))) and not bool(info.invalid_input)
    assert float(info.h[0]) == 0.0
    bad_robot = obs.replace(robot_pose=obs.robot_pose.at[0].set(jnp.nan))
    command, state2, info = step(state, bad_robot)
    assert bool(info.invalid_input) and bool(info.fallback)
    assert float(command[1]) == 0.0 and 0.0 <= float(command[0]) < 1.0
    assert not any(bool(jnp.any(jnp.isnan(x))) for x in jax.tree.leaves((state2, info))
                   if jnp.issubdtype(x.dtype, jnp.floating))  # inf marks invalid class costs


def test_unguided_backup_replaces_a_failed_guided_solve():
    """A failed guided solve is replaced by the unguided MPC's when that one succeeds; a
    feasible guided solve is kept as it is."""
    from shine_jax import mpc

    planner = pl.Planner(pl.PlannerConfig(kind="gmpcc", guidance=SMALL))
    cfg = planner.config.mpc
    state = jnp.array([0.0, 0.0, 0.0, 1.0])
    far = jnp.full((cfg.max_obstacles, cfg.horizon_steps + 1, 2), 100.0)
    problem = mpc.make_problem(state, jnp.array([20.0, 0.0]), far, config=cfg)
    warm = jnp.zeros((cfg.horizon_steps, 2))

    @jax.jit
    def run(sol):
        return pl.backup.with_backup(cfg, sol, problem, state, warm, jnp.zeros((), bool))

    shapes = jax.eval_shape(lambda: mpc.solve(problem, cfg))
    failed = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes).replace(
        fallback=jnp.ones((), bool), command=jnp.array([0.85, 0.0]))
    rescued = run(failed)  # feasible=False: the unguided MPC runs
    assert bool(rescued.feasible) and not bool(rescued.fallback)
    assert float(rescued.command[0]) > 1.0  # no brake: it keeps going toward the goal
    kept = run(rescued.replace(controls=rescued.controls + 0.25))  # feasible: returned as is
    np.testing.assert_array_equal(kept.controls, rescued.controls + 0.25)


@pytest.mark.slow  # 67 s: CI budget
def test_parallel_backup_gives_the_cond_backups_solutions():
    """backup_schedule="parallel" (one vmapped solve of two) returns what "cond" does."""
    from benchmarks.mpc_problems import random_problem
    from shine_jax import mpc

    cfg = mpc.MPCConfig(outer_iterations=4)  # a short budget: some guided solves fail
    cond = pl.Planner(pl.PlannerConfig(kind="gmpcc", guidance=SMALL, mpc=cfg))
    par = pl.Planner(pl.PlannerConfig(kind="gmpcc", guidance=SMALL, mpc=cfg,
                                      backup_schedule="parallel"))
    problems = jax.vmap(lambda k: random_problem(k, cfg, brake_safe=False))(
        jax.random.split(jax.random.PRNGKey(3), 24))
    ramp = jnp.minimum(1.0, jnp.arange(cfg.horizon_steps + 1) / 10.0)[:, None]
    guided = problems.reference + 3.0 * ramp * jnp.array([0.0, 1.0])  # swing 3 m left
    warm = jnp.zeros((cfg.horizon_steps, 2))
    no = jnp.zeros((), bool)

    def with_cond(p, ref):
        init = mpc.warm_start_from_path(p.state, ref, cfg)
        sol = mpc.solve(p.replace(reference=ref), cfg, init)
        return sol.feasible, pl.backup.with_backup(cond.config.mpc, sol, p, p.state, warm, no)

    def with_parallel(p, ref):
        init = mpc.warm_start_from_path(p.state, ref, cfg)
        return pl.backup.solve_beside_backup(par.config.mpc, p, ref, init, p.state, warm, no)

    first, a = jax.jit(jax.vmap(with_cond))(problems, guided)
    b = jax.jit(jax.vmap(with_parallel))(problems, guided)
    assert (~first & a.feasible).any()  # some guided solves failed and were rescued
    np.testing.assert_array_equal(a.feasible, b.feasible)
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-4)
    np.testing.assert_allclose(a.command, b.command, atol=1e-4)
    with pytest.raises(ValueError, match="backup_schedule"):
        pl.PlannerConfig(backup_schedule="later")


# gmpcc's episode is slow (a second 200-step closed-loop compile, about 19 s on 2 cores): the
# class tracking and the guidance statistics are the same code as SHINE's, run in CI.
@pytest.mark.parametrize("kind", [pytest.param("gmpcc", marks=pytest.mark.slow), "shine"])
def test_head_on_switch_changes_class_exactly_once(kind):
    """Fig. 3: the pedestrian sidesteps into the robot's side; the followed class (its passing
    side, tracked across replans) changes exactly once, the robot passes on the other side and
    reaches the goal without collision, and the commands stay smooth."""
    from shine_jax import checkpoint
    from shine_sim import env, scenarios

    params = checkpoint.load_shipped("all")[0] if kind == "shine" else None
    planner = pl.Planner(pl.PlannerConfig(kind=kind), params)
    config = env.EnvConfig(plant="kinematic", timeout_steps=200)
    traj = jax.jit(lambda s: env.run_episode(planner, s, config))(scenarios.head_on_switch())
    assert bool(traj.reached_goal) and not bool(traj.collided)
    n = int(traj.end_step)
    changes = np.nonzero(np.asarray(traj.class_changed)[:n])[0]
    assert len(changes) == 1, changes
    assert 1.5 <= changes[0] * 0.05 <= 3.5  # after the switch at 2 s, before the encounter
    # The guidance statistics of the episode: every step until the goal is a replan.
    from shine_sim.evaluation import metrics

    stats = metrics.summarize_guidance(
        {k: np.asarray(v)[None] for k, v in metrics.episode_guidance(traj).items()})
    assert stats["n_replans"] == n and stats["class_changes_per_episode"] == 1
    assert 1.0 <= stats["classes_per_replan"] <= planner.config.guidance.n_paths
    for key in ("multi_class_share", "differs_from_len_share", "differs_from_straight_share"):
        assert 0.0 <= stats[key] <= 1.0, key
    # (H_ref is relative to the straight line from the robot at each replan: SHINE's class after
    # the change is labelled H = 0 there, so differs_from_straight_share may be 0.)
    if kind == "gmpcc":  # J_len itself: differs only through the consistency factor / dwell
        assert stats["differs_from_len_share"] <= 0.25
    robot = np.asarray(traj.robot_pose)[: n + 1, :2]
    ped = np.asarray(traj.pedestrian_positions)[: n + 1, 0]
    closest = np.argmin(np.linalg.norm(robot - ped, axis=-1))
    assert robot[closest, 1] > ped[closest, 1]  # passed on the pedestrian's new left
    v = np.asarray(traj.command)[:n, 0]
    acc = np.diff(v) / 0.05
    jerk = np.diff(acc) / 0.05
    assert np.max(np.abs(acc)) <= 2.0 + 1e-3
    assert np.percentile(np.abs(jerk), 99) <= 40.0


def test_class_lost_when_no_candidate_continues_the_known_class(planners):
    """StepInfo.class_lost: the previous class is known and no candidate continues it. A ring of
    people around the robot leaves guidance no path: lost once a class was followed, not from
    the first step; far-off people leave the straight class found; never without guidance."""
    ring = np.stack([np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)], -1)
    for offset, want in ((0.0, True), (20.0, False)):
        obs = observation().replace(
            pedestrian_positions=jnp.asarray(0.5 * ring + [0.0, offset], jnp.float32),
            pedestrian_velocities=jnp.zeros((6, 2)))
        for kind in ("gmpcc", "lmpcc"):
            planner, step = planners[kind]
            state = planner.init(obs)
            n = planner.config.mpc.horizon_steps
            followed = state.replace(
                previous_path=jnp.linspace(jnp.zeros(2), jnp.array([n * 0.2, 0.0]), n + 1),
                previous_valid=jnp.array(True), previous_age=jnp.zeros((), jnp.int32))
            first, later = step(state, obs)[2], step(followed, obs)[2]
            assert not bool(first.class_lost), (kind, offset)  # nothing followed yet
            assert bool(later.class_lost) == (want and kind == "gmpcc"), (kind, offset)
            if kind == "gmpcc" and want:
                assert int(later.n_classes) == 0 and not bool(later.class_changed)


def test_keep_previous_path_dwell_re_adds_the_path_only_within_the_dwell():
    """keep_previous_path="dwell": when no candidate continues the class followed last, its
    clear previous path is re-added (and continues) only within min_dwell_steps of a class
    change; "always" re-adds it at any time, "never" not at all. Booleans map to always/never."""
    obs = observation(p=2).replace(pedestrian_positions=jnp.array([[5.0, 8.0], [6.0, -8.0]]),
                                   pedestrian_velocities=jnp.zeros((2, 2)))
    planner = pl.Planner(pl.PlannerConfig(kind="gmpcc", guidance=SMALL))
    state = planner.init(obs, jax.random.PRNGKey(0))
    n = planner.config.mpc.horizon_steps
    path = jnp.linspace(jnp.zeros(2), jnp.array([n * 0.2 * 1.0, 0.0]), n + 1)  # 1 m/s
    state = state.replace(previous_path=path, previous_valid=jnp.array(True),
                          previous_age=jnp.zeros((), jnp.int32))
    pred = jnp.broadcast_to(obs.pedestrian_positions[:, None], (2, n + 1, 2))
    radii = jnp.full((2,), 0.3)
    g = jax.jit(guidance.plan, static_argnames="config")(
        jax.random.PRNGKey(1), start=obs.robot_pose[:2], start_velocity=jnp.array([1.0, 0.0]),
        goals=jnp.array([[20.0, 0.0]]), goal_costs=jnp.zeros(1), obstacles=pred,
        obstacle_radii=radii, config=SMALL, obstacle_mask=obs.pedestrian_mask)
    g = g.replace(valid=jnp.zeros_like(g.valid))  # sampling missed every class

    def continues(keep, dwells):
        p = pl.Planner(dataclasses.replace(planner.config, keep_previous_path=keep))

        def count(dwell):
            seen = pl.predict(p.config, state, obs).replace(obstacles=pred)
            _, hit, known = pl.previous_class(p.config, state.replace(dwell=dwell), g,
                                              predicted=seen)
            return jnp.where(known, jnp.sum(hit), -1)

        return [int(c) for c in jax.jit(jax.vmap(count))(jnp.asarray(dwells, jnp.int32))]

    dwell = planner.config.min_dwell_steps
    assert continues("dwell", [3, dwell]) == [1, 0]
    assert continues("always", [3, dwell]) == [1, 1]
    assert continues("never", [3, dwell]) == [0, 0]
    assert pl.PlannerConfig(keep_previous_path=True).keep_previous_path == "always"
    assert pl.PlannerConfig(keep_previous_path=False).keep_previous_path == "never"
    with pytest.raises(ValueError, match="keep_previous_path"):
        pl.PlannerConfig(keep_previous_path="sometimes")


@pytest.mark.slow
def test_dwell_keeps_the_new_class_and_h_ref_matching_is_the_reference_option():
    """With the dwell off, the learned cost flips the class back within 0.15 s in the gentle
    head-on switch; with the default 0.5 s dwell it changes once. class_match="h_ref" (the
    reference's equal-H_ref rule) never reports a change there: its label stays 0 while the
    robot's passing side changes."""
    from shine_jax import checkpoint
    from shine_sim import env, scenarios

    params = checkpoint.load_shipped("all")[0]
    config = env.EnvConfig(plant="kinematic", timeout_steps=200)
    gentle = scenarios.head_on_switch(switch_y=-4.0)
    counts = {}
    for name, kwargs in {"dwell": {}, "no_dwell": {"min_dwell_steps": 0},
                         "h_ref": {"class_match": "h_ref"}}.items():
        planner = pl.Planner(pl.PlannerConfig(kind="shine", **kwargs), params)
        traj = jax.jit(lambda s, p=planner: env.run_episode(p, s, config))(gentle)
        counts[name] = int(np.sum(np.asarray(traj.class_changed)[: int(traj.end_step)]))
    assert counts["dwell"] == 1 and counts["no_dwell"] >= 2 and counts["h_ref"] == 0, counts


def test_matmul_precision_is_fixed_in_the_step(planners):
    """Every matmul of the step is traced at PlannerConfig.matmul_precision (float32 on GPUs)."""
    planner, _ = planners["shine"]
    obs = observation()
    state = planner.init(obs, jax.random.PRNGKey(0))

    def precisions(p):
        text = str(jax.make_jaxpr(p.step)(state, obs))
        return text.count("dot_general"), text.count("Precision.HIGHEST")

    n_dots, n_highest = precisions(planner)
    assert planner.config.matmul_precision == "highest" and n_dots > 0
    assert n_highest == 2 * n_dots  # one per operand
    free = pl.Planner(dataclasses.replace(planner.config, matmul_precision=None), planner.params)
    free_dots, free_highest = precisions(free)  # a few library dots pin HIGHEST themselves
    assert free_dots == n_dots and free_highest < n_highest
    with pytest.raises(ValueError, match="matmul_precision"):
        pl.PlannerConfig(matmul_precision="tf32-ish")
