"""The benchmark CLIs' arguments: `rlmpc_jax.cli` rules in the benchmarks' wording. A bad value
ends the run with one line naming the key, the value and the allowed range, before any work
(and so before any result is written)."""
from __future__ import annotations

import sys

from rlmpc_jax import cli

MESSAGES = cli.Messages(
    not_pair="argument {item!r} is not key=value; allowed keys: {sorted_keys}",
    unknown="unknown argument {key!r}; allowed: {sorted_keys}")


class Refusal(SystemExit):
    """A bad argument: exit status 2, as every other command's (the message, one line, is
    printed to stderr when raised and is the exception's text)."""

    def __init__(self, message: str):
        super().__init__(2)
        self.message = message
        print(f"bench: {message}", file=sys.stderr)

    def __str__(self) -> str:
        return self.message


def parse(argv, config, defaults: dict | None = None, messages: cli.Messages = MESSAGES):
    """key=value arguments -> a config dataclass instance; a bad one ends the run (Refusal:
    its one-line message, exit 2). defaults: the keys' defaults where they are the device's."""
    try:
        return cli.parse(argv, config, messages, defaults=defaults)
    except ValueError as err:
        raise Refusal(str(err)) from None


def whole(lo: int = 1, hi: int = 1 << 20) -> cli.Number:
    """A whole number in [lo, hi]."""
    return cli.Number(lo, hi, whole=True,
                      bad="{name}={text!r} is not a whole number; allowed: {lo} .. {hi}",
                      outside="{name}={value} outside the allowed range {lo} .. {hi}")


def wholes(lo: int = 1, hi: int = 1 << 20) -> cli.Wholes:
    """A comma-separated list of whole numbers, each in [lo, hi], at least one."""
    return cli.Wholes(lo, hi)


def positive(hi: float = 86400.0) -> cli.Number:
    """A number in (0, hi]."""
    return cli.Number(0, hi, lo_open=True,
                      bad="{name}={text!r} is not a number; allowed: > 0 .. {hi:g}",
                      outside="{name}={text} outside the allowed range (0, {hi:g}]")


def choice(options) -> cli.Choice:
    """One of options."""
    return cli.Choice(tuple(options))
