"""Unicycle model of the robot with acceleration input, integrated with RK4.

State [x, y, psi, v] (m, m, rad, m/s); control [a, omega] (m/s^2, rad/s);
x' = v cos psi, y' = v sin psi, psi' = omega, v' = a (docs/reference.md, 'Local planner').
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _derivative(psi, v, a, omega) -> list:
    """The model's right-hand side on components: [x', y', psi', v']."""
    return [v * jnp.cos(psi), v * jnp.sin(psi), omega, a]


def unicycle(state: jax.Array, control: jax.Array) -> jax.Array:
    """Time derivative of state (..., 4) under control (..., 2)."""
    _, _, psi, v = jnp.moveaxis(state, -1, 0)
    a, omega = jnp.moveaxis(control, -1, 0)
    return jnp.stack(_derivative(psi, v, a, omega), axis=-1)


def rk4_step(state: jax.Array, control: jax.Array, dt: float) -> jax.Array:
    """One RK4 step of length dt (s) with the control held constant."""
    k1 = unicycle(state, control)
    k2 = unicycle(state + 0.5 * dt * k1, control)
    k3 = unicycle(state + 0.5 * dt * k2, control)
    k4 = unicycle(state + dt * k3, control)
    return state + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_step_entries(state: list, control: list, dt: float) -> list:
    """rk4_step on component lists (state [x, y, psi, v], control [a, omega], each entry an
    array of any shape): the same arithmetic, for code that keeps every entry its own array
    (mpc.riccati's scalar algebra)."""
    a, omega = control

    def f(s):
        return _derivative(s[2], s[3], a, omega)

    k1 = f(state)
    k2 = f([state[i] + 0.5 * dt * k1[i] for i in range(4)])
    k3 = f([state[i] + 0.5 * dt * k2[i] for i in range(4)])
    k4 = f([state[i] + dt * k3[i] for i in range(4)])
    return [state[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for i in range(4)]


def rollout(state: jax.Array, controls: jax.Array, dt: float, *, unroll: int | bool = 1
            ) -> jax.Array:
    """States (N+1, 4) from the initial state (4,) under controls (N, 2), each held for dt (s).

    unroll: lax.scan's unroll (True: one straight-line program, fastest on a GPU)."""

    def step(s, u):
        s_next = rk4_step(s, u, dt)
        return s_next, s_next

    _, states = jax.lax.scan(step, state, controls, unroll=unroll)
    return jnp.concatenate([state[None], states], axis=0)
