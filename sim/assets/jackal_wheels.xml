<!--
  Clearpath Jackal, wheel-contact variant (a fidelity option; the default plant is jackal.xml).

  A free-floating chassis (0.42 x 0.31 x 0.184 m box, 16.5 kg) on four wheel bodies (0.477 kg,
  radius 0.098 m) at wheelbase 0.262 m and track 0.376 m, under gravity, on a plane. Wheels are
  capsules along their axle (capsule-plane contact is cheap in MJX; cylinder-plane contact is slow
  and cylinder-box is not implemented). Skid-steer: four velocity servos on the wheel hinges; sim/plant.py
  maps (v, omega) to left/right wheel speeds (v -/+ omega * track_eff / 2) / r. The wheel hinges
  carry armature (reflected motor inertia) so that kv dt / (I_wheel + armature) stays below 2.
  Only wheels and floor collide (contype/conaffinity bits); chassis and hull are visual.
-->
<mujoco model="jackal_wheels">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" cone="pyramidal"/>

  <default>
    <geom contype="0" conaffinity="0" mass="0"/>
    <joint damping="0"/>
    <default class="wheel">
      <joint type="hinge" axis="0 1 0" armature="0.05"/>
      <geom type="capsule" size="0.098 0.02" euler="1.5707963 0 0" contype="2" conaffinity="1"
            mass="0.477" friction="1.0 0.005 0.0001" condim="3" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="2"
          friction="1.0 0.005 0.0001" rgba="0.8 0.8 0.8 1"/>
    <body name="base" pos="0 0 0">
      <freejoint name="root"/>
      <geom name="chassis" type="box" size="0.21 0.155 0.092" pos="0 0 0.14" mass="16.5"
            rgba="0.95 0.75 0.1 1"/>
      <geom name="hull" type="box" size="0.255 0.215 0.01" pos="0 0 0.235" rgba="0.15 0.15 0.15 1"/>
      <site name="base" pos="0 0 0.14" size="0.02"/>
      <body name="wheel_fl" pos="0.131 0.188 0.098">
        <joint name="wheel_fl" class="wheel"/>
        <geom class="wheel"/>
      </body>
      <body name="wheel_fr" pos="0.131 -0.188 0.098">
        <joint name="wheel_fr" class="wheel"/>
        <geom class="wheel"/>
      </body>
      <body name="wheel_rl" pos="-0.131 0.188 0.098">
        <joint name="wheel_rl" class="wheel"/>
        <geom class="wheel"/>
      </body>
      <body name="wheel_rr" pos="-0.131 -0.188 0.098">
        <joint name="wheel_rr" class="wheel"/>
        <geom class="wheel"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="wheel_fl" joint="wheel_fl" kv="5" ctrlrange="-20.5 20.5" forcerange="-3 3"/>
    <velocity name="wheel_fr" joint="wheel_fr" kv="5" ctrlrange="-20.5 20.5" forcerange="-3 3"/>
    <velocity name="wheel_rl" joint="wheel_rl" kv="5" ctrlrange="-20.5 20.5" forcerange="-3 3"/>
    <velocity name="wheel_rr" joint="wheel_rr" kv="5" ctrlrange="-20.5 20.5" forcerange="-3 3"/>
  </actuator>
</mujoco>
