"""The main job on the CPU: the smoke preset trains, checkpoints, resumes, exports, deploys."""
import csv
import json
import os
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, observation, policy, train


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, jax_cache):
    out = tmp_path_factory.mktemp("runs") / "smoke"
    assert train.main(["preset=smoke", f"out={out}", f"compilation_cache={jax_cache}"]) == 0
    first_policy = out.parent / "first_policy.npz"
    shutil.copy(out / "policy.npz", first_policy)
    assert train.main([f"resume={out}", "total_steps=800"]) == 0
    return out, first_policy


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory, jax_cache):
    """The smoke run's 800 steps in one go, on the same epoch grid (ppo.num_evals=3: epochs of
    400 steps, as the 400-step run and its resume have; one 800-step epoch would split the keys
    otherwise)."""
    out = tmp_path_factory.mktemp("runs") / "straight"
    assert train.main(["preset=smoke", "total_steps=800", "ppo.num_evals=3", f"out={out}",
                       f"compilation_cache={jax_cache}"]) == 0
    return out


def _saved_state(checkpoint):
    """{key path: array} of a checkpoint's saved training state."""
    from rlmpc_jax import ppo_loop

    leaves, manifest = ppo_loop.read_state(checkpoint / train.TRAINING_STATE)
    return {m["path"]: leaf for m, leaf in zip(manifest["leaves"], leaves)}


def _adam_count(checkpoint) -> int:
    state = _saved_state(checkpoint)
    (count,) = [v for k, v in state.items()
                if k.startswith("['training_state'].optimizer_state") and k.endswith(".count")]
    return int(count)


def test_run_directory(smoke_run):
    out, _ = smoke_run
    for name in ("config.yaml", "progress.csv", "state.json", "policy.npz"):
        assert (out / name).is_file(), name
    state = json.loads((out / "state.json").read_text())
    assert state["steps"] == 800
    rows = (out / "progress.csv").read_text().strip().splitlines()
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps[0] == 0 and steps[-1] == 800 and 400 in steps
    # One checkpoint per evaluation, named by the global step (the resume continues at 400).
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "000000000000", "000000000400", "000000000800"]
    assert any((out / "tb").iterdir())
    assert rows[0].split(",") == train.PROGRESS_COLUMNS
    # Brax's own steps/s of each training epoch is logged beside the evaluation's seconds.
    last = dict(zip(train.PROGRESS_COLUMNS, rows[-1].split(",")))
    assert float(last["train_steps_per_s"]) > 0 and float(last["eval_s"]) > 0
    # The reward's terms: the evaluation's episode sums add up to its episode reward.
    terms = [float(last[f"eval_reward_{name}"]) for name in train.REWARD_TERMS]
    assert terms[0] > 0 and sum(terms) == pytest.approx(float(last["eval_reward"]), rel=1e-4)
    assert np.isfinite(float(last["train_reward_survival"]))
    assert policy.load_npz(out / "policy.npz").train_steps == 800


def test_older_progress_csv_gets_the_new_columns(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text("step,wall_s,steps_per_s,eval_reward,eval_reward_std,eval_vel_error,eval_survival\n"
                    "0,10.0,0.0,-5.0,1.0,0.2,0.9\n")
    with train._open_progress_csv(path) as f:
        f.write("400,20.0,3.0,-4.0,1.0,0.1,1.0,5.0,2.0\n")
    rows = [r.split(",") for r in path.read_text().splitlines()]
    assert rows[0] == train.PROGRESS_COLUMNS
    old = ["0", "10.0", "0.0", "-5.0", "1.0", "0.2", "0.9"]
    assert rows[1] == old + [""] * (len(train.PROGRESS_COLUMNS) - len(old))
    assert rows[2][0] == "400"


def test_training_without_evaluations(tmp_path, capsys):
    """ppo.run_evals=false: no evaluation rollouts, but checkpoints, exports and progress rows
    (with the training epoch's steps/s) at every epoch. The output: a first line before the
    imports, the compilation announced, labelled fields, a last line naming where things are."""
    out = tmp_path / "noeval"
    assert train.main(["preset=smoke", f"out={out}", "ppo.run_evals=false", "export_every=1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"[train] starting {out}: task uncertainty")
    assert any("compiling the training epoch" in line for line in lines)
    (row,) = [line for line in lines if line.startswith("[train] step ")]
    assert "eval -" in row and "training episodes reward" in row and "nan" not in row
    assert lines[-1].startswith("[train] done: 400 steps") and lines[-1].endswith(
        f"run directory {out}, latest checkpoint {out / 'checkpoints' / '000000000400'}, "
        f"policy {out / 'policy.npz'}")
    rows = [dict(zip(train.PROGRESS_COLUMNS, r.split(",")))
            for r in (out / "progress.csv").read_text().strip().splitlines()[1:]]
    assert [r["step"] for r in rows] == ["400"]
    assert rows[0]["eval_reward"] == "nan" and float(rows[0]["train_steps_per_s"]) > 0
    # The training curve then comes from the training rollouts' finished episodes (0.6 s each).
    assert np.isfinite(float(rows[0]["train_reward"]))
    assert 0.0 < float(rows[0]["train_episode_s"]) <= 0.6 + 1e-6
    assert 0.0 <= float(rows[0]["train_vel_error"]) < 5.0
    assert (sorted(p.name for p in (out / "checkpoints").iterdir())
            == ["000000000000", "000000000400"])
    assert policy.load_npz(out / "policy.npz").train_steps == 400
    # export_every=1: every epoch's export kept, the initial params' included.
    assert sorted(p.name for p in (out / "exports").iterdir()) == ["policy_0.npz", "policy_400.npz"]
    assert policy.load_npz(out / "exports" / "policy_0.npz").train_steps == 0
    assert (out / "exports" / "policy_400.npz").read_bytes() == (out / "policy.npz").read_bytes()


def test_checkpoint_export_and_numpy_inference_match_jax(smoke_run):
    """The checkpoint the resume started from is the first run's policy; the numpy loader gives
    Brax's deterministic JAX inference to 1e-5."""
    from brax.training import checkpoint as brax_checkpoint
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    out, first_policy = smoke_run
    cfg = train.load_config([f"resume={out}"])
    params = brax_checkpoint.load(str(out / "checkpoints" / "000000000400"))
    networks = train.network_factory(cfg)(
        observation.OBSERVATION_SIZE, 18,
        preprocess_observations_fn=running_statistics.normalize)
    jax_policy = ppo_networks.make_inference_fn(networks)(tuple(params[:2]), deterministic=True)
    numpy_policy = policy.load_npz(first_policy)
    obs = np.random.default_rng(0).normal(
        size=(16, observation.OBSERVATION_SIZE)).astype(np.float32)
    jax_actions, _ = jax_policy(jnp.asarray(obs), jax.random.PRNGKey(0))
    # The env clips the Gaussian mean to [-1, 1]; the exported policy applies the same clip.
    np.testing.assert_allclose(numpy_policy(obs), np.clip(np.asarray(jax_actions), -1, 1),
                               atol=1e-5)
    assert numpy_policy.task == "uncertainty" and numpy_policy.robot == "a1"
    assert numpy_policy.output == "clip"
    assert numpy_policy.train_steps == 400


def test_untrained_policy_is_the_zero_action(smoke_run):
    """The residual policy starts as the plain MPC: the step-0 checkpoint's mean action is ~0."""
    from brax.training import checkpoint as brax_checkpoint
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    out, _ = smoke_run
    cfg = train.load_config([f"resume={out}"])
    params = brax_checkpoint.load(str(out / "checkpoints" / "000000000000"))
    networks = train.network_factory(cfg)(
        observation.OBSERVATION_SIZE, 18, preprocess_observations_fn=running_statistics.normalize)
    jax_policy = ppo_networks.make_inference_fn(networks)(tuple(params[:2]), deterministic=True)
    obs = np.random.default_rng(1).normal(
        size=(64, observation.OBSERVATION_SIZE)).astype(np.float32)
    actions, _ = jax_policy(jnp.asarray(obs), jax.random.PRNGKey(0))
    assert float(np.abs(np.asarray(actions)).max()) < 0.1
    std = np.exp(np.asarray(params[1]["params"]["std_logparam"]["log_value"]))
    np.testing.assert_allclose(std, cfg.ppo.init_noise_std, rtol=1e-6)


def test_exported_policy_runs_in_the_deployment_loop(smoke_run):
    out, _ = smoke_run
    summary, _ = deploy.run(deploy.DeployArgs(robot="a1", policy=str(out / "policy.npz"), vx=0.3,
                                              duration=2.0, progress=False))
    assert summary["policy_ms_median"] > 0.0
    assert summary["duration_s"] > 0.5


def test_bad_config_is_rejected(capsys):
    assert train.main(["ppo.learnin_rate=1e-3"]) == 2
    assert "ppo.learnin_rate" in capsys.readouterr().err
    assert train.main(["num_envs=6"]) == 2
    assert "multiple of num_envs=6" in capsys.readouterr().err
    assert train.main(["env.speed=3"]) == 2
    assert "speed" in capsys.readouterr().err
    assert train.main(["ppo.distribution=beta"]) == 2
    assert "ppo.distribution='beta'; allowed: normal, tanh_normal" in capsys.readouterr().err
    assert train.main(["ppo.policy_init_scale=0"]) == 2
    assert "must be > 0" in capsys.readouterr().err
    assert train.main(["export_every=-1"]) == 2
    assert "export_every=-1 must be >= 0" in capsys.readouterr().err


def test_misspelt_names_are_refused_before_jax_loads():
    """task= and robot= are checked on the names alone: the process never imports JAX (11-20 s
    on a laptop before the refusal came, when the names were checked after the imports)."""
    import subprocess
    import sys

    from rlmpc_jax import envs

    assert train.TASK_NAMES == envs.TASK_NAMES
    probe = ("import sys; from rlmpc_jax import train; code = train.main(sys.argv[1:]); "
             "print('jax' in sys.modules); sys.exit(code)")
    for arg, message in (("task=stair", "task='stair' unknown; allowed: running, turning"),
                         ("robot=spot", "robot='spot' unknown; allowed: a1, go1, aliengo")):
        proc = subprocess.run([sys.executable, "-c", probe, arg], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr
        assert proc.stdout.strip() == "False"


def test_a_gpu_sized_run_on_a_cpu_names_the_cpu_presets(capsys):
    cfg = train.load_config([])  # the defaults: 2048 envs
    train._warn_gpu_size_on_cpu(cfg, "cpu")
    assert "preset=cpu" in capsys.readouterr().out
    train._warn_gpu_size_on_cpu(cfg, "gpu")
    train._warn_gpu_size_on_cpu(train.load_config(["preset=cpu"]), "cpu")
    assert capsys.readouterr().out == ""


@pytest.mark.skipif(not os.environ.get("RLMPC_MULTIDEVICE_TEST"),
                    reason="set RLMPC_MULTIDEVICE_TEST=1: on a 2-core CI machine the two-device "
                           "run did not finish its first training epoch in 14 minutes")
def test_two_device_data_parallel_training(smoke_run, tmp_path):
    """devices=2 on two forced host devices: Brax's multi-device PPO over our env. Same initial
    policy (step-0 evaluation close to the one-device run), same shapes, finite results."""
    import subprocess
    import sys

    out_one, _ = smoke_run
    out_two = tmp_path / "two"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-m", "rlmpc_jax.train", "preset=smoke", "devices=2",
                           f"out={out_two}"], env=env, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows_one = (out_one / "progress.csv").read_text().splitlines()[1:]
    rows_two = (out_two / "progress.csv").read_text().splitlines()[1:]
    first_one = [float(v) for v in rows_one[0].split(",")[3:]]
    first_two = [float(v) for v in rows_two[0].split(",")[3:]]
    np.testing.assert_allclose(first_two, first_one, rtol=0.05, atol=0.05)
    last_two = [float(v) for v in rows_two[-1].split(",")[3:]]
    assert np.all(np.isfinite(last_two)) and int(rows_two[-1].split(",")[0]) == 400
    one, two = policy.load_npz(out_one / "policy.npz"), policy.load_npz(out_two / "policy.npz")
    assert [k.shape for k in one.kernels] == [k.shape for k in two.kernels]
    assert train.main(["preset=smoke", "devices=3"]) == 2  # this process has one device


def test_resume_keeps_the_epoch_length():
    """Brax's epoch length (training steps per evaluation) after a resume equals the first run's,
    so the same training epoch is compiled; the remaining steps round up to whole epochs."""
    cfg = train.load_config(["total_steps=50000000", "ppo.num_evals=100"])
    per_training_step = cfg.ppo.batch_size * cfg.ppo.unroll_length * cfg.ppo.num_minibatches

    def brax_epoch(num_timesteps, num_evals):  # brax/training/agents/ppo/train.py
        return int(np.ceil(num_timesteps / (max(num_evals - 1, 1) * per_training_step)))

    first = brax_epoch(*train.epoch_schedule(cfg, 0))
    assert train.epoch_schedule(cfg, 0) == (50_000_000, 100)
    assert train.epoch_steps(cfg) == first * per_training_step
    for done in (532_480, 1_064_960, 7_000_000, 49_999_999):
        timesteps, evals = train.epoch_schedule(cfg, done, train.epoch_steps(cfg))
        assert brax_epoch(timesteps, evals) == first
        assert timesteps >= 50_000_000 - done > timesteps - first * per_training_step


@pytest.mark.parametrize("preset,num_envs", [("gpu", 8192), ("cpu", 128)])
@pytest.mark.parametrize("task", ["running", "turning", "uncertainty", "stairs"])
def test_training_presets_are_valid_configurations(task, preset, num_envs):
    """The GPU job's preset and the CPU one pass PPO's batch checks for every task."""
    cfg = train.load_config([f"preset={preset}", f"task={task}"])
    train.validate(cfg, 1)
    assert cfg.num_envs == num_envs and not cfg.ppo.run_evals
    assert train.epoch_steps(cfg) % (cfg.ppo.batch_size * cfg.ppo.unroll_length
                                     * cfg.ppo.num_minibatches) == 0


def test_resume_refuses_changed_task_settings(smoke_run, tmp_path, capsys):
    """A run resumed under code whose task defaults changed (here: the saved survival weight
    differs) stops with a message naming the field, before training."""
    import shutil

    out, _ = smoke_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    settings = json.loads((run / "env.json").read_text())
    settings["task"]["reward"]["survival"] = 0.1
    (run / "env.json").write_text(json.dumps(settings))
    assert train.main([f"resume={run}", "total_steps=1200"]) == 2
    assert "task.reward" in capsys.readouterr().err


def test_capability_check_tells_the_running_policy_from_the_baseline(tmp_path):
    """The speed-goal reader on the paper's running scenario: the zero-action MPC peaks at 2.71 m/s
    (results/paper/running.json), the ideal plant's running policy (policies/a1_running_ideal.npz)
    at 3.29 m/s (goal >= 3)."""
    from rlmpc_jax.experiments import capability

    baseline = capability.check("running", "none")
    root = pathlib.Path(__file__).resolve().parents[1]
    trained = capability.check("running", root / "policies" / "a1_running_ideal.npz")
    assert not baseline["met"] and 2.5 < baseline["metric"] < 3.0
    on_estimate = capability.check("running", "none", estimator="kalman")  # noisy sensors, filter
    assert 2.5 < on_estimate["metric"] < 3.0 and on_estimate["metric"] != baseline["metric"]
    assert trained["met"] and trained["metric"] >= 3.0
    run = tmp_path / "run"
    (run / "exports").mkdir(parents=True)
    for step in (2_000_000, 500_000):
        shutil.copyfile(root / "policies" / "a1_running_ideal.npz",
                        run / "exports" / f"policy_{step}.npz")
    (run / "exports" / "policy_notes.npz").write_text("")  # not an export: ignored
    assert [s for s, _ in capability.exports_of(run)] == [500_000, 2_000_000]
    assert capability.main([str(tmp_path / "no_such_dir")]) == 2
    assert capability.main([str(run), "bogus=1"]) == 2
    assert capability.main([str(run), "estimator=oracle"]) == 2


def test_list_valued_env_override_reaches_the_task_as_a_tuple():
    """env.yaw_range=[-1,1] (a list on the command line) becomes the TaskConfig's tuple, and the
    run's env.json record can be written (an OmegaConf ListConfig once broke it)."""
    cfg = train.load_config(["task=running", "env.yaw_range=[-1.0,1.0]"])
    env = train.make_env(cfg)
    assert env.task.yaw_range == (-1.0, 1.0)
    assert train.env_settings(env)["task"]["yaw_range"] == [-1.0, 1.0]


# --- run-directory integrity ----------------------------------------------------------------------
def _copy_run(smoke_run, tmp_path):
    out, _ = smoke_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    return run


def test_fresh_run_refuses_an_existing_run_directory(smoke_run, tmp_path, capsys):
    run = _copy_run(smoke_run, tmp_path)
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    assert train.main(["preset=smoke", f"out={run}"]) == 2
    err = capsys.readouterr().err
    assert f"out='{run}' already holds a run (config.yaml" in err
    assert f"resume={run}" in err and "overwrite=true" in err and err.count("\n") == 1
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before  # nothing touched


@pytest.mark.parametrize("tail", [b"2400,1", b"\0\0\0\0", b"2400,17.5,9\0\0"])
def test_progress_csv_cut_off_by_a_kill_gets_whole_rows_only(tmp_path, tail):
    """A progress.csv whose last row a kill cut off (or left as NUL bytes): the resumed run's
    next row starts on its own line, and the cut-off row is gone."""
    path = tmp_path / "progress.csv"
    row = ["1200"] + [""] * (len(train.PROGRESS_COLUMNS) - 1)
    path.write_bytes((",".join(train.PROGRESS_COLUMNS) + "\n" + ",".join(row) + "\n").encode()
                     + tail)
    with train._open_progress_csv(path) as f:
        csv.writer(f).writerow(["3600"] + [""] * (len(train.PROGRESS_COLUMNS) - 1))
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(train.PROGRESS_COLUMNS)
    assert [r[0] for r in rows[1:]] == ["1200", "3600"]
    assert all(len(r) == len(train.PROGRESS_COLUMNS) for r in rows)


def test_overwrite_deletes_every_file_of_a_real_run(smoke_run, tmp_path):
    run = _copy_run(smoke_run, tmp_path)
    assert train._foreign(run) == []
    train.prepare_run_dir(run, True)
    assert not any((run / n).exists() for n in train.RUN_FILES)


def test_overwrite_refuses_to_delete_files_no_run_wrote(tmp_path, capsys):
    """overwrite=true deletes a run's own files only: a hand-written config.yaml and a foreign
    checkpoint file in checkpoints/ make it refuse in one line, with nothing deleted."""
    out = tmp_path / "mine"
    (out / "checkpoints" / "000000001200").mkdir(parents=True)
    (out / "checkpoints" / "model_epoch_99.pt").write_bytes(b"weights")
    (out / "config.yaml").write_text("learning_rate: 0.1\n")
    before = sorted(str(p) for p in out.rglob("*"))
    assert train.main(["preset=smoke", f"out={out}", "overwrite=true"]) == 2
    err = capsys.readouterr().err
    assert "checkpoints/model_epoch_99.pt" in err and "config.yaml (not a training config)" in err
    assert "nothing deleted" in err and err.count("\n") == 1
    assert sorted(str(p) for p in out.rglob("*")) == before


def test_rejected_override_writes_nothing(tmp_path, capsys):
    out = tmp_path / "new"
    assert train.main(["preset=smoke", f"out={out}", "env.speed=3"]) == 2
    assert not out.exists()


@pytest.mark.parametrize("override, key", [("num_envs=8", "num_envs=8"),
                                           ("ppo.policy_hidden=[64]", "ppo.policy_hidden="),
                                           ("task=stairs", "task='stairs'")])
def test_resume_refuses_changed_settings_by_name(smoke_run, override, key, capsys):
    out, _ = smoke_run
    assert train.main([f"resume={out}", "total_steps=1200", override]) == 2
    err = capsys.readouterr().err
    assert key in err and "a resume may change only total_steps" in err


def test_resume_skips_an_incomplete_checkpoint(smoke_run, tmp_path, capsys):
    """A kill during a checkpoint write (an empty step folder, a leftover .partial/) does not block
    resume: the newest complete checkpoint is used, and the note says so."""
    run = _copy_run(smoke_run, tmp_path)
    (run / "checkpoints" / "000000001200").mkdir()
    (run / "checkpoints" / ".partial" / "000000001200").mkdir(parents=True)
    assert train.main([f"resume={run}", "total_steps=800"]) == 0
    out = capsys.readouterr().out
    assert "checkpoint 000000001200 is incomplete" in out and "800 of 800 steps already done" in out


def test_resume_after_a_lost_checkpoint_counts_from_the_one_it_restores(smoke_run, tmp_path,
                                                                        capsys):
    """The newest checkpoint missing (state.json says 800), and the one before without a saved
    training state (as from before exact resume): the resume restores 400's params only and
    says both, trains 400 → 800 again with a fresh optimiser (Adam count 20 after one epoch,
    not 40), and progress.csv has one row per step. (One run for both: CI time.)"""
    run = _copy_run(smoke_run, tmp_path)
    shutil.rmtree(run / "checkpoints" / "000000000800")
    shutil.rmtree(run / "checkpoints" / "000000000400" / train.TRAINING_STATE)
    assert train.main([f"resume={run}", "total_steps=800"]) == 0
    out = capsys.readouterr().out
    assert "state.json counts 800 steps but the newest complete checkpoint is at 400" in out
    assert "checkpoint 000000000400 has no saved training state" in out
    assert json.loads((run / "state.json").read_text())["steps"] == 800
    record = json.loads(
        (run / "checkpoints" / "000000000800" / train.CHECKPOINT_RECORD).read_text())
    assert record["steps"] == 800 and record["epoch_steps"] == 400
    assert _adam_count(run / "checkpoints" / "000000000800") == 20
    rows = (run / "progress.csv").read_text().strip().splitlines()
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps == sorted(set(steps)) and steps[-1] == 800
    assert policy.load_npz(run / "policy.npz").train_steps == 800


def test_progress_csv_always_has_its_header_and_no_duplicate_steps(tmp_path):
    path = tmp_path / "progress.csv"
    path.write_text("")  # a kill before the first row
    train._open_progress_csv(path).close()
    assert path.read_text().splitlines() == [",".join(train.PROGRESS_COLUMNS)]
    rows = [[str(s)] + ["1"] * (len(train.PROGRESS_COLUMNS) - 1) for s in (0, 400, 800)]
    path.write_text("\n".join(",".join(r) for r in [train.PROGRESS_COLUMNS, *rows]) + "\n800,1,cut")
    train._open_progress_csv(path, keep_below=400).close()
    steps = [line.split(",")[0] for line in path.read_text().splitlines()[1:]]
    assert steps == ["0"]


# --- exact resume ---------------------------------------------------------------------------------
def test_stop_and_resume_gives_the_uninterrupted_run(smoke_run, straight_run):
    """400 steps, then resume=... total_steps=800, ends with the parameters of 800 steps in one
    run, bit for bit: Brax's params checkpoint (normaliser, policy, value) and the whole saved
    training state (Adam moments and count, env states, PRNG keys); the evaluation rows agree."""
    from brax.training import checkpoint as brax_checkpoint

    resumed, _ = smoke_run
    name = "000000000800"
    a = brax_checkpoint.load(str(resumed / "checkpoints" / name))
    b = brax_checkpoint.load(str(straight_run / "checkpoints" / name))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    state_a = _saved_state(resumed / "checkpoints" / name)
    state_b = _saved_state(straight_run / "checkpoints" / name)
    assert state_a.keys() == state_b.keys()
    assert any(".optimizer_state" in k and ".mu" in k for k in state_a)
    for key in state_a:
        np.testing.assert_array_equal(state_a[key], state_b[key], err_msg=key)
    columns = ["eval_reward", "eval_reward_std", "eval_vel_error", "eval_survival",
               "train_reward", "train_vel_error", "train_episode_s"]

    def rows(run):
        lines = (run / "progress.csv").read_text().strip().splitlines()[1:]
        return [[r[c] for c in ["step"] + columns]
                for r in (dict(zip(train.PROGRESS_COLUMNS, line.split(","))) for line in lines)]

    assert rows(resumed) == rows(straight_run)
    assert policy.load_npz(resumed / "policy.npz").kernels[-1].tobytes() == \
        policy.load_npz(straight_run / "policy.npz").kernels[-1].tobytes()


def test_a_damaged_newest_checkpoint_resumes_exactly_from_the_one_before(smoke_run,
                                                                         straight_run, tmp_path,
                                                                         capsys):
    """The newest checkpoint's saved training state cut in half (a kill on a disk that had not
    flushed it): the resume says so in one line, restores 400 exactly (its own saved state) and
    trains 400 → 800 again, ending bit for bit on the uninterrupted run's 800."""
    from brax.training import checkpoint as brax_checkpoint

    run = _copy_run(smoke_run, tmp_path)
    arrays = run / "checkpoints" / "000000000800" / train.TRAINING_STATE / "arrays.npz"
    arrays.write_bytes(arrays.read_bytes()[: arrays.stat().st_size // 2])
    assert train.main([f"resume={run}", "total_steps=800"]) == 0
    out = capsys.readouterr().out
    assert "checkpoint 000000000800 has a damaged saved training state" in out
    assert "resuming exactly from checkpoint 000000000400" in out
    a = brax_checkpoint.load(str(run / "checkpoints" / "000000000800"))
    b = brax_checkpoint.load(str(straight_run / "checkpoints" / "000000000800"))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert _adam_count(run / "checkpoints" / "000000000800") == 40


def test_a_damaged_checkpoint_record_falls_back_in_one_line(smoke_run, tmp_path, capsys):
    run = _copy_run(smoke_run, tmp_path)
    record = run / "checkpoints" / "000000000800" / train.CHECKPOINT_RECORD
    record.write_text(record.read_text()[:7])
    path, found, _ = train.restorable_checkpoint(run, {})
    assert path.name == "000000000400" and found["steps"] == 400
    assert ("checkpoint 000000000800 has a damaged rlmpc_state.json; falling back to the "
            "previous one") in capsys.readouterr().out


def test_a_finished_run_with_a_damaged_policy_file_exports_it_again(smoke_run, tmp_path, capsys):
    """policy.npz cut off and state.json emptied by a kill after the last epoch: the resume has
    nothing to train, says what it found in one line each, and writes policy.npz again from the
    newest checkpoint (the same network as before)."""
    run = _copy_run(smoke_run, tmp_path)
    before = policy.load_npz(run / "policy.npz")
    (run / "policy.npz").write_bytes((run / "policy.npz").read_bytes()[:100])
    (run / "state.json").write_text("")
    assert train.main([f"resume={run}", "total_steps=800"]) == 0
    out = capsys.readouterr().out
    assert "state.json is damaged" in out and "800 of 800 steps already done" in out
    assert "could not be read" in out and "exported again from checkpoint 000000000800" in out
    after = policy.load_npz(run / "policy.npz")
    assert after.train_steps == 800
    for x, y in zip(before.kernels + before.biases, after.kernels + after.biases, strict=True):
        np.testing.assert_array_equal(x, y)


def test_resume_continues_the_saved_optimizer_state(smoke_run):
    """The Adam step count goes on from the checkpoint's (it would restart at 0 without the saved
    state): 10 training steps of 2 minibatches per epoch; only the newest two checkpoints keep
    their (large) training state."""
    out, _ = smoke_run
    root = out / "checkpoints"
    assert _adam_count(root / "000000000400") == 20
    assert _adam_count(root / "000000000800") == 40
    assert not (root / "000000000000" / train.TRAINING_STATE).exists()
    record = json.loads((root / "000000000400" / train.CHECKPOINT_RECORD).read_text())
    assert record["steps"] == 400 and "training_episodes" in record


def test_progress_line_shows_the_reward_terms():
    """The evaluation's reward terms (episode sums) on the progress line, else the training
    episodes'; train's list of them is the env's."""
    from rlmpc_jax.envs import rewards

    assert train.REWARD_TERMS == rewards.TERMS
    terms = dict(zip(train.REWARD_TERMS, (7.5, -2.25, -0.5, 0.75, 0.25, -20.0)))
    training = {"reward": 1.0, "vel_error": 0.1, "episode_s": 0.6, "nonfinite": 0.0,
                **{f"reward/{n}": 1.0 for n in train.REWARD_TERMS}}
    line = train.progress_line(400, 800, 12.0, 5.0, 6.0,
                               {"reward": -14.25, "reward_std": 2.1, "vel_error": 0.36,
                                "survival": 1.0, "seconds": 121.0, "terms": terms}, training, 9.0)
    assert ("reward terms (eval) survival +7.50, velocity -2.25, energy -0.50, height +0.75, "
            "orientation +0.25, termination -20.00") in line
    line = train.progress_line(400, 800, 12.0, 5.0, 6.0, None, training, 9.0)
    assert "reward terms (training episodes) survival +1.00" in line
    assert train.reward_terms({"episode/reward/energy": 2.0}, "episode/")["energy"] == 2.0


def test_resume_of_a_run_from_before_the_nested_controller(tmp_path):
    """A run's env.json from before TaskConfig nested its controller and disturbance config
    (task.gait, task.sim_dt, ... flat; no task.disturbance) resumes: the controller group holds
    those fields, the disturbance is at its defaults."""
    from rlmpc_jax import envs

    env = envs.make("running")  # flying trot: not ControllerConfig's default gait
    saved = train.env_settings(env)
    assert "controller" not in saved["task"] and saved["controller"]["gait"] == "flying_trot"
    del saved["task"]["disturbance"]
    saved["task"].update(gait="flying_trot", swing_height=0.08, sim_dt=0.001,
                         ground_from_stance_feet=False)
    (tmp_path / "env.json").write_text(json.dumps(saved))
    train.check_env_settings(tmp_path, env, resuming=True)
    with pytest.raises(train.ConfigError, match="controller.sim_dt: 0.001 -> 0.002"):
        train.check_env_settings(tmp_path, envs.make("running", sim_dt=0.002), resuming=True)


def test_committed_training_configs_still_build_their_envs():
    """results/train/*_config.yaml (the committed policies' runs) resolve and build their env."""
    from omegaconf import OmegaConf

    root = pathlib.Path(__file__).resolve().parents[1]
    saved = sorted((root / "results" / "train").glob("*_config.yaml"))
    assert len(saved) >= 4
    for path in saved:
        cfg = OmegaConf.merge(OmegaConf.structured(train.TrainConfig), OmegaConf.load(path))
        env = train.make_env(cfg)
        assert env.task.name == cfg.task, path


def test_progress_output_names_every_field():
    """The progress line: every value labelled, "-" where not known yet (the first row's rates)."""
    line = train.progress_line(0, 800, 12.0, np.nan, np.nan,
                               {"reward": 3.4, "reward_std": 2.1, "vel_error": 0.36,
                                "survival": 1.0, "seconds": 121.0},
                               {"reward": np.nan, "vel_error": np.nan, "episode_s": np.nan,
                                "nonfinite": np.nan}, np.nan)
    assert "steps/s - (training epoch alone -)" in line and "eval time 121.0 s" in line
    assert "training episodes -" in line and "ETA -" in line and "nan" not in line
    assert "(121 s)" not in line


def test_training_loop_is_brax_ppo():
    """ppo_loop.train (our loop, restartable) gives brax.training.agents.ppo.train's parameters
    bit for bit, on Brax's tiny 'fast' test env (two epochs, normaliser, clipping, minibatches)."""
    import functools

    from brax import envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    from rlmpc_jax import compat, ppo_loop

    compat.install()
    kwargs = {"num_envs": 4, "episode_length": 30, "learning_rate": 3e-4, "entropy_cost": 1e-3,
              "discounting": 0.97, "gae_lambda": 0.95, "clipping_epsilon": 0.2,
              "unroll_length": 5, "batch_size": 4, "num_minibatches": 2,
              "num_updates_per_batch": 2, "reward_scaling": 1.0, "max_grad_norm": 1.0,
              "normalize_observations": True, "num_eval_envs": 4, "run_evals": False,
              "log_training_metrics": True, "seed": 3, "num_evals": 3,
              "network_factory": functools.partial(ppo_networks.make_ppo_networks,
                                                   policy_hidden_layer_sizes=(8,),
                                                   value_hidden_layer_sizes=(8,))}
    steps = 2 * 3 * 4 * 5 * 2  # two epochs of three training steps
    _, brax_params, _ = brax_ppo.train(environment=envs.get_environment("fast"),
                                       num_timesteps=steps, **kwargs)
    _, our_params, _ = ppo_loop.train(envs.get_environment("fast"), steps, **kwargs)
    for x, y in zip(jax.tree_util.tree_leaves(brax_params), jax.tree_util.tree_leaves(our_params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_resume_accepts_fields_added_since_at_their_defaults(tmp_path):
    """A run from before the robot twin has no env.twin / env.randomize in its env.json: at their
    defaults (ideal, off) the run is unchanged and resumes; a saved value that differs refuses."""
    from rlmpc_jax import envs

    env = envs.make("uncertainty")
    saved = train.env_settings(env)
    del saved["env"]["twin"], saved["env"]["randomize"]
    (tmp_path / "env.json").write_text(json.dumps(saved))
    train.check_env_settings(tmp_path, env, resuming=True)
    saved["env"]["admm_iters"] = 40
    (tmp_path / "env.json").write_text(json.dumps(saved))
    with pytest.raises(train.ConfigError, match="env.admm_iters: 40 -> 80"):
        train.check_env_settings(tmp_path, env, resuming=True)
    twin_env = envs.make("uncertainty", twin="realistic")
    with pytest.raises(train.ConfigError, match="env.twin: None -> 'realistic'"):
        train.check_env_settings(tmp_path, twin_env, resuming=True)


def test_fine_tuning_starts_from_the_policy_and_evaluates_as_it(tmp_path, jax_cache, monkeypatch):
    """init_policy=: the step-0 export is the file's network and normaliser (float32, bit for
    bit), the run records the file, and the step-0 evaluation (ppo.deterministic_eval) is the
    file's own: the numpy loader's forward pass (policy.NumpyPolicy, not Brax's network) run by a
    second Brax Evaluator on the same eval env and key gives the same episode reward, terms and
    survival."""
    from brax.training import acting

    source = "policies/a1_uncertainty.npz"  # the smoke preset's task (its compilations shared)
    numpy_policy = policy.load_npz(source)
    evaluators = []

    brax_evaluator = acting.Evaluator

    class WithNumpyTwin(brax_evaluator):
        def __init__(self, eval_env, eval_policy_fn, **kwargs):
            super().__init__(eval_env, eval_policy_fn, **kwargs)
            self.numpy_twin = brax_evaluator(
                eval_env, lambda _: (lambda obs, key: (numpy_policy.forward(obs, jnp), {})),
                **kwargs)
            evaluators.append(self)

    monkeypatch.setattr(acting, "Evaluator", WithNumpyTwin)
    out = tmp_path / "init"
    assert train.main(["preset=smoke", f"init_policy={source}", "ppo.deterministic_eval=true",
                       "export_every=1", f"out={out}", f"compilation_cache={jax_cache}"]) == 0
    start, first = np.load(source), np.load(out / "exports" / "policy_0.npz")
    for key in start.files:
        if key.startswith("layer_") or key in ("obs_mean", "obs_std", "action_low",
                                               "action_high", "output", "obs_layout"):
            np.testing.assert_array_equal(first[key], start[key], err_msg=key)
    provenance = str(first["init_policy"])
    assert provenance.startswith(f"{source} sha256=") and len(provenance.split("=")[-1]) == 16
    assert str(np.load(out / "policy.npz")["init_policy"]) == provenance
    assert json.loads((out / "state.json").read_text())["init_policy"] == provenance
    assert train.load_config([f"resume={out}"]).init_policy == source
    (evaluator,) = evaluators
    truth = evaluator.numpy_twin.run_evaluation(jnp.zeros(()), training_metrics={})
    row = dict(zip(train.PROGRESS_COLUMNS,
                   (out / "progress.csv").read_text().splitlines()[1].split(",")))
    assert row["step"] == "0"
    episode_steps = round(0.6 / 0.03)
    names = {"eval_reward": "eval/episode_reward",
             **{f"eval_reward_{n}": f"eval/episode_reward/{n}" for n in train.REWARD_TERMS}}
    for column, key in names.items():
        # float32 matmuls of the same weights in two orders (Brax's network, the numpy loader's
        # jnp forward pass): the episode sums agree to float32 rounding, ~1e-6 relative
        assert float(row[column]) == pytest.approx(float(truth[key]), rel=1e-4, abs=1e-4), column
    assert float(row["eval_survival"]) == pytest.approx(
        float(truth["eval/episode_survival"]) / episode_steps, abs=1e-6)


def test_policy_params_from_a_file_export_back_to_it(tmp_path):
    """train.policy_params_from is export_policy's inverse, bit for bit, for both distributions
    (tanh_normal: the last layer's scale half and normal's log-std stay as initialised); the
    normaliser starts at the file's mean and std with its train_steps as the count."""
    from brax.training.acme import running_statistics, specs

    from rlmpc_jax import envs

    source = pathlib.Path("policies/a1_turning.npz")
    env = envs.make("turning")
    obs_spec = specs.Array((observation.OBSERVATION_SIZE,), jnp.dtype("float32"))
    for distribution in ("normal", "tanh_normal"):
        cfg = train.load_config(["task=turning", f"ppo.distribution={distribution}"])
        if distribution == "tanh_normal":  # a file of that output: the turning one's weights
            path = tmp_path / "tanh.npz"
            policy.save_npz(path, *_layers(source), *_normaliser(source), *_bounds(source),
                            "turning", "a1", "flying_trot", output="tanh", train_steps=5)
        else:
            path = source
        cfg.init_policy = str(path)
        start = train.load_init_policy(cfg, env)
        counted = int(np.load(source)["train_steps"])  # the file's own training's count
        assert start.obs_count == (counted if distribution == "normal" else 5)
        networks = train.network_factory(cfg)(
            observation.OBSERVATION_SIZE, 18,
            preprocess_observations_fn=running_statistics.normalize)
        fresh = networks.policy_network.init(jax.random.PRNGKey(0))
        params, normaliser = train.initial_params(start)(
            fresh, running_statistics.init_state(obs_spec))
        np.testing.assert_array_equal(np.asarray(normaliser.mean), np.load(path)["obs_mean"])
        np.testing.assert_array_equal(np.asarray(normaliser.std), np.load(path)["obs_std"])
        assert int(normaliser.count) == start.obs_count
        cfg.init_policy = ""
        train.export_policy(tmp_path / "back.npz", (normaliser, params), env, cfg)
        back, original = np.load(tmp_path / "back.npz"), np.load(path)
        for key in original.files:
            if key.startswith("layer_"):
                np.testing.assert_array_equal(back[key], original[key], err_msg=key)
        if distribution == "normal":  # the log-std as initialised
            kept = [(fresh["params"]["std_logparam"]["log_value"],
                     params["params"]["std_logparam"]["log_value"])]
        else:  # the scale half of the last layer as initialised
            kept = [(fresh["params"]["hidden_3"][k][..., 18:],
                     params["params"]["hidden_3"][k][..., 18:]) for k in ("kernel", "bias")]
        for before, after in kept:
            np.testing.assert_array_equal(np.asarray(before), np.asarray(after))


def _layers(path):
    data = np.load(path)
    count = sum(1 for k in data.files if k.endswith("_kernel"))
    return ([data[f"layer_{i}_kernel"] for i in range(count)],
            [data[f"layer_{i}_bias"] for i in range(count)])


def _normaliser(path):
    data = np.load(path)
    return data["obs_mean"], data["obs_std"]


def _bounds(path):
    data = np.load(path)
    return data["action_low"], data["action_high"]


def test_init_policy_that_does_not_fit_is_refused_in_one_line(tmp_path, capsys):
    """Other action bounds, hidden layers, output mode, observation layout or normaliser
    setting, and init_policy= with resume=: exit 2, one line naming the value and what was
    expected, nothing written."""
    source = "policies/a1_turning.npz"
    layout = tmp_path / "layout.npz"
    data = dict(np.load(source))
    data["obs_layout"] = np.asarray("history=4;" + str(data["obs_layout"]))
    np.savez(layout, **data)
    cases = [(["task=uncertainty"],
              "action bound 0 (Δα) is [-2, 2]; task uncertainty's is [-4, 4]"),
             (["ppo.policy_hidden=[64,64]"], "hidden layers [256, 32, 256]; "
                                             "ppo.policy_hidden=[64, 64]"),
             (["ppo.distribution=tanh_normal"], "output 'clip'; ppo.distribution='tanh_normal' "
                                                "exports 'tanh' (pass ppo.distribution=normal)"),
             (["ppo.normalize_observations=false"], "ppo.normalize_observations=false"),
             ([f"init_policy={layout}"], "observation layout 'history=4;"),
             (["init_policy=policies/none.npz"], "'policies/none.npz' does not exist")]
    for extra, message in cases:
        out = tmp_path / "run"
        argv = ["preset=smoke", "task=turning", f"init_policy={source}", f"out={out}", *extra]
        assert train.main(argv) == 2, extra
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert not out.exists(), extra
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "config.yaml").write_text("task: turning\n")
    assert train.main([f"resume={tmp_path / 'old'}", f"init_policy={source}"]) == 2
    err = capsys.readouterr().err
    assert "resume=" in err and "init_policy=" in err and len(err.strip().splitlines()) == 1
    # The config hash (in every export) of a run without init_policy is the one of before the
    # keys init_policy and ppo.deterministic_eval existed; with init_policy it is another.
    from omegaconf import OmegaConf

    cfg = train.load_config(["preset=smoke"])
    before = OmegaConf.to_container(cfg)
    del before["init_policy"], before["ppo"]["deterministic_eval"]
    assert train.config_hash(cfg) == train.config_hash(OmegaConf.create(before))
    assert train.config_hash(cfg) != train.config_hash(
        train.load_config(["preset=smoke", f"init_policy={source}"]))


def test_initial_params_are_the_step_0_policy(monkeypatch):
    """ppo_loop.train(initial_params=, deterministic_eval=True) on Brax's tiny 'fast' env: the
    step-0 evaluation is that of the given mean network and normaliser, as a plain jnp forward
    pass of those weights (not Brax's network) gives it on a second Evaluator of the same env
    and key; the fresh network's evaluation differs."""
    import functools

    from brax import envs
    from brax.training import acting
    from brax.training.agents.ppo import networks as ppo_networks

    from rlmpc_jax import compat, ppo_loop

    compat.install()
    rng = np.random.default_rng(0)
    kernels = [rng.normal(size=(2, 8)).astype(np.float32),
               rng.normal(size=(8, 1)).astype(np.float32)]
    biases = [rng.normal(size=8).astype(np.float32), np.float32([1.5])]  # moves at the start
    mean, std = np.float32([0.5, -0.2]), np.float32([2.0, 0.5])

    def forward(obs, key):
        x = jnp.tanh((obs - mean) / std @ kernels[0] + biases[0])
        return jnp.clip(x @ kernels[1] + biases[1], -1.0, 1.0), {}

    def start(policy_params, normalizer):
        return (train.policy_params_from(policy_params, kernels, biases),
                normalizer.replace(mean=jnp.asarray(mean), std=jnp.asarray(std)))

    evaluators = []

    brax_evaluator = acting.Evaluator

    class WithTwin(brax_evaluator):
        def __init__(self, eval_env, eval_policy_fn, **kwargs):
            super().__init__(eval_env, eval_policy_fn, **kwargs)
            self.twin = brax_evaluator(eval_env, lambda _: forward, **kwargs)
            evaluators.append(self)

    monkeypatch.setattr(acting, "Evaluator", WithTwin)
    kwargs = {"num_envs": 4, "episode_length": 30, "learning_rate": 3e-4, "entropy_cost": 1e-3,
              "discounting": 0.97, "gae_lambda": 0.95, "clipping_epsilon": 0.2,
              "unroll_length": 5, "batch_size": 4, "num_minibatches": 2,
              "num_updates_per_batch": 1, "reward_scaling": 1.0, "max_grad_norm": 1.0,
              "normalize_observations": True, "num_eval_envs": 4, "run_evals": True,
              "log_training_metrics": False, "seed": 3, "num_evals": 2,
              "deterministic_eval": True,
              "network_factory": functools.partial(
                  ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(8,),
                  value_hidden_layer_sizes=(8,), distribution_type="normal",
                  noise_std_type="log", activation=jax.nn.tanh)}
    rewards = {}
    for name, initial in (("file", start), ("fresh", None)):
        seen = []
        ppo_loop.train(envs.get_environment("fast"), 40, initial_params=initial,
                       progress_fn=lambda step, m, seen=seen: seen.append((step, m)), **kwargs)
        rewards[name] = float(seen[0][1]["eval/episode_reward"])
        assert seen[0][0] == 0
    truth = evaluators[0].twin.run_evaluation(jnp.zeros(()), training_metrics={})
    assert rewards["file"] == pytest.approx(float(truth["eval/episode_reward"]), rel=1e-5)
    assert abs(rewards["fresh"] - rewards["file"]) > 1e-3
