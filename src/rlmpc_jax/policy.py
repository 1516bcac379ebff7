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
  init_policy     the policy file its training started from ("<path> sha256=<16 hex>", the
                  path as given to train's init_policy= and the first 16 hex digits of that
                  file's SHA-256; absent: trained from scratch)
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import zipfile

import numpy as np

from rlmpc_jax import __version__, observation
from rlmpc_jax.controller import ACTION_SIZE, Action

REQUIRED_KEYS = ("activation", "obs_mean", "obs_std", "action_low", "action_high", "obs_layout",
                 "task", "robot", "gait", "config_hash", "version")


OUTPUTS = ("tanh", "clip")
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
             swing_height: float | None = None, init_policy: str = "") -> None:
    """Write a policy file (see module docstring); train_steps: env steps trained (-1: unknown);
    ground_from_stance_feet: the training controller's ground mode; twin: the training plant;
    swing_height: the training controller's swing apex (m; None: not recorded); init_policy:
    the policy file the training started from ("": from scratch, no key written). The file is
    written beside `path` and renamed into place, so that a run stopped mid-write leaves the
    previous file whole."""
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
                  **({"init_policy": init_policy} if init_policy else {}),
                  **arrays)
    path = pathlib.Path(path)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as f:
        np.savez(f, **fields)
    os.replace(partial, path)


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
                       float(data["swing_height"]) if "swing_height" in files else None)
