import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import tempfile  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

# A test whose xdist worker XLA kills runs once more in a fresh worker (tests/worker_crash.py).
from worker_crash import (  # noqa: E402, F401
    pytest_handlecrashitem,
    pytest_report_teststatus,
    pytest_terminal_summary,
)

# Many tests compile the same jitted controller and environment functions: a persistent
# compilation cache (per machine, outside the repository) turns the repeats into loads.
# RLMPC_JAX_CACHE=off runs without it (on a cold cache XLA aborted a test worker while writing an
# entry in fresh-clone runs on the 2-core machine; without the cache one run still lost a worker,
# to a segfault in a compilation: README.md).
_CACHE = os.environ.get("RLMPC_JAX_CACHE",
                        os.path.join(tempfile.gettempdir(), "rlmpc_jax_cache"))
if _CACHE == "off":
    jax.config.update("jax_enable_compilation_cache", False)
else:
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="session")
def jax_cache(tmp_path_factory):
    """The folder for `train ... compilation_cache=` (train sets JAX's cache folder to it for the
    rest of the process): this suite's persistent cache, so that the training tests' epochs are
    loads from the second suite run on; a fresh folder where the suite runs without one."""
    return tmp_path_factory.mktemp("jaxcache") if _CACHE == "off" else _CACHE

# The interpreted Pallas kernels' tests run in a process of their own
# (tests/test_admm_pallas_process.py, with RLMPC_PALLAS_ISOLATED=1 and RLMPC_JAX_CACHE=off): in
# fresh-clone suite runs on the 2-core machine XLA killed the test worker while compiling or
# caching those programs (SIGABRT in the cache write three times, in two of the module's tests;
# SIGSEGV in the compilation once), never with the module alone.
collect_ignore = [] if os.environ.get("RLMPC_PALLAS_ISOLATED") == "1" else ["test_admm_pallas.py"]


@pytest.fixture
def in_own_process():
    """run(target, **env) -> passed: pytest on `target` (a file or a node id) in a fresh process
    with the environment variables `env` added (XLA reads its flags, and a crash stays there);
    asserts that it exits 0 and that every test it ran passed, with its output when not."""
    import re
    import subprocess
    import sys

    def run(target: str, **env) -> int:
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               target], env={**os.environ, **env}, capture_output=True,
                              text=True, timeout=1500)
        tail = done.stdout[-4000:] + done.stderr[-3000:]
        assert done.returncode == 0, tail
        summary = re.search(r"^(\d+) passed(?:, [^\n]*)? in ", done.stdout, re.MULTILINE)
        assert summary and not re.search(r"\d+ (failed|skipped|error)", summary.group(0)), tail
        return int(summary.group(1))
    return run


# The quick tier (`pytest -m quick`, README.md): one small case of each layer, named here rather
# than marked in each file so that the tier reads in one place. Keys are the package's units (the
# layers of tests/test_layering.py); tests/test_quick_tier.py checks that every unit has a case
# here, that every case exists, and that each case's file imports its unit.
QUICK_TIER = {
    "qp": ("tests/test_qp.py::test_cold_float32_admm_matches_piqp",  # the ADMM against PIQP
           "tests/test_qp.py::test_piqp_known_solution"),
    "mpc": ("tests/test_mpc.py::test_condensed_prediction_matches_rollout",
            "tests/test_mpc.py::test_hover_forces_carry_the_weight"),
    "gait": ("tests/test_gait.py::test_trot_plan_by_hand",),
    "swing": ("tests/test_swing.py::test_swing_ends_and_apex",
              "tests/test_swing.py::test_foothold_at_rest_is_under_the_hip"),
    "kinematics": ("tests/test_kinematics.py::test_fk_and_jacobian_match_mujoco",),
    "rotations": ("tests/test_rotations.py::test_quat_to_rot_matches_mujoco_and_rpy_round_trips",),
    "robots": ("tests/test_robots.py::test_total_mass_matches_facts",),
    "scene": ("tests/test_scene.py::test_ground_height_of_a_flight_by_hand",),
    "controller": ("tests/test_controller.py::test_admm_backend_matches_piqp",),
    "estimator": ("tests/test_estimator.py::"
                  "test_the_flat_filter_is_refused_off_flat_ground_and_the_uneven_one_is_not",),
    "conditions": ("tests/test_conditions.py::test_draws_stay_inside_their_ranges",),
    "twin": ("tests/test_twin.py::test_sensor_delays_and_quantisation",
             "tests/test_twin.py::test_envelope_full_peak_at_stall_and_nothing_at_no_load_speed"),
    "envs": ("tests/test_envs.py::test_fall_terminates_with_penalty",  # MJX env steps
             "tests/test_envs.py::test_make_rejects_unknown_names"),
    "deploy": ("tests/test_deploy.py::test_summary_and_log_files",  # 0.6 s of the CPU loop
               "tests/test_deploy.py::test_policy_file_round_trip_and_rejection"),
    "plots": ("tests/test_deploy.py::test_summary_and_log_files",),
    "observation": ("tests/test_deploy.py::test_policy_file_round_trip_and_rejection",),
    "onboard": ("tests/test_onboard.py::"
                "test_the_mjx_env_and_the_cpu_loop_run_one_robot_step_on_the_default_isa",),
    "policy": ("tests/test_provenance.py::test_old_policy_files_load_with_unknown_provenance",
               "tests/test_deploy.py::test_policy_file_round_trip_and_rejection"),
    "evaluate": ("tests/test_evaluate.py::test_bad_arguments_give_one_line",),
    "experiments": ("tests/test_experiments.py::test_bad_arguments_give_one_line",
                    "tests/test_experiments.py::test_attitude_and_body_velocity_from_the_log",
                    "tests/test_stats.py::test_wilson_interval_against_known_values",
                    # every entry point's parser: capability, curves, notebooks, bench
                    "tests/test_readme.py::test_every_readme_command_is_known_and_parses"),
    "cli": ("tests/test_cli.py::test_every_rule_parses_its_text_to_the_typed_value",),
    "script_cli": ("tests/test_cli.py::test_a_scripts_flag_value_is_taken_checked_and_removed",),
    "train": ("tests/test_train.py::test_bad_config_is_rejected",
              "tests/test_train.py::test_training_presets_are_valid_configurations"),
    "ppo_loop": ("tests/test_train.py::test_training_loop_is_brax_ppo",),
    "export": ("tests/test_export.py::test_a_refused_policy_file_gets_the_loaders_one_line",),
    "bench": ("tests/test_closed_loop.py::test_shift_drops_the_first_step_and_repeats_the_last",
              "tests/test_readme.py::test_every_readme_command_is_known_and_parses"),
    "rlmpc_jax": ("tests/test_layering.py::test_no_module_imports_its_own_layer_or_a_higher_one",
                  "tests/test_citations.py::"
                  "test_no_file_cites_the_brief_or_a_path_outside_the_repository",
                  "tests/test_quick_tier.py::"
                  "test_every_unit_has_a_quick_case_that_exists_and_imports_it"),
}
QUICK_CASES = frozenset(case for cases in QUICK_TIER.values() for case in cases)


def quick_case(nodeid: str) -> str:
    """A test id without its parameters: 'tests/a.py::t[a1]' -> 'tests/a.py::t'."""
    return nodeid.split("[", 1)[0]


def pytest_configure(config):
    config.addinivalue_line("markers", "quick: the quick tier (tests/conftest.py QUICK_TIER)")


def pytest_collection_modifyitems(config, items):
    quick = pytest.mark.quick
    for item in items:
        if quick_case(item.nodeid) in QUICK_CASES:
            item.add_marker(quick)
    has_gpu = any(d.platform == "gpu" for d in jax.devices())
    if has_gpu:
        return
    skip = pytest.mark.skip(reason="needs a GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def constant_policy():
    """write(path, action): a policy file whose output is `action` (normalised, 'clip' output, unit
    bounds) for every observation, trained-for task running on A1 (flying trot)."""
    import numpy as np

    from rlmpc_jax import controller as ctl
    from rlmpc_jax import observation, policy

    def write(path, action):
        sizes = (observation.OBSERVATION_SIZE, 8, ctl.ACTION_SIZE)
        kernels = [np.zeros((a, b)) for a, b in zip(sizes[:-1], sizes[1:])]
        biases = [np.zeros(8), np.asarray(action, float)]
        bounds = np.ones(ctl.ACTION_SIZE)
        policy.save_npz(path, kernels, biases, np.zeros(observation.OBSERVATION_SIZE),
                        np.ones(observation.OBSERVATION_SIZE), -bounds, bounds, "running", "a1",
                        "flying_trot", output="clip")
    return write


@pytest.fixture
def mjx_trot():
    """run(estimator, seconds, **overrides) -> (vx, done, vel_err, obs) per policy step of the
    uncertainty task's MJX env trotting at a constant 1 m/s on flat ground with the zero action
    (no disturbance, payload or reset noise: run.kwargs; overrides: more EnvConfig fields), one
    jitted scan from PRNGKey(0): the trunk-frame forward speed, done, the estimate's velocity
    minus the true one (3,) and the observation."""
    import jax.numpy as jnp

    from rlmpc_jax import envs

    def run(estimator, seconds, **overrides):
        env = envs.make("uncertainty", estimator=estimator, **MJX_TROT, **overrides)

        def rollout(state, _):
            state = env.step(state, jnp.zeros(env.action_size))
            seen = env.estimate(state)
            return state, (state.metrics["vx"], state.done,
                           seen.vel - state.pipeline_state.qvel[:3], state.obs)

        steps = int(round(seconds / 0.03))
        scan = jax.jit(lambda key: jax.lax.scan(rollout, env.reset(key), None, length=steps)[1])
        return tuple(jax.device_get(scan(jax.random.PRNGKey(0))))

    run.kwargs = MJX_TROT
    return run


# The MJX trot of `mjx_trot`: a constant 1 m/s, nothing random.
MJX_TROT = dict(command_mode="constant", vx_range=(1.0, 1.0), vy_range=(0.0, 0.0),
                yaw_range=(0.0, 0.0), disturbances=False, payload_max_kg=0.0, reset_noise=0.0)
