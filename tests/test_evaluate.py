"""MJX evaluation of a policy against the zero-action baseline, and of the CPU loop's cases."""
import dataclasses
import json
import pathlib

import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, evaluate, intervals


def test_zero_policy_equals_baseline_and_actions_matter(tmp_path, constant_policy):
    zero = tmp_path / "zero.npz"
    constant_policy(zero, np.zeros(ctl.ACTION_SIZE))
    result = evaluate.evaluate(str(zero), task="running", num_envs=3, episode_s=0.45, chunk=5)
    for key, value in result["baseline"].items():
        np.testing.assert_allclose(result["policy_metrics"][key], value, rtol=1e-5, atol=1e-6,
                                   err_msg=key)
    # Δa_z at its bound: the MPC takes m·Δa_z off the vertical force, the trunk sinks and the
    # height term of the reward drops.
    push = np.zeros(ctl.ACTION_SIZE)
    push[5] = 1.0
    pushed = tmp_path / "push.npz"
    constant_policy(pushed, push)
    result = evaluate.evaluate(str(pushed), task="running", num_envs=3, episode_s=0.45, chunk=5)
    assert result["policy_metrics"]["episode_reward"] < result["baseline"]["episode_reward"] - 0.05
    assert "episode_reward" in evaluate.format_table(result)
    # Per controller, each weighted reward term's mean episode sum: they add up to the episode
    # reward, and the height term is the one that drops.
    names = ("survival", "velocity", "energy", "height", "orientation", "termination")
    for summary in (result["baseline"], result["policy_metrics"]):
        total = sum(summary[f"reward/{n}"] for n in names)
        assert total == pytest.approx(summary["episode_reward"], rel=1e-5, abs=1e-5)
    pol, base = result["policy_metrics"], result["baseline"]
    assert pol["reward/height"] < base["reward/height"] - 0.05
    assert pol["reward/survival"] == pytest.approx(base["reward/survival"])
    assert "| reward/height |" in evaluate.format_table(result)


@pytest.mark.parametrize("argv, message", [
    (["task=running"], "policy=<file.npz|none> is required"),
    (["policy=none"], "task is required"),
    (["policy=none", "task=jumping"], "unknown task 'jumping'"),
    (["policy=none", "task=running", "envs=0"], "envs=0"),
    (["policy=/nonexistent.npz"], "does not exist"),
    (["policy=none", "speed=3"], "bad argument 'speed=3'"),
    (["policy=none", "task=running", "env.gravity=0"], "unknown override(s) ['gravity']"),
])
def test_bad_arguments_give_one_line(argv, message, capsys):
    assert evaluate.main(argv) == 2
    assert message in capsys.readouterr().err


def test_policy_controller_ground_mode_cannot_be_overridden(tmp_path, constant_policy, capsys):
    zero = tmp_path / "zero.npz"
    constant_policy(zero, np.zeros(ctl.ACTION_SIZE))  # trained with the world-floor controller
    assert evaluate.main([f"policy={zero}", "env.ground_from_stance_feet=true"]) == 2
    assert "was trained with False; allowed: False" in capsys.readouterr().err
    # A policy trained with it is evaluated with it (running's own default is the world floor).
    flagged = tmp_path / "flagged.npz"
    constant_policy(flagged, np.zeros(ctl.ACTION_SIZE))
    with np.load(flagged) as data:
        contents = {**data, "ground_from_stance_feet": np.bool_(True)}
    np.savez(flagged, **contents)
    result = evaluate.evaluate(str(flagged), num_envs=1, episode_s=0.06, chunk=1)
    assert result["ground_from_stance_feet"] is True
    assert result["reward_weights"]["survival"] == pytest.approx(0.3)


def test_env_override_values():
    assert evaluate.parse_env_value("false") is False and evaluate.parse_env_value("True") is True
    assert evaluate.parse_env_value("0") == 0 and evaluate.parse_env_value("2.5") == 2.5
    assert evaluate.parse_env_value("[0.1, 0.2]") == (0.1, 0.2)
    assert evaluate.parse_env_value("stairs") == "stairs"


# --- evaluate_case: the CPU loop's randomised cases in MJX ------------------------------------
# Flat trot at 1 m/s, the running scenario's draws (friction, start pose and joint noise, gait
# phase, one push in [1, 2.8] s).
TROT = dict(robot="a1", gait="trot", vx=1.0, ramp_s=1.0, duration=3.0, draw="running")
TROT_CASE = ["robot=a1", "gait=trot", "vx=1.0", "ramp_s=1", "duration=3", "draw=running"]  # TROT


@pytest.fixture(scope="module")
def trot_case():
    return evaluate.evaluate_case(deploy.DeployArgs(**TROT), num_envs=2)


@pytest.fixture(scope="module")
def trot_cpu():
    from rlmpc_jax import deploy

    assert deploy.parse_args(TROT_CASE) == deploy.DeployArgs(**TROT)  # the same case
    return [deploy.run(deploy.DeployArgs(**TROT, seed=i, progress=False)) for i in range(2)]


def test_case_follows_the_cpu_loop_seed_by_seed(trot_case, trot_cpu):
    """Env i of the MJX case against the CPU loop's run seed=i (MuJoCo C + PIQP): same draw,
    both stand, the same forward speed over deploy's window, peaks and distances alike."""
    r = trot_case
    assert r["envs"] == 2 and r["seeds"] == [0, 1] and r["window_start_s"] == 1.5
    for key in evaluate.CASE_ARRAYS:
        assert np.shape(r[key]) == (2,), key
    for i, (summary, series) in enumerate(trot_cpu):
        x_cpu = float(series["base_pos"][:, 0].max())
        print(f"seed {i}: mean_vx MJX {r['mean_vx_body'][i]:.4f} CPU "
              f"{summary['mean_vx_body']:.4f}; "
              f"peak_vx {r['peak_vx_body'][i]:.4f} / {summary['peak_vx_body']:.4f}; distance "
              f"{r['distance_m'][i]:.4f} / {summary['distance_m']:.4f}; "
              f"max_x {r['max_x'][i]:.4f} / "
              f"{x_cpu:.4f}; yaw rate {r['mean_yaw_rate'][i]:+.4f} / "
              f"{summary['mean_yaw_rate']:+.4f}")
        assert not summary["fell"] and r["survived"][i] and np.isnan(r["time_to_fall_s"][i])
        assert abs(r["mean_vx_body"][i] - summary["mean_vx_body"]) < 0.05
        assert abs(r["peak_vx_body"][i] - summary["peak_vx_body"]) < 0.08
        assert abs(r["distance_m"][i] - summary["distance_m"]) < 0.1
        assert abs(r["max_x"][i] - x_cpu) < 0.1
        assert abs(r["mean_yaw_rate"][i] - summary["mean_yaw_rate"]) < 0.1
    assert r["survival"] == 1.0 and r["survival_ci95"] == pytest.approx(intervals.wilson(2, 2))
    assert "survival 2/2 = 1.000" in evaluate.format_case(r)
    json.dumps(evaluate.jsonable(r))  # out= writes it (nan as null)


def test_case_with_baseline_runs_both_controllers_in_one_batch(trot_case):
    """with_baseline: the baseline's half of a policy case's batch is the baseline case run alone
    (same seeds, the zero action), and the policy's half is not (the policy acts)."""
    policy = pathlib.Path(__file__).parents[1] / "policies" / "a1_running.npz"
    both = evaluate.evaluate_case(deploy.DeployArgs(**TROT, policy=str(policy)), num_envs=2,
                                  with_baseline=True)
    base, rl = both["baseline"], both["rl"]
    assert base["seeds"] == rl["seeds"] == [0, 1] and base["envs"] == rl["envs"] == 2
    assert "policy=none" in base["argv"] and f"policy={policy}" in rl["argv"]
    np.testing.assert_allclose(base["series"]["base"], trot_case["series"]["base"], atol=1e-4)
    np.testing.assert_allclose(base["mean_vx_body"], trot_case["mean_vx_body"], atol=1e-4)
    assert np.abs(rl["series"]["base"] - base["series"]["base"]).max() > 0.01
    with pytest.raises(ValueError, match="with_baseline needs a policy= case"):
        evaluate.build_case(TROT_CASE, 2, with_baseline=True)


def test_case_push_moves_the_robot(trot_cpu):
    """Seed 1's draw (a 58 N push, mostly +y, for 0.17 s from 1.38 s) against the same draw
    without its push, in MJX and in the CPU loop: identical until the push, then the pushed robot
    moves along the push, by as much in both."""
    from rlmpc_jax import conditions, deploy, robots

    d = conditions.draw(conditions.scenario_ranges("running"), 1, 3.0)
    (push,) = d.pushes
    calm = dataclasses.replace(d, pushes=())
    r = evaluate.evaluate_case(TROT_CASE, num_envs=2, first_seed=1, draws=[d, calm])
    t, base = r["series"]["time"], r["series"]["base"]
    direction = np.array([push.fx, push.fy]) / np.hypot(push.fx, push.fy)
    before = t <= push.start_s
    np.testing.assert_array_equal(base[0, before], base[1, before])
    window = (t > push.start_s) & (t <= push.start_s + push.duration_s + 0.15)
    v_push = base[:, :, 3:5] @ direction
    gained = float(np.max(v_push[0, window] - v_push[1, window]))
    # The CPU loop: seed 1 as drawn (trot_cpu) and the same draw without its push.
    _, calm_series = deploy.run(deploy.DeployArgs(**TROT, seed=1, progress=False), calm)
    _, series = trot_cpu[1]
    t_cpu = series["time"] + 0.001  # the state after sim step i
    cpu_window = (t_cpu > push.start_s) & (t_cpu <= push.start_s + push.duration_s + 0.15)
    v_cpu = (series["base_vel_world"][:, :2] - calm_series["base_vel_world"][:, :2]) @ direction
    assert np.all(v_cpu[t_cpu <= push.start_s] == 0.0)
    cpu_gained = float(v_cpu[cpu_window].max())
    impulse = np.hypot(push.fx, push.fy) * push.duration_s / robots.get("a1").mass
    print(f"velocity gained along the push: MJX {gained:.3f} m/s, CPU {cpu_gained:.3f} m/s "
          f"(impulse / trunk-robot mass {impulse:.3f} m/s)")
    assert gained > 0.3
    assert abs(gained - cpu_gained) < 0.25 * cpu_gained
    assert r["survived"].all()


def test_case_ranges_override_the_scenarios():
    """ranges= draws the seeds from other ranges (the experiments' draw.<field>= overrides)."""
    from rlmpc_jax import conditions

    ranges = dataclasses.replace(conditions.scenario_ranges("running"), pushes=0,
                                 friction=(0.3, 0.3))
    case = evaluate.build_case(TROT_CASE, 2, first_seed=4, ranges=ranges)
    assert case.draws == [conditions.draw(ranges, s, 3.0) for s in (4, 5)]
    assert all(d.pushes == () and d.friction == 0.3 for d in case.draws)
    assert case.conditions.push_start.shape == (2, 0)
    np.testing.assert_allclose(np.asarray(case.sys_v.geom_friction[:, 0, 0]), 0.3)  # the floor
    with pytest.raises(ValueError, match="draws and ranges: give one of the two"):
        evaluate.build_case(TROT_CASE, 2, draws=case.draws, ranges=ranges)


def test_case_bad_arguments_raise_one_line():
    with pytest.raises(ValueError, match="envs=0 must be"):
        evaluate.evaluate_case(TROT_CASE, num_envs=0)
    with pytest.raises(ValueError, match="seed= is not allowed"):
        evaluate.evaluate_case(TROT_CASE + ["seed=3"], num_envs=2)
    with pytest.raises(ValueError, match="vx=9.0 outside the allowed range"):
        evaluate.evaluate_case(["vx=9.0"], num_envs=2)
    with pytest.raises(ValueError, match="draw='parkour' unknown"):
        evaluate.evaluate_case(["draw=parkour"], num_envs=2)
    with pytest.raises(ValueError, match="estimator=kalman on terrain 'stairs'"):
        evaluate.evaluate_case(["terrain=stairs", "estimator=kalman"], num_envs=2)


@pytest.mark.parametrize("argv, message", [
    (["case=robot=a1 vx=9", "envs=2"], "vx=9 outside the allowed range"),
    (["case=robot=a1 gait=trot", "envs=0"], "envs=0 outside the allowed range [1, 65536]"),
    (["case=gait=trot seed=2", "envs=2"], "seed= is not allowed"),
    (["case=gait=trot", "policy=none"], "with case=, allowed keys: case, envs, seed, out, chunk"),
    (["case=gait=trot", "envs=many"], "envs='many' is not a whole number"),
    (["case=gait=trot", "env.vx_range=1"], "env.<field> overrides do not apply to case="),
])
def test_case_command_line_errors(argv, message, capsys):
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1




def test_a_heldout_flight_is_the_same_scene_in_every_loop():
    """A held-out flight (riser 0.15 m, tread 0.35 m, 6 steps) built through the CPU loop's path
    (deploy._run_conditions), an MJX case of it (evaluate.build_case: the env's scene and the
    batched model) and the MJX env's own path from a task (QuadrupedEnv._terrain): the same
    terrain boxes, 6 of them, the top at 0.90 m, and the success line's top_x (one tread onto the
    top) at the top step's front edge plus a tread in each."""
    from rlmpc_jax import scene
    from rlmpc_jax.envs import EnvConfig, QuadrupedEnv, TaskConfig
    from rlmpc_jax.experiments import scenarios

    argv = ["terrain=stairs", "step_height=0.15", "step_length=0.35", "num_steps=6", "vx=0.3",
            "duration=0.5"]
    _, _, cpu_terrain, _ = deploy._run_conditions(deploy.parse_args(argv), None)
    case = evaluate.build_case(argv, 2)
    task = TaskConfig(name="heldout", terrain="stairs", terrain_height_range=(0.15, 0.15),
                      step_length=0.35, num_steps=6)
    env_terrain = QuadrupedEnv._terrain(task, EnvConfig())
    _, top_x = scenarios.stairs_terrain(0.15, 0.35, 6)
    assert top_x == pytest.approx(1.0 + 6 * 0.35)

    def geometry(model, named):  # named: the MuJoCo model that names model's geoms
        ids = scene.terrain_geom_ids(named)
        return np.asarray(model.geom_pos)[..., ids, :], np.asarray(model.geom_size)[..., ids, :]

    robot = case.env.robot
    cpu_model = scene.build_model(robot, cpu_terrain)
    cpu_pos, cpu_size = geometry(cpu_model, cpu_model)
    assert len(cpu_pos) == 6
    assert cpu_pos[-1, 2] + cpu_size[-1, 2] == pytest.approx(0.90)
    assert cpu_pos[-1, 0] - cpu_size[-1, 0] + 0.35 == pytest.approx(top_x)
    env_model = scene.build_model(robot, env_terrain)
    for model, named in ((case.env.mj_model, case.env.mj_model),
                         (case.sys_v, case.env.mj_model), (env_model, env_model)):
        pos, size = geometry(model, named)
        np.testing.assert_allclose(np.broadcast_to(pos, (2,) + cpu_pos.shape)[-1], cpu_pos,
                                   atol=1e-6)
        np.testing.assert_allclose(np.broadcast_to(size, (2,) + cpu_size.shape)[-1], cpu_size,
                                   atol=1e-6)
