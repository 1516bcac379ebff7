"""Randomised scenario conditions: what one seed of a scenario meets, drawn reproducibly.

A scenario's outcome on flat ground with the true state is deterministic: a seed changed
nothing, so one run was a sample of one. `draw(ranges, seed, duration_s)` turns a seed into the
conditions a robot meets in one run, from the ranges of a `ConditionRanges`:

  friction          ground (floor and terrain) sliding friction, uniform in `friction`
  base_xy, base_yaw initial trunk position offset (m, uniform in ±base_xy) and heading (rad)
  roll, pitch       initial trunk tilt (rad, uniform in ±base_tilt)
  base_dz           initial trunk height above nominal (m, uniform in [0, base_dz])
  joint_offsets     (12,) initial joint angle noise (rad, uniform in ±joint_noise)
  gait_start        where in the gait cycle the run starts, as a fraction u in [0, 1); the
                    controller starts at the segment boundary floor(u · segments) / segments
                    (its MPC ticks must coincide with segment boundaries, `controller`)
  payload_shift     (3,) payload position offset from the scenario's nominal (m, trunk frame,
                    uniform in ±payload_box)
  pushes            `pushes` horizontal pushes on the trunk: start time uniform in the push
                    window, duration uniform in `push_duration` (s), magnitude uniform in
                    `push_force` (N), direction uniform in [0, 2π)
  sensor_seed       the seed of the sensor-noise stream (with estimator=kalman)

The CPU loop (`deploy ... draw=<scenario>`) and the MJX env apply the same draw. Numpy only: this
module is below every other one and imports none of the package.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rlmpc_jax import cli


class ConditionError(ValueError):
    """A condition range that is empty or unphysical."""


def _range(name, value, lo_min=None, strictly_positive=False):
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ConditionError(f"{name}={value}: need lo <= hi, both finite")
    if strictly_positive and lo <= 0:
        raise ConditionError(f"{name}={value}: must be > 0")
    if lo_min is not None and lo < lo_min:
        raise ConditionError(f"{name}={value}: must be >= {lo_min}")


@dataclasses.dataclass(frozen=True)
class ConditionRanges:
    """Ranges of the conditions a scenario's runs are drawn from (SI units; see the module).

    push_window: (start, end) of the push start times, s; end None = the run's end less the
    longest push. Every range is checked: friction > 0, nothing negative, lo <= hi.
    """

    friction: tuple[float, float] = cli.meaning("ground friction range", default=(0.6, 1.0))
    base_xy: float = cli.meaning("start position noise (m)", default=0.02)
    base_yaw: float = cli.meaning("start yaw noise (rad)", default=0.1)
    base_tilt: float = cli.meaning("start roll and pitch noise (rad)", default=0.02)
    base_dz: float = cli.meaning("start height noise (m)", default=0.01)
    joint_noise: float = cli.meaning("start joint angle noise (rad)", default=0.05)
    gait_start: bool = cli.meaning("draw the gait's start phase", default=True)
    payload_box: tuple[float, float, float] = cli.meaning(
        "payload position noise box (m)", default=(0.02, 0.02, 0.01))
    pushes: int = cli.meaning("pushes on the trunk per run", default=1)
    push_window: tuple[float, float | None] = cli.meaning(
        "(start, end) of the push start times (s; end None: the run's end)", default=(1.0, None))
    push_force: tuple[float, float] = cli.meaning("push force range (N)", default=(20.0, 60.0))
    push_duration: tuple[float, float] = cli.meaning("push duration range (s)", default=(0.1, 0.2))

    def __post_init__(self):
        _range("friction", self.friction, strictly_positive=True)
        if self.friction[1] > 3.0:
            raise ConditionError(f"friction={self.friction}: allowed up to 3.0")
        for name in ("base_xy", "base_yaw", "base_tilt", "base_dz", "joint_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConditionError(f"{name}={value}: must be a finite number >= 0")
        if self.base_tilt > 0.3 or self.joint_noise > 0.3 or self.base_xy > 1.0:
            raise ConditionError(f"base_tilt={self.base_tilt}, joint_noise={self.joint_noise} rad, "
                                 f"base_xy={self.base_xy} m: allowed up to 0.3, 0.3 and 1.0")
        if len(self.payload_box) != 3 or any(not (math.isfinite(v) and v >= 0)
                                              for v in self.payload_box):
            raise ConditionError(f"payload_box={self.payload_box}: three finite numbers >= 0 (m)")
        if not isinstance(self.pushes, int) or self.pushes < 0:
            raise ConditionError(f"pushes={self.pushes!r}: a whole number >= 0")
        _range("push_force", self.push_force, lo_min=0.0)
        _range("push_duration", self.push_duration, strictly_positive=True)
        start, end = self.push_window
        if not (math.isfinite(start) and start >= 0) or (end is not None and end < start):
            raise ConditionError(f"push_window={self.push_window}: need 0 <= start <= end")


IDEAL = ConditionRanges(friction=(0.8, 0.8), base_xy=0.0, base_yaw=0.0, base_tilt=0.0, base_dz=0.0,
                        joint_noise=0.0, gait_start=False, payload_box=(0.0, 0.0, 0.0), pushes=0)
"""No randomisation: the scene's friction 0.8, the nominal pose, no pushes (today's single run)."""


@dataclasses.dataclass(frozen=True)
class Push:
    """A horizontal push on the trunk (world frame, at its COM): start_s, duration_s, force (N)."""

    start_s: float
    duration_s: float
    fx: float
    fy: float


@dataclasses.dataclass(frozen=True)
class Conditions:
    """One draw (see the module docstring for each field)."""

    seed: int
    friction: float
    base_xy: tuple[float, float]
    base_yaw: float
    roll: float
    pitch: float
    base_dz: float
    joint_offsets: tuple[float, ...]
    gait_start: float
    payload_shift: tuple[float, float, float]
    pushes: tuple[Push, ...]
    sensor_seed: int

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_json(d: dict) -> "Conditions":
        d = dict(d)
        d["pushes"] = tuple(Push(**p) for p in d["pushes"])
        for key in ("base_xy", "joint_offsets", "payload_shift"):
            d[key] = tuple(d[key])
        return Conditions(**d)

    def push_force_at(self, t: float) -> tuple[float, float]:
        """(fx, fy) N of the pushes acting at time t (s); pushes add where they overlap."""
        fx = fy = 0.0
        for p in self.pushes:
            if p.start_s <= t < p.start_s + p.duration_s:
                fx, fy = fx + p.fx, fy + p.fy
        return fx, fy

    def gait_phase(self, segments: int) -> float:
        """The start phase on a segment boundary of a gait with `segments` segments."""
        return math.floor(self.gait_start * segments) / segments


def draw(ranges: ConditionRanges, seed: int, duration_s: float) -> Conditions:
    """The conditions of run `seed` of a scenario with these ranges, lasting duration_s.

    The same (ranges, seed, duration_s) give the same draw on every machine (numpy's PCG64 from
    the seed); the stream is consumed in a fixed order whatever the ranges, so widening one range
    leaves the others' draws unchanged."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConditionError(f"seed={seed!r}: a whole number >= 0")
    rng = np.random.default_rng([int(seed), 0xC0DE])
    u = rng.uniform(size=24)  # fixed-size block for the scalar draws
    friction = ranges.friction[0] + (ranges.friction[1] - ranges.friction[0]) * u[0]
    sym = lambda v, x: float(v * (2.0 * x - 1.0))  # noqa: E731  uniform in ±v
    joint = tuple(sym(ranges.joint_noise, x) for x in u[7:19])
    payload = tuple(sym(b, x) for b, x in zip(ranges.payload_box, u[19:22]))
    longest = ranges.push_duration[1]
    start_lo = ranges.push_window[0]
    start_hi = ranges.push_window[1] if ranges.push_window[1] is not None else duration_s - longest
    pushes = []
    push_u = rng.uniform(size=(max(ranges.pushes, 0), 4))
    for a, b, c, d in push_u:
        if start_hi < start_lo:  # the run is too short for a push in its window
            break
        magnitude = ranges.push_force[0] + (ranges.push_force[1] - ranges.push_force[0]) * c
        angle = 2.0 * math.pi * d
        pushes.append(Push(start_s=float(start_lo + (start_hi - start_lo) * a),
                           duration_s=float(ranges.push_duration[0]
                                            + (ranges.push_duration[1]
                                               - ranges.push_duration[0]) * b),
                           fx=float(magnitude * math.cos(angle)),
                           fy=float(magnitude * math.sin(angle))))
    return Conditions(
        seed=int(seed), friction=float(friction),
        base_xy=(sym(ranges.base_xy, u[1]), sym(ranges.base_xy, u[2])),
        base_yaw=sym(ranges.base_yaw, u[3]), roll=sym(ranges.base_tilt, u[4]),
        pitch=sym(ranges.base_tilt, u[5]), base_dz=float(ranges.base_dz * u[6]),
        joint_offsets=joint, gait_start=float(u[22]) if ranges.gait_start else 0.0,
        payload_shift=payload, pushes=tuple(sorted(pushes, key=lambda p: p.start_s)),
        sensor_seed=int(seed))


# A later steer (deploy yaw_start_s > 0; the env's profile_yaw_start_s) ramps the yaw rate in
# over this long (s).
YAW_RAMP_S = 0.5


def command_ramp(t, ramp_s: float, yaw_start_s: float):
    """(ramp, yaw_ramp), each in [0, 1], at time t (s; a float or an array, float64): the share
    of the forward and lateral command, ramped in over ramp_s from 0 (1 when ramp_s <= 0), and of
    the yaw rate: over YAW_RAMP_S from yaw_start_s when that is > 0, else the same as the others.
    The one ramp of the CPU loop's constant command (deploy.command_table) and the MJX env's
    profile command mode."""
    t = np.asarray(t, np.float64)
    ramp = np.ones_like(t) if ramp_s <= 0 else np.minimum(1.0, t / ramp_s)
    yaw_ramp = np.clip((t - yaw_start_s) / YAW_RAMP_S, 0.0, 1.0) if yaw_start_s > 0 else ramp
    return ramp, yaw_ramp


def start_qpos(draw: Conditions | None, nominal_height: float, nominal_q, qpos0=None) -> np.ndarray:
    """(7 + 12,) float64 start qpos of a run: the trunk at (0, 0, nominal_height), level, the
    joints at nominal_q, moved by the draw (xy, height, roll/pitch/yaw, joint offsets) if any.
    qpos0: the model's qpos0 to start from (only its length matters for the robot alone)."""
    qpos = np.zeros(19) if qpos0 is None else np.array(qpos0, np.float64)
    qpos[:3] = [0.0, 0.0, nominal_height]
    qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    qpos[7:19] = nominal_q
    if draw is not None:
        qpos[:3] += [draw.base_xy[0], draw.base_xy[1], draw.base_dz]
        qpos[3:7] = rpy_to_quat(draw.roll, draw.pitch, draw.base_yaw)
        qpos[7:19] += np.asarray(draw.joint_offsets)
    return qpos


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(4,) w, x, y, z of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


# The ranges of each paper scenario (`rlmpc_jax.experiments`), one place. Every scenario draws
# the ground friction, the start pose and joint noise, the gait's start phase and one push; the
# payload scenarios move the payload inside a box around its nominal place. The terrain scenarios
# keep the heading within ±0.05 rad so that the robot meets the stairs square, as the paper's does.
SCENARIO_RANGES = {
    "turning": ConditionRanges(),
    "running": ConditionRanges(),
    "run_steer": ConditionRanges(),
    "payload": ConditionRanges(),
    "offset_load": ConditionRanges(),
    "stairs": ConditionRanges(base_yaw=0.05),
    "blocks": ConditionRanges(base_yaw=0.05),
    "transfer": ConditionRanges(base_yaw=0.05),
}
SCENARIO_NAMES = tuple(SCENARIO_RANGES)


def scenario_ranges(name: str) -> ConditionRanges:
    if name not in SCENARIO_RANGES:
        raise ConditionError(f"draw={name!r} unknown; allowed: none, {', '.join(SCENARIO_NAMES)}")
    return SCENARIO_RANGES[name]
