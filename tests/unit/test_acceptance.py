"""The acceptance checker against hand-made streams: each timing rule of PX4's EKF2 and
ArduPilot's EKF3 it mirrors (minimum interval, time-outs and the resets that follow,
reset_counter, stamps going back, mapping jumps, steps), one at a time."""

from __future__ import annotations

import os

import pytest

from companion.output.encode import VehicleContext, encode
from companion.simulated.acceptance import AcceptanceChecker, JitterCorrection
from fusion.samples import Estimate, Health

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav2

MAV = mav2.MAVLink(None, 1, 197)


def message(autopilot: str, height: float, stamp_s: float, counter: int = 0,
            output: str = "odometry") -> object:
    e = Estimate(0.0, height, 0.0, 0.1, 0.1, 0.0, 0.0, Health.CONVERGED)
    enc = encode(e, autopilot, output, round(stamp_s * 1e6), VehicleContext())
    if "reset_counter" in enc.fields:
        enc.fields["reset_counter"] = counter
    m = getattr(MAV, enc.name.lower() + "_encode")(**enc.fields)
    return MAV.decode(bytearray(m.pack(MAV)))


class Feed:
    """Messages into a checker: the autopilot's clock = the companion's + ``offset``; PX4's
    TIMESYNC has converged (``to_vehicle`` maps exactly); the truth is ``truth`` m."""

    def __init__(self, autopilot: str, offset: float = 100.0, **kw: object) -> None:
        self.c = AcceptanceChecker(autopilot, **kw)  # type: ignore[arg-type]
        self.offset = offset
        self.truth = 0.0

    def send(self, stamp: float, height: float = 0.0, counter: int = 0,
             arrival: float | None = None, output: str = "odometry") -> bool:
        arrival = stamp if arrival is None else arrival
        msg = message(self.c.autopilot, height, stamp, counter, output)
        return self.c.check(msg, arrival + self.offset, lambda us: us * 1e-6 + self.offset,
                            lambda t: self.truth, 1.0, arrival,
                            lambda s: s + self.offset) is not None


def stream(f: Feed, t0: float, n: int, dt: float = 1 / 30, **kw: object) -> float:
    for k in range(n):
        f.send(t0 + k * dt, **kw)  # type: ignore[arg-type]
    return t0 + n * dt


def test_px4_keeps_a_regular_stream_and_counts_nothing() -> None:
    f = Feed("px4")
    stream(f, 10.0, 90)
    tm = f.c.finish()
    assert len(f.c.accepted) == 90 and f.c.violations == {}
    assert (tm.too_fast, tm.gaps_100ms, tm.fallbacks, tm.resets, tm.steps, tm.backwards,
            tm.mapping_jumps) == (0, 0, 0, 0, 0, 0, 0)
    assert tm.starts == 1


def test_px4_drops_samples_closer_than_8_ms() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 10)
    assert not f.send(t - 1 / 30 + 0.004)  # one IMU period after the previous: "too fast"
    assert f.send(t - 1 / 30 + 0.009)
    assert f.c.timing.too_fast == 1


def test_px4_future_sample_blocks_later_ones_until_time_catches_up() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 10)
    f.c.check(message("px4", 0.0, t + 1.0), t + f.offset,
              lambda us: us * 1e-6 + f.offset, lambda _: 0.0, 1.0, t)
    assert f.c.poisoned
    assert not f.send(t + 0.5)  # still before the future sample
    assert f.send(t + 1.1)
    assert not f.c.poisoned


def test_px4_silence_is_a_fallback_and_the_return_a_reset() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 30)
    stream(f, t + 0.45, 30)
    tm = f.c.timing
    assert (tm.gaps_100ms, tm.gaps_500ms, tm.fallbacks, tm.resets) == (1, 0, 1, 1)
    f2 = Feed("px4")
    t = stream(f2, 10.0, 30)
    stream(f2, t + 0.3, 30)  # 0.33 s: within EV's 0.4 s
    assert (f2.c.timing.gaps_100ms, f2.c.timing.fallbacks) == (1, 0)


def test_px4_reset_counter_resets_and_the_step_is_not_counted() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 10, height=1.0)
    t = stream(f, t, 10, height=3.0, counter=1)  # announced: a reset
    stream(f, t, 10, height=5.0, counter=1)  # not announced: a step
    tm = f.c.timing
    assert (tm.counter_changes, tm.resets, tm.steps) == (1, 1, 1)
    assert tm.max_step_m == pytest.approx(2.0)


def test_steps_follow_the_truth() -> None:
    f = Feed("px4")
    for k in range(30):
        f.truth = 0.5 * k  # a fast climb: 0.5 m between messages, which we follow
        f.send(10.0 + k / 30, height=0.5 * k)
    assert f.c.timing.steps == 0 and f.c.timing.max_step_m == pytest.approx(0.0, abs=1e-9)


def test_stamps_backwards_are_counted() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 10)
    f.send(t - 0.2, arrival=t)
    assert f.c.timing.backwards == 1


def test_mapping_jumps_seen_through_delivery_jitter() -> None:
    f = Feed("px4")
    # delivery jitter only: every third message 30 ms late (its stamp right)
    for k in range(90):
        s = 10.0 + k / 30
        f.send(s, arrival=s + (0.03 if k % 3 == 0 else 0.001))
    assert f.c.finish().mapping_jumps == 0
    g = Feed("px4")
    for k in range(90):  # from 1.5 s on, stamps 50 ms earlier than they should be
        s = 10.0 + k / 30
        g.send(s - (0.05 if k >= 45 else 0.0), arrival=s + 0.001)
    tm = g.c.finish()
    assert tm.mapping_jumps == 1
    assert tm.stamp_age_max_s == pytest.approx(0.051, abs=1e-6)


def test_ardupilot_min_interval_on_jitter_corrected_whole_milliseconds() -> None:
    f = Feed("ardupilot")
    t = stream(f, 10.0, 10)
    assert not f.send(t - 1 / 30 + 0.010)  # 10 ms: extNavIntervalMin_ms
    assert f.send(t - 1 / 30 + 0.021)
    assert f.send(t - 0.5)  # older than the last kept: the unsigned difference passes
    tm = f.c.timing
    assert (tm.too_fast, tm.backwards) == (1, 1)


def test_ardupilot_counter_ignored_for_height_only_and_reset_with_extnav_position() -> None:
    for posxy, resets, ignored in ((False, 0, 1), (True, 1, 0)):
        f = Feed("ardupilot", posxy_extnav=posxy)
        t = stream(f, 10.0, 10, height=1.0)
        stream(f, t, 10, height=3.0, counter=1)
        tm = f.c.timing
        assert (tm.resets, tm.counter_ignored) == (resets, ignored)
        assert tm.steps == (1 if ignored else 0)  # what EKF3 was not told is a step


def test_ardupilot_falls_back_after_half_a_second_and_resets_on_return() -> None:
    f = Feed("ardupilot")
    t = stream(f, 10.0, 30, height=1.0)
    stream(f, t + 0.55, 30, height=3.0)  # after a fallback the jump is a source reset
    tm = f.c.timing
    assert (tm.fallbacks, tm.resets, tm.steps, tm.gaps_500ms) == (1, 1, 0, 1)


def test_distance_sensor_falls_back_too() -> None:
    f = Feed("ardupilot")
    t = stream(f, 10.0, 30, height=2.0, output="distance")
    stream(f, t + 0.6, 30, height=2.0, output="distance")
    assert f.c.timing.fallbacks == 1
    assert f.c.accepted[0].name == "DISTANCE_SENSOR"


def test_restart_forgets_the_ekf_state() -> None:
    f = Feed("px4")
    t = stream(f, 10.0, 10, counter=3)
    f.c.restart()
    stream(f, t, 10, counter=0, height=4.0)  # a new EKF: neither a reset nor a step
    tm = f.c.timing
    assert (tm.starts, tm.resets, tm.steps, tm.counter_changes) == (2, 0, 0, 0)


def test_jitter_correction_takes_the_lowest_lag_and_bounds_it() -> None:
    jc = JitterCorrection(max_lag_s=0.5, loops=100)
    assert jc.correct(1.0, 11.010) == pytest.approx(11.010)
    assert jc.correct(1.1, 11.105) == pytest.approx(11.105)  # a lower lag: taken
    assert jc.correct(1.2, 11.230) == pytest.approx(11.205)  # a higher lag: the lowest kept
    assert jc.correct(0.0, 11.240) == pytest.approx(10.740)  # older than 0.5 s: bounded
