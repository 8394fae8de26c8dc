"""The DRL baseline (SG-D3QN): action mapping, the encoder's masking, the replay buffer, the
circle-crossing environment and reward, a tiny training run that improves, determinism,
checkpoints and the command line's one-line errors."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from shine_cli import main
from shine_jax.errors import CheckpointError
from shine_jax.planner import Observation
from shine_sim import circle_crossing as cc
from shine_sim.baselines import drl
from shine_train import drl as drl_train
from shine_train import replay

CFG = drl.DRLConfig()


def _index(speed: int, rotation: int, config=CFG) -> int:
    return 1 + speed * config.n_rotations + rotation


def test_action_table():
    speeds, rotations = drl.action_table(CFG, 1.25)
    assert speeds.shape == rotations.shape == (81,)
    assert float(speeds[0]) == 0.0 and float(rotations[0]) == 0.0
    assert np.allclose(np.unique(np.asarray(speeds[1:])), [0.25, 0.5, 0.75, 1.0, 1.25])
    assert np.allclose(np.asarray(rotations[1:17]), np.linspace(-math.pi / 6, math.pi / 6, 16))
    assert float(speeds[_index(2, 5)]) == pytest.approx(0.75)


@pytest.mark.parametrize("mode", ["reference", "fixed"])
def test_command_mapping_on_known_inputs(mode):
    cfg = drl.DRLConfig(command=mode)
    cmd = lambda a: np.asarray(drl.command(cfg, a, cfg.v_pref))
    r0, r1 = -math.pi / 6, np.linspace(-math.pi / 6, math.pi / 6, 16)[1]  # right-most two
    assert np.allclose(cmd(0), [0.0, 0.0])  # stop
    # a gentle turn: the action's speed, omega = r / 0.25
    r7 = np.linspace(-math.pi / 6, math.pi / 6, 16)[7]
    assert np.allclose(cmd(_index(4, 7)), [1.25, r7 / 0.25], atol=1e-6)
    # hard left (|omega| > pi/2): 0.2 m/s in both modes
    assert np.allclose(cmd(_index(4, 15)), [0.2, math.pi / 1.5], atol=1e-5)
    assert np.allclose(cmd(_index(4, 14)), [0.2, -r1 / 0.25], atol=1e-5)
    right, right2 = cmd(_index(4, 0)), cmd(_index(0, 1))
    assert right[1] == pytest.approx(-math.pi / 1.5, abs=1e-5)
    if mode == "reference":  # the quirk: v = min(0.2, r / 0.25) reverses at ~ -2.1, -1.8 m/s
        assert right[0] == pytest.approx(r0 / 0.25, abs=1e-5) and right[0] < -2.0
        assert right2[0] == pytest.approx(r1 / 0.25, abs=1e-5) and -1.9 < right2[0] < -1.8
    else:
        assert right[0] == pytest.approx(0.2) and right2[0] == pytest.approx(0.2)
        all_v = np.asarray(jax.vmap(lambda a: drl.command(cfg, a, cfg.v_pref))(
            jnp.arange(81)))[:, 0]
        assert all_v.min() >= 0.0


def _world(n_humans, pad_to=None, seed=0):
    rng = np.random.default_rng(seed)
    robot = jnp.array([0.5, -1.0, 0.3, 0.4, 0.3, 1.0, 3.0, 1.0, 0.7], jnp.float32)
    humans = rng.normal(size=(n_humans, 5)).astype(np.float32)
    humans[:, 4] = 0.3
    mask = np.ones(n_humans, bool)
    if pad_to is not None:
        junk = rng.normal(size=(pad_to - n_humans, 5)).astype(np.float32) * 100
        humans = np.concatenate([humans, junk])
        mask = np.concatenate([mask, np.zeros(pad_to - n_humans, bool)])
    return drl.World(robot=robot, humans=jnp.asarray(humans), mask=jnp.asarray(mask))


def test_encoder_masking_and_any_number_of_humans():
    flat, unravel = ravel_pytree(drl.init_params(jax.random.PRNGKey(0), CFG))
    params = unravel(jax.random.uniform(jax.random.PRNGKey(1), flat.shape, minval=-0.5,
                                        maxval=0.5))  # Q starts at 0: randomise every weight
    both = jax.jit(lambda w: (drl.q_values(CFG, params["q"], w),
                              drl.predict_motion(CFG, params["motion"], w)))
    (q_base, m_base), (q_pad, m_pad) = both(_world(3)), both(_world(3, pad_to=8))
    assert np.allclose(q_base, q_pad, atol=1e-5) and np.allclose(m_base, m_pad[:3], atol=1e-5)
    (q_none, m_none), (q_masked, _) = both(_world(0)), both(_world(0, pad_to=4))
    assert q_none.shape == (81,) and np.all(np.isfinite(q_none)) and m_none.shape == (0, 4)
    assert np.allclose(q_none, q_masked, atol=1e-5)
    assert not np.allclose(q_base, q_none, atol=1e-3)  # humans do matter
    # the lookahead picks one of the top-k actions
    a, qs = jax.jit(lambda w: drl.act(CFG, params, w, CFG.discount(1.0)))(_world(3, pad_to=8))
    assert int(a) in set(np.argsort(-np.asarray(qs))[:CFG.top_k].tolist())


def test_replay_buffer_wraparound_and_sampling():
    buf = replay.init({"x": jnp.zeros((), jnp.int32), "v": jnp.zeros(2)}, capacity=5)
    add = jax.jit(replay.add)
    items = lambda ids: {"x": jnp.asarray(ids, jnp.int32),
                         "v": jnp.stack([jnp.asarray(ids, jnp.float32)] * 2, -1)}
    buf = add(buf, items([1, 2, 3]), jnp.array([True, False, True]))
    assert int(buf.size) == 2 and int(buf.position) == 2
    assert np.asarray(buf.data["x"]).tolist() == [1, 3, 0, 0, 0]
    sample = jax.jit(lambda b, k: replay.sample(b, k, 500)["x"])
    got = np.asarray(sample(buf, jax.random.PRNGKey(0)))
    assert set(got.tolist()) == {1, 3}  # never an unwritten slot
    buf = add(buf, items([4, 5, 6, 7]), jnp.ones(4, bool))  # wraps: 7 overwrites the oldest
    assert int(buf.size) == 5 and int(buf.position) == 1
    assert np.asarray(buf.data["x"]).tolist() == [7, 3, 4, 5, 6]
    assert np.asarray(buf.data["v"])[0].tolist() == [7.0, 7.0]
    buf = add(buf, items(list(range(10, 17))), None)  # more than capacity at once
    assert sorted(np.asarray(buf.data["x"]).tolist()) == [12, 13, 14, 15, 16]
    assert int(buf.position) == (1 + 7) % 5
    got = np.asarray(sample(buf, jax.random.PRNGKey(1)))
    assert set(got.tolist()) == {12, 13, 14, 15, 16}


def test_circle_crossing_reset_and_reward():
    env = cc.CircleCrossingConfig()
    s = jax.jit(lambda k: cc.reset(k, env))(jax.random.PRNGKey(3))
    pos = np.asarray(s.crowd.positions)
    assert pos.shape == (10, 2) and np.allclose(np.asarray(s.robot)[[0, 1, 5, 6]], [0, -4, 0, 4])
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(10) * 9
    assert d.min() >= 0.8 - 1e-5  # two radii + margin
    assert np.allclose(np.asarray(s.crowd.goals), -pos)
    none = cc.reset(jax.random.PRNGKey(0), dataclasses.replace(env, n_humans=0))
    assert none.crowd.positions.shape == (0, 2)

    # reward: a human crossing the robot's path within the step is a collision (point to
    # segment), one passing 0.1 m outside the radii is discomfort, arrival pays the goal bonus
    robot = jnp.array([0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 4.0, 1.0, math.pi / 2], jnp.float32)
    moved = drl.propagate_robot(robot, 1.0, 0.0, 0.25)
    assert np.allclose(np.asarray(moved)[:4], [0.0, 0.25, 0.0, 1.0], atol=1e-6)
    h0 = jnp.array([[-1.0, 0.1, 0, 0, 0.3]])
    h1 = jnp.array([[1.0, 0.1, 0, 0, 0.3]])
    w = lambda r, h: drl.World(robot=r, humans=h, mask=jnp.ones(1, bool))
    reward = jax.jit(lambda a, b: drl.step_reward(CFG, a, b))
    rew, coll, reached = reward(w(robot, h0), w(moved, h1))
    assert bool(coll) and not bool(reached)
    assert float(rew) == pytest.approx(0.2 * 0.25 - 0.25, abs=1e-5)
    far = jnp.array([[0.7, 0.25, 0, 0, 0.3]])  # surface distance 0.1 at the end
    rew, coll, _ = reward(w(robot, far), w(moved, far))
    assert not bool(coll) and float(rew) == pytest.approx(0.05 + (0.1 - 0.2), abs=1e-4)
    near_goal = robot.at[1].set(3.8)
    rew, coll, reached = reward(w(near_goal, far + 10), w(
        drl.propagate_robot(near_goal, 1.0, 0.0, 0.25), far + 10))
    assert bool(reached) and float(rew) == pytest.approx(0.2 * 0.15 + 0.25, abs=1e-4)


#: A tiny problem that a few hundred updates solve: no humans, a 2 m circle, no lookahead
#: (the untrained lookahead already reaches the goal there) and some epsilon to explore.
TINY_POLICY = drl.DRLConfig(lookahead=False)
TINY = drl_train.DRLTrainConfig(
    env=cc.CircleCrossingConfig(n_humans=0, circle_radius=2.0, time_limit=8.0), episodes=128,
    n_envs=16, batches_per_episode=8, batch_size=32, buffer_size=4096,
    target_update_episodes=32, warmup_episodes=16, eval_interval_episodes=64, eval_episodes=16,
    re3_dim=16, epsilon_start=0.5, epsilon_end=0.05, epsilon_decay_episodes=128)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("drl") / "tiny.msgpack"
    params, meta = drl_train.train(TINY_POLICY, TINY, out=out, progress=False, log=lambda s: 0)
    return params, meta, out


def test_tiny_training_improves_its_return(tiny_run):
    _, meta, out = tiny_run
    first, last = meta["history"][0], meta["history"][-1]
    assert last["return"] > first["return"] + 0.2, meta["history"]
    assert last["success_rate"] >= 0.5, meta["history"]
    assert meta["gradient_steps"] == (TINY.rounds - TINY.warmup_rounds) * 8 * 16
    assert meta["env_steps"] > 0 and meta["episodes"] == 128 and out.is_file()


def test_training_is_deterministic(tiny_run):
    params, _, _ = tiny_run
    again, _ = drl_train.train(TINY_POLICY, TINY, progress=False, log=lambda s: 0)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(again), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_checkpoint_and_planner(tiny_run, tmp_path):
    params, meta, out = tiny_run
    loaded, network, saved_meta = drl.load(out)
    assert network == TINY_POLICY.network_fields() and saved_meta["discount"] == meta["discount"]
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    planner = drl.load_planner(dataclasses.replace(CFG, weights=str(out)))
    obs = Observation(robot_pose=jnp.array([0.0, 0.5, 0.1]), robot_velocity=jnp.array([1.0, 0]),
                      goal=jnp.array([30.0, 0.0]),
                      pedestrian_positions=jnp.array([[3.0, 0.2], [jnp.nan, 0.0], [8, -1]]),
                      pedestrian_velocities=jnp.array([[-1.0, 0], [0, 0], [jnp.nan, 0]]),
                      pedestrian_mask=jnp.array([True, True, False]))
    world = planner.world(obs)
    assert np.allclose(np.asarray(world.robot)[[4, 5, 6, 7]], [0.2, 6.0, 0.0, 1.25])
    assert np.asarray(world.mask).tolist() == [True, False, False]
    step = jax.jit(planner.step)
    cmd, state, info = step(planner.init(obs), obs)
    assert cmd.shape == (2,) and np.all(np.isfinite(cmd)) and not bool(info.invalid_input)
    assert int(state.steps) == 1 and 0 <= int(state.action) < 81 and info.h.shape == (3,)
    cmd, _, info = step(state, obs.replace(robot_pose=jnp.array([jnp.nan, 0.0, 0.0])))
    assert np.allclose(cmd, 0.0) and bool(info.invalid_input)
    with pytest.raises(CheckpointError, match="drl.x_dim"):
        drl.load_planner(dataclasses.replace(CFG, x_dim=16, weights=str(out)))
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(out.read_bytes()[:-40])
    with pytest.raises(CheckpointError, match="bad.msgpack"):
        drl.load(bad)


def test_shipped_weights_load_and_drive_toward_the_carrot():
    """The shipped weights (package data, trained at the reference's budget) load with the
    default config and, with nobody around, drive forward at a finite, bounded command."""
    assert drl.shipped_path().is_file()
    planner = drl.load_planner()
    _, _, meta = drl.load(drl.shipped_path())
    assert meta["gradient_steps"] == 495_000 and meta["episodes"] == 10_000
    obs = Observation(robot_pose=jnp.zeros(3), robot_velocity=jnp.zeros(2),
                      goal=jnp.array([30.0, 0.0]), pedestrian_positions=jnp.zeros((12, 2)),
                      pedestrian_velocities=jnp.zeros((12, 2)),
                      pedestrian_mask=jnp.zeros((12,), bool))
    cmd, _, info = jax.jit(planner.step)(planner.init(obs), obs)
    assert np.all(np.isfinite(cmd)) and 0.0 < float(cmd[0]) <= 1.25 + 1e-6
    assert abs(float(cmd[1])) <= CFG.omega_max + 1e-6 and not bool(info.invalid_input)


def _run(capsys, argv):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


@pytest.mark.parametrize("assignment, words", [
    ("drl_train.episodes=0", ["drl_train", "episodes must be >= 1"]),
    ("drl.command=reverse", ["command", "fixed"]),
    ("drl_train.episode=3", ["unknown config key", "drl_train.episodes"]),
    ("drl_train.re3_beta=lots", ["drl_train.re3_beta", "number"]),
    ("drl.plan_dt=0.1", ["derived", "planner.dt"]),
])
def test_train_drl_bad_flags_are_one_line(capsys, assignment, words):
    code, out, err = _run(capsys, ["train-drl", "--set", assignment])
    assert code == 2 and out == "" and len(err) == 1, err
    assert err[0].startswith("shine train-drl: error: "), err
    for w in words:
        assert w in err[0], err


def test_train_drl_print_config_and_bench_without_weights(capsys, tmp_path):
    code, out, _ = _run(capsys, ["train-drl", "--quick", "--print-config",
                                 "--set", "drl_train.env.n_humans=3"])
    assert code == 0
    tree = json.loads(out)
    assert tree["drl_train"]["episodes"] == 32 and tree["drl_train"]["env"]["n_humans"] == 3
    assert tree["drl"]["command"] == "reference" and tree["drl"]["v_pref"] == 1.25
    code, _, err = _run(capsys, ["bench", "--planners", "drl", "--episodes", "1", "--out",
                                 str(tmp_path), "--set", f"drl.weights={tmp_path / 'no.msgpack'}"])
    assert code == 1 and len(err) == 1 and "DRL checkpoint not found" in err[0], err
