import sys

from rlmpc_jax import signals
from rlmpc_jax.experiments import main

sys.exit(signals.exit_code_of(main, sys.argv[1:]))
