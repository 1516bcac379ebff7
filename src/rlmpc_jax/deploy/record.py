"""What a run records and reports: the 50 Hz series (`Recorder`), the progress line, the
summary (`summarize`), the files (summary, log, plot, video)."""
from __future__ import annotations

import json
import math
import pathlib
import sys
import time

import numpy as np

from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import files
from rlmpc_jax.deploy.args import DeployArgs, command_at, load_command_profile
from rlmpc_jax.deploy.loop import LOG_SHAPES, StepInfo
from rlmpc_jax.deploy.sim import heading_velocity, moving_average, trunk_attitude


class Recorder:
    """The run's time series, one row a sim step (LOG_SHAPES)."""

    def __init__(self):
        self.log = {k: [] for k in LOG_SHAPES}

    def __len__(self) -> int:
        return len(self.log["time"])

    def append(self, t: float, data, command, info: StepInfo, touching, contact_forces, tau,
               action):
        """One sim step: the plant's state after it (data), the command and the controller's
        StepInfo of it, the measured foot contacts, the applied torques and the policy's
        physical action held in the step ([Δα, Δa, Δq], zeros for the baseline)."""
        log = self.log
        log["time"].append(t)
        log["base_pos"].append(data.qpos[:3].copy())
        log["base_quat"].append(data.qpos[3:7].copy())
        log["base_vel_world"].append(data.qvel[:3].copy())
        log["base_omega_body"].append(data.qvel[3:6].copy())
        log["command"].append(command.copy())
        log["planned_contacts"].append(info.plan)
        log["actual_contacts"].append(touching)
        log["mpc_forces"].append(info.forces)
        log["contact_forces"].append(contact_forces)
        log["torques"].append(tau.copy())
        log["estimated_pos"].append(info.est_pos)
        log["estimated_vel"].append(info.est_vel)
        log["foot_pos"].append(info.feet)
        log["ground_height"].append(info.ground)
        log["action"].append(action)

    def series(self) -> dict:
        """{name: (T, ...) float32 array} of every series."""
        return {k: np.asarray(v, np.float32).reshape(len(v), *LOG_SHAPES[k])
                for k, v in self.log.items()}


class Progress:
    """A progress line on stderr once a simulated second: sim time and the real-time factor."""

    def __init__(self, enabled: bool, duration: float, dt: float):
        self.enabled, self.duration, self.dt = enabled, duration, dt
        self.every = max(1, int(round(1.0 / dt)))
        self.start = time.perf_counter()

    def update(self, i: int, steps: int):
        if not self.enabled or (i + 1) % self.every:
            return
        t = (i + 1) * self.dt
        bar = "#" * int(30 * (i + 1) / steps)
        elapsed = time.perf_counter() - self.start
        sys.stderr.write(f"\r[{bar:<30s}] {t:6.1f}/{self.duration:.1f} s sim, "
                         f"{t / elapsed:5.2f}x real time")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def command_table(args: DeployArgs, times, profile=None) -> np.ndarray:
    """(n, 3) float64 (vx, vy, yaw_rate) at each of `times` (n,) (s), computed once for a run (the
    loop then reads a row a sim step): the command profile's (zero-order hold), or the constant
    command ramped in over ramp_s (the yaw rate over conditions.YAW_RAMP_S from yaw_start_s when
    that is set: steer later; `conditions.command_ramp`). profile: args.commands already loaded
    (`load_command_profile`), else it is loaded here."""
    times = np.asarray(times, np.float64)
    if args.commands:
        profile = load_command_profile(args.commands) if profile is None else profile
        return np.array([command_at(profile, t) for t in times], np.float64).reshape(-1, 3)
    ramp, yaw_ramp = cond_lib.command_ramp(times, args.ramp_s, args.yaw_start_s)
    return np.stack([args.vx * ramp, args.vy * ramp, args.yaw_rate * yaw_ramp], axis=1)


def plot_write(args: DeployArgs, summary: dict, series: dict, mpc_times: list, substeps: int):
    """plot=: the run's figure (`rlmpc_jax.plots`); without matplotlib, one line and no figure.
    mpc_times: the MPC's time per tick, one tick every `substeps` sim steps."""
    if not args.plot:
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(f"plot={args.plot}: matplotlib is not installed (pip install -e '.[dev]'); no "
              f"figure", file=sys.stderr)
        return
    from rlmpc_jax import plots

    what = (f"policy {pathlib.Path(args.policy).name}" if args.policy else "baseline MPC")
    title = (f"{args.robot}, {what}, gait {args.gait}, twin {summary['twin'].get('name', '')}, "
             f"estimator {args.estimator}, seed {args.seed}")
    attitude = trunk_attitude(series)
    plots.rollout_figure(series, summary, args.plot, attitude, heading_velocity(series, attitude),
                         mpc_times, substeps, title=title)
    summary["plot"] = args.plot


def write_outputs(args: DeployArgs, summary: dict, series: dict):
    """The summary JSON (out=) and the time series .npz (log=), where asked for."""
    if args.out:
        try:
            files.write_atomic(args.out, json.dumps(summary, indent=1))
        except files.WriteError:  # the run is not lost: its summary goes to stdout
            print(json.dumps(summary, indent=1, default=float))
            raise
    if args.log:
        files.write_npz(args.log, compressed=True, **series)


def summary_window_start(args: DeployArgs) -> float:
    """Start (s) of the one summary window of every run: the ramp's end + 1 s, or half the
    requested duration if that is earlier; the window runs to the end of the run."""
    return min(args.ramp_s + 1.0, 0.5 * args.duration)


def summarize(args, robot, s, fell, fall_time, fall_reason, start_pos, start_yaw, wall,
              mpc_times, policy_times, qp_times):
    t = s["time"]
    sim_time = float(t[-1] + (t[1] - t[0] if len(t) > 1 else 0.001)) if len(t) else 0.0
    attitude = trunk_attitude(s)
    roll, pitch, _ = attitude
    vx_body, vy_body, yaw_rate = heading_velocity(s, attitude)
    # One summary window for every run: from the ramp's end + 1 s (half the requested duration
    # if that is earlier) to the end of the run. A run that fell before the window opens has no
    # windowed metrics (None); the experiments' statistics take them over the runs that stayed up.
    window_start = summary_window_start(args)
    window = t >= window_start
    lived_window = bool(np.any(window))
    cmd = s["command"].astype(np.float64)
    n_avg = 300  # 0.3 s moving average for peaks
    vel_err = np.sqrt((vx_body - cmd[:, 0]) ** 2 + (vy_body - cmd[:, 1]) ** 2)
    heading0 = np.array([math.cos(start_yaw), math.sin(start_yaw)])
    distance = float((s["base_pos"][-1, :2] - start_pos[:2]) @ heading0) if len(t) else 0.0

    def med_ms(v):
        return 1e3 * float(np.median(v)) if len(v) else None

    def windowed(v):
        return float(np.mean(v[window])) if lived_window else None

    def windowed_rms(v):
        return float(np.sqrt(np.mean(v[window] ** 2))) if lived_window else None

    return {
        "robot": robot.name,
        "policy": args.policy,
        "gait": args.gait,
        "command": ({"profile": args.commands} if args.commands else
                    {"vx": args.vx, "vy": args.vy, "yaw_rate": args.yaw_rate,
                     "ramp_s": args.ramp_s, "yaw_start_s": args.yaw_start_s}),
        "terrain": args.terrain,
        "ground_from_stance_feet": args.ground_from_stance_feet,
        "payload_kg": args.payload_kg,
        "payload_offset": list(args.payload_offset),
        "estimator": args.estimator,
        "qp": args.qp,
        "duration_s": sim_time,
        "fell": bool(fell),
        "time_to_fall_s": fall_time,
        "fall_reason": fall_reason,
        "window_start_s": window_start,
        "mean_vx_body": windowed(vx_body),
        "mean_vy_body": windowed(vy_body),
        "mean_yaw_rate": windowed(yaw_rate),
        "peak_vx_body": float(moving_average(vx_body, n_avg).max()) if len(t) else None,
        "peak_yaw_rate": float(np.abs(moving_average(yaw_rate, n_avg)).max()) if len(t) else None,
        "distance_m": distance,
        "vel_rmse": windowed_rms(vel_err),
        "yaw_rate_rmse": windowed_rms(yaw_rate - cmd[:, 2]),
        "height_mean": windowed(s["base_pos"][:, 2].astype(np.float64)),
        "nominal_height": robot.nominal_height,
        "roll_pitch_rms": windowed_rms(np.sqrt(roll ** 2 + pitch ** 2)),
        "mpc_solve_ms_median": med_ms(qp_times) if qp_times else med_ms(mpc_times),
        "mpc_step_ms_median": med_ms(mpc_times),
        "policy_ms_median": med_ms(policy_times) if policy_times else 0.0,
        "realtime_factor": sim_time / wall if wall > 0 else None,
    }


def video_setup(model, path):
    if not path:
        return None, []
    import gc

    # A GL context that fails half-made raises from its destructor (OSMesa: no '_context'); it
    # is collected here, quietly, not printed as an "Exception ignored" traceback.
    hook, sys.unraisablehook = sys.unraisablehook, lambda *_: None
    try:
        import mujoco

        renderer = mujoco.Renderer(model, 480, 640)
    except Exception as err:  # no GL backend: say so, run without video
        print(f"video={path}: no offscreen OpenGL backend ({type(err).__name__}: {err}); set "
              f"MUJOCO_GL=egl or MUJOCO_GL=osmesa on a machine that has one. Running without "
              f"video.",
              file=sys.stderr)
        renderer = None
    finally:
        gc.collect()
        sys.unraisablehook = hook
    return renderer, []


def video_write(path, frames, summary):
    if not path or not frames:
        return
    try:
        import imageio.v2 as imageio
    except ImportError:
        fallback = str(pathlib.Path(path).with_suffix(".frames.npz"))
        files.write_npz(fallback, compressed=True, frames=np.asarray(frames))
        print(f"video={path}: imageio is not installed (pip install -e '.[video]'); wrote the "
              f"{len(frames)} frames to {fallback} instead", file=sys.stderr)
        return
    # Encoded (by ffmpeg, into a file) under a temporary name beside it, then renamed into place.
    target = pathlib.Path(path)
    partial = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        imageio.mimsave(partial, frames, fps=30)
        partial.replace(target)
    finally:
        partial.unlink(missing_ok=True)
    summary["video"] = path
