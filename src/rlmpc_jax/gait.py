"""Periodic gaits: gait tables (offsets, stance durations) and the phase scheduler.

A gait is the MIT-Cheetah table: the cycle is cut into `segments` equal segments of dt_mpc
(10 × 0.03 s = 0.3 s by default); leg i touches down at segment `offsets[i]` and stays in stance
for `durations[i]` segments, then swings for the rest of the cycle. Legs are ordered FR, FL, RR, RL.

Phase convention:
  * the gait phase φ ∈ [0, 1) is the fraction of the cycle elapsed (`GaitState.phase`, traced);
  * a leg's local phase is (φ − offset / segments) mod 1: 0 at its touchdown, it is in stance
    while its local phase is below duration / segments (touchdown included, lift-off excluded),
    in swing from lift-off until the next touchdown;
  * stance_progress runs 0 → 1 over the stance (0 at touchdown) and is 0 in swing; swing_progress
    runs 0 → 1 over the swing (0 at lift-off, → 1 at touchdown) and is 0 in stance.
Because stance boundaries fall on segment boundaries, everything is computed from the integer
segment index floor(φ · segments + BOUNDARY_TOL) plus the fraction inside the segment, so
`in_stance` and the rows of `contact_plan` agree exactly, and a phase a float round-off below a
boundary (1e-3 segment at most) is taken as on it.

Gaits are static Python data (hashable frozen dataclasses: close over them or pass them as static
arguments); phases are jnp arrays, any float dtype, and may carry leading batch dimensions: the
per-leg functions return (..., 4). All functions are pure, jit- and vmap-able, and never divide
by a zero stance or swing time (an always-stance gait has swing time 0 and swing progress 0).
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

NUM_LEGS = 4
DT_MPC = 0.03  # seconds per gait segment (one MPC step) by default
# Phases less than this many segments below a segment boundary count as on the boundary. A phase
# accumulated in float32 from 1 ms steps lands a few 1e-7 off the boundary where an MPC tick is
# meant to start a segment; without the snap, floor() would put that tick in the previous
# segment and shift its whole contact plan by one step. 1e-3 segment is 30 us at dt_mpc = 0.03 s,
# far below a 1 ms simulation step, so no phase that a real step visits is moved.
BOUNDARY_TOL = 1e-3


@dataclasses.dataclass(frozen=True)
class Gait:
    """A periodic gait table.

    Attributes:
      name: registry name.
      offsets: (4,) touchdown segment of each leg in the cycle, in [0, segments).
      durations: (4,) stance length of each leg, in segments, in [0, segments].
      segments: segments per cycle; the cycle lasts segments · dt_mpc seconds.
    """

    name: str
    offsets: tuple[int, int, int, int]
    durations: tuple[int, int, int, int]
    segments: int = 10

    def __post_init__(self):
        offsets = tuple(int(o) for o in self.offsets)
        durations = tuple(int(d) for d in self.durations)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "durations", durations)
        if int(self.segments) != self.segments or self.segments < 1:
            raise ValueError(f"gait {self.name!r}: segments must be a positive integer")
        if len(offsets) != NUM_LEGS or len(durations) != NUM_LEGS:
            raise ValueError(f"gait {self.name!r}: offsets and durations need one entry per leg")
        if not all(0 <= o < self.segments for o in offsets):
            raise ValueError(f"gait {self.name!r}: offsets must lie in [0, {self.segments})")
        if not all(0 <= d <= self.segments for d in durations):
            raise ValueError(f"gait {self.name!r}: durations must lie in [0, {self.segments}]")

    def cycle_time(self, dt_mpc: float = DT_MPC) -> float:
        """Cycle length (s)."""
        return self.segments * dt_mpc

    @property
    def stance_segments(self) -> np.ndarray:
        """(4,) stance length in segments."""
        return np.array(self.durations, dtype=np.float64)

    @property
    def swing_segments(self) -> np.ndarray:
        """(4,) swing length in segments (0 for a leg always in stance)."""
        return self.segments - self.stance_segments


def _table(*gaits: Gait) -> dict[str, Gait]:
    return {g.name: g for g in gaits}


GAITS: dict[str, Gait] = _table(
    # Diagonal pairs (FR+RL, FL+RR) alternate; 0.15 s stance each.
    Gait("trot", offsets=(0, 5, 5, 0), durations=(5, 5, 5, 5)),
    # Trot with a 1-segment flight phase after each diagonal pair's stance.
    Gait("flying_trot", offsets=(0, 5, 5, 0), durations=(4, 4, 4, 4)),
    # All four feet always down.
    Gait("stand", offsets=(0, 0, 0, 0), durations=(10, 10, 10, 10)),
    # Lateral pairs (FR+RR, FL+RL) alternate.
    Gait("pace", offsets=(5, 0, 5, 0), durations=(5, 5, 5, 5)),
    # Front pair and rear pair alternate.
    Gait("bound", offsets=(5, 5, 0, 0), durations=(5, 5, 5, 5)),
    # All four feet together, with a 0.18 s flight.
    Gait("pronk", offsets=(0, 0, 0, 0), durations=(4, 4, 4, 4)),
    # Lateral-sequence walk (RL, FL, RR, FR swing in turn, 2 segments each): 3 feet down while one
    # swings, all 4 down for one segment after each front foot lands.
    Gait("walk", offsets=(0, 5, 8, 3), durations=(8, 8, 8, 8)),
    # Transverse gallop: RR, RL, FR, FL touch down in turn, one flight segment (segment 6).
    Gait("gallop", offsets=(0, 2, 7, 9), durations=(4, 4, 4, 4)),
)
GAIT_NAMES = tuple(GAITS)


def get_gait(name: str) -> Gait:
    """The registered gait `name` (one of GAIT_NAMES)."""
    if name not in GAITS:
        raise ValueError(f"unknown gait {name!r}; valid gaits: {', '.join(GAIT_NAMES)}")
    return GAITS[name]


class GaitState(NamedTuple):
    """Scheduler state. phase: () (or a batch (...,)) gait phase in [0, 1)."""

    phase: jax.Array


def init_state(phase=0.0, dtype=jnp.float32) -> GaitState:
    """A scheduler state at `phase` (wrapped into [0, 1))."""
    return GaitState(phase=_wrap(jnp.asarray(phase, dtype)))


def _float(phase) -> jax.Array:
    phase = jnp.asarray(phase)
    if not jnp.issubdtype(phase.dtype, jnp.floating):
        phase = phase.astype(jnp.float32)
    return phase


def _wrap(phase: jax.Array) -> jax.Array:
    """x mod 1 into [0, 1), also when the float mod rounds up to exactly 1."""
    wrapped = phase - jnp.floor(phase)
    return jnp.where(wrapped >= 1.0, jnp.zeros_like(wrapped), wrapped)


def advance(gait: Gait, state: GaitState, dt, dt_mpc: float = DT_MPC) -> GaitState:
    """Move the phase on by dt seconds: φ ← (φ + dt / (segments · dt_mpc)) mod 1.

    Args:
      state: GaitState with phase () or (...,).  dt: () or broadcastable, seconds (>= 0).
    """
    phase = _float(state.phase)
    step = jnp.asarray(dt, phase.dtype) / jnp.asarray(gait.cycle_time(dt_mpc), phase.dtype)
    return GaitState(phase=_wrap(phase + step))


def _leg_segments(gait: Gait, phase):
    """Integer segment of each leg's local cycle and the fraction inside it.

    Args:
      phase: (...,) gait phase.
    Returns:
      seg: (..., 4) float, integer values in [0, segments): segments since the leg's touchdown.
      frac: (..., 1) in [0, 1): fraction of the current segment elapsed.
    """
    phase = _wrap(_float(phase))
    dtype = phase.dtype
    s = phase[..., None] * gait.segments
    # A phase a hair below a segment boundary counts as on it (see BOUNDARY_TOL).
    n = jnp.floor(s + BOUNDARY_TOL)  # in [0, segments]
    frac = jnp.clip(s - n, 0.0, 1.0 - jnp.finfo(dtype).eps)  # 0 where snapped up
    n = jnp.mod(n, gait.segments)
    seg = jnp.mod(n - jnp.asarray(gait.offsets, dtype), gait.segments)
    return seg, frac


def leg_phase(gait: Gait, phase) -> jax.Array:
    """(..., 4) local phase of each leg in [0, 1): 0 at its touchdown."""
    seg, frac = _leg_segments(gait, phase)
    return (seg + frac) / gait.segments


def in_stance(gait: Gait, phase) -> jax.Array:
    """(..., 4) bool: planned contact of each leg at `phase` (touchdown instant included)."""
    seg, _ = _leg_segments(gait, phase)
    return seg < jnp.asarray(gait.durations, seg.dtype)


def stance_progress(gait: Gait, phase) -> jax.Array:
    """(..., 4) in [0, 1): fraction of the stance elapsed (0 at touchdown); 0 for a swing leg."""
    seg, frac = _leg_segments(gait, phase)
    dur = jnp.asarray(gait.durations, seg.dtype)
    local = seg + frac
    stance = seg < dur
    return jnp.where(stance, local / jnp.maximum(dur, 1.0), 0.0)


def swing_progress(gait: Gait, phase) -> jax.Array:
    """(..., 4) in [0, 1): fraction of the swing elapsed (0 at lift-off, → 1 at touchdown); 0 for
    a stance leg and always 0 for a leg that never swings."""
    seg, frac = _leg_segments(gait, phase)
    dur = jnp.asarray(gait.durations, seg.dtype)
    swing_len = jnp.asarray(gait.swing_segments, seg.dtype)
    local = seg + frac
    swing = seg >= dur
    return jnp.where(swing, (local - dur) / jnp.maximum(swing_len, 1.0), 0.0)


def stance_time(gait: Gait, dt_mpc: float = DT_MPC, dtype=jnp.float32) -> jax.Array:
    """(4,) scheduled stance duration of each leg (s)."""
    return jnp.asarray(gait.stance_segments * dt_mpc, dtype)


def swing_time(gait: Gait, dt_mpc: float = DT_MPC, dtype=jnp.float32) -> jax.Array:
    """(4,) scheduled swing duration of each leg (s); 0 for a leg always in stance."""
    return jnp.asarray(gait.swing_segments * dt_mpc, dtype)


def swing_time_remaining(gait: Gait, phase, dt_mpc: float = DT_MPC) -> jax.Array:
    """(..., 4) seconds until the end of the leg's current swing; for a stance leg, the whole
    duration of its next swing (MIT convention: the time a foothold is projected over). 0 for a
    leg that never swings."""
    seg, frac = _leg_segments(gait, phase)
    dur = jnp.asarray(gait.durations, seg.dtype)
    full = jnp.asarray(gait.swing_segments, seg.dtype)
    remaining = jnp.where(seg >= dur, gait.segments - (seg + frac), full)
    return remaining * jnp.asarray(dt_mpc, seg.dtype)


def stance_time_remaining(gait: Gait, phase, dt_mpc: float = DT_MPC) -> jax.Array:
    """(..., 4) seconds until the end of the leg's current stance; for a swing leg, the whole
    duration of its next stance. A leg always in stance reports the full cycle minus the time
    since its nominal touchdown."""
    seg, frac = _leg_segments(gait, phase)
    dur = jnp.asarray(gait.durations, seg.dtype)
    remaining = jnp.where(seg < dur, dur - (seg + frac), dur)
    return remaining * jnp.asarray(dt_mpc, seg.dtype)


def contact_plan(gait: Gait, phase, horizon: int = 10, dt_mpc: float = DT_MPC) -> jax.Array:
    """Planned contacts over the MPC horizon.

    Step k of the horizon starts k · dt_mpc seconds from now, i.e. at gait phase φ + k / segments
    (the cycle is segments · dt_mpc long, so dt_mpc cancels; it is accepted so that every
    scheduling function takes the same arguments). Row k is the contact state at the *start* of
    step k, which is the state of the whole gait segment containing that instant; so row 0 is
    exactly `in_stance(gait, phase)`. When φ is not on a segment boundary, a step straddles two
    segments and takes the first one's state (MIT's table convention).

    Args:
      phase: (...,) gait phase.  horizon: number of MPC steps (static).
    Returns:
      (..., horizon, 4) float32, 1 stance, 0 swing.
    """
    del dt_mpc
    seg, _ = _leg_segments(gait, phase)  # (..., 4)
    k = jnp.arange(horizon, dtype=seg.dtype)[:, None]  # (horizon, 1)
    seg_k = jnp.mod(seg[..., None, :] + k, gait.segments)  # (..., horizon, 4)
    return (seg_k < jnp.asarray(gait.durations, seg.dtype)).astype(jnp.float32)
