"""Argument checks shared by the benchmark CLIs: a bad value ends the run with one line naming
the key, the value and the allowed range, before any work (and so before any result is written)."""
from __future__ import annotations

import math


def fail(message: str):
    raise SystemExit(message)


def parse(argv, allowed) -> dict:
    """key=value arguments -> dict; an unknown key or a bare word ends the run with one line."""
    args = {}
    for a in argv:
        if "=" not in a:
            fail(f"argument {a!r} is not key=value; allowed keys: {sorted(allowed)}")
        k, v = a.split("=", 1)
        if k not in allowed:
            fail(f"unknown argument {k!r}; allowed: {sorted(allowed)}")
        args[k] = v
    return args


def whole(args: dict, key: str, default: int, lo: int = 1, hi: int = 1 << 20) -> int:
    text = args.get(key, str(default))
    try:
        value = int(text)
    except ValueError:
        fail(f"{key}={text!r} is not a whole number; allowed: {lo} .. {hi}")
    if not lo <= value <= hi:
        fail(f"{key}={value} outside the allowed range {lo} .. {hi}")
    return value


def wholes(args: dict, key: str, default: str, lo: int = 1, hi: int = 1 << 20) -> list[int]:
    """A comma-separated list of whole numbers, each in [lo, hi], at least one."""
    text = args.get(key, default)
    values = []
    for part in text.split(","):
        try:
            values.append(int(part))
        except ValueError:
            fail(f"{key}={text!r}: {part!r} is not a whole number; give e.g. {key}={default}")
    bad = [v for v in values if not lo <= v <= hi]
    if bad:
        fail(f"{key}={text!r}: {bad[0]} outside the allowed range {lo} .. {hi}")
    return values


def positive(args: dict, key: str, default: float, hi: float = 86400.0) -> float:
    text = args.get(key, str(default))
    try:
        value = float(text)
    except ValueError:
        fail(f"{key}={text!r} is not a number; allowed: > 0 .. {hi:g}")
    if not (math.isfinite(value) and 0 < value <= hi):
        fail(f"{key}={text} outside the allowed range (0, {hi:g}]")
    return value


def choice(args: dict, key: str, default: str, options) -> str:
    value = args.get(key, default)
    if value not in options:
        fail(f"{key}={value!r} unknown; allowed: {', '.join(options)}")
    return value
