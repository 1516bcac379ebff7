"""Gait tables and the phase scheduler, against hand-written contact sequences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import gait as gaits

FR, FL, RR, RL = range(4)
SEG = 0.1  # one segment of a 10-segment gait, in phase
MID = 0.5 * SEG  # middle of the first segment: away from any boundary


def plan(name, phase=0.0, horizon=10):
    return np.asarray(gaits.contact_plan(gaits.get_gait(name), jnp.float32(phase), horizon))


def test_registry_and_unknown_name():
    for name in ["trot", "flying_trot", "stand", "pace", "bound", "pronk", "walk", "gallop"]:
        g = gaits.get_gait(name)
        assert g.name == name and g.segments == 10
        assert g.cycle_time(0.03) == pytest.approx(0.3)
    with pytest.raises(ValueError) as err:
        gaits.get_gait("moonwalk")
    for name in gaits.GAIT_NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError):
        gaits.Gait("bad", offsets=(0, 0, 0, 10), durations=(5, 5, 5, 5))
    with pytest.raises(ValueError):
        gaits.Gait("bad", offsets=(0, 0, 0), durations=(5, 5, 5))


def test_trot_plan_by_hand():
    p = plan("trot")
    first_half = np.arange(10) < 5
    expected = np.stack([first_half, ~first_half, ~first_half, first_half], axis=1).astype(float)
    np.testing.assert_array_equal(p, expected)
    assert p.dtype == np.float32
    # Diagonal pairs in phase, opposite pairs out of phase, 5 of 10 steps each, 2 feet always down.
    np.testing.assert_array_equal(p[:, FR], p[:, RL])
    np.testing.assert_array_equal(p[:, FL], p[:, RR])
    assert np.all(p[:, FR] != p[:, FL])
    np.testing.assert_array_equal(p.sum(0), [5, 5, 5, 5])
    np.testing.assert_array_equal(p.sum(1), np.full(10, 2))


def test_flying_trot_has_flight_phases():
    p = plan("flying_trot")
    np.testing.assert_array_equal(p[:, FR], p[:, RL])
    np.testing.assert_array_equal(p[:, FL], p[:, RR])
    np.testing.assert_array_equal(p.sum(0), [4, 4, 4, 4])
    feet_down = p.sum(1)
    assert set(feet_down) == {0, 2}
    assert list(np.flatnonzero(feet_down == 0)) == [4, 9]  # after each pair's stance
    assert np.all(p[:, FR] * p[:, FL] == 0)  # pairs never overlap


@pytest.mark.parametrize("phase", [0.0, 0.123, 0.5, 0.999])
def test_stand_is_always_in_stance_and_never_divides_by_zero(phase):
    g = gaits.get_gait("stand")
    np.testing.assert_array_equal(plan("stand", phase), np.ones((10, 4)))
    assert bool(jnp.all(gaits.in_stance(g, jnp.float32(phase))))
    np.testing.assert_array_equal(gaits.swing_time(g), np.zeros(4))
    for fn in (gaits.swing_progress, gaits.stance_progress, gaits.swing_time_remaining,
               gaits.stance_time_remaining, gaits.leg_phase):
        out = np.asarray(fn(g, jnp.float32(phase)))
        assert out.shape == (4,) and np.all(np.isfinite(out))
    np.testing.assert_array_equal(gaits.swing_progress(g, jnp.float32(phase)), np.zeros(4))
    np.testing.assert_array_equal(gaits.swing_time_remaining(g, jnp.float32(phase)), np.zeros(4))


def test_pace_bound_pronk_pairs():
    p = plan("pace")
    np.testing.assert_array_equal(p[:, FR], p[:, RR])  # right side together
    np.testing.assert_array_equal(p[:, FL], p[:, RL])
    assert np.all(p[:, FR] != p[:, FL])
    p = plan("bound")
    np.testing.assert_array_equal(p[:, FR], p[:, FL])  # front pair together
    np.testing.assert_array_equal(p[:, RR], p[:, RL])
    assert np.all(p[:, FR] != p[:, RR])
    p = plan("pronk")
    for leg in range(4):
        np.testing.assert_array_equal(p[:, leg], p[:, FR])
    assert p[:, FR].sum() == 4 and np.all(p[4:, :] == 0)  # 6 segments of flight


def test_walk_lifts_one_leg_at_a_time():
    p = plan("walk")
    assert p.sum(1).min() >= 3  # never fewer than 3 feet down
    swing = 1 - p
    for leg in range(4):
        # Each leg lifts exactly once per cycle: one contiguous (cyclic) run of swing steps.
        lifts = np.sum((p[:, leg] == 1) & (np.roll(p[:, leg], -1) == 0))
        assert lifts == 1 and 1 <= swing[:, leg].sum() <= 3
    # Lateral sequence: RL, FL, RR, FR lift off in that cyclic order.
    liftoff = [int(np.flatnonzero((p[:, leg] == 1) & (np.roll(p[:, leg], -1) == 0))[0]) + 1
               for leg in range(4)]
    order = sorted(range(4), key=lambda leg: (liftoff[leg] - liftoff[RL]) % 10)
    assert order == [RL, FL, RR, FR]


def test_gallop_has_four_beats_and_a_flight():
    g = gaits.get_gait("gallop")
    p = plan("gallop")
    np.testing.assert_array_equal(p.sum(0), [4, 4, 4, 4])
    assert np.any(p.sum(1) == 0)
    assert len(set(g.offsets)) == 4  # four distinct touchdowns


@pytest.mark.parametrize("name", ["trot", "flying_trot", "walk", "gallop", "bound"])
def test_contact_plan_row0_and_shift(name):
    g = gaits.get_gait(name)
    rng = np.random.default_rng(0)
    phases = np.concatenate([rng.uniform(0, 1, 50), np.arange(10) / 10.0]).astype(np.float32)
    p = np.asarray(gaits.contact_plan(g, jnp.asarray(phases), horizon=15))  # (60, 15, 4)
    np.testing.assert_array_equal(p[:, 0], np.asarray(gaits.in_stance(g, jnp.asarray(phases))))
    # Row k is the contact state k MPC steps (k segments) later; the table repeats every cycle.
    later = phases[:, None] + np.float32(SEG) * np.arange(15, dtype=np.float32) + np.float32(1e-5)
    np.testing.assert_array_equal(p, np.asarray(gaits.in_stance(g, jnp.asarray(later % 1.0))))
    np.testing.assert_array_equal(p[:, 10:], p[:, :5])


def test_advance_full_cycle_and_mpc_ticks_line_up():
    g = gaits.get_gait("trot")
    state = gaits.init_state(0.37)
    once = gaits.advance(g, state, 0.3)
    assert float(once.phase) == pytest.approx(0.37, abs=1e-6)
    # 1 kHz steps for 3 cycles in float32: every 30th step is an MPC tick on a segment boundary,
    # and its plan must be the table rolled by whole segments (no off-by-one from round-off).
    step = jax.jit(lambda s: gaits.advance(g, s, 0.001))
    state = gaits.init_state(0.0)
    reference = plan("trot", MID)
    for tick in range(1, 31):
        for _ in range(30):
            state = step(state)
        p = np.asarray(gaits.contact_plan(g, state.phase))
        np.testing.assert_array_equal(p, np.roll(reference, -tick, axis=0))
    phase = float(state.phase)
    assert min(phase, 1.0 - phase) < 1e-4  # back at phase 0 after 3 whole cycles
    assert state.phase.dtype == jnp.float32


def test_progress_and_times():
    g = gaits.get_gait("trot")  # FR stance [0, 0.5), swing [0.5, 1)
    dt_mpc = 0.03
    np.testing.assert_allclose(gaits.stance_time(g, dt_mpc), np.full(4, 0.15), rtol=1e-6)
    np.testing.assert_allclose(gaits.swing_time(g, dt_mpc), np.full(4, 0.15), rtol=1e-6)
    phase = jnp.float32(0.2)  # FR/RL 40 % into stance, FL/RR 40 % into swing
    np.testing.assert_allclose(gaits.stance_progress(g, phase), [0.4, 0, 0, 0.4], atol=1e-6)
    np.testing.assert_allclose(gaits.swing_progress(g, phase), [0, 0.4, 0.4, 0], atol=1e-6)
    np.testing.assert_allclose(gaits.leg_phase(g, phase), [0.2, 0.7, 0.7, 0.2], atol=1e-6)
    np.testing.assert_allclose(gaits.stance_time_remaining(g, phase, dt_mpc),
                               [0.09, 0.15, 0.15, 0.09], atol=1e-6)
    np.testing.assert_allclose(gaits.swing_time_remaining(g, phase, dt_mpc),
                               [0.15, 0.09, 0.09, 0.15], atol=1e-6)
    # Swing progress of FR rises monotonically over its swing and reaches 1 at touchdown.
    phases = jnp.linspace(0.5, 0.9998, 200, dtype=jnp.float32)
    prog = np.asarray(jax.vmap(lambda p: gaits.swing_progress(g, p))(phases))[:, FR]
    assert prog[0] == 0.0 and np.all(np.diff(prog) > 0) and prog[-1] > 0.999
    remaining = np.asarray(jax.vmap(lambda p: gaits.swing_time_remaining(g, p))(phases))[:, FR]
    np.testing.assert_allclose(remaining, (1.0 - prog) * 0.15, atol=1e-6)
    assert bool(gaits.in_stance(g, jnp.float32(0.0))[FR])  # touchdown instant is stance
    assert not bool(gaits.in_stance(g, jnp.float32(0.5))[FR])  # lift-off instant is swing
    # Stance progress runs to 1 over the stance.
    phases = jnp.linspace(0.0, 0.4998, 200, dtype=jnp.float32)
    prog = np.asarray(jax.vmap(lambda p: gaits.stance_progress(g, p))(phases))[:, FR]
    assert prog[0] == 0.0 and np.all(np.diff(prog) > 0) and prog[-1] > 0.999


def test_jit_vmap_match_unbatched():
    g = gaits.get_gait("gallop")
    phases = jnp.asarray(np.random.default_rng(1).uniform(0, 1, 6), jnp.float32)
    fns = {
        "plan": lambda p: gaits.contact_plan(g, p, horizon=10),
        "stance": lambda p: gaits.in_stance(g, p),
        "swing_prog": lambda p: gaits.swing_progress(g, p),
        "stance_prog": lambda p: gaits.stance_progress(g, p),
        "t_swing": lambda p: gaits.swing_time_remaining(g, p),
        "t_stance": lambda p: gaits.stance_time_remaining(g, p),
        "advance": lambda p: gaits.advance(g, gaits.GaitState(p), 0.007).phase,
    }
    for name, fn in fns.items():
        batched = np.asarray(jax.jit(jax.vmap(fn))(phases))
        broadcast = np.asarray(fn(phases))  # leading batch dims broadcast too
        for i in range(len(phases)):
            single = np.asarray(fn(phases[i]))
            np.testing.assert_allclose(batched[i], single, atol=1e-7, err_msg=name)
            np.testing.assert_allclose(broadcast[i], single, atol=1e-7, err_msg=name)
