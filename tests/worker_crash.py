"""A test whose pytest-xdist worker dies runs once more, in a fresh worker.

In fresh-clone suite runs on the 2-core machine, XLA kills a test worker now and then (SIGABRT or
SIGSEGV inside XLA's compilation, or in writing or reading a compilation-cache entry; each time in
a different test, never with a module alone: README.md lists the runs). xdist reports such a test
as failed. With these hooks (imported by tests/conftest.py) the first crash of a test is reported
as a rerun instead, and the test runs again in a fresh worker: under `--dist loadfile` the
scheduler puts the unfinished tests of the dead worker's file back in its queue, the crashed one
among them; under `--dist load` it is put back by `sched.mark_test_pending`. The suite passes only
if that second run passes; a second crash of the same test fails it, as does any assertion. Every
crash is listed at the end of the run ("tests whose worker crashed"), so that none goes unseen.
Without `-n` there is no worker to replace: a crash ends the run, as before.
"""

import pytest

# nodeid -> xdist's crash message, in the order of the crashes (the controller's process).
CRASHED: dict[str, str] = {}


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    """xdist's controller, when a worker died while running `crashitem`: the first time, the
    report becomes a rerun and the test goes back in the queue; a second time it stays failed."""
    from xdist.scheduler import LoadScopeScheduling

    if crashitem in CRASHED:
        return
    CRASHED[crashitem] = str(report.longrepr)
    if isinstance(sched, LoadScopeScheduling):  # loadscope, loadfile: it is queued again already
        report.outcome = "rerun"
        return
    try:
        sched.mark_test_pending(crashitem)
    except NotImplementedError:
        return
    report.outcome = "rerun"


def pytest_report_teststatus(report):
    """A crash that runs again: 'R' in the progress line, 'rerun' in the summary line."""
    if report.outcome == "rerun":
        return "rerun", "R", "RERUN"
    return None


def pytest_terminal_summary(terminalreporter):
    if CRASHED:
        terminalreporter.section("tests whose worker crashed (each ran once more)")
        for nodeid, message in CRASHED.items():
            terminalreporter.write_line(f"{nodeid}: {message}")
