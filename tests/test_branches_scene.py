"""Counterfactual branches in a hand-made closed-loop scene where forcing one class collides and
forcing another does not, and the oracle picks the safe one (issue 37's acceptance test).

The scene, "the plug" (ORCA humans, to whom the robot is invisible, as in CrowdNav; kinematic
plant; gmpcc on exact observations with constant-velocity prediction, config.bench_base):

- The robot starts at (0, 0) facing +x, goal (14, 0); at 1.5 m/s it is at x = 1.5 t - 0.87.
- H1 and H2 walk side by side head-on at 1.3 m/s, from (12, -0.85) and (12, +0.85), straight to
  x = -12: a lane |y| < 0.85 - 0.525 = 0.325 between them that the robot's straight line takes
  (the planner keeps 0.325 + 0.3 = 0.625 m, |y| < 0.225). They reach the robot at t = 4.6 s,
  x = 6.0. ORCA keeps them apart (parallel at 1.7 m, no conflict), so the lane never closes.
- H3 walks 1.5 m behind H2 in H2's lane (from (13.5, 0.85)), hidden behind H2 for the
  constant-velocity prediction. At t = 3.8 s (the robot 2.3 m from the pair, 0.8 s from it) H3
  steps into the lane: its goal becomes (7.66, 0), 0.9 m ahead at y = 0 (45 degrees, 0.9 m/s
  sideways at first, slowing inside ORCA's 1 m goal radius: at (7.91, 0.23) at 4.8 s), and at
  4.8 s it walks on to (-12, 0), down the lane at y = 0.22 and 1.3 m/s. It never conflicts with
  H1 or H2 in ORCA (1.5 m behind them), and it does not see the robot.

The decision: the replan at t = 2.95 s (step 59): the robot at (3.55, 0) at 1.5 m/s, the pair
4.6 m ahead, H3 6.1 m ahead still in H2's lane. Its valid classes (measured): the lane (between
H1 and H2, the straight way: the planner's own choice), right of H1 (|y| > 0.85 + 0.625) and
left of H2 and H3. Forced and held for 3 s:

- the lane collides (measured: 2.35 s into the branch, t = 5.3 s, at (6.81, 0.35), least centre
  distance 0.478 m < 0.525): when H3 turns, the robot is 0.8 s from the pair and committed to
  the lane (it drove 3.26 m in the 2.35 s); it cannot leave the 0.65 m lane while the pair is
  abreast, nor reverse (v_min = 0), and H3 walks down the lane into it just past the pair.
- right of H1 is clear (measured: ends at (7.45, -1.40), least distance 0.617 m: the planner's
  margin, progress 3.76 m against the lane's 3.25 m).
- left of H2 and H3 is not realized: the robot drives the lane again and collides as the lane.

So the oracle (no collision first) picks the class around the pair, the planner as run (the
lane) is the branch that collides, and summarize counts one decision that matters.
"""

import dataclasses

import jax
import numpy as np
import pytest

from shine_lab import branches as br

HALF_GAP = 0.85  # m, H1 and H2 at y = -+HALF_GAP
SPEED = 1.3  # m/s, every human
TURN = 3.8  # s, H3 steps into the lane


def plug_scene():
    """The scene of the module docstring (three ORCA humans, two goal switches for H3)."""
    from shine_sim import scenario as sc

    x0, stagger, ahead = 12.0, 1.5, 0.9
    x3 = x0 + stagger
    turn_at = x3 - SPEED * TURN - ahead  # 0.9 m ahead of where H3 is at TURN
    never = [[sc.NEVER, sc.NEVER]]
    return sc.build(
        (0.0, 0.0, 0.0), (14.0, 0.0),
        [[x0, -HALF_GAP], [x0, HALF_GAP], [x3, HALF_GAP]],
        [[-12.0, -HALF_GAP], [-12.0, HALF_GAP], [-12.0, HALF_GAP]], [SPEED] * 3,
        goal_radius=0.5,
        switch_times=[never[0], never[0], [TURN, TURN + 1.0]],
        switch_goals=[[[-12.0, -HALF_GAP]] * 2, [[-12.0, HALF_GAP]] * 2,
                      [[turn_at, 0.0], [-12.0, 0.0]]])


@pytest.mark.slow  # about 90 s on 2 busy CPU cores (compiles the collect and the branch loop)
def test_the_oracle_avoids_the_class_that_the_plug_walks_into():
    from shine_cli import config
    from shine_sim.evaluation import bench

    tree = config.bench_base()
    ecfg = dataclasses.replace(tree.env, timeout_steps=120, plant="kinematic", crowd="orca")
    assert not ecfg.orca.robot_visible  # the humans do not make room
    held = br.Held(bench.make_planner("gmpcc", tree.planner))
    scen = jax.tree.map(lambda x: x[None], plug_scene())
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    cfg = br.BranchConfig(horizon=3.0, every=3.0, decisions=1, hold="held")  # step 59
    d = br.collect(held, scen, ecfg, keys, config=cfg)
    o = br.run_branches(held, scen, ecfg, d, config=cfg)

    assert int(d.t[0, 0]) == 59 and bool(d.running[0, 0])
    valid = np.asarray(d.valid[0, 0])
    collided = np.asarray(o.collided[0, 0])
    min_d = np.asarray(o.min_distance[0, 0])
    end_y = np.asarray(o.end_pose[0, 0, :, 1])
    ks = np.flatnonzero(valid)
    hit, clear = ks[collided[ks]], ks[~collided[ks]]
    assert hit.size and clear.size, (collided, valid)
    assert np.all(min_d[hit] < ecfg.collision_distance)
    assert np.all(min_d[clear] >= ecfg.collision_distance)
    # The colliding branches stayed in the lane; a clear one drove around the pair.
    assert np.all(np.abs(end_y[hit]) < HALF_GAP), end_y
    assert np.any(np.abs(end_y[clear]) > HALF_GAP + 0.3), end_y

    best, equivalent = (np.asarray(x)[0, 0] for x in br.oracle(o, d.valid, config=cfg))
    assert valid[best] and not collided[best]
    assert equivalent[best] and not np.any(collided[equivalent])
    assert min_d[best] >= cfg.clearance_target

    # As run, the planner took the lane: its branch is one that collides, the oracle's is not.
    chosen = int(d.chosen[0, 0])
    assert chosen in hit and not equivalent[chosen]
    table = br.summarize(d, o, config=cfg, kind="gmpcc")
    counts = {name: (r["k"], r["n"]) for name, r in table["branch_collisions"].items()}
    assert counts == {"any_class": (1, 1), "oracle": (0, 1), "as_run": (1, 1)}
    assert (table["matter"]["k"], table["matter"]["n"]) == (1, 1)
    assert table["selectors"]["gmpcc"]["all"]["k"] == 0  # as run it missed the oracle
