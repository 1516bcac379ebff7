"""The paper's experiments (SPEC §6) as scripted scenarios in the CPU deployment loop (PIQP).

Each scenario runs the baseline MPC (policy=none) and the RL-augmented MPC (the A1 policy of the
task that trained for it, from `policies/`) on the same commands, terrain and seeds, and returns
rows of metrics plus the time series of every run. A controller whose policy file is missing is
reported as such, never silently replaced.

Metric definitions (all from the deployment loop's own log, SI units):
  survived / time_to_fall_s   no fall (trunk below the robot's fall height or |roll|,|pitch| > 1 rad)
  peak_* / mean_*             0.3 s moving-average peak; mean over [ramp end + 1 s, end] (deploy)
  steer_vx_mean / steer_vx_min  forward speed while steering (run_steer), mean and 0.3 s-average min
  pitch_mean_deg / roll_mean_deg  trunk attitude averaged over the run after the first second
  distance_m                  forward distance made; reached_top: the base passed the stairs' top step
  trap_events                 planned swings during which the foot stayed on the ground > 50 % of
                              the swing (a foot caught on a riser)
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable

import numpy as np

from rlmpc_jax import deploy
from rlmpc_jax.deploy import heading_velocity, moving_average, trunk_attitude

# Which A1 policy each scenario's RL-augmented controller uses (policies/a1_<task>.npz).
# run_steer takes the running policy: the scenario runs at 2.5 m/s and steers mildly (0.5 rad/s);
# the running task trains at such speeds, the turning task in place (the paper has one policy for
# both). The running task therefore draws a per-episode yaw-rate target in [-1, 1] rad/s: a policy
# trained without yaw commands (12.45 M steps) turned the wrong way at 2.5 m/s and fell (README).
POLICY_TASK = {"turning": "turning", "running": "running", "run_steer": "running",
               "payload": "uncertainty", "offset_load": "uncertainty", "stairs": "stairs",
               "transfer": None, "compute": None}


@dataclasses.dataclass(frozen=True)
class Context:
    """What every scenario gets: where policies are, how long and how many seeds to run."""

    policies_dir: pathlib.Path
    quick: bool = False
    seeds: int = 1
    estimator: str = "truth"
    bars: bool = False  # the deployment loop's own progress bar (stderr) for every run
    progress: Callable[[str], None] = lambda message: None

    def policy_path(self, task: str | None, robot_trained: str = "a1") -> pathlib.Path | None:
        """<policies>/<robot>_<task>.npz; with an estimator other than the true state, a policy
        trained on that estimate (<robot>_<task>_<estimator>.npz, `env.estimator=...` in training)
        takes its place where one exists, as a robot would deploy it."""
        if task is None:
            return None
        name = f"{robot_trained}_{task}"
        if self.estimator != "truth":
            on_estimate = self.policies_dir / f"{name}_{self.estimator}.npz"
            if on_estimate.is_file():
                return on_estimate
        return self.policies_dir / f"{name}.npz"

    def duration(self, full: float, quick: float) -> float:
        return quick if self.quick else full


def controllers(ctx: Context, task: str | None):
    """[(label, policy argument or None when missing, note)] for baseline and RL-augmented."""
    out = [("baseline", "none", "")]
    path = ctx.policy_path(task)
    if path is not None and path.is_file():
        out.append(("rl", str(path), ""))
    else:
        out.append(("rl", None, f"no policy file {path}" if path else "no policy for this scenario"))
    return out


def shared_controller_args(ctx: Context, task: str | None) -> list[str]:
    """Deploy arguments for both controllers of a scenario: the baseline runs the controller the
    RL policy was trained with (its ground mode), so that the two differ by the policy alone;
    without a policy file, the controller of the policy's task."""
    if task is None:
        return []
    path = ctx.policy_path(task)
    if path is not None and path.is_file():
        from rlmpc_jax import policy as policy_lib

        follow = policy_lib.load_npz(path).ground_from_stance_feet
    else:
        from rlmpc_jax import envs

        follow = envs.get_task(task).ground_from_stance_feet
    return ["ground_from_stance_feet=true"] if follow else []


def run_deploy(ctx: Context, argv: list[str]):
    """One deployment (rlmpc_jax.deploy): (summary, series)."""
    return deploy.run(deploy.parse_args(argv + [f"progress={'true' if ctx.bars else 'false'}"]))


# --- time-series helpers (attitude, heading velocity and moving average come from deploy) ---
def trap_events(series) -> int:
    """Planned swings during which the foot stayed in contact for more than half the swing."""
    planned = series["planned_contacts"] > 0.5
    actual = series["actual_contacts"] > 0.5
    events = 0
    for leg in range(planned.shape[1]):
        swing = ~planned[:, leg]
        edges = np.flatnonzero(np.diff(np.r_[0, swing.astype(int), 0]))
        for start, stop in zip(edges[::2], edges[1::2]):
            if stop - start >= 20 and actual[start:stop, leg].mean() > 0.5:
                events += 1
    return events


def timeseries_table(series, every: int = 20) -> dict:
    """Down-sampled (1 kHz -> 50 Hz) columns for the CSV files the notebooks plot."""
    attitude = trunk_attitude(series)
    roll, pitch, yaw = attitude
    vx, vy, yaw_rate = heading_velocity(series, attitude)
    cols = {"t": series["time"], "x": series["base_pos"][:, 0], "y": series["base_pos"][:, 1],
            "z": series["base_pos"][:, 2], "roll": roll, "pitch": pitch, "yaw": yaw,
            "vx_body": vx, "vy_body": vy, "yaw_rate": yaw_rate,
            "cmd_vx": series["command"][:, 0], "cmd_vy": series["command"][:, 1],
            "cmd_yaw_rate": series["command"][:, 2]}
    for leg in range(4):
        cols[f"foot_z_{leg}"] = series["foot_pos"][:, leg, 2]
        cols[f"foot_x_{leg}"] = series["foot_pos"][:, leg, 0]
        cols[f"contact_{leg}"] = series["actual_contacts"][:, leg]
        cols[f"planned_{leg}"] = series["planned_contacts"][:, leg]
    return {k: np.asarray(v, np.float64)[::every] for k, v in cols.items()}


def base_metrics(summary, series) -> dict:
    keys = ("fell", "time_to_fall_s", "fall_reason", "duration_s", "mean_vx_body", "mean_yaw_rate",
            "peak_vx_body", "peak_yaw_rate", "distance_m", "vel_rmse", "height_mean",
            "roll_pitch_rms", "mpc_solve_ms_median", "policy_ms_median", "realtime_factor")
    m = {k: summary[k] for k in keys}
    m["survived"] = not summary["fell"]
    return m


# --- scenarios ----------------------------------------------------------------------------------
def _policy_file(pol) -> dict:
    """{"policy_file": name} for a row of an RL-augmented run (the file it ran), else {}."""
    return {"policy_file": pathlib.Path(pol).name} if pol not in (None, "none") else {}


def _runs(ctx, task, robot, common, tag, extra_metrics=None, seeds=None):
    """Run baseline and RL-augmented controllers on `common` deploy args, for `seeds` seeds
    (default: the command's `seeds=`); rows + series."""
    rows, series_out = [], {}
    common = common + shared_controller_args(ctx, task)
    for label, pol, note in controllers(ctx, task):
        for seed in range(seeds if seeds is not None else ctx.seeds):
            row = {"robot": robot, "controller": label, "seed": seed, "case": tag, **_policy_file(pol)}
            if pol is None:
                row["status"] = note
                rows.append(row)
                continue
            ctx.progress(f"{tag} {robot} {label} seed {seed}")
            summary, series = run_deploy(ctx, common + [f"robot={robot}", f"policy={pol}", f"seed={seed}",
                                                   f"estimator={ctx.estimator}"])
            row.update(base_metrics(summary, series))
            if extra_metrics is not None:
                row.update(extra_metrics(summary, series))
            row["status"] = "ok"
            rows.append(row)
            series_out[f"{tag}_{robot}_{label}_seed{seed}"] = timeseries_table(series)
    return rows, series_out


# Deploy arguments of the scenarios that the capability reader (experiments.capability) runs too.
def turning_args(ctx: Context, sign: int) -> list[str]:
    return ["gait=flying_trot", f"yaw_rate={7.0 * sign}", "ramp_s=3.5",
            f"duration={ctx.duration(10.0, 5.0)}"]


def running_args(ctx: Context) -> list[str]:
    return ["gait=flying_trot", "vx=3.5", "ramp_s=5.2", f"duration={ctx.duration(10.0, 4.0)}"]


def stairs_args(ctx: Context) -> list[str]:
    """Trot at 0.3 m/s, 8 cm swing height, for 20 s; the terrain argument is added by the caller."""
    return ["gait=trot", "vx=0.3", "swing_height=0.08", f"duration={ctx.duration(20.0, 6.0)}"]


def turning(ctx: Context):
    """Turn in place, yaw-rate command ramped to ±7 rad/s (Fig. 3), flying trot."""
    rows, series = [], {}
    for sign in (+1, -1):
        r, s = _runs(ctx, POLICY_TASK["turning"], "a1", turning_args(ctx, sign),
                     f"yaw{'+' if sign > 0 else '-'}7")
        rows += r
        series.update(s)
    return rows, series


def running(ctx: Context):
    """Forward command ramped to 3.5 m/s at 0.67 m/s² (Fig. 4), flying trot."""
    return _runs(ctx, POLICY_TASK["running"], "a1", running_args(ctx), "vx3.5")


def run_steer(ctx: Context):
    """Accelerate to 2.5 m/s, then steer at 0.5 rad/s (Fig. 5)."""
    steer_at = ctx.duration(5.0, 2.5)

    def steer_metrics(summary, series):
        vx, _, yaw_rate = heading_velocity(series)
        t = series["time"]
        window = t >= steer_at + 1.0
        if not window.any():
            return {"steer_vx_mean": float("nan"), "steer_vx_min": float("nan"),
                    "steer_yaw_rate_mean": float("nan")}
        return {"steer_vx_mean": float(vx[window].mean()),
                "steer_vx_min": float(moving_average(vx[window]).min()),
                "steer_yaw_rate_mean": float(yaw_rate[window].mean())}

    args = ["gait=flying_trot", "vx=2.5", f"ramp_s={ctx.duration(3.7, 2.0)}", "yaw_rate=0.5",
            f"yaw_start_s={steer_at}", f"duration={ctx.duration(12.0, 4.5)}"]
    return _runs(ctx, POLICY_TASK["run_steer"], "a1", args, "run2.5_steer0.5", steer_metrics)


def _survives(ctx, robot, policy, mass, duration, offset=(0.0, 0.0, 0.0), extra=()):
    summary, _ = run_deploy(ctx, [f"robot={robot}", f"policy={policy}", "gait=trot", "vx=0.3",
                             f"duration={duration}", f"payload_kg={mass:.3f}",
                             "payload_offset=" + ",".join(f"{v}" for v in offset),
                             f"estimator={ctx.estimator}", *extra])
    return not summary["fell"], summary


def payload(ctx: Context):
    """Largest payload (at the trunk COM) that survives trotting at 0.3 m/s, by bisection (Table I);
    the same A1-trained policy on A1, Go1 and AlienGo."""
    duration = ctx.duration(20.0, 3.0)
    iterations = 3 if ctx.quick else 6
    rows = []
    shared = shared_controller_args(ctx, POLICY_TASK["payload"])
    for robot in ("a1", "go1", "aliengo"):
        for label, pol, note in controllers(ctx, POLICY_TASK["payload"]):
            row = {"robot": robot, "controller": label, "seed": 0, "case": "max_payload",
                   **_policy_file(pol)}
            if pol is None:
                row["status"] = note
                rows.append(row)
                continue
            lo, hi = 0.0, 30.0
            ok, _ = _survives(ctx, robot, pol, hi, duration, extra=shared)
            if ok:
                lo = hi
            else:
                for it in range(iterations):
                    mid = 0.5 * (lo + hi)
                    ctx.progress(f"payload {robot} {label} {mid:.1f} kg ({it + 1}/{iterations})")
                    ok, _ = _survives(ctx, robot, pol, mid, duration, extra=shared)
                    lo, hi = (mid, hi) if ok else (lo, mid)
            row.update({"max_payload_kg": lo, "first_failing_kg": hi if lo < 30.0 else None,
                        "bisection_steps": iterations, "duration_s": duration, "status": "ok"})
            rows.append(row)
    return rows, {}


def offset_load(ctx: Context):
    """A payload ahead of the COM (a pitch moment): Go1 5 kg, A1 10 kg, 10 cm forward (Fig. 6)."""
    rows, series = [], {}

    def attitude_metrics(summary, s):
        roll, pitch, _ = trunk_attitude(s)
        after = s["time"] >= 1.0
        after = after if after.any() else np.ones_like(after)
        return {"pitch_mean_deg": float(np.degrees(pitch[after].mean())),
                "roll_mean_deg": float(np.degrees(roll[after].mean()))}

    for robot, mass in (("go1", 5.0), ("a1", 10.0)):
        args = ["gait=trot", "vx=0.3", f"duration={ctx.duration(10.0, 3.0)}",
                f"payload_kg={mass}", "payload_offset=0.1,0,0.05"]
        r, s = _runs(ctx, POLICY_TASK["offset_load"], robot, args, f"{mass:g}kg_front",
                     attitude_metrics)
        rows += r
        series.update(s)
    return rows, series


def _stairs_metrics(top_x):
    def metrics(summary, series):
        x = series["base_pos"][:, 0]
        return {"trap_events": trap_events(series), "max_x": float(x.max()),
                "reached_top": bool(x.max() >= top_x)}
    return metrics


def _stairs_13cm():
    """The deploy loop's 13 cm stairs scene and the x its top step begins at (m)."""
    from rlmpc_jax import scene

    terrain = scene.TerrainConfig(kind="stairs", step_height=0.13)
    return terrain, terrain.start_x + terrain.num_steps * terrain.step_length


def stairs(ctx: Context):
    """Blind stairs 13 cm with 8 cm swing height, and random blocks (Fig. 7), trot at 0.3 m/s."""
    terrain, top_x = _stairs_13cm()
    common = stairs_args(ctx)
    rows, series = _runs(ctx, POLICY_TASK["stairs"], "a1", common + ["terrain=stairs", "step_height=0.13"],
                         "stairs13cm", _stairs_metrics(top_x))
    r, s = _runs(ctx, POLICY_TASK["stairs"], "a1", common + ["terrain=blocks"], "blocks",
                 _stairs_metrics(terrain.start_x + 3.0), seeds=max(ctx.seeds, 1 if ctx.quick else 3))
    return rows + r, {**series, **s}


def transfer(ctx: Context):
    """The A1 policies zero-shot on Go1 and AlienGo: running, turning and stairs."""
    rows, series = [], {}
    cases = (("running", "vx3.5", ["gait=flying_trot", "vx=3.5", "ramp_s=5.2",
                                   f"duration={ctx.duration(8.0, 3.0)}"]),
             ("turning", "yaw+7", ["gait=flying_trot", "yaw_rate=7", "ramp_s=3.5",
                                   f"duration={ctx.duration(8.0, 3.0)}"]),
             ("stairs", "stairs13cm", ["gait=trot", "vx=0.3", "swing_height=0.08", "terrain=stairs",
                                       "step_height=0.13", f"duration={ctx.duration(20.0, 4.0)}"]))
    stairs_metrics = _stairs_metrics(_stairs_13cm()[1])
    for robot in ("go1", "aliengo"):
        for task, tag, args in cases:
            r, s = _runs(ctx, task, robot, args, f"{task}_{tag}",
                         stairs_metrics if task == "stairs" else None)
            rows += r
            series.update(s)
    return rows, series


def compute(ctx: Context):
    """Per-call time of the MPC (PIQP and ADMM, both jitted with the leg control) and of the
    policy (numpy MLP [256, 32, 256]) on one CPU core."""
    import time

    from rlmpc_jax import observation

    rows = []
    for qp_name in ("piqp", "admm"):
        ctx.progress(f"compute mpc {qp_name}")
        summary, _ = run_deploy(ctx, ["robot=a1", "gait=trot", "vx=1.0", f"qp={qp_name}",
                                 f"duration={ctx.duration(5.0, 2.0)}"])
        rows.append({"robot": "a1", "controller": "baseline", "seed": 0, "case": f"mpc_{qp_name}",
                     "mpc_solve_ms_median": summary["mpc_solve_ms_median"],
                     "mpc_step_ms_median": summary["mpc_step_ms_median"],
                     "realtime_factor": summary["realtime_factor"], "status": "ok"})
    path = ctx.policy_path("turning")
    if path is not None and path.is_file():
        from rlmpc_jax import policy as policy_lib

        pol, source = policy_lib.load_npz(path), str(path)
    else:  # timing depends on the shapes only: the paper's MLP with random weights
        from rlmpc_jax.policy import NumpyPolicy

        rng = np.random.default_rng(0)
        sizes = (observation.OBSERVATION_SIZE, 256, 32, 256, 18)
        pol = NumpyPolicy(tuple(rng.normal(0, 0.05, (a, b)) for a, b in zip(sizes[:-1], sizes[1:])),
                          tuple(np.zeros(b) for b in sizes[1:]), np.zeros(sizes[0]),
                          np.ones(sizes[0]), -np.ones(18), np.ones(18), "timing", "a1", "trot",
                          "clip")
        source = "random weights, paper MLP shape"
    obs = np.random.default_rng(1).normal(size=observation.OBSERVATION_SIZE)
    times = []
    for _ in range(2000):
        t = time.perf_counter()
        pol(obs)
        times.append(time.perf_counter() - t)
    rows.append({"robot": "a1", "controller": "rl", "seed": 0, "case": "policy_inference",
                 "policy_ms_median": 1e3 * float(np.median(times)), "policy_source": source,
                 "status": "ok"})
    return rows, {}


SCENARIOS = {"turning": turning, "running": running, "run_steer": run_steer, "payload": payload,
             "offset_load": offset_load, "stairs": stairs, "transfer": transfer, "compute": compute}
SCENARIO_NAMES = tuple(SCENARIOS)
