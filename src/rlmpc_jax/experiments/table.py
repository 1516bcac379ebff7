"""results/paper_table.md: our numbers beside the paper's (SPEC §6), from the scenario JSONs."""
from __future__ import annotations

import json
import pathlib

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
    "turning": "turn in place, yaw command ramp to ±7 rad/s (A1)",
    "running": "run, command ramp to 3.5 m/s (A1)",
    "run_steer": "run 2.5 m/s then steer 0.5 rad/s (A1)",
    "payload": "trot 0.3 m/s with the largest payload surviving, A1-trained policy",
    "offset_load": "offset load 10 cm ahead of the COM: Go1 5 kg, A1 10 kg",
    "stairs": "blind stairs 13 cm, swing height 8 cm; random blocks (A1)",
    "transfer": "A1 policies zero-shot on Go1 / AlienGo",
    "compute": "compute per call on the CPU that ran the experiments (2-core development machine for the committed table)",
}


def _ok(rows, controller):
    return [r for r in rows if r["controller"] == controller and r.get("status") == "ok"]


def _missing(rows, controller):
    notes = sorted({r["status"] for r in rows if r["controller"] == controller and r.get("status") != "ok"})
    return "not run: " + "; ".join(notes) if notes else "—"


def _survival(rows):
    return f"{sum(r['survived'] for r in rows)}/{len(rows)} survived"


def _fmt(value, spec=".2f"):
    return "—" if value is None else format(value, spec)


def _top(r) -> str:
    return "reached the top" if r["reached_top"] else "did not reach the top"


def describe(name: str, rows: list, controller: str) -> str:
    ok = _ok(rows, controller)
    if not ok:
        return _missing(rows, controller)
    several_seeds = any(r["seed"] for r in ok)

    def label(r, *names):
        """'<names> [seed k]: ' (the seed only when several were run), '' when there is nothing to say."""
        parts = [*names, f"seed {r['seed']}"] if several_seeds else list(names)
        return " ".join(parts) + ": " if parts else ""

    if name == "turning":
        peak = max(r["peak_yaw_rate"] for r in ok)
        means = ", ".join(f"{label(r, r['case'])}mean {r['mean_yaw_rate']:+.1f}" + ("" if r["survived"] else
                          f" (fell {r['time_to_fall_s']:.1f} s)") for r in ok)
        return f"peak {peak:.1f} rad/s; {means}"
    if name == "running":
        return "; ".join(f"{label(r)}peak {r['peak_vx_body']:.2f} m/s, "
                         + ("survived" if r["survived"] else f"fell at {r['time_to_fall_s']:.1f} s") for r in ok)
    if name == "run_steer":
        return "; ".join(f"{label(r)}while steering: mean {_fmt(r['steer_vx_mean'])} m/s, min {_fmt(r['steer_vx_min'])} "
                         f"m/s, yaw {_fmt(r['steer_yaw_rate_mean'])} rad/s" +
                         ("" if r["survived"] else f" (fell at {r['time_to_fall_s']:.1f} s)") for r in ok)
    if name == "payload":
        return ", ".join(f"{r['robot']} {r['max_payload_kg']:.1f} kg" for r in ok)
    if name == "offset_load":
        return "; ".join(f"{label(r, r['robot'], r['case'])}pitch {r['pitch_mean_deg']:+.1f}°, roll "
                         f"{r['roll_mean_deg']:+.1f}°" + ("" if r["survived"] else
                         f", fell at {r['time_to_fall_s']:.1f} s") for r in ok)
    if name == "stairs":
        st = [r for r in ok if r["case"] == "stairs13cm"]
        bl = [r for r in ok if r["case"] == "blocks"]
        parts = [f"stairs: {_top(r)}, {r['distance_m']:.2f} m, {r['trap_events']} trapped swings"
                 + ("" if r["survived"] else f", fell at {r['time_to_fall_s']:.1f} s") for r in st]
        if bl:  # crossed: 3 m into the blocks and standing at the end of the run
            crossed = sum(r["reached_top"] and r["survived"] for r in bl)
            fell_past = sum(r["reached_top"] and not r["survived"] for r in bl)
            parts.append(f"blocks: {crossed}/{len(bl)} crossed"
                         + (f" ({fell_past} more made 3 m, then fell)" if fell_past else "")
                         + f", {sum(r['trap_events'] for r in bl) / len(bl):.1f} trapped swings per run")
        return "; ".join(parts)
    if name == "transfer":
        # Stairs runs carry the stairs metrics (in results made since they were added).
        return "; ".join(f"{r['robot']} {r['case'].split('_')[0]}: " + ("survived" if r["survived"] else
                         f"fell {r['time_to_fall_s']:.1f} s")
                         + (f", {_top(r)} ({r['distance_m']:.2f} m)" if "reached_top" in r else "")
                         for r in ok)
    if name == "compute":
        parts = []
        for r in ok:
            if r["case"].startswith("mpc_"):
                parts.append(f"MPC {r['case'][4:].upper()} {r['mpc_solve_ms_median']:.2f} ms "
                             f"(step with leg control {r['mpc_step_ms_median']:.2f} ms)")
            else:
                parts.append(f"policy {r['policy_ms_median']:.3f} ms")
        return "; ".join(parts)
    return "—"


def paper_table(results_dir) -> str:
    results_dir = pathlib.Path(results_dir)
    lines = ["# The paper's results (SPEC §6, hardware) beside ours (simulation, CPU deployment loop, PIQP)",
             "",
             "Regenerated by `python -m rlmpc_jax.experiments all out=results/paper table=results/paper_table.md`. Baseline = the MPC with "
             "the zero action; RL-augmented = the A1 policy of the task from `policies/`.",
             "",
             "| experiment | paper: RL-augmented | paper: baseline | ours: RL-augmented | ours: baseline |",
             "|---|---|---|---|---|"]
    notes, policy_files = [], []
    for name, title in TITLES.items():
        path = results_dir / f"{name}.json"
        paper_rl, paper_base = PAPER[name]
        if not path.is_file():
            lines.append(f"| {title} | {paper_rl} | {paper_base} | not run | not run |")
            continue
        result = json.loads(path.read_text())
        rows = result["rows"]
        if name == "compute":
            ours_rl = describe(name, [r for r in rows if r["case"] == "policy_inference"], "rl")
            ours_base = describe(name, [r for r in rows if r["case"] != "policy_inference"], "baseline")
        else:
            ours_rl, ours_base = describe(name, rows, "rl"), describe(name, rows, "baseline")
        lines.append(f"| {title} | {paper_rl} | {paper_base} | {ours_rl} | {ours_base} |")
        if result.get("quick"):
            notes.append(name)
        files = sorted({r["policy_file"] for r in rows if r.get("policy_file")})
        if files:
            estimator = result.get("estimator", "truth")
            policy_files.append(f"{name} {', '.join(files)}" + (f" ({estimator})" if estimator != "truth" else ""))
    if notes:
        lines += ["", f"Quick (shortened) runs: {', '.join(notes)}; not comparable to the paper."]
    if policy_files:
        lines += ["", f"Policy files of the RL-augmented rows (state estimate where not the true state): "
                      f"{'; '.join(policy_files)}."]
    return "\n".join(lines) + "\n"
