"""companion.link against a fake backend and a fake clock: identity, streams, TIMESYNC,
reboots, link loss and unexpected systems."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.config import LinkConfig
from companion.io.transport import Backend, Received
from companion.link import Link
from companion.link.streams import ACK_TIMEOUT_S, STREAM_CHECK_AFTER_S, RateMeter
from companion.link.streams import MIN_SET_PERIOD_S as STREAM_SET_PERIOD_S
from companion.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL, msg_name
from companion.pipeline import Pipeline
from companion.pipeline.authority import Identity


class FakeBackend(Backend):
    name = "fake"

    def __init__(self) -> None:
        self.sent: list[tuple[str, dict[str, Any]]] = []
        self.source = (0, 0)

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def recv(self, timeout_s: float) -> list[Received]:
        return []

    def send(self, name: str, **fields: Any) -> None:
        self.sent.append((name, fields))

    def set_source(self, sysid: int, compid: int) -> None:
        self.source = (sysid, compid)

    def of(self, name: str) -> list[dict[str, Any]]:
        return [f for n, f in self.sent if n == name]


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def ns(self) -> int:
        return int(self.t * 1e9)


def make(sysid: int, compid: int, name: str, **fields: Any) -> Any:
    """A real parsed pymavlink message from (sysid, compid)."""
    m = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    buf = getattr(m, name.lower() + "_encode")(**fields).pack(m)
    return m.decode(bytearray(buf))


def heartbeat(sysid: int = 1, autopilot: int = 12, compid: int = 1) -> Any:
    return make(sysid, compid, "HEARTBEAT", type=2, autopilot=autopilot, base_mode=0,
                custom_mode=0, system_status=4, mavlink_version=3)


def ack(result: int = 0) -> Any:
    return make(1, 1, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL, result=result,
                progress=0, result_param2=0, target_system=1, target_component=197)


def attitude(t_s: float, sysid: int = 1) -> Any:
    return make(sysid, 1, "ATTITUDE", time_boot_ms=int(t_s * 1000), roll=0.0, pitch=0.0,
                yaw=0.0, rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0)


def imu(t_s: float, sysid: int = 1, name: str = "HIGHRES_IMU") -> Any:
    if name == "RAW_IMU":
        return make(sysid, 1, "RAW_IMU", time_usec=int(t_s * 1e6), xacc=0, yacc=0, zacc=-1000,
                    xgyro=0, ygyro=0, zgyro=0, xmag=0, ymag=0, zmag=0)
    return make(sysid, 1, "HIGHRES_IMU", time_usec=int(t_s * 1e6), xacc=0.0, yacc=0.0,
                zacc=-9.8, xgyro=0.0, ygyro=0.0, zgyro=0.0, xmag=0.0, ymag=0.0, zmag=0.0,
                abs_pressure=1000.0, diff_pressure=0.0, pressure_alt=0.0, temperature=20.0,
                fields_updated=0x3F)


def pressure(sysid: int, t_s: float = 1.0) -> Any:
    return make(sysid, 1, "SCALED_PRESSURE", time_boot_ms=int(t_s * 1000), press_abs=1000.0,
                press_diff=0.0, temperature=2000)


@pytest.fixture()
def setup():
    be, clk = FakeBackend(), Clock()
    link = Link(be, LinkConfig(), clock=clk, clock_ns=clk.ns)
    return be, clk, link


def feed(link: Link, clk: Clock, msg: Any) -> str | None:
    return link.handle(Received(clk.t, msg))


def requested(be: FakeBackend) -> list[tuple[str, float]]:
    return [(msg_name(int(f["param1"])), 1e6 / f["param2"]) for f in be.of("COMMAND_LONG")
            if f["command"] == MAV_CMD_SET_MESSAGE_INTERVAL]


def test_heartbeat_identity_and_sysid_following(setup):
    be, clk, link = setup
    link.poll()
    hb = be.of("HEARTBEAT")[-1]
    assert hb["type"] == 18 and hb["autopilot"] == 8  # ONBOARD_CONTROLLER, not an autopilot
    assert be.source == (1, 197)
    assert feed(link, clk, heartbeat(sysid=42)) == "vehicle"
    assert link.autopilot == "px4"
    assert be.source == (42, 197)
    n = len(be.of("HEARTBEAT"))
    clk.t += 0.5
    link.poll()
    assert len(be.of("HEARTBEAT")) == n  # 1 Hz
    clk.t += 0.6
    link.poll()
    assert len(be.of("HEARTBEAT")) == n + 1


def test_configured_ids_win():
    be, clk = FakeBackend(), Clock()
    link = Link(be, LinkConfig(source_system=9, source_component=191), clock=clk,
                clock_ns=clk.ns)
    feed(link, clk, heartbeat(sysid=1))
    assert be.source == (9, 191)


def test_stream_requests_one_at_a_time_with_acks(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat())
    assert requested(be) == [("HIGHRES_IMU", 250.0)]
    cmd = be.of("COMMAND_LONG")[0]
    assert (cmd["target_system"], cmd["target_component"]) == (1, 1)
    for _ in range(3):
        feed(link, clk, ack())
    got = requested(be)
    assert [n for n, _ in got] == ["HIGHRES_IMU", "ATTITUDE", "SCALED_PRESSURE",
                                   "LOCAL_POSITION_NED"]
    assert got[1][1] == pytest.approx(100.0) and got[2][1] == pytest.approx(50.0)
    feed(link, clk, ack())
    assert all(r.acked for r in link.requests)


def test_request_retried_without_ack(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat())
    clk.t += ACK_TIMEOUT_S + 0.01
    link.poll()
    got = requested(be)
    assert got == [("HIGHRES_IMU", 250.0), ("HIGHRES_IMU", 250.0)]
    assert be.of("COMMAND_LONG")[-1]["confirmation"] == 1


def test_ardupilot_refusing_highres_falls_back_to_raw_imu(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat(autopilot=3))
    feed(link, clk, ack(result=4))  # MAV_RESULT_FAILED: no HIGHRES_IMU on this board
    assert requested(be)[-1][0] == "RAW_IMU"
    assert any(k == "ack" for k, _ in link.pop_events())


def test_ardupilot_silent_highres_falls_back(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat(autopilot=3))
    for _ in range(4):
        feed(link, clk, ack())
    for k in range(int((STREAM_CHECK_AFTER_S + 3) * 10)):  # everything but an IMU arrives
        clk.t += 0.1
        feed(link, clk, attitude(10.0 + k * 0.1))
        if k % 10 == 0:
            feed(link, clk, heartbeat(autopilot=3))
        link.poll()
    assert "RAW_IMU" in [n for n, _ in requested(be)]


def test_timesync_answered_on_our_clock(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat())
    req = make(1, 1, "TIMESYNC", tc1=0, ts1=123_000_000_000)
    assert feed(link, clk, req) is None
    reply = be.of("TIMESYNC")[-1]
    assert reply["ts1"] == 123_000_000_000
    assert reply["tc1"] == clk.ns()  # the companion's monotonic clock, in ns


def test_timesync_offset_estimate(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat())
    vehicle_minus_companion = -95.25  # s
    for _ in range(5):
        clk.t += 0.6
        link.poll()  # sends our request
        ours = be.of("TIMESYNC")[-1]
        assert ours["tc1"] == 0
        clk.t += 0.004  # 4 ms round trip; the autopilot stamps at the midpoint
        tc1 = int(ours["ts1"] + 0.002e9 + vehicle_minus_companion * 1e9)
        feed(link, clk, make(1, 1, "TIMESYNC", tc1=tc1, ts1=ours["ts1"]))
    assert link.timesync.offset_ns * 1e-9 == pytest.approx(vehicle_minus_companion, abs=1e-6)
    assert link.timesync.rtt_ns == pytest.approx(4e6, rel=1e-3)


def test_reboot_detected_and_streams_asked_again():
    """The reboot is the vehicle clock's answer: the link shares the pipeline's identity and
    clock, as the live companion wires them, and every message goes to both."""
    be, clk = FakeBackend(), Clock()
    pipe = Pipeline(identity=Identity(vehicle_from_heartbeat=True))
    link = Link(be, LinkConfig(), clock=clk, clock_ns=clk.ns, identity=pipe.identity,
                vehicle_clock=pipe.clock)

    def feed_both(msg: Any) -> None:
        rx = Received(clk.t, msg)
        if link.handle(rx) is not None:
            pipe.feed(rx.t, msg)

    feed_both(heartbeat())
    for _ in range(4):
        feed(link, clk, ack())
    for k in range(150):
        clk.t += 0.005
        feed_both(imu(300.0 + k * 0.005))
    n = len(requested(be))
    clk.t += 2.0  # the autopilot reboots: silent, then its clock restarts
    for k in range(20):
        clk.t += 0.005
        feed_both(imu(0.4 + k * 0.005))
    kinds = [k for k, _ in link.pop_events()]
    assert "reboot" in kinds
    assert link.reboots == 1
    assert len(requested(be)) == n  # the set was asked for < 5 s ago: it waits its turn
    clk.t += STREAM_SET_PERIOD_S
    feed(link, clk, heartbeat())
    link.poll()
    assert len(requested(be)) == n + 1


def test_link_loss_and_return(setup):
    be, clk, link = setup
    feed(link, clk, heartbeat())
    link.pop_events()
    clk.t += LinkConfig().link_timeout_s + 0.1
    link.poll()
    assert not link.connected
    assert [k for k, _ in link.pop_events()] == ["lost"]
    n = len(requested(be))
    feed(link, clk, heartbeat())
    assert link.connected
    assert [k for k, _ in link.pop_events()] == ["regained"]
    assert len(requested(be)) == n  # the set was asked for < 5 s ago: it waits its turn
    clk.t += STREAM_SET_PERIOD_S
    feed(link, clk, heartbeat())
    link.poll()
    assert len(requested(be)) == n + 1  # asked again: it may have rebooted meanwhile


def test_unexpected_systems_ignored_reference_accepted():
    be, clk = FakeBackend(), Clock()
    link = Link(be, LinkConfig(reference_sysid=2), clock=clk, clock_ns=clk.ns)
    assert feed(link, clk, imu(1.0)) is None  # nothing before the autopilot is known
    feed(link, clk, heartbeat())
    assert feed(link, clk, imu(1.0)) == "vehicle"
    feed(link, clk, heartbeat(sysid=7))  # another vehicle
    assert feed(link, clk, imu(1.0, sysid=7)) is None
    assert feed(link, clk, pressure(7)) is None  # its barometer is not a ground reference
    assert feed(link, clk, pressure(2)) == "reference"
    assert feed(link, clk, pressure(3)) is None  # one reference only
    assert feed(link, clk, pressure(1)) == "vehicle"
    assert link.ignored >= 3


def test_no_reference_locked_before_the_autopilot_is_known():
    """Joining mid-stream: the autopilot's SCALED_PRESSURE before its first HEARTBEAT must
    not be taken for the ground reference (replay's policy of picking one unnamed)."""
    be, clk = FakeBackend(), Clock()
    link = Link(be, LinkConfig(), clock=clk, clock_ns=clk.ns,
                identity=Identity(vehicle_from_heartbeat=True, auto_reference=True))
    assert feed(link, clk, pressure(1)) is None
    feed(link, clk, heartbeat())
    assert feed(link, clk, pressure(2)) == "reference"
    assert feed(link, clk, pressure(1)) == "vehicle"


def test_statustext_fits_50_bytes_or_is_split_in_chunks(setup):
    be, _, link = setup
    link.send_statustext("short")
    one = be.of("STATUSTEXT")[-1]
    assert one["text"] == b"hf: short" and one["id"] == 0 and one["chunk_seq"] == 0
    link.send_statustext("x" * 80)
    chunks = be.of("STATUSTEXT")[-2:]
    assert [len(c["text"]) for c in chunks] == [50, 34]
    assert chunks[0]["id"] == chunks[1]["id"] != 0
    assert [c["chunk_seq"] for c in chunks] == [0, 1]
    assert b"".join(c["text"] for c in chunks) == b"hf: " + b"x" * 80


def test_rate_meter():
    r = RateMeter(window_s=2.0)
    for k in range(400):
        r.tick("A", k * 0.005)
    assert r.rate("A", 2.0) == pytest.approx(200.0, rel=0.01)
    assert r.rate("A", 10.0) == 0.0
    assert r.rate("B", 1.0) == 0.0
