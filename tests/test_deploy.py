"""The deployment CLI: arguments, summary, payload, policy hook."""
import dataclasses
import json

import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, observation, policy


@pytest.mark.parametrize("argv, message", [
    (["robot=spot"], "robot='spot' unknown; allowed: a1, go1, aliengo"),
    (["vx=fast"], "vx='fast' is not a number"),
    (["vx=9"], "vx=9 outside the allowed range"),
    (["payload_offset=1,2"], "payload_offset='1,2' must be x,y,z"),
    (["estimator=magic"], "estimator='magic' unknown; allowed: truth, kalman"),
    (["terrain=lava"], "terrain='lava' unknown"),
    (["speed=1"], "unknown argument 'speed'"),
    (["policy=weights.pt"], "policy='weights.pt'"),
])
def test_bad_arguments_give_one_line(argv, message, capsys):
    assert deploy.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_summary_and_log_files(tmp_path):
    out, log, plot = tmp_path / "s.json", tmp_path / "t.npz", tmp_path / "run.png"
    code = deploy.main(["robot=aliengo", "gait=stand", "duration=0.6", "payload_kg=3",
                        "payload_offset=0.1,0,0.05", f"out={out}", f"log={log}", f"plot={plot}",
                        "progress=false"])
    assert code == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 20_000
    summary = json.loads(out.read_text())
    for key in ("robot", "policy", "duration_s", "fell", "time_to_fall_s", "mean_vx_body",
                "mean_vy_body", "mean_yaw_rate", "peak_vx_body", "peak_yaw_rate", "distance_m",
                "vel_rmse", "height_mean", "roll_pitch_rms", "mpc_solve_ms_median",
                "policy_ms_median", "realtime_factor"):
        assert key in summary
    assert not summary["fell"] and summary["duration_s"] == pytest.approx(0.6, abs=2e-3)
    series = np.load(log)
    n = len(series["time"])
    assert np.all(series["ground_height"] == 0.0)  # the world floor, unless ground_from_stance_feet
    assert series["base_pos"].shape == (n, 3) and series["torques"].shape == (n, 12)
    assert (series["planned_contacts"].shape == (n, 4)
            and series["contact_forces"].shape == (n, 4, 3))
    assert series["action"].shape == (n, 18) and np.all(series["action"] == 0.0)  # baseline


def random_policy(path, scale=0.0, bias=None, ground_from_stance_feet=False):
    rng = np.random.default_rng(0)
    sizes = (observation.OBSERVATION_SIZE, 256, 32, 256, ctl.ACTION_SIZE)
    kernels = [rng.normal(0, 0.05, (a, b)) for a, b in zip(sizes[:-1], sizes[1:])]
    kernels[-1] *= scale
    biases = [np.zeros(b) for b in sizes[1:]]
    if bias is not None:
        biases[-1] = bias
    bounds = np.concatenate([[2, 10, 2], [4, 2, 3], np.full(12, 0.3)])
    policy.save_npz(path, kernels, biases, np.zeros(observation.OBSERVATION_SIZE),
                    np.ones(observation.OBSERVATION_SIZE), -bounds, bounds, "test", "a1", "trot",
                    ground_from_stance_feet=ground_from_stance_feet)


def test_policy_hook_applies_the_action(tmp_path):
    """A constant policy asking for Δa_z = +1.5 m/s²: from the same state the MPC pushes m·1.5 N
    less (first MPC step); in the steady state, which must carry the real weight, the robot
    settles lower instead."""
    path = tmp_path / "p.npz"
    bias = np.zeros(ctl.ACTION_SIZE)
    bias[5] = np.arctanh(1.5 / 3.0)  # Δa_z bound 3 -> +1.5 m/s²
    random_policy(path, scale=0.0, bias=bias)
    stand = deploy.DeployArgs(robot="a1", gait="stand", duration=1.0, progress=False)
    base, base_series = deploy.run(stand)
    summary, series = deploy.run(dataclasses.replace(stand, policy=str(path)))
    assert summary["policy_ms_median"] > 0.0 and not summary["fell"]
    drop = base_series["mpc_forces"][0, :, 2].sum() - series["mpc_forces"][0, :, 2].sum()
    assert drop == pytest.approx(12.453 * 1.5, rel=0.02)
    late = series["time"] > 0.5
    assert series["base_pos"][late, 2].mean() < base_series["base_pos"][late, 2].mean() - 0.005


def test_policy_file_round_trip_and_rejection(tmp_path):
    path = tmp_path / "p.npz"
    random_policy(path, scale=1.0)
    loaded = policy.load_npz(path)
    obs = np.random.default_rng(1).normal(size=observation.OBSERVATION_SIZE)
    with np.load(path) as data:
        x = obs
        for i in range(4):
            x = x @ data[f"layer_{i}_kernel"].astype(np.float64) + data[f"layer_{i}_bias"]
            x = np.tanh(x)  # hidden tanh, output squashed by tanh
    np.testing.assert_allclose(loaded(obs), x, atol=1e-6)
    with np.load(path) as data:
        contents = dict(data)
    contents["obs_layout"] = "history=3;newest_first;frame=q:12"
    np.savez(tmp_path / "bad_layout.npz", **contents)
    with pytest.raises(policy.PolicyFileError, match="observation layout"):
        policy.load_npz(tmp_path / "bad_layout.npz")
    contents["obs_layout"] = observation.layout_description()
    contents["action_low"] = np.zeros(14)
    np.savez(tmp_path / "bad_shape.npz", **contents)
    with pytest.raises(policy.PolicyFileError, match=r"action_low has shape \(14,\)"):
        policy.load_npz(tmp_path / "bad_shape.npz")
    contents["action_low"] = -np.ones(18)
    contents["output"] = "relu"
    np.savez(tmp_path / "bad_output.npz", **contents)
    with pytest.raises(policy.PolicyFileError, match="output 'relu'"):
        policy.load_npz(tmp_path / "bad_output.npz")
    # A "clip" policy (Gaussian mean) is the last layer's output clipped to [-1, 1].
    contents["output"] = "clip"
    np.savez(tmp_path / "clip.npz", **contents)
    clip_policy = policy.load_npz(tmp_path / "clip.npz")
    pre = np.arctanh(np.clip(x, -1 + 1e-12, 1 - 1e-12))
    np.testing.assert_allclose(clip_policy(obs), np.clip(pre, -1, 1), atol=1e-5)


def test_policy_carries_its_controller_ground_mode(tmp_path):
    """A policy trained with the terrain-following controller runs with it in the CPU loop; a
    file without the key (older exports) means the world floor."""
    path = tmp_path / "ground.npz"
    random_policy(path, ground_from_stance_feet=True)
    assert policy.load_npz(path).ground_from_stance_feet is True
    with np.load(path) as data:
        contents = {k: v for k, v in data.items() if k != "ground_from_stance_feet"}
    np.savez(tmp_path / "old.npz", **contents)
    assert policy.load_npz(tmp_path / "old.npz").ground_from_stance_feet is False
    summary, series = deploy.run(deploy.DeployArgs(robot="a1", gait="stand", duration=0.1,
                                                   policy=str(path), progress=False))
    assert summary["ground_from_stance_feet"] is True
    # Standing on the floor, the stance feet put the ground at the floor (foot centres at r).
    assert np.abs(series["ground_height"]).max() < 0.01
    # A world-floor policy cannot be run on the terrain-following controller.
    assert deploy.main(["robot=a1", "duration=0.1", f"policy={tmp_path / 'old.npz'}",
                        "ground_from_stance_feet=true", "progress=false"]) == 2


def test_the_log_holds_the_policys_physical_action(tmp_path):
    """A policy whose output is a constant (zero weights, a bias): the logged action is, at
    every step, the policy's physical action [Δα, Δa, Δq] for that output."""
    path = tmp_path / "bias.npz"
    bias = np.linspace(-0.5, 0.5, ctl.ACTION_SIZE)
    random_policy(path, bias=bias, ground_from_stance_feet=True)
    loaded = policy.load_npz(path)
    phys = loaded.to_physical(loaded(np.zeros(observation.OBSERVATION_SIZE)))
    expected = np.concatenate([phys.d_alpha, phys.d_accel, phys.dq])
    _, series = deploy.run(deploy.DeployArgs(robot="a1", gait="stand", duration=0.1,
                                             policy=str(path), progress=False))
    assert np.abs(expected).max() > 0.1
    np.testing.assert_allclose(series["action"], np.broadcast_to(expected, series["action"].shape),
                               atol=1e-5)


def test_command_profile_is_held_row_by_row(tmp_path):
    profile = tmp_path / "profile.csv"
    profile.write_text("t,vx,vy,yaw_rate\n0,0,0,0\n0.1,0.2,0,0.5\n0.25,0,0.1,-0.3\n")
    log = tmp_path / "t.npz"
    assert deploy.main(["robot=aliengo", "gait=stand", "duration=0.4", f"commands={profile}",
                        f"log={log}", "progress=false"]) == 0
    series = np.load(log)
    expected = np.select([series["time"] < 0.1 - 1e-9, series["time"] < 0.25 - 1e-9],
                         [0.0, 0.2], 0.0)
    np.testing.assert_allclose(series["command"][:, 0], expected, atol=1e-6)
    assert series["command"][-1, 2] == pytest.approx(-0.3)


@pytest.mark.parametrize("text, message", [
    ("t,vx,vy\n0,0,0\n", "header 't,vx,vy'; expected 't,vx,vy,yaw_rate'"),
    ("t,vx,vy,yaw_rate\n0,0,0,0\n0,1,0,0\n", "t must start at 0 and increase"),
    ("t,vx,vy,yaw_rate\n0.5,0,0,0\n", "t must start at 0 and increase"),
    ("t,vx,vy,yaw_rate\n0,9,0,0\n", "vx=9.0 outside the allowed range"),
    ("t,vx,vy,yaw_rate\n0,nan,0,0\n", "4 finite numbers"),
])
def test_bad_command_profile_gives_one_line(tmp_path, capsys, text, message):
    profile = tmp_path / "bad.csv"
    profile.write_text(text)
    assert deploy.main([f"commands={profile}", "duration=0.1", "progress=false"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


@pytest.mark.parametrize("twin_set, policy", [((), False), ((("compute_delay_steps", 0),), False),
                                              ((("compute_delay_steps", 7),), True)])
def test_the_twin_loop_leaves_out_only_the_sense_calls_that_change_nothing(monkeypatch, tmp_path,
                                                                           twin_set, policy):
    """On a twin with the true state the CPU loop calls `sense` only at the step that holds the
    next tick's estimate (`Loop.senses_at`): the run is the one that senses at every step, bit
    for bit (torques, states, the held estimate the MPC reads), for the twin's compute delay,
    none (the capture at the tick) and 7 steps, with and without a policy's ticks."""
    from rlmpc_jax.deploy.loop import Loop

    path = None
    if policy:  # a random network: its actions move the MPC, so a wrong hold would show
        path = tmp_path / "p.npz"
        random_policy(path, scale=1.0)
    args = deploy.DeployArgs(vx=1.0, duration=0.4, progress=False, twin="realistic",
                             twin_set=twin_set, seed=2, draw="running",
                             policy=str(path) if path else "none")
    calls = []
    real = Loop.sense
    monkeypatch.setattr(Loop, "sense", lambda self, *a: calls.append(a[2]) or real(self, *a))
    _, skipped = deploy.run(args)
    left_out = len(skipped["time"]) - len(calls)  # 400 sim steps
    monkeypatch.setattr(Loop, "senses_at", lambda self, j: True)
    _, every = deploy.run(args)
    assert left_out > 300  # the skip is there: one call an MPC period (13 or 14 in 400 steps)
    for key in every:
        np.testing.assert_array_equal(skipped[key], every[key], err_msg=key)
