"""rlmpc_jax: RL-augmented convex MPC for quadruped robots, in JAX/MJX.

Modules (one concept each):
  robots      RobotConfig registry (a1, go1, aliengo); SRB mass/inertia from the MJCF
  kinematics  leg forward kinematics, Jacobians and analytic IK (JAX)
  scene       MuJoCo scenes: flat ground, stairs, discrete blocks, payloads
"""
from __future__ import annotations

import pathlib

__version__ = "0.1.0"

# The MJCF assets live at the repository root (assets/mjcf); an editable install keeps them there.
ASSETS_DIR = pathlib.Path(__file__).resolve().parents[2] / "assets"
