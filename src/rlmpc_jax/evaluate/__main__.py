"""`python -m rlmpc_jax.evaluate ...`: `rlmpc_jax.evaluate.run.main`."""
import sys

from rlmpc_jax import signals
from rlmpc_jax.evaluate.run import main

sys.exit(signals.exit_code_of(main, sys.argv[1:]))
