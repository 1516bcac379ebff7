"""SIGINT and SIGTERM as one exception, so that a command ends cleanly where it stands.

    with signals.interruptible():
        ...                      # SIGINT / SIGTERM raise Interrupted here (main thread)
    except signals.Interrupted as sig:
        ...                      # say what was kept; exit with sig.exit_code (130, 143)

`Interrupted` is a BaseException (as KeyboardInterrupt), so that no `except Exception` on the
way up swallows it. A handler runs when the main thread next executes Python code: a jitted
computation in flight (a training epoch) finishes first. Outside `interruptible()` the process's
own handlers stand (a library call of `deploy.run` keeps Python's defaults).
"""
from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived. name: 'SIGINT' or 'SIGTERM'; exit_code: 128 + its number."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        self.exit_code = 128 + self.signum
        super().__init__(self.name)


def _raise(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def interruptible():
    """Within the block SIGINT and SIGTERM raise Interrupted; the handlers before come back after
    it. Off the main thread (where Python cannot set handlers) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


def stops_cleanly(prog: str, kept: str):
    """A command's main(argv) under `interruptible()`: a signal ends it with one line on stderr,
    "<prog>: SIGTERM: stopped; <kept>", and exit status 130 / 143, no traceback."""
    def wrap(main):
        @functools.wraps(main)
        def wrapped(*args, **kwargs):
            try:
                with interruptible():
                    return main(*args, **kwargs)
            except Interrupted as sig:
                print(f"{prog}: {sig.name}: stopped; {kept}", file=sys.stderr)
                return sig.exit_code
        return wrapped
    return wrap
