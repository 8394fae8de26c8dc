"""benchmarks.derivative_check at tiny sizes: the MPC command's derivatives against central
differences on one easy problem, the plateau rule, and the script's JSON."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import derivative_check as dc
from shine_cli.config import robot_planner
from shine_jax import mpc
from shine_jax.prediction import constant_velocity


def _easy_batch(config):
    """One pedestrian walking toward the robot just left of its path (its constraint is
    active, the turn rate is not at its bound), as a batch of one, and one unit direction."""
    paths = constant_velocity(jnp.array([[3.5, -0.2]]), jnp.array([[-0.3, 0.0]]),
                              steps=config.horizon_steps, dt=config.dt)
    p = mpc.make_problem(jnp.array([0.0, 0.0, 0.0, 1.0]), jnp.array([8.0, 0.0]), paths,
                         config=config)
    d = jnp.ones_like(p.obstacles)
    return jax.tree.map(lambda x: x[None], p), (d / jnp.linalg.norm(d))[None, None]


# Both cases are slow (the unrolled one 22-39 s on 2 cores, 2026-12-24, cut for CI's budget):
# the implicit derivative against central differences is tests/test_gradients.py's
# test_mpc_derivatives_match_central_differences (slow too) and, in CI, inside tests/test_diff.py's
# closed-loop derivative; the unrolled case is only here, and
# `python -m benchmarks.derivative_check` measures both on random crowd problems.
@pytest.mark.parametrize("variant", [pytest.param("converged", marks=pytest.mark.slow),
                                     pytest.param("unrolled", marks=pytest.mark.slow)])
def test_derivatives_agree_with_central_differences_on_an_easy_problem(variant):
    """Converged solver: the implicit derivative is the command's; shipped budget: the
    unrolled derivative is the returned command's (float64, eps 1e-4 and 1e-3 agree)."""
    shipped = robot_planner().mpc
    with jax.enable_x64(True):
        batch, dirs = _easy_batch(shipped)
        config = {"converged": dc.converged_config(shipped),
                  "unrolled": dataclasses.replace(shipped, derivative="unrolled")}[variant]
        derivative = dc.reverse_mode(batch, dirs, config)[0]
        fd, active, _ = dc.central_differences(batch, dirs, config, eps=(1e-3, 1e-4))
        reference, _, spread = dc.plateau(fd[0])
        assert spread < dc.PLATEAU_TOL and not active.any()
        assert abs(reference[0, 1]) > 10 * dc.FLOOR  # omega moves with the pedestrian
        assert dc.relative_error(derivative, reference) < 0.01, (config, derivative, fd)


def test_plateau_picks_the_stable_pair():
    diffs = np.array([[3.0], [2.0], [1.0], [1.001], [5.0]])  # step too large ... noise
    value, index, spread = dc.plateau(diffs)
    assert index == 3 and value[0] == pytest.approx(1.0005) and spread < 1e-3
    assert dc.relative_error(np.zeros(2), np.full(2, 1e-5)) < 0.1  # both below FLOOR


@pytest.mark.slow
def test_script_writes_the_figures_and_the_commit(tmp_path):
    """Two problems end to end (about a minute on two CPU cores: compiles six variants)."""
    assert dc.main(["--problems", "2", "--directions", "1", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "derivative_check.json").read_text())
    for key in ("commit", "date", "device", "command", "seconds", "figures",
                "figures_nontrivial", "reasons", "rows", "mpc_config", "tolerance"):
        assert key in report, key
    head = report["figures"][report["headline"]]
    assert head["n"] == 2 and 0.0 <= head["share_agreeing"] <= 1.0
    assert set(report["reasons"]) == set(dc.REASONS)
    assert report["mpc_config"]["on_failure"] == "least_violation"  # the shipped planner's
    assert sum(report["reasons"].values()) == sum(not r["agrees"] for r in report["rows"])
