"""Single-rigid-body convex MPC with the policy's dynamics compensation (paper Sec. II-B).

State x = [Θ (roll, pitch, yaw), p, ω (world), v (world), 1] ∈ R¹³; input u = [F_FR, F_FL, F_RR,
F_RL] ∈ R¹² (world-frame ground reaction forces). Continuous model, yaw-only rotation:

    Θ̇ = R_z(ψ)ᵀ ω,   ṗ = v,   ω̇ = I_w⁻¹ Σ r_i × F_i + Δα,   v̇ = Σ F_i / m + Δa + g

with I_w = R_z I_b R_zᵀ. The compensation sits in A's last column (the column of the constant
state), so B, and the QP's size, are those of the nominal MPC. Δα and Δa are given in the
heading (yaw) frame, which keeps the policy's action independent of the robot's heading, and are
rotated into the world frame here.

Discretisation: matrix exponential of [[A, B], [0, 0]]·dt. Condensed QP over the horizon:
X = A_qp x0 + B_qp U, cost ‖X − X_ref‖²_L + α‖U‖², i.e. H = 2(B_qpᵀ L B_qp + αI),
g = 2 B_qpᵀ L (A_qp x0 − X_ref). `build_qp` forms H and g in closed form (`condensed_cost`): the
model's A is nilpotent (A³ = 0, A²B = 0: forces and the constant drive ω and v, which drive Θ and
p, which drive nothing), so the exponential is its second-order Taylor polynomial and the impulse
response Ad^p Bd = P + (p + ½)Q is affine in the lag p (P = B dt, Q = AB dt², acting on disjoint
states); with L the same diagonal every step, H's 12 × 12 blocks are two fixed N × N coefficient
patterns times the Gram matrices PᵀLP and QᵀLQ, and B_qp is never formed. Constraints per foot
and step: friction pyramid |f_x| ≤ μ f_z, |f_y| ≤ μ f_z and 0 ≤ f_z ≤ f_max·contact; a swing
foot's rows become equalities (l = u = 0), forcing its whole force to zero.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax.precision import full_float32
from rlmpc_jax.qp import DenseQP
from rlmpc_jax.qp.friction import ROWS_PER_FOOT, friction_matrix
from rlmpc_jax.robots import RobotConfig
from rlmpc_jax.rotations import rot_z, skew
from rlmpc_jax.types import Command

GRAVITY = 9.81
NUM_STATES = 13
NUM_LEGS = 4
# Relative damping of the least-norm support forces: with two stance feet the wrench map has rank
# 5, and a smaller damping amplifies float32 rounding along the unattainable moment.
SUPPORT_DAMPING = 1e-4

# Authors' training weights, order rpy, p, ω, v, 1.
AUTHORS_WEIGHTS = (0.25, 0.25, 10.0, 1.5, 1.5, 20.0, 0.0, 0.0, 0.2, 0.1, 0.1, 0.1, 0.0)
MIT_WEIGHTS = (0.25, 0.25, 10.0, 2.0, 2.0, 50.0, 0.0, 0.0, 0.3, 0.2, 0.2, 0.1, 0.0)


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """MPC parameters; defaults are the paper's / authors' values.

    horizon: steps N.  dt: step length (s), also the MPC period.
    weights: (13,) diagonal of L per step. Default: MIT Cheetah's; the authors' training weights
      (AUTHORS_WEIGHTS) track velocity half as hard, and the baseline then lags its command by
      10-20 % at 1-1.5 m/s (measured in the deployment loop).  alpha: force regularisation.
    mu: friction coefficient of the pyramid.  f_max_scale: per-foot f_z bound in robot weights
      (authors: 375 N for A1 ≈ 3 m g).  reanchor_distance: the position reference restarts from the
      measured position when they are farther apart than this (m); 0.3 rather than the 0.1 of the
      brief, so that the integrated reference acts as integral action on speed.
    regularize_to_support: regularise the forces towards the static support forces (the least-norm
      stance forces whose wrench cancels gravity and the compensation, `support_forces`) instead of
      towards zero: α‖U − U_s‖². With
      α‖U‖² (the paper's form, False) the optimal plan lets the forces fade towards the end of the
      horizon and front-loads the first step by about 12 % for the default weights, which the
      closed loop turns into a standing-height error of several centimetres; with U_s the hover
      is an exact optimum, Δa lowers the forces by exactly m·Δa and Δα the moment by I·Δα.
    """

    horizon: int = 10
    dt: float = 0.03
    weights: tuple[float, ...] = MIT_WEIGHTS
    alpha: float = 4e-5
    mu: float = 0.4
    f_max_scale: float = 3.0
    reanchor_distance: float = 0.3
    regularize_to_support: bool = True

    def __post_init__(self):
        if len(self.weights) != NUM_STATES:
            raise ValueError(f"weights must have {NUM_STATES} entries, got {len(self.weights)}")
        if self.horizon < 1 or self.dt <= 0:
            raise ValueError(f"horizon={self.horizon} must be >= 1 and dt={self.dt} > 0")
        if not 0.0 < self.mu <= 2.0:
            raise ValueError(f"mu={self.mu} outside (0, 2]")

    @property
    def num_variables(self) -> int:
        return 3 * NUM_LEGS * self.horizon

    @property
    def num_constraints(self) -> int:
        return ROWS_PER_FOOT * NUM_LEGS * self.horizon


class BodyState(NamedTuple):
    """Measured single-rigid-body state (world frame). rpy (3,), pos (3,) COM position, omega (3,),
    vel (3,)."""

    rpy: jnp.ndarray
    pos: jnp.ndarray
    omega: jnp.ndarray
    vel: jnp.ndarray


def continuous_dynamics(robot: RobotConfig, yaw, feet_rel_com, d_alpha_world, d_accel_world):
    """Continuous SRB model.

    Args:
      yaw: () heading.  feet_rel_com: (4, 3) foot positions minus COM, world frame.
      d_alpha_world, d_accel_world: (3,) compensation accelerations, world frame.
    Returns:
      A (13, 13), B (13, 12).
    """
    dtype = feet_rel_com.dtype
    Rz = rot_z(yaw).astype(dtype)
    inertia_world = Rz @ jnp.asarray(robot.body_inertia, dtype) @ Rz.T
    inertia_world_inv = jnp.linalg.inv(inertia_world)
    A = jnp.zeros((NUM_STATES, NUM_STATES), dtype)
    A = A.at[0:3, 6:9].set(Rz.T)
    A = A.at[3:6, 9:12].set(jnp.eye(3, dtype=dtype))
    A = A.at[6:9, 12].set(d_alpha_world)
    gravity = jnp.array([0.0, 0.0, -GRAVITY], dtype)
    A = A.at[9:12, 12].set(d_accel_world + gravity)
    B = jnp.zeros((NUM_STATES, 3 * NUM_LEGS), dtype)
    for leg in range(NUM_LEGS):
        B = B.at[6:9, 3 * leg:3 * leg + 3].set(inertia_world_inv @ skew(feet_rel_com[leg]))
        B = B.at[9:12, 3 * leg:3 * leg + 3].set(jnp.eye(3, dtype=dtype) / robot.mass)
    return A, B


def discretize(A, B, dt):
    """Exact zero-order-hold discretisation: expm([[A, B], [0, 0]] dt). Returns (Ad, Bd)."""
    n, k = B.shape
    block = jnp.zeros((n + k, n + k), A.dtype)
    block = block.at[:n, :n].set(A * dt).at[:n, n:].set(B * dt)
    e = jax.scipy.linalg.expm(block)
    return e[:n, :n], e[:n, n:]


def condense(Ad, Bd, horizon: int):
    """Prediction matrices: X = A_qp x0 + B_qp U with X = [x1..xN], U = [u0..u_{N-1}].

    Returns A_qp (13N, 13), B_qp (13N, 12N).
    """
    n, k = Bd.shape

    def step(power, _):
        nxt = Ad @ power
        return nxt, nxt

    _, powers = jax.lax.scan(step, jnp.eye(n, dtype=Ad.dtype), None, length=horizon)  # Ad^1..Ad^N
    A_qp = powers.reshape(horizon * n, n)
    # Block (i, j) = Ad^(i-j) Bd for j <= i: impulse responses Ad^p Bd, p = 0..N-1.
    responses = jnp.concatenate([Bd[None], powers[:-1] @ Bd], axis=0)  # (N, n, k)
    i = np.arange(horizon)[:, None]
    j = np.arange(horizon)[None, :]
    lag = np.clip(i - j, 0, horizon - 1)
    blocks = responses[lag] * jnp.asarray((i >= j), Ad.dtype)[:, :, None, None]  # (N, N, n, k)
    B_qp = blocks.transpose(0, 2, 1, 3).reshape(horizon * n, horizon * k)
    return A_qp, B_qp


def _lag_coefficients(horizon: int):
    """The fixed coefficients of `condensed_cost` (numpy float64).

    With a = i − j + ½ and b = i − k + ½ summed over the steps i ≥ max(j, k):
      cost (2, N, N): Σ 1 and Σ ab, the weights of PᵀLP and QᵀLQ in H's block (j, k), symmetric;
      gradient (2, N, N): [i ≥ j] and (i − j + ½)[i ≥ j] at (j, i), the weights of the step-i
        prediction error in g's block j through P and Q.
    """
    i = np.arange(horizon)[:, None, None]
    j = np.arange(horizon)[None, :, None]
    k = np.arange(horizon)[None, None, :]
    on = (i >= j) & (i >= k)
    cost = np.stack([np.sum(on * 1.0, axis=0), np.sum(on * (i - j + 0.5) * (i - k + 0.5), axis=0)])
    lag = np.arange(horizon)[None, :] - np.arange(horizon)[:, None]  # (j, i) -> i − j
    gradient = np.stack([(lag >= 0) * 1.0, (lag >= 0) * (lag + 0.5)])
    return cost, gradient


def condensed_cost(config: MPCConfig, A, B, x0, x_ref, weights):
    """H = 2(B_qpᵀ L B_qp + αI) and g = 2 B_qpᵀ L (A_qp x0 − X_ref) of the model (A, B), without
    forming the prediction matrices (module docstring). Exact for the SRB model's A, B, what
    `continuous_dynamics` builds: A³ = 0 and A²B = 0, and P = B dt acts on ω, v (rows 6-11) where
    Q = AB dt² acts on Θ, p (rows 0-5), so that with L diagonal PᵀLQ = 0 and block (j, k) of
    B_qpᵀ L B_qp = Σ_{i ≥ max(j,k)} (P + aQ)ᵀL(P + bQ) is (N − max(j, k)) PᵀLP + (Σ ab) QᵀLQ.
    Equal to the matrix-exponential route (`discretize`, `condense`) up to rounding; H is written
    in one elementwise pass, exactly symmetric.

    Args:
      A (13, 13), B (13, 12): continuous model.  x0 (13,).  x_ref (13N,).  weights: (13,) diagonal
      of L, every step.
    Returns:
      H (12N, 12N) symmetric, g (12N,).
    """
    dtype = B.dtype
    horizon, dt = config.horizon, config.dt
    cost, gradient = (jnp.asarray(c, dtype) for c in _lag_coefficients(horizon))
    P = B * dt
    Q = (A @ B) * dt ** 2  # Ad^p Bd = P + (p + ½) Q

    def gram(M):  # MᵀLM, exactly symmetric
        G = M.T @ (weights[:, None] * M)
        return 0.5 * (G + G.T)

    k = B.shape[1]
    H = sum(c[:, None, :, None] * G[None, :, None, :] for c, G in zip(cost, (gram(P), gram(Q))))
    H = 2.0 * (H.reshape(horizon * k, horizon * k)
               + config.alpha * jnp.eye(horizon * k, dtype=dtype))
    # Free prediction Ad^s x0 = x0 + s dt A x0 + (s dt)²/2 A² x0, s = 1..N (A³ = 0).
    a1 = A @ x0
    s = jnp.arange(1, horizon + 1, dtype=dtype)[:, None] * dt
    error = x0[None] + s * a1[None] + 0.5 * s ** 2 * (A @ a1)[None] - x_ref.reshape(horizon, -1)
    sums = jnp.einsum("tji,in->tjn", gradient, weights[None] * error)  # (2, N, 13)
    g = 2.0 * (sums[0] @ P + sums[1] @ Q).reshape(-1)
    return H, g


def state_vector(state: BodyState):
    """(13,) = [rpy, pos, omega, vel, 1]."""
    one = jnp.ones((1,), state.pos.dtype)
    return jnp.concatenate([state.rpy, state.pos, state.omega, state.vel, one])


def reference_trajectory(config: MPCConfig, state: BodyState, command: Command,
                         ref_xy0=None, ref_yaw0=None):
    """Desired states x_ref_1..x_ref_N (N, 13) from the command.

    Yaw integrates the yaw-rate command from ref_yaw0 (default: the measured yaw); x, y integrate
    the commanded velocity (rotated by the integrated yaw) from ref_xy0 (default: measured); z is
    the commanded height; roll = pitch = 0; ω = (0, 0, yaw_rate); v is the commanded velocity.
    """
    dtype = state.pos.dtype
    yaw0 = state.rpy[2] if ref_yaw0 is None else ref_yaw0
    xy0 = state.pos[:2] if ref_xy0 is None else ref_xy0
    k = jnp.arange(1, config.horizon + 1, dtype=dtype)
    yaw = yaw0 + command.yaw_rate * config.dt * k
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vx = c * command.vel_heading[0] - s * command.vel_heading[1]
    vy = s * command.vel_heading[0] + c * command.vel_heading[1]
    # Position integrates the rotating velocity (midpoint of each step's heading).
    yaw_mid = yaw0 + command.yaw_rate * config.dt * (k - 0.5)
    cm, sm = jnp.cos(yaw_mid), jnp.sin(yaw_mid)
    dx = (cm * command.vel_heading[0] - sm * command.vel_heading[1]) * config.dt
    dy = (sm * command.vel_heading[0] + cm * command.vel_heading[1]) * config.dt
    x = xy0[0] + jnp.cumsum(dx)
    y = xy0[1] + jnp.cumsum(dy)
    zeros = jnp.zeros_like(k)
    height = jnp.broadcast_to(command.height, k.shape).astype(dtype)
    yaw_rate = jnp.broadcast_to(command.yaw_rate, k.shape).astype(dtype)
    return jnp.stack([zeros, zeros, yaw, x, y, height, zeros, zeros, yaw_rate,
                      vx, vy, zeros, jnp.ones_like(k)], axis=-1)


def friction_constraints(config: MPCConfig, robot: RobotConfig, contact_plan, dtype=jnp.float32):
    """Constraint rows of the friction pyramid and f_z bounds.

    Args:
      contact_plan: (N, 4) planned contacts (1 stance, 0 swing).
    Returns:
      C (5·4·N, 12N) constant matrix, l, u (5·4·N,). Rows per foot: f_x − μf_z ≤ 0,
      f_x + μf_z ≥ 0, f_y − μf_z ≤ 0, f_y + μf_z ≥ 0, 0 ≤ f_z ≤ f_max·contact; for a swing foot all
      five rows are equalities (l = u = 0).
    """
    feet = NUM_LEGS * config.horizon
    C = friction_matrix(feet, config.mu, dtype)
    inf = jnp.inf
    f_max = config.f_max_scale * robot.mass * GRAVITY
    contact = jnp.asarray(contact_plan, dtype).reshape(feet) > 0.5  # (N*4,) step-major
    lower_stance = jnp.array([-inf, 0.0, -inf, 0.0, 0.0], dtype)
    upper_stance = jnp.array([0.0, inf, 0.0, inf, f_max], dtype)
    zeros = jnp.zeros(ROWS_PER_FOOT, dtype)
    l = jnp.where(contact[:, None], lower_stance[None], zeros[None]).reshape(-1)
    u = jnp.where(contact[:, None], upper_stance[None], zeros[None]).reshape(-1)
    return C, l, u


@full_float32
def build_qp(robot: RobotConfig, config: MPCConfig, state: BodyState, command: Command,
             feet_world, contact_plan, d_alpha=None, d_accel=None, weights=None,
             ref_xy0=None, ref_yaw0=None, condensing=condensed_cost) -> DenseQP:
    """The MPC's condensed QP.

    Args:
      robot: mass and body_inertia are used.
      state: measured BodyState (COM position).
      command: Command.
      feet_world: (4, 3) foot positions, world frame (lever arms r_i = feet − COM; one B for the
        horizon).
      contact_plan: (N, 4) planned contacts over the horizon.
      d_alpha, d_accel: (3,) compensation accelerations in the heading frame (zeros: baseline).
      weights: (13,) state weights; default config.weights.
      ref_xy0, ref_yaw0: start of the integrated position / yaw reference (default: measured).
      condensing: (config, A, B, x0, x_ref, weights) -> (H, g) before the support-force term;
        default `condensed_cost` (the benchmark and the tests pass the matrix-exponential route of
        `bench.qp_reference` to compare).
    Returns:
      DenseQP with n = 12N variables (U, step-major, feet FR, FL, RR, RL, xyz) and 20N rows.
    """
    dtype = jnp.asarray(state.pos).dtype
    if d_alpha is None:
        d_alpha = jnp.zeros(3, dtype)
    if d_accel is None:
        d_accel = jnp.zeros(3, dtype)
    Rz = rot_z(state.rpy[2]).astype(dtype)
    feet_rel_com = jnp.asarray(feet_world, dtype) - state.pos
    A, B = continuous_dynamics(robot, state.rpy[2], feet_rel_com, Rz @ d_alpha, Rz @ d_accel)
    w = jnp.asarray(config.weights if weights is None else weights, dtype)
    x0 = state_vector(state)
    x_ref = reference_trajectory(config, state, command, ref_xy0, ref_yaw0).reshape(-1)
    H, g = condensing(config, A, B, x0, x_ref, w)
    if config.regularize_to_support:
        inertia_world = Rz @ jnp.asarray(robot.body_inertia, dtype) @ Rz.T
        support = support_forces(robot, contact_plan, feet_rel_com, Rz @ d_alpha, Rz @ d_accel,
                                 inertia_world)
        g = g - 2.0 * config.alpha * support.reshape(-1)
    C, l, u = friction_constraints(config, robot, contact_plan, dtype)
    return DenseQP(H, g, C, l, u)


def support_forces(robot: RobotConfig, contact_plan, feet_rel_com, d_alpha_world, d_accel_world,
                   inertia_world):
    """Static support forces U_s (N, 4, 3): per step, the least-norm stance-foot forces whose
    wrench holds the body still under the model, i.e. Σ F = −m(g + Δa) and Σ r × F = −I_w Δα,
    scaled up by N / (steps with any contact) so that flight phases are carried on average.

    Args:
      contact_plan: (N, 4).  feet_rel_com: (4, 3) lever arms, world.  d_alpha_world,
      d_accel_world: (3,).  inertia_world: (3, 3).
    """
    dtype = d_accel_world.dtype
    plan = jnp.asarray(contact_plan, dtype)
    gravity = jnp.array([0.0, 0.0, -GRAVITY], dtype)
    wrench = jnp.concatenate([-robot.mass * (d_accel_world + gravity),
                              -inertia_world @ d_alpha_world])
    eye = jnp.eye(3, dtype=dtype)
    # Wrench map of the four feet: [[I, I, I, I], [r1×, r2×, r3×, r4×]] (6, 12).
    wrench_map = jnp.concatenate([jnp.concatenate([eye] * NUM_LEGS, axis=1),
                                  jnp.concatenate([skew(r) for r in feet_rel_com], axis=1)], axis=0)

    def one_step(contact):
        cols = jnp.repeat(contact, 3)
        A = wrench_map * cols[None, :]
        # Least-norm solution, regularised so that one or two feet (rank-deficient) stay finite.
        gram = A @ A.T
        damping = SUPPORT_DAMPING * jnp.trace(gram) / 6.0 + 1e-9  # > 0 also in flight (A = 0)
        gram = gram + damping * jnp.eye(6, dtype=dtype)
        return (A.T @ jnp.linalg.solve(gram, wrench)).reshape(NUM_LEGS, 3)

    steps_with_contact = jnp.maximum((plan.sum(axis=1) > 0).sum(), 1).astype(dtype)
    return jax.vmap(one_step)(plan) * (plan.shape[0] / steps_with_contact)


def first_forces(solution):
    """(12N,) QP solution -> (4, 3) world-frame ground reaction forces of the first step."""
    return solution[:3 * NUM_LEGS].reshape(NUM_LEGS, 3)


@full_float32
def predict(robot: RobotConfig, config: MPCConfig, state: BodyState, feet_world, forces_seq,
            d_alpha=None, d_accel=None):
    """Roll the discrete model forward: (N, 12) forces -> (N, 13) states x1..xN (for checks)."""
    dtype = jnp.asarray(state.pos).dtype
    d_alpha = jnp.zeros(3, dtype) if d_alpha is None else d_alpha
    d_accel = jnp.zeros(3, dtype) if d_accel is None else d_accel
    Rz = rot_z(state.rpy[2]).astype(dtype)
    A, B = continuous_dynamics(robot, state.rpy[2], jnp.asarray(feet_world, dtype) - state.pos,
                               Rz @ d_alpha, Rz @ d_accel)
    Ad, Bd = discretize(A, B, config.dt)

    def step(x, u):
        nxt = Ad @ x + Bd @ u
        return nxt, nxt

    _, xs = jax.lax.scan(step, state_vector(state), forces_seq)
    return xs
