"""What README.md promises, checked: every command its bash blocks show is known here, its
arguments parse with its entry point's own parser, the paths it reads are written by a line before
it or committed, the extras it names exist, and it runs, at small sizes where the README gives big
ones, either here or in the existing test named for it."""
import pathlib
import re
import shlex
import tomllib

import pytest

from rlmpc_jax import deploy, evaluate, export, train
from rlmpc_jax.bench import cli as bench_cli
from rlmpc_jax.bench import env as bench_env
from rlmpc_jax.bench import qp as bench_qp
from rlmpc_jax.experiments import capability, curves, notebooks
from rlmpc_jax.experiments import parse as experiments_parse

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _parse_notebooks(argv):
    return notebooks.cli.parse(argv, notebooks.NotebooksArgs)


# Each entry point's own parser: a renamed key or a value out of its range fails here.
PARSERS = {
    "rlmpc_jax.train": train.load_config,
    "rlmpc_jax.deploy": deploy.parse_args,
    "rlmpc_jax.evaluate": evaluate.parse_args,
    "rlmpc_jax.experiments": experiments_parse,
    "rlmpc_jax.experiments.capability": capability.parse,
    "rlmpc_jax.experiments.curves": curves.parse,
    "rlmpc_jax.experiments.notebooks": _parse_notebooks,
    "rlmpc_jax.bench.qp": bench_qp.parse,
    "rlmpc_jax.bench.env": lambda argv: bench_cli.parse(argv, bench_env.EnvBenchArgs,
                                                        messages=bench_env.MESSAGES),
    "rlmpc_jax.export": lambda argv: export.cli.parse(argv, export.ExportArgs),
}

# Where each command the README shows runs, by its module and first argument. "here": this file
# runs it at small sizes (SMALL); otherwise the test that runs the same entry point with the
# same keys at small sizes. ".ci/run": CI runs it as written.
RUNS = {
    ("python3", "-m venv"): ".ci/run",
    (".", ".venv/bin/activate"): ".ci/run",
    ("pip", "install"): ".ci/run",
    ("ruff", "check"): ".ci/run",
    ("python", "-m pytest"): ".ci/run",
    ("jupyter", "lab"): "tests/test_notebooks.py::test_notebook_executes_and_writes_figures",
    ("rlmpc_jax.train", "preset=smoke"): "tests/test_train.py::test_run_directory",
    ("rlmpc_jax.train", "task=stairs"): "tests/test_train.py::test_run_directory",
    ("rlmpc_jax.train", "resume=runs/stairs"):
        "tests/test_train.py::test_stop_and_resume_gives_the_uninterrupted_run",
    ("rlmpc_jax.deploy", "policy=runs/stairs/policy.npz"): "here",
    ("rlmpc_jax.deploy", "--help"): "tests/test_cli_help.py::test_every_entry_point_answers_help",
    ("rlmpc_jax.deploy", "policy=policies/a1_turning.npz"): "here",
    ("rlmpc_jax.evaluate", "policy=policies/a1_stairs.npz"):
        "tests/test_evaluate.py::test_case_with_baseline_runs_both_controllers_in_one_batch",
    ("rlmpc_jax.experiments", "all"): "tests/test_experiments.py::"
                                      "test_seeds_draw_their_conditions_and_jobs_do_not_change_the_rows",
    ("rlmpc_jax.experiments.capability", "runs/stairs"):
        "tests/test_train.py::test_capability_check_tells_the_running_policy_from_the_baseline",
    ("rlmpc_jax.experiments.curves", "all"):
        "tests/test_experiments.py::test_curve_success_tracks_the_command_within_ten_percent",
    ("rlmpc_jax.experiments.notebooks", "results=results/paper"):
        "tests/test_notebooks.py::test_notebook_executes_and_writes_figures",
    ("rlmpc_jax.bench.qp", ""): "here",
    ("rlmpc_jax.bench.env", ""): "here",
    ("rlmpc_jax.export", "policy=policies/a1_turning.npz"): "here",
}

# The sizes a command run here gets in place of the README's (the rest of its line is kept).
SMALL = {
    "rlmpc_jax.deploy": ["duration=0.3", "ramp_s=0.2", "progress=false"],
    "rlmpc_jax.bench.qp": ["batches=1", "repeats=1", "accuracy_qps=2", "input_sets=1",
                           "cholesky_batches=1", "solvers=inverse", "budget_s=60"],
    "rlmpc_jax.bench.env": ["envs=2", "steps=1", "repeats=1"],
    "rlmpc_jax.export": [],
}


def readme_commands() -> list[tuple[str, list[str]]]:
    """(module or program, argv) of each command in README.md's bash blocks, in order; `a && b`
    and `a; b` are two commands, comments and leading VAR=value assignments dropped."""
    text = README.read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            for part in re.split(r"&&|;", line):
                words = shlex.split(part)
                while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):
                    words = words[1:]
                if not words:
                    continue
                if words[0] in ("python", "python3") and words[1:2] == ["-m"]:
                    module = words[2]
                    if module.startswith("rlmpc_jax"):
                        commands.append((module, words[3:]))
                        continue
                    commands.append((words[0], ["-m " + module] + words[3:]))
                    continue
                commands.append((words[0], words[1:]))
    return commands


def _key(module: str, argv: list[str]) -> tuple[str, str]:
    return module, argv[0] if argv else ""


def test_every_readme_command_is_known_and_parses(tmp_path):
    commands = readme_commands()
    assert len(commands) >= 15
    for module, argv in commands:
        assert _key(module, argv) in RUNS, f"README.md: {module} {' '.join(argv)} is not in RUNS"
        if module not in PARSERS or argv == ["--help"]:
            continue
        if argv and argv[0].startswith("resume="):
            # A resume reads the run directory the line before trains: its keys are the run's.
            continue
        PARSERS[module](argv)  # raises on a bad key or value
    shown = {_key(m, a) for m, a in commands}
    assert set(RUNS) - shown == set(), "RUNS names commands the README no longer shows"


def test_the_tests_named_for_readme_commands_exist():
    for place in set(RUNS.values()) - {"here", ".ci/run"}:
        file, _, name = place.partition("::")
        source = (ROOT / file).read_text()
        assert re.search(rf"^def {name}\(", source, flags=re.M), place


def test_readme_commands_read_what_a_line_before_writes_or_a_committed_file():
    written = set()
    for module, argv in readme_commands():
        values = dict(a.split("=", 1) for a in argv if "=" in a)
        for key in ("policy", "resume", "results"):
            if key in values:
                path = values[key]
                assert (ROOT / path).exists() or any(path.startswith(w) for w in written), \
                    f"{module}: {key}={path} is neither committed nor written by a line before"
        if module == "rlmpc_jax.experiments.capability":
            assert argv[0] in written, f"capability reads {argv[0]}, which no line before trains"
        if module == "rlmpc_jax.train" and "out" in values:
            written.add(values["out"])


def test_the_extras_the_readme_names_exist():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    named = set(re.findall(r'\.\[(\w+)\]', README.read_text()))
    assert named and named <= set(extras), named - set(extras)
    assert any(dep.startswith("jupyterlab") for dep in extras["notebooks"])


@pytest.mark.parametrize("index", [i for i, (m, a) in enumerate(readme_commands())
                                   if RUNS.get(_key(m, a)) == "here"])
def test_readme_command_runs_at_small_sizes(index, tmp_path, monkeypatch):
    module, argv = readme_commands()[index]
    values = dict(a.split("=", 1) for a in argv if "=" in a)
    # runs/stairs/policy.npz is what the README's training writes; the committed stairs policy
    # stands for it here (the training itself runs in test_train.py).
    if values.get("policy", "").startswith("runs/"):
        values["policy"] = str(ROOT / "policies" / f"a1_{values['policy'].split('/')[1]}.npz")
    for item in SMALL[module]:
        key, value = item.split("=", 1)
        if key != "ramp_s" or key in values:
            values[key] = value
    monkeypatch.chdir(tmp_path)
    for key in ("out", "plot", "video"):
        if key in values:
            values[key] = str(tmp_path / pathlib.Path(values[key]).name)
    if module.startswith("rlmpc_jax.bench."):
        values["out"] = str(tmp_path)
    if "video" in values:
        pytest.skip("video=: an offscreen GL backend (MUJOCO_GL=egl), not on the CI machine")
    if values.get("policy", "").startswith("policies/"):
        values["policy"] = str(ROOT / values["policy"])
    small = [f"{k}={v}" for k, v in values.items()]
    main = {"rlmpc_jax.deploy": deploy.main, "rlmpc_jax.export": export.main,
            "rlmpc_jax.bench.qp": bench_qp.main, "rlmpc_jax.bench.env": bench_env.main}[module]
    assert main(small) == 0
    for key in ("out", "plot"):
        if key in values:
            assert any(pathlib.Path(values[key]).parent.iterdir())
