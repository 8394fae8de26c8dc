"""shine_sim.orca: ORCA pedestrians (CrowdNav's humans), against hand-computed cases and the
independent enumeration solver of benchmarks/orca_agreement.py.

Hand-computed half-planes use CrowdNav's values: combined radius 0.62 m (2 x (0.3 + 0.01)),
time horizon 5 s, v_pref 1 m/s, dt 0.05 s.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import orca_agreement as ref
from shine_sim import orca
from shine_sim.social_force import CrowdState

CFG = orca.ORCAConfig()
new_velocities = jax.jit(orca.new_velocities, static_argnames="config")
step = jax.jit(orca.step, static_argnames="config")
_solve = jax.jit(orca.solve)


def solve(points, directions, valid, preferred, max_speed):
    return _solve(points, directions, valid, preferred=preferred, max_speed=max_speed)


def _state(pos, vel=None, goals=None, speed=1.0, mask=None) -> CrowdState:
    pos = np.asarray(pos, np.float32).reshape(-1, 2)
    n = len(pos)
    f32 = lambda a: jnp.asarray(a, jnp.float32).reshape(-1, 2)
    return CrowdState(positions=f32(pos),
                      velocities=f32(np.zeros((n, 2)) if vel is None else vel),
                      goals=f32(pos if goals is None else goals),
                      desired_speed=jnp.broadcast_to(jnp.asarray(speed, jnp.float32), (n,)),
                      mask=jnp.ones(n, bool) if mask is None else jnp.asarray(mask))


def _rollout(state, n_steps, config=CFG):
    @jax.jit
    def run(s):
        def body(s, _):
            s = orca.step(s, None, None, config)
            return s, s.positions
        return jax.lax.scan(body, s, None, length=n_steps)

    final, traj = run(state)
    return final, np.asarray(traj)


def test_lone_agent_walks_at_v_pref_then_stops_at_goal():
    final, traj = _rollout(_state([[0.0, 0.0]], goals=[[5.0, 0.0]]), 380)
    # 1 m/s until 1 m before the goal (80 steps of 0.05 s), then speed = distance: d *= 0.95
    np.testing.assert_allclose(traj[79, 0], [4.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(traj[39, 0], [2.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(traj[179, 0], [5.0 - 0.95**100, 0.0], atol=2e-5)
    np.testing.assert_allclose(np.asarray(final.positions[0]), [5.0, 0.0], atol=1e-4)
    assert float(jnp.linalg.norm(final.velocities[0])) < 1e-4


@pytest.mark.parametrize("offset", [0.01, 0.3])
def test_head_on_agents_pass_without_contact(offset):
    state = _state([[-3.0, 0.0], [3.0, offset]], goals=[[3.0, 0.0], [-3.0, offset]])
    final, traj = _rollout(state, 300)
    gap = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=-1)
    assert gap.min() >= 2 * CFG.radius  # 0.6 m: never in contact (ORCA keeps ~0.62 m)
    assert np.abs(traj[:, :, 1]).max() > 0.1  # they stepped aside: a pass, not a stop
    np.testing.assert_allclose(np.asarray(final.positions),
                               [[3.0, 0.0], [-3.0, offset]], atol=0.05)


def test_exactly_symmetric_head_on_slows_down_on_the_axis():
    # ORCA's known standoff: with no lateral offset every half-plane is normal to the axis, so
    # the two brake toward each other on it (CrowdNav's symmetry-breaking noise is disabled)
    state = _state([[-3.0, 0.0], [3.0, 0.0]], goals=[[3.0, 0.0], [-3.0, 0.0]])
    final, traj = _rollout(state, 300)
    gap = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=-1)
    assert gap.min() >= 2 * CFG.orca_radius - 1e-4
    np.testing.assert_array_equal(traj[:, :, 1], 0.0)
    assert float(jnp.max(jnp.abs(final.velocities))) < 0.05  # nearly stopped, 0.88 m apart


def test_cutoff_half_plane_projection_by_hand():
    # neighbour at rest 2 m ahead: the cut-off disc (0.4, 0) radius 0.124 gives u = (0.276, 0),
    # half of it: v_x <= 0.138; preferred (0.6, 0.8) is projected onto v_x = 0.138
    state = _state([[0.0, 0.0], [2.0, 0.0]], goals=[[30.0, 40.0], [2.0, 0.0]])
    v = np.asarray(new_velocities(state, config=CFG))
    np.testing.assert_allclose(v[0], [0.5 * (2.0 - 0.62) / 5.0, 0.8], atol=1e-6)
    np.testing.assert_allclose(v[1], [0.0, 0.0], atol=1e-7)  # at its goal: 0 obeys v_x >= -0.138


def test_leg_half_plane_projection_by_hand():
    # a moves at (1, 0) toward b at rest 2 m ahead: relative velocity on the axis, beyond the
    # cut-off centre, so the right leg (RVO2's choice on the axis) is the closest boundary
    leg = math.sqrt(4.0 - 0.62**2)
    d = np.array([-leg / 2.0, 0.62 / 2.0])  # -(2 leg, -2 R) / |x|^2: the leg, pointing inward
    y = np.array([1.0, 0.0])
    point = y + 0.5 * ((y @ d) * d - y)
    pref = np.array([0.6, 0.8])
    assert d[0] * (point - pref)[1] - d[1] * (point - pref)[0] > 0  # pref is not permitted
    expected = point + ((pref - point) @ d) * d
    state = _state([[0.0, 0.0], [2.0, 0.0]], vel=[[1.0, 0.0], [0.0, 0.0]],
                   goals=[[30.0, 40.0], [2.0, 0.0]])
    v = np.asarray(new_velocities(state, config=CFG))
    np.testing.assert_allclose(v[0], expected, atol=1e-6)


def _lines(*lines):
    pts = jnp.asarray([p for p, _ in lines], jnp.float32)
    dirs = jnp.asarray([d for _, d in lines], jnp.float32)
    return pts, dirs, jnp.ones(len(lines), bool)


def test_solve_feasible_vertices_and_circle_by_hand():
    x_le = ((0.2, 0.0), (0.0, 1.0))  # permitted x <= 0.2 (left of +y)
    y_le = ((0.0, 0.3), (-1.0, 0.0))  # y <= 0.3
    y_ge = ((0.0, 0.6), (1.0, 0.0))  # y >= 0.6
    one = jnp.float32(1.0)
    np.testing.assert_allclose(solve(*_lines(x_le), jnp.array([1.0, 0.0]), one), [0.2, 0.0],
                               atol=1e-7)
    np.testing.assert_allclose(solve(*_lines(x_le, y_le), jnp.array([1.0, 1.0]), one),
                               [0.2, 0.3], atol=1e-7)
    # the line's projection (1, 0.6) is outside the disc: the line-circle point (0.8, 0.6)
    np.testing.assert_allclose(solve(*_lines(y_ge), jnp.array([1.0, 0.0]), one), [0.8, 0.6],
                               atol=1e-6)
    # a permitted preferred velocity is kept; an invalid line is ignored
    np.testing.assert_allclose(solve(*_lines(x_le), jnp.array([0.1, -0.5]), one), [0.1, -0.5])
    pts, dirs, _ = _lines(x_le)
    np.testing.assert_allclose(solve(pts, dirs, jnp.array([False]), jnp.array([1.0, 0.0]), one),
                               [1.0, 0.0])


def test_solve_infeasible_least_penetration_by_hand():
    x_ge2 = ((2.0, 0.0), (0.0, -1.0))  # x >= 2 (left of -y): outside the unit disc
    y_ge2 = ((0.0, 2.0), (1.0, 0.0))  # y >= 2
    s2 = math.sqrt(0.5)
    sum_le = ((-0.5, -0.5), (-s2, s2))  # x + y <= -1
    pref, one = jnp.array([0.0, -1.0]), jnp.float32(1.0)
    np.testing.assert_allclose(solve(*_lines(x_ge2), pref, one), [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(solve(*_lines(x_ge2, y_ge2), pref, one), [s2, s2], atol=1e-6)
    # three planes: equal penetrations 2 - s = (1 + 2 s) / sqrt(2) at x = y = s, inside the disc
    s = (2.0 * math.sqrt(2.0) - 1.0) / (2.0 + math.sqrt(2.0))
    v = solve(*_lines(x_ge2, y_ge2, sum_le), pref, one)
    np.testing.assert_allclose(v, [s, s], atol=1e-5)


def test_infeasible_crowd_gives_finite_velocity():
    # three neighbours overlapping agent 0 at 120 degrees: every overlap half-plane asks for
    # 3.2 m/s away from it; the least penetration is standing still, whatever the goal
    ring = [[0.3 * math.cos(a), 0.3 * math.sin(a)] for a in (0.0, 2 * math.pi / 3,
                                                              4 * math.pi / 3)]
    state = _state([[0.0, 0.0], *ring], goals=[[5.0, 0.0], *ring])
    v = np.asarray(new_velocities(state, config=CFG))
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v[0], [0.0, 0.0], atol=1e-5)
    assert np.all(np.linalg.norm(v, axis=1) <= 1.0 + 1e-6)


def test_coincident_agents_separate_without_nan():
    state = _state([[1.0, 1.0], [1.0, 1.0]], goals=[[5.0, 1.0], [-5.0, 1.0]])
    v = np.asarray(new_velocities(state, config=CFG))
    # no direction at all: the lower index is pushed along +x, the other along -x, at v_max
    np.testing.assert_allclose(v, [[1.0, 0.0], [-1.0, 0.0]], atol=1e-6)
    nxt = step(state, config=CFG)
    assert np.all(np.isfinite(np.asarray(nxt.positions)))


def test_robot_invisible_by_default_and_avoided_when_visible():
    state = _state([[0.0, 0.0]], goals=[[5.0, 0.0]])
    rp, rv = jnp.array([1.0, 0.0]), jnp.zeros(2)
    hidden = new_velocities(state, rp, rv, CFG, True)
    np.testing.assert_allclose(hidden[0], [1.0, 0.0], atol=1e-7)
    seen = orca.ORCAConfig(robot_visible=True)
    # combined radius 0.31 + 0.335; the cut-off disc (0.2, 0) radius 0.129: v_x <= 0.0355
    v = new_velocities(state, rp, rv, seen, True)
    np.testing.assert_allclose(v[0], [0.5 * (1.0 - 0.645) / 5.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(new_velocities(state, rp, rv, seen, False)[0], [1.0, 0.0],
                               atol=1e-7)
    np.testing.assert_allclose(new_velocities(state, None, None, seen)[0], [1.0, 0.0],
                               atol=1e-7)


def test_masked_pedestrians_unchanged_and_ignored():
    mask = np.array([True, False])
    state = _state([[0.0, 0.0], [2.0, 0.0]], vel=[[0.0, 0.0], [0.3, -0.2]],
                   goals=[[30.0, 40.0], [9.0, 9.0]], mask=mask)
    nxt = step(state, config=CFG)
    np.testing.assert_allclose(nxt.velocities[0], [0.6, 0.8], atol=1e-6)  # nobody in the way
    np.testing.assert_allclose(nxt.positions[0], [0.03, 0.04], atol=1e-7)
    np.testing.assert_array_equal(nxt.positions[1], state.positions[1])
    np.testing.assert_array_equal(nxt.velocities[1], state.velocities[1])


def test_neighbour_count_and_distance_limits():
    # the nearest neighbour (2 m ahead) alone sets the answer when max_neighbours = 1
    pos = [[0.0, 0.0], [2.0, 0.0], [0.0, 2.5]]
    goals = [[30.0, 40.0], [2.0, 0.0], [0.0, 2.5]]
    v1 = new_velocities(_state(pos, goals=goals), config=orca.ORCAConfig(max_neighbours=1))
    np.testing.assert_allclose(v1[0], [0.138, 0.8], atol=1e-6)
    v_all = new_velocities(_state(pos, goals=goals), config=CFG)
    assert abs(float(v_all[0, 1]) - 0.8) > 1e-3  # the second one matters when counted
    far = new_velocities(_state(pos, goals=goals), config=orca.ORCAConfig(neighbour_distance=1.5))
    np.testing.assert_allclose(far[0], [0.6, 0.8], atol=1e-6)


def test_empty_crowd():
    empty = _state(np.zeros((0, 2)))
    nxt = step(empty, jnp.zeros(2), jnp.zeros(2), orca.ORCAConfig(robot_visible=True), True)
    assert nxt.positions.shape == (0, 2) and nxt.velocities.shape == (0, 2)


def test_vmap_over_scenes_equals_single_calls():
    rng = np.random.default_rng(3)
    states = [_state(rng.uniform(-2, 2, (4, 2)), rng.uniform(-1, 1, (4, 2)),
                     rng.uniform(-5, 5, (4, 2)), speed=rng.uniform(0.5, 1.5, 4),
                     mask=np.array([True, True, True, i == 0])) for i in range(3)]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
    rp = jnp.asarray(rng.uniform(-1, 1, (3, 2)), jnp.float32)
    rv = jnp.zeros((3, 2), jnp.float32)
    cfg = orca.ORCAConfig(robot_visible=True)
    out = jax.jit(jax.vmap(lambda s, p, v: orca.step(s, p, v, cfg)))(batch, rp, rv)
    for i, s in enumerate(states):
        one = step(s, rp[i], rv[i], cfg, True)
        np.testing.assert_allclose(out.positions[i], one.positions, atol=1e-6)
        np.testing.assert_allclose(out.velocities[i], one.velocities, atol=1e-6)


def test_matches_independent_enumeration_solver():
    # dense random crowds (many overlaps, so both programs run) against the float64 numpy ORCA
    rng = np.random.default_rng(0)
    n_feasible = n_infeasible = 0
    for _ in range(4):
        pos = rng.uniform(-1.5, 1.5, (6, 2))
        vel = rng.uniform(-1, 1, (6, 2))
        goals = rng.uniform(-6, 6, (6, 2))
        v_ref, feasible = ref.numpy_velocities(pos, vel, goals, np.ones(6), CFG)
        n_feasible += int(feasible.sum())
        n_infeasible += int((~feasible).sum())
        v = np.asarray(new_velocities(_state(pos, vel, goals), config=CFG))
        np.testing.assert_allclose(v, v_ref, atol=1e-4)
    assert n_feasible > 0 and n_infeasible > 0


def test_config_validation():
    with pytest.raises(ValueError):
        orca.ORCAConfig(time_horizon=0.0)
    with pytest.raises(ValueError):
        orca.ORCAConfig(max_neighbours=-1)


def test_agreement_script_writes_its_report(tmp_path):
    report = ref.main(["--out", str(tmp_path), "--seeds", "1", "--duration", "1.0"])
    saved = json.loads((tmp_path / "orca_agreement.json").read_text())
    assert saved["one_step"]["agent_steps"] == 10 * 20 == report["one_step"]["agent_steps"]
    assert saved["one_step"]["max_m_per_s"] < 1e-4
    assert saved["config"]["env"]["orca"]["time_horizon"] == 5.0
    # CrowdNav's placement: no start within 0.8 m of another human's start or goal
    starts = ref.circle_crossing(0, 10)
    both = np.concatenate([starts, -starts])
    d = np.linalg.norm(starts[:, None] - both[None], axis=-1)
    d[np.arange(10), np.arange(10)] = np.inf
    d[np.arange(10), 10 + np.arange(10)] = np.inf  # a human's own goal
    assert d.min() >= 0.8 and np.all(np.abs(np.linalg.norm(starts, axis=1) - 4.0) <= 0.5 * 2**0.5)
