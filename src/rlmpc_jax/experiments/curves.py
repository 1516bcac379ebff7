"""Capability curves: success rate against the command, both controllers, over seeds.

    python -m rlmpc_jax.experiments.curves <yaw|speed|payload|offset|stairs|heldout|all> [seeds=10]
        [jobs=1] [quick=false] [out=results/curves] [policies=policies]
        [estimator=truth|kalman|kalman_uneven] [twin=ideal|realistic]
        [controllers=baseline,rl|baseline|rl] [add_to=<curve JSON>] [riser=all|0.10|0.13|0.15]

One point = one command value, run for `seeds` seeds by the baseline (zero action) and the
RL-augmented MPC, each seed with its scenario's randomised conditions (`rlmpc_jax.conditions`).
Success at a point:
  yaw      yaw-rate command 4 … 10 rad/s (turning scenario, 2 rad/s² ramp, 10 s): no fall and a
           mean yaw rate over the summary window within 10 % of the command
  speed    forward command 2.0 … 4.0 m/s (running scenario, 0.67 m/s² ramp, 10 s): no fall and a
           mean forward speed over the window within 10 % of the command
  payload  0 … 30 kg in 2 kg steps at the trunk COM (A1, trot 0.3 m/s, 20 s): no fall. Success is
           not assumed monotone in the mass (the bisection it replaces did)
  offset   10 kg (A1) 0 … 10 cm ahead of the trunk origin, 5 cm up (trot 0.3 m/s, 10 s): no fall
  stairs   riser 5 … 15 cm × command 0.2 … 0.5 m/s (trot, 8 cm swing height, 20 s): no fall and
           the top step reached
  heldout  stairs no policy trained on (the terrain issue's held-out set): riser 10 / 13 / 15 cm
           × tread 25 / 30 / 35 cm, 6 steps up and 6 down, and a 15 cm curb (one step up onto a
           60 cm platform and down), × command 0.2 … 0.5 m/s; as stairs. With
           estimator=kalman_uneven, the zero-shot table on the estimate
Writes <out>/curve_<name>.json: every run's row (with its draw) and, per point and controller,
success k/n with a 95 % Wilson interval. `notebooks/capability.ipynb` plots them.

The held-out stairs run the policy trained on random blocks (`HELDOUT_POLICY_TASK`, task `blocks`):
no stair flight was in its training. The stairs curve runs the stairs task's policy.

controllers=baseline or controllers=rl runs one controller only, and add_to=<curve JSON> keeps
the other controller's points and rows from a file of the same curve, seeds, estimator, twin and
quick setting: a table split over two machines (the baseline does not depend on the policy).
riser= runs the held-out flights of one riser only (with add_to=, a table filled in parts).
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

from rlmpc_jax import cli, files, scene, signals
from rlmpc_jax.estimator import ESTIMATORS, flat_ground_only
from rlmpc_jax.experiments import ExperimentError, choice, runner, stats, whole
from rlmpc_jax.experiments.scenarios import (
    POLICY_TASK,
    Context,
    _cases,
    payload_args,
    running_args,
    stairs_args,
    stairs_terrain,
    turning_args,
)
from rlmpc_jax.experiments.table import interval_text, policy_controller, verdict
from rlmpc_jax.policy import git_revision
from rlmpc_jax.twin import TWINS

CURVES = ("yaw", "speed", "payload", "offset", "stairs", "heldout")
# The held-out stairs are for the policy trained on random blocks only (Sec. III: foot reaction).
HELDOUT_POLICY_TASK = "blocks"
HELDOUT_RISERS = ("all", "0.10", "0.13", "0.15")  # riser=: the flights of one riser (m)
CONTROLLER_SETS = {"baseline,rl": ("baseline", "rl"), "baseline": ("baseline",), "rl": ("rl",)}


@dataclasses.dataclass(frozen=True)
class CurvesArgs:
    """`python -m rlmpc_jax.experiments.curves <curve|all> ... key=value ...`."""

    seeds: int = cli.arg(10, whole(1, 100),
                         help="seeds (randomised draws) per point and controller")
    jobs: int = cli.arg(1, whole(1, 256), help="runs in parallel processes")
    quick: str = cli.arg("false", cli.Text(about="true|false"),
                         help="true: short runs (a smoke test); false: the full scenarios")
    out: str = cli.arg("results/curves", cli.folder(), help="results folder (curve_<name>.json)")
    policies: str = cli.arg("policies", cli.Text(), help="the folder of the exported policies")
    estimator: str = cli.arg("truth", cli.Text(about="one of " + ", ".join(ESTIMATORS)),
        help="the state the controller runs on: the true state or a filter's estimate")
    twin: str = cli.arg("ideal", choice(TWINS),
                        help="the plant: the ideal robot or the realistic twin")
    controllers: str = cli.arg("baseline,rl", choice(tuple(CONTROLLER_SETS)),
        help="the controllers to run (one alone: with add_to=, a table in two halves)")
    add_to: str = cli.arg("", cli.Text(),
                          help="a curve JSON whose other controller's points and rows to keep")
    riser: str = cli.arg("all", choice(HELDOUT_RISERS),
                         help="heldout: the flights of one riser only (m)")
    names: tuple = ()  # the curves, in order

    def __post_init__(self):
        cli.check_fields(self)


def _names(word: str) -> tuple:
    if word == "all":
        return CURVES
    if word in CURVES:
        return (word,)
    raise ExperimentError(f"unknown curve {word!r}; allowed: {', '.join(CURVES)}, all")


POSITIONAL = cli.Positional("names", _names, CURVES + ("all",), "curve",
                            "the capability curves to run, in order")


def parse(argv) -> CurvesArgs:
    """The command line -> CurvesArgs; ExperimentError with one line."""
    try:
        values = cli.parse_values(argv, CurvesArgs,
                                  cli.Messages(unknown="unknown option {key!r}; allowed: {keys}"),
                                  positional=POSITIONAL)
    except ValueError as err:
        raise ExperimentError(str(err)) from None
    if not values["names"]:
        raise ExperimentError(f"name a curve: {', '.join(CURVES)}, or all")
    args = CurvesArgs(**values)
    if args.quick not in ("true", "false") or args.estimator not in ESTIMATORS:
        raise ExperimentError(f"quick={args.quick!r} (true, false), estimator={args.estimator!r} "
                              f"({', '.join(ESTIMATORS)})")
    if args.riser != "all" and args.names != ("heldout",):
        raise ExperimentError(f"riser={args.riser} is for the heldout curve alone "
                              f"(got {', '.join(args.names)})")
    off_flat = [n for n in ("stairs", "heldout") if n in args.names]
    if flat_ground_only(args.estimator) and off_flat:
        raise ExperimentError(f"estimator={args.estimator} with {', '.join(off_flat)}: the "
                              f"filter assumes flat ground; run them with "
                              f"estimator=kalman_uneven or estimator=truth")
    return args


@dataclasses.dataclass(frozen=True)
class Point:
    """One point of a curve: its parameters, the scenario's deploy settings (`scenarios`) and the
    success rule."""

    params: dict
    args: list
    task: str
    draw: str
    robot: str = "a1"
    extras: tuple = ()
    extra_params: tuple = ()
    track: tuple | None = None  # (row metric, command): success needs metric within 10 % of it


def points(curve: str, ctx: Context, only_riser: str = "all") -> list[Point]:
    """The points of `curve` (quick: the ends and the middle only); only_riser: the heldout
    flights of that riser only (one of HELDOUT_RISERS; the curb is a 15 cm riser)."""
    def thin(values):
        return [values[0], values[len(values) // 2], values[-1]] if ctx.quick else values

    if curve == "yaw":
        return [Point({"yaw_rate": r}, turning_args(ctx, +1, r), POLICY_TASK["turning"], "turning",
                      track=("abs_mean_yaw_rate", r))
                for r in thin([4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])]
    if curve == "speed":
        return [Point({"vx": v}, running_args(ctx, v), POLICY_TASK["running"], "running",
                      track=("mean_vx_body", v))
                for v in thin([2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5, 3.75, 4.0])]
    if curve == "payload":
        return [Point({"payload_kg": m}, payload_args(ctx, m), POLICY_TASK["payload"], "payload")
                for m in thin([float(m) for m in range(0, 31, 2)])]
    if curve == "offset":
        duration = ctx.duration(10.0, 3.0)
        return [Point({"offset_m": x}, [("gait", "trot"), ("vx", 0.3), ("duration", duration),
                                        ("payload_kg", 10), ("payload_offset", (x, 0, 0.05))],
                      POLICY_TASK["offset_load"], "offset_load", extras=("attitude",))
                for x in thin([0.0, 0.02, 0.04, 0.06, 0.08, 0.10])]
    if curve == "stairs":
        out = []
        for riser in thin([0.05, 0.07, 0.09, 0.11, 0.13, 0.15]):
            top_x = stairs_terrain(riser)[1]
            for vx in thin([0.2, 0.3, 0.4, 0.5]):
                out.append(Point({"riser_m": riser, "vx": vx},
                                 stairs_args(ctx, vx) + [("terrain", "stairs"),
                                                         ("step_height", riser)],
                                 POLICY_TASK["stairs"], "stairs", extras=("terrain",),
                                 extra_params=(("top_x", top_x),)))
        return out
    if curve == "heldout":
        flights = [(riser, tread, 6) for riser in thin([0.10, 0.13, 0.15])
                   for tread in thin([0.25, 0.30, 0.35])] + [(0.15, 0.30, 1)]  # the curb
        if only_riser != "all":
            flights = [f for f in flights if abs(f[0] - float(only_riser)) < 1e-9]
        out = []
        for riser, tread, steps in flights:
            top_x = stairs_terrain(riser, tread, steps)[1]
            for vx in thin([0.2, 0.3, 0.4, 0.5]):
                out.append(Point({"riser_m": riser, "tread_m": tread, "steps": steps, "vx": vx},
                                 stairs_args(ctx, vx) + [("terrain", "stairs"),
                                                         ("step_height", riser),
                                                         ("step_length", tread),
                                                         ("num_steps", steps)],
                                 HELDOUT_POLICY_TASK, "stairs", extras=("terrain",),
                                 extra_params=(("top_x", top_x),)))
        return out
    raise ValueError(f"unknown curve {curve!r}; allowed: {', '.join(CURVES)}, all")


def point_success(point: Point, row: dict) -> bool:
    if not row.get("success"):
        return False
    if point.track is None:
        return True
    metric, command = point.track
    value = row.get(metric)
    return value is not None and abs(value - command) <= 0.1 * abs(command)


def run_curve(curve: str, ctx: Context, jobs: int = 1, riser: str = "all",
              journal: runner.Journal | None = None) -> dict:
    """Run every point of `curve` (of `riser`'s flights) for ctx.controllers; the curve's JSON
    content. journal: finished runs kept (and reused) as they come (`runner.Journal`)."""
    pts = points(curve, ctx, riser)
    planned = []
    for i, p in enumerate(pts):
        tag = f"{curve}_{i}"
        specs, missing = _cases(ctx, p.draw, p.task, p.robot, p.args, tag, p.extras, p.extra_params,
                                draw=p.draw)
        planned.append((p, [dataclasses.replace(s, keep_series=False) for s in specs], missing))
    everything = [s for _, specs, _ in planned for s in specs]
    print(f"curve {curve}: {len(pts)} points, {len(everything)} runs "
          f"({sum(s.sim_s for s in everything):.0f} s simulated), {jobs} job(s)", flush=True)
    results = runner.run_specs(everything, jobs, f"curve {curve}", journal=journal)
    out_points, rows, cursor = [], [], 0
    for p, specs, missing in planned:
        chunk = [row for row, _ in results[cursor:cursor + len(specs)]]
        cursor += len(specs)
        for row in chunk:
            row["params"] = p.params
            row["success"] = point_success(p, row)
            status = policy_controller(row)  # the policy's fingerprint, as the paper table's
            if status is not None:
                row["policy_controller"] = status
        rows += chunk + [{**m, "params": p.params} for m in missing]
        for controller in ctx.controllers:
            mine = [r for r in chunk if r["controller"] == controller]
            c = stats.cell(mine)
            notes = sorted({m["status"] for m in missing if m["controller"] == controller})
            older = any(r.get("policy_controller") in ("older", "absent") for r in mine)
            out_points.append({"params": p.params, "controller": controller, "n": c["n"],
                               "success": c["success"], "rate": c["rate"],
                               "wilson95": c["wilson95"], "falls": c["falls"], "notes": notes,
                               **({"older_controller": True} if older else {})})
    return {"curve": curve, "quick": ctx.quick, "seeds": ctx.seeds, "estimator": ctx.estimator,
            "twin": ctx.twin, "policies_dir": str(ctx.policies_dir), "points": out_points,
            "rows": rows}


def heldout_table(result: dict) -> str:
    """The held-out stairs curve as a markdown table: a row per flight (riser, tread, steps), a
    column per commanded speed, each cell both controllers' k/n with its 95 % Wilson interval and
    falls; **climbs** marks a cell where the RL-augmented controller's interval lies wholly above
    the baseline's (`table.verdict`), "—" a controller without rows."""
    cells = {}
    for p in result["points"]:
        q = p["params"]
        cells[(q["riser_m"], q["tread_m"], q["steps"]), q["vx"], p["controller"]] = p
    flights = sorted({f for f, _, _ in cells}, key=lambda f: (f[0], f[2] == 1, f[1]))
    speeds = sorted({v for _, v, _ in cells})

    def text(p):
        if p is None or not p["n"]:
            return "—"
        falls = f", {p['falls']} fell" if p["falls"] else ""
        return f"{p['success']}/{p['n']} {interval_text(p['wilson95'])}{falls}"

    head = "| riser | tread | steps | " + " | ".join(f"{v:g} m/s: RL · baseline" for v in speeds)
    lines = [head + " |", "|---|---|---|" + "---|" * len(speeds)]
    climbs = 0
    for f in flights:
        row = []
        for v in speeds:
            rl, base = cells.get((f, v, "rl")), cells.get((f, v, "baseline"))
            mark = ""
            if verdict(rl, base) == "supported (success)":  # the paper table's rule
                mark, climbs = "**climbs** ", climbs + 1
            row.append(f"{mark}{text(rl)} · {text(base)}")
        lines.append(f"| {100 * f[0]:.0f} cm | {100 * f[1]:.0f} cm | {f[2]} | "
                     + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"{climbs} of {len(flights) * len(speeds)} cells: the RL-augmented controller "
                 f"climbs where the baseline does not (its 95 % interval wholly above the "
                 f"baseline's). Success: no fall and the trunk past the top of the flight. "
                 f"{result['seeds']} seeds a cell, estimator={result['estimator']}, "
                 f"twin={result['twin']}.")
    return "\n".join(lines) + "\n"


def _other_half(args: CurvesArgs, ctx: Context) -> dict | None:
    """The add_to= file's content, checked to be a run of the same curve and settings
    (ExperimentError names what differs); None without add_to=."""
    if not args.add_to:
        return None
    if len(args.names) != 1 or args.controllers == "baseline,rl":
        raise ExperimentError(f"add_to={args.add_to!r} needs one curve and controllers=baseline "
                              f"or controllers=rl (got {', '.join(args.names)}, "
                              f"controllers={args.controllers})")
    path = pathlib.Path(args.add_to)
    try:
        other = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ExperimentError(f"add_to={args.add_to!r}: not a readable curve JSON "
                              f"({err})") from None
    if (not isinstance(other, dict) or not isinstance(other.get("points"), list)
            or not isinstance(other.get("rows"), list)):
        raise ExperimentError(f"add_to={args.add_to!r}: not a curve file (it needs the lists "
                              f"'points' and 'rows' that experiments.curves writes)")
    mine = {"curve": args.names[0], "quick": ctx.quick, "seeds": ctx.seeds,
            "estimator": ctx.estimator, "twin": ctx.twin}
    differ = [f"{k}={other.get(k)!r} (here {v!r})" for k, v in mine.items() if other.get(k) != v]
    if differ:
        raise ExperimentError(f"add_to={args.add_to!r} is another run: {', '.join(differ)}")
    return other


def _key(item: dict) -> tuple:
    return json.dumps(item.get("params"), sort_keys=True), item.get("controller")


def merge(other: dict, result: dict) -> dict:
    """`result` (one controller's run, of some or all points) with the points and rows of `other`
    that it did not run (by point and controller), in the curve's order of points, baseline
    first; each part's command and wall time kept under "parts"."""
    ran = {_key(p) for p in result["points"]}
    points = result["points"] + [p for p in other["points"] if _key(p) not in ran]
    order = {}  # each point's first place in the curve
    for p in other["points"] + result["points"]:
        order.setdefault(_key(p)[0], len(order))
    points.sort(key=lambda p: (order[_key(p)[0]], p["controller"] != "baseline"))
    rows = [r for r in other["rows"] if _key(r) not in ran] + result["rows"]
    parts = other.get("parts") or [{"command": other.get("command"),
                                    "wall_s": other.get("wall_s")}]
    parts = parts + [{"command": result["command"], "wall_s": result["wall_s"]}]
    return {**result, "points": points, "rows": rows, "parts": parts,
            "policies_dir": (result["policies_dir"] if "rl" in {c for _, c in ran}
                             else other["policies_dir"]),
            "wall_s": sum(p["wall_s"] or 0.0 for p in parts)}


@signals.stops_cleanly("curves", runner.KEPT_ON_SIGNAL)
def main(argv=None) -> int:
    """`python -m rlmpc_jax.experiments.curves ...`: the exit status (0; 2 bad arguments)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = parse(argv)
    except ExperimentError as err:
        print(f"curves: {err}", file=sys.stderr)
        return 2
    from rlmpc_jax.deploy.loop import run_calls_inline

    run_calls_inline(args.estimator)  # before the process's first computation
    names, jobs = args.names, args.jobs
    out = pathlib.Path(args.out)
    ctx = Context(policies_dir=pathlib.Path(args.policies), quick=args.quick == "true",
                  seeds=args.seeds, estimator=args.estimator, twin=args.twin,
                  controllers=CONTROLLER_SETS[args.controllers])
    try:
        other = _other_half(args, ctx)
    except ExperimentError as err:
        print(f"curves: {err}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    scene.log_mujoco_into(out)  # the runs of jobs=1 (a worker's deploy sets its own)
    try:  # one curves process a folder: two would share the journals and the curve files
        with files.folder_lock(out, LOCK_FILE, "curves run"):
            _run_curves(names, ctx, jobs, args, other, out, argv)
    except files.FolderBusy as err:
        print(f"curves: {err}", file=sys.stderr)
        return 2
    return 0


LOCK_FILE = ".curves.lock"


def _run_curves(names, ctx: Context, jobs: int, args, other: dict | None, out: pathlib.Path,
                argv: list[str]) -> None:
    """Each named curve run (its finished runs journaled), merged onto `other` (add_to=) and
    written to out/curve_<name>.json."""
    for name in dict.fromkeys(names):
        t = time.perf_counter()
        # A kill keeps the finished runs: the same command again runs only the rest.
        journal = runner.Journal(out / f".curve_{name}_runs.jsonl", git_revision())
        result = run_curve(name, ctx, jobs, args.riser, journal)
        result["wall_s"] = time.perf_counter() - t
        result["command"] = "python -m rlmpc_jax.experiments.curves " + " ".join(argv)
        if other is not None:
            result = merge(other, result)
        path = files.write_atomic(out / f"curve_{name}.json",
                                  json.dumps(result, indent=1, default=float))
        if name == "heldout":
            files.write_atomic(out / "curve_heldout.md", heldout_table(result))
        journal.remove()
        for p in result["points"]:
            print(f"  {p['controller']:>8s} {p['params']}: {p['success']}/{p['n']} "
                  f"{interval_text(p['wilson95'])}", flush=True)
        print(f"wrote {path} ({result['wall_s']:.0f} s)", flush=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
