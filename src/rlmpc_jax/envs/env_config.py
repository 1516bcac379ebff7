"""The MJX environment's parameters beyond the task (`EnvConfig`: env.* of a training or
evaluation config), each checked where it is set."""
from __future__ import annotations

import dataclasses

from rlmpc_jax import checks, cli, estimator
from rlmpc_jax import controller as ctl
from rlmpc_jax import twin as twin_lib

# EnvConfig.physics: MJX's implementations (mjx.put_model's impl=) the env can step.
PHYSICS = ("jax", "warp")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment parameters beyond the task: admm_iters (the MPC's ADMM iterations a step,
    from the shifted warm start; default `controller.MPC_ADMM`'s, as the CPU loop's qp=admm),
    reset_noise (joint angle noise at reset, rad), num_terrain_boxes (the block field's box
    count; terrain "blocks" is the authors' static layout, as in the CPU loop),
    estimator: what the controller and the policy see, "truth" (the simulator's state) or
    "kalman" (the CPU loop's `estimator=kalman`: IMU and encoders with
    estimator.SENSOR_NOISE_STD noise, the same Kalman filter at every sim step; flat ground only)
    or "kalman_uneven" (the filter for any terrain, on the foot contact sensors too).
    Rewards, metrics and the fall test always use the true state.
    twin: the plant, "ideal" or "realistic" (`rlmpc_jax.twin`: drives, latency, the MPC's
    nominal model, the sensor model), as the CPU loop's twin=.
    randomize: domain randomisation on the twin (`twin.RandomizeConfig`, env.randomize.* in a
    training config; a dict is accepted): per episode (at every reset) the motor strength, gain
    scales, delays and noise scale, the ground friction, trunk mass and COM
    (`QuadrupedEnv.episode_model`).
    mjx_broad_phase: MJX collides only the nearest terrain boxes (`scene.add_mjx_broad_phase`;
    exact within the measured contact counts); false: every foot and shin against every box.
    physics: MJX's implementation that steps the plant, "jax" (MJX-JAX, the default) or "warp"
    (MJX-Warp: MuJoCo Warp through JAX's FFI, on a CUDA GPU or Warp's CPU kernels; needs
    pyproject.toml's `warp` extra, `compat.warp_missing`). docs/env.md says what was verified.
    warp_batch: with physics=warp, how many envs one vmap steps together: MJX-Warp keeps the
    contacts of all of them in one pool, made for this many envs (MuJoCo Warp's default per env
    each); a larger batch overflows it (MuJoCo Warp warns, and drops contacts)."""

    admm_iters: int = cli.meaning("the MPC's ADMM iterations a step (warm started)",
                                  default=ctl.MPC_ADMM.iters)
    reset_noise: float = cli.meaning("joint angle noise at reset (rad)", default=0.05)
    num_terrain_boxes: int = cli.meaning("the block field's box count", default=24)
    estimator: str = cli.meaning(
        "the state the controller and policy see: truth, kalman or kalman_uneven", default="truth")
    twin: str = cli.meaning("the plant: ideal or realistic", default="ideal")
    randomize: twin_lib.RandomizeConfig = cli.meaning(
        "domain randomisation of the twin per episode", default=twin_lib.RandomizeConfig())
    mjx_broad_phase: bool = cli.meaning("collide only the nearest terrain boxes (false: every box)",
                                        default=True)
    physics: str = cli.meaning(
        "MJX's physics implementation: jax, or warp (MuJoCo Warp, pip install -e \".[warp]\"; "
        "not for training)",
        default="jax")
    warp_batch: int = cli.meaning(
        "physics=warp: the envs one vmap steps together (sizes their shared contact pool; "
        "evaluate sets its envs)",
        default=1)

    def __post_init__(self):
        object.__setattr__(self, "randomize", twin_lib.RandomizeConfig.from_value(self.randomize))
        checks.whole("admm_iters", self.admm_iters, 1, 1000)
        checks.number("reset_noise", self.reset_noise, 0.0, 0.5)
        checks.whole("num_terrain_boxes", self.num_terrain_boxes, 1, 256)
        checks.choice("estimator", self.estimator, estimator.ESTIMATORS)
        checks.choice("twin", self.twin, twin_lib.TWINS)
        checks.flag("mjx_broad_phase", self.mjx_broad_phase)
        checks.choice("physics", self.physics, PHYSICS)
        checks.whole("warp_batch", self.warp_batch, 1, 1 << 20)
        if self.randomize.enabled and self.twin == "ideal":
            raise ValueError("randomize.enabled=true with twin=ideal: randomisation varies the "
                             "twin's parameters; allowed: twin=realistic")
