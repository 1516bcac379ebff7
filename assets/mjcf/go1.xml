<mujoco model="go1">
  <!-- Written by tools/make_mjcf.py from robot_facts.json (primary values). -->
  <!-- Primary source: MuJoCo Menagerie unitree_go1 values (total 12.743 kg; trunk 5.204 kg without the four hip rotors of the vendor URDF). -->
  <!-- Foot radius 0.023 m (Menagerie) rather than the URDF's 0.02 m. -->
  <!-- Joint ranges from the unitree_ros URDF, not the SDK soft limits. -->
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
    <body name="trunk" pos="0 0 0.3398">
      <freejoint name="root"/>
      <inertial pos="0.0223 0.002 -0.0005" mass="5.204" fullinertia="0.016812826 0.063009547 0.071654727 -0.0002296757957 -0.0002945531473 -4.187326911e-05"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.1881 0.04675 0.057"/>
      <site name="imu" pos="0 0 0"/>
      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.0049166 0.00762615 -8.865e-05" mass="0.68" fullinertia="0.0003993797744 0.0007334192893 0.0004684219363 1.458973097e-05 1.246087067e-06 -1.575184965e-06"/>
        <joint name="FR_hip" axis="1 0 0" range="-0.863 0.863"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0400 0" zaxis="0 1 0"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" mass="1.009" fullinertia="0.004598797721 0.004689222561 0.0008174477186 -6.13737384e-05 -0.0002275295578 -0.0006108080314"/>
          <joint name="FR_thigh" axis="0 1 0" range="-0.686 4.501"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2130"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" mass="0.195862" fullinertia="0.001484488743 0.001497635765 3.606819147e-05 -6.186249024e-07 -1.77200408e-05 -3.566275416e-06"/>
            <joint name="FR_calf" axis="0 1 0" range="-2.818 -0.888"/>
            <geom name="FR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1530"/>
            <geom name="FR_foot" class="foot" size="0.023" pos="0 0 -0.2130"/>
          </body>
        </body>
      </body>
      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.0049166 -0.00762615 -8.865e-05" mass="0.68" fullinertia="0.0003993797744 0.0007334192893 0.0004684219363 -1.458973097e-05 1.246087067e-06 1.575184965e-06"/>
        <joint name="FL_hip" axis="1 0 0" range="-0.863 0.863"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0400 0" zaxis="0 1 0"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" mass="1.009" fullinertia="0.004598797721 0.004689222561 0.0008174477186 6.13737384e-05 -0.0002275295578 0.0006108080314"/>
          <joint name="FL_thigh" axis="0 1 0" range="-0.686 4.501"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2130"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" mass="0.195862" fullinertia="0.001484488743 0.001497635765 3.606819147e-05 -6.186249024e-07 -1.77200408e-05 -3.566275416e-06"/>
            <joint name="FL_calf" axis="0 1 0" range="-2.818 -0.888"/>
            <geom name="FL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1530"/>
            <geom name="FL_foot" class="foot" size="0.023" pos="0 0 -0.2130"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.0049166 0.00762615 -8.865e-05" mass="0.68" fullinertia="0.0003993797744 0.0007334192893 0.0004684219363 -1.458973097e-05 -1.246087067e-06 -1.575184965e-06"/>
        <joint name="RR_hip" axis="1 0 0" range="-0.863 0.863"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0400 0" zaxis="0 1 0"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" mass="1.009" fullinertia="0.004598797721 0.004689222561 0.0008174477186 -6.13737384e-05 -0.0002275295578 -0.0006108080314"/>
          <joint name="RR_thigh" axis="0 1 0" range="-0.686 4.501"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2130"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" mass="0.195862" fullinertia="0.001484488743 0.001497635765 3.606819147e-05 -6.186249024e-07 -1.77200408e-05 -3.566275416e-06"/>
            <joint name="RR_calf" axis="0 1 0" range="-2.818 -0.888"/>
            <geom name="RR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1530"/>
            <geom name="RR_foot" class="foot" size="0.023" pos="0 0 -0.2130"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.0049166 -0.00762615 -8.865e-05" mass="0.68" fullinertia="0.0003993797744 0.0007334192893 0.0004684219363 1.458973097e-05 -1.246087067e-06 1.575184965e-06"/>
        <joint name="RL_hip" axis="1 0 0" range="-0.863 0.863"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0400 0" zaxis="0 1 0"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" mass="1.009" fullinertia="0.004598797721 0.004689222561 0.0008174477186 6.13737384e-05 -0.0002275295578 0.0006108080314"/>
          <joint name="RL_thigh" axis="0 1 0" range="-0.686 4.501"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2130"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" mass="0.195862" fullinertia="0.001484488743 0.001497635765 3.606819147e-05 -6.186249024e-07 -1.77200408e-05 -3.566275416e-06"/>
            <joint name="RL_calf" axis="0 1 0" range="-2.818 -0.888"/>
            <geom name="RL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1530"/>
            <geom name="RL_foot" class="foot" size="0.023" pos="0 0 -0.2130"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="FR_hip" joint="FR_hip" ctrlrange="-23.7 23.7"/>
    <motor name="FR_thigh" joint="FR_thigh" ctrlrange="-23.7 23.7"/>
    <motor name="FR_calf" joint="FR_calf" ctrlrange="-35.55 35.55"/>
    <motor name="FL_hip" joint="FL_hip" ctrlrange="-23.7 23.7"/>
    <motor name="FL_thigh" joint="FL_thigh" ctrlrange="-23.7 23.7"/>
    <motor name="FL_calf" joint="FL_calf" ctrlrange="-35.55 35.55"/>
    <motor name="RR_hip" joint="RR_hip" ctrlrange="-23.7 23.7"/>
    <motor name="RR_thigh" joint="RR_thigh" ctrlrange="-23.7 23.7"/>
    <motor name="RR_calf" joint="RR_calf" ctrlrange="-35.55 35.55"/>
    <motor name="RL_hip" joint="RL_hip" ctrlrange="-23.7 23.7"/>
    <motor name="RL_thigh" joint="RL_thigh" ctrlrange="-23.7 23.7"/>
    <motor name="RL_calf" joint="RL_calf" ctrlrange="-35.55 35.55"/>
  </actuator>
  <sensor>
    <framequat name="trunk_quat" objtype="site" objname="imu"/>
    <gyro name="trunk_gyro" site="imu"/>
    <accelerometer name="trunk_acc" site="imu"/>
  </sensor>
  <keyframe>
    <key name="home" qpos="0 0 0.3198 1 0 0 0 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6"/>
  </keyframe>
</mujoco>
