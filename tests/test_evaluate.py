"""MJX evaluation of a policy against the zero-action baseline."""
import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import evaluate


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
