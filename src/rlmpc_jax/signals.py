"""SIGINT and SIGTERM as one exception, so that a command ends cleanly where it stands.

    with signals.interruptible():
        ...                      # SIGINT / SIGTERM raise Interrupted here (main thread)
    except signals.Interrupted as sig:
        ...                      # say what was kept; exit with sig.exit_code (130, 143)

`Interrupted` is a BaseException (as KeyboardInterrupt), so that no `except Exception` on the
way up swallows it. A handler runs when the main thread next executes Python code: a jitted
computation in flight (a training epoch) finishes first. That Python code can be a host callback
of the computation itself (the training's episode logger, PIQP in the CPU loop), where an
exception would come out as a JaxRuntimeError with a traceback, or as a solver fault; there the
signal is put off and sent again every DEFER_S until it lands outside a callback. Outside
`interruptible()` the process's own handlers stand (a library call of `deploy.run` keeps
Python's defaults).
"""
from __future__ import annotations

import contextlib
import functools
import os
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


DEFER_S = 0.05  # how soon a signal put off inside a host callback is sent again
_CALLBACK_FILES = (os.path.join("jax", "_src", "callback.py"),)


def _in_host_callback(frame) -> bool:
    """Whether `frame` runs inside a JAX host callback (a pure_callback, io_callback or
    debug.callback of a jitted computation)."""
    while frame is not None:
        if frame.f_code.co_filename.endswith(_CALLBACK_FILES):
            return True
        frame = frame.f_back
    return False


# Every Interrupted raised, kept to the end of the process: its traceback holds the stopped
# command's frames, which freed while unwinding would release XLA's executables and buffers
# under its running threads (a stopped training once ended in a segmentation fault that way).
_RAISED: list = []


def _raise(signum, frame):
    if _in_host_callback(frame):  # raised here it would be the computation's error
        threading.Timer(DEFER_S, os.kill, (os.getpid(), signum)).start()
        return
    _RAISED.append(Interrupted(signum))
    raise _RAISED[-1]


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


def exit_now(code: int) -> None:
    """End the process with `code` at once, its output flushed: for a command stopped by a
    signal, whose files are all written by then. Python's normal exit would tear down the
    interpreter under XLA's threads (a compilation or a computation still running when the
    signal landed), which can end in a segmentation fault (exit -11) after the clean line."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def exit_code_of(main, argv) -> int:
    """main(argv)'s exit status for a command's `__main__`: a status of a stop by SIGINT or
    SIGTERM (130, 143) ends the process at once (`exit_now`). For the commands that compute in
    their own process (train, deploy, evaluate); not for those with a pool of workers
    (experiments, curves), whose multiprocessing clean-up the normal exit runs."""
    code = main(argv)
    if code in {128 + int(s) for s in SIGNALS}:
        exit_now(code)
    return code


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
