"""The robot plant: an MJX Clearpath Jackal driven by (v, omega) commands at 20 Hz.

Three plants share one interface, `reset(x, y, psi) -> PlantState` and
`step(state, command) -> PlantState` (pure, `jit`/`vmap`/`lax.scan`-able, one compile per shape):

- `MJXPlant("planar")` (default, sim/assets/jackal.xml): slide x, slide y, hinge yaw, no contacts.
  Three velocity servos act on the body-frame site "base" (site transmission): forward speed, yaw
  rate and lateral speed, each a first-order lag with time constant tau (kv = m / tau, Izz / tau),
  integrated by MuJoCo's implicitfast integrator at `timestep` (0.01 s, 5 substeps per 0.05 s
  control step, kv dt / m = dt / tau = 0.25). The lateral servo is the wheels' no-slip constraint:
  each substep its setpoint is chosen (from the current velocities, in closed form, since the
  implicit update of a velocity servo is u+ = (u + a c) / (1 + a) with a = dt / tau) so that the
  base moves exactly along its mid-substep heading psi + dt omega+ / 2. There is no sideways drift:
  the plant is a midpoint-rule unicycle whose speed and yaw rate lag the commands.
- `MJXPlant("wheels")` (sim/assets/jackal_wheels.xml): free chassis on four capsule wheels on a
  plane, skid-steer wheel-speed servos with torque limits; a fidelity option (slip, lag, bumps).
- `KinematicPlant`: the same lagged midpoint unicycle as the planar MJX plant in pure JAX (no
  mujoco needed, e.g. on the GPU host); it matches `MJXPlant("planar")` to float precision.

Pose is [x, y, psi] (m, m, rad, world frame); velocity is [v, omega] (m/s, rad/s): forward speed in
the current body frame and yaw rate. Commands are clipped to |v| <= v_max, |omega| <= omega_max.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.resources
import io
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

ASSETS = {"planar": "jackal.xml", "wheels": "jackal_wheels.xml"}


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """Plant parameters (SI units). The planar XML carries the same defaults."""

    control_dt: float = 0.05  # s, one `step` (20 Hz)
    timestep: float = 0.01  # s, physics substep
    tau_v: float = 0.04  # s, forward (and lateral) speed servo time constant
    tau_omega: float = 0.04  # s, yaw-rate servo time constant
    v_max: float = 2.0  # m/s, Jackal top speed
    omega_max: float = 4.0  # rad/s
    wheel_radius: float = 0.098  # m (wheel variant)
    track: float = 0.376  # m, wheel centre to centre (wheel variant)
    skid_factor: float = 2.0  # effective track / track for skid-steer (wheel variant)

    @property
    def n_substeps(self) -> int:
        n = round(self.control_dt / self.timestep)
        if n < 1 or abs(n * self.timestep - self.control_dt) > 1e-9:
            raise ValueError("control_dt must be a positive multiple of timestep")
        return n


@struct.dataclass
class PlantState:
    """pose (3,) [x, y, psi]; velocity (2,) [v, omega], body frame; time () s; data.

    data is the mjx.Data of an MJX plant, None for the kinematic plant.
    """

    pose: jax.Array
    velocity: jax.Array
    time: jax.Array
    data: Any = None


def asset_path(variant: str = "planar") -> str:
    """Filesystem path of the MJCF file of a plant variant ("planar" or "wheels")."""
    return str(importlib.resources.files("shine_sim") / "assets" / ASSETS[variant])


def _clip_command(command: jax.Array, config: PlantConfig) -> tuple[jax.Array, jax.Array]:
    v = jnp.clip(command[0], -config.v_max, config.v_max)
    w = jnp.clip(command[1], -config.omega_max, config.omega_max)
    return v, w


def _strong(tree):
    """Strongly typed copies of every array leaf (weak types make jit/scan retrace)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


class KinematicPlant:
    """Pure-JAX lagged midpoint unicycle, substep for substep the planar MJX plant.

    Per substep of dt: v+ = (v + a_v c_v)/(1 + a_v), omega+ = (omega + a_w c_w)/(1 + a_w)
    (a = dt / tau; tau = 0 gives a = inf, i.e. v+ = c), h = dt omega+ / 2,
    p += dt v+ / cos(h) (cos(psi + h), sin(psi + h)), psi += dt omega+.
    """

    def __init__(self, config: PlantConfig = PlantConfig()):
        self.config = config

    def __eq__(self, other) -> bool:  # equal configs share jit caches (static argument)
        return type(other) is KinematicPlant and other.config == self.config

    def __hash__(self) -> int:
        return hash((KinematicPlant, self.config))

    def reset(self, x, y, psi) -> PlantState:
        """State at rest at (x, y) with heading psi (rad); float32 unless the inputs are
        float64 arrays."""
        dtype = jnp.result_type(x, y, psi, jnp.float32)
        pose = jnp.stack([jnp.asarray(x, dtype), jnp.asarray(y, dtype), jnp.asarray(psi, dtype)])
        return PlantState(pose=pose, velocity=jnp.zeros(2, dtype), time=jnp.zeros((), dtype))

    def step(self, state: PlantState, command: jax.Array) -> PlantState:
        cfg = self.config
        dt = cfg.timestep
        c_v, c_w = _clip_command(command, cfg)

        def lag(u, c, tau):
            if tau <= 0.0:
                return jnp.broadcast_to(c, jnp.shape(u))
            a = dt / tau
            return (u + a * c) / (1.0 + a)

        def sub(carry, _):
            pose, vel = carry
            v = lag(vel[0], c_v, cfg.tau_v)
            w = lag(vel[1], c_w, cfg.tau_omega)
            h = 0.5 * dt * w
            s = dt * v / jnp.cos(h)
            heading = pose[2] + h
            pose = pose + jnp.stack([s * jnp.cos(heading), s * jnp.sin(heading), dt * w])
            return (pose, jnp.stack([v, w])), None

        (pose, vel), _ = jax.lax.scan(sub, (state.pose, state.velocity), None,
                                      length=cfg.n_substeps)
        return state.replace(pose=pose, velocity=vel, time=state.time + cfg.control_dt)


class MJXPlant:
    """MJX Jackal, variant "planar" (default) or "wheels"; see the module docstring.

    Attributes: `mj_model` (mujoco.MjModel), `model` (mjx.Model), `config`.
    """

    def __init__(self, variant: str = "planar", config: PlantConfig = PlantConfig()):
        import mujoco
        with contextlib.redirect_stdout(io.StringIO()):  # mjx prints its optional warp imports
            from mujoco import mjx

        self._mjx = mjx
        self.variant = variant
        self.config = config
        m = mujoco.MjModel.from_xml_path(asset_path(variant))
        m.opt.timestep = config.timestep
        base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
        if variant == "planar":
            mass = float(m.body_mass[base])
            izz = float(m.body_inertia[base][2])
            for name, kv in (("forward", mass / config.tau_v), ("lateral", mass / config.tau_v),
                             ("yaw", izz / config.tau_omega)):
                i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
                m.actuator_gainprm[i, 0] = kv
                m.actuator_biasprm[i, 1:3] = (0.0, -kv)
            m.actuator_ctrlrange[0] = (-config.v_max, config.v_max)
            m.actuator_ctrlrange[2] = (-config.omega_max, config.omega_max)
            self._a_v = config.timestep / config.tau_v
            self._a_w = config.timestep / config.tau_omega
        elif variant != "wheels":
            raise ValueError(f"unknown plant variant {variant!r}; use one of {sorted(ASSETS)}")
        self.mj_model = m
        self.model = mjx.put_model(m)
        self._data0 = _strong(mjx.make_data(self.model))

    # -- state <-> pose ---------------------------------------------------------------------------
    def _pose_velocity(self, d) -> tuple[jax.Array, jax.Array]:
        if self.variant == "planar":
            psi = d.qpos[2]
            vx, vy, w = d.qvel[0], d.qvel[1], d.qvel[2]
        else:
            qw, qx, qy, qz = d.qpos[3], d.qpos[4], d.qpos[5], d.qpos[6]
            psi = jnp.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            vx, vy, w = d.qvel[0], d.qvel[1], d.qvel[5]
        pose = jnp.stack([d.qpos[0], d.qpos[1], psi])
        v = jnp.cos(psi) * vx + jnp.sin(psi) * vy
        return pose, jnp.stack([v, w])

    def reset(self, x, y, psi) -> PlantState:
        """State at rest at (x, y) with heading psi (rad)."""
        d = self._data0
        dtype = d.qpos.dtype
        x, y, psi = (jnp.asarray(t, dtype) for t in (x, y, psi))
        if self.variant == "planar":
            qpos = d.qpos.at[0:3].set(jnp.stack([x, y, psi]))
        else:
            quat = jnp.stack([jnp.cos(0.5 * psi), jnp.zeros_like(psi), jnp.zeros_like(psi),
                              jnp.sin(0.5 * psi)])
            qpos = d.qpos.at[0:2].set(jnp.stack([x, y])).at[3:7].set(quat)
        d = d.replace(qpos=qpos, qvel=jnp.zeros_like(d.qvel), time=jnp.zeros((), dtype))
        pose, vel = self._pose_velocity(d)
        return PlantState(pose=pose, velocity=vel, time=d.time, data=d)

    # -- dynamics ---------------------------------------------------------------------------------
    def _ctrl(self, d, v_cmd, w_cmd) -> jax.Array:
        if self.variant == "wheels":
            half = 0.5 * self.config.track * self.config.skid_factor
            left = (v_cmd - w_cmd * half) / self.config.wheel_radius
            right = (v_cmd + w_cmd * half) / self.config.wheel_radius
            return jnp.stack([left, right, left, right])  # fl, fr, rl, rr
        psi = d.qpos[2]
        c, s = jnp.cos(psi), jnp.sin(psi)
        u_f = c * d.qvel[0] + s * d.qvel[1]
        u_l = -s * d.qvel[0] + c * d.qvel[1]
        a_v, a_w = self._a_v, self._a_w
        v_next = (u_f + a_v * v_cmd) / (1.0 + a_v)  # implicit servo update, as MuJoCo does it
        w_next = (d.qvel[2] + a_w * w_cmd) / (1.0 + a_w)
        lat_target = v_next * jnp.tan(0.5 * self.config.timestep * w_next)  # move along mid heading
        lat_cmd = ((1.0 + a_v) * lat_target - u_l) / a_v
        return jnp.stack([v_cmd, lat_cmd, w_cmd])

    def step(self, state: PlantState, command: jax.Array) -> PlantState:
        """Advance one control period (n_substeps physics steps) under command (2,) [v, omega]."""
        v_cmd, w_cmd = _clip_command(command, self.config)

        def sub(d, _):
            d = d.replace(ctrl=self._ctrl(d, v_cmd, w_cmd).astype(d.ctrl.dtype))
            return self._mjx.step(self.model, d), None

        d, _ = jax.lax.scan(sub, state.data, None, length=self.config.n_substeps)
        pose, vel = self._pose_velocity(d)
        return PlantState(pose=pose, velocity=vel, time=d.time, data=d)

    def body_velocity(self, state: PlantState) -> jax.Array:
        """(3,) [forward, lateral, omega] in the heading frame of the last substep's motion.

        For the planar plant that heading is psi - dt omega / 2 (midpoint rule) and the lateral
        component is the sideways drift (zero up to rounding). For the wheel plant it is psi.
        """
        d = state.data
        if self.variant == "planar":
            vx, vy, w = d.qvel[0], d.qvel[1], d.qvel[2]
            psi = d.qpos[2] - 0.5 * self.config.timestep * w
        else:
            vx, vy, w = d.qvel[0], d.qvel[1], d.qvel[5]
            psi = state.pose[2]
        c, s = jnp.cos(psi), jnp.sin(psi)
        return jnp.stack([c * vx + s * vy, -s * vx + c * vy, w])


@partial(jax.jit, static_argnums=0)
def rollout(plant, state: PlantState, commands: jax.Array) -> tuple[PlantState, jax.Array]:
    """Run commands (T, 2) from state; returns the final state and poses (T+1, 3).

    `plant` is any object with `step` (static: one compile per plant and shape).
    """

    def body(s, u):
        s = plant.step(s, u)
        return s, s.pose

    final, poses = jax.lax.scan(body, state, commands)
    return final, jnp.concatenate([state.pose[None], poses], axis=0)
