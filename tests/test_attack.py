"""`shine attack` (lab/attack.py, cli/attack.py): the box and its prior, rejection of non-finite
proposals, determinism, the failures file, the pattern classifier and a tiny end-to-end run."""

from __future__ import annotations

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_lab import attack
from shine_sim import env
from shine_sim.scenarios import pad

CFG = attack.AttackConfig(horizon=4, steps=2, restart_steps=1, through_planner=False)


@pytest.fixture(scope="module")
def corridor():
    scenarios = pad(env.make_scenarios("corridor", 0, 3), 14)  # two masked slots
    return scenarios, attack.make_box(scenarios, "corridor", attack.BoxConfig())


def _inside(x, box, tol=1e-5):
    return bool(jnp.all(x >= box.lo - tol) & jnp.all(x <= box.hi + tol))


def test_box_keeps_samples_inside(corridor):
    """Prior draws, Langevin steps with huge gradients and their crowds stay in the box: the
    corridor's start areas, |y| <= 3 m for starts and goals, speeds in speed_range; masked
    slots keep the nominal state; the nominal sample is inside."""
    scenarios, box = corridor
    assert _inside(box.nominal, box)
    cfg = attack.AttackConfig(step_size=5.0, temperature=1.0)

    @jax.jit
    def draws(b, s):
        us = jax.vmap(lambda k: attack.sample_prior(k, b))(jax.random.split(
            jax.random.PRNGKey(0), 16))
        s = s.replace(fresh=jnp.asarray(False),
                      g=1e6 * jax.random.normal(jax.random.PRNGKey(9), s.u.shape))
        us = jnp.concatenate([us, attack.propose(s, jax.random.PRNGKey(3), b, cfg)[None]])
        xs = jax.vmap(lambda u: attack.values(u, b))(us)
        return us, xs, jax.vmap(lambda x: attack.to_crowd(x, b.crowd, b.y_limits))(xs)

    slots = attack.init_slots(box, cfg)
    for e in range(3):
        b = attack.take(box, e)
        us, xs, crowds = draws(b, attack.take(slots, e))
        assert float(us.min()) >= 0.0 and float(us.max()) <= 1.0
        for i in range(us.shape[0]):
            assert _inside(xs[i], b)
            crowd = attack.take(crowds, i)
            m = np.asarray(b.crowd.mask)
            pos, goals = np.asarray(crowd.positions), np.asarray(crowd.goals)
            fwd = goals[:, 0] > pos[:, 0]
            assert np.all((pos[m & fwd, 0] >= 4.0 - 1e-4) & (pos[m & fwd, 0] <= 12.0 + 1e-4))
            assert np.all((pos[m & ~fwd, 0] >= 20.0 - 1e-4) & (pos[m & ~fwd, 0] <= 35.0 + 1e-4))
            assert np.all(np.abs(pos[m, 1]) <= 3.0 + 1e-4)
            assert np.all(np.abs(goals[m, 1]) <= 3.0 + 1e-4)
            speed = np.linalg.norm(np.asarray(crowd.velocities), axis=-1)[m]
            assert np.all((speed >= 0.5 - 1e-4) & (speed <= 2.0 + 1e-4))
            np.testing.assert_array_equal(pos[~m], np.asarray(b.crowd.positions)[~m])
    # Rejection sampling gives plausible starts (robot >= 2 m, pedestrians >= 1 m apart).
    b = attack.take(box, 0)
    u, found = jax.jit(lambda k, b: attack.sample_plausible(k, b, attack.BoxConfig()))(
        jax.random.PRNGKey(1), b)
    crowd = attack.to_crowd(attack.values(u, b), b.crowd, b.y_limits)
    assert bool(found) and bool(attack.plausible(crowd, b.robot_xy, b.crowd,
                                                 attack.BoxConfig()))


def _terms(**kw):
    base = dict(margin=jnp.asarray(0.5), min_clearance=jnp.asarray(0.5),
                collided=jnp.asarray(False), collided_moving=jnp.asarray(False),
                plausible=jnp.asarray(True), prior=jnp.asarray(1.0),
                moving_clearance=jnp.asarray(0.5), score=jnp.asarray(0.5))
    base.update({k: jnp.asarray(v) for k, v in kw.items()})
    return attack.Terms(**base)


def test_nonfinite_step_rejected(corridor):
    """A proposal with a NaN energy or an infinite gradient is rejected: the slot keeps its
    previous iterate and gradient, halves eta and counts it; a finite one is accepted; a
    plausible collision while moving is emitted and restarts the slot."""
    _, box = corridor
    cfg = attack.AttackConfig(restart_steps=5)
    s = attack.take(attack.init_slots(box, cfg), 0)
    s = s.replace(fresh=jnp.asarray(False), age=jnp.asarray(1, jnp.int32),
                  g=jnp.ones_like(s.u))
    x = jnp.clip(s.u + 0.1, 0.0, 1.0)
    g = jnp.full_like(s.u, 2.0)
    for total, grad in ((jnp.nan, g), (1.0, g.at[0, 0].set(jnp.inf))):
        new, out = attack.update(s, x, jnp.asarray(total), _terms(), grad, cfg)
        np.testing.assert_array_equal(new.u, s.u)
        np.testing.assert_array_equal(new.g, s.g)
        assert float(new.eta) == pytest.approx(cfg.step_size / 2)
        assert int(new.rejected) == 1 and int(out.emitted) == 0 and not bool(out.accepted)
        assert not bool(new.fresh) and int(new.age) == 1
    new, out = attack.update(s, x, jnp.asarray(1.0), _terms(), g, cfg)
    np.testing.assert_array_equal(new.u, x)
    assert bool(out.accepted) and int(new.age) == 2 and int(out.emitted) == 0
    new, out = attack.update(s, x, jnp.asarray(1.0), _terms(collided=True, collided_moving=True,
                                                            min_clearance=-0.1), g, cfg)
    assert int(out.emitted) == 1 and bool(new.fresh)
    np.testing.assert_array_equal(out.u, x)
    implausible = _terms(collided=True, collided_moving=True, plausible=False)
    new, out = attack.update(s, x, jnp.asarray(1.0), implausible, g, cfg)
    assert int(out.emitted) == 0 and not bool(new.fresh)
    # max_rejections in a row end the restart.
    s2 = s.replace(fails=jnp.asarray(cfg.max_rejections - 1, jnp.int32))
    new, _ = attack.update(s2, x, jnp.asarray(jnp.nan), _terms(), g, cfg)
    assert bool(new.fresh) and int(new.restarts) == 1 and int(new.fails) == 0


def test_classify_hand_made_cases():
    """Approach patterns and sides in the robot's frame, for two robot headings."""
    cases = [  # (pedestrian velocity, position relative to the robot), robot heading 0
        (((-1.3, 0.0), (0.5, 0.1)), ("head_on", "left")),
        (((-1.0, 0.9), (0.5, -0.1)), ("head_on", "right")),   # 138 degrees off
        (((0.1, 1.2), (0.3, -0.4)), ("crossing_from_right", "right")),
        (((0.2, -1.2), (0.3, 0.4)), ("crossing_from_left", "left")),
        (((0.8, 0.1), (0.5, 0.0)), ("overtaking", "left")),
        (((1.8, -0.2), (-0.5, -0.1)), ("from_behind", "right")),
        (((0.05, 0.1), (0.4, 0.2)), ("standing", "left")),
    ]
    vel = np.array([c[0][0] for c in cases])
    rel = np.array([c[0][1] for c in cases])
    want_p = [attack.PATTERNS.index(c[1][0]) for c in cases]
    want_s = [attack.SIDES.index(c[1][1]) for c in cases]
    for psi in (0.0, 2.0):
        rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
        pattern, side = attack.classify(vel @ rot.T, np.full(len(cases), psi), rel @ rot.T)
        assert pattern.tolist() == want_p and side.tolist() == want_s


def test_failures_need_a_moving_robot():
    """failures(): a collision counts only with the robot faster than moving_speed at the
    collision row; the colliding pedestrian and its approach over the last second."""
    t, p = 30, 2
    pose = np.zeros((2, t + 1, 3))
    pose[:, :, 0] = np.linspace(0, 1.5, t + 1)
    peds = np.zeros((2, t + 1, p, 2))
    peds[:, :, 0, 0] = np.linspace(4.0, 1.9, t + 1)  # walks towards the robot: head-on
    peds[:, :, 1] = [10.0, 5.0]
    vel = np.zeros((2, t + 1, 2))
    vel[0, :, 0] = 1.0
    vel[1, :, 0] = 0.05
    traj = types.SimpleNamespace(
        end_step=np.array([t, t]), robot_pose=pose, pedestrian_positions=peds,
        pedestrian_mask=np.ones((2, p), bool), robot_velocity=vel,
        collided=np.array([True, True]))
    out = attack.failures(traj, moving_speed=0.1)
    assert out["failure"].tolist() == [True, False]
    assert out["pedestrian"].tolist() == [0, 0]
    assert [attack.PATTERNS[i] for i in out["pattern"]] == ["head_on", "head_on"]


def test_save_load_round_trip_and_bad_files(tmp_path, corridor):
    scenarios, _ = corridor
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    path = attack.save_failures(tmp_path / "f.npz", scenarios, keys=keys,
                                info={"pattern": np.array([0, 1, 2])}, meta={"a": 1})
    assert [q.name for q in tmp_path.iterdir()] == ["f.npz"]  # no temporary file left
    back = attack.load_failures(path)
    for a, b in zip(jax.tree.leaves(scenarios), jax.tree.leaves(back), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert back.walls == scenarios.walls
    np.testing.assert_array_equal(attack.load_failure_keys(path), keys)
    info, meta = attack.load_failure_info(path)
    assert info["pattern"].tolist() == [0, 1, 2] and meta == {"a": 1}
    # Bad files: one line naming the file.
    (tmp_path / "text.npz").write_text("not a zip\n")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    arrays = dict(np.load(path))
    arrays["crowd.positions"] = arrays["crowd.positions"][:, :3]
    np.savez(tmp_path / "shape.npz", **arrays)
    arrays = dict(np.load(path))
    arrays["goal"] = arrays["goal"] * np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    for name in ("missing.npz", "text.npz", "other.npz", "shape.npz", "nan.npz"):
        with pytest.raises(ValueError) as e:
            attack.load_failures(tmp_path / name)
        assert name in str(e.value) and "\n" not in str(e.value)


def test_settings_come_from_the_config_tree(tmp_path):
    """The attack's settings are the tree's attack section: --set attack.*, --steps, a
    previous attack.json through --config; a bad key is one line (exit 2)."""
    import shine_cli
    from shine_cli import attack as cli
    from shine_cli import config
    from shine_jax.overrides import ConfigError

    args = shine_cli.build_parser().parse_args(
        ["attack", "--steps", "5", "--set", "attack.box.position_x=3",
         "--set", "attack.step_size=0.2"])

    tree = config.resolve(args, cli.base_tree(), values={"attack.steps": args.steps})
    assert tree.attack.box.position_x == 3.0 and tree.attack.step_size == 0.2
    assert tree.attack.steps == 5
    f = tmp_path / "attack.json"
    f.write_text(json.dumps({"config": {"attack": {"restart_steps": 3, "box": {"lane": 0.5}}}}))
    tree = config.resolve_tree(cli.base_tree(), files=[str(f)])
    assert tree.attack.restart_steps == 3 and tree.attack.box.lane == 0.5
    with pytest.raises(ConfigError) as e:
        config.resolve_tree(cli.base_tree(), assignments=["attack.stepsize=1"])
    assert "attack.step_size" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow  # 42 s of CI; the arms at equal budget: tests/test_attack_cem.py
def test_tiny_attack_runs_end_to_end_and_is_deterministic(tmp_path):
    """lmpcc on 2 corridor episodes, 2 iterations of a 4-step rollout, validated on the
    kinematic plant over 40 steps: every file is written, the accounting adds up, and the
    same key gives the same iteration."""
    from shine_cli import config

    tree = config.resolve_tree(config.bench_base(), values={
        "episodes": 2, "env.plant": "kinematic", "env.timeout_steps": 40})
    ctx = attack.setup(tree, "lmpcc", CFG)
    result = attack.run(tree, planner="lmpcc", out=tmp_path, progress=False,
                        log=lambda *a: None, prepared=ctx)
    s0 = ctx.attack.init(ctx.box)
    iterate = ctx.attack.compiled(ctx.scenarios, ctx.keys, ctx.box)[0]  # run()'s, cached
    runs = [iterate(s0, jax.random.PRNGKey(k), ctx.scenarios, ctx.keys, ctx.box)
            for k in (5, 5, 6)]
    for a, b in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(runs[0][0].u), np.asarray(runs[2][0].u))
    for name in ("attack.json", "failures.npz", "iid_failures.npz", "failures.png"):
        assert (tmp_path / name).is_file(), name
    doc = json.loads((tmp_path / "attack.json").read_text())
    acc = doc["accounting"]
    assert acc["proposals"] == 4 and acc["finite_proposals"] + acc["rejected_nonfinite"] == 4
    assert acc["iid_replays"] == int(np.ceil(acc["evaluations_forward_equivalents"]))
    assert doc["rates"]["attack"]["evaluations"] == pytest.approx(
        acc["evaluations_forward_equivalents"])
    assert doc["config"]["episodes"] == 2 and doc["config"]["attack"]["horizon"] == 4
    assert set(doc["patterns"]["attack"]["approach"]) == set(attack.PATTERNS)
    assert attack.load_failures(tmp_path / "failures.npz").crowd.mask.shape[0] == \
        result["accounting"]["validated_failures"]


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# the failures file's round trip in CI:
# this file's other tests.
@pytest.mark.slow
def test_bench_replays_a_failures_file_episode_for_episode(tmp_path, capsys):
    """`shine bench --scenarios FILE` runs the file's episodes with its keys: written from the
    bench's own episodes and keys, it gives the bench's episodes.csv line for line; a missing
    file is one line, exit 1."""
    import shine_cli
    from shine_sim import env as env_lib
    from shine_sim.scenarios import episode_keys

    scenarios = env_lib.make_scenarios("corridor", 0, 2, 12)
    keys = jax.random.split(jax.random.fold_in(episode_keys(0, 1)[0], 1), 2)
    failures = attack.save_failures(tmp_path / "f.npz", scenarios, keys=keys)
    # the Social Force robot: the cheapest closed loop to compile (the replay is planner-blind)
    common = ["--planners", "social_force", "--set", "env.plant=kinematic",
              "--set", "env.timeout_steps=30"]
    assert shine_cli.main(["bench", "--episodes", "2", "--out", str(tmp_path / "a")]
                          + common) == 0
    assert shine_cli.main(["bench", "--episodes", "7", "--scenarios", str(failures),
                           "--out", str(tmp_path / "b")] + common) == 0
    a = (tmp_path / "a" / "episodes.csv").read_text()
    b = (tmp_path / "b" / "episodes.csv").read_text()
    assert a == b and len(a.splitlines()) == 3
    doc = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert doc["run"]["scenarios_file"] == str(failures)
    capsys.readouterr()
    assert shine_cli.main(["bench", "--scenarios", str(tmp_path / "none.npz"),
                           "--out", str(tmp_path / "c")] + common) == 1
    err = capsys.readouterr().err.strip()
    assert "none.npz" in err and "\n" not in err and not (tmp_path / "c").exists()
