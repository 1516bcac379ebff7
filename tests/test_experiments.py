"""The experiments CLI: scenario metrics, the paper table, and a real (quick) scenario run."""
import dataclasses
import json
import pathlib
import shutil

import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, experiments
from rlmpc_jax.experiments import scenarios, table


def test_trap_events_counts_swings_spent_on_the_ground():
    steps = 400
    planned = np.ones((steps, 4))
    actual = np.ones((steps, 4))
    planned[100:200, 0] = 0.0  # a swing of leg 0 that stays on the ground: trapped
    planned[100:200, 1] = 0.0  # a swing of leg 1 that lifts off: fine
    actual[100:200, 1] = 0.0
    planned[300:310, 2] = 0.0  # too short to count
    series = {"planned_contacts": planned, "actual_contacts": actual}
    assert scenarios.trap_events(series) == 1


def test_attitude_and_body_velocity_from_the_log():
    yaw, pitch = 0.7, 0.1
    # quaternion of R = Rz(yaw) Ry(pitch)
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    qy = np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qy
    quat = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    series = {"base_quat": quat[None],
              "base_vel_world": np.array([[np.cos(yaw), np.sin(yaw), 0.0]]),
              "base_omega_body": np.array([[0.0, 0.0, 2.0]])}
    roll, p, y = deploy.trunk_attitude(series)
    np.testing.assert_allclose([roll[0], p[0], y[0]], [0.0, pitch, yaw], atol=1e-9)
    vx, vy, _ = deploy.heading_velocity(series)
    np.testing.assert_allclose([vx[0], vy[0]], [1.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("argv, message", [
    ([], "name the experiment"),
    (["jumping"], "unknown experiment 'jumping'"),
    (["running", "seeds=0"], "seeds='0'; allowed: a whole number 1 .. 100"),
    (["running", "jobs=x"], "jobs='x'; allowed: a whole number 1 .. 256"),
    (["running", "seed=-1"], "seed='-1'"),
    (["running", "draw.friction=0,1"], "draw.friction=(0, 1): must be > 0"),
    (["running", "draw.friction=-1"],
     "draw.friction=-1: give a range lo,hi (e.g. draw.friction=0.6,1.0)"),
    (["running", "draw.push_force=-10,60"], "draw.push_force=(-10, 60): must be >= 0"),
    (["running", "draw.pushes=x"], "draw.pushes='x' is not a number"),
    (["running", "quick=yes"], "quick='yes'"),
    (["running", "speed=2"], "unknown option 'speed'"),
    (["all", "estimator=kalman"], "estimator=kalman with stairs, transfer"),
    (["running", "out="], "out='' is empty"),  # it wrote into the current folder
    (["running", "policies=/nonexistent"], "policies='/nonexistent' is not a folder"),  # silent
])
def test_bad_arguments_give_one_line(argv, message, capsys):
    assert experiments.main(argv) == 2
    assert message in capsys.readouterr().err


def test_seeds_draw_their_conditions_and_jobs_do_not_change_the_rows(tmp_path):
    """seeds=2: each seed draws its own conditions (recorded in its row); jobs=2 gives the same rows
    as jobs=1; seed=1 replays seed 1's run exactly; the table names the command that made it."""
    rows = {}
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        experiments.run(["running"], out,
                        {"policies_dir": tmp_path / "none", "quick": True, "seeds": 2},
                        jobs=jobs, command="python -m rlmpc_jax.experiments running quick=true "
                                           f"seeds=2 jobs={jobs}")
        result = json.loads((out / "running.json").read_text())
        rows[jobs] = [r for r in result["rows"] if r["controller"] == "baseline"]
    one, two = rows[1], rows[2]
    assert [r["seed"] for r in one] == [0, 1]
    assert one[0]["conditions"]["friction"] != one[1]["conditions"]["friction"]
    assert one[0]["peak_vx_body"] != one[1]["peak_vx_body"]
    for a, b in zip(one, two):
        assert a["conditions"] == b["conditions"]
        for key in ("peak_vx_body", "mean_vx_body", "survived", "time_to_fall_s", "distance_m"):
            assert a[key] == b[key], key
    text = (tmp_path / "jobs2" / "paper_table.md").read_text()
    assert "`python -m rlmpc_jax.experiments running quick=true seeds=2 jobs=2`" in text
    assert "python -m rlmpc_jax.experiments all" not in text
    cell = [c for c in result["cells"] if c["controller"] == "baseline"][0]
    assert cell["n"] == 2 and len(cell["wilson95"]) == 2
    assert (tmp_path / "jobs1" / "timeseries" / "running" / "vx3.5_a1_baseline_seed0.csv").is_file()

    replay = tmp_path / "replay"
    experiments.run(["running"], replay,
                    {"policies_dir": tmp_path / "none", "quick": True, "seeds": 2}, only_seed=1)
    again = [r for r in json.loads((replay / "running.json").read_text())["rows"]
             if r["controller"] == "baseline"]
    assert len(again) == 1 and again[0]["seed"] == 1
    assert again[0]["conditions"] == one[1]["conditions"]
    assert again[0]["peak_vx_body"] == one[1]["peak_vx_body"]


def test_quick_running_scenario_end_to_end(tmp_path, constant_policy):
    """Missing policy -> the RL row says so; a zero-action policy reproduces the baseline."""
    out = tmp_path / "results"
    experiments.run(["running"], out, {"policies_dir": tmp_path / "none", "quick": True})
    result = json.loads((out / "running.json").read_text())
    rl = [r for r in result["rows"] if r["controller"] == "rl"]
    assert rl and "no policy file" in rl[0]["status"]
    text = (out / "paper_table.md").read_text()
    assert "run, command ramp to 3.5 m/s" in text and "not run: no policy file" in text
    assert (out / "timeseries" / "running" / "vx3.5_a1_baseline_seed0.csv").is_file()

    policies = tmp_path / "policies"
    policies.mkdir()
    constant_policy(policies / "a1_running.npz", np.zeros(ctl.ACTION_SIZE))
    experiments.run(["running"], out, {"policies_dir": policies, "quick": True})
    rows = {r["controller"]: r for r in json.loads((out / "running.json").read_text())["rows"]}
    assert rows["rl"]["status"] == "ok" and rows["rl"]["policy_file"] == "a1_running.npz"
    assert "Policy files of the RL-augmented rows" in (out / "paper_table.md").read_text()
    # Its file has no controller fingerprint: recorded, and the table marks the RL cell.
    assert rows["rl"]["policy_controller"] == "absent"
    assert "policy_controller" not in rows["baseline"]
    assert table.OLDER_NOTE in (out / "paper_table.md").read_text()
    for key in ("peak_vx_body", "mean_vx_body", "height_mean"):
        assert rows["rl"][key] == pytest.approx(rows["baseline"][key], abs=1e-4), key
    rl_cell = [c for c in json.loads((out / "running.json").read_text())["cells"]
               if c["controller"] == "rl"][0]
    assert table.describe_cell(rl_cell).startswith("1/1 [21–100 %]; peak speed")


def test_committed_running_policy_keeps_its_speed_while_steering(tmp_path):
    """The paper's run-then-steer scenario (Fig. 5) on the ideal plant with the ideal plant's
    running policy (policies/a1_running_ideal.npz, the one of results/paper), full length: it
    holds 2.51 m/s at 0.48 rad/s while steering (results/paper/run_steer.json). A running policy
    trained without yaw commands turned the wrong way and fell there; the baseline holds 2.03
    m/s."""
    root = pathlib.Path(__file__).resolve().parents[1]
    policies = tmp_path / "policies"
    policies.mkdir()
    shutil.copy(root / "policies" / "a1_running_ideal.npz", policies / "a1_running.npz")
    out = tmp_path / "results"
    experiments.run(["run_steer"], out, {"policies_dir": policies})
    rows = {r["controller"]: r for r in json.loads((out / "run_steer.json").read_text())["rows"]}
    rl, baseline = rows["rl"], rows["baseline"]
    assert rl["status"] == "ok" and not rl["fell"]
    assert rl["steer_vx_mean"] > 2.3 and rl["steer_vx_mean"] > baseline["steer_vx_mean"] + 0.2
    assert rl["steer_yaw_rate_mean"] > 0.4


def test_a_policy_trained_on_the_estimate_is_taken_with_that_estimator(tmp_path):
    """estimator=kalman runs a1_<task>_kalman.npz where it exists, the true-state policy otherwise;
    the true state never takes the estimate's policy."""
    (tmp_path / "a1_turning.npz").write_bytes(b"")
    kalman = scenarios.Context(policies_dir=tmp_path, estimator="kalman")
    truth = scenarios.Context(policies_dir=tmp_path)
    assert kalman.policy_path("turning") == tmp_path / "a1_turning.npz"
    (tmp_path / "a1_turning_kalman.npz").write_bytes(b"")
    assert kalman.policy_path("turning") == tmp_path / "a1_turning_kalman.npz"
    assert truth.policy_path("turning") == tmp_path / "a1_turning.npz"
    assert kalman.policy_path("running") == tmp_path / "a1_running.npz"
    assert kalman.policy_path(None) is None


def test_mjx_cells_sit_beside_the_cpu_cells(tmp_path, monkeypatch, capsys):
    """mjx=N: each cell's case goes to evaluate.evaluate_case with the scenario's ranges (seed
    offsets and success rule as in the CPU loop), lands in <name>_mjx.json, and the table sets
    its success and the gap to the CPU loop's rate beside the CPU cell. A controller without its
    policy file is said on stderr and is a cell that says so, in the MJX column too."""
    from rlmpc_jax import evaluate

    calls = []

    def fake_case(argv, num_envs, ranges=None, **_):
        calls.append((argv, num_envs, ranges))
        survived = np.array([True, False, True, True])[:num_envs]
        return {"survived": survived, "max_x": np.zeros(num_envs), "device": "fake", "wall_s": 0.0}

    monkeypatch.setattr(evaluate, "evaluate_case", fake_case)
    out = tmp_path / "results"
    experiments.run(["running"], out,
                    {"policies_dir": tmp_path / "none", "quick": True, "seeds": 2}, mjx_envs=4)
    assert len(calls) == 1  # the baseline; the RL controller has no policy file here
    argv, n, ranges = calls[0]
    assert n == 4 and "draw=running" in argv and not any(a.startswith("seed=") for a in argv)
    assert ranges.friction == (0.6, 1.0)
    mjx = json.loads((out / "running_mjx.json").read_text())
    cell = mjx["cells"][0]
    assert (cell["success"], cell["n"], cell["falls"]) == (3, 4, 1)
    cpu = [c for c in json.loads((out / "running.json").read_text())["cells"]
           if c["controller"] == "baseline"][0]
    gap = round(100 * (0.75 - cpu["rate"]))
    table = (out / "paper_table.md").read_text()
    assert f"base 3/4 [30–95 %], gap {gap:+d} pts" in table
    missing = f"no policy file {tmp_path / 'none' / 'a1_running.npz'}"
    assert mjx["cells"][1] == {"case": cell["case"], "robot": "a1", "controller": "rl",
                               "status": f"not run: {missing}"}
    assert f"RL not run: {missing}; base 3/4" in table
    assert f"running {cell['case']} a1 rl not run: {missing}" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    ([], "name a curve"),
    (["jump"], "unknown curve 'jump'"),
    (["yaw", "seeds=0"], "seeds='0'; allowed: a whole number 1 .. 100"),
    (["yaw", "jobs=x"], "jobs='x'; allowed: a whole number 1 .. 256"),
    (["stairs", "estimator=kalman"], "estimator=kalman with stairs"),
    (["yaw", "controllers=mpc"], "controllers='mpc'; allowed: baseline,rl, baseline, rl"),
    (["yaw", "add_to=x.json"], "add_to='x.json' needs one curve and controllers=baseline"),
    (["stairs", "riser=0.13"], "riser=0.13 is for the heldout curve alone (got stairs)"),
    (["heldout", "riser=0.2"], "riser='0.2'; allowed: all, 0.10, 0.13, 0.15"),
])
def test_curves_refuse_bad_arguments_in_one_line(argv, message, capsys):
    from rlmpc_jax.experiments import curves

    assert curves.main(argv) == 2
    assert message in capsys.readouterr().err


def test_curve_success_tracks_the_command_within_ten_percent():
    from rlmpc_jax.experiments import curves

    ctx = scenarios.Context(policies_dir=pathlib.Path("."), quick=True)
    yaw7 = [p for p in curves.points("yaw", ctx) if p.params["yaw_rate"] == 7.0][0]
    up = {"success": True, "abs_mean_yaw_rate": 6.4}
    assert curves.point_success(yaw7, up)
    assert not curves.point_success(yaw7, {**up, "abs_mean_yaw_rate": 6.2})
    assert not curves.point_success(yaw7, {**up, "success": False})
    payload = curves.points("payload", ctx)[0]
    assert curves.point_success(payload, {"success": True}) and payload.track is None


def test_heldout_flights_are_the_scenes_the_cpu_loop_builds():
    """The held-out curve: 3 risers x 3 treads of 6 steps and a curb, x 4 commands; each point's
    deploy arguments build that flight (scene.terrain_boxes: one box a step) and its success
    line is one tread onto the top (the top step's front edge plus a tread)."""
    from rlmpc_jax import scene
    from rlmpc_jax.experiments import curves

    ctx = scenarios.Context(policies_dir=pathlib.Path("."))
    points = curves.points("heldout", ctx)
    assert len(points) == 40
    flights = {(p.params["riser_m"], p.params["tread_m"], p.params["steps"]) for p in points}
    assert (0.15, 0.30, 1) in flights and (0.10, 0.25, 6) in flights and len(flights) == 10
    for p in points:
        args = deploy.parse_args([f"{k}={v}" for k, v in p.args if k != "duration"])
        terrain = scene.TerrainConfig(kind=args.terrain, step_height=args.step_height,
                                      step_length=args.step_length, num_steps=args.num_steps)
        boxes = scene.terrain_boxes(terrain)
        assert len(boxes) == p.params["steps"]
        top_centre, top_half = boxes[-1]
        assert top_centre[2] + top_half[2] == pytest.approx(p.params["riser_m"] * p.params["steps"])
        assert (top_centre[0] - top_half[0] + p.params["tread_m"]
                == pytest.approx(dict(p.extra_params)["top_x"]))


def test_the_heldout_table_marks_a_climb_only_where_the_intervals_part():
    """curves.heldout_table: k/n with the Wilson interval and falls for both controllers; the
    mark where the RL interval lies wholly above the baseline's (20/20 against 0/20), not where
    they overlap (3/5 against 1/5) nor where the baseline is the better; "—" where a controller
    has no rows."""
    from rlmpc_jax.experiments import curves, stats

    def point(riser, vx, controller, k, n, falls=0):
        lo, hi = stats.wilson(k, n)
        return {"params": {"riser_m": riser, "tread_m": 0.3, "steps": 6, "vx": vx},
                "controller": controller, "n": n, "success": k, "rate": k / n if n else None,
                "wilson95": [lo, hi], "falls": falls}

    result = {"seeds": 20, "estimator": "kalman_uneven", "twin": "realistic", "points": [
        point(0.10, 0.3, "rl", 20, 20), point(0.10, 0.3, "baseline", 0, 20, falls=3),
        point(0.10, 0.4, "rl", 3, 5), point(0.10, 0.4, "baseline", 1, 5),
        point(0.13, 0.3, "rl", 0, 20, falls=12), point(0.13, 0.3, "baseline", 20, 20),
        point(0.13, 0.4, "baseline", 0, 20)]}
    lines = curves.heldout_table(result).splitlines()
    assert lines[0] == "| riser | tread | steps | 0.3 m/s: RL · baseline | 0.4 m/s: RL · baseline |"
    assert lines[2] == ("| 10 cm | 30 cm | 6 | **climbs** 20/20 [84–100 %] · 0/20 [0–16 %], "
                        "3 fell | 3/5 [23–88 %] · 1/5 [4–62 %] |")
    assert lines[3] == ("| 13 cm | 30 cm | 6 | 0/20 [0–16 %], 12 fell · 20/20 [84–100 %] | "
                        "— · 0/20 [0–16 %] |")
    assert lines[5].startswith("1 of 4 cells: the RL-augmented controller climbs")


def test_a_curve_split_by_controller_merges_into_the_whole(tmp_path, monkeypatch, capsys):
    """controllers=baseline, then controllers=rl add_to=<that file>: the merged curve has both
    controllers at every point, the same as one run of both, and each half ran only its own
    controller; a file of other settings is refused in one line. The runs are stubbed: the
    success of a row is a function of its controller and seed."""
    from rlmpc_jax.experiments import curves, runner

    ran = []

    def fake_run(specs, jobs, label, journal=None):
        ran.append({s.controller for s in specs})
        return [({"controller": s.controller, "seed": s.seed, "status": "ok", "survived": True,
                  "success": (s.seed + (s.controller == "rl")) % 2 == 0}, None) for s in specs]

    monkeypatch.setattr(runner, "run_specs", fake_run)
    pol = tmp_path / "policies"
    pol.mkdir()
    (pol / "a1_blocks.npz").write_bytes(b"")  # stands for the policy (its loading is patched)
    monkeypatch.setattr(scenarios, "_load_policy",
                        lambda path: (object(), "") if path.is_file() else (None, "missing"))
    monkeypatch.setattr(scenarios, "shared_controller_args", lambda ctx, task: [])
    common = ["heldout", "seeds=3", "quick=true", f"policies={pol}"]
    assert curves.main(common + [f"out={tmp_path / 'whole'}"]) == 0
    assert curves.main(common + ["controllers=baseline", f"out={tmp_path / 'a'}"]) == 0
    assert curves.main(common + ["controllers=rl", f"out={tmp_path / 'b'}",
                                 f"add_to={tmp_path / 'a' / 'curve_heldout.json'}"]) == 0
    assert ran[1:] == [{"baseline"}, {"rl"}]
    whole = json.loads((tmp_path / "whole" / "curve_heldout.json").read_text())
    merged = json.loads((tmp_path / "b" / "curve_heldout.json").read_text())
    def strip(points):
        return [{k: p[k] for k in ("params", "controller", "n", "success")} for p in points]

    assert strip(merged["points"]) == strip(whole["points"])
    assert len(merged["rows"]) == len(whole["rows"]) and len(merged["parts"]) == 2
    assert curves.main(["heldout", "seeds=4", "quick=true", "controllers=rl", f"policies={pol}",
                        f"add_to={tmp_path / 'a' / 'curve_heldout.json'}"]) == 2
    assert "is another run: seeds=3 (here 4)" in capsys.readouterr().err
    runs_before = len(ran)
    for bad in ({"curve": "heldout", "quick": True, "seeds": 3}, [1, 2]):  # no points; a list
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        assert curves.main(common + ["controllers=rl", f"add_to={tmp_path / 'bad.json'}",
                                     f"out={tmp_path / 'd'}"]) == 2
        assert "not a curve file" in capsys.readouterr().err
    assert len(ran) == runs_before  # refused before any run
    # The RL half in parts, one riser first, then the others onto that file: the same whole.
    assert curves.main(common + ["controllers=rl", "riser=0.13", f"out={tmp_path / 'c'}",
                                 f"add_to={tmp_path / 'a' / 'curve_heldout.json'}"]) == 0
    part = json.loads((tmp_path / "c" / "curve_heldout.json").read_text())
    assert {p["params"]["riser_m"] for p in part["points"] if p["controller"] == "rl"} == {0.13}
    for riser in ("0.10", "0.15"):
        assert curves.main(common + ["controllers=rl", f"riser={riser}", f"out={tmp_path / 'c'}",
                                     f"add_to={tmp_path / 'c' / 'curve_heldout.json'}"]) == 0
    parts = json.loads((tmp_path / "c" / "curve_heldout.json").read_text())
    assert strip(parts["points"]) == strip(whole["points"]) and len(parts["parts"]) == 4
    assert len(parts["rows"]) == len(whole["rows"])


def test_mjx_cells_run_a_rows_pair_in_one_batch(tmp_path, monkeypatch):
    """A row's baseline and RL cells whose cases differ only in policy= go to evaluate_case once,
    with_baseline=True, and each cell takes its own half's results."""
    from rlmpc_jax import evaluate

    shutil.copy(pathlib.Path(__file__).parents[1] / "policies" / "a1_running.npz", tmp_path)
    ctx = experiments.Context(policies_dir=tmp_path, quick=True, seeds=2)
    specs, _ = experiments.SCENARIOS["running"](ctx)
    calls = []

    def fake_case(argv, num_envs, ranges=None, with_baseline=False, **_):
        calls.append((argv, num_envs, with_baseline))
        half = {"baseline": np.array([True, False, False]), "rl": np.array([True, True, False])}
        return {c: {"survived": v, "max_x": np.zeros(3), "device": "fake", "wall_s": 1.0,
                    "argv": argv} for c, v in half.items()}

    monkeypatch.setattr(evaluate, "evaluate_case", fake_case)
    assert ([(b.controller, r.controller) for b, r in experiments.mjx_tasks(specs)]
            == [("baseline", "rl")])
    cells = experiments.mjx_cells("running", specs, 3, ctx)
    assert len(calls) == 1
    argv, n, with_baseline = calls[0]
    assert n == 3 and with_baseline and f"policy={tmp_path / 'a1_running.npz'}" in argv
    by = {c["controller"]: c for c in cells}
    assert (by["baseline"]["success"], by["rl"]["success"]) == (1, 2)
    assert by["baseline"]["n"] == by["rl"]["n"] == 3


def test_a_damaged_policy_is_a_missing_controller_not_the_end(tmp_path):
    """A corrupt policy file: the scenario plans its baseline runs and lists the RL controller as
    missing with the file's problem (the experiments go on)."""
    (tmp_path / "a1_running.npz").write_bytes(b"garbage")
    ctx = experiments.Context(policies_dir=tmp_path, quick=True, seeds=2)
    specs, missing = experiments.SCENARIOS["running"](ctx)
    assert specs and all(s.controller == "baseline" for s in specs)
    assert any("policy file unusable" in str(m) and "not a .npz archive" in str(m) for m in missing)


def test_a_failing_mjx_case_is_an_error_cell(tmp_path, monkeypatch):
    """An MJX case that raises becomes error cells (the table says so); the other cases go on."""
    from rlmpc_jax import evaluate

    def broken(*_, **__):
        raise RuntimeError("out of memory")

    monkeypatch.setattr(evaluate, "evaluate_case", broken)
    ctx = experiments.Context(policies_dir=tmp_path / "none", quick=True, seeds=1)
    specs, _ = experiments.SCENARIOS["running"](ctx)
    (cell,) = experiments.mjx_cells("running", specs, 2, ctx)
    assert (cell["status"] == "error: RuntimeError: out of memory"
            and cell["controller"] == "baseline")
    assert table._mjx_text({"cells": [cell]}, None, {"case": cell["case"], "robot": cell["robot"],
                                                     "controller": "baseline", "n": 1,
                                                     "rate": 1.0}) \
        == "base error: RuntimeError: out of memory"


def _planned_specs(ctx):
    """Every CPU-loop run the scenarios and the curves plan for ctx."""
    from rlmpc_jax.experiments import curves

    specs = [s for name, plan in scenarios.SCENARIOS.items() if name != "compute"
             for s in plan(ctx)[0]]
    for curve in curves.CURVES:
        for i, p in enumerate(curves.points(curve, ctx)):
            specs += scenarios._cases(ctx, p.draw, p.task, p.robot, p.args, f"{curve}_{i}",
                                      p.extras, p.extra_params, draw=p.draw)[0]
    return specs


@pytest.mark.parametrize("quick", [False, True])
def test_every_planned_run_replays_from_its_recorded_command_line(quick):
    """A row records its run's deploy command line; run on deploy's CLI, that line gives the very
    DeployArgs the experiments ran (floats written as "0.30" or "10.000" parse to the same)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    ctx = scenarios.Context(policies_dir=root / "policies", quick=quick, seeds=2)
    specs = _planned_specs(ctx)
    assert len(specs) > 100
    for spec in specs:
        assert deploy.parse_args(list(spec.argv)) == spec.args, spec.argv
        assert spec.sim_s == spec.args.duration
    # The committed rows' records, as written (results/paper's before twin= was recorded).
    for name in ("payload", "offset_load", "transfer", "turning", "run_steer", "stairs"):
        path = root / f"results/{'quick' if quick else 'paper'}/{name}.json"
        rows = json.loads(path.read_text())["rows"]
        for row in rows:
            if row["controller"] != "baseline" or row["seed"] != 0:
                continue
            spec = next(s for s in specs if (s.scenario, s.case, s.robot, s.controller, s.seed)
                        == (name, row["case"], row["robot"], "baseline", 0))
            ideal = [a for a in spec.argv if a != "twin=ideal"]
            assert ideal == [a for a in row["argv"] if a != "twin=ideal"]


def test_a_killed_run_keeps_its_finished_runs_and_the_same_command_runs_only_the_rest(
        tmp_path, monkeypatch):
    """runner.run_specs with a Journal: a run killed after 3 of 6 specs (KeyboardInterrupt in the
    4th) leaves 3 rows on disk; the same specs again execute only the other 3 and return the
    same rows in the specs' order; a line cut off by the kill is skipped; a journal of another
    code revision is not reused; a failed run and a run that keeps its time series are run
    again."""
    from rlmpc_jax.experiments import runner, scenarios

    specs = [scenarios.RunSpec(scenario="s", case="c", robot="a1", controller="baseline", seed=k,
                               settings=(("robot", "a1"), ("seed", k), ("duration", 1.0 + k)))
             for k in range(6)]
    executed = []
    kill_after = [3]

    def fake_execute(spec):
        if len(executed) == kill_after[0]:
            raise KeyboardInterrupt
        executed.append(spec.seed)
        status = "error: boom" if spec.seed == 5 else "ok"
        return {"seed": spec.seed, "status": status, "value": 10 * spec.seed}, None

    monkeypatch.setattr(runner, "execute_safely", fake_execute)
    path = tmp_path / ".runs.jsonl"
    with pytest.raises(KeyboardInterrupt):
        runner.run_specs(specs, 1, "t", journal=runner.Journal(path, "rev1"))
    first = list(executed)
    assert len(first) == 3 and len(path.read_text().splitlines()) == 4  # header + 3 rows
    with open(path, "a") as f:
        f.write('{"key": "cut off by the ki')  # a kill mid-line
    executed.clear()
    kill_after[0] = 99
    journal = runner.Journal(path, "rev1")
    rows = [r for r, _ in runner.run_specs(specs, 1, "t", journal=journal)]
    assert 5 in first  # the longest runs go first: the failed one is among them, run again
    assert sorted(executed) == sorted((set(range(6)) - set(first)) | {5})
    assert [r["seed"] for r in rows] == list(range(6))
    for line in path.read_text().splitlines():  # the new rows did not land on the cut-off line
        json.loads(line)
    assert [r["value"] for r in rows] == [10 * k for k in range(6)]
    executed.clear()  # all done: only the failed run (seed 5) is run again
    runner.run_specs(specs, 1, "t", journal=runner.Journal(path, "rev1"))
    assert executed == [5]
    executed.clear()
    kept = [dataclasses.replace(s, keep_series=True) if s.seed == 0 else s for s in specs]
    runner.run_specs(kept, 1, "t", journal=runner.Journal(path, "rev1"))
    assert sorted(executed) == [0, 5]
    executed.clear()
    runner.run_specs(specs, 1, "t", journal=runner.Journal(path, "rev2"))
    assert sorted(executed) == list(range(6))
    runner.Journal(path, "rev2").remove()
    assert not path.exists()


def test_a_corrupt_or_foreign_results_file_costs_its_cells_not_the_table(tmp_path, capsys):
    """paper_table over a copy of results/paper with turning.json cut off and running_mjx.json
    replaced by a foreign JSON: the other rows are as in the intact table, the two files are
    named as not read (in the table and on stderr), and nothing raises."""
    import shutil

    src = pathlib.Path(__file__).resolve().parents[1] / "results" / "paper"
    for f in src.glob("*.json"):
        shutil.copy(f, tmp_path / f.name)
    intact = table.paper_table(tmp_path).splitlines()
    text = (tmp_path / "turning.json").read_text()
    (tmp_path / "turning.json").write_text(text[: len(text) // 2])
    (tmp_path / "running_mjx.json").write_text(json.dumps({"hello": 1}))
    damaged = table.paper_table(tmp_path).splitlines()
    note = [line for line in damaged if line.startswith("Not read")]
    assert note and "turning.json (unreadable" in note[0] and "running_mjx.json (not a" in note[0]
    assert "not read: turning.json" in capsys.readouterr().err
    run_steer = [line for line in intact if line.startswith("| run 2.5 m/s then steer")]
    assert run_steer and all(line in damaged for line in run_steer)
    assert any(line.startswith("| turn in place") and "not run" in line for line in damaged)


@pytest.mark.parametrize("headline, rows", [("paper_table.md", "twin"),
                                            ("paper_table_ideal.md", "paper")])
def test_the_headline_tables_are_their_folders_rows(headline, rows, monkeypatch):
    """results/paper_table.md is the robot twin's table (results/twin's rows) and
    results/paper_table_ideal.md the ideal plant's (results/paper's): each is what
    table.paper_table renders of its folder's committed rows today, byte for byte, so a re-run
    row that was not re-rendered into the headline table fails here."""
    root = pathlib.Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the rows name their policy files relative to the repository
    text = table.paper_table(root / "results" / rows)
    assert text == (root / "results" / headline).read_text()
    assert text == (root / "results" / rows / "paper_table.md").read_text()


def test_table_writes_a_copy_beside_the_folders_own_table(tmp_path):
    """`table=` is a copy: <out>/paper_table.md is always written, so the folder's table never
    goes stale behind a headline copy; table= naming <out>/paper_table.md itself writes it once."""
    out = tmp_path / "twin"
    out.mkdir()
    said = experiments._write_table(out, tmp_path / "headline.md", "T\n")
    assert (out / "paper_table.md").read_text() == (tmp_path / "headline.md").read_text() == "T\n"
    assert said == f"{out / 'paper_table.md'} and {tmp_path / 'headline.md'}"
    own = str(out / "paper_table.md")
    assert experiments._write_table(out, out / "paper_table.md", "U\n") == own
    assert experiments._write_table(out, None, "V\n") == own
    assert (out / "paper_table.md").read_text() == "V\n"
