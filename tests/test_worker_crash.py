"""tests/worker_crash.py: a test whose xdist worker dies runs once more; a second crash fails it."""

import os
import subprocess
import sys
import textwrap

import pytest

TESTS = os.path.dirname(os.path.abspath(__file__))


def _suite(tmp_path, crashes: int) -> subprocess.CompletedProcess:
    """pytest -n 2 --dist loadfile on two files of a scratch suite that uses worker_crash's hooks;
    `test_flaky` kills its worker (os.abort) the first `crashes` times it runs."""
    (tmp_path / "conftest.py").write_text(textwrap.dedent(f"""\
        import sys
        sys.path.insert(0, {TESTS!r})
        from worker_crash import (  # noqa: F401
            pytest_handlecrashitem, pytest_report_teststatus, pytest_terminal_summary)
        """))
    (tmp_path / "test_a.py").write_text(textwrap.dedent(f"""\
        import os
        RUNS = {str(tmp_path / "runs")!r}
        def test_before():
            pass
        def test_flaky():
            with open(RUNS, "a") as f:
                f.write("x")
            if os.path.getsize(RUNS) <= {crashes}:
                os.abort()
        def test_after():
            pass
        """))
    (tmp_path / "test_b.py").write_text("def test_other():\n    pass\n")
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "2", "--dist", "loadfile",
                           "-p", "no:cacheprovider", "--max-worker-restart", "2", str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("crashes", [0, 1, 2])
def test_a_crashed_test_runs_once_more_and_a_second_crash_fails(tmp_path, crashes):
    pytest.importorskip("xdist")
    done = _suite(tmp_path, crashes)
    tail = done.stdout[-3000:] + done.stderr[-2000:]
    runs = os.path.getsize(tmp_path / "runs")
    if crashes == 0:
        assert done.returncode == 0 and "4 passed in" in done.stdout and runs == 1, tail
        assert "worker crashed" not in done.stdout, tail
    elif crashes == 1:  # the crash is a rerun, the second run passes, the crash is listed
        assert done.returncode == 0 and "4 passed, 1 rerun in" in done.stdout and runs == 2, tail
        assert "test_a.py::test_flaky: worker 'gw" in done.stdout, tail
    else:  # crashed twice: failed (the run passes test_flaky the third time, counted as well)
        assert done.returncode == 1 and "1 failed" in done.stdout and runs == 3, tail
        assert "FAILED" in done.stdout and "crashed while running" in done.stdout, tail
