"""Scenario conditions: reproducible draws, recorded and applied; bad ranges refused in one line."""
import dataclasses

import numpy as np
import pytest

from rlmpc_jax import conditions, deploy, robots


def test_a_draw_is_reproducible_from_its_seed_and_two_seeds_differ():
    ranges = conditions.scenario_ranges("turning")
    a, b = conditions.draw(ranges, 7, 10.0), conditions.draw(ranges, 7, 10.0)
    assert a == b
    c = conditions.draw(ranges, 8, 10.0)
    assert a.friction != c.friction and a.joint_offsets != c.joint_offsets
    assert a.pushes[0].start_s != c.pushes[0].start_s
    assert conditions.Conditions.from_json(a.to_json()) == a


def test_draws_stay_inside_their_ranges():
    ranges = conditions.ConditionRanges(friction=(0.6, 1.0), pushes=2, push_force=(20.0, 60.0),
                                        push_duration=(0.1, 0.2), push_window=(1.0, None))
    for seed in range(50):
        d = conditions.draw(ranges, seed, 10.0)
        assert 0.6 <= d.friction <= 1.0
        assert max(abs(v) for v in d.joint_offsets) <= ranges.joint_noise
        assert abs(d.base_yaw) <= ranges.base_yaw and 0 <= d.base_dz <= ranges.base_dz
        assert len(d.pushes) == 2
        for p in d.pushes:
            assert 1.0 <= p.start_s <= 10.0 - 0.2 and 0.1 <= p.duration_s <= 0.2
            assert 20.0 - 1e-9 <= np.hypot(p.fx, p.fy) <= 60.0 + 1e-9
    assert conditions.draw(conditions.IDEAL, 3, 10.0).pushes == ()


def test_a_push_acts_over_its_own_interval_and_overlaps_add():
    d = dataclasses.replace(conditions.draw(conditions.IDEAL, 0, 10.0),
                            pushes=(conditions.Push(1.0, 0.2, 30.0, -10.0),
                                    conditions.Push(1.1, 0.2, 5.0, 5.0)))
    assert d.push_force_at(0.999) == (0.0, 0.0)
    assert d.push_force_at(1.05) == (30.0, -10.0)
    assert d.push_force_at(1.15) == (35.0, -5.0)
    assert d.push_force_at(1.25) == (5.0, 5.0)
    assert d.push_force_at(1.3) == (0.0, 0.0)


@pytest.mark.parametrize("field, value, message", [
    ("friction", (0.0, 1.0), "friction=(0.0, 1.0): must be > 0"),
    ("friction", (1.0, 0.6), "need lo <= hi"),
    ("push_force", (-10.0, 60.0), "push_force=(-10.0, 60.0): must be >= 0"),
    ("push_duration", (0.0, 0.2), "push_duration=(0.0, 0.2): must be > 0"),
    ("joint_noise", -0.1, "joint_noise=-0.1: must be a finite number >= 0"),
    ("pushes", -1, "pushes=-1"),
])
def test_a_bad_range_is_refused_in_one_line(field, value, message):
    pattern = message.replace("(", r"\(").replace(")", r"\)")
    with pytest.raises(conditions.ConditionError, match=pattern) as err:
        dataclasses.replace(conditions.ConditionRanges(), **{field: value})
    assert "\n" not in str(err.value)


def test_deploy_applies_and_records_the_draw():
    """seed=k with draw=<scenario> starts where the draw says, records it, and replays exactly."""
    args = deploy.DeployArgs(robot="a1", gait="trot", vx=0.5, duration=1.2, draw="running", seed=4,
                             progress=False)
    summary, series = deploy.run(args)
    d = conditions.draw(conditions.scenario_ranges("running"), 4, 1.2)
    assert summary["conditions"]["friction"] == pytest.approx(d.friction)
    assert summary["friction"] == pytest.approx(d.friction)
    assert summary["conditions"]["joint_offsets"] == pytest.approx(list(d.joint_offsets))
    robot = robots.get("a1")
    # The log's first sample is after one step: the start pose is within a step's motion of the
    # draw.
    np.testing.assert_allclose(series["base_pos"][0, :2], d.base_xy, atol=2e-3)
    assert summary["conditions"]["start_phase"] in [k / 10 for k in range(10)]
    again, again_series = deploy.run(args)
    np.testing.assert_array_equal(series["base_pos"], again_series["base_pos"])
    other, _ = deploy.run(dataclasses.replace(args, seed=5))
    assert other["conditions"]["friction"] != summary["conditions"]["friction"]
    assert robot.nominal_height > 0


def test_a_push_moves_the_trunk_sideways():
    """The same draw with its push removed stands still; with the push the trunk is shoved."""
    d = conditions.draw(conditions.scenario_ranges("running"), 0, 3.0)
    push = conditions.Push(start_s=1.0, duration_s=0.2, fx=0.0, fy=60.0)
    base = deploy.DeployArgs(robot="a1", gait="trot", duration=2.0, progress=False)
    with_push = dataclasses.replace(d, pushes=(push,))
    still = dataclasses.replace(d, pushes=())
    lateral = {}
    for name, cond in (("push", with_push), ("still", still)):
        summary, series = deploy.run(base, conditions=cond)
        window = (series["time"] > 1.0) & (series["time"] < 1.6)
        lateral[name] = float(np.abs(series["base_vel_world"][window, 1]).max())
    assert lateral["push"] > lateral["still"] + 0.3, lateral


def test_deploy_rejects_an_unknown_scenario_draw():
    with pytest.raises(ValueError, match="draw='jump' unknown; allowed: none, turning"):
        deploy.parse_args(["draw=jump"])
    with pytest.raises(ValueError,
                       match="friction=0.3 with draw=turning: the draw sets the friction"):
        deploy.parse_args(["draw=turning", "friction=0.3"])
    with pytest.raises(ValueError, match="seed='1.5' is not a whole number"):
        deploy.parse_args(["seed=1.5"])


def test_command_ramp_is_the_cpu_loops_and_the_envs():
    """The constant command's ramp (deploy.command_table) and the MJX profile's table read the
    same function: forward share t / ramp_s up to 1, the yaw rate's over 0.5 s from a later
    steer, at a table of times."""
    from rlmpc_jax import envs
    from rlmpc_jax.envs import commands

    ramp, yaw = conditions.command_ramp(np.array([0.0, 1.0, 2.0, 3.0]), 2.0, 0.0)
    np.testing.assert_array_equal(ramp, [0.0, 0.5, 1.0, 1.0])
    np.testing.assert_array_equal(yaw, ramp)
    ramp, yaw = conditions.command_ramp(np.array([2.9, 3.25, 3.5, 9.0]), 0.0, 3.0)
    np.testing.assert_array_equal(ramp, [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(yaw, [0.0, 0.5, 1.0, 1.0])
    args = deploy.DeployArgs(vx=1.0, yaw_rate=2.0, ramp_s=2.0, yaw_start_s=3.0)
    np.testing.assert_array_equal(deploy.command_table(args, [3.25]), [[1.0, 0.0, 1.0]])
    env = envs.make("running", command_mode="profile", vx_range=(1.0, 1.0), vy_range=(0.0, 0.0),
                    yaw_range=(2.0, 2.0), profile_ramp_s=2.0, profile_yaw_start_s=3.0)
    table = commands.profile_table(env.task, env.controller)
    t = np.arange(len(table)) * env.controller.substeps * env.controller.sim_dt
    np.testing.assert_array_equal(table, deploy.command_table(args, t).astype(np.float32))
