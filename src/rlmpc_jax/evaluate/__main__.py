"""`python -m rlmpc_jax.evaluate ...`: `rlmpc_jax.evaluate.run.main`."""
import sys

from rlmpc_jax.evaluate.run import main

sys.exit(main(sys.argv[1:]))
