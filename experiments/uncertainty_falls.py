"""Where the baseline MPC falls in the MJX `uncertainty` task without its disturbances and payload.

    python experiments/uncertainty_falls.py [env.<field>=<value> ...] [profiles=<dir>]
        # e.g. admm_iters=60; profiles=DIR writes each fallen env's commands as DIR/env<i>.csv

Rolls 32 environments of the task (random trot commands only: env.disturbances=false,
env.payload_max_kg=0, plus the given overrides) for one 15 s episode with the zero action, and
prints the survival and, for each fall, its time and the command (vx, vy, yaw rate) then.
The profiles replay in the CPU loop: `python -m rlmpc_jax.deploy commands=DIR/env3.csv duration=15`.
Output of the committed runs: results/eval/uncertainty_falls.txt.
"""
from __future__ import annotations

import pathlib
import sys
import time

import numpy as np


def main(argv) -> int:
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import envs
    from rlmpc_jax.evaluate import parse_env_value

    overrides, profiles = {}, None
    for item in argv:
        key, _, value = item.partition("=")
        if key == "profiles":
            profiles = pathlib.Path(value)
            profiles.mkdir(parents=True, exist_ok=True)
            continue
        overrides[key.removeprefix("env.")] = parse_env_value(value)
    num_envs, chunk = 32, 25
    env = envs.make("uncertainty", **{"disturbances": False, "payload_max_kg": 0.0, **overrides})
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    zero = jnp.zeros((num_envs, env.action_size))

    @jax.jit
    def run_chunk(state):
        def body(s, _):
            s = jax.vmap(env.step)(s, zero)
            return s, (s.metrics["survival"], s.info["episode"].command)
        return jax.lax.scan(body, state, None, length=chunk)

    t0 = time.perf_counter()
    alive, commands = [], []
    for _ in range(env._episode_steps // chunk):
        state, (survival, command) = run_chunk(state)
        alive.append(np.asarray(survival) > 0.5)
        commands.append(np.asarray(command))
    alive, commands = np.concatenate(alive), np.concatenate(commands)  # (T, N), (T, N, 3)
    fell = ~alive.all(axis=0)
    dt = env.controller.mpc.dt
    print(f"overrides {overrides}: survival {1.0 - fell.mean():.3f} of {num_envs} envs, "
          f"{env.task.episode_s} s ({time.perf_counter() - t0:.0f} s)")
    for e in np.flatnonzero(fell):
        t = int(np.argmax(~alive[:, e]))
        peak = np.abs(commands[: t + 1, e]).max(axis=0)
        print(f"  env {e:2d} fell at {t * dt:5.2f} s; command then (vx, vy, yaw) "
              f"{np.round(commands[t, e], 2)}; largest |command| before: {np.round(peak, 2)}")
        if profiles is not None:  # the whole episode's commands (step k holds from k·dt)
            rows = np.column_stack([np.arange(len(commands)) * dt, commands[:, e]])
            np.savetxt(profiles / f"env{e}.csv", rows, delimiter=",", fmt="%.6g",
                       header="t,vx,vy,yaw_rate", comments="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
