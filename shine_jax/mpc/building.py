"""Building and checking problems: a Problem from pedestrian predictions (``make_problem``,
``straight_reference``; the predictions come from shine_jax.prediction), its shapes checked against
the config (``check_problem``), and any number of pedestrians fitted to the solver's constraint
slots (``fit_obstacles``, ``nearest_obstacles``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax.mpc.config import NORM_EPS, NORM_TINY, CostWeights, MPCConfig, Problem
from shine_jax.numerics import norm, smooth_norm


def shape_error(name: str, expected: str, got) -> ValueError:
    return ValueError(f"{name} must have shape {expected}, got {tuple(got)}")


def check_problem(problem: Problem, config: MPCConfig) -> int:
    """Check the shapes of problem against config (static, at trace time); returns M.

    state (4,), goal (2,), reference (N+1, 2), obstacles (M, N+1, 2), obstacle_radii (M,),
    obstacle_mask (M,), plane_mask (M,) or None, with N = config.horizon_steps and any M >= 0.
    Raises a one-line ValueError naming the expected shape.
    """
    n1 = config.horizon_steps + 1
    shape = lambda a: tuple(jnp.shape(a))
    for name, got, want, text in (("state", shape(problem.state), (4,), "(4,)"),
                                  ("goal", shape(problem.goal), (2,), "(2,)"),
                                  ("reference", shape(problem.reference), (n1, 2),
                                   f"(N+1, 2) = ({n1}, 2)")):
        if got != want:
            raise shape_error(f"Problem.{name}", text, got)
    obst = shape(problem.obstacles)
    if len(obst) != 3 or obst[1:] != (n1, 2):
        raise shape_error("Problem.obstacles", f"(M, N+1, 2) = (M, {n1}, 2)", obst)
    m = obst[0]
    per_ped = [("obstacle_radii", problem.obstacle_radii), ("obstacle_mask", problem.obstacle_mask)]
    if problem.plane_mask is not None:
        per_ped.append(("plane_mask", problem.plane_mask))
    for name, a in per_ped:
        if shape(a) != (m,):
            raise shape_error(f"Problem.{name}", f"(M,) = ({m},) (one per obstacle)", shape(a))
    return m


def fit_obstacles(problem: Problem, config: MPCConfig) -> Problem:
    """problem with exactly config.max_obstacles pedestrian slots (the solver's capacity).

    M == max_obstacles: problem itself, unchanged. Fewer: masked slots (1 km away, radius 0)
    appended. More: the max_obstacles most relevant are kept, ordered by relevance: the smallest
    stage-matched gap min_k |o_i,k - reference_k| - r_i over stages k = 0..N (m; reference_0 is
    normally the robot, so pedestrians near it now count too); masked pedestrians come last.
    Shapes are checked first (``check_problem``).
    """
    m, cap = check_problem(problem, config), config.max_obstacles
    if m == cap:
        return problem
    obst, radii, mask, planes = (problem.obstacles, problem.obstacle_radii,
                                 problem.obstacle_mask, problem.plane_mask)
    if m < cap:
        pad = cap - m
        far = jnp.broadcast_to((problem.state[:2] + 1e3).astype(obst.dtype),
                               (pad,) + obst.shape[1:])
        obst = jnp.concatenate([obst, far], 0)
        radii = jnp.concatenate([radii, jnp.zeros((pad,), radii.dtype)])
        mask = jnp.concatenate([mask, jnp.zeros((pad,), bool)])
        if planes is not None:
            planes = jnp.concatenate([planes, jnp.zeros((pad,), bool)])
    else:
        ref = problem.reference[None].astype(obst.dtype)
        gap = jnp.min(smooth_norm(obst - ref, NORM_EPS), -1) - radii
        _, idx = jax.lax.top_k(-jnp.where(mask, gap, jnp.inf), cap)
        obst, radii, mask = obst[idx], radii[idx], mask[idx]
        planes = None if planes is None else planes[idx]
    return problem.replace(obstacles=obst, obstacle_radii=radii, obstacle_mask=mask,
                           plane_mask=planes)


def nearest_obstacles(state, positions, *, radii, mask, max_obstacles: int):
    """The max_obstacles pedestrians nearest the robot now (stage 0), padded and masked.

    positions (P, N+1, 2), radii (P,), mask (P,) bool -> (M, N+1, 2), (M,), (M,) with M =
    max_obstacles; distance counts from the disk's edge; masked and padding entries come last.
    """
    p = positions.shape[0]
    if p < max_obstacles:
        pad = max_obstacles - p
        far = jnp.broadcast_to((state[:2] + 1e3).astype(positions.dtype),
                               (pad,) + positions.shape[1:])
        positions = jnp.concatenate([positions, far], 0)
        radii = jnp.concatenate([radii, jnp.zeros((pad,), radii.dtype)])
        mask = jnp.concatenate([mask, jnp.zeros((pad,), bool)])
    gap = smooth_norm(positions[:, 0] - state[:2], NORM_EPS) - radii
    gap = jnp.where(mask, gap, jnp.inf)
    _, idx = jax.lax.top_k(-gap, max_obstacles)
    return positions[idx], radii[idx], mask[idx]


def make_problem(state, goal, positions, *, config: MPCConfig, radii=None, mask=None,
                 reference=None, weights: CostWeights | None = None, v_max=None) -> Problem:
    """Problem from P >= 0 pedestrians' predictions (P, N+1, 2) (m; an empty array: none).

    The problem has config.max_obstacles slots: with more pedestrians, the max_obstacles nearest
    the robot now (stage 0, from the disk's edge) are kept; with fewer, the rest are masked
    padding (``nearest_obstacles``). radii (P,) default to config.pedestrian_radius, mask (P,)
    to all True, reference (N+1, 2) to the straight line to the goal at v_max; v_max: the speed
    limit as a () array (Problem.v_max; None: config.v_max). Wrong shapes raise a one-line
    ValueError.
    """
    n1 = config.horizon_steps + 1
    state = jnp.asarray(state)
    goal = jnp.asarray(goal, state.dtype)
    positions = jnp.asarray(positions, state.dtype)
    if positions.size == 0:
        positions = positions.reshape(0, n1, 2)
    if positions.ndim != 3 or positions.shape[1:] != (n1, 2):
        raise shape_error("make_problem positions", f"(P, N+1, 2) = (P, {n1}, 2)",
                           positions.shape)
    n = positions.shape[0]
    radii = (jnp.full((n,), config.pedestrian_radius, state.dtype) if radii is None
             else jnp.asarray(radii, state.dtype))
    mask = jnp.ones((n,), bool) if mask is None else jnp.asarray(mask, bool)
    for name, a in (("radii", radii), ("mask", mask)):
        if a.shape != (n,):
            raise shape_error(f"make_problem {name}", f"(P,) = ({n},)", a.shape)
    if n == 0:
        positions = jnp.zeros((1, config.horizon_steps + 1, 2), state.dtype)
        radii, mask = jnp.zeros((1,), state.dtype), jnp.zeros((1,), bool)
    obst, r, m = nearest_obstacles(state, positions, radii=radii, mask=mask,
                                   max_obstacles=config.max_obstacles)
    ref = (straight_reference(state, goal, config, speed=v_max) if reference is None
           else reference)
    v_max = None if v_max is None else jnp.asarray(v_max, state.dtype)
    problem = Problem(state, goal, jnp.asarray(ref, state.dtype), obst, r, m, weights,
                      v_max=v_max)
    check_problem(problem, config)
    return problem


def straight_reference(state: jax.Array, goal: jax.Array, config: MPCConfig, *,
                       speed: float | None = None) -> jax.Array:
    """Path (N+1, 2) from the robot toward the goal at constant speed (v_max), stopping there."""
    speed = config.v_max if speed is None else speed
    d = goal - state[:2]
    dist = norm(d, tiny=NORM_TINY)
    direction = jnp.where(dist > 1e-6, d / jnp.where(dist > 1e-6, dist, 1.0),
                          jnp.stack([jnp.cos(state[2]), jnp.sin(state[2])]))
    s = jnp.minimum(speed * config.dt * jnp.arange(config.horizon_steps + 1), dist)
    return state[:2] + s[:, None] * direction
