"""Policy provenance: the controller fingerprint (policy.controller_fingerprint) and the one line
deploy prints for a policy trained on an older controller."""
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, observation, policy, qp, robots, twin

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _export(path, robot="a1"):
    """A zero-action running policy exported as train.export_policy does (its provenance)."""
    sizes = (observation.OBSERVATION_SIZE, 8, ctl.ACTION_SIZE)
    kernels = [np.zeros((a, b)) for a, b in zip(sizes[:-1], sizes[1:])]
    biases = [np.zeros(8), np.zeros(ctl.ACTION_SIZE)]
    bounds = np.ones(ctl.ACTION_SIZE)
    randomize = twin.RandomizeConfig(enabled=True, friction=(0.5, 0.9))
    policy.save_npz(path, kernels, biases, np.zeros(observation.OBSERVATION_SIZE),
                    np.ones(observation.OBSERVATION_SIZE), -bounds, bounds, "running", robot,
                    "flying_trot", output="clip", train_steps=1234, twin="realistic",
                    **policy.export_provenance(robot, "kalman", randomize))


def test_policy_exported_now_matches_and_an_edited_fingerprint_is_reported(tmp_path, capsys):
    fresh = tmp_path / "fresh.npz"
    _export(fresh)
    loaded = policy.load_npz(fresh)
    assert loaded.controller_fingerprint == policy.controller_fingerprint("a1")
    assert policy.controller_status(loaded) == "current"
    assert policy.controller_mismatch(loaded, str(fresh)) is None
    assert (loaded.estimator, loaded.twin, loaded.train_steps) == ("kalman", "realistic", 1234)
    randomize = json.loads(loaded.randomization)
    assert randomize["enabled"] is True and randomize["friction"] == [0.5, 0.9]
    assert loaded.card == "cpu"
    assert loaded.git_revision == "unknown" or loaded.git_revision.split("+")[0].isalnum()

    edited = tmp_path / "edited.npz"
    with np.load(fresh) as data:
        fields = {k: data[k] for k in data.files}
    fields["controller_fingerprint"] = np.asarray("0123456789abcdef")
    np.savez(edited, **fields)
    line = policy.controller_mismatch(policy.load_npz(edited), str(edited))
    today = policy.controller_fingerprint("a1")
    assert line == (f"policy {edited}: trained on an older controller (fingerprint "
                    f"0123456789abcdef; today's {today})")

    capsys.readouterr()
    argv = ["vx=0.3", "duration=0.1", "progress=false"]
    assert deploy.main([f"policy={fresh}", *argv]) == 0
    assert "older controller" not in capsys.readouterr().err
    assert deploy.main([f"policy={edited}", *argv]) == 0
    assert f"[deploy] {line}" in capsys.readouterr().err.splitlines()


def test_old_policy_files_load_with_unknown_provenance():
    """The policies committed before the fingerprint (the ideal plant's turning policy, kept
    beside its retrained successor): loadable, the keys 'unknown', 'absent'."""
    old = policy.load_npz(ROOT / "policies" / "a1_turning_ideal.npz")
    assert old.controller_fingerprint is None
    assert (old.estimator, old.randomization, old.git_revision, old.card) == ("unknown",) * 4
    assert policy.controller_status(old) == "absent"
    line = policy.controller_mismatch(old, "policies/a1_turning_ideal.npz")
    assert line.startswith("policy policies/a1_turning_ideal.npz: trained on an older "
                           "controller (fingerprint absent; today's ")


def test_fingerprint_is_stable_across_processes_and_follows_behaviour():
    """Two processes agree; a changed controller gain or one ADMM iteration more changes it, an
    explicit value equal to the default (the same behaviour, another config object) does not."""
    import jax

    today = policy.controller_fingerprint()
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), JAX_PLATFORMS="cpu")
    # The other process reads this one's compilation from the tests' persistent cache.
    code = ("import jax; jax.config.update('jax_compilation_cache_dir', "
            f"{jax.config.jax_compilation_cache_dir!r}); "
            "from rlmpc_jax import policy; print(policy.controller_fingerprint())")
    other = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                           capture_output=True, text=True, timeout=600).stdout.strip()
    assert other == today and len(today) == 16
    assert policy.controller_fingerprint(config=ctl.ControllerConfig(raibert_k=0.033)) != today
    assert policy.controller_fingerprint(admm=qp.ADMMSettings(iters=21)) != today
    default_stance_kd = ctl.ControllerConfig().gains(robots.get("a1"))[2]
    same = ctl.ControllerConfig(stance_kd=default_stance_kd)
    assert same != ctl.ControllerConfig()
    assert policy.controller_fingerprint(config=same) == today


def test_training_solver_is_the_envs():
    """The fingerprint's ADMM is the env's (envs.EnvConfig.admm_iters' default)."""
    from rlmpc_jax import envs

    assert envs.EnvConfig().admm_iters == ctl.MPC_ADMM.iters  # the fingerprint's default
    assert policy.controller_fingerprint() == policy.controller_fingerprint(admm=ctl.MPC_ADMM)


def test_save_npz_refuses_an_unknown_provenance_key(tmp_path):
    with pytest.raises(policy.PolicyFileError, match="unknown provenance keys"):
        policy.save_npz(tmp_path / "p.npz", [], [], [], [], [], [], "t", "a1", "trot", seed=1)


def test_table_marks_rl_cells_of_older_controller_policies(tmp_path, monkeypatch):
    """The committed running.json with its rows as written before the field (the field taken
    out again) renders with its RL cell marked: the policy file its rows name (the ideal
    plant's, under its name of today) has no fingerprint. A recorded "current" is unmarked,
    and so is a row whose policy file is not there; the baseline is never marked."""
    from rlmpc_jax.experiments import table

    monkeypatch.chdir(ROOT)
    result = json.loads((ROOT / "results" / "paper" / "running.json").read_text())
    assert {r.get("policy_controller") for r in result["rows"] if r["controller"] == "rl"} \
        == {"absent"}  # stamped, as every committed row that ran a policy
    # the rows' policy is the ideal plant's running policy, a1_running_ideal.npz since its
    # retrained successor took its name
    result["rows"] = [{k: v for k, v in r.items() if k != "policy_controller"}
                      | {"argv": [a.replace("a1_running.npz", "a1_running_ideal.npz")
                                  for a in r["argv"]]}
                      for r in result["rows"]]

    def rendered(rows):
        (tmp_path / "running.json").write_text(json.dumps({**result, "rows": rows}))
        text = table.paper_table(tmp_path)
        line = next(x for x in text.splitlines() if x.startswith("| run, command ramp"))
        return text, line.split(" | ")

    text, cols = rendered(result["rows"])
    assert cols[4].endswith(table.OLDER_MARK) and not cols[5].endswith(table.OLDER_MARK)
    assert table.OLDER_NOTE in text and "policy trained on an older controller" in text
    current = [dict(r, policy_controller="current") if r["controller"] == "rl" else r
               for r in result["rows"]]
    text, cols = rendered(current)
    assert table.OLDER_MARK not in cols[4] and table.OLDER_NOTE not in text
    moved = [dict(r, argv=[a.replace("policies/", "no_such_dir/") for a in r["argv"]])
             for r in result["rows"]]
    assert table.OLDER_NOTE not in rendered(moved)[0]


def test_evaluate_and_experiments_say_it_once(capsys, monkeypatch, tmp_path):
    """The same check in evaluate (policy= or case=) and the experiments (one line a policy
    file, whatever the number of its runs), for the ideal plant's running policy (committed
    before the fingerprint, kept beside its retrained successor)."""
    from rlmpc_jax import evaluate, experiments
    from rlmpc_jax.experiments import scenarios

    monkeypatch.chdir(ROOT)
    line = policy.controller_mismatch(policy.load_npz("policies/a1_running_ideal.npz"),
                                      "policies/a1_running_ideal.npz")
    assert line is not None
    capsys.readouterr()
    args, _ = evaluate.parse_args(["case=policy=policies/a1_running_ideal.npz vx=1", "envs=1"])
    evaluate._say_stale_policy(args)
    assert capsys.readouterr().err == f"[evaluate] {line}\n"
    (tmp_path / "a1_running.npz").write_bytes((ROOT / "policies/a1_running_ideal.npz").read_bytes())
    ctx = scenarios.Context(policies_dir=tmp_path, quick=True, seeds=3)
    experiments._say_stale_policies({"running": scenarios.SCENARIOS["running"](ctx)})
    line = policy.controller_mismatch(policy.load_npz(tmp_path / "a1_running.npz"),
                                      str(tmp_path / "a1_running.npz"))
    assert capsys.readouterr().err == f"[experiments] {line}; its rows are marked\n"
    fresh = scenarios.Context(policies_dir=ROOT / "policies", quick=True, seeds=3)
    experiments._say_stale_policies({"running": scenarios.SCENARIOS["running"](fresh)})
    assert capsys.readouterr().err == ""  # the retrained running policy: today's controller
