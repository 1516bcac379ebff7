"""A run folder: what a run writes there (and overwrite=true may delete), the checkpoints (written
whole or not at all; the newest intact one found on resume), the resume point, and the lock
that keeps one training a folder."""
from __future__ import annotations

import contextlib
import json
import pathlib
import shutil
from typing import NamedTuple

from rlmpc_jax import files
from rlmpc_jax.train.config import ConfigError, check_env_settings, epoch_steps, network_factory
from rlmpc_jax.train.policy_files import export_policy
from rlmpc_jax.train.run_log import RunLog

# The files and folders a run writes (overwrite=true deletes these, and nothing else).
RUN_FILES = ("config.yaml", "env.json", "state.json", "progress.csv", "policy.npz",
             "capability.json", "checkpoints", "exports", "tb")


def _foreign(out: pathlib.Path) -> list[str]:
    """Paths in `out`'s run folders (RUN_FILES) that a run of this trainer does not write:
    overwrite=true must not delete a user's own files that share a name with ours."""
    import re

    ours = {"checkpoints": re.compile(r"^(\d{12}|\.partial)$"),
            "exports": re.compile(r"^policy_\d+\.npz$"),
            "tb": re.compile(r"^events\.out\.tfevents\..*")}
    found = []
    for name, pattern in ours.items():
        folder = out / name
        if folder.is_dir():
            found += [f"{name}/{p.name}" for p in sorted(folder.iterdir())
                      if not pattern.match(p.name)]
        elif folder.exists():
            found.append(name)
    config = out / "config.yaml"
    if config.is_file():
        text = config.read_text(errors="replace")
        if not all(re.search(rf"^{key}:", text, re.M) for key in ("task", "num_envs", "ppo")):
            found.append("config.yaml (not a training config)")
    return found


def prepare_run_dir(out: pathlib.Path, overwrite: bool, check_only: bool = False) -> None:
    """A fresh run's directory: refused if it holds a run (naming resume= and overwrite=true);
    with overwrite, that run's files are deleted first, and refused (nothing deleted) if the
    folder also holds files a run does not write, under the run's names (`_foreign`).
    check_only: the refusals alone, nothing deleted (before the folder is locked)."""
    found = [n for n in RUN_FILES if (out / n).exists()]
    if not found:
        return
    if not overwrite:
        raise ConfigError(f"out={str(out)!r} already holds a run ({', '.join(found)}); continue it "
                          f"with resume={out}, or start over with overwrite=true (deletes it)")
    foreign = _foreign(out)
    if foreign:
        raise ConfigError(f"overwrite=true: out={str(out)!r} holds files a training run does not "
                          f"write ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''})"
                          f"; nothing deleted: move them or choose another out=")
    if check_only:
        return
    for name in found:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    print(f"[train] overwrite=true: deleted the run in {out} ({', '.join(found)})", flush=True)


CHECKPOINT_RECORD = "rlmpc_state.json"  # inside each checkpoint: its step counters
TRAINING_STATE = "training_state"  # inside each checkpoint: the full state of the training loop
KEEP_TRAINING_STATES = 2  # the newest checkpoints that keep it (older ones: params only)


def save_checkpoint(out: pathlib.Path, step: int, params, ckpt_config, record: dict,
                    save_state=None) -> pathlib.Path:
    """checkpoints/<step:012d>/ written atomically: Brax's checkpoint, our record (steps,
    wall-clock, epoch length) and, given save_state (ppo_loop's saver: directory -> None), the
    full training state in training_state/, go to checkpoints/.partial/ first and are renamed
    into place, so a kill mid-write leaves no checkpoint that looks complete. Then only the
    newest KEEP_TRAINING_STATES checkpoints keep their training_state/."""
    from brax.training import checkpoint as brax_checkpoint

    root = out / "checkpoints"
    partial = root / ".partial"
    if partial.exists():
        shutil.rmtree(partial)
    brax_checkpoint.save(str(partial.resolve()), step, params, ckpt_config)
    name = f"{step:012d}"
    if save_state is not None:
        save_state(partial / name / TRAINING_STATE)
    files.write_atomic(partial / name / CHECKPOINT_RECORD, json.dumps(record) + "\n")
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    (partial / name).replace(final)
    partial.rmdir()
    if save_state is not None:
        with_state = sorted((p for p in root.glob("*")
                             if p.name.isdigit() and (p / TRAINING_STATE).is_dir()),
                            key=lambda p: int(p.name))
        for older in with_state[:-KEEP_TRAINING_STATES]:
            from rlmpc_jax import ppo_loop

            # The manifest first: a deletion cut off leaves a state that reads as absent.
            (older / TRAINING_STATE / ppo_loop.MANIFEST_FILE).unlink(missing_ok=True)
            shutil.rmtree(older / TRAINING_STATE)
    return final


def restorable_checkpoint(out: pathlib.Path, state: dict) -> tuple[pathlib.Path, dict, object]:
    """(newest complete, readable checkpoint, its record {steps, wall_s, epoch_steps}, its params
    as brax.training.checkpoint.load reads them: read once, to check and to restore); an
    incomplete or damaged newer one (no record or a record that does not parse, params that do
    not load, a saved training state whose archive fails its checksums) is skipped with a
    one-line note naming it. A checkpoint from before records were written counts its steps
    from its name. ConfigError when none can be restored."""
    from brax.training import checkpoint as brax_checkpoint

    from rlmpc_jax import ppo_loop

    def skip(path, why):
        print(f"[train] note: checkpoint {path.name} {why}; falling back to the previous one",
              flush=True)

    candidates = sorted((p for p in (out / "checkpoints").glob("*") if p.name.isdigit()),
                        key=lambda p: int(p.name), reverse=True)
    for path in candidates:
        record_file = path / CHECKPOINT_RECORD
        if record_file.is_file():
            try:
                record = json.loads(record_file.read_text())
                int(record["steps"])
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                skip(path, f"has a damaged {CHECKPOINT_RECORD}")
                continue
        elif (path / "config.json").is_file():  # a checkpoint from before records
            same_step = int(state.get("steps", -1)) == int(path.name)
            record = {"steps": int(path.name),
                      "wall_s": state.get("wall_s") if same_step else None}
        else:
            skip(path, "is incomplete (a write that was cut off)")
            continue
        damage = ppo_loop.state_damage(path / TRAINING_STATE)
        if damage:
            skip(path, f"has a damaged saved training state ({damage})")
            continue
        try:
            params = brax_checkpoint.load(str(path.resolve()))
        except Exception as err:  # orbax raises many kinds on a damaged checkpoint
            first = (str(err).splitlines() or [type(err).__name__])[0][:160]
            skip(path, f"cannot be read ({first})")
            continue
        return path, record, params
    raise ConfigError(f"resume={str(out)!r}: no complete checkpoint under {out / 'checkpoints'}")


def _has_training_state(checkpoint: pathlib.Path) -> bool:
    from rlmpc_jax import ppo_loop

    return (checkpoint / TRAINING_STATE / ppo_loop.MANIFEST_FILE).is_file()


class Resume(NamedTuple):
    """Where a run starts: done_steps and wall_before (s) already behind it, the checkpoint
    directory it restores (None: a fresh start), that checkpoint's record and params-only
    restore (restore_params), the epoch length of the run's first process (first_epoch_steps)
    and whether the full training state is restored (exact)."""

    done_steps: int
    wall_before: float
    restore: pathlib.Path | None
    record: dict
    restore_params: object
    first_epoch_steps: int
    exact: bool


def resume_point(cfg, out: pathlib.Path, env) -> Resume:
    """The run's starting point (a fresh run, or the newest complete checkpoint of a resumed
    one, with a note where state.json counts more steps than it holds)."""
    done_steps, wall_before = 0, 0.0
    restore, record, restore_params = None, {}, None
    first_epoch_steps = epoch_steps(cfg)
    if cfg.resume:
        state = read_state_json(out / "state.json")
        restore, record, restore_params = restorable_checkpoint(out, state)
        done_steps = int(record["steps"])
        wall_before = float(record.get("wall_s") or 0.0)
        first_epoch_steps = int(record.get("epoch_steps") or state.get("epoch_steps")
                                or first_epoch_steps)
        if int(state.get("steps", done_steps)) > done_steps:
            print(f"[train] note: state.json counts {int(state['steps']):,} steps but the newest "
                  f"complete checkpoint is at {done_steps:,}: the steps after it are redone",
                  flush=True)
        check_env_settings(out, env, resuming=True)
    exact = restore is not None and _has_training_state(restore)
    return Resume(done_steps, wall_before, restore, record, restore_params, first_epoch_steps,
                   exact)


def repair_export(out: pathlib.Path, resume: Resume, env, cfg) -> None:
    """A finished run's policy.npz that does not load (a kill or a full disk while it was
    written) is exported again from the checkpoint the resume found, with a note."""
    from rlmpc_jax import policy as policy_lib

    path = out / "policy.npz"
    try:
        policy_lib.load_npz(path)
        return
    except ValueError as err:
        why = str(err).splitlines()[0][:160] if str(err) else type(err).__name__
    if resume.restore_params is None:
        return
    export_policy(path, resume.restore_params, env, cfg, train_steps=resume.done_steps,
                  init_policy=str(resume.record.get("init_policy", "")))
    print(f"[train] note: {path} could not be read ({why}); exported again from checkpoint "
          f"{resume.restore.name}", flush=True)


def read_state_json(path: pathlib.Path) -> dict:
    """state.json's contents; {} (with a note) where it is missing, empty or damaged: the
    checkpoints' own records count the steps then."""
    if not path.is_file():
        return {}
    try:
        state = json.loads(path.read_text())
        if isinstance(state, dict):
            return state
    except (ValueError, UnicodeDecodeError):
        pass
    print(f"[train] note: {path} is damaged (not the JSON object a run writes); the steps are "
          "counted from the checkpoints' records", flush=True)
    return {}


def announce_restore(resume: Resume) -> None:
    if resume.restore is None:
        return
    if resume.exact:
        print(f"[train] resuming exactly from checkpoint {resume.restore.name} (optimizer state, "
              "params, normaliser, env states and keys)", flush=True)
    else:
        print(f"[train] note: checkpoint {resume.restore.name} has no saved training state "
              "(written before exact resume, or older than the newest "
              f"{KEEP_TRAINING_STATES}): restoring the normaliser, policy and value parameters "
              "only; the optimiser moments, PRNG keys and env states restart", flush=True)


class Checkpointer:
    """Brax's policy_params_fn: at every epoch a checkpoint (with the exact training state),
    policy.npz and, every export_every epochs, a copy under exports/."""

    def __init__(self, cfg, out: pathlib.Path, env, resume: Resume, log: RunLog):
        from brax.training import checkpoint as brax_checkpoint

        self.cfg, self.out, self.env, self.resume, self.log = cfg, out, env, resume, log
        self.ckpt_config = brax_checkpoint.network_config(
            observation_size=env.observation_size, action_size=env.action_size,
            normalize_observations=cfg.ppo.normalize_observations,
            network_factory=network_factory(cfg))
        self.epochs_seen = 0  # calls in this process (the first one is the initial params)
        self.latest = resume.restore

    def __call__(self, step, make_policy, params, save_state) -> None:
        cfg, out, resume = self.cfg, self.out, self.resume
        global_step = int(step)
        # A resume's first call is the checkpoint it restored: left as it is.
        if not (resume.restore is not None and self.epochs_seen == 0
                and global_step == resume.done_steps):
            self.latest = save_checkpoint(
                out, global_step, params, self.ckpt_config,
                {"steps": global_step, "wall_s": self.log.wall(),
                 "epoch_steps": resume.first_epoch_steps,
                 "training_episodes": dict(self.log.training_episodes),
                 **({"init_policy": self.log.init_policy} if self.log.init_policy else {})},
                save_state=save_state)
        export_policy(out / "policy.npz", params, self.env, cfg, train_steps=global_step,
                      init_policy=self.log.init_policy)
        if cfg.export_every and self.epochs_seen % cfg.export_every == 0:
            (out / "exports").mkdir(exist_ok=True)
            files.write_atomic(out / "exports" / f"policy_{global_step}.npz",
                               (out / "policy.npz").read_bytes())
        self.epochs_seen += 1
        # The evaluation follows this call: a run stopped during it resumes from here with its
        # wall-clock counted.
        if self.epochs_seen > 1:
            self.log.write_state(global_step, self.log.wall())


LOCK_FILE = ".train.lock"


@contextlib.contextmanager
def run_dir_lock(out: pathlib.Path):
    """Holds an exclusive lock on out/.train.lock (`files.folder_lock`) while the block runs, so
    that a second training (fresh or resume=) on the same folder stops with a ConfigError before
    it touches a file."""
    try:
        with files.folder_lock(out, LOCK_FILE, "training"):
            yield
    except files.FolderBusy as err:
        raise ConfigError(str(err)) from None
