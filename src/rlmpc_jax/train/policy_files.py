"""Policy files of a training: the export of a checkpoint's parameters to a .npz with its
provenance (`export_policy`), and a fine-tuning's start from one (`load_init_policy`,
`initial_params`)."""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import pathlib
from typing import Any, NamedTuple

import numpy as np

from rlmpc_jax.train.config import ConfigError, config_hash, epoch_steps


def export_policy(path, params, env, cfg, train_steps: int = -1, init_policy: str = "") -> None:
    """Write the policy mean network and normaliser of Brax PPO params to a .npz (policy.py);
    init_policy: the provenance of the policy the run started from ("": from scratch)."""
    from rlmpc_jax import policy as policy_lib

    normalizer, policy_params = params[0], params[1]
    layers = policy_params["params"]
    action_size = env.action_size
    if "MLP_0" in layers:
        # "normal": tanh hidden layers (MLP_0, the last one activated too), then the mean layer
        # Dense_0; the deterministic action is the mean, clipped to [-1, 1] by the environment.
        hidden = layers["MLP_0"]
        names = sorted(hidden, key=lambda k: int(k.split("_")[-1]))
        dense = [hidden[n] for n in names] + [layers["Dense_0"]]
        output = "clip"
    else:
        # "tanh_normal": the last layer outputs (loc, scale); the deterministic action is tanh(loc).
        names = sorted(layers, key=lambda k: int(k.split("_")[-1]))
        dense = [layers[n] for n in names]
        output = "tanh"
    kernels = [np.asarray(d["kernel"]) for d in dense]
    biases = [np.asarray(d["bias"]) for d in dense]
    kernels[-1] = kernels[-1][:, :action_size]
    biases[-1] = biases[-1][:action_size]
    if cfg.ppo.normalize_observations:
        mean, std = np.asarray(normalizer.mean), np.asarray(normalizer.std)
    else:
        mean, std = np.zeros(env.observation_size), np.ones(env.observation_size)
    bounds = env.action_bounds
    policy_lib.save_npz(path, kernels, biases, mean, std, -bounds, bounds, cfg.task, cfg.robot,
                        env.controller.gait, config_hash(cfg), output=output,
                        train_steps=train_steps,
                        ground_from_stance_feet=env.controller.ground_from_stance_feet,
                        twin=env.env_config.twin, swing_height=env.controller.swing_height,
                        init_policy=init_policy, **_provenance(cfg, env))


@functools.lru_cache(maxsize=4)
def _provenance_of(robot: str, estimator: str, randomization: str, admm_iters: int) -> tuple:
    from rlmpc_jax import policy as policy_lib

    return tuple(policy_lib.export_provenance(robot, estimator, json.loads(randomization),
                                              admm_iters).items())


def _provenance(cfg, env) -> dict:
    """The export's provenance (`policy.export_provenance`: today's controller fingerprint, the
    estimator, the randomisation, git revision, card), computed once a run: every epoch's export
    carries the same."""
    randomize = json.dumps(dataclasses.asdict(env.env_config.randomize), sort_keys=True)
    return dict(_provenance_of(cfg.robot, env.env_config.estimator, randomize,
                               env.env_config.admm_iters))


class InitPolicy(NamedTuple):
    """The policy a fine-tuning starts from: the file's NumpyPolicy, its provenance ("<path>
    sha256=<16 hex>", policy.py's init_policy key) and the observation count given to its
    normaliser's statistics."""

    policy: Any
    provenance: str
    obs_count: int


def load_init_policy(cfg, env) -> InitPolicy:
    """cfg.init_policy loaded and checked against this run (module docstring: what is refused,
    each with one ConfigError line naming the value and what was expected); a note names a
    task, robot, gait or plant other than the file's."""
    from rlmpc_jax import policy as policy_lib

    path = str(cfg.init_policy)
    name = f"init_policy={path!r}"
    try:
        initial = policy_lib.load_npz(path)
    except policy_lib.PolicyFileError as err:  # layout, shapes, finiteness, bounds' ranges
        raise ConfigError(f"init_policy: {err}") from None
    p = cfg.ppo
    if not p.normalize_observations:
        raise ConfigError(f"{name} comes with its observation normaliser, which "
                          "ppo.normalize_observations=false would drop; leave it true")
    if initial.obs_mean.shape != (env.observation_size,):
        raise ConfigError(f"{name}: {initial.obs_mean.shape[0]} observations; the env gives "
                          f"{env.observation_size}")
    actions = int(initial.kernels[-1].shape[1])
    if actions != env.action_size:
        raise ConfigError(f"{name}: {actions} actions; the env takes {env.action_size}")
    hidden = [int(w.shape[1]) for w in initial.kernels[:-1]]
    if hidden != [int(h) for h in p.policy_hidden]:
        raise ConfigError(f"{name}: hidden layers {hidden}; ppo.policy_hidden="
                          f"{[int(h) for h in p.policy_hidden]} (pass ppo.policy_hidden={hidden})")
    output = {"normal": "clip", "tanh_normal": "tanh"}[p.distribution]
    if initial.output != output:
        other = {"clip": "normal", "tanh": "tanh_normal"}[initial.output]
        raise ConfigError(f"{name}: output {initial.output!r}; ppo.distribution="
                          f"{p.distribution!r} exports {output!r} (pass ppo.distribution={other})")
    bounds = np.asarray(env.action_bounds, np.float32)
    low = initial.action_low.astype(np.float32)
    high = initial.action_high.astype(np.float32)
    differ = np.flatnonzero((low != -bounds) | (high != bounds))
    if differ.size:
        i = int(differ[0])
        group = next(g for g, rows, _ in policy_lib.BOUND_LIMITS if rows.start <= i < rows.stop)
        raise ConfigError(f"{name}: action bound {i} ({group}) is [{low[i]:g}, {high[i]:g}]; "
                          f"task {cfg.task}'s is [{-bounds[i]:g}, {bounds[i]:g}] ({differ.size} "
                          "of the bounds differ; a normalised action would act otherwise, so "
                          "they are not reconciled: start from a policy of these bounds)")
    theirs = {"task": initial.task, "robot": initial.robot, "gait": initial.gait,
              "twin": initial.twin, "ground_from_stance_feet": initial.ground_from_stance_feet}
    ours = {"task": cfg.task, "robot": cfg.robot, "gait": env.controller.gait,
            "twin": env.env_config.twin,
            "ground_from_stance_feet": env.controller.ground_from_stance_feet}
    changed = [f"{k} {theirs[k]} -> {ours[k]}" for k in theirs if theirs[k] != ours[k]]
    if changed:
        print(f"[train] note: {name} was trained otherwise than this run ({', '.join(changed)})",
              flush=True)
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()[:16]
    count = initial.train_steps if initial.train_steps > 0 else epoch_steps(cfg)
    return InitPolicy(initial, f"{path} sha256={digest}", int(count))


def policy_params_from(fresh, kernels, biases):
    """Brax PPO policy params of the structure of `fresh` (as initialised) with the mean
    network's layers set to an exported policy's kernels (in, out) and biases (out,): the
    inverse of export_policy. The "normal" distribution's log-std and the "tanh_normal" last
    layer's scale half (the columns past the action size) stay as in `fresh`."""
    import jax.numpy as jnp

    layers = dict(fresh["params"])
    if "MLP_0" in layers:
        hidden = dict(layers["MLP_0"])
        names = sorted(hidden, key=lambda k: int(k.split("_")[-1]))
        slots = [(hidden, n) for n in names] + [(layers, "Dense_0")]
        layers["MLP_0"] = hidden
    else:
        names = sorted(layers, key=lambda k: int(k.split("_")[-1]))
        slots = [(layers, n) for n in names]
    if len(slots) != len(kernels):
        raise ConfigError(f"the policy file has {len(kernels)} layers; this run's network "
                          f"{len(slots)}")
    for (owner, key), w, b in zip(slots, kernels, biases):
        kernel, bias = np.array(owner[key]["kernel"]), np.array(owner[key]["bias"])
        if kernel.shape[0] != w.shape[0] or kernel.shape[1] < w.shape[1]:
            raise ConfigError(f"layer {key}: the file's kernel {w.shape}, the network's "
                              f"{kernel.shape}")
        kernel[:, :w.shape[1]], bias[:w.shape[1]] = w, b
        owner[key] = {**owner[key], "kernel": jnp.asarray(kernel), "bias": jnp.asarray(bias)}
    return {**fresh, "params": layers}


def initial_params(start: InitPolicy):
    """ppo_loop.train's initial_params: the fresh (policy params, normaliser) -> the file's
    mean network (`policy_params_from`) and its normaliser, mean obs_mean, std obs_std and
    summed variance count × std², at count start.obs_count (Brax's Welford state)."""
    def apply(policy_params, normalizer):
        import jax.numpy as jnp
        from brax.training import types as brax_types

        dtype = normalizer.mean.dtype
        std = np.asarray(start.policy.obs_std, dtype)
        count = int(start.obs_count)
        return (policy_params_from(policy_params, start.policy.kernels, start.policy.biases),
                normalizer.replace(
                    count=brax_types.UInt64(hi=count >> 32, lo=count & 0xFFFFFFFF),
                    mean=jnp.asarray(start.policy.obs_mean, dtype), std=jnp.asarray(std),
                    summed_variance=jnp.asarray(np.float64(count) * np.square(std.astype(
                        np.float64)), dtype)))
    return apply
