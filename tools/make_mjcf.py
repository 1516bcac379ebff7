"""Write assets/mjcf/{a1,go1,aliengo}.xml from the robot facts file.

The facts file (assets/robot_facts.json) lists the physical values of each robot with their
sources. This script turns the primary values into our
own MJCF models with primitive geoms; the generated files are committed, so the package never
needs the facts file at run time. Re-run after changing a choice below:

    python tools/make_mjcf.py [/path/to/robot_facts.json]   # default: assets/robot_facts.json

Choices where the facts list several values are made in CHOICES and repeated as comments in the
generated files.
"""
from __future__ import annotations

import json
import math
import pathlib
import sys

LEGS = ("FR", "FL", "RR", "RL")

# Nominal stance used by every robot: thigh 0.8 rad, calf -1.6 rad puts each foot straight under
# its thigh joint (the two link lengths are equal on all three robots), knee at about 92 degrees.
NOMINAL_LEG_Q = (0.0, 0.8, -1.6)

CHOICES = {
    "a1": {
        "foot_radius_key": "radius",
        "thigh_range": None,
        "notes": [
            "Primary source: MuJoCo Menagerie unitree_a1 values as listed in the facts file "
            "(total 12.453 kg; trunk 4.713 kg with the 2021 COM/inertia, the Menagerie hybrid).",
            "Kinematics: hip x 0.183, hip y 0.047, hip-to-thigh 0.08505 (2020 values, Menagerie/"
            "legged_gym), not the 0.1805 / 0.0838 of the current unitree_ros.",
            "Torque limits 33.5 N m on every joint (unitree_ros current, Menagerie forcerange), "
            "not legged_gym's 20/55/55.",
        ],
    },
    "go1": {
        "foot_radius_key": "radius_menagerie",
        "thigh_range": None,
        "notes": [
            "Primary source: MuJoCo Menagerie unitree_go1 values (total 12.743 kg; trunk 5.204 kg "
            "without the four hip rotors of the vendor URDF).",
            "Foot radius 0.023 m (Menagerie) rather than the URDF's 0.02 m.",
            "Joint ranges from the unitree_ros URDF, not the SDK soft limits.",
        ],
    },
    "aliengo": {
        "foot_radius_key": "radius",
        # The AlienGo thigh joint is continuous in every source; we bound it with the range of
        # unitree_ros const.xacro (-120 .. 240 deg) so that the model has finite joint limits.
        "thigh_range": (-2.0943951, 4.1887902),
        "notes": [
            "Primary source: unitree_ros aliengo_description (2022 kinematics and inertials), "
            "rotor links lumped into their parent bodies, foot into calf (total 24.937 kg).",
            "Kinematics: hip x 0.2407, hip-to-thigh 0.0868 (unitree_ros since 2022-02), not the "
            "older 0.2399 / 0.083.",
            "Thigh joint: continuous in every source; bounded here by const.xacro's -120..240 deg.",
            "Hip torque 35.278 N m (unitree_ros since 2022-02), calf 44.4 N m.",
        ],
    },
}

# Joint damping/armature: small values shared by all robots (Menagerie-like armature 0.01, light
# viscous damping). The controller supplies its own damping; these only represent the drive train.
ARMATURE = 0.01
DAMPING = 0.1


def fmt(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def full_inertia(inertia: dict) -> str:
    return fmt([inertia[k] for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")])


def build(name: str, facts: dict) -> str:
    robot = facts[name]
    choice = CHOICES[name]
    joints = robot["joints"]
    torque = joints["torque_limit_Nm"]
    foot_radius = float(robot["foot"][choice["foot_radius_key"]])
    kin = robot["kinematics"]
    thigh_len, calf_len = float(kin["thigh_length"]), float(kin["calf_length"])
    ranges = {
        "hip": joints["hip_abduction"]["range"],
        "thigh": choice["thigh_range"] or joints["thigh"]["range"],
        "calf": joints["calf"]["range"],
    }
    trunk = robot["trunk"]
    box = robot["trunk"]["collision"]["urdf_box_full_size_LxWxH"]
    half_box = [0.5 * b for b in box]
    q1, q2 = NOMINAL_LEG_Q[1], NOMINAL_LEG_Q[2]
    nominal_z = thigh_len * math.cos(q1) + calf_len * math.cos(q1 + q2) + foot_radius

    out = []
    w = out.append
    w(f'<mujoco model="{name}">')
    w("  <!-- Written by tools/make_mjcf.py from robot_facts.json (primary values). -->")
    for note in choice["notes"]:
        w(f"  <!-- {note} -->")
    w('  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>')
    w('  <option timestep="0.001" iterations="4" ls_iterations="8" integrator="Euler">')
    w('    <flag eulerdamp="disable"/>')
    w("  </option>")
    w("  <default>")
    w(f'    <joint armature="{ARMATURE}" damping="{DAMPING}"/>')
    w('    <motor ctrllimited="true"/>')
    w('    <default class="visual">')
    w('      <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.25 0.25 0.3 1"/>')
    w("    </default>")
    w('    <default class="foot">')
    # contype 0 / conaffinity 1: a foot touches geoms whose contype has bit 0 (ground, terrain),
    # never another part of the robot.
    w('      <geom type="sphere" contype="0" conaffinity="1" condim="3" friction="0.8 0.02 0.01"'
      ' group="3" density="0" rgba="0.1 0.1 0.1 1"/>')
    w("    </default>")
    w('    <default class="shin">')
    # conaffinity 2: shins touch only terrain blocks (contype bit 1), not the flat floor.
    w('      <geom type="capsule" contype="0" conaffinity="2" condim="3" friction="0.6 0.02 0.01"'
      ' group="3" density="0" rgba="0.3 0.3 0.35 1"/>')
    w("    </default>")
    w("  </default>")
    w("  <worldbody>")
    w(f'    <body name="trunk" pos="0 0 {nominal_z + 0.02:.4f}">')
    w('      <freejoint name="root"/>')
    w(f'      <inertial pos="{fmt(trunk["com"])}" mass="{trunk["mass"]}" '
      f'fullinertia="{full_inertia(trunk["inertia_full"])}"/>')
    w(f'      <geom name="trunk_visual" class="visual" type="box" size="{fmt(half_box)}"/>')
    w('      <site name="imu" pos="0 0 0"/>')
    for leg in LEGS:
        L = robot["legs"][leg]
        side = 1.0 if leg[1] == "L" else -1.0
        w(f'      <body name="{leg}_hip" pos="{fmt(L["hip_joint_pos_in_trunk"])}">')
        w(f'        <inertial pos="{fmt(L["hip"]["com"])}" mass="{L["hip"]["mass"]}" '
          f'fullinertia="{full_inertia(L["hip"]["inertia_full"])}"/>')
        w(f'        <joint name="{leg}_hip" axis="1 0 0" range="{fmt(ranges["hip"])}"/>')
        w(f'        <geom class="visual" type="cylinder" size="0.04 0.02" '
          f'pos="0 {0.5 * side * abs(L["thigh_joint_pos_in_hip"][1]):.4f} 0" zaxis="0 1 0"/>')
        w(f'        <body name="{leg}_thigh" pos="{fmt(L["thigh_joint_pos_in_hip"])}">')
        w(f'          <inertial pos="{fmt(L["thigh"]["com"])}" mass="{L["thigh"]["mass"]}" '
          f'fullinertia="{full_inertia(L["thigh"]["inertia_full"])}"/>')
        w(f'          <joint name="{leg}_thigh" axis="0 1 0" range="{fmt(ranges["thigh"])}"/>')
        w(f'          <geom class="visual" type="capsule" size="0.018" '
          f'fromto="0 0 0 0 0 {-thigh_len:.4f}"/>')
        w(f'          <body name="{leg}_calf" pos="{fmt(L["calf_joint_pos_in_thigh"])}">')
        w(f'            <inertial pos="{fmt(L["calf"]["com"])}" mass="{L["calf"]["mass"]}" '
          f'fullinertia="{full_inertia(L["calf"]["inertia_full"])}"/>')
        w(f'            <joint name="{leg}_calf" axis="0 1 0" range="{fmt(ranges["calf"])}"/>')
        w(f'            <geom name="{leg}_shin" class="shin" size="0.012" '
          f'fromto="0 0 -0.02 0 0 {-(calf_len - 0.06):.4f}"/>')
        w(f'            <geom name="{leg}_foot" class="foot" size="{foot_radius}" '
          f'pos="0 0 {-calf_len:.4f}"/>')
        w("          </body>")
        w("        </body>")
        w("      </body>")
    w("    </body>")
    w("  </worldbody>")
    w("  <actuator>")
    for leg in LEGS:
        for part, key in (("hip", "hip"), ("thigh", "thigh"), ("calf", "calf")):
            lim = float(torque[key])
            w(f'    <motor name="{leg}_{part}" joint="{leg}_{part}" ctrlrange="{-lim} {lim}"/>')
    w("  </actuator>")
    w("  <sensor>")
    w('    <framequat name="trunk_quat" objtype="site" objname="imu"/>')
    w('    <gyro name="trunk_gyro" site="imu"/>')
    w('    <accelerometer name="trunk_acc" site="imu"/>')
    w("  </sensor>")
    q_home = " ".join(fmt(NOMINAL_LEG_Q) for _ in LEGS)
    w("  <keyframe>")
    w(f'    <key name="home" qpos="0 0 {nominal_z:.4f} 1 0 0 0 {q_home}"/>')
    w("  </keyframe>")
    w("</mujoco>")
    return "\n".join(out) + "\n"


def main(argv: list[str]) -> None:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    default_facts = pathlib.Path(__file__).resolve().parent.parent / "assets" / "robot_facts.json"
    facts_path = pathlib.Path(argv[0] if argv else str(default_facts))
    facts = json.loads(facts_path.read_text())
    out_dir = pathlib.Path(__file__).resolve().parent.parent / "assets" / "mjcf"
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in CHOICES:
        (out_dir / f"{name}.xml").write_text(build(name, facts))
        print("wrote", out_dir / f"{name}.xml")


if __name__ == "__main__":
    main(sys.argv[1:])
