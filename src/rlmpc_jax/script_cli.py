"""The command line of a script without a key=value schema (the scripts in tools/): its
--help from its docstring (`answer_doc_help`: usage lines, then the docstring) and its
`flag VALUE` options checked by the rules of `rlmpc_jax.cli` (`take_option`).
"""
from __future__ import annotations

from rlmpc_jax.cli import wants_help


def doc_usage(doc: str) -> list[str]:
    """The command lines of a script's docstring: its lines that start with `python ` (less a
    trailing # comment), each with its more indented continuation lines."""
    out, indent = [], None
    for line in doc.splitlines():
        text = line.split("  #")[0].rstrip()
        depth = len(line) - len(line.lstrip())
        if text.strip().startswith("python "):
            out.append(text.strip())
            indent = depth
        elif out and indent is not None and depth > indent and text.strip():
            out[-1] += " " + text.strip()
        else:
            indent = None
    return out


def doc_help_text(doc: str) -> str:
    """The --help text of a script without a key=value schema: `usage: <its first command
    line>`, its other command lines, then its docstring."""
    commands = doc_usage(doc) or ["python <script>"]
    lines = [f"usage: {commands[0]}"] + [f"       {c}" for c in commands[1:]]
    return "\n".join(lines + ["", doc.strip(), ""])


def take_option(argv, flag: str, rule, default):
    """(value, argv without it) of a script's `flag VALUE` (e.g. `--repeats 5`), the value
    checked by `rule` (e.g. cli.Number(1, 100, whole=True)); (default, argv) where the flag is not
    given. ValueError (one line) for a flag without a value or a value the rule refuses."""
    argv = list(argv)
    if flag not in argv:
        return default, argv
    k = argv.index(flag)
    if k + 1 >= len(argv):
        raise ValueError(f"{flag} takes a value: {rule.describe()}")
    return rule.parse(flag, argv[k + 1]), argv[:k] + argv[k + 2:]


def answer_doc_help(argv, doc: str, words: bool = True) -> None:
    """If the command line asks for help (--help, -h; with words, the bare word help): print
    `doc_help_text(doc)` to stdout and exit with status 0; else nothing."""
    if wants_help(argv, words):
        print(doc_help_text(doc), end="", flush=True)
        raise SystemExit(0)
