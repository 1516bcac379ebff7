"""The same scenarios on two plants, cell by cell: a markdown table for docs/twin.md.

    python tools/compare_twins.py results/paper results/twin [out.md]

Reads <dir>/<scenario>.json of each directory (`python -m rlmpc_jax.experiments ... twin=...`),
pairs the cells (case, robot, controller) the two share, and prints, per cell, success k/n with
its 95 % Wilson interval, the metric over the runs that stayed up and the falls
(`experiments.table.describe_cell`) on each plant.
"""
from __future__ import annotations

import json
import pathlib
import sys

from rlmpc_jax.experiments import table

SCENARIOS = ("turning", "running", "run_steer", "payload", "offset_load", "stairs", "transfer")


def compare(first: pathlib.Path, second: pathlib.Path) -> str:
    def load(d):
        out = {}
        for name in SCENARIOS:
            path = d / f"{name}.json"
            if path.is_file():
                out[name] = json.loads(path.read_text())
        return out

    a, b = load(first), load(second)
    label_a = {r.get("twin", "ideal") for r in a.values()}
    label_b = {r.get("twin", "ideal") for r in b.values()}
    lines = [f"| scenario | case | controller | {first} (twin={'/'.join(sorted(label_a))}) | "
             f"{second} (twin={'/'.join(sorted(label_b))}) |", "|---|---|---|---|---|"]
    for name in SCENARIOS:
        if name not in a or name not in b:
            continue
        cells_b = {(c["case"], c["robot"], c["controller"]): c for c in b[name]["cells"]}
        for c in a[name]["cells"]:
            key = (c["case"], c["robot"], c["controller"])
            if key not in cells_b:
                continue
            case = c["case"] if c["robot"] == "a1" else f"{c['case']} {c['robot']}"
            lines.append(f"| {name} | {case} | {c['controller']} | {table.describe_cell(c)} | "
                         f"{table.describe_cell(cells_b[key])} |")
    return "\n".join(lines) + "\n"


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__)
    if len(argv) not in (2, 3):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    text = compare(pathlib.Path(argv[0]), pathlib.Path(argv[1]))
    if len(argv) == 3:
        pathlib.Path(argv[2]).write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
