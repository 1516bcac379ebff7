"""`python -m rlmpc_jax.deploy ...`: `rlmpc_jax.deploy.episode.main`."""
import sys

from rlmpc_jax import signals
from rlmpc_jax.deploy.episode import main

sys.exit(signals.exit_code_of(main, sys.argv[1:]))
