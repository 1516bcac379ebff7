import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import tempfile  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

# Many tests compile the same jitted controller and environment functions: a persistent
# compilation cache (per machine, outside the repository) turns the repeats into loads.
jax.config.update("jax_compilation_cache_dir",
                  os.environ.get("RLMPC_JAX_CACHE", os.path.join(tempfile.gettempdir(), "rlmpc_jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_collection_modifyitems(config, items):
    has_gpu = any(d.platform == "gpu" for d in jax.devices())
    if has_gpu:
        return
    skip = pytest.mark.skip(reason="needs a GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
