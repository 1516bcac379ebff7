<mujoco model="a1">
  <!-- Written by tools/make_mjcf.py from robot_facts.json (primary values). -->
  <!-- Primary source: MuJoCo Menagerie unitree_a1 values as listed in the facts file (total 12.453 kg; trunk 4.713 kg with the 2021 COM/inertia, the Menagerie hybrid). -->
  <!-- Kinematics: hip x 0.183, hip y 0.047, hip-to-thigh 0.08505 (2020 values, Menagerie/legged_gym), not the 0.1805 / 0.0838 of the current unitree_ros. -->
  <!-- Torque limits 33.5 N m on every joint (unitree_ros current, Menagerie forcerange), not legged_gym's 20/55/55. -->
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
    <body name="trunk" pos="0 0 0.3187">
      <freejoint name="root"/>
      <inertial pos="0 0.0041 -0.0005" mass="4.713" fullinertia="0.0158533 0.0377999 0.0456542 -3.66e-05 -6.11e-05 -2.75e-05"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.1335 0.097 0.057"/>
      <site name="imu" pos="0 0 0"/>
      <body name="FR_hip" pos="0.183 -0.047 0">
        <inertial pos="-0.003311 -0.000635 3.1e-05" mass="0.696" fullinertia="0.0004692460393 0.0008074896437 0.000552929317 9.409159588e-06 -3.420672663e-07 4.660488549e-07"/>
        <joint name="FR_hip" axis="1 0 0" range="-0.802851 0.802851"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0425 0" zaxis="0 1 0"/>
        <body name="FR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" fullinertia="0.005529060041 0.005139338544 0.001367791415 -4.824976023e-06 0.0003438684668 -2.244739012e-05"/>
          <joint name="FR_thigh" axis="0 1 0" range="-1.0472 4.18879"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2000"/>
          <body name="FR_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" fullinertia="0.00338556251 0.00340344 4.38508899e-05 0 -0.000167426859 0"/>
            <joint name="FR_calf" axis="0 1 0" range="-2.69653 -0.916298"/>
            <geom name="FR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1400"/>
            <geom name="FR_foot" class="foot" size="0.02" pos="0 0 -0.2000"/>
          </body>
        </body>
      </body>
      <body name="FL_hip" pos="0.183 0.047 0">
        <inertial pos="-0.003311 0.000635 3.1e-05" mass="0.696" fullinertia="0.0004692460393 0.0008074896437 0.000552929317 -9.409159588e-06 -3.420672663e-07 -4.660488549e-07"/>
        <joint name="FL_hip" axis="1 0 0" range="-0.802851 0.802851"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0425 0" zaxis="0 1 0"/>
        <body name="FL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" fullinertia="0.005529060041 0.005139338544 0.001367791415 4.824976023e-06 0.0003438684668 2.244739012e-05"/>
          <joint name="FL_thigh" axis="0 1 0" range="-1.0472 4.18879"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2000"/>
          <body name="FL_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" fullinertia="0.00338556251 0.00340344 4.38508899e-05 0 -0.000167426859 0"/>
            <joint name="FL_calf" axis="0 1 0" range="-2.69653 -0.916298"/>
            <geom name="FL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1400"/>
            <geom name="FL_foot" class="foot" size="0.02" pos="0 0 -0.2000"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.183 -0.047 0">
        <inertial pos="0.003311 -0.000635 3.1e-05" mass="0.696" fullinertia="0.0004692460393 0.0008074896437 0.000552929317 -9.409159588e-06 3.420672663e-07 4.660488549e-07"/>
        <joint name="RR_hip" axis="1 0 0" range="-0.802851 0.802851"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 -0.0425 0" zaxis="0 1 0"/>
        <body name="RR_thigh" pos="0 -0.08505 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="1.013" fullinertia="0.005529060041 0.005139338544 0.001367791415 -4.824976023e-06 0.0003438684668 -2.244739012e-05"/>
          <joint name="RR_thigh" axis="0 1 0" range="-1.0472 4.18879"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2000"/>
          <body name="RR_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" fullinertia="0.00338556251 0.00340344 4.38508899e-05 0 -0.000167426859 0"/>
            <joint name="RR_calf" axis="0 1 0" range="-2.69653 -0.916298"/>
            <geom name="RR_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1400"/>
            <geom name="RR_foot" class="foot" size="0.02" pos="0 0 -0.2000"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.183 0.047 0">
        <inertial pos="0.003311 0.000635 3.1e-05" mass="0.696" fullinertia="0.0004692460393 0.0008074896437 0.000552929317 9.409159588e-06 3.420672663e-07 -4.660488549e-07"/>
        <joint name="RL_hip" axis="1 0 0" range="-0.802851 0.802851"/>
        <geom class="visual" type="cylinder" size="0.04 0.02" pos="0 0.0425 0" zaxis="0 1 0"/>
        <body name="RL_thigh" pos="0 0.08505 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="1.013" fullinertia="0.005529060041 0.005139338544 0.001367791415 4.824976023e-06 0.0003438684668 2.244739012e-05"/>
          <joint name="RL_thigh" axis="0 1 0" range="-1.0472 4.18879"/>
          <geom class="visual" type="capsule" size="0.018" fromto="0 0 0 0 0 -0.2000"/>
          <body name="RL_calf" pos="0 0 -0.2">
            <inertial pos="0.00472659 0 -0.131975" mass="0.226" fullinertia="0.00338556251 0.00340344 4.38508899e-05 0 -0.000167426859 0"/>
            <joint name="RL_calf" axis="0 1 0" range="-2.69653 -0.916298"/>
            <geom name="RL_shin" class="shin" size="0.012" fromto="0 0 -0.02 0 0 -0.1400"/>
            <geom name="RL_foot" class="foot" size="0.02" pos="0 0 -0.2000"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="FR_hip" joint="FR_hip" ctrlrange="-33.5 33.5"/>
    <motor name="FR_thigh" joint="FR_thigh" ctrlrange="-33.5 33.5"/>
    <motor name="FR_calf" joint="FR_calf" ctrlrange="-33.5 33.5"/>
    <motor name="FL_hip" joint="FL_hip" ctrlrange="-33.5 33.5"/>
    <motor name="FL_thigh" joint="FL_thigh" ctrlrange="-33.5 33.5"/>
    <motor name="FL_calf" joint="FL_calf" ctrlrange="-33.5 33.5"/>
    <motor name="RR_hip" joint="RR_hip" ctrlrange="-33.5 33.5"/>
    <motor name="RR_thigh" joint="RR_thigh" ctrlrange="-33.5 33.5"/>
    <motor name="RR_calf" joint="RR_calf" ctrlrange="-33.5 33.5"/>
    <motor name="RL_hip" joint="RL_hip" ctrlrange="-33.5 33.5"/>
    <motor name="RL_thigh" joint="RL_thigh" ctrlrange="-33.5 33.5"/>
    <motor name="RL_calf" joint="RL_calf" ctrlrange="-33.5 33.5"/>
  </actuator>
  <sensor>
    <framequat name="trunk_quat" objtype="site" objname="imu"/>
    <gyro name="trunk_gyro" site="imu"/>
    <accelerometer name="trunk_acc" site="imu"/>
  </sensor>
  <keyframe>
    <key name="home" qpos="0 0 0.2987 1 0 0 0 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6 0 0.8 -1.6"/>
  </keyframe>
</mujoco>
