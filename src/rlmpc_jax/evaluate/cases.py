"""A CPU-loop case in MJX: deploy's key=value arguments checked and turned into the env's
conditions, one env per seed (`build_case`, `Case`)."""
from __future__ import annotations

import dataclasses

import numpy as np

from rlmpc_jax.evaluate.task_rollout import EvalError

CASE_KEYS = ("case", "envs", "seed", "out", "chunk")
# deploy arguments a case refuses: the seed is each env's own; out/log/video are the CPU loop's
# files; command CSV profiles are not mirrored (only the ramped constant command). progress= and
# qp= are accepted and have no effect (MJX solves the MPC with the env's ADMM).
CASE_REJECTED = ("seed", "out", "log", "video", "commands")


def _case_env(args, policy, scenes):
    """The QuadrupedEnv of a deploy case: the command profile, gait, swing height, controller
    ground mode, estimator and env 0's scene (terrain, payload body); the action bounds are the
    policy's (the env's own scaling, normalised · bound, is the CPU loop's to_physical for the
    symmetric bounds every export has)."""
    from rlmpc_jax.controller import ControllerConfig
    from rlmpc_jax.envs import EnvConfig, QuadrupedEnv, TaskConfig

    bounds = {}
    if policy is not None:
        low, high = np.asarray(policy.action_low), np.asarray(policy.action_high)
        if not (np.allclose(low, -high) and np.allclose(high[6:], high[6])):
            raise EvalError(f"policy={args.policy}: action bounds {low.tolist()} .. "
                            f"{high.tolist()} "
                            "are not symmetric with one Δq bound; the MJX env scales actions as "
                            "normalised · bound")
        bounds = dict(alpha_bound=tuple(float(v) for v in high[0:3]),
                      accel_bound=tuple(float(v) for v in high[3:6]), dq_bound=float(high[6]))
    task = TaskConfig(
        name="case", episode_s=args.duration, command_mode="profile",
        vx_range=(args.vx, args.vx), vy_range=(args.vy, args.vy),
        yaw_range=(args.yaw_rate, args.yaw_rate), profile_ramp_s=args.ramp_s,
        profile_yaw_start_s=args.yaw_start_s, command_height=args.height, disturbances=False,
        payload_max_kg=0.0, terrain=args.terrain,
        terrain_height_range=(args.step_height, args.step_height),
        step_length=args.step_length, num_steps=args.num_steps,
        controller=ControllerConfig(gait=args.gait, swing_height=args.swing_height,
                                    ground_from_stance_feet=args.ground_from_stance_feet),
        **bounds)
    terrain0, payload0 = scenes[0]
    return QuadrupedEnv(task, args.robot, EnvConfig(reset_noise=0.0, estimator=args.estimator,
                                                    twin=args.twin),
                        terrain=terrain0, payload=payload0)


@dataclasses.dataclass
class Case:
    """A deploy case set up in MJX (`build_case`): env i is the CPU loop's run seed = seeds[i].

    args: the parsed DeployArgs (ground mode set from the policy, as deploy.run does).
    policy: the NumpyPolicy or None.  env: the QuadrupedEnv (env 0's scene; the command profile).
    draws: each env's conditions.Conditions (None with draw=none).
    sys_v, in_axes: the MJX model batched over the envs (`QuadrupedEnv.scene_batch`).
    conditions: the batched EpisodeConditions.  keys: (B, 2) reset keys from the sensor seeds.
    policy_on: (B,) bool, env i runs the policy's action (else the zero action: the baseline);
    all True with a policy, all False with policy=none, half and half with with_baseline.
    """

    args: object
    policy: object
    env: object
    seeds: list
    draws: list
    sys_v: object
    in_axes: object
    conditions: object
    keys: object
    policy_on: np.ndarray

    @property
    def num_envs(self) -> int:
        return len(self.seeds)

    def with_sys(self, sys, fn, *a):
        """fn(*a) traced with `sys` as the env's model (one env's slice under vmap)."""
        from rlmpc_jax.envs.wrappers import with_sys

        return with_sys(self.env, sys, fn, *a)

    def reset_fn(self):
        """jit(vmap(reset_with)) over (sys_v, keys, conditions)."""
        import jax

        return jax.jit(jax.vmap(lambda sys, k, c: self.with_sys(sys, self.env.reset_with, k, c),
                                in_axes=(self.in_axes, 0, 0)))

    def reset(self):
        """The batched first state of every env."""
        return self.reset_fn()(self.sys_v, self.keys, self.conditions)


def case_argv(case) -> list[str]:
    """A case's deploy arguments as text: a `deploy.DeployArgs`'s command line, or those given."""
    from rlmpc_jax import deploy

    if isinstance(case, deploy.DeployArgs):
        return deploy.command_line(case)
    return [str(a) for a in case]


def build_case(deploy_argv, num_envs: int, first_seed: int = 0, draws=None,
               ranges=None, with_baseline: bool = False) -> Case:
    """Parse a deploy case (no seed=) and set up its num_envs MJX envs (see `evaluate_case`).

    with_baseline: a policy= case gets 2·num_envs envs, the first num_envs the baseline (zero
    action) and the last num_envs the policy, env i and num_envs + i on seed first_seed + i: the
    pair of a table row in one batch, one compilation (the zero action scaled by the policy's
    bounds is the baseline's zero action; ground mode and everything else are the policy's case,
    which the baseline's row shares).

    ranges: a `conditions.ConditionRanges` to draw the seeds' conditions from instead of the
    case's draw=<scenario> ranges (the experiments' draw.<field>= overrides; deploy.run takes
    such a draw as its `conditions` argument). draws: a list of num_envs `conditions.Conditions`
    to run as they are (e.g. a draw without its pushes). Either applies with draw=none too."""
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import deploy

    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise EvalError(f"envs={num_envs} must be a whole number >= 1")
    if (isinstance(first_seed, bool) or not isinstance(first_seed, (int, np.integer))
            or first_seed < 0 or first_seed + num_envs > 2**31):
        raise EvalError(f"seed={first_seed} must be a whole number >= 0 (and seed + envs <= 2^31)")
    argv = case_argv(deploy_argv)
    _refuse_case_items(argv)
    args = deploy.parse_args(argv)  # ValueError with deploy's one-line message
    # The policy runs with the controller it was trained with, as deploy.run runs it.
    args, policy, _ = deploy.with_policy(args)
    if policy is None and with_baseline:
        raise EvalError("with_baseline needs a policy= case (policy=none is the baseline alone)")

    # Each env's draw and scene, as deploy.run makes them for its seed.
    seeds = [int(first_seed) + i for i in range(num_envs)]
    draws = _case_draws(args, seeds, draws, ranges)
    scenes = _case_scenes(args, seeds, draws)
    policy_on = np.full(num_envs, policy is not None)
    if with_baseline:
        seeds, draws, scenes = seeds * 2, draws * 2, scenes * 2
        policy_on = np.arange(2 * num_envs) >= num_envs
    env = _case_env(args, policy, scenes)
    # Probe scenes (not run) that vary what a draw varies, so that the batched fields are the
    # case's whatever the draws: friction, the payload's place, the block layout.
    terrain0, payload0 = scenes[0]
    probes = [(dataclasses.replace(terrain0, friction=0.5 * terrain0.friction,
                                   seed=terrain0.seed + 1 if terrain0.seed < 2**31 - 1 else 0),
               None if payload0 is None else dataclasses.replace(
                   payload0, offset=tuple(v + 0.01 for v in payload0.offset)))]
    sys_v, in_axes = env.scene_batch([t for t, _ in scenes], [p for _, p in scenes], probes)
    slots = max([len(d.pushes) for d in draws if d is not None] + [0])
    conds = [env.episode_conditions(d, pushes=slots) for d in draws]
    conds = jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x)), *conds)
    sensor_seeds = [d.sensor_seed if d is not None else s for s, d in zip(seeds, draws)]
    keys = jnp.stack([jax.random.PRNGKey(k) for k in sensor_seeds])
    return Case(args, policy, env, seeds, draws, sys_v, in_axes, conds, keys, policy_on)


def _refuse_case_items(argv) -> None:
    """EvalError naming the first case argument an MJX case cannot mirror: a twin.<field>= value
    or a CASE_REJECTED key."""
    for item in argv:
        key = item.partition("=")[0]
        if key.startswith("twin."):
            raise EvalError(f"case argument {item!r}: twin.<field>= values are the CPU loop's "
                            "(one draw replayed); an MJX case runs a named twin (twin=); drop it")
        if key in CASE_REJECTED:
            raise EvalError(f"case argument {item!r}: {key}= is not allowed in a case (env i runs "
                            "seed + i; the CPU loop's output files and command CSVs are not "
                            "mirrored); drop it")


def _case_draws(args, seeds: list, draws, ranges) -> list:
    """Each seed's conditions (`build_case`'s draws / ranges, else the case's draw= scenario;
    None per env with draw=none)."""
    from rlmpc_jax import conditions as cond_lib

    if draws is not None and ranges is not None:
        raise EvalError("draws and ranges: give one of the two")
    if draws is None:
        if ranges is None and args.draw != "none":
            ranges = cond_lib.scenario_ranges(args.draw)
        return [cond_lib.draw(ranges, s, args.duration) if ranges is not None else None
                for s in seeds]
    if len(draws) != len(seeds):
        raise EvalError(f"draws: {len(draws)} given for {len(seeds)} envs")
    return list(draws)


def _case_scenes(args, seeds: list, draws: list) -> list:
    """[(scene.TerrainConfig, scene.Payload or None)] per env, as deploy.run builds its scene for
    that seed and draw (friction and payload shift from the draw, block layout from the seed;
    the terrain from `scene.scene_terrain`, deploy's)."""
    from rlmpc_jax import scene

    scenes = []
    for s, d in zip(seeds, draws):
        friction = d.friction if d is not None else args.friction
        shift = np.asarray(d.payload_shift) if d is not None else 0.0
        offset = np.asarray(args.payload_offset) + shift
        scenes.append((scene.scene_terrain(args.terrain, args.step_height, args.step_length,
                                           args.num_steps, friction, s),
                       scene.Payload(args.payload_kg, tuple(float(v) for v in offset))
                       if args.payload_kg > 0 else None))
    return scenes
