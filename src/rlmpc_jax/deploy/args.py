"""The CPU loop's arguments: DeployArgs (every key, its rule and meaning), the command profile
(commands=), the twin's keys, and parse_args."""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from rlmpc_jax import cli, robots, scene
from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import estimator as est
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import twin as twin_lib

QP_BACKENDS = ("piqp", "admm")
DEFAULT_SWING_HEIGHT = 0.08  # m, every task's (envs/tasks.py) and the CPU loop's without a policy


DEFAULT_FRICTION = 0.8  # the scene's ground friction without a draw


def _policy(name: str, text: str) -> None:
    if text != "none" and not text.endswith(".npz"):
        raise ValueError(f"policy={text!r}; allowed: none or a .npz file exported by "
                         "rlmpc_jax.train")


@dataclasses.dataclass(frozen=True)
class DeployArgs:
    """One deployment (`run`): every command-line key of `python -m rlmpc_jax.deploy` is a field,
    with the same default and the same check (`rlmpc_jax.cli` rules): a bad value raises the
    same one-line ValueError whether it comes from the command line or from Python. SI units
    (m, s, m/s, rad/s, kg)."""

    robot: str = cli.arg("a1", cli.Choice(robots.ROBOT_NAMES),
                         help="the robot model")
    policy: str = cli.arg("none", cli.Text(_policy, about="none or a .npz file"),
                          help="the residual policy exported by rlmpc_jax.train (none: the plain"
                               " MPC)")
    gait: str | None = cli.arg(None, cli.Choice(gait_lib.GAIT_NAMES),
                               help="the gait (unset: the policy's own; trot with policy=none)")
    vx: float = cli.arg(0.0, cli.Number(-4.0, 4.0),
                        help="forward speed command (m/s, heading frame)")
    vy: float = cli.arg(0.0, cli.Number(-2.0, 2.0),
                        help="sideways speed command (m/s)")
    yaw_rate: float = cli.arg(0.0, cli.Number(-10.0, 10.0),
                              help="yaw-rate command (rad/s)")
    ramp_s: float = cli.arg(1.0, cli.Number(0.0, 120.0),
                            help="time over which the commands ramp up from zero (s)")
    yaw_start_s: float = cli.arg(0.0, cli.Number(0.0, 3600.0),
                                 help="time the yaw-rate command starts (s; 0: with the speed"
                                      " ramp)")
    commands: str | None = cli.arg(None, cli.Path(".csv"),
                                   help="a command profile CSV t,vx,vy,yaw_rate instead of"
                                        " vx/vy/yaw_rate and their ramp")
    duration: float = cli.arg(10.0, cli.Number(0.03, 3600.0),
                              help="simulated time (s)")
    height: float | None = cli.arg(None, cli.Number(0.15, 0.6),
                                   help="trunk height command (m; unset: the robot's nominal)")
    swing_height: float | None = cli.arg(None, cli.Number(0.0, 0.3),
                                         help="swing foot apex height (m; unset: the policy's own,"
                                              " 0.08 without one)")
    ground_from_stance_feet: bool = cli.arg(False, cli.Flag(),
                                            help="blind terrain following: the ground height from"
                                                 " the stance feet")
    payload_kg: float = cli.arg(0.0, cli.Number(0.0, 30.0),
                                help="payload mass welded to the trunk in the simulation only (kg)")
    payload_offset: tuple[float, float, float] = cli.arg((0.0, 0.0, 0.0), cli.Vector(3, 0.5),
                                                         help="the payload's offset from the trunk"
                                                              " origin (m, trunk frame)")
    terrain: str = cli.arg("flat", cli.Choice(scene.TERRAIN_KINDS),
                           help="the ground (stairs: step_height, step_length, num_steps)")
    step_height: float = cli.arg(0.13, cli.Number(0.0, 0.3),
                                 help="stairs: riser height (m)")
    step_length: float = cli.arg(0.3, cli.Number(0.15, 0.6),
                                 help="stairs: tread length (m)")
    num_steps: int = cli.arg(4, cli.Number(1, 10, whole=True),
                             help="stairs: steps up (and as many down)")
    friction: float = cli.arg(DEFAULT_FRICTION, cli.Number(0.05, 3.0),
                              help="ground friction coefficient (a draw sets its own)")
    seed: int = cli.arg(0, cli.Number(0, 2**31 - 1, whole=True),
                        help="seed of the run's noise and, with draw=, of its randomised"
                             " conditions")
    draw: str = cli.arg("none", cli.Choice(("none",) + cond_lib.SCENARIO_NAMES),
                        help="the scenario whose randomised conditions (friction, start pose,"
                             " pushes) seed draws")
    estimator: str = cli.arg("truth", cli.Choice(est.ESTIMATORS),
                             help="the state the controller runs on: the true state or a filter's"
                                  " estimate")
    qp: str = cli.arg("piqp", cli.Choice(QP_BACKENDS),
                      help="the MPC's QP solver: PIQP, or the ADMM of training")
    twin: str = cli.arg("ideal", cli.Choice(twin_lib.TWINS),
                        help="the plant: the ideal robot, or the realistic twin (motor limits,"
                             " delays, biases)")
    # (field, value) pairs (twin.<field>=<value> on the command line): the twin's values changed
    # (e.g. one MJX randomisation draw).
    twin_set: tuple = ()
    out: str | None = cli.arg(None, cli.Path(".json", output=True),
                              help="write the run's summary here")
    log: str | None = cli.arg(None, cli.Path(".npz", output=True),
                              help="write the time series here")
    video: str | None = cli.arg(None, cli.Path(".mp4", output=True),
                                help="render a video of the run here")
    plot: str | None = cli.arg(None, cli.Path(".png", output=True),
                               help="draw the run's figure here (velocities, height, attitude, "
                                    "foot forces, action, MPC time; needs matplotlib)")
    progress: bool = cli.arg(True, cli.Flag(),
                             help="show the progress bar on stderr")

    def __post_init__(self):
        cli.check_fields(self)
        pairs = self.twin_set
        if not (isinstance(pairs, (tuple, list))
                and all(isinstance(p, (tuple, list)) and len(p) == 2 for p in pairs)):
            raise ValueError(f"twin_set={pairs!r}; allowed: (field, value) pairs, e.g. "
                             "(('motor_strength', 0.9),)")
        object.__setattr__(self, "twin_set", tuple(tuple(p) for p in pairs))
        for field, _ in self.twin_set:
            _twin_field(field)
        run_twin(self)  # a twin.<field>= value out of its range: its one-line message now
        if self.draw != "none" and self.friction != DEFAULT_FRICTION:
            _friction_with_draw(self.friction, self.draw)
        est.require_terrain(self.estimator, self.terrain, f"estimator={self.estimator}")



COMMAND_MODULE = "rlmpc_jax.deploy"  # what --help names (cli.program)


def _friction_with_draw(friction, draw):
    raise ValueError(f"friction={friction} with draw={draw}: the draw sets the friction; allowed: "
                     "one of the two")


ARG_RULES = cli.rules(DeployArgs)  # the command-line keys and their checks
MESSAGES = cli.Messages(
    not_pair="argument {item!r} is not key=value; keys: {keys}",
    unknown="unknown argument {key!r}; allowed: {keys}, twin.<field>")


COMMAND_COLUMNS = ("t", "vx", "vy", "yaw_rate")


def load_command_profile(path) -> tuple[np.ndarray, np.ndarray]:
    """A command profile CSV (header t,vx,vy,yaw_rate; t in s, increasing, from 0) ->
    (times (n,), commands (n, 3)). Each row's command holds until the next row's t (as the MJX
    environment holds its command for a policy step). Bad files raise ValueError naming the
    fault."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"commands={str(path)!r} does not exist")
    try:  # read once: the whole file is text, or the error comes here, before the run
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"commands={str(path)!r}: not a text CSV file (byte "
                         f"{err.object[err.start]:#04x} is not UTF-8); "
                         f"expected the header {','.join(COMMAND_COLUMNS)!r} and rows of "
                         f"numbers") from None
    header = [h.strip() for h in (lines[0][:4096] if lines else "").split(",")]
    if tuple(header) != COMMAND_COLUMNS:
        raise ValueError(f"commands={str(path)!r}: header {','.join(header)!r}; expected "
                         f"{','.join(COMMAND_COLUMNS)!r}")
    try:
        rows = np.atleast_2d(np.loadtxt(lines[1:], delimiter=",", dtype=np.float64))
    except ValueError as err:
        raise ValueError(f"commands={str(path)!r}: {err}") from None
    if rows.shape[0] == 0 or rows.shape[1] != 4 or not np.all(np.isfinite(rows)):
        raise ValueError(f"commands={str(path)!r}: need at least one row of 4 finite numbers")
    times, commands = rows[:, 0], rows[:, 1:]
    if times[0] != 0.0 or np.any(np.diff(times) <= 0):
        raise ValueError(f"commands={str(path)!r}: t must start at 0 and increase")
    for j, key in enumerate(("vx", "vy", "yaw_rate")):
        for value in commands[:, j]:  # the same ranges as the constant commands
            ARG_RULES[key].check(key, float(value))
    return times, commands


def command_at(profile, t: float) -> np.ndarray:
    """(vx, vy, yaw_rate) of a command profile at time t (zero-order hold)."""
    times, commands = profile
    return commands[max(0, int(np.searchsorted(times, t, side="right")) - 1)]


def parse_args(argv) -> DeployArgs:
    """key=value arguments (`python -m rlmpc_jax.deploy`) -> DeployArgs; raises ValueError with
    a one-line message (the same as DeployArgs(...) gives for the same value)."""
    values = cli.parse_values(argv, DeployArgs, MESSAGES, GROUPS)
    args = DeployArgs(**values)
    if args.draw != "none" and "friction" in values:  # given, even at its default
        _friction_with_draw(values["friction"], args.draw)
    return args


def command_line(args: DeployArgs) -> list[str]:
    """The key=value arguments of `args`: its fields off their defaults, in field order, then its
    twin.<field>= values; parse_args(command_line(args)) == args."""
    items = [f"{name}={cli.format_value(getattr(args, name))}" for name in ARG_RULES
             if getattr(args, name) != getattr(DeployArgs, name)]
    return items + [f"twin.{field}={cli.format_value(value)}" for field, value in args.twin_set]


def twin_keys() -> list:
    """The twin.<field>= keys (--help): TwinConfig's fields but its name."""
    return [k for k in cli.keys(twin_lib.TwinConfig) if k.name != "name"]


def _twin_field(field: str):
    """The TwinConfig field `field` (not its name); else a one-line ValueError."""
    fields = {f.name: f for f in dataclasses.fields(twin_lib.TwinConfig) if f.name != "name"}
    if field not in fields:
        raise ValueError(f"twin.{field} unknown; allowed: {', '.join('twin.' + n for n in fields)}")
    return fields[field]


def _twin_value(field: str, text: str):
    """(field, value) of a twin.<field>=<text> argument, typed as the TwinConfig field."""
    _twin_field(field)
    default = getattr(twin_lib.TwinConfig(), field)
    try:
        if isinstance(default, bool):
            if text not in ("true", "false"):
                raise ValueError
            return field, text == "true"
        if isinstance(default, int):
            return field, int(text)
        if isinstance(default, float):
            return field, float(text)
        if isinstance(default, tuple):
            return field, tuple(float(v) for v in text.split(","))
        return field, text
    except ValueError:
        kinds = {bool: "true or false", int: "a whole number", float: "a number",
                 tuple: "comma-separated numbers", str: "text"}
        raise ValueError(f"twin.{field}={text!r} must be {kinds[type(default)]}") from None


GROUPS = {"twin.": cli.Group("twin_set", _twin_value, twin_keys,
                             "a value of the twin= plant changed (e.g. one MJX draw)")}


def run_twin(args: DeployArgs) -> twin_lib.TwinConfig:
    """The TwinConfig of a run: twin=<name>'s, with the twin.<field>= values of the command line
    (ValueError with one line when one is out of its range)."""
    twin = twin_lib.get(args.twin)
    if args.twin_set:
        twin = dataclasses.replace(twin, name=f"{args.twin}+", **dict(args.twin_set))
    return twin
