"""Input pauses and clocks on the simulated autopilot over 127.0.0.1: what each autopilot's
timing rules (the acceptance checker's mirror of EKF2 and EKF3) made of our output.

Counts only, from the checker and the gate — never durations: a host stall (the
companion's loop blocked), a stream hiccup (the autopilot's messages held, then delivered
at once, time_usec contiguous), a lockstepped simulator's stall (its clock stops too), an
autopilot clock running 3 % slow or fast, and a TIMESYNC round trip of seconds.
"""

from __future__ import annotations

import pytest
from sessions import run_session

from companion.simulated.scenario import Fault

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

RATE = {"output.rate_hz": 30.0}


def timing_kept(s, *, fallbacks: int = 0) -> None:
    """Content and timing rules kept: nothing refused, no sample too close to the previous
    one, no stamp going back, no step the EKF was not told of, no silence declared."""
    c = s.sim.checker
    tm = c.finish()
    assert c.violations == {}
    assert c.accepted, "no height message kept"
    assert (tm.too_fast, tm.backwards, tm.steps) == (0, 0, 0), tm
    assert tm.fallbacks <= fallbacks, tm
    assert tm.resets == tm.fallbacks  # each return was taken at once (EKF reset), no other
    assert not [t for t in s.comp.statustexts if t.startswith("height off")]
    assert s.comp.gate.stats.step_trips == 0


def test_host_stall_resumes_on_the_first_sample():
    """The companion's loop blocked twice: it cannot send while blocked (the autopilot
    times out on the longer one, at most), but it never declares a silence, never holds
    off, and what it sends after the stall keeps every rule."""
    s = run_session("pymavlink", "px4", duration=14.0, stalls=[(3.5, 0.25), (5.0, 0.6)],
                    overrides=RATE)
    timing_kept(s, fallbacks=2)
    stalls_end_v = s.sim.dataset_at_wall(s.sim._wall_start + 5.6)
    late = [r for r in s.sim.checker.accepted if r.t_vehicle > stalls_end_v]
    assert len(late) > 10, "nothing sent after the stalls"


def test_px4_stream_hiccup_is_bridged():
    """PX4's stream held 0.8 s twice (longer than EKF2's EV time-out) and delivered at
    once: the gate predicts through it at the output rate; EKF2 never falls back."""
    s = run_session("pymavlink", "px4", duration=16.0, overrides=RATE,
                    faults=[Fault("burst", 9.0, 0.8), Fault("burst", 12.0, 0.5)])
    timing_kept(s)
    assert s.sim.checker.timing.gaps_500ms == 0
    assert s.comp.gate.stats.bridged > 0


def test_ardupilot_stream_hiccup_is_bridged():
    s = run_session("pymavlink", "ardupilot", duration=16.0, overrides=RATE,
                    faults=[Fault("burst", 9.0, 0.9)])
    timing_kept(s)
    assert s.comp.gate.stats.bridged > 0


def test_ardupilot_lockstep_stall_no_fallback():
    """A lockstepped simulator stalls with its clock: what we predicted meanwhile arrives at
    once (EKF3 keeps one of the burst, its minimum interval drops the rest: counted, not
    asserted); EKF3 never falls back to its barometer and nothing is refused."""
    s = run_session("pymavlink", "ardupilot", duration=16.0, overrides=RATE,
                    faults=[Fault("hiccup", 9.0, 0.6)])
    c = s.sim.checker
    tm = c.finish()
    assert c.violations == {}
    assert (tm.fallbacks, tm.backwards) == (0, 0), tm
    assert not [t for t in s.comp.statustexts if t.startswith("height off")]
    assert s.comp.gate.stats.bridged > 0


@pytest.mark.parametrize("rate", [0.97, 1.03])
def test_autopilot_clock_slow_or_fast(rate: float):
    """The autopilot's clock 3 % slow or fast against ours (no time compression): stamps on
    our clock stay monotonic, apart and mapped without jumps."""
    s = run_session("pymavlink", "px4", duration=10.0, speed=rate, overrides=RATE)
    timing_kept(s)
    assert s.sim.checker.timing.mapping_jumps == 0


def test_timesync_round_trip_of_seconds():
    """TIMESYNC held 2 s both ways for 8 s: the autopilot ignores those replies (too slow
    a round trip), our stamps stay on our clock; every rule kept."""
    s = run_session("pymavlink", "px4", duration=16.0, overrides=RATE,
                    faults=[Fault("timesync_delay", 4.0, 8.0, 2.0)])
    timing_kept(s)
    assert s.sim.stats.timesync_slow > 0


def test_a_real_loss_is_said_and_the_return_is_an_announced_reset():
    """No IMU for 3 s: bridged until the prediction's σ is too large, then silent with a
    STATUSTEXT; the estimator re-initialises, and the first message after carries a new
    reset_counter (EKF2 resets its height to it), said in STATUSTEXT too."""
    s = run_session("pymavlink", "px4", duration=18.0, overrides=RATE,
                    faults=[Fault("imu_gap", 9.0, 3.0)])
    c = s.sim.checker
    tm = c.finish()
    assert c.violations == {}
    assert (tm.too_fast, tm.backwards, tm.steps) == (0, 0, 0), tm
    assert tm.counter_changes == 1 and s.comp.gate.stats.resets == 1
    assert c.accepted[-1].reset_counter == 1
    texts = s.comp.statustexts
    assert any(t.startswith("height off: no IMU") for t in texts)
    assert any(t.startswith("height reset") for t in texts)
    assert s.comp.gate.stats.bridged > 0
