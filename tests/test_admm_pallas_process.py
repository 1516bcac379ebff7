"""tests/test_admm_pallas.py, the interpreted Pallas kernels against the XLA ADMM, in a process of
its own without the persistent compilation cache (tests/conftest.py says why): one test here
that passes only when every test there passes, with their output when one does not."""
import pathlib

KERNEL_TESTS = pathlib.Path(__file__).with_name("test_admm_pallas.py")


def test_the_pallas_kernel_tests_pass_in_a_process_of_their_own(in_own_process):
    passed = in_own_process(str(KERNEL_TESTS), RLMPC_PALLAS_ISOLATED="1", RLMPC_JAX_CACHE="off")
    assert passed >= 13  # every test ran (13 functions today)
