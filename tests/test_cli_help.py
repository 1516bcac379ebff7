"""Every entry point answers --help and -h (exit 0, a `usage:` first line) with a text that lists
exactly the keys its parser accepts, derived here from the config dataclasses and groups."""
import dataclasses
import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import pytest

from rlmpc_jax import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _load_cli_docs():
    spec = importlib.util.spec_from_file_location("cli_docs", ROOT / "tools" / "cli_docs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("cli_docs", module)
    spec.loader.exec_module(sys.modules["cli_docs"])
    return sys.modules["cli_docs"]


CLI_DOCS = _load_cli_docs()
ENTRY_POINTS = CLI_DOCS.entry_points()


def _names(config, skip=()) -> list[str]:
    return [f.name for f in dataclasses.fields(config) if f.name not in skip]


def _env_fields() -> list[str]:
    """The env.<field> names envs.make accepts (TaskConfig, the controller aliases, EnvConfig)."""
    from rlmpc_jax import envs
    from rlmpc_jax.envs.tasks import CONTROLLER_ALIASES

    return _names(envs.TaskConfig) + list(CONTROLLER_ALIASES) + _names(envs.EnvConfig)


def _accepted(entry: str) -> list[str] | None:
    """The keys (prefixed group keys, positional words) the entry point's parser accepts; None
    for a script without a key=value schema."""
    import importlib

    if entry == "rlmpc_jax.train":
        from rlmpc_jax import train

        return (_names(train.TrainConfig, ("ppo", "env"))
                + ["ppo." + n for n in _names(train.PPOConfig)]
                + ["env." + n for n in _env_fields()])
    if entry == "rlmpc_jax.deploy":
        from rlmpc_jax import deploy, twin

        return list(cli.rules(deploy.DeployArgs)) + [
            "twin." + n for n in _names(twin.TwinConfig, ("name",))]
    if entry == "rlmpc_jax.evaluate":
        from rlmpc_jax import evaluate

        return list(cli.rules(evaluate.EvalArgs)) + ["env." + n for n in _env_fields()]
    if entry == "rlmpc_jax.experiments":
        from rlmpc_jax import experiments

        return (list(cli.rules(experiments.ExperimentArgs))
                + ["draw." + n for n in experiments.RANGE_FIELDS]
                + list(experiments.SCENARIO_NAMES) + ["all"])
    if entry == "rlmpc_jax.experiments.curves":
        from rlmpc_jax.experiments import curves

        return list(cli.rules(curves.CurvesArgs)) + list(curves.CURVES) + ["all"]
    configs = {"rlmpc_jax.experiments.capability": "CapabilityArgs",
               "rlmpc_jax.experiments.notebooks": "NotebooksArgs",
               "rlmpc_jax.bench.qp": "QPBenchArgs", "rlmpc_jax.bench.env": "EnvBenchArgs",
               "rlmpc_jax.bench.closed_loop": "ClosedLoopArgs", "tools/field_contacts.py": "Args",
               "rlmpc_jax.export": "ExportArgs"}
    if entry not in configs:
        return None
    module = (sys.modules[pathlib.Path(entry).stem] if entry.endswith(".py")
              else importlib.import_module(entry))
    return list(cli.rules(getattr(module, configs[entry])))


def _help(entry: str, flag: str, capsys) -> str:
    main = CLI_DOCS.main_of(entry)
    capsys.readouterr()
    with pytest.raises(SystemExit) as end:
        main([flag])
    assert end.value.code == 0
    return capsys.readouterr().out


def _listed(text: str) -> set[str]:
    """The key rows of a help text (`  <name>  <kind>`) and the positional words."""
    rows = {m.group(1) for m in re.finditer(r"^  (\S+) ", text, re.M)} - {"one"}
    words = re.search(r"^  one or more of (.*)$", text, re.M)
    return rows | (set(words.group(1).split(", ")) if words else set())


@pytest.mark.parametrize("flag", ["--help", "-h"])
@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_every_entry_point_answers_help(entry, flag, capsys):
    text = _help(entry, flag, capsys)
    first = text.splitlines()[0]
    assert first.startswith("usage: python ")
    assert first.split()[1:3] in (["python", "-m"], ["python", entry])
    accepted = _accepted(entry)
    if accepted is not None:  # one source: listed if and only if accepted
        assert first.startswith(f"usage: {CLI_DOCS.command_of(entry)} ")
        assert _listed(text) == set(accepted), entry


@pytest.mark.parametrize("entry", ["rlmpc_jax.experiments", "rlmpc_jax.experiments.curves"])
def test_the_word_help_with_positional_names(entry, capsys):
    assert _help(entry, "help", capsys).startswith(f"usage: python -m {entry} ")


def test_help_comes_before_any_check(capsys):
    from rlmpc_jax import deploy
    from rlmpc_jax.experiments import capability

    with pytest.raises(SystemExit) as end:
        deploy.parse_args(["vx=99", "--help", "nonsense"])
    assert end.value.code == 0 and capsys.readouterr().out.startswith("usage: ")
    with pytest.raises(SystemExit) as end:  # not taken for the run folder
        capability.parse(["--help"])
    assert end.value.code == 0 and "<run dir>" in capsys.readouterr().out.splitlines()[0]


def test_a_listed_key_is_accepted_at_its_listed_default():
    from rlmpc_jax import deploy, experiments

    listed = [k for k in cli.keys(deploy.DeployArgs) if k.default]
    assert len(listed) > 20 and all(k.help for k in cli.keys(deploy.DeployArgs))
    for key in listed:
        assert deploy.parse_args([f"{key.name}={key.default}"]) == deploy.DeployArgs(), key
    for key in (k for k in cli.keys(experiments.ExperimentArgs) if k.default):
        args = experiments.parse(["turning", f"{key.name}={key.default}"])
        assert args == experiments.ExperimentArgs(names=("turning",)), key


def test_rules_describe_what_they_allow():
    assert cli.Number(0, 4).describe() == "number in 0 .. 4"
    assert cli.Number(1, 10, whole=True).describe() == "whole number in 1 .. 10"
    assert cli.Number(0, 420, lo_open=True).describe() == "number in > 0 .. 420"
    assert cli.Choice(("trot", "stand")).describe() == "one of trot, stand"
    assert cli.Flag().describe() == "true|false"
    assert cli.Vector(3, 0.5).describe() == "x,y,z, each within ±0.5"
    assert cli.Wholes(1, 9).describe() == "comma-separated whole numbers, each in 1 .. 9"
    assert cli.Path(".json", output=True).describe() == "a .json file (written)"
    assert cli.Text(about="none or a .npz file").describe() == "none or a .npz file"


def test_docs_cli_md_is_the_generated_text():
    assert (ROOT / "docs" / "cli.md").read_text() == CLI_DOCS.document(), (
        "docs/cli.md is stale: run python tools/cli_docs.py")


def test_help_as_a_command():
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-m", "rlmpc_jax.experiments.capability", "--help"],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: python -m rlmpc_jax.experiments.capability <run dir> ")
