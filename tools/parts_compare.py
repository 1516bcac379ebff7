"""The CPU loop's robot step with its state and readings in parts (`deploy.loop.StatePacking`,
`Loop.readings_parts`) against the same calls taking one vector each, side by side in one process.

    python tools/parts_compare.py [OUT_STEM] [--repeats N] [--dispatch inline|async]

XLA:CPU runs a program's operations in the calling thread only when every buffer is at most 512
bytes; otherwise its executor hands them to its thread pool and the call waits for that thread
(`deploy.loop.PART_FLOATS`). For three cases, the sim step between ticks as the loop makes it:
the ideal robot with the true state (`Loop.sense_act`), the realistic twin with the true state
(`Loop.act`: its `sense` is left out away from the capture step) and the twin with the Kalman
filter (`Loop.sense` then `Loop.act`), each (a) as the loop calls it and (b) wrapped in one
jit that takes `ravel_pytree`'s vector of the state and the readings' one 143-float vector
(onboard.READINGS_LAYOUT) and gives the state's vector back, as the loop did before 335cc8a.
Rounds alternate between (a) and (b), 7 rounds of N calls each (default 1000), each call waiting
for its torques; the table gives the median µs a call, the thread context switches a call
(/proc, every thread of the process) and whether (a) and (b) give the same numbers bit for bit.
The robot stands at its start pose, trotting in place at 1 m/s command. --dispatch: the CPU
client's calls inline in the calling thread (the default, as the CPU loop runs them:
`deploy.loop.run_calls_inline`) or asynchronous (JAX's default). Writes OUT_STEM.json and
OUT_STEM.md (default results/bench/parts_compare_cpu_<dispatch>), with the machine's CPU count.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import statistics
import sys
import time

CASES = (("ideal robot, true state: sense_act", "truth", "ideal"),
         ("twin, true state: act", "truth", "realistic"),
         ("twin, Kalman filter: sense then act", "kalman", "realistic"))
ROUNDS = 7


def _switches() -> int:
    total = 0
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/status") as status:
            total += sum(int(line.split(":")[1]) for line in status if "ctxt_switches" in line)
    return total


def _variants(estimator: str, twin_name: str):
    """(parts step, one-vector step, their arguments): each step(*args) -> (state, tau, info)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from rlmpc_jax import controller as ctl
    from rlmpc_jax import robots
    from rlmpc_jax import twin as twin_lib
    from rlmpc_jax.deploy.loop import Loop

    robot = robots.get("a1")
    qpos0 = np.r_[0, 0, robot.nominal_height, 1, 0, 0, 0, robot.nominal_q].astype(np.float32)
    loop = Loop(robot, ctl.ControllerConfig(gait="trot"), estimator, "piqp", qpos0, [],
                twin_lib.get(twin_name))
    packed = loop.initial(qpos0, 0.0, np.r_[1.0, np.zeros(33)].astype(np.float32))
    flat = np.r_[qpos0, np.zeros(18), 1.0, np.zeros(33), np.zeros(4),
                 np.random.default_rng(0).normal(size=68)].astype(np.float32)
    parts = loop.readings_parts(flat)
    command = np.array([1.0, 0.0, 0.0, robot.nominal_height], np.float32)
    action = np.zeros(ctl.ACTION_SIZE, np.float32)
    j = np.int32(3)  # between ticks, not the twin's capture step
    fns, packing = loop.functions, loop.packing

    if twin_name == "ideal":
        parts_step = lambda p, r: loop._sense_act[False](p, r, j, command, action)  # noqa: E731
        raw = lambda p, r: fns["sense_act"](p, r, j, command, action, run_mpc=False)  # noqa: E731
    elif estimator == "truth":
        parts_step = lambda p, r: loop._act[False](p, r, command, action)  # noqa: E731
        raw = lambda p, r: fns["act"](p, r, command, action, run_mpc=False)  # noqa: E731
    else:
        parts_step = lambda p, r: loop._act[False](loop._sense(p, r, j), r, command,  # noqa: E731
                                                   action)
        raw = None

    def one_vector(fn):
        def wrapped(state_vector, readings_vector, *rest):
            out = fn(packing.from_flat(state_vector), Loop.readings_parts(readings_vector, jnp),
                     *rest)
            if isinstance(out, tuple) and len(out) == 3:  # act: (state, tau, info)
                return (packing.flat(out[0]),) + tuple(out[1:])
            return packing.flat(out)  # sense: the state
        return jax.jit(wrapped)

    if raw is not None:
        single = one_vector(raw)
        vector_step = lambda v, fv: single(v, fv)  # noqa: E731
    else:  # two calls, as the loop makes them on a twin
        sense_v = one_vector(lambda p, r, jj: fns["sense"](p, r, jj))
        act_v = one_vector(lambda p, r: fns["act"](p, r, command, action, run_mpc=False))
        vector_step = lambda v, fv: act_v(sense_v(v, fv, j), fv)  # noqa: E731
    state_vector = packing.flat(packed)
    return (parts_step, (packed, parts)), (vector_step, (state_vector, flat)), packing


def _time(step, args, calls: int) -> tuple[float, float]:
    import numpy as np

    s0, t0 = _switches(), time.perf_counter()
    for _ in range(calls):
        np.asarray(step(*args)[1])
    return (time.perf_counter() - t0) / calls * 1e6, (_switches() - s0) / calls


def measure(calls: int) -> list[dict]:
    import numpy as np

    rows = []
    for n, (label, estimator, twin_name) in enumerate(CASES):
        print(f"parts_compare: case {n + 1}/{len(CASES)} ({label}) ...", flush=True)
        (parts_step, parts_args), (vector_step, vector_args), packing = _variants(estimator,
                                                                                   twin_name)
        out_parts, out_vector = parts_step(*parts_args), vector_step(*vector_args)
        same = (np.array_equal(packing.flat(out_parts[0]), np.asarray(out_vector[0]))
                and all(np.array_equal(np.asarray(a), np.asarray(b))
                        for a, b in zip(out_parts[1:], out_vector[1:])))
        for _ in range(50):  # warm
            _time(parts_step, parts_args, 1), _time(vector_step, vector_args, 1)
        samples = {"parts": [], "vector": []}
        switches = {"parts": [], "vector": []}
        start = time.perf_counter()
        for r in range(ROUNDS):
            for name, step, args in (("vector", vector_step, vector_args),
                                     ("parts", parts_step, parts_args)):
                us, sw = _time(step, args, calls)
                samples[name].append(us)
                switches[name].append(sw)
            left = (time.perf_counter() - start) / (r + 1) * (ROUNDS - r - 1)
            print(f"  round {r + 1}/{ROUNDS}, about {left:.0f} s left", flush=True)
        rows.append({"case": label, "estimator": estimator, "twin": twin_name,
                     "state_parts": [len(p) for p in parts_args[0]],
                     "vector_us": statistics.median(samples["vector"]),
                     "parts_us": statistics.median(samples["parts"]),
                     "vector_switches": statistics.median(switches["vector"]),
                     "parts_switches": statistics.median(switches["parts"]),
                     "rounds_us": samples, "bit_for_bit": bool(same)})
    return rows


def main(argv) -> int:
    from rlmpc_jax import cli, script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    try:
        calls, argv = script_cli.take_option(argv, "--repeats", cli.Number(10, 100000, whole=True),
                                             1000)
        dispatch, argv = script_cli.take_option(argv, "--dispatch",
                                                cli.Choice(("inline", "async")), "inline")
    except ValueError as err:
        print(f"parts_compare: {err}", file=sys.stderr)
        return 2
    if len(argv) > 1 or any(a.startswith("-") for a in argv):
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    stem = pathlib.Path(argv[0] if argv else f"results/bench/parts_compare_cpu_{dispatch}")
    stem.parent.mkdir(parents=True, exist_ok=True)
    if dispatch == "inline":
        from rlmpc_jax.deploy.loop import run_calls_inline

        run_calls_inline("truth")  # for the whole process: the filter's row shows it inline too
    rows = measure(calls)
    result = {"cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(),
              "dispatch": dispatch, "calls_per_round": calls, "rounds": ROUNDS, "rows": rows}
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    md = [f"# The robot step's state and readings in parts against one vector each "
          f"({os.cpu_count()} CPUs, the CPU client's calls {dispatch})", "",
          f"`python tools/parts_compare.py --dispatch {dispatch}`: median of {ROUNDS} alternating "
          f"rounds of {calls} calls, each waiting for its torques; context switches of every "
          f"thread a call.", "",
          "| sim step between ticks | state parts (floats) | one vector (µs) | parts (µs) | "
          "switches, one vector | parts | same numbers |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        md.append(f"| {row['case']} | {'+'.join(map(str, row['state_parts']))} | "
                  f"{row['vector_us']:.1f} | {row['parts_us']:.1f} | "
                  f"{row['vector_switches']:.1f} | {row['parts_switches']:.1f} | "
                  f"{'bit for bit' if row['bit_for_bit'] else 'NO'} |")
    stem.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
