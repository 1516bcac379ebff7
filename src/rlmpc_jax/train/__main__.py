"""`python -m rlmpc_jax.train ...`: `rlmpc_jax.train.run.main`."""
import sys

from rlmpc_jax.train.run import main

sys.exit(main(sys.argv[1:]))
