"""Fault probes: how the command-line tools answer bad input.

    python tools/probe_faults.py <checkout dir> [out=results/reliability/probes.json]
        [only=<substring>[|<substring>...]]

Each probe is one CLI call with one bad value (or one bad file, written by its setup into a fresh
temporary directory). It runs as a subprocess of `sys.executable -m <module> ...` with
JAX_PLATFORMS=cpu, cwd = the checkout and PYTHONPATH=<checkout>/src (so the checkout's code is the
one imported), one probe at a time, under a timeout (45 s unless the probe says otherwise).
Every output of a probe goes into its temporary directory, never into the checkout.

Outcome classes:
  clear error     nonzero exit, no "Traceback" in stderr, stderr's last line is a message
  traceback       "Traceback" in stderr
  hang            timed out with no progress: no output at all (noise lines aside), or output
                  stuck repeating the same line (numbers followed by "s", elapsed times, ignored)
  accepted        exit 0, or still running at the timeout while printing progress (a bad value
                  that started work), or (benchmarks) a file written under the probe's out=
  fault reported  exit code 4 from rlmpc_jax.deploy (a run ended as a fault, summary written)
  stopped cleanly a signal probe: exit 130 (SIGINT) or 143 (SIGTERM), no traceback, a last line
                  saying what was kept, and what the probe says must be kept (`keeps`) is there
  orphans         a process of the probe's session still alive 5 s after its command ended
                  (a worker left behind; the probe then kills them)
  data loss       a probe's `keeps` file (the part a stopped command did, or the run of the
                  command holding the folder) is missing afterwards
  skipped         a probe this machine cannot stage (a full disk without mount rights)
  other           anything else (e.g. nonzero exit with an empty stderr, or killed by a signal)

Probes of more than one command (the third probe's list, docs/reliability.md): a signal sent to
the command after it has started work (opts "signal": (seconds, SIGINT|SIGTERM)); a second
command on a folder a first one holds (opts "holder": the first command's argv, started first
and stopped after); an out= on a full disk (a 64 KiB tmpfs, filled, where the machine lets this
process mount one; skipped where it does not).

Stderr lines starting with "Failed to import warp" / "Failed to import mujoco_warp" are noise and
never chosen as the last line. Writes per-probe rows (name, module, argv, class, exit code, last
stderr line (200 characters at most; the probe's temporary directory written {tmp}; for a probe
stopped at its timeout with nothing on stderr, its last stdout line marked "(stdout)"), seconds,
whether stderr held a traceback, and for the benchmarks the files written) and counts per class to
out= as JSON (rewritten after every probe), and prints a markdown table.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

TIMEOUT_S = 45.0
CLASSES = ("clear error", "stopped cleanly", "traceback", "hang", "accepted", "fault reported",
           "orphans", "data loss", "skipped", "other")
NOISE = ("Failed to import warp", "Failed to import mujoco_warp")
TAIL_BYTES = 64 * 1024
POLICY = "policies/a1_running.npz"  # relative to the checkout


# --- setups: each writes its bad input into the probe's temporary directory -----------------------

def _empty_file(name):
    def setup(tmp, root):
        (tmp / name).write_bytes(b"")
    return setup


def _text_file(name):
    def setup(tmp, root):
        (tmp / name).write_text("this is not a policy\n")
    return setup


def _truncated_policy(name):
    def setup(tmp, root):
        data = (root / POLICY).read_bytes()
        (tmp / name).write_bytes(data[: len(data) // 2])
    return setup


def _edited_policy(name, **changes):
    """The real policy with some arrays replaced (a callable gets the old array)."""
    def setup(tmp, root):
        with np.load(root / POLICY) as f:
            arrays = {k: f[k] for k in f.files}
        for key, value in changes.items():
            arrays[key] = value(arrays[key]) if callable(value) else value
        np.savez(tmp / name, **arrays)
    return setup


def _nan_bias(a):
    a = a.copy()
    a[0] = np.nan
    return a


def _regular_file(name="afile"):
    def setup(tmp, root):
        (tmp / name).write_text("a regular file, not a folder\n")
    return setup


def _binary_file(name):
    def setup(tmp, root):
        (tmp / name).write_bytes(bytes(range(256)) * 8)
    return setup


def _json_file(name, value):
    def setup(tmp, root):
        (tmp / name).write_text(json.dumps(value))
    return setup


def _existing_run(tmp, root):
    run = tmp / "run"
    run.mkdir()
    (run / "config.yaml").write_text("task: uncertainty\nnum_envs: 4\n")
    (run / "state.json").write_text(json.dumps({"steps": 200, "wall_s": 10.0}))
    (run / "progress.csv").write_text("step,wall_s,eval_reward\n")


def _corrupt_policies_dir(tmp, root):
    pol = tmp / "pol"
    pol.mkdir()
    (pol / "a1_running.npz").write_bytes(b"PK\x03\x04 garbage, not a zip archive" * 10)


def _garbage_run_dir(tmp, root):
    run = tmp / "caprun"
    run.mkdir()
    (run / "policy.npz").write_bytes(os.urandom(4096))
    (run / "progress.csv").write_text("step,wall_s\n")


def _good_run_dir_and_file(tmp, root):
    run = tmp / "caprun"
    run.mkdir()
    (run / "policy.npz").write_bytes((root / POLICY).read_bytes())
    (run / "progress.csv").write_text("step,wall_s\n")
    _regular_file()(tmp, root)


# --- the probes ---------------------------------------------------------------------------------
# (name, module, argv, setup or None, options); {tmp} in argv is the probe's temporary directory.
# options: timeout (s), bench (True: record the files written under {tmp}/bench), expect_stdout
# (a text the intended answer prints: the row records whether stdout held it).

TRAIN = "rlmpc_jax.train"
DEPLOY = "rlmpc_jax.deploy"
EVAL = "rlmpc_jax.evaluate"
EXP = "rlmpc_jax.experiments"
CAP = "rlmpc_jax.experiments.capability"
CURV = "rlmpc_jax.experiments.curves"
BQP = "rlmpc_jax.bench.qp"
BENV = "rlmpc_jax.bench.env"

SMOKE = ["preset=smoke", "out={tmp}/run"]
DEP = ["duration=0.2", "progress=false"]
EV = ["policy=none", "task=running", "envs=2", "episode_s=0.5"]
EXQ = ["running", "quick=true", "seeds=1", "out={tmp}/exp"]
CUQ = ["yaw", "quick=true", "seeds=1", "out={tmp}/curves"]
BQ = ["out={tmp}/bench", "batches=1", "cholesky_batches=1", "accuracy_qps=2", "repeats=1"]
BE = ["out={tmp}/bench", "envs=1", "steps=1", "repeats=1", "breakdown=0"]


def _full_disk(tmp, root):
    """A 64 KiB tmpfs at {tmp}/full, filled to the last byte (needs mount rights); its
    teardown unmounts it. Raises _Skip where it cannot be made."""
    full = tmp / "full"
    full.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(full)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        raise _Skip(f"no tmpfs: {made.stderr.strip()[:80]}")
    fd = os.open(full / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, bytes(4096)):
            pass
    except OSError:  # ENOSPC: full
        pass
    finally:
        os.close(fd)
    return lambda: subprocess.run(["umount", str(full)], capture_output=True)


class _Skip(Exception):
    """A probe this machine cannot stage (its reason)."""


def _with(base, *items):
    """base argv with the probed items, replacing base's items of the same keys."""
    keys = {i.split("=", 1)[0] for i in items if "=" in i}
    return [b for b in base if b.split("=", 1)[0] not in keys] + list(items)


PROBES = [
    # train (preset=smoke out=<tmp>/run)
    ("train env.terrain=lava", TRAIN, SMOKE + ["env.terrain=lava"], None, {}),
    ("train env.disturbances=maybe", TRAIN, SMOKE + ["env.disturbances=maybe"], None, {}),
    ("train env.vx_range=[5,-5]", TRAIN, SMOKE + ["env.vx_range=[5,-5]"], None, {}),
    ("train env.payload_max_kg=-5", TRAIN, SMOKE + ["env.payload_max_kg=-5"], None, {}),
    ("train ppo.learning_rate=-1", TRAIN, SMOKE + ["ppo.learning_rate=-1"], None, {}),
    ("train ppo.discounting=5", TRAIN, SMOKE + ["ppo.discounting=5"], None, {}),
    ("train env.sim_dt=0", TRAIN, SMOKE + ["env.sim_dt=0"], None, {}),
    ("train env.admm_iters=fast", TRAIN, SMOKE + ["env.admm_iters=fast"], None, {}),
    ("train seed=1.5", TRAIN, SMOKE + ["seed=1.5"], None, {}),
    ("train seed=-1", TRAIN, SMOKE + ["seed=-1"], None, {}),
    ("train ppo.policy_hidden=[]", TRAIN, SMOKE + ["ppo.policy_hidden=[]"], None, {}),
    ("train num_envs=6", TRAIN, SMOKE + ["num_envs=6"], None, {}),
    ("train unknown key", TRAIN, SMOKE + ["no_such_key=1"], None, {}),
    ("train fresh run into an existing run dir", TRAIN, SMOKE, _existing_run, {}),
    # deploy (duration=0.2 progress=false)
    ("deploy policy=empty file", DEPLOY, DEP + ["policy={tmp}/empty.npz"],
     _empty_file("empty.npz"), {}),
    ("deploy policy=text file", DEPLOY, DEP + ["policy={tmp}/text.npz"], _text_file("text.npz"),
     {}),
    ("deploy policy=truncated npz", DEPLOY, DEP + ["policy={tmp}/trunc.npz"],
     _truncated_policy("trunc.npz"), {}),
    ("deploy policy=NaN bias", DEPLOY, DEP + ["policy={tmp}/nan.npz"],
     _edited_policy("nan.npz", layer_1_bias=_nan_bias), {}),
    ("deploy policy=swapped action bounds", DEPLOY, DEP + ["policy={tmp}/swapped.npz"],
     _edited_policy("swapped.npz", action_low=np.ones(18, np.float32),
                    action_high=-np.ones(18, np.float32)), {}),
    ("deploy policy=huge action bounds (1e6)", DEPLOY, DEP + ["policy={tmp}/huge.npz"],
     _edited_policy("huge.npz", action_low=np.full(18, -1e6, np.float32),
                    action_high=np.full(18, 1e6, np.float32)), {}),
    ("deploy out= under a regular file", DEPLOY, DEP + ["out={tmp}/afile/summary.json"],
     _regular_file(), {}),
    ("deploy vx=9", DEPLOY, DEP + ["vx=9"], None, {}),
    ("deploy seed=1.5", DEPLOY, DEP + ["seed=1.5"], None, {}),
    ("deploy robot=spot", DEPLOY, DEP + ["robot=spot"], None, {}),
    ("deploy friction=0", DEPLOY, DEP + ["friction=0"], None, {}),
    ("deploy draw=parkour", DEPLOY, DEP + ["draw=parkour"], None, {}),
    ("deploy estimator=kalman terrain=stairs", DEPLOY, DEP + ["estimator=kalman", "terrain=stairs"],
     None, {}),
    # evaluate (policy=none task=running envs=2 episode_s=0.5)
    ("evaluate chunk=0", EVAL, EV + ["chunk=0"], None, {}),
    ("evaluate chunk=-1", EVAL, EV + ["chunk=-1"], None, {}),
    ("evaluate envs=0", EVAL, _with(EV, "envs=0"), None, {}),
    ("evaluate seed=1.5", EVAL, EV + ["seed=1.5"], None, {}),
    ("evaluate episode_s=-2", EVAL, _with(EV, "episode_s=-2"), None, {}),
    # 120 s: an evaluate that accepts this bad out= compiles silently for about a minute before it
    # prints anything, which 45 s would call a hang
    ("evaluate out= under a regular file", EVAL, EV + ["out={tmp}/afile/eval.json"],
     _regular_file(), {"timeout": 120}),
    ("evaluate policy=empty file", EVAL, _with(EV, "policy={tmp}/empty.npz"),
     _empty_file("empty.npz"), {}),
    ("evaluate case= with seed=3 inside", EVAL,
     ["case=robot=a1 duration=0.5 vx=0.5 seed=3", "envs=2"], None, {}),
    # experiments (running quick=true seeds=1 out=<tmp>/exp)
    ("experiments seeds=0", EXP, _with(EXQ, "seeds=0"), None, {}),
    ("experiments jobs=0", EXP, EXQ + ["jobs=0"], None, {}),
    ("experiments unknown scenario", EXP, ["lava", "quick=true", "seeds=1", "out={tmp}/exp"], None,
     {}),
    ("experiments draw.friction=-1", EXP, EXQ + ["draw.friction=-1"], None, {}),
    ("experiments draw.friction=-1,-0.5", EXP, EXQ + ["draw.friction=-1,-0.5"], None, {}),
    ("experiments out= under a regular file", EXP, _with(EXQ, "out={tmp}/afile/exp"),
     _regular_file(), {}),
    ("experiments policies=dir with a corrupt a1_running.npz", EXP, EXQ + ["policies={tmp}/pol"],
     _corrupt_policies_dir, {"timeout": 120, "expect_stdout": "policy file unusable"}),
    # capability
    ("capability run dir with a garbage policy.npz", CAP, ["{tmp}/caprun", "out={tmp}/cap.json"],
     _garbage_run_dir, {}),
    ("capability out= under a regular file", CAP, ["{tmp}/caprun", "out={tmp}/afile/cap.json"],
     _good_run_dir_and_file, {}),
    # benchmarks (out=<tmp>/bench, small sizes apart from the probed value)
    ("bench.qp repeats=0", BQP, _with(BQ, "repeats=0"), None, {"bench": True}),
    ("bench.qp budget_s=-1", BQP, BQ + ["budget_s=-1"], None, {"bench": True}),
    ("bench.qp batches=fast", BQP, _with(BQ, "batches=fast"), None, {"bench": True}),
    ("bench.qp batches=1,0", BQP, _with(BQ, "batches=1,0"), None, {"bench": True}),
    ("bench.qp robot=spot", BQP, BQ + ["robot=spot"], None, {"bench": True}),
    ("bench.env repeats=0", BENV, _with(BE, "repeats=0"), None, {"bench": True}),
    ("bench.env budget_s=-1", BENV, BE + ["budget_s=-1"], None, {"bench": True}),
    ("bench.env robot=spot", BENV, BE + ["robot=spot"], None, {"bench": True}),
    ("bench.env envs=0", BENV, _with(BE, "envs=0"), None, {"bench": True}),
    ("bench.env steps=0", BENV, _with(BE, "steps=0"), None, {"bench": True}),
    # The second probe's findings (docs/reliability.md, "Writes, run folders and long values"):
    # outputs nobody can write, checked by writing before any work.
    *[(f"{label} out= under /proc", module, _with(base, f"{key}=/proc/rlmpc_probe/{leaf}"), None,
       opts)
      for label, module, base, key, leaf, opts in (
          ("train", TRAIN, SMOKE, "out", "run", {}),
          ("deploy", DEPLOY, DEP, "out", "s.json", {}),
          ("evaluate", EVAL, EV, "out", "e.json", {}),
          ("experiments", EXP, EXQ, "out", "exp", {}),
          ("curves", CURV, CUQ, "out", "curves", {}),
          ("bench.qp", BQP, BQ, "out", "bench", {"bench": True}),
          ("bench.env", BENV, BE, "out", "bench", {"bench": True}))],
    *[(f"{label} out= with a 300-character name", module,
       _with(base, f"{key}={{tmp}}/{'n' * 300}/{leaf}"), None, opts)
      for label, module, base, key, leaf, opts in (
          ("train", TRAIN, SMOKE, "out", "run", {}),
          ("deploy", DEPLOY, DEP, "out", "s.json", {}),
          ("evaluate", EVAL, EV, "out", "e.json", {}),
          ("experiments", EXP, EXQ, "out", "exp", {}),
          ("curves", CURV, CUQ, "out", "curves", {}))],
    ("train task= of 100 k characters", TRAIN, SMOKE + ["task=" + "x" * 100_000], None, {}),
    ("deploy robot= of 100 k characters", DEPLOY, DEP + ["robot=" + "x" * 100_000], None, {}),
    ("deploy commands=<binary file>", DEPLOY, DEP + ["commands={tmp}/bin.csv"],
     _binary_file("bin.csv"), {}),
    ("experiments seed=2 (for seeds=): runs, and says so", EXP, _with(EXQ, "seed=2"), None,
     {"timeout": 120}),
    ("curves add_to= a JSON list", CURV, CUQ + ["controllers=rl", "add_to={tmp}/list.json"],
     _json_file("list.json", []), {}),
    # The third probe's list: signals, a folder held by another run, a full disk, orphans.
    ("train SIGTERM while training", TRAIN, SMOKE,
     None, {"signal": (75, signal.SIGTERM), "timeout": 240, "keeps": "run/config.yaml"}),
    ("train SIGINT while training", TRAIN, SMOKE,
     None, {"signal": (75, signal.SIGINT), "timeout": 240, "keeps": "run/config.yaml"}),
    ("deploy SIGINT mid-run", DEPLOY, ["duration=120", "progress=false", "out={tmp}/s.json"],
     None, {"signal": (50, signal.SIGINT), "timeout": 180, "keeps": "s.json"}),
    ("deploy SIGTERM mid-run", DEPLOY, ["duration=120", "progress=false", "out={tmp}/s.json"],
     None, {"signal": (50, signal.SIGTERM), "timeout": 180, "keeps": "s.json"}),
    ("experiments jobs=2 SIGTERM mid-table", EXP,
     ["turning", "quick=true", "seeds=4", "jobs=2", "out={tmp}/exp"],
     None, {"signal": (70, signal.SIGTERM), "timeout": 240,
            "keeps": "exp/.experiments_runs.jsonl"}),
    ("experiments into an out= another experiments holds", EXP,
     ["turning", "quick=true", "seeds=4", "out={tmp}/exp"], None,
     {"holder": ["turning", "quick=true", "seeds=4", "out={tmp}/exp"], "timeout": 90}),
    ("train into a run dir another train holds", TRAIN, SMOKE, None,
     {"holder": SMOKE, "timeout": 120}),
    ("train overwrite=true into a run dir another train holds", TRAIN,
     SMOKE + ["overwrite=true"], None,
     {"holder": SMOKE, "timeout": 120, "keeps": "run/config.yaml"}),
    ("deploy out= on a full disk", DEPLOY, DEP + ["out={tmp}/full/s.json"], _full_disk, {}),
    ("experiments out= on a full disk", EXP, _with(EXQ, "out={tmp}/full/exp"), _full_disk, {}),
    ("train out= on a full disk", TRAIN, _with(SMOKE, "out={tmp}/full/run"), _full_disk, {}),
]


# --- running and classifying --------------------------------------------------------------------

class _Tail(threading.Thread):
    """Reads a pipe to its end, keeping the first and the last TAIL_BYTES and a byte count
    (a spinning process can print without end)."""

    def __init__(self, pipe):
        super().__init__(daemon=True)
        self.pipe, self.head, self.tail, self.count = pipe, b"", b"", 0

    def run(self):
        read = self.pipe.read1 if hasattr(self.pipe, "read1") else self.pipe.read
        while chunk := read(65536):
            self.count += len(chunk)
            if len(self.head) < TAIL_BYTES:
                self.head += chunk[: TAIL_BYTES - len(self.head)]
            self.tail = (self.tail + chunk)[-TAIL_BYTES:]

    def text(self):
        data = self.head if self.count <= TAIL_BYTES else self.head + b"\n...\n" + self.tail
        return data.decode("utf-8", "replace")


def _segments(text):
    """Non-empty, non-noise lines (a carriage return also ends one: progress bars)."""
    return [s.strip() for s in re.split(r"[\r\n]", text)
            if s.strip() and not s.strip().startswith(NOISE)]


def _progressing(stdout, stderr) -> bool:
    """Output that looks like work going on: something printed, and not the same line over and
    over (elapsed seconds aside)."""
    segs = _segments(stdout) + _segments(stderr)
    if not segs:
        return False
    norm = [re.sub(r"\d+(\.\d+)?\s*s\b", "<t>", s) for s in segs[-20:]]
    return not (len(norm) >= 5 and len(set(norm)) == 1)


def _stop_group(proc) -> None:
    """SIGTERM, then SIGKILL, to a probe's whole session (its process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            continue
        time.sleep(0.5)


def _group_alive(pgid: int) -> bool:
    """Whether any process of the process group is alive (not a zombie of ours)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _start(module, args, root, env):
    """(process, [stdout tail, stderr tail]): the command in its own session, its output read."""
    proc = subprocess.Popen([sys.executable, "-m", module, *args], cwd=root, env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    readers = [_Tail(proc.stdout), _Tail(proc.stderr)]
    for r in readers:
        r.start()
    return proc, readers


def run_probe(root: pathlib.Path, probe, env) -> dict:
    name, module, argv, setup, opts = probe
    timeout = opts.get("timeout", TIMEOUT_S)
    with tempfile.TemporaryDirectory(prefix="probe_") as tmp_name:
        tmp = pathlib.Path(tmp_name)
        try:
            teardown = setup(tmp, root) if setup else None
        except _Skip as why:
            return {"name": name, "module": module, "argv": argv, "class": "skipped",
                    "exit_code": None, "timed_out": False, "timeout_s": timeout,
                    "traceback_in_stderr": False, "last_stderr_line": str(why), "seconds": 0.0}
        try:
            return _run_staged(root, name, module, argv, opts, timeout, tmp, tmp_name, env)
        finally:
            if teardown is not None:
                teardown()


def _run_staged(root, name, module, argv, opts, timeout, tmp, tmp_name, env) -> dict:
    """run_probe's command in its staged temporary directory (see the module docstring)."""
    holder = None
    if "holder" in opts:  # the first command, holding the folder, until the probe is done
        holder, holder_readers = _start(
            module, [a.replace("{tmp}", tmp_name) for a in opts["holder"]], root, env)
        time.sleep(opts.get("holder_s", 20))
    args = [a.replace("{tmp}", tmp_name) for a in argv]
    t0 = time.perf_counter()
    proc, readers = _start(module, args, root, env)
    timed_out = False
    signalled = None  # the signal, once sent
    try:
        if "signal" in opts:  # sent to the command itself once it has started work
            after, sig = opts["signal"]
            try:
                proc.wait(timeout=after)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, sig)
                signalled = sig
        proc.wait(timeout=max(1.0, timeout - (time.perf_counter() - t0)))
    except subprocess.TimeoutExpired:
        timed_out = True
        _stop_group(proc)
    seconds = time.perf_counter() - t0
    orphans = False
    if not timed_out:
        deadline = time.perf_counter() + 5.0
        while _group_alive(proc.pid) and time.perf_counter() < deadline:
            time.sleep(0.2)
        orphans = _group_alive(proc.pid)
        if orphans:
            _stop_group(proc)
    if holder is not None:
        _stop_group(holder)
        for r in holder_readers:
            r.join(timeout=5)
    for r in readers:
        r.join(timeout=5)
    stdout, stderr = readers[0].text(), readers[1].text()
    code = None if timed_out else proc.returncode
    written = []
    if opts.get("bench"):
        bench = tmp / "bench"
        written = sorted(str(p.relative_to(tmp)) for p in bench.rglob("*") if p.is_file()) \
            if bench.is_dir() else []
    stdout, stderr = stdout.replace(tmp_name, "{tmp}"), stderr.replace(tmp_name, "{tmp}")
    err_lines = _segments(stderr)
    last = err_lines[-1][:200] if err_lines else ""
    lost = "keeps" in opts and not (tmp / opts["keeps"]).exists()
    cls = _classify(module, code, timed_out, orphans, lost, signalled, written, stdout, stderr,
                    last)
    if timed_out and not last:  # say what it was doing when stopped
        out_lines = _segments(stdout)
        last = ("(stdout) " + out_lines[-1])[:200] if out_lines else ""
    shown = [a if len(a) <= 200 else f"{a[:40]}... ({len(a):,} characters)" for a in argv]
    row = {"name": name, "module": module, "argv": shown, "class": cls, "exit_code": code,
           "timed_out": timed_out, "timeout_s": timeout, "orphans": orphans,
           "signal": None if signalled is None else signal.Signals(signalled).name,
           "traceback_in_stderr": "Traceback" in stderr,
           "last_stderr_line": last,
           "seconds": round(seconds, 1)}
    if opts.get("bench"):
        row["files_written"] = written
    if "expect_stdout" in opts:  # the intended answer is a report in the output, not an error
        row["expect_stdout"] = opts["expect_stdout"]
        row["stdout_has_expected"] = opts["expect_stdout"] in stdout
    return row


def _classify(module, code, timed_out, orphans, lost, signalled, written, stdout, stderr,
              last) -> str:
    """The probe's outcome class (the module docstring's list), first match in that order."""
    if timed_out:
        return "accepted" if _progressing(stdout, stderr) else "hang"
    if orphans:
        return "orphans"
    if "Traceback" in stderr:
        return "traceback"
    if lost:  # what the probe says must survive (the part done, the holder's run) is gone
        return "data loss"
    if signalled is not None and code in (130, 143) and last:
        return "stopped cleanly"
    if written or code == 0:
        return "accepted"
    if code == 4 and module == DEPLOY:
        return "fault reported"
    if code is not None and code > 0 and last:
        return "clear error"
    return "other"


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    if not argv or "=" in argv[0]:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    root = pathlib.Path(argv[0]).resolve()
    options = dict(a.split("=", 1) for a in argv[1:] if "=" in a)
    unknown = set(options) - {"out", "only"}
    if unknown or len(options) != len(argv) - 1:
        print(f"unknown arguments {argv[1:]}; allowed: out=<file.json> only=<substring>",
              file=sys.stderr)
        return 2
    if not (root / "src" / "rlmpc_jax").is_dir() or not (root / POLICY).is_file():
        print(f"{root}: not a checkout of rlmpc_jax (src/rlmpc_jax and {POLICY} needed)",
              file=sys.stderr)
        return 2
    out = pathlib.Path(options.get("out", "results/reliability/probes.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(root / "src"), PYTHONUNBUFFERED="1")
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    wanted = options.get("only", "").split("|")  # only=a|b: the probes naming a or b
    probes = [p for p in PROBES if any(w in p[0] for w in wanted)]
    rows = []
    t0 = time.perf_counter()
    for i, probe in enumerate(probes):
        row = run_probe(root, probe, env)
        rows.append(row)
        print(f"[{i + 1}/{len(probes)}] {row['name']}: {row['class']} ({row['seconds']} s) "
              f"{row['last_stderr_line'][:100]}", file=sys.stderr, flush=True)
        counts = {c: sum(r["class"] == c for r in rows) for c in CLASSES}
        result = {"checkout": str(root), "commit": commit, "python": sys.executable,
                  "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                              "processor": platform.processor() or platform.machine()},
                  "timeout_s": TIMEOUT_S, "total_s": round(time.perf_counter() - t0, 1),
                  "counts": counts, "probes": rows}
        # After every probe: a cut-off run keeps its rows.
        out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"commit {commit}, {len(rows)} probes, {result['total_s']} s\n")
    print("| class | count |\n|---|---|")
    for c in CLASSES:
        print(f"| {c} | {counts[c]} |")
    print("\n| probe | class | exit | s | last stderr line |\n|---|---|---|---|---|")
    for r in rows:
        msg = r["last_stderr_line"].replace("|", "\\|")
        print(f"| {r['name']} | {r['class']} | {r['exit_code']} | {r['seconds']} | {msg} |")
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
