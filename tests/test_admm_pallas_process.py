"""tests/test_admm_pallas.py, the interpreted Pallas kernels against the XLA ADMM, in a process of
its own without the persistent compilation cache (tests/conftest.py says why): one test here
that passes only when every test there passes, with their output when one does not."""
import os
import pathlib
import re
import subprocess
import sys

KERNEL_TESTS = pathlib.Path(__file__).with_name("test_admm_pallas.py")


def test_the_pallas_kernel_tests_pass_in_a_process_of_their_own():
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(KERNEL_TESTS)],
                          env={**os.environ, "RLMPC_PALLAS_ISOLATED": "1"},
                          capture_output=True, text=True, timeout=1500)
    tail = done.stdout[-4000:] + done.stderr[-3000:]
    assert done.returncode == 0, tail
    summary = re.search(r"^(\d+) passed(?:, [^\n]*)? in ", done.stdout, re.MULTILINE)
    assert summary and int(summary.group(1)) >= 13, tail  # every test ran (13 functions today)
    assert not re.search(r"\d+ (failed|skipped|error)", summary.group(0)), tail
