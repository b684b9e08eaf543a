"""Estimator properties under hostile input (hypothesis).

Whatever arrives — random gaps, repeated or backwards timestamps, NaN/inf in any field,
pressures out of range, a clock that goes back — the covariance stays symmetric positive
definite, the outputs stay finite, and every skipped sample is counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from fusion.atmosphere import G0, P0_PA
from fusion.estimator import Estimator
from fusion.samples import Health

BAD_FLOATS = [math.nan, math.inf, -math.inf, 1e300, -1e300]
BAD_PRESSURES = [math.nan, math.inf, -math.inf, 0.0, -101325.0, 5000.0, 2.0e5, 1e300]


def _base_events(seed: int, seconds: float = 8.0) -> list[list]:
    """A valid stream: attitude 50 Hz, IMU 200 Hz, baro 50 Hz, reference 5 Hz, a hop."""
    rng = np.random.default_rng(seed)
    ev: list[list] = [["att", 0.0, 0.0, 0.0]]
    n = round(seconds * 200)
    h = 0.0
    for i in range(1, n + 1):
        t = i * 0.005
        a_up = 2.0 * math.sin(2.0 * math.pi * t / 4.0) if 2.0 < t < 6.0 else 0.0
        h += 0.0 if not 2.0 < t < 6.0 else 0.005 * 0.5 * (1 - math.cos(2 * math.pi * t / 4.0))
        az = -(G0 + a_up) + 0.2 + rng.normal(0.0, 0.05)
        ev.append(["imu", t, rng.normal(0, 0.05), rng.normal(0, 0.05), az, 0.0, 0.0, 0.01])
        if i % 4 == 0:
            ev.append(["att", t, 0.02 * math.sin(t), -0.01 * math.cos(t)])
            ev.append(["baro", t, P0_PA - 12.0 * h + rng.normal(0.0, 3.0), 20.0])
        if i % 40 == 0:
            ev.append(["ref", t, 100900.0 + rng.normal(0.0, 1.0), 18.0])
    return ev


def _feed(est: Estimator, e: list) -> bool:
    kind = e[0]
    if kind == "imu":
        return est.imu(*e[1:])
    if kind == "att":
        return est.attitude(*e[1:])
    if kind == "baro":
        return est.baro(*e[1:])
    if kind == "ref":
        return est.reference(*e[1:])
    if kind == "quat":
        return est.attitude_quaternion(*e[1:])
    raise AssertionError(kind)


def _check_state(est: Estimator) -> None:
    flt = est.filter
    if flt is None:
        return
    p = flt.covariance()
    assert np.all(np.isfinite(p))
    scale = max(1.0, float(np.abs(p).max()))
    assert np.max(np.abs(p - p.T)) <= 1e-9 * scale
    assert np.min(np.linalg.eigvalsh(p)) > 0.0, np.linalg.eigvalsh(p)
    for v in (est.height, est.vz, est.height_std, est.vz_std, est.accel_bias, est.baro_bias):
        assert math.isfinite(v)
    assert est.height_std > 0.0


perturbation = st.one_of(
    st.tuples(st.just("gap"), st.floats(0.01, 8.0)),
    st.tuples(st.just("repeat"), st.integers(1, 3)),
    st.tuples(st.just("back"), st.floats(1e-4, 3.0)),
    st.tuples(st.just("bad"), st.integers(1, 7), st.sampled_from(BAD_FLOATS)),
    st.tuples(st.just("pressure"), st.sampled_from(BAD_PRESSURES)),
    st.tuples(st.just("reset"), st.floats(1.5, 1000.0)),
    st.tuples(st.just("drop"), st.integers(1, 400)),
    st.tuples(st.just("quat"), st.sampled_from([(0.0, 0.0, 0.0, 0.0), (math.nan, 0, 0, 1)])),
)


@pytest.mark.slow
@settings(
    max_examples=25,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: a failure prints its input
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    seed=st.integers(0, 3),
    edits=st.lists(st.tuples(st.floats(0.0, 1.0), perturbation), min_size=1, max_size=25),
)
def test_estimator_survives_hostile_streams(seed: int, edits) -> None:
    base = _base_events(seed)
    # apply the edits: each at a position in the stream
    marks: dict[int, list] = {}
    for pos, what in edits:
        marks.setdefault(int(pos * (len(base) - 1)), []).append(what)
    est = Estimator(record=True)
    shift = 0.0
    expected_imu_bad = 0
    expected_baro_bad = 0
    skip = 0
    for i, e in enumerate(base):
        e = list(e)
        e[1] += shift
        extra: list[list] = []
        for what in marks.get(i, []):
            kind = what[0]
            if kind == "gap":
                shift += what[1]
                e[1] += what[1]
            elif kind == "reset":  # a clock that went back: skipped until it passes
                shift -= what[1]
                e[1] -= what[1]
            elif kind == "repeat":
                extra += [list(e) for _ in range(what[1])]
            elif kind == "back":
                extra.append([*e[:1], e[1] - what[1], *e[2:]])
            elif kind == "bad":
                k = min(what[1], len(e) - 1)
                if e[0] in ("imu", "baro") and not (e[0] == "baro" and k == 3):
                    bad = list(e)
                    bad[k] = what[2]
                    extra.append([*bad, f"bad-{e[0]}"])
                elif e[0] == "att" or (e[0] == "ref" and k != 1):
                    # (a reference sample with a non-finite *time*: see the xfail test below)
                    bad = list(e)
                    bad[k] = what[2]
                    extra.append(bad)
            elif kind == "pressure" and e[0] == "baro":
                extra.append([e[0], e[1], what[1], e[3], "bad-baro"])
            elif kind == "drop":
                skip = max(skip, what[1])
            elif kind == "quat":
                extra.append(["quat", e[1], *what[1]])
        if skip > 0:
            skip -= 1
            continue
        _feed(est, e)
        _check_state(est)
        for x in extra:
            if isinstance(x[-1], str):  # a corrupted sample: must be skipped and counted
                tag = x.pop()
                expected_imu_bad += tag == "bad-imu"
                expected_baro_bad += tag == "bad-baro"
            _feed(est, x)
            _check_state(est)
    assert est.stats.imu_nonfinite == expected_imu_bad
    assert est.stats.baro_invalid == expected_baro_bad
    if est.filter is not None:
        e = est.estimate()
        assert math.isfinite(e.height_m) and math.isfinite(e.height_std_m)
        assert math.isfinite(e.baro_height_m) and math.isfinite(e.reference_correction_m)
        est.health_at(est.t + 10.0)
        sm = est.smooth()
        for k in ("t", "height", "vz", "height_std"):
            assert np.all(np.isfinite(sm[k])), k


def _start(est: Estimator, t_end: float = 3.0) -> float:
    est.attitude(0.0, 0.0, 0.0)
    rng = np.random.default_rng(0)
    t = 0.0
    for i in range(1, round(t_end / 0.005) + 1):
        t = i * 0.005
        est.imu(t, 0.0, 0.0, -G0 + rng.normal(0.0, 0.02))
        if i % 4 == 0:
            est.baro(t, P0_PA + rng.normal(0.0, 2.0))
    return t


def test_skipped_samples_are_counted() -> None:
    est = Estimator()
    t = _start(est)
    s0 = est.stats.as_dict()
    assert s0["imu_used"] == round(3.0 / 0.005) and s0["baro_used"] > 100
    for bad in BAD_FLOATS:
        assert not est.imu(t + 0.005, bad, 0.0, -G0)
        assert not est.imu(t + 0.005, 0.0, 0.0, -G0, gz=bad)
        assert not est.imu(bad, 0.0, 0.0, -G0)
    assert not est.imu(t, 0.0, 0.0, -G0)  # repeated timestamp
    assert not est.imu(t - 0.3, 0.0, 0.0, -G0)  # backwards, less than a second
    for p in BAD_PRESSURES:
        assert not est.baro(t, p)
    assert not est.baro(math.nan, P0_PA)
    assert not est.reference(t, math.nan)
    assert not est.reference(t, 500.0)
    assert not est.attitude(t, math.nan, 0.0)
    assert not est.attitude_quaternion(t, 0.0, 0.0, 0.0, 0.0)
    s = est.stats
    assert s.imu_nonfinite == 3 * len(BAD_FLOATS)
    assert s.imu_backwards == 2
    assert s.baro_invalid == len(BAD_PRESSURES) + 1
    assert s.reference_invalid == 2
    assert s.attitude_invalid == 2
    assert s.imu_used == s0["imu_used"]
    assert est.t == t  # nothing moved the time


def test_backward_time_is_skipped_and_counted() -> None:
    """The driver owns the vehicle clock: a sample older than the newest is skipped and
    counted, and the estimate goes on once the time passes the newest sample again."""
    est = Estimator()
    t_last = _start(est)
    h_before = est.height
    for i in range(1, 101):
        assert not est.imu(0.5 + i * 0.005, 0.0, 0.0, -G0)
    assert est.stats.imu_backwards == 100
    assert est.t == t_last
    rng = np.random.default_rng(1)
    for i in range(1, 1001):
        ti = t_last + i * 0.005
        assert est.imu(ti, 0.0, 0.0, -G0 + rng.normal(0.0, 0.02))
        if i % 4 == 0:
            assert est.baro(ti, P0_PA + rng.normal(0.0, 2.0))
    _check_state(est)
    assert est.height == pytest.approx(h_before, abs=0.2)
    assert est.health & Health.CONVERGED
    assert not est.health & Health.IMU_TIMEOUT


def test_gaps_stay_finite_and_widen_sigma() -> None:
    """A 1.5 s pause is bridged (σ opened by an unknown acceleration); a 4 s one
    re-initialises height and speed; a clock jump of a day too — never dead-reckoned."""
    est = Estimator()
    t = _start(est)
    s_before = est.height_std
    assert est.imu(t + 1.5, 0.0, 0.0, -G0)
    assert est.stats.imu_gaps == 1 and est.height_resets == 0
    _check_state(est)
    assert est.height_std > s_before
    t += 1.5
    for jump in (4.0, 86400.0):
        h = est.height
        est.filter.v = 3.0
        t += jump
        assert est.imu(t, 0.0, 0.0, -G0)
        _check_state(est)
        assert est.height == h and est.vz == 0.0  # held, not dead-reckoned
        assert est.height_std > 10.0 and not est.health.healthy
    assert est.height_resets == 2


@pytest.mark.parametrize("bad_t", [math.nan, math.inf, -math.inf])
def test_reference_with_nonfinite_time_is_invalid(bad_t: float) -> None:
    est = Estimator()
    t = _start(est)
    assert est.reference(t, 100900.0)
    est.reference(bad_t, 100901.0)
    for v in (est.height, est.vz, est.height_std, est.baro_bias):
        assert math.isfinite(v)
    assert est.stats.reference_invalid == 1
    assert est.health & Health.REFERENCE_ACTIVE
