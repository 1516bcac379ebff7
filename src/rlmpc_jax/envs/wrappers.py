"""Training wrappers: Brax's episode and vmap wrappers with an auto-reset that resets everything.

Brax's `AutoResetWrapper` restores only `pipeline_state` and `obs` of a finished episode (to the
episode's first state). Our environment keeps the controller state, command, payload, disturbance
and observation history in `State.info["episode"]` (`QuadrupedEnv`'s EpisodeState); left alone
they would leak from one episode into the next. `AutoResetWrapper` here resets a finished
environment with a *fresh* `reset` (new command, payload, reset noise) and replaces the pipeline
state, the observation and info["episode"]; the env's RNG runs on, and Brax's bookkeeping keys
(steps, truncation, episode metrics) are left to Brax.

Pass `wrap_for_training` to `brax.training.agents.ppo.train(..., wrap_env_fn=...)`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Wrapper
from brax.envs.wrappers import training as brax_training


class AutoResetWrapper(Wrapper):
    """Resets done environments (batched states) with fresh randomisation."""

    def reset(self, rng: jax.Array):
        return self.env.reset(rng)

    def step(self, state, action):
        if "steps" in state.info:
            steps = jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"])
            state.info.update(steps=steps)
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = jax.vmap(lambda k: jax.random.split(k)[1])(state.info["rng"])
        fresh = self.env.reset(keys)

        def where_done(new, old):
            done = state.done.reshape(state.done.shape + (1,) * (old.ndim - state.done.ndim))
            return jnp.where(done > 0, new, old)

        info = dict(state.info)
        info["episode"] = jax.tree_util.tree_map(where_done, fresh.info["episode"],
                                                 state.info["episode"])
        pipeline_state = jax.tree_util.tree_map(where_done, fresh.pipeline_state,
                                                state.pipeline_state)
        obs = where_done(fresh.obs, state.obs)
        return state.replace(pipeline_state=pipeline_state, obs=obs, info=info)


class TerrainRandomizationVmapWrapper(Wrapper):
    """Vmaps the env over a batch of MJX models (one per env) from `randomization_fn(sys)`.

    Brax 0.14's `DomainRandomizationVmapWrapper` swaps the model and then steps the *unwrapped*
    env, skipping the EpisodeWrapper beneath it (no `steps`, `truncation` or episode metrics: the
    evaluator fails with KeyError 'steps'). This one swaps the innermost env's model, steps the
    env it wraps, and puts the original model back after tracing (no tracer left behind).
    """

    def __init__(self, env, randomization_fn):
        super().__init__(env)
        self._sys_v, self._in_axes = randomization_fn(self.env.unwrapped.sys)

    def _with_sys(self, sys, fn, *args):
        return with_sys(self.env.unwrapped, sys, fn, *args)

    def reset(self, rng: jax.Array):
        return jax.vmap(lambda sys, k: self._with_sys(sys, self.env.reset, k),
                        in_axes=(self._in_axes, 0))(self._sys_v, rng)

    def step(self, state, action):
        return jax.vmap(lambda sys, s, a: self._with_sys(sys, self.env.step, s, a),
                        in_axes=(self._in_axes, 0, 0))(self._sys_v, state, action)


def with_sys(env, sys, fn, *args):
    """fn(*args) traced with `sys` as `env`'s model (one env's slice of a batched model under
    vmap), the env's own model put back afterwards."""
    original = env.sys
    env.sys = sys
    try:
        return fn(*args)
    finally:
        env.sys = original


def wrap_for_training(env, episode_length: int = 1000, action_repeat: int = 1,
                      randomization_fn=None):
    """EpisodeWrapper -> VmapWrapper (or per-env models: TerrainRandomizationVmapWrapper) -> our
    AutoResetWrapper."""
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat)
    if randomization_fn is None:
        env = brax_training.VmapWrapper(env)
    else:
        env = TerrainRandomizationVmapWrapper(env, randomization_fn)
    return AutoResetWrapper(env)
