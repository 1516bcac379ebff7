"""One key=value command-line parser for every entry point, driven by a config dataclass.

Each field that is a command-line key carries its rule in its metadata
(`cli.arg(default, rule)`); the same rule checks a value given as text on the command line
(`Rule.parse`) and a value given to the dataclass in Python (`Rule.check`, called by the
dataclass's `__post_init__` through `check_fields`), so that both raise the same one-line
ValueError naming the key, the value and what is allowed:

    @dataclasses.dataclass(frozen=True)
    class Args:
        vx: float = cli.arg(0.0, cli.Number(-4.0, 4.0))
        gait: str = cli.arg("trot", cli.Choice(("trot", "stand")))

        def __post_init__(self):
            cli.check_fields(self)

    cli.parse(["vx=0.5"], Args) == Args(vx=0.5)

Prefix groups (`twin.<field>=`, `env.<field>=`, `draw.<field>=`) and positional words
(experiment names) are declared per call. `--help` / `-h` (and the bare word `help` where
positional words are taken) print a text generated from the same schema (`help_text`: every
key, what its rule allows (`Rule.describe`), its default and its one-line meaning
(`arg(..., help=)`), every group's keys under its heading) and exit with status 0. The message
templates are `str.format` strings over the names listed in each rule; every entry point keeps
its own wording. Lowest layer: the
standard library and `rlmpc_jax.files` only.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import os
import textwrap
from typing import Any, Callable, NamedTuple

from rlmpc_jax import files

RULE = "rlmpc_jax.cli"  # the dataclasses.field metadata key holding a field's rule
HELP = "rlmpc_jax.cli.help"  # the metadata key holding a field's one-line meaning (--help)
HELP_FLAGS = ("--help", "-h")  # answered by every parser; the bare word help too with positionals


def arg(default, rule, help: str = "", **field_kwargs):
    """A dataclass field that is a command-line key checked by `rule` (default: its value when
    the key is not given; a field defaulting to None accepts None in Python); `help`: its
    one-line meaning, listed by --help."""
    return dataclasses.field(default=default, metadata={RULE: rule, HELP: help}, **field_kwargs)


def meaning(help: str, **field_kwargs):
    """A dataclass field with a one-line meaning for --help and no rule, for the schemas checked
    elsewhere (OmegaConf's TrainConfig, TwinConfig's own `__post_init__`)."""
    return dataclasses.field(metadata={HELP: help}, **field_kwargs)


def _number(x) -> str:
    """A bound as a person writes it: 4 for 4.0, 0.03, 2147483647."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


MAX_ARGUMENT = 10_000  # characters of one command-line argument (PATH_MAX is 4096)


def check_lengths(argv) -> None:
    """ValueError (one short line, the argument's start only) for an argument longer than
    MAX_ARGUMENT characters: no message then repeats it, no file name is built from it."""
    for item in argv:
        if len(str(item)) > MAX_ARGUMENT:
            raise ValueError(f"an argument of {len(item):,} characters ({str(item)[:40]!r}...); "
                             f"at most {MAX_ARGUMENT:,}")


def _fill(template: str, **names) -> str:
    return template.format(**names)


def _text(value) -> str:
    """A Python value as the command line would have written it (for a message)."""
    return value if isinstance(value, str) else repr(value)


@dataclasses.dataclass(frozen=True)
class Number:
    """A number in [lo, hi] ((lo, hi] with lo_open), whole with whole=True; NaN is refused.

    Templates: bad (not a number) and outside (out of range), over name, text, value, lo, hi,
    kind ("a number" or "a whole number")."""

    lo: float
    hi: float
    whole: bool = False
    lo_open: bool = False
    bad: str = "{name}={text!r} is not {kind}; allowed: {lo} .. {hi}"
    outside: str = "{name}={text} outside the allowed range {lo} .. {hi}"

    def _say(self, template, name, text, value=None) -> str:
        kind = "a whole number" if self.whole else "a number"
        return _fill(template, name=name, text=text, value=value, lo=self.lo, hi=self.hi,
                     kind=kind)

    def _in_range(self, name, text, value):
        if (math.isnan(value) or not self.lo <= value <= self.hi
                or (self.lo_open and value == self.lo)):
            raise ValueError(self._say(self.outside, name, text, value))
        return value

    def describe(self) -> str:
        kind = "whole number" if self.whole else "number"
        lo = f"> {_number(self.lo)}" if self.lo_open else _number(self.lo)
        return f"{kind} in {lo} .. {_number(self.hi)}"

    def parse(self, name: str, text: str, default=None):
        try:
            value = (int if self.whole else float)(text)
        except ValueError:
            raise ValueError(self._say(self.bad, name, text)) from None
        return self._in_range(name, text, value)

    def check(self, name: str, value):
        kind = numbers.Integral if self.whole else numbers.Real
        if isinstance(value, bool) or not isinstance(value, kind):
            raise ValueError(self._say(self.bad, name, _text(value)))
        value = int(value) if self.whole else float(value)
        return self._in_range(name, repr(value), value)


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of `options` (text). Template message over name, text, options (joined by ", ")."""

    options: tuple
    message: str = "{name}={text!r} unknown; allowed: {options}"

    def _refuse(self, name, text):
        raise ValueError(_fill(self.message, name=name, text=text,
                               options=", ".join(self.options)))

    def describe(self) -> str:
        return "one of " + ", ".join(self.options)

    def parse(self, name: str, text: str, default=None):
        if text not in self.options:
            self._refuse(name, text)
        return text

    def check(self, name: str, value):
        if not isinstance(value, str) or value not in self.options:
            self._refuse(name, _text(value))
        return value


@dataclasses.dataclass(frozen=True)
class Flag(Choice):
    """true or false on the command line, a bool in Python."""

    options: tuple = ("true", "false")

    def describe(self) -> str:
        return "true|false"

    def parse(self, name: str, text: str, default=None):
        return super().parse(name, text) == "true"

    def check(self, name: str, value):
        if not isinstance(value, bool):
            self._refuse(name, _text(value))
        return value


@dataclasses.dataclass(frozen=True)
class Vector:
    """`size` comma-separated numbers, each within ±bound (a tuple of floats). Template message
    over name, text, size, bound."""

    size: int
    bound: float
    message: str = "{name}={text!r} must be x,y,z in metres, each within ±{bound}"

    def describe(self) -> str:
        parts = "x,y,z" if self.size == 3 else f"{self.size} comma-separated numbers"
        return f"{parts}, each within ±{_number(self.bound)}"

    def parse(self, name: str, text: str, default=None):
        try:
            values = tuple(float(p) for p in text.split(","))
        except ValueError:
            values = ()
        if len(values) != self.size or any(not abs(v) <= self.bound for v in values):  # NaN too
            raise ValueError(_fill(self.message, name=name, text=text, size=self.size,
                                   bound=self.bound))
        return values

    def check(self, name: str, value):
        real = isinstance(value, (tuple, list)) and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value)
        if not real or len(value) != self.size or any(not abs(v) <= self.bound for v in value):
            text = ",".join(str(v) for v in value) if real else _text(value)
            raise ValueError(_fill(self.message, name=name, text=text, size=self.size,
                                   bound=self.bound))
        return tuple(float(v) for v in value)


@dataclasses.dataclass(frozen=True)
class Wholes:
    """Comma-separated whole numbers, each in [lo, hi], at least one (a tuple of ints).

    Templates: bad over name, text, part, default (the key's default as text); outside over
    name, text, part, lo, hi."""

    lo: int = 1
    hi: int = 1 << 20
    bad: str = "{name}={text!r}: {part!r} is not a whole number; give e.g. {name}={default}"
    outside: str = "{name}={text!r}: {part} outside the allowed range {lo} .. {hi}"

    def describe(self) -> str:
        return f"comma-separated whole numbers, each in {self.lo} .. {self.hi}"

    def parse(self, name: str, text: str, default=None):
        values = []
        for part in text.split(","):
            try:
                values.append(int(part))
            except ValueError:
                raise ValueError(_fill(self.bad, name=name, text=text, part=part,
                                       default=format_value(default))) from None
        for v in values:
            if not self.lo <= v <= self.hi:
                raise ValueError(_fill(self.outside, name=name, text=text, part=v, lo=self.lo,
                                       hi=self.hi))
        return tuple(values)

    def check(self, name: str, value):
        ok = isinstance(value, (tuple, list)) and value and all(
            isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in value)
        return self.parse(name, format_value(value) if ok else _text(value), value)


@dataclasses.dataclass(frozen=True)
class Path:
    """A file name ending in `suffix`; an output (output=True) is checked writable now, before
    any work (`files.check_writable`). Template message over name, text, suffix."""

    suffix: str
    output: bool = False
    message: str = "{name}: expected a {suffix} file, got {text!r}"

    def describe(self) -> str:
        kind = f"a {self.suffix} file" if self.suffix else "a file name"
        return kind + (" (written)" if self.output else "")

    def parse(self, name: str, text: str, default=None):
        if not text.endswith(self.suffix):
            raise ValueError(_fill(self.message, name=name, text=text, suffix=self.suffix))
        if self.output:
            files.check_writable(text, name)
        return text

    def check(self, name: str, value):
        text = os.fspath(value) if isinstance(value, (str, os.PathLike)) else _text(value)
        return self.parse(name, text)


@dataclasses.dataclass(frozen=True)
class Text:
    """Any text; `test(name, text)` (optional) raises ValueError with one line if it is bad;
    `about`: what it accepts, in words (--help; or a function giving them, for names defined
    after the dataclass)."""

    test: Callable[[str, str], None] | None = None
    about: str | Callable[[], str] = "text"

    def describe(self) -> str:
        return self.about() if callable(self.about) else self.about

    def parse(self, name: str, text: str, default=None):
        if self.test is not None:
            self.test(name, text)
        return text

    def check(self, name: str, value):
        text = os.fspath(value) if isinstance(value, (str, os.PathLike)) else _text(value)
        return self.parse(name, text)


def folder() -> Text:
    """An output folder: checked before any work to be (or be able to become) a writable
    folder (`files.check_writable_dir`: not a file, not under one, not read-only); creates
    nothing."""
    return Text(test=lambda name, text: files.check_writable_dir(text, name) and None,
                about="folder (made if missing; checked writable first)")


def format_value(value) -> str:
    """A value as command-line text: true/false, numbers as Python writes them, sequences
    comma-separated."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return ",".join(format_value(v) for v in value)
    return str(value)


class Messages(NamedTuple):
    """The parser's own one-line messages, `str.format` templates over item (the argument as
    given), key, keys (the keys joined by ", ") and sorted_keys (Python's list of them, sorted).
    empty: the message for key= with no value (None: an empty value goes to the key's rule)."""

    not_pair: str = "argument {item!r} is not key=value; keys: {keys}"
    unknown: str = "unknown argument {key!r}; allowed: {keys}"
    empty: str | None = None


class Group(NamedTuple):
    """`<prefix><name>=<text>` arguments gathered into the tuple field `field` as the
    (name, value) pairs that `item(name, text)` returns (it raises ValueError if bad).

    For --help: schema, the group's own schema (a dataclass, listed by `keys`, or a function
    returning its [Key], called only for --help: it may import what the group needs); help, the
    group's one-line meaning."""

    field: str
    item: Callable[[str, str], tuple]
    schema: Any = None
    help: str = ""


class Positional(NamedTuple):
    """Bare words gathered into the tuple field `field`: `item(word)` returns the values a word
    adds (it raises ValueError for a word it does not know). For --help: words, the words
    allowed; metavar, the usage line's name for one; help, their one-line meaning."""

    field: str
    item: Callable[[str], tuple]
    words: tuple = ()
    metavar: str = "name"
    help: str = ""


class Key(NamedTuple):
    """One key as --help lists it: name, what it accepts (a rule's `describe()`), default (as
    command-line text, "" for none) and its one-line meaning."""

    name: str
    kind: str
    default: str = ""
    help: str = ""


def rules(config) -> dict[str, Any]:
    """{key: rule} of a config dataclass (type or instance), in field order."""
    return {f.name: f.metadata[RULE] for f in dataclasses.fields(config) if RULE in f.metadata}


def check_fields(instance) -> None:
    """Check every ruled field of a dataclass instance (its `__post_init__` calls this); a
    value is stored in its normal form (a float for an int given to a number, a tuple for a
    list). None passes where the field's default is None."""
    for f in dataclasses.fields(instance):
        if RULE not in f.metadata:
            continue
        value = getattr(instance, f.name)
        if value is None and f.default is None:
            continue
        normal = f.metadata[RULE].check(f.name, value)
        if normal is not value:
            object.__setattr__(instance, f.name, normal)


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def describe_value(value) -> str:
    """What a field without a rule accepts, from its default's type (the type OmegaConf or the
    dataclass's own checks hold it to)."""
    if isinstance(value, bool):
        return "true|false"
    if isinstance(value, numbers.Integral):
        return "whole number"
    if isinstance(value, numbers.Real):
        return "number"
    if isinstance(value, (tuple, list)):
        return f"{len(value)} comma-separated values" if value else "comma-separated values"
    if dataclasses.is_dataclass(value):
        fields = ", ".join(f.name for f in dataclasses.fields(value))
        return f"a dict of {type(value).__name__} fields: {fields}"
    return "text"


def _nested(value) -> bool:
    """A field that is a group of its own (a nested dataclass or a dict), not a key."""
    return isinstance(value, dict) or (dataclasses.is_dataclass(value)
                                       and not isinstance(value, type))


def keys(config, defaults: dict | None = None, nested: bool = False) -> list[Key]:
    """The [Key] of a config dataclass, in field order: its ruled fields (`arg`), described by
    their rules; a dataclass without rules (a schema checked elsewhere): every field, described
    by its default's type, but (unless nested) a nested dataclass or dict (a group of its own).
    defaults: the keys' defaults where they are not the dataclass's."""
    defaults, ruled = defaults or {}, rules(config)
    out = []
    for f in dataclasses.fields(config):
        value = defaults.get(f.name, _default_of(f))
        if (ruled and f.name not in ruled
                or not ruled and (not f.init or _nested(value) and not nested)):
            continue
        kind = ruled[f.name].describe() if ruled else describe_value(value)
        default = "" if value is None or _nested(value) else format_value(value)
        out.append(Key(f.name, kind, default, f.metadata.get(HELP, "")))
    return out


def _command_module(config):
    """The module of the command that `config` parses: the one its own module names as
    COMMAND_MODULE (a package whose config lives in a submodule: `rlmpc_jax.train` for
    train.config's TrainConfig), else its own module."""
    import importlib
    import sys

    module = sys.modules.get(config.__module__)
    command = getattr(module, "COMMAND_MODULE", None)
    return importlib.import_module(command) if command else module


def program(config) -> str:
    """How the command whose config is `config` is started: `python -m <module>` for a module
    of the package (run as __main__ too), `python <folder>/<file>.py` for a script."""
    module = _command_module(config)
    spec = getattr(module, "__spec__", None)
    name = spec.name if spec is not None else config.__module__
    if name.startswith("rlmpc_jax"):
        return f"python -m {name.removesuffix('.__main__')}"
    path = getattr(module, "__file__", None) or name
    parts = os.path.normpath(path).split(os.sep)
    return "python " + "/".join(parts[-2:])


def _summary(config) -> str:
    """The first sentence lines of the config's module docstring (what the command does): up to
    a blank or indented line."""
    doc = getattr(_command_module(config), "__doc__", None) or ""
    lines = []
    for line in doc.strip().splitlines():
        if not line.strip() or line.startswith(" "):
            break
        lines.append(line.strip())
    return "\n".join(textwrap.wrap(" ".join(lines), 100))


def _key_lines(key: Key, prefix: str, width: int) -> list[str]:
    """A key's lines: name, what it accepts and its default; its meaning below, indented."""
    default = f" (default {key.default})" if key.default else ""
    lines = [f"  {prefix + key.name:<{width}} {key.kind}{default}"]
    return lines + ([f"{'':{width + 3}}{key.help}"] if key.help else [])


def _group_keys(group: Group) -> list[Key]:
    schema = group.schema
    if schema is None:
        return []
    return keys(schema) if dataclasses.is_dataclass(schema) else list(schema())


def help_text(config, groups: dict | None = None, positional: Positional | None = None,
              defaults: dict | None = None, usage: str | None = None) -> str:
    """The --help text of a command, from the schema that parses it: a first line
    `usage: <program> key=value ...`, what the command does, then every key (name, what it
    accepts, default, meaning) and every group's keys under its heading."""
    groups = groups or {}
    if usage is None:
        words = f"<{positional.metavar}> ... " if positional is not None else ""
        usage = words + "key=value ..."
    lines = [f"usage: {program(config)} {usage}"]
    summary = _summary(config)
    if summary:
        lines.append(summary)
    if positional is not None:
        lines += ["", f"<{positional.metavar}>: {positional.help}".rstrip(": ")]
        if positional.words:
            lines.append("  one or more of " + ", ".join(positional.words))
    listed = [("", keys(config, defaults))] + [(p, _group_keys(g)) for p, g in groups.items()]
    width = max([len(p + k.name) for p, ks in listed for k in ks] + [8])
    if listed[0][1]:
        lines += ["", "keys:"] + [line for k in listed[0][1] for line in _key_lines(k, "", width)]
    for (prefix, group), (_, group_keys) in zip(groups.items(), listed[1:]):
        lines += ["", f"{prefix}<field>=<value>: {group.help}".rstrip(": ")]
        lines += [line for k in group_keys for line in _key_lines(k, prefix, width)]
    lines += ["", "--help, -h" + (", help" if positional is not None else "") + ": this text"]
    return "\n".join(lines) + "\n"


def wants_help(argv, words: bool = False) -> bool:
    """Whether the command line asks for --help (-h; with words, the bare word help too)."""
    return any(item in HELP_FLAGS or (words and item == "help") for item in argv)


def answer_help(argv, config, groups: dict | None = None, positional: Positional | None = None,
                defaults: dict | None = None, usage: str | None = None,
                words: bool | None = None) -> None:
    """If the command line asks for help: print `help_text` to stdout and exit with status 0
    (SystemExit(0)); else nothing. words: whether the bare word help asks (default: when the
    command takes positional words)."""
    if wants_help(argv, positional is not None if words is None else words):
        print(help_text(config, groups, positional, defaults, usage), end="", flush=True)
        raise SystemExit(0)


def parse_values(argv, config, messages: Messages = Messages(), groups: dict | None = None,
                 positional: Positional | None = None, defaults: dict | None = None,
                 usage: str | None = None) -> dict:
    """key=value arguments -> {field: value} of a config dataclass, each by its field's rule, in
    the order given (a later key wins); raises ValueError with one line. --help or -h (the bare
    word help with positional words) anywhere: the help text, then SystemExit(0) (`answer_help`).

    groups: {prefix: Group}; positional: the bare words' handler (else a bare word is refused);
    defaults: the keys' defaults where they are not the dataclass's (e.g. the device's), for
    the messages that name a default; usage: the help's usage line after the program, when not
    `[<name> ...] key=value ...`."""
    answer_help(argv, config, groups, positional, defaults, usage)
    check_lengths(argv)
    table, groups, defaults = rules(config), groups or {}, defaults or {}
    keys = ", ".join(table)
    names = {"keys": keys, "sorted_keys": str(sorted(table))}
    values, gathered = {}, {g.field: [] for g in groups.values()}
    if positional is not None:
        gathered[positional.field] = []
    for item in argv:
        if "=" not in item:
            if positional is None:
                raise ValueError(_fill(messages.not_pair, item=item, key=item, **names))
            gathered[positional.field].extend(positional.item(item))
            continue
        key, text = item.split("=", 1)
        prefix = next((p for p in groups if key.startswith(p)), None)
        if prefix is not None:
            gathered[groups[prefix].field].append(groups[prefix].item(key[len(prefix):], text))
            continue
        if key not in table or (messages.empty is not None and not text):
            template = messages.unknown if key not in table else messages.empty
            raise ValueError(_fill(template, item=item, key=key, **names))
        default = defaults.get(key, _field_default(config, key))
        values[key] = table[key].parse(key, text, default)
    values.update({name: tuple(items) for name, items in gathered.items()})
    return values


def _field_default(config, key):
    f = next(f for f in dataclasses.fields(config) if f.name == key)
    return None if f.default is dataclasses.MISSING else f.default


def parse(argv, config, messages: Messages = Messages(), groups: dict | None = None,
          positional: Positional | None = None, defaults: dict | None = None,
          usage: str | None = None):
    """key=value arguments -> an instance of the config dataclass (see `parse_values`, which
    answers --help; the dataclass's own checks, in its `__post_init__`, run last)."""
    values = parse_values(argv, config, messages, groups, positional, defaults, usage)
    unset = {k: v for k, v in (defaults or {}).items() if k not in values}
    return config(**unset, **values)
