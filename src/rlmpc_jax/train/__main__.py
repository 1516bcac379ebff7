"""`python -m rlmpc_jax.train ...`: `rlmpc_jax.train.run.main`."""
import sys

from rlmpc_jax import signals
from rlmpc_jax.train.run import main

sys.exit(signals.exit_code_of(main, sys.argv[1:]))
