"""Robot configurations: A1, Go1 and AlienGo.

`get(name)` returns a frozen `RobotConfig` whose geometry is read from the robot's MJCF
(`assets/mjcf/<name>.xml`, written by `tools/make_mjcf.py` from the robot facts), so that the
numbers the controller uses (leg geometry, mass, single-rigid-body inertia) are never typed twice.

Conventions: legs ordered FR, FL, RR, RL; joints per leg (hip, thigh, calf); x forward, y left,
z up; all arrays are read-only numpy float64.
"""
from __future__ import annotations

import dataclasses
import functools
import pathlib

import numpy as np

from rlmpc_jax import ASSETS_DIR

LEGS = ("FR", "FL", "RR", "RL")
JOINTS_PER_LEG = ("hip", "thigh", "calf")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG)
FOOT_GEOMS = tuple(f"{leg}_foot" for leg in LEGS)
# +1 for left legs (thigh joint at +y of the hip), -1 for right legs.
LEG_SIDE = np.array([-1.0, 1.0, -1.0, 1.0])

# Nominal stance of every robot: thigh 0.8 rad, calf -1.6 rad, each foot under its thigh joint.
NOMINAL_LEG_Q = (0.0, 0.8, -1.6)


@dataclasses.dataclass(frozen=True)
class PDGains:
    """Joint PD gains of the low-level controller (N m / rad, N m s / rad)."""

    swing_kp: float
    swing_kd: float
    stance_kd: float
    stand_kp: float
    stand_kd: float


# Authors' training gains for A1-size robots (swing Kp 60 / Kd 1, settle Kp 60 / Kd 3), except the
# stance joint damping: the authors' 0.5 N m s/rad costs the baseline about 10 % of its speed
# (a force the MPC cannot see), 0.2 keeps the legs calm at a third of the loss. AlienGo (twice the
# mass, 25 % longer legs) gets proportionally stiffer gains.
_GAINS = {
    "a1": PDGains(swing_kp=60.0, swing_kd=1.0, stance_kd=0.2, stand_kp=60.0, stand_kd=3.0),
    "go1": PDGains(swing_kp=60.0, swing_kd=1.0, stance_kd=0.2, stand_kp=60.0, stand_kd=3.0),
    "aliengo": PDGains(swing_kp=100.0, swing_kd=2.0, stance_kd=0.4, stand_kp=120.0, stand_kd=5.0),
}

# Trunk height below which a robot counts as fallen (A1 value of the authors, scaled by leg length).
_FALL_HEIGHT = {"a1": 0.12, "go1": 0.13, "aliengo": 0.15}

ROBOT_NAMES = tuple(_GAINS)


@dataclasses.dataclass(frozen=True, eq=False)
class RobotConfig:
    """Everything the controller knows about a robot. Hashable by identity (one per name).

    Attributes:
      name: "a1", "go1" or "aliengo".
      mjcf_path: path of the robot's MJCF file.
      mass: total mass (kg).
      body_inertia: (3, 3) composite inertia of the whole robot about its COM at the nominal
        stance, in the trunk frame (kg m^2): the single-rigid-body inertia of the MPC.
      com_offset: (3,) whole-robot COM at the nominal stance, trunk frame (m).
      hip_offsets: (4, 3) hip (abduction) joint positions in the trunk frame (m).
      thigh_offset: lateral distance hip joint -> thigh joint (m), positive; left legs +y.
      leg_side: (4,) +1 for left legs, -1 for right legs.
      thigh_length, calf_length: link lengths (m).
      foot_radius: foot sphere radius (m).
      nominal_q: (12,) joint angles of the nominal stance (rad).
      nominal_height: trunk-origin height above flat ground at the nominal stance, trunk level (m).
      nominal_feet: (4, 3) foot centres at the nominal stance, trunk frame (m).
      joint_lower, joint_upper: (12,) joint ranges (rad).
      torque_limits: (12,) motor torque limits (N m).
      link_masses: (4, 3) masses of each leg's hip, thigh and calf bodies (kg).
      link_coms: (4, 3, 3) their COMs in their own body frames (m).
      gains: default PD gains.
      fall_height: trunk height under which an episode or a run counts as fallen (m).
    """

    name: str
    mjcf_path: str
    mass: float
    body_inertia: np.ndarray
    com_offset: np.ndarray
    hip_offsets: np.ndarray
    thigh_offset: float
    leg_side: np.ndarray
    thigh_length: float
    calf_length: float
    foot_radius: float
    nominal_q: np.ndarray
    nominal_height: float
    nominal_feet: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    torque_limits: np.ndarray
    link_masses: np.ndarray
    link_coms: np.ndarray
    gains: PDGains
    fall_height: float

    @property
    def gravity(self) -> float:
        return 9.81

    @property
    def weight(self) -> float:
        return self.mass * self.gravity

    def __repr__(self) -> str:
        return f"RobotConfig(name={self.name!r}, mass={self.mass:.3f})"


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def mjcf_path(name: str) -> pathlib.Path:
    return ASSETS_DIR / "mjcf" / f"{name}.xml"


def composite_inertia(model, data) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and inertia about the COM of all bodies, in the world frame.

    Args:
      model, data: a MuJoCo model and data after `mj_kinematics` (needs xipos, ximat).
    Returns:
      (mass, com (3,), inertia (3, 3)).
    """
    masses = model.body_mass[1:]
    positions = data.xipos[1:]
    mass = float(masses.sum())
    com = (masses[:, None] * positions).sum(0) / mass
    inertia = np.zeros((3, 3))
    for b in range(1, model.nbody):
        rot = data.ximat[b].reshape(3, 3)
        inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T
        r = data.xipos[b] - com
        inertia += model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


@functools.lru_cache(maxsize=None)
def get(name: str) -> RobotConfig:
    """The configuration of robot `name` (one of ROBOT_NAMES). Cached: one object per name."""
    if name not in _GAINS:
        raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(ROBOT_NAMES)}")
    import mujoco  # imported here so that pure-JAX users of the configs pay for it once

    path = mjcf_path(name)
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)

    def jid(joint: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)

    def bid(body: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)

    hip_offsets = np.array([model.body_pos[bid(f"{leg}_hip")] for leg in LEGS])
    thigh_offsets = np.array([model.body_pos[bid(f"{leg}_thigh")] for leg in LEGS])
    calf_offsets = np.array([model.body_pos[bid(f"{leg}_calf")] for leg in LEGS])
    foot_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in FOOT_GEOMS]
    foot_offsets = np.array([model.geom_pos[g] for g in foot_ids])
    thigh_offset = float(abs(thigh_offsets[0, 1]))
    if not np.allclose(np.abs(thigh_offsets[:, 1]), thigh_offset) or not np.allclose(
        np.sign(thigh_offsets[:, 1]), LEG_SIDE
    ):
        raise ValueError(f"{path}: thigh joints are not mirrored as FR, FL, RR, RL expect")
    thigh_length = float(-calf_offsets[0, 2])
    calf_length = float(-foot_offsets[0, 2])
    foot_radius = float(model.geom_size[foot_ids[0], 0])

    joint_ids = [jid(j) for j in JOINT_NAMES]
    if min(joint_ids) < 0:
        raise ValueError(f"{path}: missing one of the joints {JOINT_NAMES}")
    joint_range = np.array([model.jnt_range[j] for j in joint_ids])
    actuator_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in JOINT_NAMES]
    torque_limits = np.array([model.actuator_ctrlrange[a, 1] for a in actuator_ids])

    link_ids = [[bid(f"{leg}_{part}") for part in JOINTS_PER_LEG] for leg in LEGS]
    link_masses = np.array([[model.body_mass[b] for b in row] for row in link_ids])
    link_coms = np.array([[model.body_ipos[b] for b in row] for row in link_ids])

    nominal_q = np.tile(NOMINAL_LEG_Q, 4)
    # Nominal stance, trunk at the origin and level: composite inertia and foot positions.
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    for j, q in zip(joint_ids, nominal_q):
        data.qpos[model.jnt_qposadr[j]] = q
    mujoco.mj_kinematics(model, data)
    mass, com, inertia = composite_inertia(model, data)
    nominal_feet = np.array([data.geom_xpos[g] for g in foot_ids])
    nominal_height = float(-nominal_feet[:, 2].mean() + foot_radius)

    return RobotConfig(
        name=name,
        mjcf_path=str(path),
        mass=mass,
        body_inertia=_readonly(0.5 * (inertia + inertia.T)),
        com_offset=_readonly(com),
        hip_offsets=_readonly(hip_offsets),
        thigh_offset=thigh_offset,
        leg_side=_readonly(LEG_SIDE),
        thigh_length=thigh_length,
        calf_length=calf_length,
        foot_radius=foot_radius,
        nominal_q=_readonly(nominal_q),
        nominal_height=nominal_height,
        nominal_feet=_readonly(nominal_feet),
        joint_lower=_readonly(joint_range[:, 0]),
        joint_upper=_readonly(joint_range[:, 1]),
        torque_limits=_readonly(torque_limits),
        link_masses=_readonly(link_masses),
        link_coms=_readonly(link_coms),
        gains=_GAINS[name],
        fall_height=_FALL_HEIGHT[name],
    )
