"""Export and runtime: artifact round trip equals the in-process step, input checks, corrupt
files, NaN at the boundary, atomic writes, no flax on the robot side, the CLI glue."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import shine_cli
from shine_cli import export as cli_export
from shine_jax import artifact as file_format
from shine_jax import checkpoint, export, latency, runtime
from shine_jax.errors import ShineError
from shine_jax.runtime import CheckpointError, UserError

REPO = Path(__file__).resolve().parents[1]
SMALL = {"guidance": {"n_samples": 16}}


@pytest.fixture(scope="module")
def planner():
    return export.build_planner("shine", params="random", **SMALL)


@pytest.fixture(scope="module")
def scene(planner):
    return export.example_inputs(seed=0, planner=planner)


@pytest.fixture(scope="module")
def artifact(planner, scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("artifact") / "shine.step"
    state, obs = scene
    return export.write_artifact(path, planner, example_state=state, example_observation=obs,
                                 platforms=("cpu",), meta={"weights": "random"})


@pytest.fixture(scope="module")
def loaded(artifact):
    return runtime.load(artifact)


@pytest.fixture(scope="module")
def lmpcc():
    p = export.build_planner("lmpcc")
    obs = export.blank_observation(12)
    return p, p.init(obs), obs


def _close(a, b, what):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5, err_msg=what)


def _one_line(excinfo):
    text = str(excinfo.value)
    assert text and "\n" not in text
    return text


def test_example_scene_has_history(planner, scene):
    state, obs = scene
    assert obs.pedestrian_positions.shape == (12, 2) and bool(obs.pedestrian_mask.all())
    assert bool(state.robot_present.all()) and bool(state.pedestrian_present.all())
    assert int(state.steps) == planner.config.buffer_length + 3


def test_loaded_step_matches_reference(planner, scene, loaded, artifact):
    state, obs = scene
    command, new_state, info = loaded(*runtime.flatten_inputs(state, obs))
    ref_command, ref_state, ref_info = export.reference_step(state, obs, planner)
    _close(command, ref_command, "command")
    assert isinstance(new_state, list) and len(new_state) == len(loaded.state_names)
    for name, a, b in zip(loaded.state_names, new_state, jax.tree_util.tree_leaves(ref_state),
                          strict=True):
        _close(a, b, name)
    ref = runtime.named_leaves(ref_info)
    assert list(info) == list(ref)
    for name, value in ref.items():
        _close(info[name], value, name)
    assert np.all(np.isfinite(np.asarray(command)))
    # Dict and pytree forms give the same step and return the state in their own form.
    d_cmd, d_state, _ = loaded(dict(zip(loaded.state_names, jax.tree_util.tree_leaves(state),
                                        strict=True)),
                               dict(zip(loaded.observation_names,
                                        jax.tree_util.tree_leaves(obs), strict=True)))
    t_cmd, t_state, _ = loaded(state, obs)
    assert isinstance(d_state, dict) and list(d_state) == loaded.state_names
    assert type(t_state) is type(state)
    _close(d_cmd, command, "dict form")
    _close(t_cmd, command, "pytree form")
    assert [p.name for p in artifact.parent.iterdir()] == ["shine.step"]  # no temporary left


def test_header(artifact, planner):
    head = runtime.read_header(artifact)
    assert artifact.read_bytes().startswith(runtime.MAGIC)
    assert head["format"] == "shine-jax-step" and head["version"] == 2
    assert head["planner"]["kind"] == "shine" and head["planner"]["pedestrian_slots"] == 12
    assert head["planner"]["weights_sha256"] == export.weights_fingerprint(planner.params)
    assert head["platforms"] == ["cpu"] and head["jax_version"] == jax.__version__
    assert head["config"]["guidance"]["n_samples"] == 16 and head["meta"] == {"weights": "random"}
    names = [s["name"] for s in head["inputs"]["state"]]
    assert names[:2] == ["key", "steps"] and "kalman.mean" in names
    assert [s["name"] for s in head["outputs"]["state"]] == names
    assert head["outputs"]["command"] == {"name": "command", "shape": [2], "dtype": "float32"}
    assert {"invalid_input", "fallback", "plan"} <= {s["name"] for s in head["outputs"]["info"]}


def test_init_matches_planner(loaded, planner, scene):
    _, obs = scene
    fresh = loaded.init(obs, seed=3, form="dict")
    expected = runtime.named_leaves(planner.init(obs, key=jax.random.PRNGKey(3)))
    assert list(fresh) == list(expected)
    for name, value in expected.items():
        _close(fresh[name], value, name)


def test_wrong_shape_and_dtype(loaded, scene):
    state, obs = runtime.flatten_inputs(*scene)
    bad = list(obs)
    bad[0] = np.zeros(2, np.float32)  # robot_pose
    with pytest.raises(UserError) as e:
        loaded(state, bad)
    assert "'robot_pose'" in _one_line(e) and "(3,)" in str(e.value) and "(2,)" in str(e.value)
    bad = list(state)
    bad[1] = np.zeros((), np.float32)  # steps is int32
    with pytest.raises(UserError) as e:
        loaded(bad, obs)
    assert "'steps'" in _one_line(e) and "int32" in str(e.value) and "float32" in str(e.value)
    with pytest.raises(UserError, match="missing leaf 'goal'"):
        loaded(state, {n: v for n, v in zip(loaded.observation_names, obs, strict=True)
                       if n != "goal"})
    with pytest.raises(UserError, match="expected 7 leaves"):
        loaded(state, obs[:-1])


def test_fed_back_state_skips_the_checks_and_a_changed_leaf_does_not(loaded, scene):
    """The robot's loop: the state the step returned, passed back as it is, is trusted (the
    same commands as after the full checks); any other leaf in its place is checked again."""
    state, obs = runtime.flatten_inputs(*scene)
    cmd1, new_state, _ = loaded(state, obs)
    cmd2, again, _ = loaded(new_state, obs)  # fed back: the fast path
    fresh = [np.asarray(x) for x in new_state]  # the same values, host copies: checked
    cmd3, _, _ = loaded(fresh, obs)
    np.testing.assert_array_equal(np.asarray(cmd2), np.asarray(cmd3))
    bad = list(again)
    bad[1] = np.zeros((), np.float32)  # steps is int32
    with pytest.raises(UserError, match="'steps'"):
        loaded(bad, obs)
    bad_obs = list(obs)
    bad_obs[0] = np.zeros(2, np.float32)
    with pytest.raises(UserError, match="'robot_pose'"):
        loaded(again, bad_obs)  # observations are always checked
    as_dict = dict(zip(loaded.state_names, again, strict=True))  # README's form="dict" loop
    _, out, _ = loaded(as_dict, obs)
    cmd5, _, _ = loaded(out, obs)
    assert isinstance(out, dict) and np.all(np.isfinite(np.asarray(cmd5)))
    with pytest.raises(UserError, match="missing leaf"):
        loaded({k: v for k, v in out.items() if k != "steps"}, obs)


def test_corrupt_truncated_foreign_and_missing_files(artifact, tmp_path):
    data = artifact.read_bytes()
    cases = {
        "truncated": data[: len(data) - 100],
        "checksum": data[:-10] + bytes(b ^ 0xFF for b in data[-10:]),
        "not a shine-jax-step": b"PK\x03\x04" + data[4:],
        "version 3": data.replace(b'"version":2', b'"version":3', 1),
        # an edited (or bit-flipped) value in the header, still valid JSON
        "corrupt artifact header (checksum mismatch)": data.replace(b'"n_samples":16',
                                                                    b'"n_samples":17', 1),
        "corrupt artifact header": data.replace(b'"inputs"', b'"inputz"', 1),
        "no end of header": data[:200],
    }
    for expected, blob in cases.items():
        path = tmp_path / f"{expected.replace(' ', '_')}.step"
        path.write_bytes(blob)
        with pytest.raises(CheckpointError) as e:
            runtime.load(path)
        assert expected in _one_line(e), (expected, str(e.value))
    with pytest.raises(CheckpointError, match="not found"):
        runtime.load(tmp_path / "nope.step")


def test_nan_pedestrian_gives_finite_command(loaded, scene):
    state, obs = scene
    positions = np.asarray(obs.pedestrian_positions).copy()
    positions[0] = np.nan
    velocities = np.asarray(obs.pedestrian_velocities).copy()
    velocities[1] = np.inf
    command, new_state, info = loaded(state, obs.replace(pedestrian_positions=positions,
                                                         pedestrian_velocities=velocities))
    assert np.all(np.isfinite(np.asarray(command)))
    assert not bool(info["invalid_input"])
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(new_state)
               if np.issubdtype(np.asarray(x).dtype, np.floating))


def test_nan_robot_pose_brakes_and_flags(loaded, scene):
    state, obs = scene
    v0 = float(obs.robot_velocity[0])
    command, new_state, info = loaded(state, obs.replace(
        robot_pose=np.array([np.nan, 0.0, 0.0], np.float32)))
    command = np.asarray(command)
    assert np.all(np.isfinite(command))
    assert 0.0 <= command[0] < v0 and command[1] == 0.0  # brake: slower, straight
    assert bool(info["invalid_input"]) and bool(info["fallback"])
    floats = [np.asarray(x) for x in jax.tree_util.tree_leaves(new_state)
              if np.issubdtype(np.asarray(x).dtype, np.floating)]
    assert all(np.all(np.isfinite(x)) for x in floats)  # the state is not poisoned
    command, _, info = loaded(new_state, obs)  # and the next good observation plans again
    assert np.all(np.isfinite(np.asarray(command))) and not bool(info["invalid_input"])


def test_write_is_atomic(lmpcc, tmp_path, monkeypatch):
    planner, state, obs = lmpcc
    path = tmp_path / "a.step"
    path.write_bytes(b"old")

    def fail(*_):
        raise OSError("disk full")

    monkeypatch.setattr(export.atomic.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        export.write_artifact(path, planner, example_state=state, example_observation=obs,
                              platforms=("cpu",))
    assert [p.name for p in tmp_path.iterdir()] == ["a.step"] and path.read_bytes() == b"old"
    monkeypatch.undo()
    export.write_artifact(path, planner, example_state=state, example_observation=obs,
                              platforms=("cpu",))
    assert [p.name for p in tmp_path.iterdir()] == ["a.step"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    assert runtime.read_header(path)["planner"]["kind"] == "lmpcc"


def test_platforms(lmpcc, tmp_path):
    planner, state, obs = lmpcc
    both = export.write_artifact(tmp_path / "both.step", planner, example_state=state,
                                 example_observation=obs, platforms=("cpu", "cuda"))
    assert runtime.read_header(both)["platforms"] == ["cpu", "cuda"]
    runtime.load(both)  # runs here (cpu)
    gpu_only = export.write_artifact(tmp_path / "gpu.step", planner, example_state=state,
                                     example_observation=obs, platforms=("cuda",))
    if all(d.platform == "cpu" for d in jax.devices()):
        with pytest.raises(CheckpointError, match="cannot run on cpu"):
            runtime.load(gpu_only)
    with pytest.raises(UserError, match="unknown platform"):
        export.export_step(planner, state, obs, platforms=("metal",))
    assert export.default_platforms()[0] == "cpu"


def test_runtime_needs_no_flax(artifact, scene, tmp_path):
    obs = runtime.named_leaves(scene[1])
    np.savez(tmp_path / "obs.npz", **{k: np.asarray(v) for k, v in obs.items()})
    code = (
        "import sys, numpy as np\n"
        "import shine_jax.runtime as r\n"
        f"step = r.load({str(artifact)!r})\n"
        f"obs = dict(np.load({str(tmp_path / 'obs.npz')!r}))\n"
        "state = step.init(obs)\n"
        "assert len(state) == len(step.state_names)\n"
        "bad = [m for m in ('flax', 'shine_jax.planner', 'shine_jax.export', 'mujoco')\n"
        "       if m in sys.modules]\n"
        "assert not bad, bad\n"
        "print('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


def test_artifact_pack_unpack_round_trip():
    """The shared file format: format and version lead the header, payloads come back whole."""
    leaf = {"name": "command", "shape": [2], "dtype": "float32"}
    head = {"version": 7, "platforms": ["cpu"], "inputs": {"state": [leaf], "observation": []},
            "outputs": {"command": leaf, "state": [leaf], "info": []}}
    payloads = [("step", b"\x00step\n"), ("init", b"")]
    data = file_format.pack(head, payloads)
    assert data.startswith(file_format.MAGIC + b',"version":2,"platforms"')
    assert data.split(b"\n", 1)[0].endswith(b'"}') and b'"header_sha256":"' in data
    got, out = file_format.unpack(data, "memory")
    assert out == dict(payloads) and got["functions"][0]["bytes"] == 6
    assert runtime.read_header is file_format.read_header and runtime.MAGIC is file_format.MAGIC


def test_export_and_runtime_do_not_import_each_other():
    """Both sit on shine_jax.artifact; neither imports the other, not even lazily."""
    import ast

    for name, other in (("export", "runtime"), ("runtime", "export"), ("artifact", "export"),
                        ("artifact", "runtime")):
        tree = ast.parse((REPO / "shine_jax" / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            assert f"shine_jax.{other}" not in names, (name, other, ast.unparse(node))


def test_build_planner_errors(planner, monkeypatch, tmp_path):
    with pytest.raises(UserError, match="unknown planner kind"):
        export.build_planner("rrt")
    with pytest.raises(UserError, match="unknown planner config field 'speed'"):
        export.build_planner("gmpcc", speed=2.0)
    with pytest.raises(UserError, match="bad guidance config override"):
        export.build_planner("gmpcc", guidance={"samples": 3})
    p = export.build_planner("gmpcc", mpc={"horizon_steps": 20})  # applies to guidance too
    assert p.config.guidance.horizon_steps == 20 and p.params is None
    monkeypatch.setattr(checkpoint, "shipped_path", lambda name: tmp_path / f"{name}.msgpack")
    with pytest.raises(checkpoint.CheckpointError) as e:
        export.build_planner("shine")
    assert "shine train --all" in _one_line(e)
    monkeypatch.setattr(export, "_DEFAULT", {})
    keys = []
    monkeypatch.setattr(export.network, "init_params",  # skip compiling the network's init
                        lambda key, config: keys.append(np.asarray(key)) or planner.params)
    with pytest.warns(UserWarning, match="using random weights"):
        fallback = export.default_planner()
    assert fallback.config.kind == "shine" and fallback.config.prediction == "kalman"
    assert fallback.params is planner.params
    np.testing.assert_array_equal(keys[0], np.asarray(jax.random.PRNGKey(0)))


def test_export_cli(tmp_path, capsys):
    out = tmp_path / "x" / "lmpcc.step"
    assert shine_cli.main(["export", "--planner", "lmpcc", "--out", str(out), "--platforms",
                           "cpu", "--pedestrians", "5"]) == 0
    head = runtime.read_header(out)
    assert head["planner"]["kind"] == "lmpcc" and head["planner"]["pedestrian_slots"] == 5
    assert "wrote" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        shine_cli.main(["export", "--platforms", "metal"])
    assert e.value.code == 2
    assert shine_cli.main(["export", "--planner", "shine", "--checkpoint",
                           str(tmp_path / "no"), "--out", str(out)]) == 1
    assert "checkpoint not found" in capsys.readouterr().err


def test_latency_cli_writes_json(tmp_path, capsys, monkeypatch):
    timing = {"compile_s": 1.0, "p50_ms": 2.0, "p99_ms": 3.0, "mean_ms": 2.1, "min_ms": 1.9,
              "max_ms": 3.5}
    seen = {}

    def fake(kind, repeats, warmup, single_thread, device, params=None, config_overrides=None,
             against_overrides=None, against_label=""):
        seen.update(kind=kind, repeats=repeats, single_thread=single_thread)
        out = {"planner": kind, "device": "cpu", "device_kind": "cpu", "single_thread": False,
               "repeats": repeats, "warmup": warmup, "pedestrians": 12, "weights": None,
               "jax_version": jax.__version__, "in_process": timing,
               "exported": {"export_s": 0.5, **timing}}
        if against_overrides is not None:
            seen.update(straight=(config_overrides["straight_wires"],
                                  against_overrides["straight_wires"]), label=against_label)
            out.update(against={"label": against_label, **timing}, ratio_p50=1.0)
        return out

    monkeypatch.setattr(cli_export, "measure", fake)
    assert shine_cli.main(["latency", "--planner", "gmpcc", "--repeats", "3", "--out",
                           str(tmp_path)]) == 0
    assert seen == {"kind": "gmpcc", "repeats": 3, "single_thread": False}
    result = json.loads((tmp_path / "latency.json").read_text())
    assert result["exported"]["p99_ms"] == 3.0
    assert result["config"]["planner"]["kind"] == "gmpcc"
    text = capsys.readouterr().out
    assert "in-process" in text and "exported" in text and "latency.json" in text
    assert [p.name for p in tmp_path.iterdir()] == ["latency.json"]
    with pytest.raises(SystemExit):
        shine_cli.main(["latency", "--repeats", "0"])
    # --against: the same tree with one setting changed, timed beside it
    assert shine_cli.main(["latency", "--planner", "gmpcc", "--out", str(tmp_path),
                           "--against", "planner.straight_wires=false"]) == 0
    assert seen["straight"] == (True, False) and seen["label"] == "planner.straight_wires=false"
    assert "against" in capsys.readouterr().out
    assert json.loads((tmp_path / "latency.json").read_text())["against"]["p50_ms"] == 2.0
    assert shine_cli.main(["latency", "--against", "planner.nope=1"]) == 2
    assert "--against: unknown config key" in capsys.readouterr().err


def test_single_thread_flags_need_a_fresh_process():
    code = ("import os, sys\n"
            "from shine_jax import latency\n"
            "assert latency.limit_to_one_thread()\n"
            "assert latency.SINGLE_THREAD_FLAGS in os.environ['XLA_FLAGS']\n"
            "import jax; jax.numpy.ones(2).block_until_ready()\n"
            "print('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
    jax.numpy.ones(1).block_until_ready()  # this process's backend has started
    if latency.SINGLE_THREAD_FLAGS not in os.environ.get("XLA_FLAGS", ""):
        assert not latency.limit_to_one_thread()


def test_errors_are_shine_errors():
    assert issubclass(CheckpointError, ShineError) and issubclass(UserError, ShineError)


@pytest.mark.slow
def test_measure_lmpcc():
    result = latency.measure("lmpcc", repeats=5, warmup=1)
    for name in ("in_process", "exported"):
        assert result[name]["p50_ms"] > 0 and result[name]["compile_s"] > 0
    assert "exported" in latency.table(result)


def test_latency_times_the_paths_in_alternating_blocks():
    """Each path gets exactly `repeats` timed calls after its warmup, in alternating blocks,
    so a slow spell of the machine falls on both paths."""
    order = []
    calls = [(lambda i: order.append(("a", i)), (0,)), (lambda i: order.append(("b", i)), (1,))]
    times = latency._time_interleaved(calls, repeats=25, warmup=2, block=10)
    assert [len(t) for t in times] == [25, 25] and all(x >= 0 for t in times for x in t)
    timed = [name for name, _ in order[4:]]
    assert order[:4] == [("a", 0), ("a", 0), ("b", 1), ("b", 1)]
    assert timed == ["a"] * 10 + ["b"] * 10 + ["a"] * 10 + ["b"] * 10 + ["a"] * 5 + ["b"] * 5


def test_paired_p50_ratio_sees_a_real_difference_and_calls_noise_a_tie():
    """The paired block bootstrap: a path 10 % slower in every block is not a tie even when
    the machine's speed moves 2x between blocks; two draws of the same path are."""
    rng = np.random.default_rng(1)
    speed = np.repeat(rng.uniform(1.0, 2.0, 30), 10)  # the machine, block by block
    base = speed * rng.uniform(0.95, 1.05, 300)
    slower = 1.1 * speed * rng.uniform(0.95, 1.05, 300)
    r = latency.paired_p50_ratio(slower, base)
    assert not r["tie"] and 1.05 < r["ci"][0] <= r["ratio"] <= r["ci"][1] < 1.15
    assert r["blocks"] == 30
    same = latency.paired_p50_ratio(speed * rng.uniform(0.95, 1.05, 300), base)
    assert same["tie"]
    with pytest.raises(ValueError, match="at least 10 blocks"):
        latency.paired_p50_ratio(base[:95], base[:95])
