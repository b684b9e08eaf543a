"""The output gate and the send schedule: bridging an input pause with predictions, each
autopilot's minimum interval between stamps, the step guard and the reset protocol."""

from __future__ import annotations

import itertools
from typing import Any

from test_acceptance import Feed
from test_api import stream

from companion.api import HeightFuse
from companion.apps.run import Companion
from companion.config import load_config
from companion.io.transport import Received
from companion.output.gate import MIN_INTERVAL_S, GateStats, Outgoing, gate_summary

OFFSET = 500.0


def converged(seconds: float = 12.0) -> tuple[HeightFuse, float]:
    """A HeightFuse fed a vehicle at rest until it converged; the last arrival time."""
    hf = HeightFuse()
    last = OFFSET
    for r, msg in stream(seconds, offset=OFFSET):
        hf.feed(msg, r)
        last = r
    assert hf.why_silent(last) is None
    return hf, last


def sent(out: Outgoing | str) -> Outgoing:
    assert isinstance(out, Outgoing), out
    return out


def test_every_sample_offered_still_keeps_the_minimum_interval() -> None:
    """Offered after every IMU sample (200 Hz: a late loop catching up), the gate moves a
    stamp later or holds the message; stamps strictly increase by ≥ PX4's interval."""
    hf = HeightFuse()
    stamps: list[int] = []
    for r, msg in stream(12.0, offset=OFFSET):
        if hf.feed(msg, r) is not None and r > OFFSET + 8.0:
            out = hf.gate.next(r)
            if isinstance(out, Outgoing):
                stamps.append(out.time_usec)
    assert len(stamps) > 100
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert min(gaps) >= MIN_INTERVAL_S["px4"] * 1e6 - 1
    assert hf.gate.stats.too_soon > 0


def test_a_pause_is_bridged_with_growing_sigma_then_silent() -> None:
    hf, last = converged()
    outs = [hf.gate.next(last + k / 30.0) for k in range(1, 75)]
    bridged = [o for o in outs if isinstance(o, Outgoing)]
    assert len(bridged) > 50 and all(o.bridged for o in bridged[6:])
    sig = [o.estimate.height_std_m for o in bridged]
    assert sig[-1] > 2 * sig[0]
    assert all(b >= a for a, b in itertools.pairwise(sig))  # honestly growing
    stamps = [o.time_usec for o in bridged]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert isinstance(outs[-1], str) and outs[-1].startswith("no IMU data for")


def test_an_estimator_reset_is_announced_with_the_reset_counter() -> None:
    hf, last = converged()
    first = sent(hf.gate.next(last))
    assert first.encoded.fields["reset_counter"] == 0 and not first.reset
    est = hf.pipeline.est
    est.height_resets += 1  # as the estimator does when the height must jump
    est.last_reset_m = 1.5
    out = sent(hf.gate.next(last + 0.03))
    assert out.reset and out.encoded.fields["reset_counter"] == 1
    assert hf.gate.events == ["height reset +1.50 m"]
    assert sent(hf.gate.next(last + 0.06)).encoded.fields["reset_counter"] == 1  # kept


def test_step_guard_holds_an_unannounced_step_then_resets() -> None:
    hf, last = converged()
    h0 = sent(hf.gate.next(last)).estimate.height_m
    hf.pipeline.est.set_datum(h0 + 20.0)  # a 20 m jump of our own height, unannounced
    out = hf.gate.next(last + 0.04)
    assert isinstance(out, str) and out.startswith("step guard")
    assert hf.gate.stats.step_trips == 1
    assert hf.gate.events[-1].startswith("height step 20.0 m held")
    later = sent(hf.gate.next(last + 0.8))  # physics allows it now: sent as a reset
    assert later.reset and later.encoded.fields["reset_counter"] == 1


def test_the_schedule_never_sends_two_back_to_back_after_a_late_turn() -> None:
    """A backlog delivered at once (the same arrival time for 0.3 s of samples): the
    stamps sent still keep the minimum interval."""
    now = [0.0]
    cfg = load_config([], {"output.status_period_s": 3600.0})
    cfg.link.connect = "udpin:127.0.0.1:0"
    comp = Companion(cfg, status_stream=None, clock=lambda: now[0])
    out: list[dict[str, Any]] = []
    comp.backend.send = lambda name, **f: out.append(f) if name == "ODOMETRY" else None  # type: ignore[method-assign]
    held: list[Any] = []
    for r, msg in stream(14.0, offset=OFFSET):
        if OFFSET + 10.0 <= r < OFFSET + 10.3:
            held.append(msg)  # the backlog
            continue
        if held:
            for m in held:
                now[0] = r
                comp._on_rx(Received(r, m))
            held.clear()
        now[0] = r
        comp._on_rx(Received(r, msg))
        comp._maybe_send(r)  # a turn of the loop
    comp.close()
    stamps = [f["time_usec"] for f in out]
    assert len(stamps) > 50
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert min(gaps) >= MIN_INTERVAL_S["px4"] * 1e6 - 1


def test_a_sample_older_than_the_due_time_waits_for_the_next_one() -> None:
    """Live traffic: each tick's ATTITUDE/SCALED_PRESSURE arrive a little before its IMU
    sample, each waking the loop. When the due time falls between an IMU sample and the
    next tick's other messages, the next IMU sample goes out (right as it is used), not the
    previous one woken up a period later: on the companion's (simulated) clock every
    message leaves at its sample's arrival, and the rate is kept."""
    now = [0.0]
    cfg = load_config([], {"output.status_period_s": 3600.0})
    cfg.link.connect = "udpin:127.0.0.1:0"
    comp = Companion(cfg, status_stream=None, clock=lambda: now[0])
    comp.record_latency = True
    out: list[dict[str, Any]] = []
    comp.backend.send = lambda name, **f: out.append(f) if name == "ODOMETRY" else None  # type: ignore[method-assign]
    for r, msg in stream(14.0, offset=OFFSET):
        t = r if msg.get_type() == "HIGHRES_IMU" else r - 0.0003  # before the tick's IMU
        now[0] = t
        comp._on_rx(Received(t, msg))
        comp._maybe_send(t)  # a turn of the loop
    comp.close()
    assert comp.sent > 100 and len(comp.latencies) == comp.sent
    assert max(comp.latencies) == 0.0
    stamps = [f["time_usec"] for f in out]
    span = (stamps[-1] - stamps[0]) * 1e-6
    assert abs((len(stamps) - 1) / span - cfg.output.rate_hz) < 0.5


def _sends(batch_s: float) -> list[tuple[float, float]]:
    """(due time, arrival of the IMU sample sent) of every send when the loop reads
    everything that arrived in each ``batch_s`` at the end of it, every message keeping
    its own arrival time (the kernel's stamps); 0: each message read as it arrives."""
    now = [0.0]
    cfg = load_config([], {"output.status_period_s": 3600.0})
    cfg.link.connect = "udpin:127.0.0.1:0"
    comp = Companion(cfg, status_stream=None, clock=lambda: now[0])
    comp.backend.send = lambda name, **f: None  # type: ignore[method-assign]
    sends: list[tuple[float, float]] = []
    inner = comp._maybe_send

    def maybe_send(t: float, fresh: bool = False) -> None:
        due, n = comp._next_out, comp.sent
        inner(t, fresh)
        if comp.sent > n and comp.gate.last_imu_rx is not None:
            sends.append((due, comp.gate.last_imu_rx))

    comp._maybe_send = maybe_send  # type: ignore[method-assign]
    batch: list[tuple[float, Any]] = []
    for r, msg in stream(14.0, offset=OFFSET):
        t = r if msg.get_type() == "HIGHRES_IMU" else r - 0.0003
        batch.append((t, msg))
        if batch_s > 0 and t - batch[0][0] < batch_s:
            continue
        now[0] = t if batch_s == 0 else batch[0][0] + batch_s  # read at the batch's end
        for ta, m in batch:
            comp._on_rx(Received(ta, m))
        batch.clear()
        comp._maybe_send(now[0])  # the rest of the turn
    comp.close()
    return sends


def test_a_batch_read_late_sends_the_first_sample_that_arrived_when_due() -> None:
    """The batched receive (:meth:`Companion.hold_s`): a sample that arrived before the due
    time is not sent because the batch holding it is read after the due time. What goes
    out is the first sample that arrived at or after it — as when every message is read
    as it comes — and the rate is kept."""
    imu_period = 1 / 200
    for batch_s in (0.0, 0.012, 0.03):
        sends = _sends(batch_s)
        assert len(sends) > 300, batch_s  # 30 Hz from ~2 s to 14 s
        late = [arrival - due for due, arrival in sends[1:]]  # (the first: when converged)
        assert min(late) >= 0.0, batch_s
        assert max(late) < imu_period + 1e-6, batch_s


def _glide_run(glide_mps: float | None, jump_m: float = 2.0, announce: bool = False
               ) -> tuple[HeightFuse, list[Outgoing], float, list[Outgoing]]:
    """ArduPilot at rest, converged by 12 s; at 12 s our height jumps by ``jump_m``
    (announced as an estimator reset, or not: the step guard's case); the gate asked at
    30 Hz to 20 s. Returns the API, what it sent after the jump, the height before, and
    what it sent before."""
    cfg = load_config([])
    if glide_mps is not None:
        cfg.output.reset_glide_mps = glide_mps
    hf = HeightFuse(cfg, autopilot="ardupilot")
    outs: list[Outgoing] = []
    before: list[Outgoing] = []
    next_send, jumped, h_before = OFFSET + 8.0, False, 0.0
    for r, msg in stream(20.0, autopilot=3, offset=OFFSET):
        hf.feed(msg, r)
        if r < next_send:
            continue
        next_send += 1 / 30
        if not jumped and r >= OFFSET + 12.0:
            jumped = True
            est = hf.pipeline.est
            h_before = est.height
            est.set_datum(est.height + jump_m)  # our height is now jump_m higher
            if announce:
                est.height_resets += 1
                est.last_reset_m = jump_m
        out = hf.gate.next(r)
        if isinstance(out, Outgoing):
            (outs if jumped else before).append(out)
    return hf, outs, h_before, before


def test_on_ardupilot_a_reset_is_glided_not_stepped() -> None:
    """EKF3 ignores reset_counter with external nav as its height source alone: the new
    height is reached at output.reset_glide_mps, σ honest about the gap still open, the
    counter untouched."""
    for announce in (True, False):  # an estimator reset, or a step the guard held
        hf, outs, h_before, before = _glide_run(None, announce=announce)
        rate = hf.gate.config.reset_glide_mps
        assert hf.gate.stats.glides == 1 and hf.gate.stats.resets == 0
        assert all(o.encoded.fields["reset_counter"] == 0 and not o.reset for o in outs)
        h = [o.estimate.height_m for o in outs]
        t = [o.time_usec * 1e-6 for o in outs]
        assert abs(h[0] - h_before) < 0.1  # continues from the height sent
        for (t0, h0), (t1, h1) in itertools.pairwise(zip(t, h, strict=True)):
            assert abs(h1 - h0) <= rate * (t1 - t0) + 0.01
        assert outs[0].estimate.height_std_m > 1.8  # the 2 m still to close, in σ
        est = hf.pipeline.est
        assert abs(h[-1] - est.height) < 0.05
        assert hf.gate.glide_m == 0.0
        assert outs[-1].estimate.height_std_m < 0.5
        assert h[-1] - h_before > 1.9  # the jump was made, in 4 s at 0.5 m/s
        # EKF3 as the acceptance checker mirrors it (external nav for height only): no step
        tm = _through_ekf3(before + outs)
        assert (tm.steps, tm.counter_ignored, tm.resets) == (0, 0, 0), tm


def _through_ekf3(outs: list[Outgoing]) -> Any:
    f = Feed("ardupilot")
    for o in outs:
        f.send(o.time_usec * 1e-6, o.estimate.height_m, o.encoded.fields["reset_counter"])
    return f.c.finish()


def test_reset_glide_zero_steps_with_the_counter_on_ardupilot_too() -> None:
    hf, outs, _, before = _glide_run(0.0, announce=True)
    assert hf.gate.stats.glides == 0 and hf.gate.stats.resets == 1
    assert outs[0].reset and outs[0].encoded.fields["reset_counter"] == 1
    tm = _through_ekf3(before + outs)  # what the glide avoids: the counter ignored, a 2 m step
    assert (tm.steps, tm.counter_ignored) == (1, 1), tm


def test_gate_summary_names_what_happened_and_omits_what_did_not() -> None:
    st = GateStats(sent=3, glides=1, max_step_m=0.1)
    assert gate_summary(st) == "sent 3, resets glided 1, largest step 0.10 m"
    st = GateStats(sent=5, bridged=2, step_trips=1, resets=1)
    text = gate_summary(st)
    assert "bridged 2" in text and "held by the step guard 1" in text
    assert "resets with reset_counter 1" in text and "glided" not in text


def test_an_autopilot_height_that_is_no_height_is_no_datum() -> None:
    """LOCAL_POSITION_NED's z is a float32 that may claim anything (a corrupt or hostile
    frame that passed the CRC): beyond ±100 km it is no datum, and our own zero is kept —
    not 10³⁰ m sent as the first height."""
    for z in (-1e30, float("inf"), float("nan"), 2e5):
        hf = HeightFuse()
        last = OFFSET
        for r, msg in stream(12.0, offset=OFFSET):
            if msg.get_type() == "LOCAL_POSITION_NED":
                msg.z = z
            hf.feed(msg, r)
            last = r
        out = sent(hf.gate.next(last))
        assert abs(out.encoded.fields["z"]) < 1.0, z  # our height at rest near its start
        assert not hf.pipeline.est.filter.latched
