"""Execute the figure notebooks (nbclient) on a results directory and write their PNGs.

    python -m rlmpc_jax.experiments.notebooks [results=results/paper] [figures=results/figures]
        [inplace=false]

Needs the `dev` extra (matplotlib, nbclient, nbformat, ipykernel). inplace=true saves the
executed notebooks (with their outputs) back to notebooks/.
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import sys

from rlmpc_jax import cli

NOTEBOOK_DIR = pathlib.Path(__file__).resolve().parents[3] / "notebooks"


def execute(results, figures, inplace: bool = False, names=None) -> list[pathlib.Path]:
    """Run every notebook (or `names`) against `results`; returns the notebook paths run."""
    import nbclient
    import nbformat

    paths = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
    if names is not None:
        paths = [p for p in paths if p.stem in names]
    saved = {k: os.environ.get(k) for k in ("RLMPC_RESULTS", "RLMPC_FIGURES", "MPLBACKEND")}
    os.environ.update(RLMPC_RESULTS=str(pathlib.Path(results).resolve()),
                      RLMPC_FIGURES=str(pathlib.Path(figures).resolve()), MPLBACKEND="Agg")
    try:
        for path in paths:
            print(f"executing {path.name} on {results}", flush=True)
            notebook = nbformat.read(path, as_version=4)
            nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                    resources={"metadata": {"path": str(path.parent)}}).execute()
            if inplace:
                nbformat.write(notebook, path)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return paths


@dataclasses.dataclass(frozen=True)
class NotebooksArgs:
    """`python -m rlmpc_jax.experiments.notebooks` arguments."""

    results: str = cli.arg("results/paper", cli.Text(),
                           help="the results folder the notebooks read")
    figures: str = cli.arg("results/figures", cli.folder(),
                           help="the folder the figures (PNG) are written to")
    inplace: str = cli.arg("false", cli.Text(about="true|false"),
        help="true: save the executed notebooks (with outputs) back to notebooks/")


_BAD = "bad argument {item!r}; allowed: {keys}"


def main(argv=None) -> int:
    """`python -m rlmpc_jax.experiments.notebooks ...`: the exit status (0; 2 bad arguments)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = cli.parse(argv, NotebooksArgs, cli.Messages(not_pair=_BAD, unknown=_BAD, empty=_BAD))
    except ValueError as err:
        print(f"notebooks: {err}", file=sys.stderr)
        return 2
    if not pathlib.Path(args.results).is_dir():
        print(f"notebooks: results={args.results!r} is not a directory (run "
              f"python -m rlmpc_jax.experiments first)", file=sys.stderr)
        return 2
    execute(args.results, args.figures, args.inplace == "true")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
