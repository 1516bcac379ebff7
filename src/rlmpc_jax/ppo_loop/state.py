"""The training loop's state on disk: every leaf of its pytree as arrays.npz with a manifest of
key paths, shapes and dtypes (`save_state`, `read_state`, `state_damage`), and its fit into a
freshly built state (`fit_state`)."""
from __future__ import annotations

import json
import pathlib

import numpy as np

from rlmpc_jax import files

PMAP_AXIS_NAME = "i"  # brax.training.agents.ppo.train._PMAP_AXIS_NAME
STATE_FORMAT = 1
ARRAYS_FILE = "arrays.npz"
MANIFEST_FILE = "manifest.json"
# The groups of the saved pytree; the env-batched ones have leading axes (devices, envs/device).
GROUPS = ("training_state", "env_state", "local_key", "key_envs", "eval_key")
BATCHED_GROUPS = ("env_state", "key_envs")


class StateMismatch(ValueError):
    """A saved training state that does not fit this run's (other networks, env, batch)."""


def _keystr(path) -> str:
    import jax

    return jax.tree_util.keystr(path)


def save_state(directory: pathlib.Path, tree: dict, host: dict) -> None:
    """Write a pytree of arrays (the LoopState groups) and JSON host data to directory/:
    arrays.npz (leaf i as a{i}) and manifest.json (each leaf's key path, shape, dtype)."""
    import jax

    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    arrays = {f"a{i}": np.asarray(leaf) for i, (_, leaf) in enumerate(leaves)}
    manifest = {"format": STATE_FORMAT,
                "leaves": [{"path": _keystr(path), "shape": list(arrays[f"a{i}"].shape),
                            "dtype": str(arrays[f"a{i}"].dtype)}
                           for i, (path, _) in enumerate(leaves)],
                "host": host}
    files.write_npz(directory / ARRAYS_FILE, **arrays)
    files.write_atomic(directory / MANIFEST_FILE, json.dumps(manifest) + "\n")


def read_state(directory: pathlib.Path) -> tuple[list[np.ndarray], dict]:
    """(the leaves, manifest) of a saved state; ValueError if it is incomplete or damaged."""
    manifest_file = directory / MANIFEST_FILE
    if not manifest_file.is_file() or not (directory / ARRAYS_FILE).is_file():
        raise ValueError(f"{directory} holds no saved training state")
    manifest = json.loads(manifest_file.read_text())
    if manifest.get("format") != STATE_FORMAT:
        raise ValueError(f"{directory}: training-state format {manifest.get('format')!r}, "
                         f"this code reads {STATE_FORMAT}")
    with np.load(directory / ARRAYS_FILE) as data:
        leaves = [np.asarray(data[f"a{i}"]) for i in range(len(manifest["leaves"]))]
    for leaf, meta in zip(leaves, manifest["leaves"]):
        if list(leaf.shape) != meta["shape"] or str(leaf.dtype) != meta["dtype"]:
            raise ValueError(f"{directory}: leaf {meta['path']} is {leaf.dtype}{list(leaf.shape)}, "
                             f"the manifest says {meta['dtype']}{meta['shape']}")
    return leaves, manifest


def state_damage(directory: pathlib.Path) -> str:
    """Why the training state saved in directory/ cannot be read ("" when it is intact, or when
    there is none): the manifest must parse and the archive hold one member per leaf, each
    passing its CRC. Every byte is read, nothing kept (`read_state` then loads it once)."""
    import zipfile

    if not (directory / MANIFEST_FILE).is_file():
        return ""
    try:
        leaves = json.loads((directory / MANIFEST_FILE).read_text())["leaves"]
        with zipfile.ZipFile(directory / ARRAYS_FILE) as archive:
            bad = archive.testzip()
            members = len(archive.namelist())
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as err:
        return f"{type(err).__name__}: {str(err)[:120]}"
    if bad is not None:
        return f"{bad} fails its checksum"
    if members != len(leaves):
        return f"{members} arrays where the manifest lists {len(leaves)}"
    return ""


def fit_state(template: dict, leaves: list[np.ndarray], manifest: dict) -> tuple[dict, bool]:
    """The saved leaves in the template's structure (jnp arrays of the template's dtypes), and
    whether the env batch was re-split over another device count. StateMismatch names the first
    leaf that does not fit."""
    import jax
    import jax.numpy as jnp

    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    groups = tuple(f"['{g}']" for g in template)  # only the template's groups are restored
    chosen = [i for i, meta in enumerate(manifest["leaves"]) if meta["path"].startswith(groups)]
    saved = [manifest["leaves"][i] for i in chosen]
    leaves = [leaves[i] for i in chosen]
    if len(saved) != len(paths_leaves):
        raise StateMismatch(f"the saved state has {len(saved)} arrays, "
                            f"this run's {len(paths_leaves)}")
    out, resplit = [], False
    for (path, like), meta, leaf in zip(paths_leaves, saved, leaves):
        name = _keystr(path)
        like = jnp.asarray(like)
        if meta["path"] != name:
            raise StateMismatch(f"saved array {meta['path']} where this run has {name}")
        if leaf.dtype != like.dtype:
            raise StateMismatch(f"{name}: saved {leaf.dtype}, this run's {like.dtype}")
        if leaf.shape != like.shape:
            batched = name.startswith(tuple(f"['{g}']" for g in BATCHED_GROUPS))
            if (batched and leaf.ndim >= 2 and like.ndim == leaf.ndim
                    and leaf.shape[0] * leaf.shape[1] == like.shape[0] * like.shape[1]
                    and leaf.shape[2:] == like.shape[2:]):
                leaf, resplit = leaf.reshape(like.shape), True
            else:
                raise StateMismatch(f"{name}: saved shape {leaf.shape}, this run's {like.shape}")
        out.append(jnp.asarray(leaf, dtype=like.dtype))
    return jax.tree_util.tree_unflatten(treedef, out), resplit
