"""The task reward (Sec. II-E) as named terms: `terms` measures, `weighted` scales by the task's
`RewardWeights`, `total` sums them in the fixed order of TERMS.

    R = survival·1 + velocity·(‖v_cmd − v‖ + |ω_cmd − ω|) + energy·Σ|τ q̇| dt
        + height·(0.02 − |z − z_des|) + orientation·(0.1 − |roll| − |pitch|) + termination·fell

The env (`QuadrupedEnv.step`) logs each weighted term as metrics["reward/<name>"], so that an
episode's sums of the six add up to its reward; training's progress and `rlmpc_jax.evaluate`
report them.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from rlmpc_jax.envs.tasks import RewardWeights

# The terms, in RewardWeights' field order: the order in which `total` adds them.
TERMS = tuple(f.name for f in dataclasses.fields(RewardWeights))
# The height and orientation terms' offsets: 0 at a 2 cm height error and at 0.1 rad of
# |roll| + |pitch|, positive below.
HEIGHT_TOLERANCE = 0.02
TILT_TOLERANCE = 0.1


def terms(vel_error, yaw_error, energy, height_error, tilt, fallen) -> dict[str, jax.Array]:
    """The reward's terms before weighting, float32, each of the arguments' shape.

    Args:
        vel_error: ‖v_cmd − v‖, commanded against mean horizontal trunk velocity (m/s).
        yaw_error: |ω_cmd − ω|, commanded against mean yaw rate (rad/s).
        energy: Σ|τ q̇| dt over the env step (J).
        height_error: |z − z_des|, trunk height above the ground estimate against nominal (m).
        tilt: |roll| + |pitch| (rad).
        fallen: bool, the fall test.

    Returns:
        {name: term} for every name in TERMS.
    """
    return {"survival": jnp.ones_like(vel_error),
            "velocity": vel_error + yaw_error,
            "energy": energy,
            "height": HEIGHT_TOLERANCE - height_error,
            "orientation": TILT_TOLERANCE - tilt,
            "termination": jnp.asarray(fallen).astype(jnp.float32)}


def weighted(weights: RewardWeights, values: dict) -> dict[str, jax.Array]:
    """{name: weight · term} of `terms`' dict.

    Args:
        weights: the task's RewardWeights.
        values: {name: term} for every name in TERMS.
    """
    return {name: getattr(weights, name) * values[name] for name in TERMS}


def total(parts: dict) -> jax.Array:
    """The reward: the weighted terms added one after another in TERMS order (float32 addition
    is not associative, so the order is part of the reward's definition).

    Args:
        parts: {name: weight · term} (`weighted`).
    """
    reward = parts[TERMS[0]]
    for name in TERMS[1:]:
        reward = reward + parts[name]
    return reward
