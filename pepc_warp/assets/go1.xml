<!--
  Unitree Go1 for pepc-warp: collision primitives only (no meshes).
  Kinematic tree, inertials, joint ranges, damping, armature, friction loss and collision
  geometry are the numbers of MuJoCo Menagerie's Go1 (BSD-3-Clause) as listed in the project's
  reference facts; total mass 12.743 kg. Feet are spheres (r = 0.023 m) at the calf tips,
  their mass is inside the calf inertial. No actuators: pepc-warp computes joint torques
  itself (pepc_warp.envs.actuators) and applies them as generalized forces, which keeps the
  applied torque u exact and known. Joint order: FL, FR, RL, RR x (hip, thigh, calf).
  Torque limits (Unitree spec: 23.7 Nm hip/thigh, 35.55 Nm knee) live in pepc_warp/robots/go1.py.
-->
<mujoco model="go1">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" cone="pyramidal" impratio="1"/>
  <default>
    <joint limited="true"/>
    <default class="hip">
      <joint damping="1.0" armature="0.01" frictionloss="0.2"/>
    </default>
    <default class="thigh">
      <joint damping="0.6" armature="0.01" frictionloss="0.2"/>
    </default>
    <default class="calf">
      <joint damping="0.6" armature="0.01" frictionloss="0.2"/>
    </default>
    <default class="collision">
      <geom friction="0.6" condim="1"/>
    </default>
    <default class="foot">
      <geom friction="0.8" condim="3" priority="1"/>
    </default>
  </default>
  <worldbody>
    <body name="trunk" pos="0 0 0.445" quat="1 0 0 0">
      <freejoint name="floating_base"/>
      <inertial pos="0.0223 0.002 -0.0005" quat="-0.003421 0.705204 0.000107 0.708996" mass="5.204" diaginertia="0.071656 0.06301 0.01681"/>
      <geom class="collision" type="box" size="0.125 0.04 0.057" pos="0 0 0" quat="1 0 0 0"/>
      <geom class="collision" type="cylinder" size="0.058 0.125" pos="0 -0.04 0" quat="0.707107 0 0.707107 0"/>
      <geom class="collision" type="cylinder" size="0.058 0.125" pos="0 0.04 0" quat="0.707107 0 0.707107 0"/>
      <geom name="head_face" class="collision" type="box" size="0.005 0.06 0.05" pos="0.25 0 0" quat="1 0 0 0"/>
      <geom name="head_eye_left" class="collision" type="capsule" size="0.009 0.035" pos="0.25 0.06 -0.01" quat="1 0 0 0"/>
      <geom name="head_eye_right" class="collision" type="capsule" size="0.009 0.035" pos="0.25 -0.06 -0.01" quat="1 0 0 0"/>
      <geom name="head_chin" class="collision" type="capsule" size="0.01 0.06" pos="0.25 0 -0.05" quat="0.707107 0.707107 0 0"/>
      <geom name="head_top" class="collision" type="capsule" size="0.021 0.052" pos="0.255 0 0.0355" quat="0.707107 0.707107 0 0"/>
      <body name="FL_hip" pos="0.1881 0.04675 0" quat="1 0 0 0">
        <joint name="FL_hip_joint" class="hip" type="hinge" axis="1 0 0" range="-0.863 0.863"/>
        <inertial pos="-0.004917 -0.007626 -8.9e-05" quat="0.482891 0.495027 0.514169 0.507341" mass="0.68" diaginertia="0.000734 0.000468 0.000399"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0.045 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.031 0.02" pos="0 0.065 0" quat="0.707107 0.707107 0 0"/>
        <body name="FL_thigh" pos="0 0.08 0" quat="1 0 0 0">
          <joint name="FL_thigh_joint" class="thigh" type="hinge" axis="0 1 0" range="-0.686 4.501"/>
          <inertial pos="-0.003047 -0.019315 -0.0305" quat="0.753383 0.077513 -0.027231 0.65243" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <geom class="collision" type="capsule" size="0.015 0.08" pos="-0.02 0 -0.08" quat="1 0 0 0"/>
          <geom class="collision" type="capsule" size="0.015 0.05099" pos="-0.01 0 -0.05" quat="0.995133 0 0.098538 0"/>
          <geom class="collision" type="capsule" size="0.015 0.022361" pos="-0.01 0 -0.18" quat="0.973249 0 -0.229753 0"/>
          <body name="FL_calf" pos="0 0 -0.213" quat="1 0 0 0">
            <joint name="FL_calf_joint" class="calf" type="hinge" axis="0 1 0" range="-2.818 -0.888"/>
            <inertial pos="0.004299 0.000977 -0.146197" quat="0.691246 0.003575 0.005111 0.722592" mass="0.195862" diaginertia="0.001498 0.001485 3.6e-05"/>
            <geom class="collision" type="capsule" size="0.01 0.065765" pos="0.01 0 -0.065" quat="0.997089 0 -0.076251 0"/>
            <geom class="collision" type="capsule" size="0.01 0.036401" pos="0.01 0 -0.165" quat="0.990334 0 0.138701 0"/>
            <geom name="FL_foot" class="foot" type="sphere" size="0.023" pos="0 0 -0.213" quat="1 0 0 0"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1881 -0.04675 0" quat="1 0 0 0">
        <joint name="FR_hip_joint" class="hip" type="hinge" axis="1 0 0" range="-0.863 0.863"/>
        <inertial pos="-0.004917 0.007626 -8.9e-05" quat="0.507341 0.514169 0.495027 0.482891" mass="0.68" diaginertia="0.000734 0.000468 0.000399"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.045 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.031 0.02" pos="0 -0.065 0" quat="0.707107 0.707107 0 0"/>
        <body name="FR_thigh" pos="0 -0.08 0" quat="1 0 0 0">
          <joint name="FR_thigh_joint" class="thigh" type="hinge" axis="0 1 0" range="-0.686 4.501"/>
          <inertial pos="-0.003047 0.019315 -0.0305" quat="0.65243 -0.027231 0.077513 0.753383" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <geom class="collision" type="capsule" size="0.015 0.08" pos="-0.02 0 -0.08" quat="1 0 0 0"/>
          <geom class="collision" type="capsule" size="0.015 0.05099" pos="-0.01 0 -0.05" quat="0.995133 0 0.098538 0"/>
          <geom class="collision" type="capsule" size="0.015 0.022361" pos="-0.01 0 -0.18" quat="0.973249 0 -0.229753 0"/>
          <body name="FR_calf" pos="0 0 -0.213" quat="1 0 0 0">
            <joint name="FR_calf_joint" class="calf" type="hinge" axis="0 1 0" range="-2.818 -0.888"/>
            <inertial pos="0.004299 0.000977 -0.146197" quat="0.691246 0.003575 0.005111 0.722592" mass="0.195862" diaginertia="0.001498 0.001485 3.6e-05"/>
            <geom class="collision" type="capsule" size="0.01 0.065765" pos="0.01 0 -0.065" quat="0.997089 0 -0.076251 0"/>
            <geom class="collision" type="capsule" size="0.01 0.036401" pos="0.01 0 -0.165" quat="0.990334 0 0.138701 0"/>
            <geom name="FR_foot" class="foot" type="sphere" size="0.023" pos="0 0 -0.213" quat="1 0 0 0"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1881 0.04675 0" quat="1 0 0 0">
        <joint name="RL_hip_joint" class="hip" type="hinge" axis="1 0 0" range="-0.863 0.863"/>
        <inertial pos="0.004917 -0.007626 -8.9e-05" quat="0.514169 0.507341 0.482891 0.495027" mass="0.68" diaginertia="0.000734 0.000468 0.000399"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0.045 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.031 0.02" pos="0 0.065 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0 0" quat="0.707107 0.707107 0 0"/>
        <body name="RL_thigh" pos="0 0.08 0" quat="1 0 0 0">
          <joint name="RL_thigh_joint" class="thigh" type="hinge" axis="0 1 0" range="-0.686 4.501"/>
          <inertial pos="-0.003047 -0.019315 -0.0305" quat="0.753383 0.077513 -0.027231 0.65243" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <geom class="collision" type="capsule" size="0.015 0.08" pos="-0.02 0 -0.08" quat="1 0 0 0"/>
          <geom class="collision" type="capsule" size="0.015 0.05099" pos="-0.01 0 -0.05" quat="0.995133 0 0.098538 0"/>
          <geom class="collision" type="capsule" size="0.015 0.022361" pos="-0.01 0 -0.18" quat="0.973249 0 -0.229753 0"/>
          <body name="RL_calf" pos="0 0 -0.213" quat="1 0 0 0">
            <joint name="RL_calf_joint" class="calf" type="hinge" axis="0 1 0" range="-2.818 -0.888"/>
            <inertial pos="0.004299 0.000977 -0.146197" quat="0.691246 0.003575 0.005111 0.722592" mass="0.195862" diaginertia="0.001498 0.001485 3.6e-05"/>
            <geom class="collision" type="capsule" size="0.01 0.065765" pos="0.01 0 -0.065" quat="0.997089 0 -0.076251 0"/>
            <geom class="collision" type="capsule" size="0.01 0.036401" pos="0.01 0 -0.165" quat="0.990334 0 0.138701 0"/>
            <geom name="RL_foot" class="foot" type="sphere" size="0.023" pos="0 0 -0.213" quat="1 0 0 0"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1881 -0.04675 0" quat="1 0 0 0">
        <joint name="RR_hip_joint" class="hip" type="hinge" axis="1 0 0" range="-0.863 0.863"/>
        <inertial pos="0.004917 0.007626 -8.9e-05" quat="0.495027 0.482891 0.507341 0.514169" mass="0.68" diaginertia="0.000734 0.000468 0.000399"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.045 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.031 0.02" pos="0 -0.065 0" quat="0.707107 0.707107 0 0"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0 0" quat="0.707107 0.707107 0 0"/>
        <body name="RR_thigh" pos="0 -0.08 0" quat="1 0 0 0">
          <joint name="RR_thigh_joint" class="thigh" type="hinge" axis="0 1 0" range="-0.686 4.501"/>
          <inertial pos="-0.003047 0.019315 -0.0305" quat="0.65243 -0.027231 0.077513 0.753383" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <geom class="collision" type="capsule" size="0.015 0.08" pos="-0.02 0 -0.08" quat="1 0 0 0"/>
          <geom class="collision" type="capsule" size="0.015 0.05099" pos="-0.01 0 -0.05" quat="0.995133 0 0.098538 0"/>
          <geom class="collision" type="capsule" size="0.015 0.022361" pos="-0.01 0 -0.18" quat="0.973249 0 -0.229753 0"/>
          <body name="RR_calf" pos="0 0 -0.213" quat="1 0 0 0">
            <joint name="RR_calf_joint" class="calf" type="hinge" axis="0 1 0" range="-2.818 -0.888"/>
            <inertial pos="0.004299 0.000977 -0.146197" quat="0.691246 0.003575 0.005111 0.722592" mass="0.195862" diaginertia="0.001498 0.001485 3.6e-05"/>
            <geom class="collision" type="capsule" size="0.01 0.065765" pos="0.01 0 -0.065" quat="0.997089 0 -0.076251 0"/>
            <geom class="collision" type="capsule" size="0.01 0.036401" pos="0.01 0 -0.165" quat="0.990334 0 0.138701 0"/>
            <geom name="RR_foot" class="foot" type="sphere" size="0.023" pos="0 0 -0.213" quat="1 0 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
