"""Each source's control on its own: the decisions, and the numbers in its status record.

The controls are pure bookkeeping — they get innovations (:class:`Innovation`) and say
what to do — so they are tested here without a filter; how the estimator acts on their
decisions is tested in test_estimator.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.atmosphere import hypsometric_scale, isa_temperature_c
from fusion.config import BaroConfig, GnssConfig, ReferenceConfig, ZeroVelocityConfig
from fusion.filters.height import Innovation, Row
from fusion.sources.baro.control import BaroControl, BaroState, Decision
from fusion.sources.baro.scale import BaroScale
from fusion.sources.gate import OffsetDecision
from fusion.sources.gnss.control import GnssControl
from fusion.sources.reference.control import ReferenceControl, ReferenceState
from fusion.sources.zero_velocity.control import ClimbRate, RestDetector, ZuptDecision

ROW0 = Row((), ())
G0 = np.zeros(0)


def _inn(nu: float, s: float = 0.01, r: float = 0.0025) -> Innovation:
    return Innovation(nu, s, r, ROW0, G0)


# ---------------------------------------------------------------- barometer
def test_baro_validity_stuck_and_delay_window() -> None:
    ctl = BaroControl(BaroConfig(delay_s=0.1))
    assert ctl.valid(1.0, 101325.0)
    for bad in (math.nan, math.inf, 5000.0, 2e5):
        assert not ctl.valid(1.0, bad)
    assert not ctl.valid(math.nan, 101325.0)
    for i in range(30):
        stuck = ctl.check_stuck(i * 0.1, 101325.0)
    assert stuck and ctl.stuck
    assert not ctl.check_stuck(3.1, 101326.0)
    assert ctl.age(10.0, 10.0) == pytest.approx(0.1)  # its delay
    assert ctl.age(10.0, 10.3) == 0.0  # a little ahead: taken as now
    assert ctl.age(10.0, 11.0) is None and ctl.age(10.0, 7.0) is None
    assert ctl.timed_out(3.1 + 1.5) and not ctl.timed_out(3.5)


def test_same_baro_value_across_a_logging_gap_is_not_stuck() -> None:
    """A quantised barometer can read the same before and after a pause of the log: only
    consecutive samples count towards "stuck"."""
    ctl = BaroControl(BaroConfig())
    for i in range(10):
        assert not ctl.check_stuck(i * 0.1, 101325.0)
    assert not ctl.check_stuck(0.9 + 74.0, 101325.0)  # the first sample after the gap
    for i in range(1, 30):  # and a reading that then really does not change is stuck
        stuck = ctl.check_stuck(74.9 + i * 0.1, 101325.0)
    assert stuck


def test_baro_gate_huber_and_status_record() -> None:
    ctl = BaroControl(BaroConfig())
    d, inn = ctl.decide(1.0, 2.0, _inn(0.05), 5.0, False)
    assert d == Decision.FUSE and not ctl.downweighted
    assert ctl.status.test_ratio == pytest.approx(0.05**2 / (25 * 0.01))
    ctl.fused(1.0)
    assert ctl.status.fused and ctl.status.time_last_fuse == 1.0
    d, inn = ctl.decide(1.1, 2.0, _inn(0.4), 5.0, False)  # 4σ: inside the gate, heavier
    assert d == Decision.FUSE and ctl.downweighted and inn.r > 0.0025
    assert ctl.status.observation_variance == inn.r
    d, _ = ctl.decide(1.2, 2.0, _inn(2.0), 5.0, False)  # 20σ: rejected, a spike
    assert d == Decision.REJECT and ctl.status.innovation_rejected
    assert ctl.state == BaroState.REJECTING and not ctl.gradual
    d, _ = ctl.decide(1.3, 2.0, _inn(0.02), 5.0, False)
    assert d == Decision.FUSE and ctl.state == BaroState.OK  # forgotten


def _streak(ctl: BaroControl, nu: float, t0: float = 10.0, n: int = 60,
            imu_suspect: bool = False) -> list[Decision]:
    return [ctl.decide(t0 + 0.05 * i, 0.0, _inn(nu + 0.01 * (-1) ** i), 5.0, imu_suspect)[0]
            for i in range(n)]


def test_baro_step_the_imu_did_not_see_is_held_as_a_fault() -> None:
    ctl = BaroControl(BaroConfig(fault_after_s=2.0, reject_timeout_s=5.0))
    decisions = _streak(ctl, 3.0)
    assert Decision.RESET not in decisions and ctl.state == BaroState.FAULT
    assert ctl.fault_step == pytest.approx(3.0, abs=0.02)
    assert not ctl.rejected_too_long(13.0, 0.2)
    assert ctl.rejected_too_long(15.1, 0.2)
    assert ctl.rejected_too_long(12.5, 5.0)  # σ beyond fault_max_std_m
    # the σ growing over the step does not let it in ...
    d, _ = ctl.decide(20.0, 0.0, _inn(3.0, s=1.0), 5.0, False)
    assert d == Decision.REJECT
    # ... the barometer coming back does
    d, _ = ctl.decide(20.1, 0.0, _inn(0.05), 5.0, False)
    assert d == Decision.FUSE and ctl.state == BaroState.OK


def test_baro_step_with_imu_evidence_or_a_drifting_imu_is_a_reset() -> None:
    ctl = BaroControl(BaroConfig(fault_after_s=2.0))
    decisions = _streak(ctl, 3.0, imu_suspect=True)
    assert decisions.count(Decision.RESET) == 1 and ctl.n_resets == 1
    assert "clipped" in ctl.reset_reason
    # a disagreement that grows into the gate: the IMU path drifting
    ctl = BaroControl(BaroConfig(fault_after_s=2.0))
    first = [ctl.decide(10.0 + 0.05 * i, 0.0, _inn(0.1 + 0.012 * i), 5.0, False)[0]
             for i in range(120)]
    assert first[0] == Decision.FUSE and Decision.RESET in first
    assert ctl.n_resets == 1 and "drifted" in ctl.reset_reason


def test_baro_noise_is_learned_from_the_data() -> None:
    rng = np.random.default_rng(4)
    ctl = BaroControl(BaroConfig(noise_m=0.5))
    for i in range(2000):
        t = i * 0.05
        z = 2.0 * math.sin(0.5 * t) + rng.normal(0.0, 0.1)
        imu = 2.0 * math.sin(0.5 * t)  # the IMU saw the motion
        ctl.learn(t, z, z - imu)
    assert math.sqrt(ctl.noise_var) == pytest.approx(0.1, rel=0.1)
    r, gate = ctl.noise_and_gate(True)
    assert r == pytest.approx(ctl.noise_var + 1.0) and gate == 8.0
    fixed = BaroControl(BaroConfig(noise_m=0.3, learn_noise=False))
    assert fixed.noise_var == pytest.approx(0.09)


def test_baro_scale_never_takes_a_die_temperature() -> None:
    sc = BaroScale()
    sc.choose(95000.0, None, 0.05, 0.005)
    assert sc.source == "standard atmosphere at the pressure altitude" and not sc.known
    assert sc.temperature_c == pytest.approx(isa_temperature_c(95000.0))
    assert sc.prior_std == 0.05
    sc.choose(95000.0, 30.0, 0.05, 0.005)
    assert sc.known and sc.scale_m == pytest.approx(hypsometric_scale(30.0))
    assert sc.prior_std == 0.005
    sc.choose(95000.0, 500.0, 0.05, 0.005)  # not a temperature
    assert not sc.known
    k, var = sc.scale_error_for(sc.temperature_c + 10.0)
    assert k == pytest.approx(-10.0 / (sc.temperature_c + 283.15), rel=1e-3)
    assert math.sqrt(var) == pytest.approx(1.0 / 288.0, rel=0.1)
    assert sc.effective_temperature_c(k) == pytest.approx(sc.temperature_c + 10.0, abs=1e-6)
    paper = BaroScale("paper")
    paper.choose(101325.0, 25.0, 0.05, 0.005)
    assert "eq. 5" in paper.source and not paper.known


# ---------------------------------------------------------------- reference
def test_reference_latency_order_and_state() -> None:
    cfg = ReferenceConfig(latency_s=0.2, timeout_s=5.0)
    ctl = ReferenceControl(cfg)
    assert ctl.state(0.0) == ReferenceState.NONE
    assert ctl.accept(10.0, 100000.0, 20.0) == pytest.approx(9.8)
    assert ctl.accept(10.0, 100000.0, None) is None  # not after the last one
    assert ctl.accept(math.nan, 100000.0, None) is None
    assert ctl.accept(11.0, 500.0, None) is None
    assert (ctl.n_used, ctl.n_out_of_order, ctl.n_invalid) == (1, 1, 2)
    assert ctl.temperature_c == 20.0
    assert ctl.state(12.0) == ReferenceState.ACTIVE
    assert ctl.state(20.0) == ReferenceState.LOST
    y = ctl.apparent_height(99990.0, 8400.0, "hypsometric")
    assert y == pytest.approx(8400.0 * math.log(100000.0 / 99990.0))


def test_reference_offset_is_relearnt_after_a_lasting_step() -> None:
    ctl = ReferenceControl(ReferenceConfig(fault_after_s=5.0))
    assert ctl.decide(1.0, 0.0, _inn(0.01)) == OffsetDecision.FUSE
    out = [ctl.decide(2.0 + 0.1 * i, 0.0, _inn(2.0 + 0.01 * (-1) ** i)) for i in range(60)]
    assert out.count(OffsetDecision.RELEARN) == 1 and ctl.n_steps == 1
    assert out[0] == OffsetDecision.REJECT and ctl.status.n_rejected > 0


def test_reference_noise_learned_from_its_own_second_differences() -> None:
    rng = np.random.default_rng(5)
    ctl = ReferenceControl(ReferenceConfig(noise_m=0.5))
    for i in range(1500):
        t = i * 0.1
        ctl.learn(t, 0.004 * t + rng.normal(0.0, 1.0))  # a paper-grade sensor, a front
    assert math.sqrt(ctl.noise_var) == pytest.approx(1.0, rel=0.1)


# ---------------------------------------------------------------- GNSS
def test_gnss_accuracy_bounds_and_window() -> None:
    cfg = GnssConfig(default_vacc_m=5.0, min_vacc_m=0.3, max_vacc_m=20.0)
    ctl = GnssControl(cfg)
    assert ctl.accept(1.0, 500.0, None) and ctl.vacc_var == pytest.approx(25.0)
    assert ctl.accept(1.1, 500.0, 0.1) and ctl.vacc_var == pytest.approx(0.09)
    assert not ctl.accept(1.2, 500.0, 50.0) and ctl.n_bad_accuracy == 1
    assert not ctl.accept(1.2, math.nan, 1.0) and not ctl.accept(1.0, 500.0, 1.0)
    assert not ctl.accept(1.3, 1e6, 1.0) and ctl.n_invalid == 3
    assert ctl.age(10.0, 9.9) == pytest.approx(0.1)
    assert ctl.age(10.0, 5.0) is None
    assert ctl.slow_error_var >= 0.1 * ctl.vacc_var


def test_gnss_datum_relearnt_after_a_lasting_step() -> None:
    ctl = GnssControl(GnssConfig(fault_after_s=5.0))
    assert ctl.decide(1.0, 500.0, _inn(0.1, s=0.5)) == OffsetDecision.FUSE
    ctl.fused(1.0)
    assert ctl.active(3.0) and not ctl.active(10.0)
    out = [ctl.decide(2.0 + 0.2 * i, 500.0, _inn(30.0 + 0.1 * (-1) ** i, s=0.5))
           for i in range(40)]
    assert out.count(OffsetDecision.RELEARN) == 1 and ctl.n_steps == 1


# ---------------------------------------------------------------- rest
def test_climb_rate_window_and_honest_sigma() -> None:
    cfg = ZeroVelocityConfig(climb_rate_window_s=2.0, climb_rate_tol_mps=0.05)
    cr = ClimbRate(cfg)
    rng = np.random.default_rng(6)
    for i in range(60):
        cr.update(i * 0.05, rng.normal(0.0, 0.05), 0.05)
    assert cr.still() and abs(cr.rate) < 0.1
    # σ of a least-squares slope of 40 samples over 2 s
    assert cr.rate_std == pytest.approx(0.05 / math.sqrt(40 * 4.0 / 12.0), rel=0.1)
    for i in range(60, 120):  # a steady 0.5 m/s climb the accelerometer cannot see
        cr.update(i * 0.05, 0.5 * (i - 60) * 0.05 + rng.normal(0.0, 0.05), 0.05)
    assert not cr.still() and cr.rate == pytest.approx(0.5, abs=0.05)
    for i in range(120, 180):  # stopped: one window later, still again
        cr.update(i * 0.05, 1.5 + rng.normal(0.0, 0.05), 0.05)
    assert cr.still()
    cr.reset()
    assert not cr.still()  # unknown is not still


def _still(det: RestDetector, t0: float, seconds: float, velocity_std: float = 0.01,
           e: float = 0.0) -> list[bool]:
    return [det.sample(t0 + i * 0.005, e, 0.0, lambda: (0.01, velocity_std))
            for i in range(round(seconds / 0.005))]


def test_rest_needs_every_test_and_a_known_speed() -> None:
    cfg = ZeroVelocityConfig(min_duration_s=0.5)
    det = RestDetector(cfg)
    for i in range(60):
        det.climb.update(i * 0.05, 0.0, 0.05)
    assert any(_still(det, 3.0, 1.0))
    assert det.at_rest(4.0)
    # the speed unknown (a start in flight): no rest, however still the IMU
    det2 = RestDetector(cfg)
    for i in range(60):
        det2.climb.update(i * 0.05, 0.0, 0.05)
    assert not any(_still(det2, 3.0, 2.0, velocity_std=1.0))
    # the barometer climbing: no rest
    det3 = RestDetector(cfg)
    for i in range(60):
        det3.climb.update(i * 0.05, 0.5 * i * 0.05, 0.05)
    assert not any(_still(det3, 3.0, 2.0))
    # armed: the motors run
    det.set_armed(True)
    assert not any(_still(det, 5.0, 1.0)) and not det.at_rest(6.0)
    # a gentle acceleration: the window mean sees it
    det4 = RestDetector(cfg)
    for i in range(60):
        det4.climb.update(i * 0.05, 0.0, 0.05)
    assert not any(_still(det4, 3.0, 2.0, e=0.1))


def test_zero_velocity_innovation_test_releases_at_once() -> None:
    det = RestDetector(ZeroVelocityConfig(gate_sigma=3.0, min_speed_mps=0.05))
    det.still_since = 0.0
    assert det.decide(1.0, _inn(0.01, s=1e-4, r=4e-6)) == ZuptDecision.FUSE
    assert det.decide(1.1, _inn(-0.3, s=1e-4, r=4e-6)) == ZuptDecision.REJECT
    assert det.still_since == math.inf and det.status.n_rejected == 1
    # the vehicle stops (the IMU sees 0.3 m/s lost), and a few cm/s beyond 3σ is then the
    # filter's own velocity error: fused
    _still(det, 1.2, 1.0, e=-0.3)
    det.still_since = 0.0
    assert det.decide(2.3, _inn(0.04, s=1e-4, r=4e-6)) == ZuptDecision.FUSE


def test_a_refused_rest_holds_until_the_imu_sees_the_vehicle_slow_down() -> None:
    """Refused at 6 cm/s (a slow climb): the vehicle moves. Later offers are taken only
    within a 2σ gate or under half the usual tolerance — the filter's speed drifting to
    4.5 cm/s with its bias error is no stop — until the IMU shows it slowing down."""
    cfg = ZeroVelocityConfig(gate_sigma=3.0, min_speed_mps=0.05)
    fresh = RestDetector(cfg)
    fresh.still_since = 0.0
    assert fresh.decide(1.0, _inn(-0.045, s=1e-4, r=4e-6)) == ZuptDecision.FUSE
    det = RestDetector(cfg)
    det.still_since = 0.0
    assert det.decide(1.0, _inn(-0.06, s=1e-4, r=4e-6)) == ZuptDecision.REJECT
    assert det.moving_speed == pytest.approx(0.06)
    _still(det, 1.1, 2.0, e=0.004)  # constant speed; a bias error's drift the wrong way
    det.still_since = 0.0
    assert det.decide(3.2, _inn(-0.045, s=1e-4, r=4e-6)) == ZuptDecision.REJECT
    assert det.decide(3.3, _inn(-0.02, s=1e-4, r=4e-6)) == ZuptDecision.FUSE  # under 2.5
    assert det.decide(3.4, _inn(-0.025, s=1e-3, r=4e-6)) == ZuptDecision.FUSE  # the gate
    # 5.2 cm/s at 2.9σ passes a 3σ gate, not the hold's 2σ
    assert det.decide(3.45, _inn(-0.052, s=0.018**2, r=4e-6)) == ZuptDecision.REJECT
    assert fresh.decide(3.45, _inn(-0.052, s=0.018**2, r=4e-6)) == ZuptDecision.FUSE
    # the vehicle slows down by 0.04 m/s (beyond half of 0.06): the hold ends
    _still(det, 3.5, 0.4, e=-0.1)
    assert det.moving_speed == 0.0
    det.still_since = 0.0
    assert det.decide(4.0, _inn(-0.045, s=1e-4, r=4e-6)) == ZuptDecision.FUSE
    # and a gap forgets it: whether the vehicle slowed down in it is unknown
    assert det.decide(4.1, _inn(0.3, s=1e-4, r=4e-6)) == ZuptDecision.REJECT
    assert det.moving_speed == pytest.approx(-0.3)
    det.forget_motion()
    det.still_since = 0.0
    assert det.decide(4.2, _inn(0.045, s=1e-4, r=4e-6)) == ZuptDecision.FUSE


def test_at_a_few_hz_the_stillness_window_follows_the_samples() -> None:
    """The stillness window is ``min_duration_s / 2`` long at any IMU rate, at least a
    few samples: at 3 Hz a vehicle that stopped after moving is found at rest within
    6 s (with a window stuck at its first weight, 0.02 a sample, it took ~50 s), and
    the hold after a refused update sees the IMU's slowing down."""
    cfg = ZeroVelocityConfig(min_duration_s=0.5)
    det = RestDetector(cfg)
    for i in range(60):
        det.climb.update(i * 0.05, 0.0, 0.05)
    dt = 0.3
    t = [3.0 + i * dt for i in range(50)]
    for i in range(10):  # moving: the accelerometer swings by ±1 m/s²
        det.sample(t[i], 1.0 if i % 2 else -1.0, 0.0, lambda: (0.01, 0.01))
    due = [det.sample(t[i], 0.0, 0.0, lambda: (0.01, 0.01)) for i in range(10, 30)]
    assert any(due) and det.at_rest(t[29])
    # refused at 6 cm/s, then 0.06 m/s lost in 1.2 s at 3 Hz: the hold ends
    det.still_since = 0.0
    assert det.decide(t[30], _inn(-0.06, s=1e-4, r=4e-6)) == ZuptDecision.REJECT
    assert det.moving_speed == pytest.approx(0.06)
    for i in range(31, 35):
        det.sample(t[i], -0.05, 0.0, lambda: (0.01, 0.01))
    assert det.moving_speed == 0.0
