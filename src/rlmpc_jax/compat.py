"""Compatibility with brax 0.14.2 on current jax, in one place.

brax 0.14.2's PPO calls `jax.device_put_replicated`, which jax removed in 0.10 (brax issue 671).
`install()` provides it again: the value is stacked along a new leading axis, one slice per
device, and placed with a `NamedSharding` over those devices, which is what `jax.pmap` expects of
replicated inputs. Nothing else of jax is changed.

`import_mjx_quietly()` imports mujoco.mjx without the "Failed to import warp" lines it prints on
stdout where warp-lang is not installed (the JAX physics this package uses by default needs no
warp); any other output of the import is passed on. `warp_missing()` says, from that import, why
MJX's Warp implementation (env.physics=warp) cannot be used here, or None where it can.

`mjx_contacts(data)` reads an MJX Data's contacts where mujoco-mjx 3.17 keeps them.
"""
from __future__ import annotations

import contextlib
import io
import sys

import jax
import jax.numpy as jnp
import numpy as np


def _device_put_replicated(x, devices):
    devices = list(devices)
    mesh = jax.sharding.Mesh(np.array(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))

    def replicate(leaf):
        stacked = jnp.stack([jnp.asarray(leaf)] * len(devices))
        return jax.device_put(stacked, sharding)

    return jax.tree_util.tree_map(replicate, x)


WARP_IMPORT_NOISE = ("Failed to import warp", "Failed to import mujoco_warp")
# What makes MJX's Warp implementation importable: pyproject.toml's `warp` extra (warp-lang at the
# version mujoco-mjx 3.17's own `warp` extra pins).
WARP_INSTALL = 'pip install -e ".[warp]"'
_warp_import_messages: list[str] = []  # the warp import messages import_mjx_quietly dropped


def import_mjx_quietly() -> None:
    """Import mujoco.mjx (and its Warp probe) once, dropping the warp import messages."""
    if "mujoco.mjx.warp" in sys.modules:
        return
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        import mujoco.mjx  # noqa: F401
    for line in buffer.getvalue().splitlines():
        if line.startswith(WARP_IMPORT_NOISE):
            _warp_import_messages.append(line)
        else:
            print(line)


def warp_missing() -> str | None:
    """None where MJX's Warp implementation can run (mujoco.mjx.warp imported warp-lang and the
    MuJoCo Warp that mujoco-mjx carries); else one line saying what failed and what to install.
    (MJX itself runs Warp on a CUDA GPU or, with Warp's CPU kernels, on the CPU.)"""
    import_mjx_quietly()
    import mujoco.mjx.warp as mjxw

    if mjxw.WARP_INSTALLED and mjxw.mujoco_warp is not None:
        return None
    what = ("warp-lang is not installed" if not mjxw.WARP_INSTALLED
            else "MJX's MuJoCo Warp did not import with the installed warp-lang")
    seen = "; ".join(_warp_import_messages)
    return f"{what}{f' ({seen})' if seen else ''}; install it with {WARP_INSTALL}"


def install() -> None:
    """Add the missing jax functions brax uses (idempotent; no-op where jax still has them), and
    import mujoco.mjx quietly (`import_mjx_quietly`) before brax does."""
    import_mjx_quietly()
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = _device_put_replicated


def mjx_contacts(data):
    """The contacts of an MJX `Data` (fields geom (ncon, 2), dist (ncon,), ...). mujoco-mjx 3.17
    keeps them in the implementation's part, `data._impl.contact`, and warns on `data.contact`
    that this is where to read them; older versions keep them on `data` itself."""
    return data._impl.contact if hasattr(data, "_impl") else data.contact
