import sys

from rlmpc_jax.experiments import main

sys.exit(main(sys.argv[1:]))
