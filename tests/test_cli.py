"""The shared key=value parser (rlmpc_jax.cli) and deploy's two doors: the command line and the
DeployArgs dataclass give the same object and the same one-line message."""
import dataclasses

import pytest

from rlmpc_jax import cli, deploy, script_cli


@dataclasses.dataclass(frozen=True)
class Toy:
    speed: float = cli.arg(1.0, cli.Number(0.0, 2.0))
    count: int = cli.arg(3, cli.Number(1, 9, whole=True))
    mode: str = cli.arg("a", cli.Choice(("a", "b")))
    fast: bool = cli.arg(False, cli.Flag())
    at: tuple = cli.arg((0.0, 0.0, 0.0), cli.Vector(3, 1.0))
    sizes: tuple = cli.arg((1, 2), cli.Wholes(1, 100))
    out: str | None = cli.arg(None, cli.Path(".json"))
    pairs: tuple = ()  # a prefix group (set.<name>=), not a key
    words: tuple = ()  # positional words

    def __post_init__(self):
        cli.check_fields(self)


def test_every_rule_parses_its_text_to_the_typed_value():
    got = cli.parse(["speed=0.30", "count=4", "mode=b", "fast=true", "at=0.1,0,-1",
                     "sizes=5,7", "out=r.json", "set.k=v", "word"], Toy,
                    groups={"set.": cli.Group("pairs", lambda name, text: (name, text))},
                    positional=cli.Positional("words", lambda word: (word.upper(),)))
    assert got == Toy(speed=0.3, count=4, mode="b", fast=True, at=(0.1, 0.0, -1.0), sizes=(5, 7),
                      out="r.json", pairs=(("k", "v"),), words=("WORD",))
    assert got.speed == float("0.30") and type(got.count) is int and got.fast is True
    assert cli.parse([], Toy) == Toy()  # the defaults


@pytest.mark.parametrize("argv, kwargs, message", [
    (["speed=3"], dict(speed=3.0), None),  # the text differs ("3" / "3.0"), the rest does not
    (["speed=x"], dict(speed="x"), "speed='x' is not a number; allowed: 0.0 .. 2.0"),
    (["speed=nan"], dict(speed=float("nan")), "speed=nan outside the allowed range 0.0 .. 2.0"),
    (["count=2.5"], dict(count=2.5), "count='2.5' is not a whole number; allowed: 1 .. 9"),
    (["count=0"], dict(count=0), "count=0 outside the allowed range 1 .. 9"),
    (["mode=c"], dict(mode="c"), "mode='c' unknown; allowed: a, b"),
    (["fast=1"], dict(fast="1"), "fast='1' unknown; allowed: true, false"),
    (["at=2,0,0"], dict(at=(2, 0, 0)), "at='2,0,0' must be x,y,z in metres, each within ±1.0"),
    (["at=nan,0,0"], dict(at=(float("nan"), 0, 0)),
     "at='nan,0,0' must be x,y,z in metres, each within ±1.0"),
    (["at=0,inf,0"], dict(at=(0, float("inf"), 0)),
     "at='0,inf,0' must be x,y,z in metres, each within ±1.0"),
    (["sizes=1,0"], dict(sizes=(1, 0)), "sizes='1,0': 0 outside the allowed range 1 .. 100"),
    (["out=r.txt"], dict(out="r.txt"), "out: expected a .json file, got 'r.txt'"),
])
def test_the_command_line_and_the_dataclass_refuse_alike(argv, kwargs, message):
    with pytest.raises(ValueError) as from_text:
        cli.parse(argv, Toy)
    with pytest.raises(ValueError) as from_python:
        Toy(**kwargs)
    if message is None:
        assert str(from_text.value) == "speed=3 outside the allowed range 0.0 .. 2.0"
        assert str(from_python.value) == "speed=3.0 outside the allowed range 0.0 .. 2.0"
    else:
        assert str(from_text.value) == str(from_python.value) == message


def test_python_values_are_stored_in_their_normal_form():
    toy = Toy(speed=1, at=[0, 0.5, 0], sizes=[4])
    assert type(toy.speed) is float and toy.at == (0.0, 0.5, 0.0) and toy.sizes == (4,)
    assert Toy(out=None).out is None  # a None default accepts None
    with pytest.raises(ValueError, match="fast='1' unknown"):  # 1 is not a bool
        Toy(fast=1)


def test_the_parser_messages_name_the_argument_and_the_keys():
    with pytest.raises(ValueError, match="argument 'word' is not key=value; keys: speed, count"):
        cli.parse(["word"], Toy)
    with pytest.raises(ValueError, match=r"unknown argument 'size'; allowed: speed, count, mode"):
        cli.parse(["size=1"], Toy)
    messages = cli.Messages(unknown="bad {item!r}; allowed: {sorted_keys}", empty="bad {item!r}")
    with pytest.raises(ValueError, match=r"bad 'speed='$"):
        cli.parse(["speed="], Toy, messages)
    with pytest.raises(ValueError, match=r"bad 'x=1'; allowed: \['at', 'count', 'fast'"):
        cli.parse(["x=1"], Toy, messages)
    with pytest.raises(ValueError, match="sizes='1,x': 'x' is not a whole number; give e.g. "
                                         "sizes=8,9"):
        cli.parse(["sizes=1,x"], Toy, defaults={"sizes": (8, 9)})
    assert cli.parse([], Toy, defaults={"sizes": (8, 9)}).sizes == (8, 9)


# --- deploy: parse_args is the command line over DeployArgs --------------------------------------
def test_deploy_command_line_and_dataclass_give_the_same_args():
    argv = ["robot=go1", "gait=trot", "vx=0.30", "yaw_rate=7", "payload_kg=10.000",
            "payload_offset=0.1,0,0.05", "ground_from_stance_feet=true", "draw=payload", "seed=3",
            "twin=realistic", "twin.motor_strength=0.9", "twin.drive_train=false",
            "progress=false"]
    args = deploy.DeployArgs(robot="go1", gait="trot", vx=0.3, yaw_rate=7, payload_kg=10.0,
                             payload_offset=(0.1, 0, 0.05), ground_from_stance_feet=True,
                             draw="payload", seed=3, twin="realistic",
                             twin_set=(("motor_strength", 0.9), ("drive_train", False)),
                             progress=False)
    assert deploy.parse_args(argv) == args
    assert args.yaw_rate == 7.0 and type(args.yaw_rate) is float
    assert deploy.parse_args([]) == deploy.DeployArgs()


@pytest.mark.parametrize("argv, kwargs, message", [
    (["vx=9.0"], dict(vx=9.0), "vx=9.0 outside the allowed range -4.0 .. 4.0"),
    (["seed=1.5"], dict(seed=1.5), "seed='1.5' is not a whole number; allowed: 0 .. 2147483647"),
    (["robot=spot"], dict(robot="spot"), "robot='spot' unknown; allowed: a1, go1, aliengo"),
    (["payload_offset=1,2"], dict(payload_offset=(1.0, 2.0)),
     "payload_offset='1.0,2.0' must be x,y,z in metres, each within ±0.5"),
    (["progress=yes"], dict(progress="yes"), "progress='yes' unknown; allowed: true, false"),
    (["log=x.json"], dict(log="x.json"), "log: expected a .npz file, got 'x.json'"),
    (["policy=w.pt"], dict(policy="w.pt"),
     "policy='w.pt'; allowed: none or a .npz file exported by rlmpc_jax.train"),
    (["draw=turning", "friction=0.3"], dict(draw="turning", friction=0.3),
     "friction=0.3 with draw=turning: the draw sets the friction; allowed: one of the two"),
    (["estimator=kalman", "terrain=stairs"], dict(estimator="kalman", terrain="stairs"),
     "estimator=kalman on terrain 'stairs'"),
    (["twin.motor_strength=5"], dict(twin_set=(("motor_strength", 5.0),)),
     "twin.motor_strength=5.0 outside the allowed range [0.1, 2]"),
    (["twin.speed=1"], dict(twin_set=(("speed", 1.0),)), "twin.speed unknown; allowed: twin."),
    (None, dict(twin_set=("motor_strength", 0.9)), "twin_set=('motor_strength', 0.9); allowed: "
     "(field, value) pairs"),
])
def test_deploy_refuses_a_bad_value_alike_from_text_and_from_python(argv, kwargs, message):
    with pytest.raises(ValueError) as from_python:
        deploy.DeployArgs(**kwargs)
    if argv is not None:  # None: a Python value only
        with pytest.raises(ValueError) as from_text:
            deploy.parse_args(argv)
        if argv == ["payload_offset=1,2"]:  # the command line quotes its own text
            assert str(from_text.value) == message.replace("1.0,2.0", "1,2")
        else:
            assert str(from_text.value) == str(from_python.value)
    assert str(from_python.value).startswith(message) and "\n" not in str(from_python.value)


def test_deploy_command_line_of_args_gives_them_back():
    args = deploy.DeployArgs(robot="go1", vx=0.1 + 0.2, payload_offset=(0.1, 0, 0.05), seed=7,
                             ground_from_stance_feet=True, progress=False, twin="realistic",
                             twin_set=(("motor_strength", 0.85), ("drive_train", False),
                                       ("com_shift", (0.01, 0.0, 0.0))))
    argv = deploy.command_line(args)
    assert argv == ["robot=go1", "vx=0.30000000000000004", "ground_from_stance_feet=true",
                    "payload_offset=0.1,0.0,0.05", "seed=7", "twin=realistic", "progress=false",
                    "twin.motor_strength=0.85", "twin.drive_train=false",
                    "twin.com_shift=0.01,0.0,0.0"]
    assert deploy.parse_args(argv) == args
    assert deploy.command_line(deploy.DeployArgs()) == []


def test_deploy_keys_are_the_dataclass_fields():
    keys = [f.name for f in dataclasses.fields(deploy.DeployArgs) if f.name != "twin_set"]
    assert list(deploy.ARG_RULES) == keys
    with pytest.raises(ValueError, match="friction=0.8 with draw=turning"):  # given, at its default
        deploy.parse_args(["draw=turning", "friction=0.8"])
    assert deploy.DeployArgs(draw="turning").friction == deploy.DEFAULT_FRICTION


def test_every_console_script_is_a_main_of_argv(monkeypatch, capsys):
    import importlib
    import inspect
    import pathlib
    import tomllib

    root = pathlib.Path(__file__).resolve().parents[1]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert {"rlmpc-train", "rlmpc-deploy", "rlmpc-evaluate", "rlmpc-experiments"} <= set(scripts)
    for target in scripts.values():
        module, name = target.split(":")
        main = getattr(importlib.import_module(module), name)
        assert inspect.signature(main).parameters["argv"].default is None, target
    # As a console script runs it: main() reads sys.argv.
    monkeypatch.setattr("sys.argv", ["rlmpc-deploy", "vx=9"])
    assert deploy.main() == 2
    assert "vx=9 outside the allowed range" in capsys.readouterr().err


def test_a_scripts_flag_value_is_taken_checked_and_removed():
    """script_cli.take_option (tools' `--repeats N`): the value by its rule and argv without the
    pair; the default where the flag is absent; one line for a missing or refused value."""
    whole = cli.Number(1, 100, whole=True)
    take = script_cli.take_option
    assert take(["a", "--repeats", "5", "b"], "--repeats", whole, 3) == (5, ["a", "b"])
    assert take(["a", "b"], "--repeats", whole, 3) == (3, ["a", "b"])
    with pytest.raises(ValueError, match=r"^--repeats takes a value: whole number in 1 \.\. 100$"):
        take(["a", "--repeats"], "--repeats", whole, 3)
    with pytest.raises(ValueError, match=r"^--repeats=0 outside the allowed range 1 \.\. 100$"):
        take(["--repeats", "0"], "--repeats", whole, 3)
