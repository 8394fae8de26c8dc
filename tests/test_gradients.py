"""Derivatives of the MPC solution (implicit differentiation, shine_jax.mpc.implicit) against
central finite differences in double precision, and finite (zero on fallback) gradients on
random scenes. The closed loop's gradient checks are in tests/test_diff.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.mpc_problems import random_problem
from shine_jax import mpc

FIELDS = ("state", "goal", "reference", "obstacles", "weights")
TIGHT = mpc.MPCConfig(outer_iterations=40, early_stop_rtol=1e-12)  # converged, for differences


def _solve_with(config):
    def f(arrays, problem):
        s = mpc.solve(problem.replace(**dict(zip(FIELDS, arrays, strict=True))), config)
        return s.controls, s.command, s.objective, s.feasible
    return f


def _rel(a, b):
    return float(jnp.linalg.norm(a - b) / (jnp.linalg.norm(b) + 1e-9))


def _with_weights(problem, config, dtype):
    w = mpc.CostWeights.from_config(config, dtype)
    return problem.replace(weights=w)


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# the MPC's implicit derivative in CI is inside tests/test_diff.py's
# closed-loop derivative against central differences.
@pytest.mark.slow
def test_mpc_derivatives_match_central_differences():
    """jvp of controls, command and objective w.r.t. (state, goal, reference, obstacles, cost
    weights) against central differences along a random direction, on three feasible random
    crowd problems; reverse mode agrees with forward mode."""
    with jax.enable_x64(True):
        keys = jax.random.split(jax.random.PRNGKey(0), 3)
        problems = jax.vmap(lambda k: random_problem(k, TIGHT, n_pedestrians=6))(keys)
        problems = jax.tree.map(lambda x: x.astype(jnp.float64) if x.dtype == jnp.float32
                                else x, problems)
        problems = jax.vmap(lambda p: _with_weights(p, TIGHT, jnp.float64))(problems)
        f = _solve_with(TIGHT)
        arrays = tuple(getattr(problems, k) for k in FIELDS)
        leaves, tree = jax.tree.flatten(arrays)
        dkeys = jax.random.split(jax.random.PRNGKey(100), len(leaves))
        direction = jax.tree.unflatten(tree, [jax.random.normal(k, x.shape, x.dtype)
                                              for k, x in zip(dkeys, leaves, strict=True)])
        # cost weights: a relative change (they are positive), the contour/lag/velocity ones 0
        direction = direction[:4] + (jax.tree.map(lambda d, w: 0.3 * d * w, direction[4],
                                                  arrays[4]),)
        eps = 1e-3
        shifted = lambda s: jax.tree.map(lambda a, d: a + s * eps * d, arrays, direction)
        outs = jax.jit(jax.vmap(jax.vmap(f), in_axes=(0, None)))(
            jax.tree.map(lambda p, m: jnp.stack([p, m]), shifted(1.0), shifted(-1.0)), problems)
        *values, feasible = outs
        assert bool(jnp.all(feasible))
        w = jax.random.normal(jax.random.PRNGKey(7), (3, TIGHT.horizon_steps, 2), jnp.float64)

        def one(a, d, p, wi):
            tangents = jax.jvp(lambda x: f(x, p)[:3], (a,), (d,))[1]
            grads = jax.grad(lambda x: jnp.sum(f(x, p)[0] * wi))(a)
            lhs = sum(jnp.sum(g * dx) for g, dx in
                      zip(jax.tree.leaves(grads), jax.tree.leaves(d), strict=True))
            return tangents, lhs, jnp.sum(tangents[0] * wi)

        tangents, lhs, rhs = jax.jit(jax.vmap(one))(arrays, direction, problems, w)
        for i in range(3):
            outputs = ("controls", "command", "objective")
            for name, t, v in zip(outputs, tangents, values, strict=True):
                fd = (v[0, i] - v[1, i]) / (2 * eps)
                assert _rel(t[i], fd) <= 0.05, (i, name, _rel(t[i], fd))
        np.testing.assert_allclose(np.asarray(lhs), np.asarray(rhs), rtol=1e-6)


@pytest.mark.slow  # 27 s of CI; the MPC derivatives are checked above
def test_gradients_finite_and_zero_on_fallback():
    """Random scenes, feasible or not (not brake-safe), plus one with a pedestrian on the
    robot (no feasible plan: the brake): every gradient is finite, and the controls' gradient
    is exactly zero where the solve fell back (the benchmark runs 1,000 scenes:
    benchmarks/gradients.py)."""
    config = mpc.MPCConfig()
    keys = jax.random.split(jax.random.PRNGKey(11), 12)
    problems = jax.vmap(lambda k: random_problem(k, config, brake_safe=False))(keys)
    blocked = problems.obstacles[0].at[0].set(jnp.array([0.1, 0.0]))
    problems = problems.replace(obstacles=problems.obstacles.at[0].set(blocked),
                                obstacle_mask=problems.obstacle_mask.at[0].set(True))
    fields = FIELDS[:4]

    def loss(arrays, problem):
        s = mpc.solve(problem.replace(**dict(zip(fields, arrays, strict=True))), config)
        return jnp.sum(s.controls ** 2), s.fallback

    arrays = tuple(getattr(problems, k) for k in fields)
    (_, fallback), grads = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))(
        arrays, problems)
    assert bool(fallback[0])
    for name, g in zip(fields, grads, strict=True):
        assert bool(jnp.all(jnp.isfinite(g))), name
        assert float(jnp.max(jnp.abs(jnp.where(fallback.reshape((-1,) + (1,) * (g.ndim - 1)),
                                                g, 0.0)))) == 0.0, name


def _dot_precisions(jaxpr) -> list:
    """The precision of every dot_general in a closed jaxpr, sub-jaxprs included."""
    found = []

    def walk(jp):
        for eqn in jp.eqns:
            if eqn.primitive.name == "dot_general":
                found.append(eqn.params["precision"])
            for sub in jax.core.jaxprs_in_params(eqn.params):
                walk(sub)

    walk(jaxpr.jaxpr)
    return found


def test_implicit_rule_multiplies_at_highest_precision_wherever_it_is_traced():
    """JAX traces the implicit rule when it differentiates the scan around a step, outside the
    planner's precision context; the rule sets its own, so a GPU's reduced-precision float32
    products (which made the batched tangents of jax.jacfwd diverge) never reach it."""
    config = mpc.MPCConfig()
    problem = random_problem(jax.random.PRNGKey(3), config, n_pedestrians=4)
    problem = _with_weights(problem, config, jnp.float32)

    def episode(goal):
        def step(carry, _):
            s = mpc.solve(problem.replace(goal=goal + carry), config)
            return carry + 1e-3 * s.command[0], s.command
        return jax.lax.scan(step, jnp.zeros(()), None, length=2)[1]

    jaxpr = jax.make_jaxpr(jax.jacfwd(episode))(problem.goal)
    highest = [p for p in _dot_precisions(jaxpr) if p is not None and
               jax.lax.Precision.HIGHEST in tuple(p)]
    assert len(highest) >= 3  # the rule's Hessian, KKT inverse and Uzawa products
