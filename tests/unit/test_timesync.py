"""TIMESYNC with skew: the offset and rate of a drifting autopilot clock, round trips of
seconds, outliers by round trip, and a published mapping that never jumps."""

from __future__ import annotations

import heapq
import itertools
import math
import random
from dataclasses import dataclass
from typing import Any

import pytest

from companion.link.timesync import (
    ANSWER_BURST,
    ANSWER_RATE_HZ,
    CADENCE_QUIET_S,
    REQUEST_LEAD_S,
    REQUEST_MISS_S,
    RequestCadence,
    Timesync,
)


@dataclass
class Ts:
    tc1: int
    ts1: int


class Wire:
    """Our TIMESYNC requests to an autopilot whose clock runs at ``rate`` and starts at
    ``a0`` s; each leg takes ``up()`` / ``down()`` seconds."""

    def __init__(self, rate: float, a0: float, up: Any, down: Any) -> None:
        self.t = 1000.0  # our clock, s
        self.rate, self.a0 = rate, a0
        self.up, self.down = up, down
        self.replies: list[tuple[float, Ts]] = []  # (arrival, message), a heap
        self.sent: list[tuple[str, dict[str, Any]]] = []
        self.ts = Timesync(self, lambda: int(self.t * 1e9))

    def autopilot(self, t: float) -> float:
        return self.a0 + (1.0 + self.rate) * (t - 1000.0)

    def send(self, name: str, **f: Any) -> None:
        self.sent.append((name, f))
        if name == "TIMESYNC" and f["tc1"] == 0:
            up = self.up()
            tc1 = int(self.autopilot(self.t + up) * 1e9)
            heapq.heappush(self.replies, (self.t + up + self.down(), id(f), Ts(tc1, f["ts1"])))

    def run(self, seconds: float, dt: float = 0.01, probe: Any = None) -> None:
        end = self.t + seconds
        while self.t < end:
            t_next = self.t + dt
            while self.replies and self.replies[0][0] <= t_next:
                arrival, _, msg = heapq.heappop(self.replies)
                self.t = max(self.t, arrival)  # handled as it arrives
                self.ts.handle(msg)
            self.t = t_next
            self.ts.poll(self.t)
            if probe is not None:
                probe(self.t)


def mapped_error(w: Wire, t: float) -> float:
    m = w.ts.companion_to_autopilot(t)
    assert m is not None
    return m - w.autopilot(t)


@pytest.mark.parametrize("rate", [-0.03, -0.028, 0.0, 0.03])
def test_drifting_autopilot_clock_offset_and_rate(rate: float) -> None:
    rng = random.Random(1)
    w = Wire(rate, 500.0, lambda: 0.002 + rng.expovariate(300.0),
             lambda: 0.002 + rng.expovariate(300.0))
    w.run(90.0)
    h = w.ts.health(w.t)
    assert h.converged
    assert h.rate_ppm == pytest.approx(rate * 1e6, abs=300.0)
    assert abs(mapped_error(w, w.t)) < 0.002
    assert w.ts.autopilot_to_companion(w.autopilot(w.t)) == pytest.approx(w.t, abs=0.003)


def test_round_trips_of_seconds_with_outliers() -> None:
    rng = random.Random(2)

    def leg() -> float:
        base = 1.0 + rng.uniform(0.0, 0.4)
        return base + (rng.uniform(3.0, 8.0) if rng.random() < 0.1 else 0.0)  # queues

    w = Wire(0.03, 20.0, leg, leg)
    w.run(240.0)
    h = w.ts.health(w.t)
    assert h.converged and h.rtt_min_s > 2.0
    assert h.rate_ppm == pytest.approx(30_000.0, abs=2_000.0)
    assert abs(mapped_error(w, w.t)) < 0.25  # bounded by the legs' asymmetry, not their length
    assert len(w.ts.pending) <= 64


def test_the_published_mapping_never_jumps() -> None:
    """Sampled every 10 ms through start-up, a rate being found and an outlier burst: each
    step of the mapping is the step of the clock (×(1 ± 4 %)), never a jump of 10 ms."""
    rng = random.Random(3)
    state = {"burst": False}

    def leg() -> float:
        return 0.003 + rng.expovariate(200.0) + (0.5 if state["burst"] else 0.0)

    w = Wire(-0.028, 100.0, leg, lambda: 0.003 + rng.expovariate(200.0))
    seen: list[tuple[float, float]] = []

    def probe(t: float) -> None:
        m = w.ts.companion_to_autopilot(t)
        if m is not None:
            seen.append((t, m))

    w.run(30.0, probe=probe)
    state["burst"] = True
    w.run(5.0, probe=probe)
    state["burst"] = False
    w.run(60.0, probe=probe)
    assert len(seen) > 9000
    worst = max(abs((m2 - m1) - (t2 - t1) * (1 - 0.028))
                for (t1, m1), (t2, m2) in itertools.pairwise(seen))
    assert worst < 0.010
    assert all(m2 > m1 for (_, m1), (_, m2) in itertools.pairwise(seen))
    assert w.ts.health(w.t).steps == 0


def test_a_clock_set_on_the_autopilot_steps_the_mapping_and_says_so() -> None:
    w = Wire(0.0, 100.0, lambda: 0.005, lambda: 0.005)
    w.run(20.0)
    w.a0 += 30.0  # its clock was set
    w.run(150.0)
    assert w.ts.health(w.t).steps == 1
    assert abs(mapped_error(w, w.t)) < 0.002


def test_a_flood_of_requests_gets_no_flood_of_answers() -> None:
    w = Wire(0.0, 0.0, lambda: 0.001, lambda: 0.001)
    for k in range(1000):  # 1000 requests within one second
        w.t += 0.001
        w.ts.handle(Ts(0, k + 1))
    answers = [f for n, f in w.sent if n == "TIMESYNC" and f["tc1"] != 0]
    assert len(answers) <= ANSWER_BURST + ANSWER_RATE_HZ * 1.0 + 1
    assert w.ts.unanswered == 1000 - len(answers)


def test_reset_forgets_and_counts_a_generation() -> None:
    w = Wire(0.0, 7.0, lambda: 0.001, lambda: 0.001)
    w.run(5.0)
    assert w.ts.companion_to_autopilot(w.t) is not None
    w.ts.reset()
    assert w.ts.companion_to_autopilot(w.t) is None
    assert w.ts.health(w.t).generation == 1


# ------------------------------------------------------------------ arrival times, cadence

def test_a_reply_read_late_measures_its_round_trip_to_its_arrival() -> None:
    """With the transport's arrival stamp the round trip ends when the reply came, not
    when the (batched) loop read it: the sample is as good as one read at once."""
    w = Wire(0.0, 50.0, lambda: 0.002, lambda: 0.002)
    w.ts.poll(w.t)
    (arrival, _, msg), = w.replies
    w.t = arrival + 0.030  # read 30 ms after it came
    w.ts.handle(msg, arrival_ns=int(arrival * 1e9))
    assert w.ts.health(w.t).rtt_min_s == pytest.approx(0.004, abs=1e-6)
    late = Wire(0.0, 50.0, lambda: 0.002, lambda: 0.002)
    late.ts.poll(late.t)
    (arrival, _, msg), = late.replies
    late.t = arrival + 0.030
    late.ts.handle(msg)  # no arrival stamp: the read time
    assert late.ts.health(late.t).rtt_min_s == pytest.approx(0.034, abs=1e-6)


def test_an_answer_records_how_long_after_its_arrival_it_went() -> None:
    w = Wire(0.0, 0.0, lambda: 0.001, lambda: 0.001)
    w.ts.handle(Ts(0, 123), arrival_ns=int((w.t - 0.004) * 1e9))
    w.ts.handle(Ts(0, 124))  # read as it came
    w.ts.handle(Ts(0, 125), arrival_ns=int((w.t + 5.0) * 1e9))  # "after now": now
    assert list(w.ts.answer_delays) == pytest.approx([0.004, 0.0, 0.0], abs=1e-6)
    assert [f["ts1"] for n, f in w.sent if n == "TIMESYNC"] == [123, 124, 125]


def test_the_cadence_of_steady_requests_says_when_the_next_comes() -> None:
    c = RequestCadence()
    assert c.awake_from(0.0) is None  # none heard
    rng = random.Random(3)
    t = 100.0
    for _ in range(10):  # PX4's 10 Hz, with a little jitter
        t += 0.1 + rng.uniform(-0.0005, 0.0005)
        c.heard(t)
    st = c.steady()
    assert st is not None
    p, mad = st
    assert p == pytest.approx(0.1, abs=0.001) and mad < 0.0005
    lead = REQUEST_LEAD_S + 2 * mad
    assert c.awake_from(t + 0.05) == pytest.approx(t + 0.1 - lead, abs=0.001)
    assert c.awake_from(t + 0.1 + REQUEST_MISS_S / 2) == pytest.approx(t + 0.1 - lead,
                                                                      abs=0.001)
    # missed (later than REQUEST_MISS_S): the one after it is awaited
    assert c.awake_from(t + 0.1 + 2 * REQUEST_MISS_S) == pytest.approx(t + 0.2 - lead,
                                                                      abs=0.002)
    assert c.awake_from(t + CADENCE_QUIET_S + 0.01) is None  # no longer sent


def test_ardupilots_requests_every_ten_seconds_are_a_cadence_too() -> None:
    """ArduPilot asks every 10 s, a few tens of ms apart (the shared SITL logs): steady
    for a share of the interval, the window widened by the deviation; between two
    requests nothing keeps the loop awake."""
    c = RequestCadence()
    t = 50.0
    for dt in (10.005, 10.006, 10.003, 10.013, 10.008, 10.005, 10.002, 10.041):
        t += dt
        c.heard(t)
    st = c.steady()
    assert st is not None and st[0] == pytest.approx(10.005, abs=0.002)
    awake = c.awake_from(t + 1.0)
    assert awake is not None and t + 9.9 < awake < t + 10.005 - REQUEST_LEAD_S
    assert c.awake_from(t + 25.0) is None  # two intervals without one: not sent now


def test_requests_at_no_steady_rate_may_come_any_moment() -> None:
    c = RequestCadence()
    rng = random.Random(4)
    t = 0.0
    for _ in range(10):
        t += rng.uniform(0.03, 0.3)
        c.heard(t)
    assert c.steady() is None
    assert c.awake_from(t + 0.01) == -math.inf


def test_hostile_arrival_times_leave_the_cadence_as_it_was() -> None:
    c = RequestCadence()
    for k in range(1, 8):
        c.heard(10.0 + 0.1 * k)
    before = (c.steady(), c.last)
    for bad in (math.nan, math.inf, -math.inf, 5.0, c.last):  # not finite, backwards, again
        c.heard(bad)
    assert (c.steady(), c.last) == before
    c.heard(c.last + 1.0)  # one late request: the median keeps the cadence
    assert c.steady() is not None and c.steady()[0] == pytest.approx(0.1)
    c.heard(c.last + 60.0)  # after a pause longer than any cadence: learned again
    assert c.steady() is None
