<mujoco model="aliengo">
  <!-- Written by tools/make_mjcf.py from robot_facts.json (primary values). -->
  <!-- Primary source: unitree_ros aliengo_description (2022 kinematics and inertials), rotor links lumped into their parent bodies, foot into calf (total 24.937 kg). -->
  <!-- Kinematics: hip x 0.2407, hip-to-thigh 0.0868 (unitree_ros since 2022-02), not the older 0.2399 / 0.083. -->
  <!-- Thigh joint: continuous in every source; bounded here by const.xacro's -120..240 deg. -->
  <!-- Hip torque 35.278 N m (unitree_ros since 2022-02), calf 44.4 N m. -->
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" iterations="4" ls_iterations="8" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <joint armature="0.01" damping="0.1"/>
    <motor ctrllimited="true"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.25 0.25 0.3 1"/>
    </default>
    <default class="foot">
      <geom type="sphere" contype="0" conaffinity="1" condim="3" friction="0.8 0.02 0.01" group="3" density="0" rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="shin">
      <geom type="capsule" contype="0" conaffinity="2" condim="3" friction="0.6 0.02 0.01" group="3" density="0" rgba="0.3 0.3 0.35 1"/>
    </default>
  </default>
  <worldbody>
    <body name="trunk" pos="0 0 0.3949">
      <freejoint name="root"/>
      <inertial pos="0.00838950724 0.00365535334 0.000259940469" mass="12.229" fullinertia="0.05412693476 0.25876088 0.2843960987 0.001684775719 0.0002346011537 0.0001191992218"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.3235 0.075 0.056"/>
      <site name="imu" pos="0 0 0"/>
      <body name="FR_hip" pos="0.2407 -0.051 0">
        <inertial pos="-0.0206763268 -0.0161443628 -1.39761571e-05" mass="2.139" fullinertia="0.002559307035 0.004131566972 0.004327705946 0.0006422927078 1.899718844e-06 -1.254094155e-06"/>
        <joint name="FR_hip" axis="1 0 0" range="-1.221730476 1.221730476"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0434 0" zaxis="0 1 0"/>
        <body name="FR_thigh" pos="0 -0.0868 0">
          <inertial pos="-0.00464704669 0.0202824942 -0.0399470311" mass="0.771" fullinertia="0.005577994841 0.004734426109 0.001493561514 -6.906280209e-05 -0.0003484397565 -0.000614508456"/>
          <joint name="FR_thigh" axis="0 1 0" range="-2.0943951 4.1887902"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2500"/>
          <body name="FR_calf" pos="0 0 -0.25">
            <inertial pos="0.00215605618 4.88426966e-05 -0.166671258" mass="0.267" fullinertia="0.002683513573 0.002696057148 5.479694416e-05 3.085010764e-08 -8.147233819e-06 -8.309826431e-07"/>
            <joint name="FR_calf" axis="0 1 0" range="-2.775073511 -0.6457718232"/>
            <geom name="FR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1900"/>
            <geom name="FR_foot" class="foot" size="0.0265" pos="0 0 -0.2500"/>
          </body>
        </body>
      </body>
      <body name="FL_hip" pos="0.2407 0.051 0">
        <inertial pos="-0.0206763268 0.0161443628 -1.39761571e-05" mass="2.139" fullinertia="0.002559307035 0.004131566972 0.004327705946 -0.0006422927078 1.899718844e-06 1.254094155e-06"/>
        <joint name="FL_hip" axis="1 0 0" range="-1.221730476 1.221730476"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0434 0" zaxis="0 1 0"/>
        <body name="FL_thigh" pos="0 0.0868 0">
          <inertial pos="-0.00464704669 -0.0202824942 -0.0399470311" mass="0.771" fullinertia="0.005577994841 0.004734426109 0.001493561514 6.906280209e-05 -0.0003484397565 0.000614508456"/>
          <joint name="FL_thigh" axis="0 1 0" range="-2.0943951 4.1887902"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2500"/>
          <body name="FL_calf" pos="0 0 -0.25">
            <inertial pos="0.00215605618 4.88426966e-05 -0.166671258" mass="0.267" fullinertia="0.002683513573 0.002696057148 5.479694416e-05 3.085010764e-08 -8.147233819e-06 -8.309826431e-07"/>
            <joint name="FL_calf" axis="0 1 0" range="-2.775073511 -0.6457718232"/>
            <geom name="FL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1900"/>
            <geom name="FL_foot" class="foot" size="0.0265" pos="0 0 -0.2500"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.2407 -0.051 0">
        <inertial pos="0.0206763268 -0.0161443628 -1.39761571e-05" mass="2.139" fullinertia="0.002559307035 0.004131566972 0.004327705946 -0.0006422927078 -1.899718844e-06 -1.254094155e-06"/>
        <joint name="RR_hip" axis="1 0 0" range="-1.221730476 1.221730476"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0434 0" zaxis="0 1 0"/>
        <body name="RR_thigh" pos="0 -0.0868 0">
          <inertial pos="-0.00464704669 0.0202824942 -0.0399470311" mass="0.771" fullinertia="0.005577994841 0.004734426109 0.001493561514 -6.906280209e-05 -0.0003484397565 -0.000614508456"/>
          <joint name="RR_thigh" axis="0 1 0" range="-2.0943951 4.1887902"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2500"/>
          <body name="RR_calf" pos="0 0 -0.25">
            <inertial pos="0.00215605618 4.88426966e-05 -0.166671258" mass="0.267" fullinertia="0.002683513573 0.002696057148 5.479694416e-05 3.085010764e-08 -8.147233819e-06 -8.309826431e-07"/>
            <joint name="RR_calf" axis="0 1 0" range="-2.775073511 -0.6457718232"/>
            <geom name="RR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1900"/>
            <geom name="RR_foot" class="foot" size="0.0265" pos="0 0 -0.2500"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.2407 0.051 0">
        <inertial pos="0.0206763268 0.0161443628 -1.39761571e-05" mass="2.139" fullinertia="0.002559307035 0.004131566972 0.004327705946 0.0006422927078 -1.899718844e-06 1.254094155e-06"/>
        <joint name="RL_hip" axis="1 0 0" range="-1.221730476 1.221730476"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0434 0" zaxis="0 1 0"/>
        <body name="RL_thigh" pos="0 0.0868 0">
          <inertial pos="-0.00464704669 -0.0202824942 -0.0399470311" mass="0.771" fullinertia="0.005577994841 0.004734426109 0.001493561514 6.906280209e-05 -0.0003484397565 0.000614508456"/>
          <joint name="RL_thigh" axis="0 1 0" range="-2.0943951 4.1887902"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2500"/>
          <body name="RL_calf" pos="0 0 -0.25">
            <inertial pos="0.00215605618 4.88426966e-05 -0.166671258" mass="0.267" fullinertia="0.002683513573 0.002696057148 5.479694416e-05 3.085010764e-08 -8.147233819e-06 -8.309826431e-07"/>
            <joint name="RL_calf" axis="0 1 0" range="-2.775073511 -0.6457718232"/>
            <geom name="RL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1900"/>
            <geom name="RL_foot" class="foot" size="0.0265" pos="0 0 -0.2500"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="FR_hip" joint="FR_hip" ctrlrange="-35.278 35.278"/>
    <motor name="FR_thigh" joint="FR_thigh" ctrlrange="-35.278 35.278"/>
    <motor name="FR_calf" joint="FR_calf" ctrlrange="-44.4 44.4"/>
    <motor name="FL_hip" joint="FL_hip" ctrlrange="-35.278 35.278"/>
    <motor name="FL_thigh" joint="FL_thigh" ctrlrange="-35.278 35.278"/>
    <motor name="FL_calf" joint="FL_calf" ctrlrange="-44.4 44.4"/>
    <motor name="RR_hip" joint="RR_hip" ctrlrange="-35.278 35.278"/>
    <motor name="RR_thigh" joint="RR_thigh" ctrlrange="-35.278 35.278"/>
    <motor name="RR_calf" joint="RR_calf" ctrlrange="-44.4 44.4"/>
    <motor name="RL_hip" joint="RL_hip" ctrlrange="-35.278 35.278"/>
    <motor name="RL_thigh" joint="RL_thigh" ctrlrange="-35.278 35.278"/>
    <motor name="RL_calf" joint="RL_calf" ctrlrange="-44.4 44.4"/>
  </actuator>
  <sensor>
    <framequat name="trunk_quat" objtype="site" objname="imu"/>
    <gyro name="trunk_gyro" site="imu"/>
    <accelerometer name="trunk_acc" site="imu"/>
  </sensor>
  <keyframe>
    <key name="home" qpos="0 0 0.3749 1 0 0 0 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6"/>
  </keyframe>
</mujoco>
