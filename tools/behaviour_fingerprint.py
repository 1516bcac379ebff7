"""Fingerprints of the controller's behaviour, to check that a refactor changes nothing.

    python tools/behaviour_fingerprint.py deploy OUT.json   # short CPU-loop runs (PIQP), ~3 min
    python tools/behaviour_fingerprint.py env OUT.json      # a few MJX env steps per task, ~6 min
    python tools/behaviour_fingerprint.py evaluate OUT.json # an MJX case and its baseline, ~2 min
    python tools/behaviour_fingerprint.py compare A.json B.json

Each entry is the SHA-256 of every logged array (deploy: the time series; env: observations,
rewards, dones, metrics and the controller state) and the summary's numbers. Timings are left out.
`compare` prints each entry that differs and exits 1 if any does. A fingerprint taken before a
change and one after must be equal for a change that claims "behaviour unchanged".
"""
from __future__ import annotations

import functools
import hashlib
import json
import pathlib
import sys

import numpy as np

DEPLOY_RUNS = {
    "baseline_trot": ["vx=0.8", "duration=1.2"],
    "baseline_kalman": ["vx=0.5", "duration=1.2", "estimator=kalman", "seed=2"],
    "policy_running": ["policy=policies/a1_running_ideal.npz", "vx=2.0", "duration=1.2"],
    "turning_draw": ["policy=policies/a1_turning_ideal.npz", "yaw_rate=5", "duration=1.2",
                     "draw=turning", "seed=3"],
    "twin_kalman": ["policy=policies/a1_turning_kalman_ideal.npz", "yaw_rate=3", "duration=1.2",
                    "estimator=kalman", "twin=realistic", "seed=1"],
    "twin_truth_admm": ["vx=1.0", "duration=1.0", "twin=realistic", "qp=admm"],
    "stairs_policy": ["policy=policies/a1_stairs_ideal.npz", "vx=0.3", "duration=1.2",
                      "terrain=stairs"],
    "payload": ["vx=0.5", "duration=1.0", "payload_kg=5", "payload_offset=0.05,0,0"],
}
TIMING_KEYS = ("mpc_solve_ms_median", "mpc_step_ms_median", "policy_ms_median",
               "realtime_factor")

ENV_CASES = {
    "running": dict(task="running"),
    "turning": dict(task="turning"),
    "uncertainty": dict(task="uncertainty"),
    "stairs": dict(task="stairs"),
    "turning_kalman": dict(task="turning", estimator="kalman"),
    "running_twin": dict(task="running", twin="realistic", randomize={"enabled": True}),
}


def _digest(value) -> str:
    a = np.ascontiguousarray(np.asarray(value))
    data = a.tobytes() + str(a.dtype).encode() + str(a.shape).encode()
    return hashlib.sha256(data).hexdigest()[:16]


def deploy_fingerprint() -> dict:
    from rlmpc_jax import deploy

    out = {}
    for name, argv in DEPLOY_RUNS.items():
        summary, series = deploy.run(deploy.parse_args([*argv, "progress=false"]))
        numbers = {k: v for k, v in summary.items() if k not in TIMING_KEYS}
        out[name] = {"series": {k: _digest(v) for k, v in sorted(series.items())},
                     "summary": json.loads(json.dumps(numbers, default=str))}
        print(f"{name}: fell={summary['fell']} vx={summary['mean_vx_body']}", file=sys.stderr)
    return out


def env_fingerprint() -> dict:
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import envs

    out = {}
    for name, case in ENV_CASES.items():
        case = dict(case)
        env = envs.make(case.pop("task"), **case)
        batch = 2
        # Episodes of 3 steps: the 4th step runs on an auto-reset episode (the wrappers' reset).
        # The randomisation (per-env terrain) gets its rng as Brax's PPO binds it; the twin's
        # randomised draws come from the reset keys.
        randomize = env.randomization()
        if randomize is not None:
            randomize = functools.partial(randomize,
                                          rng=jax.random.split(jax.random.PRNGKey(0), batch))
        wrapped = envs.wrap_for_training(env, episode_length=3, randomization_fn=randomize)
        state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(7), batch))
        run = jax.jit(wrapped.step)
        actions = jax.random.uniform(jax.random.PRNGKey(11), (4, batch, 18), jnp.float32, -0.5, 0.5)
        record = {}
        for i in range(actions.shape[0]):
            state = run(state, actions[i])
            record[f"obs{i}"] = _digest(state.obs)
            record[f"reward{i}"] = _digest(state.reward)
            record[f"done{i}"] = _digest(state.done)
            record[f"qpos{i}"] = _digest(state.pipeline_state.qpos)
        record["metrics"] = {k: _digest(v) for k, v in sorted(state.metrics.items())}
        record["reward_values"] = np.asarray(state.reward).tolist()
        out[name] = record
        print(f"{name}: reward {np.asarray(state.reward)}", file=sys.stderr)
    return out


EVALUATE_CASE = ["policy=policies/a1_turning_ideal.npz", "gait=flying_trot", "yaw_rate=5",
                 "ramp_s=0.5", "duration=1.2", "draw=turning"]


def evaluate_fingerprint() -> dict:
    from rlmpc_jax import evaluate

    out = {}
    result = evaluate.evaluate_case(EVALUATE_CASE, 2, first_seed=3, chunk=10, with_baseline=True)
    for name, part in result.items():
        out[name] = {k: _digest(v) for k, v in sorted(part.items())
                     if k in evaluate.CASE_ARRAYS}
        out[name]["series_base"] = _digest(part["series"]["base"])
        out[name]["survived"] = np.asarray(part["survived"]).tolist()
        print(f"{name}: survived {part['survived']} vx {part['mean_vx_body']}", file=sys.stderr)
    return out


def compare(a: dict, b: dict, path="") -> list[str]:
    diffs = []
    for k in sorted(set(a) | set(b)):
        where = f"{path}/{k}"
        if k not in a or k not in b:
            diffs.append(f"{where}: only in {'second' if k not in a else 'first'}")
        elif isinstance(a[k], dict) and isinstance(b[k], dict):
            diffs += compare(a[k], b[k], where)
        elif a[k] != b[k]:
            diffs.append(f"{where}: {a[k]!r} != {b[k]!r}")
    return diffs


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__)
    wanted = {"deploy": 2, "env": 2, "evaluate": 2, "compare": 3}
    if not argv or wanted.get(argv[0]) != len(argv):
        print(__doc__, file=sys.stderr)
        return 2
    if argv[0] == "compare":
        a, b = (json.loads(pathlib.Path(p).read_text()) for p in argv[1:])
        diffs = compare(a, b)
        print("\n".join(diffs) if diffs else "identical")
        return 1 if diffs else 0
    result = {"deploy": deploy_fingerprint, "env": env_fingerprint,
              "evaluate": evaluate_fingerprint}[argv[0]]()
    pathlib.Path(argv[1]).write_text(json.dumps(result, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
