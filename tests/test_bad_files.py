"""Every file a user hands in, damaged: truncated, bit-flipped, wrong version, wrong kind, unknown
fields. Each gives a one-line error of the project's kind (ShineError) that names the file."""

import shutil

import jax
import numpy as np
import pytest
from flax import serialization

from shine_jax import checkpoint, network
from shine_jax.errors import ShineError

FLIPS = 40  # random single-bit flips per file


def one_line_naming(error: BaseException, path) -> None:
    text = str(error)
    assert "\n" not in text and str(path) in text, text


def damaged_copies(data: bytes, seed: int = 0):
    """(what, bytes): truncations at several points and random single-bit flips."""
    for frac in (0.0, 0.01, 0.5, 0.99):
        yield f"truncated at {frac:.0%}", data[: int(len(data) * frac)]
    rng = np.random.default_rng(seed)
    for bit in rng.choice(8 * len(data), size=FLIPS, replace=False):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        yield f"bit {bit} flipped", bytes(flipped)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("ck") / "net.msgpack"
    checkpoint.save(path, network.init_params(jax.random.PRNGKey(0)), network.NetworkConfig(),
                    meta={"test_scene": "eth"})
    return path


def test_damaged_checkpoints_fail_with_one_line(saved, tmp_path):
    for what, data in damaged_copies(saved.read_bytes()):
        path = tmp_path / "bad.msgpack"
        path.write_bytes(data)
        with pytest.raises(ShineError) as e:
            checkpoint.load(path)
        one_line_naming(e.value, path)
        assert what  # every damage is caught, none loads silently


def test_checkpoint_version_kind_and_fields(saved, tmp_path):
    payload = serialization.msgpack_restore(saved.read_bytes())
    cases = {
        "future version": {**payload, "version": 99},
        "unknown field": {**payload, "extra": "x"},
        "edited weights": {**payload, "params": jax.tree.map(lambda x: x * 0 + 1,
                                                             payload["params"])},
        "other format": {"format": "shine-jax-step", "version": 1},
    }
    for what, body in cases.items():
        path = tmp_path / f"{what.replace(' ', '_')}.msgpack"
        path.write_bytes(serialization.msgpack_serialize(body))
        with pytest.raises(ShineError) as e:
            checkpoint.load(path)
        one_line_naming(e.value, path)
    json_file = tmp_path / "config.json"
    json_file.write_text('{"planner": {}}')
    with pytest.raises(ShineError) as e:
        checkpoint.load(json_file)
    one_line_naming(e.value, json_file)


def test_version_1_checkpoints_still_load(saved, tmp_path):
    payload = serialization.msgpack_restore(saved.read_bytes())
    old = {k: v for k, v in payload.items() if k != "sha256"}
    path = tmp_path / "v1.msgpack"
    path.write_bytes(serialization.msgpack_serialize({**old, "version": 1}))
    params, config, meta = checkpoint.load(path)
    assert config == network.NetworkConfig() and meta == {"test_scene": "eth"}


def test_damaged_data_files_fail_with_one_line(data_dir, tmp_path):
    from shine_train import eth_ucy

    name = "biwi_hotel.txt"
    data = (data_dir / name).read_bytes()
    caught = 0
    for what, damaged in damaged_copies(data, seed=1):
        for f in eth_ucy.FILES:
            if not (tmp_path / f).exists():
                shutil.copy(data_dir / f, tmp_path / f)
        (tmp_path / name).write_bytes(damaged)
        with pytest.raises(ShineError) as e:
            eth_ucy.load_recording(name, tmp_path)
        text = str(e.value)
        assert "\n" not in text and name in text, (what, text)
        caught += 1
    assert caught == FLIPS + 4


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from shine_jax import export

    planner = export.build_planner("lmpcc")
    state, obs = export.example_inputs(seed=0, planner=planner)
    path = tmp_path_factory.mktemp("step") / "lmpcc.step"
    return export.write_artifact(path, planner, example_state=state, example_observation=obs,
                                 platforms=("cpu",))


def test_damaged_exported_steps_fail_with_one_line(exported, tmp_path):
    from shine_jax import runtime

    for what, data in damaged_copies(exported.read_bytes(), seed=2):
        path = tmp_path / "bad.step"
        path.write_bytes(data)
        with pytest.raises(ShineError) as e:
            runtime.load(path)
        one_line_naming(e.value, path)
        assert what
    with pytest.raises(ShineError) as e:  # a checkpoint handed in as an exported step
        runtime.load(checkpoint.shipped_path("eth"))
    one_line_naming(e.value, checkpoint.shipped_path("eth"))


def test_damaged_config_files_fail_with_one_line_or_parse(tmp_path):
    """A config file is text a person edits: a damaged copy either parses into a (different)
    valid tree or fails with one line naming the file; never a traceback."""
    from shine_cli.config import resolve_tree

    good = tmp_path / "run.toml"
    good.write_text('n_peds = 16\n[env]\nplant = "kinematic"\n'
                    '[planner.mpc]\nouter_iterations = 8\n')
    assert resolve_tree(files=[good]).n_peds == 16
    failed = 0
    for _, data in damaged_copies(good.read_bytes(), seed=3):
        path = tmp_path / "bad.toml"
        path.write_bytes(data)
        try:
            resolve_tree(files=[path])
        except ShineError as e:
            one_line_naming(e, path)
            failed += 1
    assert failed > FLIPS // 2
    unknown = tmp_path / "unknown.json"
    unknown.write_text('{"planner": {"mpc": {"outer_iteration": 8}}}')
    with pytest.raises(ShineError) as e:
        resolve_tree(files=[unknown])
    one_line_naming(e.value, unknown)
    assert "outer_iterations" in str(e.value)  # the nearest valid key


def test_damaged_replay_and_drl_files_fail_with_one_line(tmp_path):
    """`shine attack`'s failures files (replayed by `shine bench --scenarios`) and DRL
    checkpoints, damaged: a one-line error naming the file; a failures file whose damage hit
    only zip bookkeeping (member CRCs guard the arrays) loads exactly what was written."""
    from shine_lab import attack
    from shine_sim import env
    from shine_sim.baselines import drl

    scenarios = env.make_scenarios("corridor", 0, 2, 4)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    failures = attack.save_failures(tmp_path / "f.npz", scenarios, keys=keys,
                                    info={"episode": np.arange(2)})

    def content(path):
        return [np.asarray(x) for x in (*jax.tree.leaves(attack.load_failures(path)),
                                        attack.load_failure_keys(path),
                                        *attack.load_failure_info(path)[0].values())]

    original = content(failures)
    for _, data in damaged_copies(failures.read_bytes()):
        path = tmp_path / "bad.npz"
        path.write_bytes(data)
        try:
            loaded = content(path)
        except ValueError as e:
            one_line_naming(e, path)
            continue
        assert all(np.array_equal(a, b) for a, b in zip(loaded, original, strict=True))
    config = drl.DRLConfig()
    weights = drl.save(tmp_path / "d.msgpack", drl.init_params(jax.random.PRNGKey(0), config),
                       config)
    for _, data in damaged_copies(weights.read_bytes()):
        path = tmp_path / "bad.msgpack"
        path.write_bytes(data)
        with pytest.raises(ShineError) as e:
            drl.load(path)
        one_line_naming(e.value, path)
