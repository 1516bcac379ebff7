"""Where a simulated second of the CPU loop goes: its calls timed one by one, in one run.

    python tools/realtime_budget.py [OUT_STEM] [--repeats N] [--case ideal|twin_kalman]

--case ideal (the default): the ideal robot (trot, baseline, PIQP; the loop `deploy` builds),
standing at its start pose; each piece of a sim step timed alone, median over N calls (default
2000; a tick's calls N/10):
  - the floor of a jitted call: a trivial function of the same arguments with two numpy outputs
    (JAX's dispatch and the conversions, no arithmetic);
  - the robot's step between ticks: `Loop.sense_act` (sensing, estimate, leg control);
  - `Loop.act` at a tick with PIQP, and PIQP's own time inside it (presolve, set-up, solve);
    the same tick with the ADMM instead (the tick's JAX part);
  - MuJoCo's `mj_step`, and the loop's own per-step Python (`read_sensors`, `sensor_inputs`,
    `readings`, `foot_contacts`, `fall_reason`);
--case twin_kalman: the same on the realistic twin with the Kalman filter, whose robot step is
two calls every sim step (`Loop.sense`, the sensor model and the filter's update, then
`Loop.act`), each also timed alone, and the filter's update alone (`estimator.update`, jitted);
the budget: per simulated second 1000 sim steps and 33 ticks of these costs, with the realtime
factor they bound; then a 4-s `deploy vx=1.0` run of the case with its calls timed where they
run (the robot's step between ticks and at ticks, MuJoCo, the foot contacts, the recording, the
rest). Writes OUT_STEM.json and OUT_STEM.md (default results/bench/realtime_budget_cpu, and
results/bench/realtime_budget_cpu_twin_kalman for the twin). Compilation is before every clock.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import statistics
import sys
import tempfile
import time


def _median_us(fn, n: int) -> float:
    import jax

    fn()  # warm
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples) * 1e6


def measure(repeats: int, case: str = "ideal") -> dict:
    import jax
    import mujoco
    import numpy as np

    from rlmpc_jax import controller as ctl
    from rlmpc_jax import onboard, robots, scene
    from rlmpc_jax import twin as twin_lib
    from rlmpc_jax.deploy import episode
    from rlmpc_jax.deploy import sim as sim_lib
    from rlmpc_jax.deploy.loop import Loop

    robot, config = robots.get("a1"), ctl.ControllerConfig(gait="trot")
    twin = twin_lib.get("realistic") if case == "twin_kalman" else twin_lib.TwinConfig()
    estimator = "kalman" if case == "twin_kalman" else "truth"
    sim = episode.build_sim(robot, twin, None, None, None)
    qpos, qvel = sim.data.qpos.astype(np.float32), sim.data.qvel.astype(np.float32)
    command = np.array([1.0, 0.0, 0.0, robot.nominal_height], np.float32)
    action = np.zeros(ctl.ACTION_SIZE, np.float32)
    loops, packed = {}, {}
    for backend in ("piqp", "admm"):
        loops[backend] = Loop(robot, config, estimator, backend, qpos, [], twin)
        packed[backend] = loops[backend].initial(qpos, 0.0, sim_lib.read_sensors(sim).astype(
            np.float32))
        loops[backend].warm_up(packed[backend], qpos, qvel, command, action, False)
    loop, p = loops["piqp"], packed["piqp"]
    rng = np.random.default_rng(0)
    sensors, z = loop.sensor_inputs(sim_lib.read_sensors(sim), rng)
    readings = loop.readings(sim.data.qpos, sim.data.qvel, sensors,
                             sim_lib.read_contact_sensors(sim), z)
    j = np.int32(1)
    trivial = jax.jit(lambda packed, parts, j, command, action: (packed, parts[0][:12],
                                                                 parts[0][:35]))

    def floor():
        _, tau, info = trivial(p, readings, j, command, action)
        return np.asarray(tau), np.asarray(info)

    us = {"jit_floor": _median_us(floor, repeats)}
    if case == "twin_kalman":  # the twin's step: two calls (sense, then act), as the loop makes
        us["robot_step"] = _median_us(lambda: loop.act(loop.sense(p, readings, 1), readings,
                                                       command, action, False)[0], repeats)
        us["sense"] = _median_us(lambda: loop.sense(p, readings, 1), repeats)
        us["act"] = _median_us(lambda: loop.act(p, readings, command, action, False)[0],
                               repeats)
        state = loop.packing.unpack(p)
        sensed, _ = onboard.split_readings(np.concatenate(readings))
        update = jax.jit(loop.onboard.estimator.update)
        us["filter_update"] = _median_us(lambda: update(state.estimator, sensed.sensors,
                                                        state.ctrl.phase, sensed.found), repeats)
    else:
        us["robot_step"] = _median_us(lambda: loop.sense_act(p, readings, 1, command, action,
                                                             False)[0], repeats)
    loop.qp_times.clear()
    us["tick_piqp"] = _median_us(lambda: loop.act(p, readings, command, action, True)[0],
                                 repeats // 10)
    us["piqp_inside"] = statistics.median(loop.qp_times) * 1e6
    us["tick_admm"] = _median_us(lambda: loops["admm"].act(packed["admm"], readings, command,
                                                           action, True)[0], repeats // 10)
    for _ in range(200):  # standing on its feet: contacts as in a stance
        mujoco.mj_step(sim.model, sim.data)
    state = mujoco.MjData(sim.model)
    mujoco.mj_copyData(state, sim.model, sim.data)

    def one_step():
        mujoco.mj_copyData(sim.data, sim.model, state)
        mujoco.mj_step(sim.model, sim.data)

    us["mj_step"] = _median_us(one_step, repeats) - _median_us(
        lambda: mujoco.mj_copyData(sim.data, sim.model, state), repeats)
    boxes = scene.scene_boxes(sim.model, sim.data, scene.terrain_geom_ids(sim.model))

    def python_per_step():
        s, zz = loop.sensor_inputs(sim_lib.read_sensors(sim), rng)
        loop.readings(sim.data.qpos, sim.data.qvel, s, sim_lib.read_contact_sensors(sim), zz)
        sim_lib.foot_contacts(sim)
        return sim_lib.fall_reason(sim.data, boxes, robot.fall_height)

    us["loop_python"] = _median_us(python_per_step, repeats)
    return us


def deploy_run(case: str = "ideal") -> tuple[dict, dict]:
    """A 4-s `deploy vx=1.0` run of the case with its calls timed where they run (wrapped for
    this run only):
    (its summary, {part: total s}) for the robot's step between ticks and at ticks, MuJoCo's
    step, the foot contacts and the recording, and "rest" (the loop's wall clock less those)."""
    import mujoco

    from rlmpc_jax.deploy import episode
    from rlmpc_jax.deploy.loop import Loop

    spent = {"between_ticks": 0.0, "ticks": 0.0, "mj_step": 0.0, "foot_contacts": 0.0,
             "recording": 0.0}

    def timed(fn, part_of):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[part_of(args, kwargs)] += time.perf_counter() - t0
        return wrapper

    saved = (Loop.sense_act, Loop.sense, Loop.act, mujoco.mj_step, episode.foot_contacts,
             episode.Recorder.append)
    Loop.sense_act = timed(Loop.sense_act,
                           lambda a, k: "ticks" if a[-1] else "between_ticks")
    Loop.sense = timed(Loop.sense, lambda a, k: "between_ticks" if a[-1] else "ticks")
    Loop.act = timed(Loop.act, lambda a, k: "ticks" if a[-1] else "between_ticks")
    mujoco.mj_step = timed(mujoco.mj_step, lambda a, k: "mj_step")
    episode.foot_contacts = timed(episode.foot_contacts, lambda a, k: "foot_contacts")
    episode.Recorder.append = timed(episode.Recorder.append, lambda a, k: "recording")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = pathlib.Path(tmp) / "s.json"
            extra = ["twin=realistic", "estimator=kalman"] if case == "twin_kalman" else []
            episode.main(["vx=1.0", "duration=1", "progress=false", f"out={out}", *extra])  # warm
            spent.update(dict.fromkeys(spent, 0.0))
            episode.main(["vx=1.0", "duration=4", "progress=false", f"out={out}", *extra])
            summary = json.loads(out.read_text())
    finally:
        (Loop.sense_act, Loop.sense, Loop.act, mujoco.mj_step, episode.foot_contacts,
         episode.Recorder.append) = saved
    wall = summary["duration_s"] / summary["realtime_factor"]
    per_sim_s = {part: s / summary["duration_s"] for part, s in spent.items()}
    per_sim_s["rest"] = wall / summary["duration_s"] - sum(per_sim_s.values())
    return summary, per_sim_s


RUN_EXTRA = {"ideal": "", "twin_kalman": " twin=realistic estimator=kalman"}


def budget(us: dict, substeps: int = 30) -> dict:
    """Seconds of wall clock per simulated second (1000 sim steps, 1000/substeps ticks)."""
    ticks = 1000 / substeps
    between = (1000 - ticks) * (us["robot_step"] + us["mj_step"] + us["loop_python"]) * 1e-6
    at_ticks = ticks * (us["tick_piqp"] + us["mj_step"] + us["loop_python"]) * 1e-6
    controller_only = (1000 - ticks) * (us["robot_step"] + us["mj_step"]) * 1e-6 + ticks * (
        us["tick_piqp"] + us["mj_step"]) * 1e-6
    floor_only = 1000 * (us["jit_floor"] + us["mj_step"]) * 1e-6 + ticks * us["piqp_inside"] * 1e-6
    return {"between_ticks_s": between, "ticks_s": at_ticks, "sum_s": between + at_ticks,
            "realtime_factor_bound": 1.0 / (between + at_ticks),
            "without_loop_python_bound": 1.0 / controller_only,
            "only_dispatch_floor_mj_step_and_piqp_bound": 1.0 / floor_only}


def main(argv) -> int:
    from rlmpc_jax import cli, script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    try:
        repeats, argv = script_cli.take_option(
            argv, "--repeats", cli.Number(10, 100000, whole=True), 2000)
        case, argv = script_cli.take_option(argv, "--case", cli.Choice(("ideal", "twin_kalman")),
                                            "ideal")
    except ValueError as err:
        print(f"realtime_budget: {err}", file=sys.stderr)
        return 2
    if len(argv) > 1 or any(a.startswith("-") for a in argv):
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    default = "results/bench/realtime_budget_cpu" + ("_twin_kalman" if case != "ideal" else "")
    stem = pathlib.Path(argv[0] if argv else default)
    stem.parent.mkdir(parents=True, exist_ok=True)
    print(f"realtime_budget: timing the loop's calls ({repeats} each) ...", flush=True)
    us = measure(repeats, case)
    print("realtime_budget: a 4-s deploy run ...", flush=True)
    summary, in_run = deploy_run(case)
    b = budget(us)
    result = {"cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(),
              "repeats": repeats, "case": case, "call_us": us, "budget": b,
              "deploy_realtime_factor": summary["realtime_factor"],
              "deploy_mpc_solve_ms_median": summary["mpc_solve_ms_median"],
              "deploy_mpc_step_ms_median": summary["mpc_step_ms_median"],
              "deploy_s_per_simulated_s": in_run}
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    rows = [("the floor of a jitted call (trivial function, same arguments, 2 numpy outputs)",
             "jit_floor"),
            (("`Loop.sense` then `Loop.act` between ticks (two calls: the twin's sensor model "
              "and the filter's update; estimate, leg control)") if case == "twin_kalman" else
             "`Loop.sense_act` between ticks (sense, estimate, leg control)", "robot_step"),
            *([("  `Loop.sense` alone (the sensor model, the filter's update, the hold)", "sense"),
               ("  `Loop.act` alone between ticks (estimate, leg control)", "act"),
               ("  the filter's update alone (`estimator.update`, jitted)", "filter_update")]
              if case == "twin_kalman" else []),
            ("`Loop.act` at a tick, PIQP", "tick_piqp"),
            ("  of which PIQP (presolve, set-up, solve)", "piqp_inside"),
            ("`Loop.act` at a tick, ADMM (the tick's JAX part and the solve)", "tick_admm"),
            ("MuJoCo `mj_step`", "mj_step"),
            ("the loop's Python per step (sensors, readings, foot contacts, fall test)",
             "loop_python")]
    label_of = {"ideal": "the ideal robot",
                "twin_kalman": "the realistic twin with the Kalman filter"}
    md = [f"# Where a simulated second of the CPU loop goes ({os.cpu_count()} CPUs)", "",
          f"`python tools/realtime_budget.py --case {case}`: {label_of[case]}, trot, baseline, "
          f"PIQP; each call alone, median of {repeats} (a tick's of {repeats // 10}); "
          "compilation before the clock.", "", "| call | µs |", "|---|---|"]
    md += [f"| {label} | {us[key]:.1f} |" for label, key in rows]
    md += ["", "Per simulated second (1000 sim steps, 33 of them ticks):", "",
           "| part | s of wall clock | realtime factor it bounds |", "|---|---|---|",
           f"| between ticks | {b['between_ticks_s']:.3f} | |",
           f"| at ticks | {b['ticks_s']:.3f} | |",
           f"| the sum | {b['sum_s']:.3f} | {b['realtime_factor_bound']:.2f} |",
           f"| without the loop's Python | | {b['without_loop_python_bound']:.2f} |",
           "| only the jit floor, `mj_step` and PIQP | | "
           f"{b['only_dispatch_floor_mj_step_and_piqp_bound']:.2f} |",
           "", f"A 4-s `deploy vx=1.0{RUN_EXTRA[case]}` run in the same process: realtime factor "
           f"{summary['realtime_factor']:.2f}, {1.0 / summary['realtime_factor']:.3f} s a "
           f"simulated second, {1.0 / summary['realtime_factor'] - b['sum_s']:+.3f} s against "
           "the sum above (which leaves out the recording, the finiteness checks and the "
           "progress line, and times each call alone, standing); in the run a tick's call took "
           f"{summary['mpc_step_ms_median']:.2f} ms (median; alone above "
           f"{us['tick_piqp'] / 1e3:.2f}) and PIQP {summary['mpc_solve_ms_median']:.2f} ms.",
           "", "The same run, its calls timed where they run (s of wall clock a simulated "
           "second; `rest`: the loop's wall clock less the parts, i.e. its other Python):", "",
           "| part | s |", "|---|---|"]
    md += [f"| {part.replace('_', ' ')} | {s:.3f} |" for part, s in in_run.items()]
    md += [f"| the whole loop | {sum(in_run.values()):.3f} |"]
    stem.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
