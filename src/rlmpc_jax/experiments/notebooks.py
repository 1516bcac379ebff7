"""Execute the figure notebooks (nbclient) on a results directory and write their PNGs.

    python -m rlmpc_jax.experiments.notebooks [results=results/paper] [curves=results/curves]
        [figures=results/figures] [inplace=false]

Needs the `dev` extra (matplotlib, nbclient, nbformat, ipykernel). inplace=true saves the
executed notebooks (with their outputs) back to notebooks/. A notebook whose input is missing
stops before that figure is drawn (the figure already there is kept): one line naming the file,
exit 2.
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import sys

from rlmpc_jax import cli

NOTEBOOK_DIR = pathlib.Path(__file__).resolve().parents[3] / "notebooks"


class NotebookError(Exception):
    """A notebook that stopped (e.g. an input file missing): one line, the notebook's name and
    its error."""


def execute(results, figures, inplace: bool = False, names=None,
            curves="results/curves") -> list[pathlib.Path]:
    """Run every notebook (or `names`) against `results` (the paper's rows) and `curves` (the
    capability curves); returns the notebook paths run; NotebookError where one stops."""
    import nbclient
    import nbformat
    from nbclient.exceptions import CellExecutionError

    paths = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
    if names is not None:
        paths = [p for p in paths if p.stem in names]
    saved = {k: os.environ.get(k)
             for k in ("RLMPC_RESULTS", "RLMPC_CURVES", "RLMPC_FIGURES", "MPLBACKEND")}
    os.environ.update(RLMPC_RESULTS=str(pathlib.Path(results).resolve()),
                      RLMPC_CURVES=str(pathlib.Path(curves).resolve()),
                      RLMPC_FIGURES=str(pathlib.Path(figures).resolve()), MPLBACKEND="Agg")
    try:
        for path in paths:
            print(f"executing {path.name} on {results}", flush=True)
            notebook = nbformat.read(path, as_version=4)
            client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                             resources={"metadata": {"path": str(path.parent)}})
            try:
                client.execute()
            except CellExecutionError as err:
                raise NotebookError(f"{path.name}: {err.ename}: {err.evalue}") from None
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
                           help="the paper experiments' folder the notebooks read")
    curves: str = cli.arg("results/curves", cli.Text(),
                          help="the capability curves' folder (capability.ipynb)")
    figures: str = cli.arg("results/figures", cli.folder(),
                           help="the folder the figures (PNG) are written to")
    inplace: str = cli.arg("false", cli.Text(about="true|false"),
        help="true: save the executed notebooks (with outputs) back to notebooks/")


_BAD = "bad argument {item!r}; allowed: {keys}"


def main(argv=None, names=None) -> int:
    """`python -m rlmpc_jax.experiments.notebooks ...`: the exit status (0; 2 bad arguments or a
    notebook stopped). names: run only these notebooks (stems; every one when None)."""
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
    try:
        execute(args.results, args.figures, args.inplace == "true", names=names,
                curves=args.curves)
    except NotebookError as err:
        print(f"notebooks: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
