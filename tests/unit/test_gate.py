"""The output gate and the send schedule: bridging an input pause with predictions, each
autopilot's minimum interval between stamps, the step guard and the reset protocol."""

from __future__ import annotations

import itertools
from typing import Any

from test_api import stream

from companion.api import HeightFuse
from companion.apps.run import Companion
from companion.config import load_config
from companion.io.transport import Received
from companion.output.gate import MIN_INTERVAL_S, Outgoing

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
