"""The paper table (results/paper_table.md: the twin's, results/twin; results/paper_table_ideal.md:
the ideal plant's, results/paper): our distributions beside the paper's claims (Sec. III), from the
scenario JSONs.

Each cell of ours is one case × robot × controller over its seeds: success k/n with a 95 % Wilson
interval, the scenario's metric (mean ± std, 5th percentile) over the runs that stayed up, and the
falls apart with their time to fall. The verdict compares the RL-augmented and the baseline cells:
"supported" only where the two success intervals do not overlap (RL higher), or, where both
succeed alike, where the 95 % intervals of the metric's mean do not overlap in the paper's
direction (Student-t intervals, two runs up at least on each side); otherwise it says the
intervals overlap. Turning's metric is the magnitude of the mean yaw rate (both signs).
"""
from __future__ import annotations

import json
import pathlib
import sys

from rlmpc_jax.experiments import stats

PAPER = {
    "turning": ("peak 8.5 rad/s, mean ≈ 7", "fails at once"),
    "running": ("peak ≈ 3 m/s", "fails within a few steps"),
    "run_steer": ("tracks 2.5 m/s while steering", "peaks ≈ 2 m/s, slows to 1 m/s"),
    "payload": ("A1 10 kg, Go1 7 kg, AlienGo 10 kg", "—"),
    "offset_load": ("pitch held level", "pitches over"),
    "stairs": ("climbs", "feet trapped"),
    "transfer": ("(same policies on Go1/AlienGo: payload row)", "—"),
    "compute": ("policy ≈ 1 ms, MPC ≈ 3 ms (Raspberry Pi 4)", "—"),
}
TITLES = {
    "turning": "turn in place, yaw command ramp to ±7 rad/s, 10 s (A1)",
    "running": "run, command ramp to 3.5 m/s, 10 s (A1)",
    "run_steer": "run 2.5 m/s then steer 0.5 rad/s (A1)",
    "payload": "trot 0.3 m/s for 20 s with the paper's payload at the COM, A1-trained policy",
    "offset_load": "offset load 10 cm ahead of the trunk origin, 5 cm up (COM within 1 cm of the "
                   "origin): Go1 5 kg, A1 10 kg, 10 s",
    "stairs": "blind stairs 13 cm, swing height 8 cm, 20 s; random blocks (A1)",
    "transfer": "A1 policies zero-shot on Go1 / AlienGo",
    "compute": "compute per call on the CPU that ran the experiments",
}
# The metric each scenario's cells summarise over the runs that stayed up, its label, unit and
# the direction the paper's claim goes (+1: RL higher is better, -1: lower is better).
CELL_METRIC = {"turning": "abs_mean_yaw_rate", "running": "peak_vx_body",
               "run_steer": "steer_vx_mean", "offset_load": "abs_pitch_deg", "stairs": "distance_m"}
METRIC_TEXT = {"abs_mean_yaw_rate": ("mean yaw rate", "rad/s", +1),
               "peak_vx_body": ("peak speed", "m/s", +1),
               "steer_vx_mean": ("speed while steering", "m/s", +1),
               "abs_pitch_deg": ("mean pitch (magnitude)", "°", -1),  # nose up or down
               "distance_m": ("distance", "m", +1)}
SUCCESS_TEXT = {"stairs": "no fall and the top reached (blocks: 3 m)",
                "transfer": "no fall (stairs: and the top reached)"}


def cells(name: str, rows: list) -> list[dict]:
    """The scenario's cells (case × robot × controller) with their statistics (`stats.cell`)."""
    keys = list(dict.fromkeys((r["case"], r["robot"], r["controller"]) for r in rows))
    out = []
    for case, robot, controller in keys:
        members = [r for r in rows
                   if (r["case"], r["robot"], r["controller"]) == (case, robot, controller)]
        notes = sorted({r["status"] for r in members if r.get("status") != "ok"})
        older = any(policy_controller(r) in ("older", "absent") for r in members)
        out.append({"case": case, "robot": robot, "controller": controller, "notes": notes,
                    **({"older_controller": True} if older else {}),
                    **stats.cell(members, CELL_METRIC.get(name))})
    return out


_STATUS_OF_FILE: dict = {}


def policy_controller(row: dict) -> str | None:
    """The controller fingerprint status of a row's policy (`policy.controller_status`:
    "current", "older", "absent"); None for a row without a policy. A row records it
    ("policy_controller", written by the experiments since the fingerprint exists); a row written
    before (the field absent) is judged by the policy file its argv names as that file is now,
    and counts as unmarked (None) where that file is not there."""
    if "policy_controller" in row:
        return row["policy_controller"]
    path = next((a[len("policy="):] for a in row.get("argv", ()) if a.startswith("policy=")),
                "none")
    if path == "none":
        return None
    try:
        stat = pathlib.Path(path).stat()
    except OSError:
        return None
    key = (path, stat.st_mtime_ns, stat.st_size)  # a rewritten file is read again
    if key not in _STATUS_OF_FILE:
        from rlmpc_jax import policy as policy_lib

        try:
            _STATUS_OF_FILE[key] = policy_lib.controller_status(policy_lib.load_npz(path))
        except policy_lib.PolicyFileError:
            _STATUS_OF_FILE[key] = None
    return _STATUS_OF_FILE[key]


def interval_text(interval) -> str:
    """A 95 % interval as the tables write it: '[70–97 %]'; one decimal where it is narrower than
    5 points (an MJX cell of 1024 envs: '[82.6–87.0 %]', not '[83–87 %]' or '[100–100 %]')."""
    lo, hi = interval
    digits = 1 if hi - lo < 0.05 else 0
    return f"[{100 * lo:.{digits}f}–{100 * hi:.{digits}f} %]"


def gap_text(points: float) -> str:
    """A success-rate gap in whole points with its sign: '+5', '-6'; '+0' for |gap| < 0.5."""
    return f"{round(points):+d}"


OLDER_MARK = "†"
OLDER_NOTE = (f"{OLDER_MARK} policy trained on an older controller (its controller fingerprint "
              "is absent or differs from today's: `policy.controller_mismatch`).")


def describe_cell(c: dict) -> str:
    """'<case> <robot>: 18/20 [70–97 %]; peak speed 3.25 ± 0.04 m/s (p5 3.19); 2 falls at …',
    with OLDER_MARK after it where the cell's policy was trained on an older controller."""
    text = _describe(c)
    return f"{text} {OLDER_MARK}" if c.get("older_controller") else text


def _describe(c: dict) -> str:
    if c["n"] == 0:
        return f"not run: {'; '.join(c['notes'])}" if c["notes"] else "not run"
    text = f"{c['success']}/{c['n']} {interval_text(c['wilson95'])}"
    values = c.get("values")
    if values is not None:
        label, unit, _ = METRIC_TEXT[c["metric"]]
        text += (f"; {label} {values['mean']:.2f} ± {values['std']:.2f} {unit} "
                 f"(p5 {values['p5']:.2f})"
                 if values["n"] > 1 else f"; {label} {values['mean']:.2f} {unit} (one run up)")
    if c["falls"]:
        t = c["time_to_fall"]
        text += (f"; {c['falls']} fell at {t['mean']:.1f} s" if c["falls"] == 1 else
                 f"; {c['falls']} fell, at {t['mean']:.1f} ± {t['std']:.1f} s")
    if c["notes"]:
        text += f" ({'; '.join(c['notes'])})"
    return text


def verdict(rl: dict | None, base: dict | None) -> str:
    """Whether the RL-augmented cell beats the baseline cell beyond the intervals."""
    if not rl or not base or rl["n"] == 0 or base["n"] == 0:
        return "not run"
    if rl["wilson95"][0] > base["wilson95"][1]:
        return "supported (success)"
    if base["wilson95"][0] > rl["wilson95"][1]:
        return "contradicted: baseline succeeds more"
    a, b = rl.get("values"), base.get("values")
    if (a is not None and b is not None and a["ci95"] is not None and b["ci95"] is not None
            and stats.intervals_apart(a["ci95"], b["ci95"])):
        label, _, direction = METRIC_TEXT[rl["metric"]]
        better = (a["mean"] - b["mean"]) * direction > 0
        return (f"supported on {label}; success intervals overlap" if better else
                f"contradicted on {label}: baseline better")
    return "not supported: intervals overlap"


def _cell_label(c, several_robots):
    return f"{c['case']} {c['robot']}" if several_robots else c["case"]


def _describe_compute(rows, controller) -> str:
    ok = [r for r in rows if r["controller"] == controller and r.get("status") == "ok"]
    parts = []
    for r in ok:
        if r["case"].startswith("mpc_"):
            parts.append(f"MPC {r['case'][4:].upper()} {r['mpc_solve_ms_median']:.2f} ms "
                         f"(step with leg control {r['mpc_step_ms_median']:.2f} ms)")
        else:
            parts.append(f"policy {r['policy_ms_median']:.3f} ms")
    return "; ".join(parts) or "—"


def scenario_cells(result: dict) -> list[tuple[str, dict | None, dict | None]]:
    """[(label, rl cell, baseline cell)] of a scenario result, one per case × robot."""
    found = cells(result["scenario"], result["rows"])  # recomputed: the rows are the record
    several = len({c["robot"] for c in found}) > 1
    keys = list(dict.fromkeys((c["case"], c["robot"]) for c in found))
    out = []
    for case, robot in keys:
        pick = {c["controller"]: c for c in found if (c["case"], c["robot"]) == (case, robot)}
        label = _cell_label(pick.get("rl") or pick.get("baseline"), several)
        out.append((label, pick.get("rl"), pick.get("baseline")))
    return out


def _mjx_text(mjx: dict, rl: dict | None, base: dict | None) -> str:
    """'RL 19/1024 [..], gap +5 pts; base …' from the scenario's MJX cells (<name>_mjx.json)."""
    found = {(m["case"], m["robot"], m["controller"]): m for m in mjx.get("cells", [])}
    parts = []
    for c, name in ((rl, "RL"), (base, "base")):
        m = found.get((c["case"], c["robot"], c["controller"])) if c else None
        if m is not None and "success" not in m:  # the MJX case failed: say so
            parts.append(f"{name} {m.get('status', 'not run')}")
        elif m is not None:
            gap = f", gap {gap_text(100 * (m['rate'] - c['rate']))} pts" if c["n"] else ""
            parts.append(f"{name} {m['success']}/{m['n']} {interval_text(m['wilson95'])}{gap}")
    return "; ".join(parts) if parts else "—"


def _read_result(path: pathlib.Path, needs: tuple, skipped: list) -> dict | None:
    """A results JSON with the keys `needs`, or None (its file and why added to `skipped`): a
    corrupt or foreign file in the results folder costs its cells, not the table."""
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        skipped.append(f"{path.name} (unreadable: {type(err).__name__})")
        return None
    if not isinstance(result, dict) or any(k not in result for k in needs):
        skipped.append(f"{path.name} (not a results file: needs {', '.join(needs)})")
        return None
    return result


def paper_table(results_dir, command: str | None = None) -> str:
    """The paper table (markdown) from the scenario JSONs (and *_mjx.json) in results_dir; a
    file that cannot be read is left out, named in the table and on stderr."""
    results_dir = pathlib.Path(results_dir)
    skipped: list[str] = []
    results = {name: _read_result(results_dir / f"{name}.json", ("rows",), skipped)
               for name in TITLES if (results_dir / f"{name}.json").is_file()}
    results = {name: r for name, r in results.items() if r is not None}
    mjx_files = {path.name: _read_result(path, ("envs", "device", "cells"), skipped)
                 for path in sorted(results_dir.glob("*_mjx.json"))}
    lines = _preamble(results_dir, results, [m for m in mjx_files.values() if m is not None])
    notes, policy_files, older = [], [], False
    for name, title in TITLES.items():
        paper_rl, paper_base = PAPER[name]
        if name not in results:
            lines.append(f"| {title} | {paper_rl} | {paper_base} | — | not run | not run | — | — |")
            continue
        result = results[name]
        if name == "compute":
            lines.append(f"| {title} | {paper_rl} | {paper_base} | — | "
                         f"{_describe_compute(result['rows'], 'rl')} | "
                         f"{_describe_compute(result['rows'], 'baseline')} | — | — |")
            continue
        scenario_lines, scenario_older = _scenario_lines(
            title, PAPER[name], result, mjx_files.get(f"{name}_mjx.json") or {})
        lines += scenario_lines
        older = older or scenario_older
        if result.get("quick"):
            notes.append(name)
        files = sorted({r["policy_file"] for r in result["rows"] if r.get("policy_file")})
        if files:
            estimator = result.get("estimator", "truth")
            policy_files.append(f"{name} {', '.join(files)}"
                                + (f" ({estimator})" if estimator != "truth" else ""))
    lines += _closing_notes(older, notes, policy_files, skipped)
    if skipped:
        print(f"experiments: note: {results_dir}: not read: {'; '.join(skipped)}",
              file=sys.stderr)
    return "\n".join(lines) + "\n"


def _preamble(results_dir: pathlib.Path, results: dict, mjx_runs: list[dict]) -> list[str]:
    """The table's title, the commands that made it, its plant and how to read a cell, and the
    header row: the lines before the first scenario."""
    lines = ["# The paper's results (Sec. III, hardware) beside ours (simulation, CPU deployment "
             "loop, PIQP)", ""]
    commands = sorted({r.get("command") for r in results.values() if r.get("command")})
    if commands:
        lines.append("Regenerated by " + "; ".join(f"`{c}`" for c in commands) + ".")
    else:
        lines.append(f"Regenerated from the scenario JSONs in `{results_dir}`.")
    mjx_made = sorted({(m.get("command") or "—", m["envs"], m["device"]) for m in mjx_runs})
    if mjx_made:
        lines.append("MJX cells: "
                     + "; ".join(f"`{c}` ({n} envs on {d})" for c, n, d in mjx_made) + ".")
    seeds = sorted({r.get("seeds", 1) for n, r in results.items() if n != "compute"})
    twins = sorted({r.get("twin", "ideal") for n, r in results.items() if n != "compute"})
    plant = ("the ideal plant (`twin=ideal`: the MPC knows the exact mass and inertia, ideal "
             "motors, no latency)" if twins == ["ideal"] else
             "the robot twin `twin=" + "|".join(twins) + "` (`rlmpc_jax/twin.py`: motor "
             "envelopes, latency, the MPC's nominal model, sensor model)")
    return lines + [
        "", f"Plant: {plant}.",
        "",
        "Baseline = the MPC with the zero action; RL-augmented = the A1 policy of the task "
        "from `policies/`. Each cell: success k/n over the seeds with its 95 % Wilson "
        "interval; the metric as mean ± std (5th percentile) over the runs that stayed up; "
        "falls apart, with the time to fall. Success = no fall for the whole run (terrain: "
        "and the top reached). Each seed draws its friction, start pose, joint noise, gait "
        "start phase, a push and the payload position (`rlmpc_jax/conditions.py`). Seeds "
        f"per cell: {', '.join(map(str, seeds)) or '—'}. Verdict: *supported* only where the "
        "RL and baseline intervals do not overlap. MJX: the same case in the batched MJX env "
        "(ADMM), env i with seed i's draw: successes, 95 % interval, and the gap of its "
        "success rate to the CPU loop's (points).",
        "",
        "| experiment | paper: RL-augmented | paper: baseline | case | ours: RL-augmented | "
        "ours: baseline | MJX | verdict |",
        "|---|---|---|---|---|---|---|---|"]


def _scenario_lines(title: str, paper: tuple[str, str], result: dict,
                    mjx: dict) -> tuple[list[str], bool]:
    """One scenario's rows (a row per case; the title and the paper's cells on the first) and
    whether an RL cell ran a policy of an older controller."""
    paper_rl, paper_base = paper
    lines, older = [], False
    for i, (label, rl, base) in enumerate(scenario_cells(result)):
        first = i == 0
        older = older or bool(rl and rl.get("older_controller"))
        lines.append(f"| {title if first else ''} | {paper_rl if first else ''} | "
                     f"{paper_base if first else ''} | {label} | "
                     f"{describe_cell(rl) if rl else 'not run'} | "
                     f"{describe_cell(base) if base else 'not run'} | "
                     f"{_mjx_text(mjx, rl, base)} | "
                     f"{verdict(rl, base)} |")
    return lines, older


def _closing_notes(older: bool, quick: list[str], policy_files: list[str],
                   skipped: list[str]) -> list[str]:
    """The notes under the table: the older-controller mark, quick runs, the policy files of
    the RL rows, the files that could not be read."""
    lines = []
    if older:
        lines += ["", OLDER_NOTE]
    if quick:
        lines += ["", f"Quick (shortened) runs: {', '.join(quick)}; not comparable to the paper."]
    if policy_files:
        lines += ["", "Policy files of the RL-augmented rows (state estimate where not the true "
                      f"state): {'; '.join(policy_files)}."]
    if skipped:
        lines += ["", f"Not read (left out of the table): {'; '.join(skipped)}."]
    return lines
