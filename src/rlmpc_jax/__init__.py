"""rlmpc_jax: RL-augmented convex MPC for quadruped robots, in JAX/MJX.

Modules (one concept each), from the foundations up:

Foundations (no imports of the package)
  checks       value checks of the config dataclasses: one-line ValueErrors naming the value
  files        output paths checked before any work starts
  compat       brax 0.14.2 on current jax; mujoco.mjx imported without its warp warnings
  precision    full float32 matrix products for the controller on every device
  intervals    Wilson confidence intervals of success rates

Robot model
  robots       RobotConfig registry (a1, go1, aliengo); SRB mass/inertia from the MJCF
  kinematics   leg forward kinematics, Jacobians and analytic IK (JAX)
  gait         gait tables (offsets, stance durations) and the phase scheduler

Controller (pure JAX functions, the same in MJX and in the CPU loop)
  qp           dense convex QPs and their solvers: ADMM in JAX, its Pallas kernel, PIQP on the CPU
  mpc          single-rigid-body convex MPC with the policy's dynamics compensation (Sec. II-B)
  swing        Raibert footholds, Bézier swing trajectories, swing targets in joint space
  controller   MPC and policy hook at 33 Hz, leg control at 1 kHz; the QP solver passed in
  estimator    state estimation: ground truth, or a Kalman filter (IMU + leg kinematics)
  observation  the policy's observation (Sec. II-D): frame layout and five-frame history
  policy       exported policies: the .npz format, its checks and a numpy-only loader

Plant and conditions
  twin         the robot twin: motor envelopes, drive train, delays, nominal MPC model, sensors
  scene        MuJoCo scenes: flat ground, stairs, discrete blocks, payloads
  conditions   randomised scenario conditions (friction, start pose, pushes …) drawn from a seed

Entry points (each a library call with a thin command line)
  deploy       the CPU deployment loop: MuJoCo (C) at 1 kHz, the controller as on the robot
  envs         batched MJX environments of the paper's tasks (Brax), the tasks as config
  ppo_loop     Brax PPO's training loop, written out so that a run resumes exactly
  train        train the residual policy with PPO on the MJX environment
  evaluate     exported policies in batched MJX rollouts of their task, against the baseline
  experiments  the paper's experiments as distributions over seeds: scenarios, tables, curves
  bench        benchmarks: the MPC's QP (ADMM against PIQP), the closed loop's QPs, env speed
"""
from __future__ import annotations

import os
import pathlib

# XLA's CPU client runs on one intra-op thread, in every process that imports the package
# (entry points, library use, experiment workers: docs/solver_accuracy.md, "A CPU hang"). jaxlib
# 0.10's batched LAPACK kernels (the Cholesky factorisation of `qp.solve_admm` under vmap) split
# their batch over that pool and block until the pieces are done; with a pool of 2 threads (the
# 2-core development machine) two such calls running at once, as XLA runs independent operations
# of one computation, each hold a thread and wait for the other: a jit of several independent
# solves never returns, whatever OPENBLAS_NUM_THREADS is. With one thread the kernels run inline.
# XLA reads NPROC when it creates the CPU client (jax's first computation), so this must come
# first; an NPROC already set is kept (above 1 the hang is back). On a machine with an NVIDIA GPU
# it is left alone unless JAX_PLATFORMS=cpu: XLA's GPU client sizes its own host thread pool from
# NPROC too, and the hang needs the batched kernels on the CPU.
_CPU_ONLY = (os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu"
             or not os.path.exists("/dev/nvidiactl"))
if _CPU_ONLY:
    os.environ.setdefault("NPROC", "1")

__version__ = "0.1.0"
# The package's own names only: the modules above are imported by name (`from rlmpc_jax import
# deploy`), so that importing rlmpc_jax stays cheap and does not pull in jax, MuJoCo or brax.
__all__ = ["ASSETS_DIR", "__version__"]

# The MJCF assets live at the repository root (assets/mjcf); an editable install keeps them there.
ASSETS_DIR = pathlib.Path(__file__).resolve().parents[2] / "assets"
