"""`python -m rlmpc_jax.deploy ...`: `rlmpc_jax.deploy.episode.main`."""
import sys

from rlmpc_jax.deploy.episode import main

sys.exit(main(sys.argv[1:]))
