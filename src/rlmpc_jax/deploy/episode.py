"""One run of the CPU loop from its arguments to its summary (`run`; `_simulate` steps it), and
`main`, `python -m rlmpc_jax.deploy`."""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time
from typing import NamedTuple

import numpy as np

from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import controller as ctl
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import qp, robots, scene, signals
from rlmpc_jax.deploy.args import DeployArgs, load_command_profile, parse_args, run_twin
from rlmpc_jax.deploy.loop import Loop, PolicyStep, run_calls_inline, with_policy
from rlmpc_jax.deploy.record import (
    Progress,
    Recorder,
    command_table,
    plot_write,
    summarize,
    video_setup,
    video_write,
    write_outputs,
)
from rlmpc_jax.deploy.sim import (
    Sim,
    build_sim,
    fall_reason,
    foot_contacts,
    read_contact_sensors,
    read_sensors,
)


def _first_line(err: Exception) -> str:
    return next((line for line in str(err).splitlines() if line.strip()), type(err).__name__)


def _run_conditions(args: DeployArgs, conditions):
    """(draw or None, friction, terrain, payload) of a run: a scenario's randomised draw for
    this seed (or the given conditions), or the ideal ones."""
    draw = conditions
    if draw is None and args.draw != "none":
        draw = cond_lib.draw(cond_lib.scenario_ranges(args.draw), args.seed, args.duration)
    friction = draw.friction if draw is not None else args.friction
    offset = (np.asarray(args.payload_offset)
              + (np.asarray(draw.payload_shift) if draw is not None else 0.0))
    terrain = scene.scene_terrain(args.terrain, args.step_height, args.step_length,
                                  args.num_steps, friction, args.seed)
    payload = scene.Payload(args.payload_kg, tuple(float(v) for v in offset))
    return draw, friction, terrain, payload


class _Outcome(NamedTuple):
    """How a run ended: its Recorder, whether (and when, s) it fell and why (a fault counts as
    a fall, named), the fault or None, the MPC and policy step times (s), the wall-clock (s)
    of the loop, and the signal that stopped it early or None."""

    recorder: Recorder
    fell: bool
    fall_time: float | None
    reason: str
    fault: str | None
    mpc_times: list
    policy_times: list
    wall: float
    interrupted: object = None  # signals.Interrupted when SIGINT/SIGTERM cut the run short


class _Fault(Exception):
    """A fault of the robot's step (its one-line description): the run ends on it."""


_NO_ACTION = np.zeros(ctl.ACTION_SIZE, np.float32)


def _robot_step(loop: Loop, packed, readings, j: int, command, pilot: PolicyStep | None,
                touching, t: float, times: dict):
    """Sim step j of an MPC period on the robot (`rlmpc_jax.onboard` through `loop`): sensed,
    at a tick the policy's frame and action, then the control. Returns (torques (12,), packed,
    StepInfo, the action in force (18,)); appends the tick's call and the policy's time (s) to
    times["mpc"] and times["policy"]; raises _Fault on a non-finite action or a solver failure."""
    tick = j == 0
    split = loop.split or (tick and pilot is not None)
    if split and loop.senses_at(j):  # sensed (then at a tick the policy's frame), then the control
        packed = loop.sense(packed, readings, j)
    if tick and pilot is not None:
        t0 = time.perf_counter()
        frame_now = loop.observe(packed, readings, command, touching.astype(np.float32),
                                 pilot.last_normalised)
        if not pilot(frame_now):
            raise _Fault(f"non-finite action at t = {t:.3f} s (the policy's output)")
        times["policy"].append(time.perf_counter() - t0)
    action = pilot.action if pilot is not None else _NO_ACTION
    t0 = time.perf_counter()
    try:
        if split:
            tau, packed, info = loop.act(packed, readings, command, action, tick)
        else:
            tau, packed, info = loop.sense_act(packed, readings, j, command, action, tick)
    except (qp.PIQPError, RuntimeError) as err:  # PIQP raises inside a jax callback
        raise _Fault(f"solver failure at t = {t:.3f} s ({_first_line(err)[:160]})") from err
    if tick:
        times["mpc"].append(time.perf_counter() - t0)
    return tau, packed, info, action


def _simulate(args: DeployArgs, robot, sim: Sim, loop: Loop, packed, rng, draw, profile,
              pilot: PolicyStep | None, renderer, frames: list) -> _Outcome:
    """The 1 kHz loop: sensors, estimator, at each tick the policy and the MPC, leg control,
    MuJoCo's step, the log, the fall test; until the duration, a fall or a fault."""
    import mujoco

    model, data = sim.model, sim.data
    height = robot.nominal_height if args.height is None else args.height
    dt = model.opt.timestep
    steps = int(round(args.duration / dt))
    substeps = loop.config.substeps
    recorder = Recorder()
    times = {"mpc": [], "policy": []}  # the tick's control call and the policy (s)
    fell, fall_time, why = False, None, ""
    fault = None  # a non-finite value or a solver failure ends the run as a fault (exit code 4)
    wall_start = time.perf_counter()
    progress = Progress(args.progress, args.duration, dt)

    commands = command_table(args, np.arange(steps) * dt, profile)
    boxes = scene.scene_boxes(model, data, scene.terrain_geom_ids(model))  # fixed in a run
    interrupted = None  # SIGINT/SIGTERM (inside signals.interruptible): the part simulated
    try:
        for i in range(steps):
            t = i * dt
            command = np.array([*commands[i], height], np.float32)
            sensors, z = loop.sensor_inputs(read_sensors(sim), rng)
            readings = loop.readings(data.qpos, data.qvel, sensors, read_contact_sensors(sim), z)
            touching, contact_forces = foot_contacts(sim)
            try:
                tau, packed, info, action = _robot_step(loop, packed, readings, i % substeps,
                                                        command, pilot, touching, t, times)
            except _Fault as err:
                fault = str(err)
                break
            if not np.all(np.isfinite(tau)):
                fault = f"non-finite solver output (joint torques) at t = {t:.3f} s"
                break
            data.ctrl[:] = tau
            if draw is not None and draw.pushes:
                data.xfrc_applied[sim.trunk_body, :2] = draw.push_force_at(t)
            mujoco.mj_step(model, data)

            recorder.append(t, data, command, info, touching, contact_forces, tau, action)
            if renderer is not None and i % int(round(1.0 / (30 * dt))) == 0:
                renderer.update_scene(data, camera=-1)
                frames.append(renderer.render())
            reason = fall_reason(data, boxes, robot.fall_height)
            if reason is not None:
                fell, fall_time, why = True, t + dt, reason
                break
            if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
                fault = f"non-finite state at t = {t + dt:.3f} s (the simulation diverged)"
                break
            progress.update(i, steps)
    except signals.Interrupted as sig:
        interrupted = sig
    wall = time.perf_counter() - wall_start
    progress.close()
    if fault is not None:  # a fault ends the run as a failure: it counts as a fall, named
        fell, fall_time, why = True, len(recorder) * dt, fault
    return _Outcome(recorder, fell, fall_time, why, fault, times["mpc"], times["policy"], wall,
                    interrupted)


def run(args: DeployArgs, conditions: cond_lib.Conditions | None = None):
    """Run one deployment. Returns (summary dict, time series dict of numpy arrays).

    conditions: the run's conditions (rlmpc_jax.conditions); default: drawn from the scenario
    `args.draw` for `args.seed`, or none (the nominal start, the scene's friction, no push)."""
    robot = robots.get(args.robot)
    scene.log_mujoco_into(pathlib.Path(args.out).parent if args.out else None)
    twin = run_twin(args)
    profile = load_command_profile(args.commands) if args.commands else None  # fails first
    args, policy, notes = with_policy(args)
    config = ctl.ControllerConfig(gait=args.gait, swing_height=args.swing_height,
                                  ground_from_stance_feet=args.ground_from_stance_feet)
    draw, friction, terrain, payload = _run_conditions(args, conditions)
    sim = build_sim(robot, twin, terrain, payload, draw)
    data = sim.data
    height = robot.nominal_height if args.height is None else args.height
    start_phase = 0.0 if draw is None else draw.gait_phase(gait_lib.get_gait(args.gait).segments)

    loop = Loop.cached(robot, config, args.estimator, args.qp, data.qpos.astype(np.float32), twin)
    packed = loop.initial(data.qpos.astype(np.float32), start_phase,
                          read_sensors(sim).astype(np.float32))
    rng = np.random.default_rng(draw.sensor_seed if draw is not None else args.seed)
    pilot = PolicyStep(policy) if policy is not None else None
    renderer, frames = video_setup(sim.model, args.video)
    loop.warm_up(packed, data.qpos.astype(np.float32), data.qvel.astype(np.float32),
                 np.array([0, 0, 0, height], np.float32), np.zeros(ctl.ACTION_SIZE, np.float32),
                 policy is not None)
    start_pos = data.qpos[:3].copy()
    start_yaw = draw.base_yaw if draw is not None else 0.0
    end = _simulate(args, robot, sim, loop, packed, rng, draw, profile, pilot, renderer, frames)
    if end.interrupted is not None and not len(end.recorder):
        raise end.interrupted  # nothing simulated: nothing to write

    series = end.recorder.series()
    summary = summarize(args, robot, series, end.fell, end.fall_time, end.reason, start_pos,
                        start_yaw, end.wall, end.mpc_times, end.policy_times, loop.qp_times)
    summary["friction"] = friction
    summary["twin"] = dataclasses.asdict(twin)
    summary["fault"] = end.fault
    summary["notes"] = notes
    summary["conditions"] = None if draw is None else {"scenario": args.draw,
                                                       "start_phase": start_phase,
                                                       **draw.to_json()}
    if end.interrupted is not None:
        summary["interrupted"] = end.interrupted.name  # the run is the part before the signal
    if renderer is not None:  # closed here, not at interpreter exit (where its GL context is gone)
        renderer.close()
    video_write(args.video, frames, summary)
    plot_write(args, summary, series, end.mpc_times, config.substeps)
    write_outputs(args, summary, series)
    if end.interrupted is not None:  # never returned as if the run had finished
        end.interrupted.summary = summary
        raise end.interrupted
    return summary, series


EXIT_FAULT = 4  # the run ended on a fault (non-finite action, state or solver output); 2: bad
# arguments or files, 3: the QP solver failed outside a run


def main(argv=None) -> int:
    """`python -m rlmpc_jax.deploy key=value ...` (`rlmpc-deploy`): parse_args, run, the summary's
    main keys on stdout; the exit status (0, 2 bad arguments or files, 3 QP failure, 4 fault)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        with signals.interruptible():
            args = parse_args(argv)
            run_calls_inline(args.estimator)  # before the process's first computation
            if args.policy != "none":
                from rlmpc_jax import policy as policy_lib

                stale = policy_lib.controller_mismatch(policy_lib.load_npz(args.policy),
                                                       args.policy)
                if stale:
                    print(f"[deploy] {stale}", file=sys.stderr)
            summary, _ = run(args)
    except signals.Interrupted as sig:
        part = getattr(sig, "summary", None)
        kept = (f"the summary of the {part['duration_s']:.2f} s simulated (marked interrupted) "
                f"is written where out=/log= asked" if part is not None else "nothing written")
        print(f"deploy: {sig.name}: stopped; {kept}", file=sys.stderr)
        return sig.exit_code
    except ValueError as err:  # bad arguments or a bad policy file: one line, no trace
        print(f"deploy: {err}", file=sys.stderr)
        return 2
    except qp.PIQPError as err:
        print(f"deploy: the MPC's QP failed: {err}", file=sys.stderr)
        return 3
    keys = ("robot", "fell", "time_to_fall_s", "mean_vx_body", "mean_vy_body", "mean_yaw_rate",
            "height_mean", "vel_rmse", "mpc_solve_ms_median", "realtime_factor", "fault")
    print(json.dumps({k: summary[k] for k in keys}, indent=1))
    for note in summary["notes"]:
        print(f"deploy: note: {note}", file=sys.stderr)
    if summary["fault"]:
        print(f"deploy: fault: {summary['fault']}; summary and log written as asked",
              file=sys.stderr)
        return EXIT_FAULT
    return 0
