"""The CPU loop's realtime factor of two source trees, side by side in one run.

    python tools/realtime_compare.py BEFORE_SRC AFTER_SRC [OUT_STEM] [--repeats N]

BEFORE_SRC, AFTER_SRC: folders holding the `rlmpc_jax` package (e.g. a `git worktree` of the
commit before a change, and `src`). Each case runs `python -m rlmpc_jax.deploy` in a fresh
process with that tree first on PYTHONPATH, the two trees alternating, N times each (default 3);
the table gives the median of the summary's `realtime_factor` (simulated time over the loop's
wall-clock, compilation before the clock) and of `mpc_step_ms_median` (a tick's control call).
Writes OUT_STEM.json and OUT_STEM.md (default results/bench/realtime_cpu), with the machine's
CPU count and the commits, and prints progress with an ETA.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

CASES = {
    "baseline, ideal": ["vx=1.0", "duration=4"],
    "policy running, ideal": ["policy=policies/a1_running.npz", "vx=2.0", "duration=4"],
    "baseline, twin": ["vx=1.0", "duration=4", "twin=realistic"],
    "policy turning_kalman, twin, kalman": ["policy=policies/a1_turning_kalman.npz", "yaw_rate=3",
                                            "duration=4", "twin=realistic", "estimator=kalman"],
}


def _run(src: str, argv: list) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "s.json"
        env = dict(os.environ, PYTHONPATH=str(pathlib.Path(src).resolve()))
        subprocess.run([sys.executable, "-m", "rlmpc_jax.deploy", *argv, "progress=false",
                        f"out={out}"], env=env, check=True, capture_output=True, text=True)
        return json.loads(out.read_text())


def _commit(src: str) -> str:
    try:
        return subprocess.run(["git", "-C", src, "rev-parse", "--short", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def main(argv) -> int:
    from rlmpc_jax import cli, script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    try:
        repeats, argv = script_cli.take_option(argv, "--repeats", cli.Number(1, 100, whole=True),
                                               3)
    except ValueError as err:
        print(f"realtime_compare: {err}", file=sys.stderr)
        return 2
    if len(argv) < 2:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    before, after = argv[0], argv[1]
    stem = pathlib.Path(argv[2] if len(argv) > 2 else "results/bench/realtime_cpu")
    for src in (before, after):
        if not (pathlib.Path(src) / "rlmpc_jax").is_dir():
            print(f"realtime_compare: {src} holds no rlmpc_jax package", file=sys.stderr)
            return 2
    rows, total, done, start = [], len(CASES) * 2 * repeats, 0, time.perf_counter()
    for name, case in CASES.items():
        runs = {"before": [], "after": []}
        for _ in range(repeats):
            for label, src in (("before", before), ("after", after)):
                runs[label].append(_run(src, case))
                done += 1
                eta = (time.perf_counter() - start) / done * (total - done)
                print(f"[realtime] {done}/{total} {name} ({label}), ETA {eta:.0f} s", flush=True)
        row = {"case": name, "argv": case}
        for label in ("before", "after"):
            row[label] = {
                "realtime_factor": statistics.median(r["realtime_factor"] for r in runs[label]),
                "mpc_step_ms": statistics.median(r["mpc_step_ms_median"] for r in runs[label]),
                "all_realtime_factors": [r["realtime_factor"] for r in runs[label]]}
        rows.append(row)
    meta = {"cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(),
            "before": {"src": before, "commit": _commit(before)},
            "after": {"src": after, "commit": _commit(after)}, "repeats": repeats}
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    lines = [f"# The CPU loop's realtime factor, before and after ({meta['cpus']} CPUs, "
             f"median of {repeats} runs each, alternating; PIQP)", "",
             f"before: {meta['before']['commit']}, after: {meta['after']['commit']} "
             "(`tools/realtime_compare.py`)", "",
             "| case | realtime factor before | after | tick's call (ms) before | after |",
             "|---|---|---|---|---|"]
    for r in rows:
        b, a = r["before"], r["after"]
        lines.append(f"| {r['case']} | {b['realtime_factor']:.2f} | {a['realtime_factor']:.2f} | "
                     f"{b['mpc_step_ms']:.2f} | {a['mpc_step_ms']:.2f} |")
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
