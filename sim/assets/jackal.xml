<!--
  Clearpath Jackal, planar plant (the default simulation model of shine-jax).

  Geometry and masses (docs/reference.md, 'Clearpath Jackal'): chassis 0.42 x 0.31 x 0.184 m,
  16.5 kg; four wheels of 0.477 kg, radius 0.098 m, wheelbase 0.262 m, track 0.376 m; hull with
  fenders 0.51 x 0.43 m.

  Degrees of freedom: slide x, slide y (world axes) and hinge yaw; no gravity, no contacts. The
  whole robot is one rigid body whose centre of mass lies on the yaw axis, so the mass matrix is
  diag(m, m, Izz) with m = 18.408 kg, Izz = 0.4797 kg m^2 (chassis box + wheels, parallel axis).

  Actuation: three velocity servos on the site "base" (site transmission: the gear is a wrench in
  the site frame, so the servos act along the body axes):
    forward  gear (1 0 0 0 0 0): body-frame forward speed v (m/s)
    lateral  gear (0 1 0 0 0 0): body-frame lateral speed; sim/plant.py commands it so that the
             lateral speed is cancelled every substep (an exact no-slip, nonholonomic wheel constraint)
    yaw      gear (0 0 0 0 0 1): yaw rate omega (rad/s)
  kv = m / tau and Izz / tau with tau = 0.04 s; timestep 0.01 s (5 substeps per 0.05 s control step),
  so kv dt / m = 0.25, well inside the stable range (< 2). sim/plant.py sets these numbers again from
  its PlantConfig (the config is the source of truth); the values here are the same defaults.
  Wheels and hull are visual only (contype = conaffinity = 0).
-->
<mujoco model="jackal_planar">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" mass="0"/>
    <default class="wheel">
      <geom type="cylinder" size="0.098 0.02" euler="1.5707963 0 0" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.8 0.8 1"/>
    <body name="base" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0.14" mass="18.408" diaginertia="0.2543 0.3344 0.4797"/>
      <site name="base" pos="0 0 0.14" size="0.02"/>
      <geom name="chassis" type="box" size="0.21 0.155 0.092" pos="0 0 0.14" rgba="0.95 0.75 0.1 1"/>
      <geom name="hull" type="box" size="0.255 0.215 0.01" pos="0 0 0.235" rgba="0.15 0.15 0.15 1"/>
      <geom name="wheel_fl" class="wheel" pos="0.131 0.188 0.098"/>
      <geom name="wheel_fr" class="wheel" pos="0.131 -0.188 0.098"/>
      <geom name="wheel_rl" class="wheel" pos="-0.131 0.188 0.098"/>
      <geom name="wheel_rr" class="wheel" pos="-0.131 -0.188 0.098"/>
    </body>
  </worldbody>

  <actuator>
    <velocity name="forward" site="base" gear="1 0 0 0 0 0" kv="460.2" ctrlrange="-2 2"/>
    <velocity name="lateral" site="base" gear="0 1 0 0 0 0" kv="460.2" ctrllimited="false"/>
    <velocity name="yaw" site="base" gear="0 0 0 0 0 1" kv="11.9925" ctrlrange="-4 4"/>
  </actuator>
</mujoco>
