"""Benchmarks: `python -m rlmpc_jax.bench.qp` (MPC QP build + solve, ADMM against PIQP)."""
