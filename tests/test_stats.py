"""Cell statistics: the Wilson interval against known values, metrics over survivors, verdicts."""
import pytest

from rlmpc_jax.experiments import stats, table


@pytest.mark.parametrize("k, n, lo, hi", [
    # Reference values: Wilson score interval, z = 1.96 (e.g. Newcombe 1998, Table I; statsmodels
    # proportion_confint(method="wilson")).
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0, 0.1611),
    (20, 20, 0.8389, 1.0),
    (10, 20, 0.2993, 0.7007),
])
def test_wilson_interval_against_known_values(k, n, lo, hi):
    got = stats.wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_refuses_impossible_counts():
    with pytest.raises(ValueError, match="k=3 successes of n=2"):
        stats.wilson(3, 2)
    assert stats.wilson(0, 0) == (0.0, 1.0)


def _rows(successes, fails, metric=1.0, fall_t=2.0):
    ok = [{"status": "ok", "success": True, "survived": True, "peak_vx_body": metric + 0.01 * i,
           "time_to_fall_s": None} for i in range(successes)]
    bad = [{"status": "ok", "success": False, "survived": False, "peak_vx_body": 9.0,
            "time_to_fall_s": fall_t + 0.1 * i} for i in range(fails)]
    return ok + bad


def test_cell_takes_the_metric_over_survivors_and_the_falls_apart():
    c = stats.cell(_rows(3, 2), "peak_vx_body")
    assert (c["success"], c["n"], c["falls"]) == (3, 5, 2)
    assert c["values"]["n"] == 3 and c["values"]["mean"] == pytest.approx(1.01)  # 9.0 not included
    assert c["time_to_fall"]["mean"] == pytest.approx(2.05)


def test_verdict_needs_intervals_apart():
    rl = {**stats.cell(_rows(20, 0, 3.0), "peak_vx_body")}
    base = {**stats.cell(_rows(0, 20), "peak_vx_body")}
    assert table.verdict(rl, base) == "supported (success)"
    close = stats.cell(_rows(18, 2, 3.0), "peak_vx_body")
    assert table.verdict(rl, close) == "not supported: intervals overlap"  # 20/20 vs 18/20
    alike = stats.cell(_rows(20, 0, 2.0), "peak_vx_body")
    assert table.verdict(rl, alike) == "supported on peak speed; success intervals overlap"
    assert table.verdict(alike, rl) == "contradicted on peak speed: baseline better"
    assert table.verdict(rl, rl) == "not supported: intervals overlap"
