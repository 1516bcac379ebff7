"""Exported policies: a `.npz` file and a numpy-only loader for the CPU loop.

File keys:
  layer_<i>_kernel (in, out), layer_<i>_bias (out,)   the MLP of the policy mean, i = 0..L-1
  activation      "tanh" (hidden layers)
  output          "clip" (the mean, clipped to [-1, 1]) or "tanh" (squashed); absent means "tanh"
  obs_mean, obs_std (OBSERVATION_SIZE,)               observation normaliser
  action_low, action_high (18,)                       physical bounds of Δα, Δa, Δq
  obs_layout      observation.layout_description() of the code that trained it
  task, robot, gait, config_hash, version             provenance (strings)
  train_steps     env steps the policy was trained for (int; -1 or absent: unknown)
  ground_from_stance_feet   the controller it was trained with followed the ground from its
                  stance feet (ControllerConfig.ground_from_stance_feet; absent: False); the
                  evaluation and the CPU loop run the policy with the same controller
  swing_height    the training controller's swing apex (m; absent: unknown, deploy uses 0.08)
  twin            the plant it was trained on (rlmpc_jax.twin: "ideal" or "realistic"; absent:
                  "ideal", every policy trained before the twin)
  controller_fingerprint  `controller_fingerprint()` of the code that trained it (16 hex digits;
                  absent: None, every policy exported before it; `controller_mismatch` says so)
  estimator       what the training controller and policy saw (envs.EnvConfig.estimator:
                  "truth", "kalman", "kalman_uneven"; absent: "unknown")
  randomization   the training's domain randomisation, JSON of twin.RandomizeConfig ("enabled"
                  and the ranges; absent: "unknown")
  git_revision    the code's git revision: short sha, "+dirty" when tracked files differed from
                  it, "unknown" without git (absent: "unknown")
  card            the device that trained it (jax device_kind, e.g. "NVIDIA H100 80GB HBM3",
                  "cpu"; absent: "unknown")
  init_policy     the policy file its training started from ("<path> sha256=<16 hex>", the
                  path as given to train's init_policy= and the first 16 hex digits of that
                  file's SHA-256; absent: trained from scratch)
train.export_policy writes them all (`export_provenance`); the per-epoch exports are its copies.
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import zipfile

import numpy as np

from rlmpc_jax import __version__, files, observation
from rlmpc_jax.controller import ACTION_SIZE, MPC_ADMM, Action

REQUIRED_KEYS = ("activation", "obs_mean", "obs_std", "action_low", "action_high", "obs_layout",
                 "task", "robot", "gait", "config_hash", "version")


OUTPUTS = ("tanh", "clip")
# The provenance a policy file may carry beyond the layout (strings; see the module docstring).
PROVENANCE_KEYS = ("controller_fingerprint", "estimator", "randomization", "git_revision", "card")
# The largest |bound| a policy file may give each action group (Δα rad/s², Δa m/s², Δq rad):
# beyond these the MPC's reference or the swing targets leave what the robots can do.
BOUND_LIMITS = (("Δα", slice(0, 3), 100.0), ("Δa", slice(3, 6), 50.0), ("Δq", slice(6, 18), 1.0))


class PolicyFileError(ValueError):
    """An exported policy file does not match what this code expects."""


@dataclasses.dataclass(frozen=True)
class NumpyPolicy:
    """obs (OBSERVATION_SIZE,) -> normalised action (18,) in [-1, 1], numpy only."""

    kernels: tuple
    biases: tuple
    obs_mean: np.ndarray
    obs_std: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    task: str
    robot: str
    gait: str
    output: str = "tanh"
    train_steps: int = -1
    ground_from_stance_feet: bool = False
    twin: str = "ideal"
    swing_height: float | None = None
    controller_fingerprint: str | None = None
    estimator: str = "unknown"
    randomization: str = "unknown"
    git_revision: str = "unknown"
    card: str = "unknown"

    def __call__(self, obs) -> np.ndarray:
        return self.forward(np.asarray(obs, np.float64))

    def forward(self, obs, xp=np):
        """obs (..., OBSERVATION_SIZE) -> normalised action (..., 18); xp is numpy or jax.numpy
        (with jax.numpy the function is jittable and batched; weights become float32 constants)."""
        # Brax's running_statistics.normalize, unclipped (PPO trains with it so).
        x = (obs - self.obs_mean) / self.obs_std
        for i, (w, b) in enumerate(zip(self.kernels, self.biases)):
            x = x @ w + b
            if i < len(self.kernels) - 1:
                x = xp.tanh(x)
        return xp.tanh(x) if self.output == "tanh" else xp.clip(x, -1.0, 1.0)

    def to_physical(self, normalised) -> Action:
        """[-1, 1]^18 -> Action in the task's bounds (linear map)."""
        a = np.clip(np.asarray(normalised, np.float64), -1.0, 1.0)
        phys = self.action_low + 0.5 * (a + 1.0) * (self.action_high - self.action_low)
        return Action(phys[0:3].astype(np.float32), phys[3:6].astype(np.float32),
                      phys[6:18].astype(np.float32))


def save_npz(path, kernels, biases, obs_mean, obs_std, action_low, action_high, task, robot, gait,
             config_hash: str = "", output: str = "tanh", train_steps: int = -1,
             ground_from_stance_feet: bool = False, twin: str = "ideal",
             swing_height: float | None = None, init_policy: str = "", **provenance) -> None:
    """Write a policy file (see module docstring); train_steps: env steps trained (-1: unknown);
    ground_from_stance_feet: the training controller's ground mode; twin: the training plant;
    swing_height: the training controller's swing apex (m; None: not recorded); init_policy:
    the policy file the training started from ("": from scratch, no key written); provenance: the
    PROVENANCE_KEYS as strings (`export_provenance`; a key not given or None is not written). The
    file is written beside `path` and renamed into place, so that a run stopped mid-write leaves
    the previous file whole."""
    unknown = sorted(set(provenance) - set(PROVENANCE_KEYS))
    if unknown:
        raise PolicyFileError(f"save_npz: unknown provenance keys {unknown}; allowed: "
                              f"{', '.join(PROVENANCE_KEYS)}")
    if output not in OUTPUTS:
        raise PolicyFileError(f"output={output!r}; allowed: {', '.join(OUTPUTS)}")
    arrays = {}
    for i, (w, b) in enumerate(zip(kernels, biases)):
        arrays[f"layer_{i}_kernel"] = np.asarray(w, np.float32)
        arrays[f"layer_{i}_bias"] = np.asarray(b, np.float32)
    fields = dict(activation="tanh", obs_mean=np.asarray(obs_mean, np.float32),
                  obs_std=np.asarray(obs_std, np.float32),
                  action_low=np.asarray(action_low, np.float32),
                  action_high=np.asarray(action_high, np.float32),
                  obs_layout=observation.layout_description(), task=task, robot=robot, gait=gait,
                  config_hash=config_hash, version=__version__, output=output,
                  train_steps=np.int64(train_steps),
                  ground_from_stance_feet=np.bool_(ground_from_stance_feet), twin=twin,
                  **({} if swing_height is None else {"swing_height": np.float64(swing_height)}),
                  **{k: str(v) for k, v in provenance.items() if v is not None},
                  **({"init_policy": init_policy} if init_policy else {}),
                  **arrays)
    files.write_npz(path, **fields)


def load_npz(path) -> NumpyPolicy:
    """Load and validate a policy file; a mismatch raises PolicyFileError naming it."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise PolicyFileError(f"policy file {str(path)!r} does not exist")
    with open(path, "rb") as f:
        head = f.read(4)
    if not head:
        raise PolicyFileError(f"{path}: the file is empty (0 bytes); re-export the policy")
    if head != b"PK\x03\x04":
        raise PolicyFileError(f"{path}: not a .npz archive (it starts with {head!r}, not a zip "
                              "header); policy files come from train's export")
    try:
        data = np.load(path, allow_pickle=False)
        try:
            return _validated(path, data)
        finally:
            data.close()
    except (zipfile.BadZipFile, OSError, EOFError, KeyError, ValueError) as err:
        if isinstance(err, PolicyFileError):
            raise
        raise PolicyFileError(f"{path}: damaged .npz archive ({type(err).__name__}: {err}); "
                              "re-export the policy") from None


def _validated(path: pathlib.Path, data) -> NumpyPolicy:
    """The NumpyPolicy of an open .npz, every array checked (shapes, finite, bounds)."""
    files = set(data.files)
    missing = [k for k in REQUIRED_KEYS if k not in files]
    if missing:
        raise PolicyFileError(f"{path}: missing keys {missing}")
    layout = str(data["obs_layout"])
    if layout != observation.layout_description():
        raise PolicyFileError(f"{path}: observation layout {layout!r} differs from this code's "
                              f"{observation.layout_description()!r}")
    if str(data["activation"]) != "tanh":
        raise PolicyFileError(f"{path}: activation {str(data['activation'])!r}; supported: tanh")
    output = str(data["output"]) if "output" in files else "tanh"
    if output not in OUTPUTS:
        raise PolicyFileError(f"{path}: output {output!r}; supported: {', '.join(OUTPUTS)}")
    kernels, biases = [], []
    i = 0
    while f"layer_{i}_kernel" in files:
        kernels.append(np.asarray(data[f"layer_{i}_kernel"], np.float64))
        biases.append(np.asarray(data[f"layer_{i}_bias"], np.float64))
        i += 1
    if not kernels:
        raise PolicyFileError(f"{path}: no layer_0_kernel")
    expected_in = observation.OBSERVATION_SIZE
    for j, (w, b) in enumerate(zip(kernels, biases)):
        if w.ndim != 2 or w.shape[0] != expected_in or b.shape != (w.shape[1],):
            raise PolicyFileError(f"{path}: layer_{j}_kernel has shape {w.shape} and bias "
                                  f"{b.shape}; expected ({expected_in}, k) and (k,)")
        expected_in = w.shape[1]
    if expected_in != ACTION_SIZE:
        raise PolicyFileError(f"{path}: last layer has {expected_in} outputs; "
                              f"expected {ACTION_SIZE}")
    shapes = {"obs_mean": (observation.OBSERVATION_SIZE,),
              "obs_std": (observation.OBSERVATION_SIZE,),
              "action_low": (ACTION_SIZE,), "action_high": (ACTION_SIZE,)}
    arrays = {}
    for key, shape in shapes.items():
        arrays[key] = np.asarray(data[key], np.float64)
        if arrays[key].shape != shape:
            raise PolicyFileError(f"{path}: {key} has shape {arrays[key].shape}; expected {shape}")
    for j, (w, b) in enumerate(zip(kernels, biases)):
        for name, a in ((f"layer_{j}_kernel", w), (f"layer_{j}_bias", b)):
            if not np.all(np.isfinite(a)):
                raise PolicyFileError(f"{path}: {name} has {int((~np.isfinite(a)).sum())} "
                                      "non-finite values (NaN or inf); a diverged training?")
    for key, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise PolicyFileError(f"{path}: {key} has {int((~np.isfinite(a)).sum())} non-finite "
                                  "values (NaN or inf)")
    if np.any(arrays["obs_std"] <= 0):
        raise PolicyFileError(f"{path}: obs_std must be positive")
    low, high = arrays["action_low"], arrays["action_high"]
    if np.any(low >= high):
        i = int(np.argmax(low >= high))
        raise PolicyFileError(f"{path}: action bound {i}: low {low[i]:g} >= high {high[i]:g}; "
                              "need low < high")
    for name, rows, limit in BOUND_LIMITS:
        worst = float(np.max(np.abs(np.concatenate([low[rows], high[rows]]))))
        if worst > limit:
            raise PolicyFileError(f"{path}: {name} bound {worst:g} outside the allowed "
                                  f"[-{limit:g}, {limit:g}]")
    return NumpyPolicy(tuple(kernels), tuple(biases), arrays["obs_mean"], arrays["obs_std"],
                       arrays["action_low"], arrays["action_high"], str(data["task"]),
                       str(data["robot"]), str(data["gait"]), output,
                       int(data["train_steps"]) if "train_steps" in files else -1,
                       bool(data["ground_from_stance_feet"])
                       if "ground_from_stance_feet" in files else False,
                       str(data["twin"]) if "twin" in files else "ideal",
                       float(data["swing_height"]) if "swing_height" in files else None,
                       str(data["controller_fingerprint"])
                       if "controller_fingerprint" in files else None,
                       *(str(data[k]) if k in files else "unknown" for k in PROVENANCE_KEYS[1:]))


# ---------------------------------------------------------------------------------------------
# The controller fingerprint: what a policy was trained with, from behaviour.

# The quantum each fingerprinted output is rounded to, as a fraction of its scale (forces: the
# robot's weight; torques: its largest torque limit; the MPC accelerations of the observation: g);
# footholds to 0.1 mm and the rest of the observation to 1e-3 in its own units
# (`fingerprint_quanta`; `controller_fingerprint` says why).
FINGERPRINT_QUANTUM = 1e-2
# The fingerprint's action bounds, ± (envs.TaskConfig's defaults: Δα, Δa, Δq).
_CANONICAL_BOUND = np.array([4.0, 10.0, 2.0, 4.0, 2.0, 8.0] + [0.3] * 12)
_FINGERPRINTS: dict = {}


def _rotation(rpy) -> np.ndarray:
    """(3, 3) trunk-to-world rotation of ZYX roll, pitch, yaw (float64)."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def canonical_cases(robot) -> dict:
    """The fixed inputs of `controller_fingerprint`, built by hand in float64 (then float32):
    {name: (phase, estimate fields, next estimate fields, command (4,), normalised action (18,))}
    for "standing" (nominal stance, at rest, phase 0), "trotting" (0.8 m/s, mid-gait, the joints
    off their nominal angles and moving, slight roll and pitch), "yawing" (yawed 1.2 rad, turning
    at 2 rad/s under a 3 rad/s command) and "action" (the trotting state with a nonzero action).
    The next estimate is the state one MPC period later (constant velocity), for the second MPC
    step, which starts from the first one's warm start (0.03 s later: the default MPC period)."""
    dt = 0.03
    q0 = np.asarray(robot.nominal_q, np.float64)
    wiggle = 0.05 * np.sin(np.arange(12) * 1.3)
    action = np.linspace(-0.9, 0.9, ACTION_SIZE) * np.where(np.arange(ACTION_SIZE) % 2, -1, 1)

    def case(phase, rpy, vel, omega, q, qd, command, normalised):
        rpy, vel, omega = (np.asarray(v, np.float64) for v in (rpy, vel, omega))
        pos = np.array([0.0, 0.0, robot.nominal_height])
        now = (pos, _rotation(rpy), rpy, vel, omega, q, qd)
        rpy1 = rpy + omega * dt
        later = (pos + vel * dt, _rotation(rpy1), rpy1, vel, omega, q + qd * dt, qd)
        return (phase, now, later, np.asarray(command, np.float64), normalised)

    zero3 = np.zeros(3)
    moving_q, moving_qd = q0 + wiggle, 2.0 * np.cos(np.arange(12) * 0.7)
    trot = (0.5, (0.03, -0.02, 0.0), (0.8, 0.05, 0.0), (0.1, -0.05, 0.2), moving_q, moving_qd,
            (0.8, 0.0, 0.2, robot.nominal_height))
    return {
        "standing": case(0.0, zero3, zero3, zero3, q0, np.zeros(12),
                         (0.0, 0.0, 0.0, robot.nominal_height), np.zeros(ACTION_SIZE)),
        "trotting": case(*trot, np.zeros(ACTION_SIZE)),
        "yawing": case(0.3, (0.0, 0.01, 1.2), (0.2, 0.1, 0.0), (0.0, 0.0, 2.0), moving_q,
                       -moving_qd, (0.3, 0.0, 3.0, robot.nominal_height), np.zeros(ACTION_SIZE)),
        "action": case(*trot, action),
    }


def controller_outputs(robot: str = "a1", config=None, admm=None, dtype=np.float32) -> dict:
    """What the controller does on `canonical_cases`: {name: (cases, ...) float64 array}.

    Per case: an MPC step (`controller.mpc_update`, ADMM as the env runs it, from the solver's
    initial state) with the case's action (normalised -> `NumpyPolicy.to_physical` with the
    canonical bounds), one MPC period of `controller.low_level` steps, a second MPC step on the
    next estimate (from the first one's warm start), then the observation frame
    (`observation.frame`). Outputs: "forces" (4, 2, 4, 3) N of both MPC steps, "footholds"
    (4, 2, 4, 3) m, "torques" (4, 3, 12) N m at the period's first, middle and last sim step,
    "frame" (4, FRAME_SIZE). config: a ControllerConfig (default: ControllerConfig()); admm: the
    qp.ADMMSettings (default: controller.MPC_ADMM, training's); dtype: float32 (as every loop
    runs it) or float64 (with jax x64 enabled: the float32 rounding error's reference)."""
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import controller as ctl
    from rlmpc_jax import qp, robots

    rb = robots.get(robot)
    config = ctl.ControllerConfig() if config is None else config
    admm = MPC_ADMM if admm is None else admm
    solver = qp.admm_solver(admm)
    cases = canonical_cases(rb)
    bounds = NumpyPolicy((), (), np.zeros(0), np.ones(0), -_CANONICAL_BOUND, _CANONICAL_BOUND,
                         "", robot, config.gait)
    stacked = []
    for phase, now, later, command, normalised in cases.values():
        action = bounds.to_physical(normalised)
        stacked.append((np.float64(phase), now, later, command, tuple(map(np.asarray, action)),
                        normalised))
    inputs = jax.tree.map(lambda *v: jnp.asarray(np.stack(v), dtype), *stacked)
    substeps = config.substeps

    def one(phase, now, later, command, action, normalised):
        cmd = ctl.Command(command[:2], command[2], command[3])
        act = ctl.Action(*action)
        estimates = jax.tree.map(lambda a, b: jnp.stack([a, b]), now, later)

        def period(state, estimate):  # one MPC step, then one MPC period of leg control
            estimate = ctl.Estimate(*estimate)
            state = ctl.mpc_update(rb, config, state, estimate, cmd, act, solver)
            planned = (state.forces, state.footholds)

            def sim_step(s, _):
                tau, s = ctl.low_level(rb, config, s, estimate)
                return s, tau

            state, taus = jax.lax.scan(sim_step, state, None, length=substeps)
            picked = taus[jnp.array([0, substeps // 2, substeps - 1])]
            frame = observation.frame(rb, estimate, state, cmd, state.contact_plan[0], normalised)
            return state, (*planned, picked, frame)

        state = ctl.init_state(rb, config, ctl.Estimate(*now), solver, phase)
        _, (forces, footholds, taus, frames) = jax.lax.scan(period, state, estimates)
        return {"forces": forces, "footholds": footholds, "torques": taus, "frame": frames}

    out = jax.jit(jax.vmap(one))(*inputs)
    return {k: np.asarray(v, np.float64) for k, v in out.items()}


def fingerprint_quanta(robot: str = "a1") -> dict:
    """{output name of `controller_outputs`: its rounding quantum, a scalar or (FRAME_SIZE,)}."""
    from rlmpc_jax import robots

    rb = robots.get(robot)
    frame = []
    for name, size in observation.FRAME_LAYOUT:
        frame += [FINGERPRINT_QUANTUM * rb.gravity if name == "mpc_accel" else 1e-3] * size
    return {"forces": FINGERPRINT_QUANTUM * rb.weight, "footholds": 1e-4,
            "torques": FINGERPRINT_QUANTUM * float(np.max(rb.torque_limits)),
            "frame": np.asarray(frame)}


def controller_fingerprint(robot: str = "a1", config=None, admm=None) -> str:
    """The fingerprint of the controller's behaviour (16 hex digits of a SHA-256), stored in
    every exported policy as `controller_fingerprint`.

    Computed from behaviour, not from source text: `controller_outputs` (the observation, the
    action's mapping, the MPC's forces and footholds and the leg control's torques on four
    hand-built cases) rounded to `fingerprint_quanta` (1 % of the robot's weight for forces, ~1.2
    N on A1, and of g for the observation's MPC accelerations; 1 % of the torque limit, ~0.33
    N m; 0.1 mm for footholds; 1e-3 for the rest of the observation in its units), as integers,
    hashed with the output names and shapes. A refactor that keeps behaviour keeps it; a change
    of a gain, an observation field, the MPC or the solver's iterations or warm start changes it.

    Computed on the CPU backend wherever it runs (a GPU machine's too), in float32, so that the
    training machine and the CPU loop's machine run the same arithmetic. The quanta are for what
    can still differ (another CPU's vector code): against the float64 run of the same code (the
    float32 rounding error's reference) the summed differences over the ~700 values are
    5e-5 of the weight (forces), 1.4e-4 of the torque limit, 6e-7 m (footholds), so that two
    float32 runs that differ by rounding alone change an integer with a probability of about
    0.07 in all. One ADMM iteration more (20 -> 21) moves the forces by up to 0.2 % of the weight
    and changes ~6 integers in expectation (detected with probability > 0.99); a 3 % change of
    the Raibert gain moves footholds by 0.19 mm; a changed gain of the leg control moves torques
    by percent (measured on A1, tests/test_provenance.py).

    robot: name in robots.ROBOTS.  config: a ControllerConfig (default ControllerConfig()).
    admm: qp.ADMMSettings (default: the env's, controller.MPC_ADMM). Cached per
    process: one compilation, ~10 s of CPU time on the 2-core development machine (a persistent
    compilation cache turns it into a load)."""
    import hashlib

    import jax

    key = (robot, config, admm)
    if key in _FINGERPRINTS:
        return _FINGERPRINTS[key]
    try:
        cpu = jax.devices("cpu")[0]
    except RuntimeError:  # a process restricted to another platform (JAX_PLATFORMS=cuda)
        cpu = jax.devices()[0]
    with jax.default_device(cpu):
        outputs = controller_outputs(robot, config, admm)
    quanta = fingerprint_quanta(robot)
    digest = hashlib.sha256()
    for name, value in sorted(outputs.items()):
        ints = np.round(value / quanta[name]).astype("<i8")
        digest.update(f"{name}{ints.shape}".encode() + ints.tobytes())
    _FINGERPRINTS[key] = digest.hexdigest()[:16]
    return _FINGERPRINTS[key]


def git_revision() -> str:
    """The package's git revision: short sha, "+dirty" when tracked files differ from it;
    "unknown" where there is no git or no repository. A copy of the tree without its repository
    (a GPU machine's, tools/gpu_terrain.sh) names it in RLMPC_GIT_REVISION, which takes
    precedence."""
    import subprocess

    given = os.environ.get("RLMPC_GIT_REVISION", "").strip()
    if given:
        return given

    here = pathlib.Path(__file__).resolve().parent

    def git(*argv):
        return subprocess.run(["git", *argv], cwd=here, capture_output=True, text=True,
                              timeout=30, check=True).stdout.strip()

    try:
        sha = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "") if sha else "unknown"


def device_card() -> str:
    """The jax device the process computes on: its device_kind ("NVIDIA H100 80GB HBM3", "cpu")."""
    import jax

    return str(jax.devices()[0].device_kind)


def export_provenance(robot: str, estimator: str, randomization, admm_iters: int | None = None,
                      config=None) -> dict:
    """The PROVENANCE_KEYS of a policy exported now, for `save_npz(..., **provenance)`:
    today's controller_fingerprint(robot, config, ADMM of admm_iters iterations; None: the env's
    default), the estimator, the randomisation (a twin.RandomizeConfig or a dict: stored as
    sorted JSON), git_revision() and device_card()."""
    import json

    admm = (None if admm_iters in (None, MPC_ADMM.iters)
            else dataclasses.replace(MPC_ADMM, iters=admm_iters))
    if dataclasses.is_dataclass(randomization):
        randomization = dataclasses.asdict(randomization)
    return {"controller_fingerprint": controller_fingerprint(robot, config, admm),
            "estimator": estimator,
            "randomization": json.dumps(randomization, sort_keys=True),
            "git_revision": git_revision(), "card": device_card()}


CONTROLLER_STATUSES = ("current", "older", "absent")


def controller_status(policy: NumpyPolicy) -> str:
    """"current" (the file's controller_fingerprint is today's for its robot), "older" (it
    differs) or "absent" (the file has none: exported before the fingerprint; today's is not
    computed then)."""
    if policy.controller_fingerprint is None:
        return "absent"
    today = controller_fingerprint(policy.robot)
    return "current" if policy.controller_fingerprint == today else "older"


def controller_mismatch(policy: NumpyPolicy, name: str) -> str | None:
    """None where the policy was trained on today's controller; else one line for the user,
    'policy <name>: trained on an older controller (fingerprint absent; today's <hex>)'. The one
    check deploy, evaluate and the experiments print."""
    status = controller_status(policy)
    if status == "current":
        return None
    had = ("fingerprint absent" if status == "absent"
           else f"fingerprint {policy.controller_fingerprint}")
    return (f"policy {name}: trained on an older controller ({had}; today's "
            f"{controller_fingerprint(policy.robot)})")
