"""The helpers the sources share: online noise estimation (:mod:`fusion.noise`), the
PX4-style status record (:mod:`fusion.sources.status`) and the rejection streak
(:mod:`fusion.sources.gate`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.noise import NoiseEstimate, SecondDifferences, second_difference
from fusion.sources.gate import RejectionStreak
from fusion.sources.status import STATUS_FIELDS, AidSourceStatus


def test_second_difference_annihilates_a_straight_line() -> None:
    for t0, t1, t2 in [(0.0, 0.1, 0.2), (0.0, 0.03, 0.2), (5.0, 5.5, 5.51)]:
        assert second_difference(t0, 3.0 + 2.0 * t0, t1, 3.0 + 2.0 * t1, t2,
                                 3.0 + 2.0 * t2) == pytest.approx(0.0, abs=1e-18)
    assert math.isnan(second_difference(0.0, 1.0, 0.0, 1.0, 0.1, 1.0))


def test_second_difference_is_unbiased_for_white_noise_with_jitter() -> None:
    """E[δ²/Σc²] = σ² whatever the spacing (a climb plus 0.3 m of white noise)."""
    rng = np.random.default_rng(1)
    n = 20000
    t = np.cumsum(rng.uniform(0.05, 0.2, n))
    y = 1.5 * t + rng.normal(0.0, 0.3, n)
    x2 = [second_difference(t[i], y[i], t[i + 1], y[i + 1], t[i + 2], y[i + 2])
          for i in range(n - 2)]
    assert np.mean(x2) == pytest.approx(0.09, rel=0.05)


@pytest.mark.parametrize(("true_std", "prior_std"), [(1.0, 0.5), (0.1, 0.5), (0.05, 2.0)])
def test_noise_estimate_learns_from_its_prior(true_std: float, prior_std: float) -> None:
    """The same prior serves a 1 m paper-grade barometer and a 0.05 m one: within a few
    hundred samples the estimate is the sensor's."""
    rng = np.random.default_rng(2)
    est = NoiseEstimate(prior_std, tau_s=60.0, lo=0.01, hi=5.0)
    sd = SecondDifferences(est)
    assert est.std == pytest.approx(prior_std)
    for i in range(3000):
        sd.add(i * 0.1, 0.2 * i * 0.1 + rng.normal(0.0, true_std))
    assert est.std == pytest.approx(true_std, rel=0.1)
    assert est.n == 2998


def test_noise_estimate_is_bounded_and_robust_to_a_spike() -> None:
    rng = np.random.default_rng(3)
    est = NoiseEstimate(0.1, tau_s=60.0, lo=0.01, hi=5.0)
    sd = SecondDifferences(est)
    for i in range(600):
        sd.add(i * 0.1, rng.normal(0.0, 0.1) + (50.0 if i == 300 else 0.0))
    assert est.std < 0.2  # one 50 m spike does not make a 0.1 m sensor a 5 m one
    flat = NoiseEstimate(0.1, tau_s=60.0, lo=0.01, hi=5.0)
    for _ in range(5000):
        flat.add(0.0, 0.1)
    assert flat.std == pytest.approx(0.01)  # the lower bound
    big = NoiseEstimate(0.1, tau_s=60.0, lo=0.01, hi=5.0)
    for _ in range(500):
        big.add(1e6, 0.1)
    assert big.std == pytest.approx(5.0)  # the upper bound
    big.add(math.nan, 0.1)
    big.add(-1.0, 0.1)
    assert big.std == pytest.approx(5.0) and big.n == 500


def test_second_differences_restart_after_a_gap_or_repeated_time() -> None:
    est = NoiseEstimate(0.5, tau_s=60.0)
    sd = SecondDifferences(est, max_span_s=1.0)
    for t in (0.0, 0.1, 0.2):
        sd.add(t, 0.0)
    assert est.n == 1
    sd.add(5.0, 100.0)  # after a gap: a new triple starts
    sd.add(5.1, 100.0)
    assert est.n == 1
    sd.add(5.1, 3.0)  # a repeated time: start again
    assert est.n == 1


def test_status_record_has_px4_fields_and_test_ratio() -> None:
    for name in ("observation", "observation_variance", "innovation", "innovation_variance",
                 "test_ratio", "innovation_rejected", "fused", "time_last_fuse"):
        assert name in STATUS_FIELDS
    st = AidSourceStatus()
    assert st.record(1.0, 5.0, 0.25, 1.0, 0.5, gate=5.0)
    assert st.test_ratio == pytest.approx(1.0 / (25.0 * 0.5))
    assert not st.innovation_rejected and not st.fused
    st.mark_fused(1.0)
    assert st.fused and st.time_last_fuse == 1.0 and st.n_fused == 1
    assert not st.record(2.0, 9.0, 0.25, 4.0, 0.5, gate=5.0)
    assert st.innovation_rejected
    st.mark_rejected()
    assert not st.fused and st.time_last_fuse == 1.0 and st.n_rejected == 1
    assert not st.record(3.0, 1.0, 0.25, 1.0, 0.0, gate=5.0)  # S = 0: rejected
    d = st.as_dict()
    assert set(d) == set(STATUS_FIELDS) and d["n_rejected"] == 1.0


def test_rejection_streak_tells_a_step_from_noise() -> None:
    s = RejectionStreak()
    for i in range(10):
        s.add(10.0 + 0.1 * i, 3.0 + 0.1 * (-1) ** i)
    assert s.since == 10.0 and s.duration(11.0) == pytest.approx(1.0)
    assert s.consistent() and s.median() == pytest.approx(3.1)
    s.clear()
    for i in range(10):
        s.add(float(i), (-1) ** i * 3.0)
    assert not s.consistent()
    s.clear()
    assert s.duration(100.0) == 0.0 and not s.consistent()
