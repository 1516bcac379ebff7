"""Fault injection: bad, damaged and diverged files and values give one clear line, the right
exit code, and lose nothing (reliability: docs/reliability.md lists every probe)."""
import json
import re

import numpy as np
import pytest

from rlmpc_jax import policy


def _arrays(path):
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture
def good_policy(tmp_path, constant_policy):
    path = tmp_path / "good.npz"
    constant_policy(path, np.zeros(18))
    return path


# --- policy files -------------------------------------------------------------------------------
@pytest.mark.parametrize("content, message", [
    (b"", "the file is empty (0 bytes)"),
    (b"not a zip at all", "not a .npz archive (it starts with b'not '"),
    (b"PK\x03\x04garbage after a zip header", "damaged .npz archive (BadZipFile"),
])
def test_corrupt_policy_file_is_one_line(tmp_path, content, message):
    import re

    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(policy.PolicyFileError, match=re.escape(message)) as err:
        policy.load_npz(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_truncated_policy_file_is_one_line(tmp_path, good_policy):
    path = tmp_path / "truncated.npz"
    data = good_policy.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(policy.PolicyFileError, match="damaged .npz archive"):
        policy.load_npz(path)


def test_a_policy_write_cut_off_leaves_the_previous_file_whole(tmp_path, constant_policy,
                                                                monkeypatch):
    """Training rewrites policy.npz at every epoch; a run stopped while writing (here: the write
    fails half-way) must leave the last complete file, not a damaged one."""
    path = tmp_path / "policy.npz"
    constant_policy(path, np.full(18, 0.25))
    before = path.read_bytes()

    def half_write(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", half_write)
    with pytest.raises(KeyboardInterrupt):
        constant_policy(path, np.full(18, -0.5))
    assert path.read_bytes() == before
    monkeypatch.undo()
    assert policy.load_npz(path).train_steps == -1


@pytest.mark.parametrize("key, change, message", [
    ("layer_1_bias", lambda a: np.where(np.arange(a.size) == 3, np.nan, a),
     "layer_1_bias has 1 non-finite"),
    ("layer_0_kernel", lambda a: a + np.inf, "layer_0_kernel has .* non-finite"),
    ("obs_mean", lambda a: a * np.nan, "obs_mean has .* non-finite"),
    ("obs_std", lambda a: a * np.inf, "obs_std has .* non-finite"),
    ("action_high", lambda a: a * np.nan, "action_high has 18 non-finite"),
    ("action_low", lambda a: -a * 0 + 2.0, r"action bound 0: low 2 >= high 1; need low < high"),
    ("action_high", lambda a: np.full_like(a, 1e6),
     r"Δα bound 1e\+06 outside the allowed \[-100, 100\]"),
])
def test_policy_with_bad_arrays_is_refused(tmp_path, good_policy, key, change, message):
    arrays = _arrays(good_policy)
    arrays[key] = change(arrays[key]).astype(arrays[key].dtype)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(policy.PolicyFileError, match=message):
        policy.load_npz(path)
    policy.load_npz(good_policy)  # the untouched file loads


# --- faults in the CPU loop ---------------------------------------------------------------------
@pytest.mark.parametrize("qp_name", ["piqp", "admm"])
def test_nan_policy_in_the_cpu_loop_is_a_fault(tmp_path, good_policy, monkeypatch, capsys, qp_name):
    """A policy whose output turns NaN (the loader refuses NaN files, so it is patched in) ends the
    run as a fault under either solver: its own reason and exit code, summary and log written."""
    import dataclasses
    import json

    from rlmpc_jax import deploy

    nan_policy = dataclasses.replace(policy.load_npz(good_policy),
                                     biases=(np.zeros(8), np.full(18, np.nan)))
    monkeypatch.setattr(policy, "load_npz", lambda path: nan_policy)
    out, log = tmp_path / "run.json", tmp_path / "run.npz"
    code = deploy.main(["robot=a1", "gait=flying_trot", f"policy={good_policy}", f"qp={qp_name}",
                        "duration=0.5", "progress=false", f"out={out}", f"log={log}"])
    assert code == deploy.EXIT_FAULT
    assert "deploy: fault: non-finite action at t = 0.000 s" in capsys.readouterr().err
    summary = json.loads(out.read_text())
    assert summary["fault"].startswith("non-finite action at t = 0.000 s")
    assert summary["fell"] and summary["fall_reason"] == summary["fault"]
    assert log.is_file()


def test_diverging_state_in_the_cpu_loop_is_a_fault(tmp_path, monkeypatch):
    """Torques that turn the state non-finite (a patched MuJoCo step) end the run as a fault
    naming the state and its time, not as an ordinary fall."""
    import mujoco

    from rlmpc_jax import deploy

    real_step, calls = mujoco.mj_step, []

    def step(model, data):
        real_step(model, data)
        calls.append(1)
        if len(calls) == 100:
            data.qvel[0] = np.nan

    monkeypatch.setattr(mujoco, "mj_step", step)
    summary, series = deploy.run(deploy.DeployArgs(robot="a1", duration=0.5, progress=False))
    assert summary["fault"] == "non-finite state at t = 0.100 s (the simulation diverged)"
    # The log keeps every step up to the fault, the diverged one last.
    assert summary["fell"] and summary["time_to_fall_s"] == pytest.approx(0.1)
    assert len(series["time"]) == 100 and np.isnan(series["base_vel_world"][-1, 0])


# --- outputs checked before any work ------------------------------------------------------------
def test_unwritable_out_is_refused_before_the_run(tmp_path, capsys):
    from rlmpc_jax import deploy, evaluate

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    bad = blocker / "run.json"  # a folder that is a file
    assert deploy.main(["robot=a1", "duration=0.1", f"out={bad}"]) == 2
    assert f"out={bad}: {blocker} is a file, not a folder" in capsys.readouterr().err
    assert deploy.main(["robot=a1", "duration=0.1", f"log={tmp_path}/x/run.npz",
                        f"out={tmp_path}"]) == 2
    assert "expected a .json file" in capsys.readouterr().err
    assert evaluate.main(["policy=none", "task=running", f"out={bad}"]) == 2
    assert f"evaluate: out={bad}: {blocker} is a file" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [blocker]  # nothing written, no folder made


@pytest.mark.parametrize("argv, message", [
    (["policy=none", "task=running", "chunk=0"], "chunk=0 outside the allowed range [1, 10000]"),
    (["policy=none", "task=running", "chunk=-1"], "chunk=-1 outside the allowed range"),
    (["policy=none", "task=running", "envs=0"], "envs=0 outside the allowed range [1, 65536]"),
    (["policy=none", "task=running", "seed=1.5"], "seed='1.5' is not a whole number"),
    (["policy=none", "task=running", "episode_s=-2"], "episode_s=-2 outside the allowed range"),
    (["case=robot=a1", "chunk=0"], "chunk=0 outside the allowed range"),
])
def test_evaluate_bad_numbers_are_one_line(argv, message, capsys):
    from rlmpc_jax import evaluate

    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


# --- configuration values below the first layer ---------------------------------------------------
@pytest.mark.parametrize("override, message", [
    ("env.terrain=lava", "terrain='lava' unknown; allowed: flat, stairs, blocks"),
    ("env.disturbances=maybe", "disturbances='maybe' must be true or false"),
    ("env.vx_range=[2,-2]", "vx_range=(2, -2): low > high"),
    ("env.payload_max_kg=-5", "payload_max_kg=-5 outside the allowed range [0, 50]"),
    ("env.sim_dt=0", "sim_dt=0 outside the allowed range (0, 0.01]"),
    ("env.admm_iters=fast", "admm_iters='fast' must be a whole number"),
    ("env.resample_prob=1.5", "resample_prob=1.5 outside the allowed range [0, 1]"),
    ("env.gait=hop", "gait='hop' unknown"),
    ("ppo.learning_rate=-1", "ppo.learning_rate=-1.0 outside the allowed range (0, 1]"),
    ("ppo.discounting=5", "ppo.discounting=5.0 outside the allowed range (0, 1]"),
    ("ppo.gae_lambda=-0.1", "ppo.gae_lambda=-0.1 outside the allowed range [0, 1]"),
    ("ppo.policy_hidden=[]", "ppo.policy_hidden=[] needs at least one hidden layer"),
    ("seed=1.5",
     "config key 'seed': Value '1.5' of type 'float' could not be converted to Integer"),
    ("seed=-1", "seed=-1 outside the allowed range"),
])
def test_bad_config_values_are_one_line_and_write_nothing(tmp_path, capsys, override, message):
    from rlmpc_jax import train

    out = tmp_path / "run"
    assert train.main(["preset=smoke", f"out={out}", override]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


# --- faults in the MJX env ----------------------------------------------------------------------
def test_nan_action_in_one_mjx_env_of_four():
    """A NaN action in env 1 of 4 (training wrappers): env 1 ends as a fall with the finite fall
    penalty, is counted in the "nonfinite" metric and reset (finite observation, step counter 0);
    envs 0, 2, 3 are exactly what they are when every action is zero."""
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import envs

    env = envs.make("uncertainty", command_mode="constant", vx_range=(1.0, 1.0),
                    vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), disturbances=False,
                    payload_max_kg=0.0, reset_noise=0.0)
    wrapped = envs.wrap_for_training(env, episode_length=100, action_repeat=1)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    step = jax.jit(wrapped.step)
    zeros = jnp.zeros((4, env.action_size))
    calm = step(state, zeros)
    faulty = step(state, zeros.at[1].set(jnp.nan))
    reward = np.asarray(faulty.reward)
    assert np.all(np.isfinite(reward)) and reward[1] == env.task.reward.termination
    assert np.asarray(faulty.done).tolist() == [0.0, 1.0, 0.0, 0.0]
    assert np.asarray(faulty.metrics["nonfinite"]).tolist() == [0.0, 1.0, 0.0, 0.0]
    # The logged reward terms still add up to the reward: all of it the fall penalty.
    terms = {n: float(faulty.metrics[f"reward/{n}"][1]) for n in
             ("survival", "velocity", "energy", "height", "orientation", "termination")}
    assert terms == {**dict.fromkeys(terms, 0.0), "termination": env.task.reward.termination}
    assert np.all(np.isfinite(np.asarray(faulty.obs)))
    assert np.all(np.isfinite(np.asarray(faulty.pipeline_state.qpos)))  # env 1 restarted
    assert int(faulty.info["episode"].step[1]) == 0
    others = [0, 2, 3]
    np.testing.assert_array_equal(reward[others], np.asarray(calm.reward)[others])
    np.testing.assert_array_equal(np.asarray(faulty.pipeline_state.qpos)[others],
                                  np.asarray(calm.pipeline_state.qpos)[others])


# --- a policy on another robot or gait ------------------------------------------------------------
def test_policy_mismatch_is_said_and_the_gait_defaults_to_the_policys(good_policy, tmp_path,
                                                                       capsys):
    """An A1 flying-trot policy: on Go1 a note names the transfer; without gait= the run uses the
    policy's gait (not trot); with gait=trot a note names the other gait."""
    import json

    from rlmpc_jax import deploy

    args, loaded, notes = deploy.with_policy(deploy.DeployArgs(policy=str(good_policy)))
    assert args.gait == "flying_trot" and notes == [] and loaded.gait == "flying_trot"
    args, _, notes = deploy.with_policy(deploy.DeployArgs(policy=str(good_policy), gait="trot"))
    assert args.gait == "trot" and notes == [f"{good_policy} was trained with gait flying_trot "
                                              "(task running); it runs with gait trot here"]
    assert deploy.with_policy(deploy.DeployArgs())[0].gait == "trot"
    out = tmp_path / "go1.json"
    assert deploy.main(["robot=go1", f"policy={good_policy}", "duration=0.1", "progress=false",
                        f"out={out}"]) == 0
    provenance, note = capsys.readouterr().err.strip().splitlines()
    assert provenance.startswith(f"[deploy] policy {good_policy}: trained on an older controller "
                                 "(fingerprint absent; today's ")
    assert note == (f"deploy: note: {good_policy} was trained on a1 (task running); it runs "
                    "on go1 here (zero-shot transfer)")
    summary = json.loads(out.read_text())
    assert summary["gait"] == "flying_trot" and len(summary["notes"]) == 1


# --- benchmark arguments --------------------------------------------------------------------------
@pytest.mark.parametrize("module, argv, message", [
    ("qp", ["repeats=0"], "repeats=0 outside the allowed range 1 .. 10000"),
    ("qp", ["budget_s=-1"], "budget_s=-1 outside the allowed range (0, 86400]"),
    ("qp", ["batches=fast"], "batches='fast': 'fast' is not a whole number"),
    ("qp", ["batches=1,0"], "batches='1,0': 0 outside the allowed range"),
    ("qp", ["robot=spot"], "robot='spot' unknown; allowed: a1, go1, aliengo"),
    ("env", ["envs=0"], "envs='0': 0 outside the allowed range"),
    ("env", ["steps=0"], "steps=0 outside the allowed range 1 .. 100000"),
    ("env", ["robot=spot"], "robot='spot' unknown"),
])
def test_bench_arguments_are_checked_before_any_result(tmp_path, module, argv, message):
    import importlib
    import re

    bench = importlib.import_module(f"rlmpc_jax.bench.{module}")
    with pytest.raises(SystemExit, match=re.escape(message)) as refused:
        bench.main(argv + [f"out={tmp_path}/bench"])
    assert refused.value.code == 2  # as every other command's bad argument
    assert not (tmp_path / "bench").exists()


def test_capability_and_experiments_refuse_bad_files_and_outputs(tmp_path, capsys):
    from rlmpc_jax import experiments
    from rlmpc_jax.experiments import capability

    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.npz").write_bytes(b"garbage")
    assert capability.main([str(run)]) == 2
    assert "capability: " in capsys.readouterr().err
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert capability.main([str(run), f"out={blocker}/cap.json"]) == 2
    assert f"out={blocker}/cap.json: {blocker} is a file" in capsys.readouterr().err
    assert experiments.main(["running", "quick=true", f"out={blocker}/paper"]) == 2
    assert f"experiments: out={blocker}/paper: {blocker} is a file" in capsys.readouterr().err


@pytest.mark.parametrize("cli", ["deploy", "evaluate"])
def test_corrupt_policy_in_each_cli_is_one_line(tmp_path, capsys, cli):
    import importlib

    module = importlib.import_module(f"rlmpc_jax.{cli}")
    path = tmp_path / "empty.npz"
    path.write_bytes(b"")
    argv = [f"policy={path}"] + (["duration=0.1"] if cli == "deploy" else ["envs=2"])
    assert module.main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"{cli}: {path}: the file is empty (0 bytes); re-export the policy\n"


@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_video_ends_without_teardown_tracebacks(tmp_path, backend):
    """video= with either offscreen backend (working or missing on this machine) ends without an
    "Exception ignored ... GLContext" traceback at teardown."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "MUJOCO_GL": backend, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-m", "rlmpc_jax.deploy", "duration=0.1",
                           "progress=false", f"video={tmp_path}/run.mp4"], capture_output=True,
                          text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("text, message", [
    ("task: [unclosed\n", "is not readable YAML at line 2"),
    ("- a\n- b\n", "is not a mapping of key: value lines"),
    ("", "its config.yaml is empty"),
])
def test_resume_of_a_damaged_config_yaml_is_one_line(tmp_path, capsys, text, message):
    from rlmpc_jax import train

    (tmp_path / "config.yaml").write_text(text)
    assert train.main([f"resume={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    (tmp_path / "config.yaml").write_bytes(b"\x00\xff\xfe")
    assert train.main([f"resume={tmp_path}"]) == 2
    assert "is not readable YAML" in capsys.readouterr().err


# --- signals ----------------------------------------------------------------------------------
def test_a_signal_inside_interruptible_is_one_exception_and_the_handler_comes_back():
    import os
    import signal

    from rlmpc_jax import signals

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(signals.Interrupted) as caught:
        with signals.interruptible():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(10 ** 6):  # the handler runs at the next bytecode
                pass
    assert caught.value.name == "SIGTERM" and caught.value.exit_code == 143
    assert signal.getsignal(signal.SIGTERM) is before
    assert not issubclass(signals.Interrupted, Exception)  # no `except Exception` swallows it


@pytest.mark.parametrize("kind", ["pure_callback", "debug.callback"])
def test_a_signal_inside_a_jax_host_callback_waits_for_the_computation(kind):
    """A signal whose handler would run inside a host callback of a jitted computation (the
    training epoch's episode logger, PIQP in the CPU loop) comes out as Interrupted once the
    computation has returned, not as the computation's JaxRuntimeError (a traceback, or in the
    CPU loop a 'solver fault')."""
    import os
    import signal
    import time

    import jax
    import jax.numpy as jnp

    from rlmpc_jax import signals

    ran = []

    def host(x):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10 ** 5):  # the handler runs here, inside the callback
            pass
        ran.append(True)
        return x

    def computation(x):
        if kind == "pure_callback":
            return jax.pure_callback(host, jax.ShapeDtypeStruct((), jnp.float32), x) + 1
        jax.debug.callback(host, x)
        return x + 1

    with pytest.raises(signals.Interrupted) as caught:
        with signals.interruptible():
            y = jax.block_until_ready(jax.jit(computation)(jnp.float32(1.0)))
            assert float(y) == 2.0  # the computation finished, its result whole
            time.sleep(20 * signals.DEFER_S)  # the signal, sent again, lands here
    assert caught.value.name == "SIGTERM" and ran == [True]


def test_deploy_stopped_by_sigterm_writes_the_part_it_simulated(tmp_path, monkeypatch, capsys):
    import os
    import signal

    from rlmpc_jax import deploy

    update = deploy.Progress.update

    def update_then_signal(self, i, steps):  # SIGTERM at 0.3 s of simulated time
        if i == 300:
            os.kill(os.getpid(), signal.SIGTERM)
        update(self, i, steps)

    monkeypatch.setattr(deploy.Progress, "update", update_then_signal)
    out, log = tmp_path / "s.json", tmp_path / "t.npz"
    code = deploy.main(["duration=0.8", f"out={out}", f"log={log}", "progress=false"])
    err = capsys.readouterr().err
    assert code == 143 and "deploy: SIGTERM: stopped; the summary of the 0.3" in err, err
    assert "Traceback" not in err
    summary = json.loads(out.read_text())
    assert summary["interrupted"] == "SIGTERM"
    assert summary["duration_s"] == pytest.approx(0.3, abs=3e-3)
    assert len(np.load(log)["time"]) == 301


def test_a_stopped_training_says_what_is_kept_and_how_to_resume(tmp_path):
    import types

    from rlmpc_jax import signals, train

    sig = signals.Interrupted(2)
    assert "nothing to resume" in train.interrupted_note(sig, None)
    cfg = types.SimpleNamespace(out=str(tmp_path))
    (tmp_path / "config.yaml").write_text("task: running\n")
    (tmp_path / "state.json").write_text('{"steps": 4096}')
    note = train.interrupted_note(sig, cfg)
    assert note.startswith("SIGINT: stopped at 4,096 steps") and f"resume={tmp_path}" in note
    (tmp_path / "state.json").write_text('{"ste')  # cut off by the kill: no traceback
    assert train.interrupted_note(sig, cfg).startswith("SIGINT: stopped (each finished")


def _sleep(seconds):
    import time

    time.sleep(seconds)


def _no_init():
    pass


def test_a_signal_in_the_parent_leaves_no_worker_running():
    """experiments/curves with jobs=N: SIGTERM (here the exception it raises) in the parent ends
    the pool's workers at once (they lived on for minutes, holding ~600 MB each)."""
    import time

    from rlmpc_jax import signals
    from rlmpc_jax.experiments import runner

    with pytest.raises(signals.Interrupted):
        with runner.worker_pool(2, _no_init) as pool:
            futures = [pool.submit(_sleep, 60) for _ in range(4)]
            futures[0].running() or time.sleep(2)
            workers = list(pool._processes.values())
            assert workers
            raise signals.Interrupted(15)
    deadline = time.time() + 10
    while any(w.is_alive() for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(w.is_alive() for w in workers)


# --- writes: atomic, one line when the system refuses -------------------------------------------
def test_a_write_the_disk_refuses_is_one_line_and_keeps_the_old_file(tmp_path, monkeypatch):
    """ENOSPC in the middle of a write (os.fsync refused, as a full disk does): WriteError naming
    the file and the reason, the old file byte for byte, no temporary file left beside it."""
    import errno
    import os

    from rlmpc_jax import files

    path = tmp_path / "summary.json"
    path.write_text('{"old": 1}')

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(files.WriteError, match=r"cannot write .*summary\.json: No space left"):
        files.write_atomic(path, '{"new": 2}')
    assert path.read_text() == '{"old": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_an_output_on_a_full_disk_is_refused_before_the_work(tmp_path, monkeypatch):
    """The output checks write a few kilobytes and sync them: a full disk (os.fsync refused with
    ENOSPC, as it refuses on a full file system) fails check_writable and check_writable_dir in
    one line naming the folder, before any work; nothing is left behind."""
    import errno
    import os

    from rlmpc_jax import files

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(ValueError, match=r"out=.*s\.json: cannot write in .*No space left"):
        files.check_writable(tmp_path / "s.json")
    with pytest.raises(ValueError, match=r"out=.*run: cannot write in .*No space left"):
        files.check_writable_dir(tmp_path / "run")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where, message", [
    ("/proc/rlmpc_out/s.json", r"cannot write in /proc"),
    ("{tmp}/" + "n" * 300 + "/s.json", r"is 300 bytes long; at most 255"),
])
def test_an_output_nobody_can_write_is_refused_before_the_work(tmp_path, where, message):
    """Probed by writing (root passes os.access on /proc), names longer than the file system's
    limit named by their start: one line, nothing created."""
    from rlmpc_jax import files

    path = where.replace("{tmp}", str(tmp_path))
    with pytest.raises(ValueError, match=message) as err:
        files.check_writable(path)
    assert "\n" not in str(err.value) and len(str(err.value)) < 200
    with pytest.raises(ValueError, match=message):
        files.check_writable_dir(path.rsplit("/", 1)[0])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where, message", [
    ("/proc/rlmpc_run", r"cannot write in /proc"),
    ("{tmp}/" + "n" * 300, r"is 300 bytes long; at most 255"),
])
def test_train_refuses_a_run_folder_nobody_can_write_before_the_work(tmp_path, capsys, where,
                                                                      message):
    """train's out= is probed as every command's (it made the folder first and ended in a
    FileNotFoundError / OSError traceback): exit 2, one line, nothing created."""
    from rlmpc_jax import train

    out = where.replace("{tmp}", str(tmp_path))
    assert train.main(["preset=smoke", f"out={out}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("train: out=") and "Traceback" not in err[0]
    assert re.search(message, err[0]), err[0]
    assert list(tmp_path.iterdir()) == []


def test_npz_and_figures_go_through_the_atomic_write(tmp_path):
    from rlmpc_jax import files

    files.write_npz(tmp_path / "a.npz", compressed=True, x=np.arange(3))
    assert _arrays(tmp_path / "a.npz")["x"].tolist() == [0, 1, 2]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    files.write_figure(tmp_path / "f.png", fig, dpi=20)
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "f.png"]


# --- a run folder: one training at a time --------------------------------------------------------
def test_a_second_training_on_a_locked_run_folder_stops_before_any_file(tmp_path):
    from rlmpc_jax import train

    run = tmp_path / "run"
    with train.run_dir_lock(run):
        with pytest.raises(train.ConfigError, match=r"another training is running in this "
                           r"folder \(process \d+\)"):
            with train.run_dir_lock(run):
                pass
    with train.run_dir_lock(run):  # released at the end of the block
        pass
    assert [p.name for p in run.iterdir()] == [train.LOCK_FILE]


@pytest.mark.parametrize("command", ["experiments", "curves"])
def test_a_second_experiments_or_curves_on_one_folder_stops_before_any_run(tmp_path, capsys,
                                                                          command):
    """Two processes into one out= would share the journal and the last writer's tables would
    win: the second stops, exit 2, one line naming the folder and the holder."""
    import os

    from rlmpc_jax import experiments, files
    from rlmpc_jax.experiments import curves

    module, argv = {"experiments": (experiments, ["running", "quick=true", "seeds=1"]),
                    "curves": (curves, ["yaw", "quick=true", "seeds=1"])}[command]
    out = tmp_path / "out"
    with files.folder_lock(out, module.LOCK_FILE, "holder"):
        assert module.main(argv + [f"out={out}", f"policies={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"{command}: out={str(out)!r}: another {command} run is running in this "
                       f"folder (process {os.getpid()}); wait for it or stop it first")
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith("MUJOCO")) == \
        [module.LOCK_FILE]


def test_an_argument_of_100k_characters_is_one_short_line():
    from rlmpc_jax import cli, deploy

    with pytest.raises(ValueError, match=r"an argument of 100,006 characters \('robot=xxx") as err:
        deploy.parse_args(["robot=" + "x" * 100_000])
    assert len(str(err.value)) < 120
    cli.check_lengths(["robot=" + "x" * (cli.MAX_ARGUMENT - 6)])  # the limit itself passes


def test_a_binary_command_profile_is_named_as_not_text(tmp_path):
    from rlmpc_jax import deploy

    path = tmp_path / "profile.csv"
    path.write_bytes(b"t,vx,vy,yaw_rate\n" + bytes(range(128, 256)))
    with pytest.raises(ValueError, match=r"commands=.*profile\.csv'?: not a text CSV file "
                       r"\(byte 0x80 is not UTF-8\)"):
        deploy.load_command_profile(path)


def test_mujoco_writes_its_log_into_the_run_folder_not_the_current_one(tmp_path, monkeypatch):
    import mujoco

    from rlmpc_jax import scene

    if not hasattr(mujoco, "MjLogConfig"):
        pytest.skip("MuJoCo before 3.4: no log settings")
    monkeypatch.chdir(tmp_path)
    saved = mujoco.MjLogConfig.get()
    before = (saved.logfile, saved.logto_file)
    try:
        model = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>")
        data = mujoco.MjData(model)
        scene.log_mujoco_into(tmp_path / "run")
        (tmp_path / "run").mkdir()
        data.qpos[0] = np.nan
        mujoco.mj_step(model, data)  # a warning: MuJoCo logs it
        assert (tmp_path / "run" / scene.MUJOCO_LOG).is_file()
        assert not (tmp_path / scene.MUJOCO_LOG).exists()
    finally:
        config = mujoco.MjLogConfig.get()
        config.logfile, config.logto_file = before
        config.set()


def test_a_stop_by_signal_ends_the_process_at_once_with_its_status():
    """signals.exit_code_of: a command's status 143 (SIGTERM) or 130 (SIGINT) ends the process at
    once (os._exit, its output flushed: the interpreter's teardown under XLA's threads once ended
    a stopped training in a segmentation fault, exit -11, after its clean line); any other status
    is returned for sys.exit."""
    import subprocess
    import sys

    from rlmpc_jax import signals

    assert signals.exit_code_of(lambda argv: 2, []) == 2
    code = ("import atexit, sys; from rlmpc_jax import signals; "
            "atexit.register(lambda: print('teardown ran')); print('line', flush=False); "
            "sys.exit(signals.exit_code_of(lambda argv: 143, []))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 143
    assert done.stdout == "line\n"  # flushed; the interpreter's exit handlers never ran
