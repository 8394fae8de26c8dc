"""benchmarks.profile and benchmarks.hlo_stats at tiny sizes on the CPU."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import pytest

from benchmarks import hlo_stats, profile


def test_hlo_stats_weights_while_bodies_by_trip_count():
    def f(x):
        return jax.lax.fori_loop(0, 10, lambda i, y: jnp.tanh(y @ x), x)

    x = jnp.ones((16, 16))
    compiled = jax.jit(f).lower(x).compile()
    stats = hlo_stats.hlo_stats(compiled.as_text())
    assert stats["while_loops"] == 1 and stats["while_trip_counts"] == [10]
    # 10 trips of a 16 x 16 x 16 matmul (8192 FLOPs) and a tanh (256 elements).
    assert 10 * (8192 + 256) <= stats["flops_est"] <= 10 * (8192 + 256) + 100
    assert stats["kernels_dynamic"] >= 10 and stats["bytes_est"] > 0
    assert 0.0 <= hlo_stats.cache_resident_fraction(stats, 1e9) <= 1.0


@pytest.mark.slow  # ~27 s on the 2-core CPU (compiles of guidance and the MPC)
def test_profile_tiny_guidance_and_mpc(tmp_path):
    args = profile.parse_args(["--out", str(tmp_path), "--batches", "2", "--repeats", "1",
                               "--parts", "guidance,mpc,mpc_step", "--mpc-variants", "fixed",
                               "--no-phases", "--no-ceilings",
                               "--set", "planner.mpc.outer_iterations=2"])
    profile.run(args)
    report = json.loads((tmp_path / "profile.json").read_text())
    assert (tmp_path / "profile.md").read_text().startswith("| part |")
    parts = {r["part"] for r in report["rows"]}
    assert parts == {"guidance", "mpc:fixed", "mpc_step"}
    assert [r["phase"] for r in report["rows"] if r["part"] == "mpc_step"] == ["gn_step"]
    for row in report["rows"]:
        assert row["batch"] == 2 and row["seconds"] > 0 and row["compile_s"] > 0
        assert row["cost"]["flops"] > 0 and row["cost"]["bytes_accessed"] > 0
        assert row["hlo"]["flops_est"] > 0 and row["hlo"]["kernels_dynamic"] > 0
        assert row["hlo"]["instructions"] > 0 and "while_loops" in row["hlo"]
        assert 0.0 <= row["l2_resident_fraction"] <= 1.0
    assert report["peaks"] is None  # CPU: no datasheet floors
    assert profile.peaks_for("NVIDIA H100 80GB HBM3")["bytes_per_s"] == 3.35e12
    assert profile.peaks_for("NVIDIA H200")["bytes_per_s"] == 4.8e12


def test_against_profiles_the_old_path_beside_each_row(capsys):
    """--against KEY=VALUE: the variant's tree is the run's tree with that setting changed
    (here the per-step guidance tests the straight wires replaced); a bad key is one line."""
    from shine_cli.config import offline_base

    args = profile.parse_args(["--out", "unused", "--set", "planner.v_max=1.2",
                               "--against", "planner.straight_wires=false"])
    tree = profile._against(args, offline_base())
    assert tree.planner.guidance.straight_wires is False and tree.planner.v_max == 1.2
    assert offline_base().planner.guidance.straight_wires is True
    bad = profile.parse_args(["--out", "unused", "--against", "planner.nope=1"])
    with pytest.raises(SystemExit) as e:
        profile._against(bad, offline_base())
    assert e.value.code == 2 and "--against: unknown config key" in capsys.readouterr().err
