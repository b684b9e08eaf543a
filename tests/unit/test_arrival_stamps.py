"""The kernel's arrival stamps (companion/io/arrival_stamps.py) and the batched receive
they allow (Companion.hold_s): a datagram read late keeps the time it came; a stamp that
cannot be believed falls back to the read time; the loop holds only when every link
stamps arrivals, the IMU flows, and the last turn was not a flood."""

from __future__ import annotations

import math
import socket
import struct
import time
from types import SimpleNamespace
from typing import Any

import pytest

from companion.apps import run as runmod
from companion.apps.run import Companion
from companion.config import load_config
from companion.io import arrival_stamps as stamps
from companion.io.udp_transport import DatagramBackend
from companion.link.timesync import REQUEST_LEAD_S
from companion.simulated import hostile

SOL, NS = socket.SOL_SOCKET, stamps.SO_TIMESTAMPNS


# ------------------------------------------------------------------ parsing and guards

def test_a_timespec_of_either_width_is_read() -> None:
    assert stamps.stamp_of([(SOL, NS, struct.pack("@qq", 1_700_000_000, 250_000_000))]) \
        == pytest.approx(1_700_000_000.25)
    assert stamps.stamp_of([(SOL, NS, struct.pack("@ii", 1_000, 500_000_000))]) \
        == pytest.approx(1_000.5)


@pytest.mark.parametrize("anc", [
    [],  # no control message
    [(SOL, NS + 1, struct.pack("@qq", 1, 0))],  # another option's
    [(SOL + 1, NS, struct.pack("@qq", 1, 0))],  # another level's
    [(SOL, NS, b"\x00" * 12)],  # a layout not expected
    [(SOL, NS, struct.pack("@qq", 1, 1_000_000_000))],  # nanoseconds out of range
    [(SOL, NS, struct.pack("@qq", 1, -1))],
])
def test_a_control_message_not_of_the_layout_expected_is_no_stamp(anc: Any) -> None:
    assert stamps.stamp_of(anc) is None


def test_a_stamp_is_believed_only_between_a_second_before_the_read_and_the_read() -> None:
    offset, read = 1000.0, 50.0  # wall clock = loop clock + 1000 s
    assert stamps.local_arrival(1049.7, offset, read) == pytest.approx(49.7)
    assert stamps.local_arrival(1050.0005, offset, read) == read  # within the slack: clamped
    assert stamps.local_arrival(1050.01, offset, read) is None  # after the read
    assert stamps.local_arrival(1048.9, offset, read) is None  # older than a second
    assert stamps.local_arrival(None, offset, read) is None
    assert stamps.local_arrival(math.nan, offset, read) is None


# ------------------------------------------------------------------ on a real socket

def _stamping_backend() -> DatagramBackend:
    be = DatagramBackend("udpin:127.0.0.1:0", 1, 197)
    be.open()
    if not be.stamps_arrivals:
        be.close()
        pytest.skip("this kernel does not stamp datagrams (not Linux's generic ABI)")
    return be


def test_a_datagram_read_late_keeps_the_time_it_arrived() -> None:
    be = _stamping_backend()
    port = be.local_port()
    assert port
    sender = hostile.Sender(("127.0.0.1", port), 1, 1)
    try:
        time.sleep(0.2)  # the kernel switches its stamping on a moment after the option
        sender.send(hostile.autopilot_heartbeat(sender.mav))
        got: list[Any] = []
        t_end = time.monotonic() + 3.0
        while not got and time.monotonic() < t_end:
            got.extend(be.recv(0.05))
        assert got
        before = time.monotonic()
        sender.send(hostile.autopilot_heartbeat(sender.mav))
        after = time.monotonic()
        time.sleep(0.3)  # the loop holds: the datagram waits in the socket
        read_from = time.monotonic()
        late = list(be.recv(0.0))
    finally:
        sender.close()
        be.close()
    assert len(late) == 1
    assert before - 0.05 <= late[0].t <= after + 0.05  # when it came ...
    assert late[0].t < read_from - 0.2  # ... not when it was read
    assert be.late_stamps == 0
    assert "late_stamps" in be.link_counters()


def test_a_stamp_not_believed_stops_the_batched_reads_for_a_while(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A wall clock stepped under us (the stamp is then far from the read): the read time
    is used, counted, and for DOUBT_S the backend does not say its arrivals are the
    kernel's — the loop reads as they come meanwhile."""
    be = _stamping_backend()
    port = be.local_port()
    assert port
    sender = hostile.Sender(("127.0.0.1", port), 1, 1)
    monkeypatch.setattr(stamps, "local_arrival", lambda stamp, offset, read_t: None)
    try:
        sender.send(hostile.autopilot_heartbeat(sender.mav))
        got: list[Any] = []
        t_end = time.monotonic() + 3.0
        while not got and time.monotonic() < t_end:
            got.extend(be.recv(0.05))
        assert got and be.late_stamps == 1
        assert not be.stamps_arrivals
        be._late_until = time.monotonic() - 1e-3  # DOUBT_S later
        assert be.stamps_arrivals
    finally:
        sender.close()
        be.close()


def test_an_injected_clock_is_not_given_the_kernels_stamps() -> None:
    be = DatagramBackend("udpin:127.0.0.1:0", clock=lambda: 5.0)
    be.open()
    try:
        assert not be.stamps_arrivals
    finally:
        be.close()


# ------------------------------------------------------------------ the loop's hold

class _Stamping:
    def __init__(self, stamps_arrivals: bool) -> None:
        self.stamps_arrivals = stamps_arrivals


def _companion(**overrides: Any) -> Companion:
    cfg = load_config([], {"output.status_period_s": 3600.0, **overrides})
    cfg.link.connect = "udpin:127.0.0.1:0"
    comp = Companion(cfg, status_stream=None)  # the real clock: time.monotonic
    comp.backend = _Stamping(True)  # type: ignore[assignment]
    comp.gate = SimpleNamespace(last_imu_rx=10.0)  # type: ignore[assignment]
    comp._next_out = 100.0
    return comp


def test_the_loop_sleeps_until_just_before_the_next_send_and_never_longer() -> None:
    comp = _companion()
    assert comp.hold_s(100.0 - 0.02) == pytest.approx(0.02 - runmod.HOLD_LEAD_S)
    assert comp.hold_s(100.0 - 1.0) == runmod.MAX_HOLD_S  # health is checked meanwhile
    assert comp.hold_s(100.0 - runmod.HOLD_LEAD_S / 2) == 0.0  # due: read as it comes
    assert comp.hold_s(101.0) == 0.0


@pytest.mark.parametrize("why", ["switched off", "backend", "reference", "no imu",
                                 "no schedule", "flood", "clock"])
def test_the_loop_reads_as_it_comes_where_a_hold_would_move_or_lose_something(
        why: str) -> None:
    comp = _companion(**({"link.batch_receive": False} if why == "switched off" else {}))
    if why == "backend":  # arrivals stamped as they are read: a hold would move them
        comp.backend = _Stamping(False)  # type: ignore[assignment]
    elif why == "reference":
        comp.ref_backend = _Stamping(False)  # type: ignore[assignment]
    elif why == "no imu":  # the first height comes as soon as it can
        comp.gate = SimpleNamespace(last_imu_rx=None)  # type: ignore[assignment]
    elif why == "no schedule":
        comp._next_out = -math.inf
    elif why == "flood":
        comp._full_turn = True
    elif why == "clock":
        comp.clock = lambda: 99.0
    assert comp.hold_s(99.0) == 0.0
    if why in ("reference",):
        comp.ref_backend = _Stamping(True)  # type: ignore[assignment]
        assert comp.hold_s(99.0) == runmod.MAX_HOLD_S


def test_the_loop_is_awake_for_the_autopilots_next_timesync_request() -> None:
    """PX4 uses TIMESYNC round trips under 10 ms only: the hold ends shortly before the
    next request is due, none is taken until it has come (or is given up), and none at
    all while requests come at no steady rate."""
    comp = _companion()
    cadence = comp.link.timesync.cadence
    for k in range(10):  # 10 Hz requests, the last at 99.95
        cadence.heard(99.05 + 0.1 * k)
    lead = REQUEST_LEAD_S  # (no deviation: the requests are exact)
    now = 99.96  # the next request due at 100.05, the next send at 100.0
    assert comp.hold_s(now) == pytest.approx(100.0 - runmod.HOLD_LEAD_S - now)
    comp._next_out = 100.2
    now = 100.02
    assert comp.hold_s(now) == pytest.approx(100.05 - lead - now, abs=1e-6)
    assert comp.hold_s(100.049) == 0.0  # it is due: read as it comes
    assert comp.hold_s(100.05 + 0.004) == 0.0  # still awaited
    # missed by more than REQUEST_MISS_S: the hold runs to the one after
    comp._next_out = 100.3
    assert comp.hold_s(100.11) == pytest.approx(100.15 - lead - 100.11, abs=1e-6)
    cadence.heard(100.07)  # an unsteady interval ...
    cadence.heard(100.30)
    cadence.heard(100.33)
    cadence.heard(100.61)
    cadence.heard(100.64)
    assert cadence.steady() is None
    assert comp.hold_s(100.65) == 0.0  # ... the next may come any moment
