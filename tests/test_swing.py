"""Swing-leg control: frames, Raibert footholds, Bézier swing and joint-space targets."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rlmpc_jax import kinematics, robots, swing

T_STANCE = np.full(4, 0.15)


def rot_z(yaw):
    return Rotation.from_euler("z", yaw).as_matrix()


def footholds(robot, pos=(0.0, 0.0, 0.3), yaw=0.0, v=(0, 0, 0), v_cmd=None, w_cmd=0.0,
              t_stance=T_STANCE, t_remaining=np.zeros(4), **kw):
    v_cmd = v if v_cmd is None else v_cmd
    f = swing.raibert_footholds(robot, jnp.asarray(pos, jnp.float32), jnp.float32(yaw),
                                jnp.asarray(v, jnp.float32), jnp.asarray(v_cmd, jnp.float32),
                                jnp.float32(w_cmd), jnp.asarray(t_stance, jnp.float32),
                                jnp.asarray(t_remaining, jnp.float32), **kw)
    assert f.shape == (4, 3) and f.dtype == jnp.float32
    return np.asarray(f, np.float64)


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------


def test_frames_round_trip_and_relative_velocity():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        r0 = Rotation.from_rotvec(rng.normal(size=3))
        omega = rng.normal(size=3)
        b0, vb = rng.normal(size=3), rng.normal(size=3)
        p0, u = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))  # trunk-frame motion

        def world(t):  # world points of p0 + u t carried by a trunk moving at (vb, omega)
            rot = (Rotation.from_rotvec(omega * t) * r0).as_matrix()
            return b0 + vb * t + (p0 + u * t) @ rot.T, rot

        pts, rot = world(0.0)
        np.testing.assert_allclose(swing.world_to_trunk(pts, b0, rot), p0, atol=1e-12)
        np.testing.assert_allclose(swing.trunk_to_world(p0, b0, rot), pts, atol=1e-12)
        h = 1e-6
        vel = (world(h)[0] - world(-h)[0]) / (2 * h)
        rel = swing.world_to_trunk_velocity(pts, vel, b0, vb, omega, rot)
        np.testing.assert_allclose(rel, u, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Raibert footholds
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_foothold_at_rest_is_under_the_hip(name):
    robot = robots.get(name)
    # The neutral point: where MuJoCo puts the feet at the nominal stance (under the thigh joints).
    neutral = np.array(robot.nominal_feet)[:, :2]
    for yaw in (0.0, 0.7):
        pos = np.array([1.0, -2.0, 0.31])
        f = footholds(robot, pos=pos, yaw=yaw, t_remaining=np.full(4, 0.1))
        expected = pos[:2] + neutral @ rot_z(yaw)[:2, :2].T
        np.testing.assert_allclose(f[:, :2], expected, atol=1e-5)
        np.testing.assert_allclose(f[:, 2], robot.foot_radius, atol=1e-7)  # foot centre on z = 0
    f = footholds(robot, ground_height=np.array([0.0, 0.1, 0.0, 0.1]))
    np.testing.assert_allclose(f[:, 2], robot.foot_radius + np.array([0, 0.1, 0, 0.1]), atol=1e-6)


def test_foothold_steady_speed_and_projection():
    robot = robots.get("a1")
    neutral = np.array(robot.nominal_feet)[:, :2]
    v = np.array([0.8, -0.3, 0.0])
    f = footholds(robot, v=v)  # touchdown now: only the (T_stance/2) v term
    np.testing.assert_allclose(f[:, :2] - neutral, T_STANCE[:, None] / 2 * v[:2], atol=1e-6)
    t_r = np.array([0.0, 0.05, 0.1, 0.15])  # the hip travels v t_r before touchdown
    t_st = np.array([0.15, 0.15, 0.2, 0.2])
    f = footholds(robot, v=v, t_remaining=t_r, t_stance=t_st)
    expected = neutral + v[:2] * t_r[:, None] + t_st[:, None] / 2 * v[:2]
    np.testing.assert_allclose(f[:, :2], expected, atol=1e-6)


def test_foothold_feedback_and_turning_terms():
    robot = robots.get("a1")
    neutral = np.array(robot.nominal_feet)[:, :2]
    # Slower than commanded: step back by k (v - v_cmd).
    f = footholds(robot, v=(0.4, 0, 0), v_cmd=(1.0, 0, 0))
    np.testing.assert_allclose(f[:, 0] - neutral[:, 0], 0.075 * 0.4 + 0.03 * (0.4 - 1.0), atol=1e-6)
    # Running forward while turning left: the feet go outward (right), ½ √(z0/g) v ω.
    f = footholds(robot, v=(1.0, 0, 0), w_cmd=2.0)
    c = 0.5 * np.sqrt(robot.nominal_height / 9.81)
    np.testing.assert_allclose(f[:, 1] - neutral[:, 1], -c * 1.0 * 2.0, atol=1e-6)
    f = footholds(robot, v=(1.0, 0, 0), w_cmd=2.0, centrifugal_gain=0.01)
    np.testing.assert_allclose(f[:, 1] - neutral[:, 1], -0.02, atol=1e-6)
    # Turning in place: the hips rotate by ω t_r before touchdown.
    t_r = np.array([0.1, 0.1, 0.2, 0.2])
    f = footholds(robot, yaw=0.3, w_cmd=2.0, t_remaining=t_r)
    for leg in range(4):
        np.testing.assert_allclose(f[leg, :2], rot_z(0.3 + 2.0 * t_r[leg])[:2, :2] @ neutral[leg],
                                   atol=1e-6)


def test_foothold_clipped_at_absurd_speed():
    robot = robots.get("go1")
    neutral = np.array(robot.nominal_feet)[:, :2]
    f = footholds(robot, v=(50.0, -80.0, 0.0), v_cmd=(0, 0, 0))
    np.testing.assert_allclose(f[:, :2] - neutral, np.tile([0.3, -0.3], (4, 1)), atol=1e-5)
    # Turning left at that speed: v × ω = (vy ω, -vx ω) = (-560, -350) dominates both axes.
    f = footholds(robot, v=(50.0, -80.0, 0.0), v_cmd=(0, 0, 0), w_cmd=7.0)
    np.testing.assert_allclose(f[:, :2] - neutral, np.tile([-0.3, -0.3], (4, 1)), atol=1e-5)
    f = footholds(robot, v=(50.0, -80.0, 0.0), max_offset=0.1)
    np.testing.assert_allclose(f[:, :2] - neutral, np.tile([0.1, -0.1], (4, 1)), atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Swing trajectory
# ---------------------------------------------------------------------------------------------


P0 = np.array([0.10, -0.13, 0.02])
P1 = np.array([0.25, -0.10, 0.09])  # touchdown 7 cm higher (a step)


def traj(progress, p0=P0, p1=P1, height=0.08, t_swing=0.15, dtype=jnp.float32):
    pos, vel = swing.swing_trajectory(jnp.asarray(p0, dtype), jnp.asarray(p1, dtype), height,
                                      jnp.asarray(progress, dtype), t_swing)
    return np.asarray(pos, np.float64), np.asarray(vel, np.float64)


def test_swing_ends_and_apex():
    pos, vel = traj(0.0)
    np.testing.assert_allclose(pos, P0, atol=1e-7)
    np.testing.assert_allclose(vel, 0.0, atol=1e-7)
    pos, vel = traj(1.0)
    np.testing.assert_allclose(pos, P1, atol=1e-7)
    np.testing.assert_allclose(vel, 0.0, atol=1e-7)
    apex = max(P0[2], P1[2]) + 0.08
    pos, vel = traj(0.5)
    np.testing.assert_allclose(pos, [*(0.5 * (P0[:2] + P1[:2])), apex], atol=1e-6)
    assert abs(vel[2]) < 1e-6
    # Progress is clipped: before lift-off / after touchdown the foot rests at the end points.
    for p, end in ((-0.4, P0), (1.7, P1)):
        pos, vel = traj(p)
        np.testing.assert_allclose(pos, end, atol=1e-7)
        np.testing.assert_allclose(vel, 0.0, atol=1e-7)
    # z never overshoots the apex nor dips below the lower end; x-y move monotonically.
    pos = np.stack([traj(p)[0] for p in np.linspace(0, 1, 101)])
    assert pos[:, 2].max() <= apex + 1e-6 and pos[:, 2].min() >= P0[2] - 1e-7
    assert np.all(np.diff(pos[:, 0]) >= 0) and np.all(np.diff(pos[:, 1]) >= 0)


def test_swing_velocity_is_time_derivative():
    t_swing = 0.2
    h = 1e-6
    with jax.enable_x64(True):
        for p in [0.05, 0.2, 0.37, 0.49, 0.51, 0.66, 0.93]:
            _, vel = traj(p, t_swing=t_swing, dtype=jnp.float64)
            fd = (traj(p + h, dtype=jnp.float64)[0] - traj(p - h, dtype=jnp.float64)[0]) / (2 * h)
            np.testing.assert_allclose(vel, fd / t_swing, atol=1e-6)
    _, vel = traj(0.3, t_swing=0.0)  # no swing time: finite, zero velocity
    np.testing.assert_array_equal(vel, np.zeros(3))


def test_swing_batched_over_legs():
    rng = np.random.default_rng(3)
    p0, p1 = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    prog = np.array([0.0, 0.3, 0.5, 0.9])
    t_swing = np.array([0.15, 0.15, 0.2, 0.0])
    pos, vel = swing.swing_trajectory(jnp.asarray(p0, jnp.float32), jnp.asarray(p1, jnp.float32),
                                      0.08, jnp.asarray(prog, jnp.float32), jnp.asarray(t_swing))
    fn = jax.jit(jax.vmap(swing.swing_trajectory, in_axes=(0, 0, None, 0, 0)))
    pos_v, vel_v = fn(jnp.asarray(p0, jnp.float32), jnp.asarray(p1, jnp.float32), 0.08,
                      jnp.asarray(prog, jnp.float32), jnp.asarray(t_swing, jnp.float32))
    for leg in range(4):
        pl, vl = traj(prog[leg], p0[leg], p1[leg], t_swing=t_swing[leg])
        np.testing.assert_allclose(pos[leg], pl, atol=1e-6)
        np.testing.assert_allclose(vel[leg], vl, atol=1e-5)
        np.testing.assert_allclose(pos_v[leg], pl, atol=1e-6)
        np.testing.assert_allclose(vel_v[leg], vl, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Joint-space swing targets
# ---------------------------------------------------------------------------------------------


def random_leg_q(robot, rng, n):
    q = np.tile(robot.nominal_q, (n, 1)) + rng.uniform(-1, 1, (n, 12)) * np.tile([0.3, 0.4, 0.4], 4)
    return np.clip(q, robot.joint_lower, robot.joint_upper)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_swing_joint_targets_round_trip_and_offsets(name):
    robot = robots.get(name)
    rng = np.random.default_rng(4)
    fk = jax.jit(lambda q: kinematics.foot_positions(robot, q))
    targets = jax.jit(lambda p, v, q, dq: swing.swing_joint_targets(robot, p, v, q, dq))
    exact = jax.jit(lambda p, v, q: swing.swing_joint_targets(robot, p, v, q, q * 0, damping=0.0))
    for q_true in random_leg_q(robot, rng, 5):
        q_true = jnp.asarray(q_true, jnp.float32)
        feet = fk(q_true)
        v = jnp.asarray(rng.normal(size=(4, 3)) * 0.5, jnp.float32)
        q_des, qd_des, ok = targets(feet, v, q_true, jnp.zeros(12, jnp.float32))
        assert bool(jnp.all(ok))
        np.testing.assert_allclose(fk(q_des), feet, atol=2e-5)  # back to the same feet
        dq = jnp.asarray(rng.uniform(-0.3, 0.3, 12), jnp.float32)
        q_off, qd_off, _ = targets(feet, v, q_true, dq)
        np.testing.assert_allclose(q_off - q_des, dq, atol=1e-6)  # Δq added as is
        np.testing.assert_array_equal(qd_off, qd_des)  # Δq does not change the rates
        # Joint rates: exact solution of J(q) q̇ = v (independent numpy solve), to the damping.
        jac = np.asarray(kinematics.foot_jacobians(robot, q_true), np.float64)
        expected = np.concatenate([np.linalg.solve(jac[l], np.asarray(v[l], np.float64))
                                   for l in range(4)])
        np.testing.assert_allclose(qd_des, expected, rtol=2e-2, atol=2e-3)
        _, qd_exact, _ = exact(feet, v, q_true)
        np.testing.assert_allclose(qd_exact, expected, rtol=1e-3, atol=1e-4)


def test_swing_joint_targets_singular_leg_is_finite():
    robot = robots.get("a1")
    q = np.array(robot.nominal_q)
    q[1:3] = [0.0, 0.0]  # FR leg stretched straight: thigh and calf columns parallel
    feet = kinematics.foot_positions(robot, jnp.asarray(robot.nominal_q, jnp.float32))
    v = jnp.asarray(np.tile([0.0, 0.0, 1.0], (4, 1)), jnp.float32)  # along the stretched leg
    _, qd, _ = swing.swing_joint_targets(robot, feet, v, jnp.asarray(q, jnp.float32),
                                         jnp.zeros(12, jnp.float32))
    qd = np.asarray(qd)
    assert np.all(np.isfinite(qd))
    assert np.abs(qd[:3]).max() <= 1.0 / (2 * 5e-3) + 1e-3  # bounded by |v| / (2 λ)


def test_swing_joint_targets_vmap_matches_single():
    robot = robots.get("go1")
    rng = np.random.default_rng(5)
    q = jnp.asarray(random_leg_q(robot, rng, 6), jnp.float32)
    feet = jax.vmap(lambda x: kinematics.foot_positions(robot, x))(q) + 0.01
    v = jnp.asarray(rng.normal(size=(6, 4, 3)), jnp.float32)
    dq = jnp.asarray(rng.uniform(-0.3, 0.3, (6, 12)), jnp.float32)
    def fn(p, vv, qq, d):
        return swing.swing_joint_targets(robot, p, vv, qq, d)
    batched = jax.jit(jax.vmap(fn))(feet, v, q, dq)
    for i in range(6):
        single = fn(feet[i], v[i], q[i], dq[i])
        for b, s in zip(batched, single):
            np.testing.assert_allclose(b[i], s, atol=1e-5)
    # Footholds batched over robots' states.
    pos = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    yaw = jnp.asarray(rng.uniform(-3, 3, 6), jnp.float32)
    vel = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    w = jnp.asarray(rng.normal(size=6), jnp.float32)
    t_r = jnp.asarray(rng.uniform(0, 0.15, (6, 4)), jnp.float32)
    t_st = jnp.full((6, 4), 0.15, jnp.float32)

    def foot_fn(p, y, vv, ww, ts, tr):
        return swing.raibert_footholds(robot, p, y, vv, 0.5 * vv, ww, ts, tr)

    batched = jax.jit(jax.vmap(foot_fn))(pos, yaw, vel, w, t_st, t_r)
    for i in range(6):
        single = foot_fn(pos[i], yaw[i], vel[i], w[i], t_st[i], t_r[i])
        np.testing.assert_allclose(batched[i], single, atol=1e-6)
