"""The paper's experiments (Sec. III of the paper) as scripted scenarios in the CPU deployment
loop (PIQP).

Each scenario plans its runs (`RunSpec`s): the baseline MPC (policy=none) and the RL-augmented
MPC (the A1 policy of the task that trained for it, from `policies/`) on the same commands and
terrain, one run per seed, each seed drawing the conditions it meets (`rlmpc_jax.conditions`:
friction, start pose, joint noise, gait start phase, a push, payload position). `runner` executes
the specs (in parallel with `jobs=N`), `stats` summarises each cell. A controller whose policy
file is missing is reported as such, never silently replaced.

Metric definitions (all from the deployment loop's own log, SI units):
  survived / time_to_fall_s   no fall (trunk below the robot's fall height or |roll|,|pitch|
                              > 1 rad)
  success                     survived, and on terrain the top step reached (`success`)
  peak_* / mean_*             0.3 s moving-average peak over the run; mean over deploy's one window,
                              [min(ramp end + 1 s, half the duration), end of the run]
  steer_vx_mean / steer_vx_min  forward speed while steering (run_steer), mean and 0.3 s-average min
  pitch_mean_deg / roll_mean_deg  trunk attitude averaged over the run after the first second
  distance_m                  forward distance made; reached_top: the base passed the stairs'
                              top step
  trap_events                 planned swings during which the foot stayed on the ground > 50 % of
                              the swing (a foot caught on a riser)
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable

import numpy as np

from rlmpc_jax import cli, conditions, deploy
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
    twin: str = "ideal"  # the plant (rlmpc_jax.twin), deploy's twin=
    bars: bool = False  # the deployment loop's own progress bar (stderr) for every run
    # ConditionRanges fields to change in every scenario's ranges (`draw.<field>=` on the CLI).
    ranges_override: tuple = ()
    only_seed: int | None = None  # run this seed alone (a replay of its draw), not 0 .. seeds-1
    controllers: tuple = ("baseline", "rl")  # the controllers to run (a table split over machines)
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

    def ranges(self, scenario: str) -> conditions.ConditionRanges:
        """The scenario's condition ranges with this context's overrides (ConditionError if bad)."""
        return dataclasses.replace(conditions.scenario_ranges(scenario),
                                   **dict(self.ranges_override))


def _load_policy(path):
    """(NumpyPolicy, "") or (None, why not): a missing or unreadable file is a missing controller
    (the table says why), not the end of the experiments."""
    from rlmpc_jax import policy as policy_lib

    if path is None:
        return None, "no policy for this scenario"
    if not path.is_file():
        return None, f"no policy file {path}"
    try:
        return policy_lib.load_npz(path), ""
    except policy_lib.PolicyFileError as err:
        return None, f"policy file unusable: {err}"


def controllers(ctx: Context, task: str | None):
    """[(label, policy argument or None when missing, note)] for baseline and RL-augmented."""
    out = [("baseline", "none", "")]
    if "rl" in ctx.controllers:
        path = ctx.policy_path(task)
        loaded, why = _load_policy(path)
        out.append(("rl", str(path), "") if loaded is not None else ("rl", None, why))
    return [c for c in out if c[0] in ctx.controllers]


def shared_controller_args(ctx: Context, task: str | None) -> list[tuple]:
    """Deploy settings for both controllers of a scenario: the baseline runs the controller the
    RL policy was trained with (its ground mode), so that the two differ by the policy alone;
    without a policy file, the controller of the policy's task."""
    if task is None:
        return []
    loaded, _ = _load_policy(ctx.policy_path(task))
    if loaded is not None:
        follow = loaded.ground_from_stance_feet
    else:
        from rlmpc_jax import envs

        follow = envs.get_task(task).controller.ground_from_stance_feet
    return [("ground_from_stance_feet", True)] if follow else []


# A scenario's deploy settings: (key, value) pairs of DeployArgs fields, in command-line order
# (a later key wins), or (key, value, text) where the command line writes the value otherwise
# than `cli.format_value` (e.g. a mass to the gram, "10.000").
def deploy_args(settings, **more) -> deploy.DeployArgs:
    """The DeployArgs of deploy settings (and the fields `more`); ValueError with deploy's
    one-line message for a bad value."""
    return deploy.DeployArgs(**{**{item[0]: item[1] for item in settings}, **more})


def command_line(settings) -> tuple[str, ...]:
    """Deploy settings as deploy's key=value command line (a row's record, which replays it)."""
    return tuple(f"{item[0]}={item[2] if len(item) > 2 else cli.format_value(item[1])}"
                 for item in settings)


def run_deploy(ctx: Context, settings):
    """One deployment (rlmpc_jax.deploy) of deploy settings: (summary, series)."""
    return deploy.run(deploy_args(settings, progress=ctx.bars))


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
    m["abs_mean_yaw_rate"] = None if m["mean_yaw_rate"] is None else abs(m["mean_yaw_rate"])
    return m


# --- runs as picklable specs (executed serially or by a process pool, `experiments.runner`) ---
@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One CPU-loop deployment of a scenario: its deploy settings and how to score it.

    settings: the run's deploy settings (seed and draw included; `deploy_args`); `argv` is their
    command line (`seed=` replays this run exactly), `args` their DeployArgs.
    extras: names of EXTRA_METRICS to add to the row; params: their parameters (name, value).
    keep_series: write the run's 50 Hz time series (seed 0 of each cell: what the notebooks plot).
    """

    scenario: str
    case: str
    robot: str
    controller: str
    seed: int
    settings: tuple[tuple, ...]
    extras: tuple[str, ...] = ()
    params: tuple[tuple[str, float], ...] = ()
    keep_series: bool = False
    policy_file: str | None = None
    conditions: dict | None = None  # the run's draw (Conditions.to_json()), applied by `execute`

    @property
    def argv(self) -> tuple[str, ...]:
        """The run's deploy command line."""
        return command_line(self.settings)

    @property
    def args(self) -> deploy.DeployArgs:
        """The run's deploy arguments."""
        return deploy_args(self.settings)

    @property
    def sim_s(self) -> float:
        """The run's requested duration (s): the ETA's unit of work (read, not checked: a bad
        spec fails in its run, as an error row)."""
        durations = [float(item[1]) for item in self.settings if item[0] == "duration"]
        return durations[0] if durations else deploy.DeployArgs.duration

    @property
    def series_name(self) -> str:
        return f"{self.case}_{self.robot}_{self.controller}_seed{self.seed}"


def _steer_metrics(summary, series, params):
    steer_at = params["steer_at"]
    vx, _, yaw_rate = heading_velocity(series)
    window = series["time"] >= steer_at + 1.0
    if not window.any():
        return {"steer_vx_mean": None, "steer_vx_min": None, "steer_yaw_rate_mean": None}
    return {"steer_vx_mean": float(vx[window].mean()),
            "steer_vx_min": float(moving_average(vx[window]).min()),
            "steer_yaw_rate_mean": float(yaw_rate[window].mean())}


def _attitude_metrics(summary, series, params):
    roll, pitch, _ = trunk_attitude(series)
    after = series["time"] >= 1.0
    if not after.any():
        return {"pitch_mean_deg": None, "roll_mean_deg": None}
    pitch_deg = float(np.degrees(pitch[after].mean()))
    return {"pitch_mean_deg": pitch_deg, "abs_pitch_deg": abs(pitch_deg),
            "roll_mean_deg": float(np.degrees(roll[after].mean()))}


def _terrain_metrics(summary, series, params):
    top_x = params["top_x"]
    x = series["base_pos"][:, 0]
    return {"trap_events": trap_events(series), "max_x": float(x.max()),
            "reached_top": bool(x.max() >= top_x)}


EXTRA_METRICS = {"steer": _steer_metrics, "attitude": _attitude_metrics,
                 "terrain": _terrain_metrics}


def success(spec: RunSpec, survived, max_x):
    """The scenario's success, for one run or an array of runs (MJX): it stayed up, and on
    terrain its trunk also reached the top of the stairs (the 3 m mark on the blocks)."""
    survived = np.asarray(survived, bool)
    if "terrain" in spec.extras:
        return survived & (np.asarray(max_x) >= dict(spec.params)["top_x"])
    return survived


def execute(spec: RunSpec):
    """Run one spec in this process: (row, 50 Hz series or None). Top-level, so a process pool
    can pickle it."""
    drawn = conditions.Conditions.from_json(spec.conditions) if spec.conditions else None
    summary, series = deploy.run(deploy_args(spec.settings, progress=False), drawn)
    row = {"robot": spec.robot, "controller": spec.controller, "seed": spec.seed, "case": spec.case,
           **({"policy_file": spec.policy_file} if spec.policy_file else {})}
    row.update(base_metrics(summary, series))
    for name in spec.extras:
        row.update(EXTRA_METRICS[name](summary, series, dict(spec.params)))
    row["conditions"] = summary["conditions"]
    row["argv"] = list(spec.argv)
    row["status"] = "ok"
    row["success"] = bool(success(spec, row["survived"], row.get("max_x")))
    return row, (timeseries_table(series) if spec.keep_series else None)


def _cases(ctx, scenario, task, robot, common, tag, extras=(), params=(), draw=None, seeds=None):
    """Specs for the baseline and the RL-augmented controller on `common` deploy args, one per
    seed, plus rows for a controller that cannot run (its policy file is missing)."""
    specs, missing = [], []
    common = list(common) + shared_controller_args(ctx, task)
    draw = draw or scenario
    for label, pol, note in controllers(ctx, task):
        if pol is None:
            missing.append({"robot": robot, "controller": label, "seed": 0, "case": tag,
                            "status": note, "success": False})
            continue
        seed_list = ([ctx.only_seed] if ctx.only_seed is not None else
                     range(seeds if seeds is not None else ctx.seeds))
        for seed in seed_list:
            settings = tuple(common + [("robot", robot), ("policy", pol), ("seed", seed),
                                       ("estimator", ctx.estimator), ("twin", ctx.twin),
                                       ("draw", draw)])
            spec = RunSpec(scenario, tag, robot, label, seed, settings, tuple(extras),
                           tuple(params),
                           keep_series=seed == seed_list[0],
                           policy_file=_policy_file(pol).get("policy_file"))
            drawn = conditions.draw(ctx.ranges(draw), seed, spec.sim_s)
            specs.append(dataclasses.replace(spec, conditions=drawn.to_json()))
    return specs, missing


def _policy_file(pol) -> dict:
    """{"policy_file": name} for a row of an RL-augmented run (the file it ran), else {}."""
    return {"policy_file": pathlib.Path(pol).name} if pol not in (None, "none") else {}


# Deploy settings of the scenarios that the capability reader (experiments.capability) runs too.
def turning_args(ctx: Context, sign: int, rate: float = 7.0) -> list[tuple]:
    """Flying trot, yaw-rate command ramped at 2 rad/s² to sign·rate (to ±7 in 3.5 s), 10 s."""
    return [("gait", "flying_trot"), ("yaw_rate", rate * sign), ("ramp_s", rate / 2.0),
            ("duration", ctx.duration(10.0, 5.0))]


def running_args(ctx: Context, vx: float = 3.5) -> list[tuple]:
    """Flying trot, forward command ramped at 0.67 m/s² to vx (to 3.5 m/s in 5.2 s), 10 s."""
    return [("gait", "flying_trot"), ("vx", vx), ("ramp_s", round(vx / 0.673, 2)),
            ("duration", ctx.duration(10.0, 4.0))]


def stairs_args(ctx: Context, vx: float = 0.3) -> list[tuple]:
    """Trot at 0.3 m/s, 8 cm swing height, for 20 s; the terrain settings are the caller's."""
    return [("gait", "trot"), ("vx", vx), ("swing_height", 0.08),
            ("duration", ctx.duration(20.0, 6.0))]


def run_steer_args(ctx: Context) -> tuple[list[tuple], float]:
    """Accelerate to 2.5 m/s, then steer at 0.5 rad/s from steer_at; (settings, steer_at)."""
    steer_at = ctx.duration(5.0, 2.5)
    return ([("gait", "flying_trot"), ("vx", 2.5), ("ramp_s", ctx.duration(3.7, 2.0)),
             ("yaw_rate", 0.5), ("yaw_start_s", steer_at), ("duration", ctx.duration(12.0, 4.5))],
            steer_at)


def payload_settings(mass: float, offset=(0.0, 0.0, 0.0)) -> list[tuple]:
    """`mass` kg (written to the gram) at `offset` (trunk frame, m)."""
    return [("payload_kg", mass, f"{mass:.3f}"), ("payload_offset", tuple(offset))]


def payload_args(ctx: Context, mass: float, offset=(0.0, 0.0, 0.0)) -> list[tuple]:
    """Trot at 0.3 m/s for 20 s carrying `mass` kg at `offset` (trunk frame, m)."""
    return ([("gait", "trot"), ("vx", 0.3), ("duration", ctx.duration(20.0, 3.0))]
            + payload_settings(mass, offset))


def _survives(ctx, robot, policy, mass, duration, offset=(0.0, 0.0, 0.0), extra=()):
    summary, _ = run_deploy(ctx, [("robot", robot), ("policy", str(policy)), ("gait", "trot"),
                                  ("vx", 0.3), ("duration", duration),
                                  *payload_settings(mass, offset),
                                  ("estimator", ctx.estimator), ("twin", ctx.twin), *extra])
    return not summary["fell"], summary


# The masses the paper's RL-augmented MPC carried on hardware (Table I), the payload row's test.
PAPER_PAYLOAD_KG = {"a1": 10.0, "go1": 7.0, "aliengo": 10.0}


def turning(ctx: Context):
    """Turn in place, yaw-rate command ramped to ±7 rad/s (Fig. 3), flying trot."""
    specs, missing = [], []
    for sign in (+1, -1):
        s, m = _cases(ctx, "turning", POLICY_TASK["turning"], "a1", turning_args(ctx, sign),
                      f"yaw{'+' if sign > 0 else '-'}7")
        specs += s
        missing += m
    return specs, missing


def running(ctx: Context):
    """Forward command ramped to 3.5 m/s at 0.67 m/s² (Fig. 4), flying trot."""
    return _cases(ctx, "running", POLICY_TASK["running"], "a1", running_args(ctx), "vx3.5")


def run_steer(ctx: Context):
    """Accelerate to 2.5 m/s, then steer at 0.5 rad/s (Fig. 5)."""
    args, steer_at = run_steer_args(ctx)
    return _cases(ctx, "run_steer", POLICY_TASK["run_steer"], "a1", args, "run2.5_steer0.5",
                  ("steer",), (("steer_at", steer_at),))


def payload(ctx: Context):
    """The paper's payloads at the trunk COM (A1 10 kg, Go1 7 kg, AlienGo 10 kg), trot at 0.3 m/s
    for 20 s (Table I); the same A1-trained policy on the three robots. The payload curve
    (`experiments.curves payload`) sweeps the mass."""
    specs, missing = [], []
    for robot, mass in PAPER_PAYLOAD_KG.items():
        s, m = _cases(ctx, "payload", POLICY_TASK["payload"], robot, payload_args(ctx, mass),
                      f"{mass:g}kg")
        specs += s
        missing += m
    return specs, missing


def offset_load(ctx: Context):
    """A payload ahead of the COM (a pitch moment): Go1 5 kg, A1 10 kg, 10 cm forward (Fig. 6)."""
    specs, missing = [], []
    for robot, mass in (("go1", 5.0), ("a1", 10.0)):
        args = [("gait", "trot"), ("vx", 0.3), ("duration", ctx.duration(10.0, 3.0)),
                ("payload_kg", mass), ("payload_offset", (0.1, 0, 0.05))]
        s, m = _cases(ctx, "offset_load", POLICY_TASK["offset_load"], robot, args,
                      f"{mass:g}kg_front", ("attitude",))
        specs += s
        missing += m
    return specs, missing


def _stairs_metrics(top_x):
    def metrics(summary, series):
        return _terrain_metrics(summary, series, {"top_x": top_x})
    return metrics


def stairs_terrain(step_height: float = 0.13, step_length: float = 0.3, num_steps: int = 4):
    """The deploy loop's stairs scene (default: the 13 cm flight of the table) and its success
    line top_x (m): one tread onto the top, start_x + num_steps · step_length."""
    from rlmpc_jax import scene

    terrain = scene.scene_terrain("stairs", step_height, step_length, num_steps)
    return terrain, terrain.start_x + terrain.num_steps * terrain.step_length


def stairs(ctx: Context):
    """Blind stairs 13 cm with 8 cm swing height, and random blocks (Fig. 7), trot at 0.3 m/s;
    success: no fall and the top step reached (3 m into the blocks). Each seed's blocks are a
    different layout."""
    terrain, top_x = stairs_terrain()
    common = stairs_args(ctx)
    specs, missing = _cases(ctx, "stairs", POLICY_TASK["stairs"], "a1",
                            common + [("terrain", "stairs"), ("step_height", 0.13)], "stairs13cm",
                            ("terrain",), (("top_x", top_x),))
    s, m = _cases(ctx, "stairs", POLICY_TASK["stairs"], "a1", common + [("terrain", "blocks")],
                  "blocks",
                  ("terrain",), (("top_x", terrain.start_x + 3.0),), draw="blocks")
    return specs + s, missing + m


def transfer(ctx: Context):
    """The A1 policies zero-shot on Go1 and AlienGo: running, turning and stairs."""
    top_x = stairs_terrain()[1]
    cases = (("running", "vx3.5", [("gait", "flying_trot"), ("vx", 3.5), ("ramp_s", 5.2),
                                   ("duration", ctx.duration(8.0, 3.0))], (), ()),
             ("turning", "yaw+7", [("gait", "flying_trot"), ("yaw_rate", 7), ("ramp_s", 3.5),
                                   ("duration", ctx.duration(8.0, 3.0))], (), ()),
             ("stairs", "stairs13cm", [("gait", "trot"), ("vx", 0.3), ("swing_height", 0.08),
                                       ("terrain", "stairs"), ("step_height", 0.13),
                                       ("duration", ctx.duration(20.0, 4.0))],
              ("terrain",), (("top_x", top_x),)))
    specs, missing = [], []
    for robot in ("go1", "aliengo"):
        for task, tag, args, extras, params in cases:
            s, m = _cases(ctx, "transfer", task, robot, args, f"{task}_{tag}", extras, params)
            specs += s
            missing += m
    return specs, missing


def compute(ctx: Context):
    """Per-call time of the MPC (PIQP and ADMM, both jitted with the leg control) and of the
    policy (numpy MLP [256, 32, 256]) on one CPU core."""
    import time

    from rlmpc_jax import observation

    rows = []
    for qp_name in ("piqp", "admm"):
        ctx.progress(f"compute mpc {qp_name}")
        summary, _ = run_deploy(ctx, [("robot", "a1"), ("gait", "trot"), ("vx", 1.0),
                                      ("qp", qp_name), ("duration", ctx.duration(5.0, 2.0))])
        rows.append({"robot": "a1", "controller": "baseline", "seed": 0, "case": f"mpc_{qp_name}",
                     "mpc_solve_ms_median": summary["mpc_solve_ms_median"],
                     "mpc_step_ms_median": summary["mpc_step_ms_median"],
                     "realtime_factor": summary["realtime_factor"], "status": "ok"})
    path = ctx.policy_path("turning")
    pol, _ = _load_policy(path)
    if pol is not None:
        source = str(path)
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


# A quiet context for pool workers (the deployment loop's own progress bar off).
_QUIET = Context(policies_dir=pathlib.Path("."))

# Scenarios that plan CPU-loop runs (specs); `compute` times the controller in this process.
SCENARIOS = {"turning": turning, "running": running, "run_steer": run_steer, "payload": payload,
             "offset_load": offset_load, "stairs": stairs, "transfer": transfer, "compute": compute}
SCENARIO_NAMES = tuple(SCENARIOS)
