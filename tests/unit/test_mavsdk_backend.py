"""The MAVSDK backend against a pymavlink peer on 127.0.0.1 UDP: messages in decode to the
same objects pymavlink makes, ODOMETRY / VISION_POSITION_ESTIMATE go out through Mocap with
the right frames, estimator and covariance, the rest through MavlinkDirect."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("mavsdk")

from companion.io.connect import make_backend
from companion.io.mavsdk_transport import MavsdkBackend, mavsdk_url
from companion.io.transport import Received
from companion.simulated.loopback import free_udp_port

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

NAN = float("nan")


def same(a: Any, b: Any) -> bool:
    """Equality with NaN == NaN, element-wise for lists."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


class Peer:
    """A pymavlink 'autopilot' (system 1, component 1) talking to the backend's udpin."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(2, 12, 0, 0, 3)  # quadrotor, PX4, standby

    def send(self, msg: Any) -> Any:
        """Send ``msg``; returns what pymavlink itself decodes from the same bytes."""
        buf = msg.pack(self.conn.mav)
        self.conn.write(buf)
        return self.parser.decode(bytearray(buf))

    def received(self, max_s: float = 3.0, want: Callable[[Any], bool] = lambda m: True,
                 stop: Callable[[list[Any]], bool] = lambda ms: False) -> list[Any]:
        out: list[Any] = []
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None and want(m):
                out.append(m)
                if stop(out):
                    break
        return out

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def link() -> Iterator[tuple[MavsdkBackend, Peer]]:
    port = free_udp_port()
    backend = MavsdkBackend(f"udpin://127.0.0.1:{port}", source_system=1, source_component=197)
    backend.open()
    peer = Peer(port)
    try:
        for _ in range(100):  # bounded: until MAVSDK knows the peer and we listen to it
            peer.heartbeat()
            rx = backend.recv(0.05)
            if any(r.msg.get_type() == "HEARTBEAT" for r in rx):
                break
        else:
            pytest.fail("MAVSDK never delivered the peer's HEARTBEAT")
        yield backend, peer
    finally:
        backend.close()
        peer.close()


def collect(backend: MavsdkBackend, until: Callable[[list[Received]], bool],
            feed: Callable[[], None] | None = None, max_s: float = 5.0) -> list[Received]:
    out: list[Received] = []
    deadline = time.monotonic() + max_s
    while time.monotonic() < deadline and not until(out):
        if feed is not None:
            feed()
        out += backend.recv(0.05)
    return out


# --- pure helpers --------------------------------------------------------------------------
def test_url_translation() -> None:
    assert mavsdk_url("udpin://0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udpin:0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udp:0.0.0.0:14550") == "udpin://0.0.0.0:14550"
    assert mavsdk_url("udpout:10.0.0.1:14550") == "udpout://10.0.0.1:14550"
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("tcpin:0.0.0.0:5760") == "tcpin://0.0.0.0:5760"
    assert mavsdk_url("/dev/ttyAMA0,921600") == "serial:///dev/ttyAMA0:921600"
    for bad in ("", "udpbcast:1.2.3.4:5", "udpin:nohostport", "http://x:1", "bogus"):
        with pytest.raises(ValueError):
            mavsdk_url(bad)


def test_factory_uses_config() -> None:
    from companion.config import AppConfig

    cfg = AppConfig()
    cfg.link.source_system, cfg.link.source_component = 42, 191
    b = make_backend("mavsdk", "udpin:0.0.0.0:14540", cfg.link.source_system,
                     cfg.link.source_component)
    assert isinstance(b, MavsdkBackend) and b.url == "udpin://0.0.0.0:14540"
    assert b._src == (42, 191)
    assert make_backend("mavsdk", "udpin://0.0.0.0:1")._src == (1, 197)


# --- over UDP ------------------------------------------------------------------------------
def test_recv_before_any_system_returns_empty() -> None:
    b = MavsdkBackend(f"udpin://127.0.0.1:{free_udp_port()}")
    b.open()
    try:
        assert b.recv(0.15) == []
        b.send("STATUSTEXT", severity=6, text="nobody there")
        assert b.unsent == 1
    finally:
        b.close()
        b.close()  # twice is fine
    with pytest.raises(OSError):
        b.recv(0.0)


def _messages_in() -> list[Any]:
    m = mavlink
    return [
        m.MAVLink_highres_imu_message(123456789, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.0,
                                      0.4, 1013.25, 0.5, 12.0, 25.5, 0x1FFF, 0),
        m.MAVLink_attitude_message(4321, 0.1, -0.05, 1.5, 0.001, 0.002, 0.003),
        m.MAVLink_attitude_quaternion_message(4322, 0.99, 0.01, -0.02, 0.1, 0.0, 0.0, 0.0,
                                              [NAN, NAN, NAN, NAN]),
        m.MAVLink_scaled_pressure_message(4323, 1013.25, 0.1, 2550, 0),
        m.MAVLink_raw_imu_message(123456790, 10, -20, -1000, 1, 2, 3, 4, 5, 6, 0, 0),
        m.MAVLink_scaled_imu_message(4324, 11, -21, -1001, 1, 2, 3, 4, 5, 6, 0),
        m.MAVLink_local_position_ned_message(4325, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3),
        m.MAVLink_timesync_message(0, 987654321012345),
        m.MAVLink_command_ack_message(511, 0, 255, 0, 1, 197),
    ]


def test_messages_in_decode_like_pymavlink(link: tuple[MavsdkBackend, Peer]) -> None:
    backend, peer = link
    want = {msg.get_type() for msg in _messages_in()}
    reference: dict[str, Any] = {}

    def feed() -> None:
        peer.heartbeat()
        for msg in _messages_in():
            reference[msg.get_type()] = peer.send(msg)

    t_before = time.monotonic()
    rx = collect(backend, lambda out: want <= {r.msg.get_type() for r in out}, feed)
    got = {r.msg.get_type(): r for r in rx}
    assert want <= set(got), f"missing {want - set(got)}"
    for name in want:
        r = got[name]
        ref = reference[name]
        assert type(r.msg) is type(ref)
        assert (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == (1, 1)
        a, b = r.msg.to_dict(), ref.to_dict()
        assert a.keys() == b.keys()
        for k in a:
            assert same(a[k], b[k]), f"{name}.{k}: {a[k]!r} != {b[k]!r}"
        assert t_before <= r.t <= time.monotonic()
    assert got["HIGHRES_IMU"].msg.zacc == pytest.approx(-9.8, abs=1e-6)
    assert got["SCALED_PRESSURE"].msg.temperature == 2550  # cdegC, pymavlink's raw units
    assert got["TIMESYNC"].msg.ts1 == 987654321012345
    assert backend.bad_frames == 0


def test_other_system_without_heartbeat_is_heard(link: tuple[MavsdkBackend, Peer]) -> None:
    backend, _ = link
    ref_port_peer = Peer(int(backend.url.rsplit(":", 1)[1]), sysid=2, compid=1)
    try:
        rx = collect(backend, lambda out: any(r.msg.get_srcSystem() == 2 for r in out),
                     lambda: ref_port_peer.conn.mav.scaled_pressure_send(10, 1000.5, 0.0,
                                                                         2000, 0))
    finally:
        ref_port_peer.close()
    ref = [r.msg for r in rx if r.msg.get_srcSystem() == 2]
    assert ref and ref[0].get_type() == "SCALED_PRESSURE" and ref[0].press_abs == 1000.5


def odometry_fields(frame: int, estimator: int, cov: list[float], t_usec: int) -> dict[str, Any]:
    return dict(time_usec=t_usec, frame_id=frame, child_frame_id=12, x=1.5, y=-2.25, z=-3.125,
                q=[NAN] * 4, vx=NAN, vy=NAN, vz=NAN, rollspeed=NAN, pitchspeed=NAN,
                yawspeed=NAN, pose_covariance=cov, velocity_covariance=[NAN] * 21,
                reset_counter=0, estimator_type=estimator, quality=100)


def _ours(m: Any) -> bool:
    return m.get_srcComponent() == 197


@pytest.mark.parametrize(("frame", "estimator", "mocap"), [
    (20, 3, True),  # ArduPilot: LOCAL_FRD, VIO — through Mocap.set_odometry
    (20, 2, True),  # PX4 with LOCAL_FRD, VISION — through Mocap.set_odometry
    (1, 2, False),  # PX4 LOCAL_NED: Mocap cannot carry it, MavlinkDirect does
])
def test_odometry_out(link: tuple[MavsdkBackend, Peer], frame: int, estimator: int,
                      mocap: bool) -> None:
    backend, peer = link
    sigma = 0.2
    cov = [0.0] * 21
    cov[11] = sigma**1.5
    if frame != 20 or estimator == 2:
        cov = [NAN] * 21
        cov[0] = cov[6] = 100.0
        cov[11] = sigma**2
    t_usec = 1_000_000 + 1000 * frame + estimator
    mocap_before = backend.sent_mocap
    backend.send("ODOMETRY", **odometry_fields(frame, estimator, cov, t_usec))
    assert backend.sent_mocap - mocap_before == (1 if mocap else 0)
    got = peer.received(want=lambda m: m.get_type() == "ODOMETRY" and _ours(m)
                        and m.time_usec == t_usec, stop=bool)
    assert len(got) == 1
    o = got[0]
    assert (o.get_srcSystem(), o.frame_id, o.child_frame_id) == (1, frame, 12)
    assert o.estimator_type == estimator and o.quality == 100
    assert (o.x, o.y, o.z) == (1.5, -2.25, -3.125)  # x, y finite, z down
    assert same(o.pose_covariance, [float(mavlink_f32(c)) for c in cov])
    assert all(math.isnan(v) for v in o.q) and math.isnan(o.vz)


def mavlink_f32(x: float) -> float:
    import struct

    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_vision_position_estimate_out(link: tuple[MavsdkBackend, Peer]) -> None:
    backend, peer = link
    cov = [NAN] * 21
    cov[0] = cov[6] = 100.0
    cov[11] = 0.04
    before = backend.sent_mocap
    backend.send("VISION_POSITION_ESTIMATE", usec=2_000_001, x=0.0, y=0.0, z=-1.75, roll=0.1,
                 pitch=-0.2, yaw=0.3, covariance=cov, reset_counter=0)
    assert backend.sent_mocap == before + 1
    got = peer.received(want=lambda m: m.get_type() == "VISION_POSITION_ESTIMATE"
                        and m.usec == 2_000_001, stop=bool)
    assert len(got) == 1 and _ours(got[0])
    v = got[0]
    assert v.z == -1.75 and v.roll == pytest.approx(0.1) and same(
        v.covariance, [mavlink_f32(c) for c in cov])


def test_distance_sensor_heartbeat_timesync_command_statustext_out(
        link: tuple[MavsdkBackend, Peer]) -> None:
    backend, peer = link
    ts = time.monotonic_ns()
    backend.send("DISTANCE_SENSOR", time_boot_ms=4321, min_distance=1, max_distance=10000,
                 current_distance=325, type=4, id=0, orientation=25, covariance=4,
                 horizontal_fov=0.0, vertical_fov=0.0, quaternion=[0.0, 0.0, 0.0, 0.0],
                 signal_quality=100)
    backend.send("HEARTBEAT", type=18, autopilot=8, base_mode=0, custom_mode=0,
                 system_status=4, mavlink_version=3)
    backend.send("TIMESYNC", tc1=ts, ts1=987654321012345)
    backend.send("COMMAND_LONG", target_system=1, target_component=1, command=511,
                 confirmation=0, param1=105.0, param2=4000.0, param3=0.0, param4=0.0,
                 param5=0.0, param6=0.0, param7=0.0)
    backend.send("STATUSTEXT", severity=6, text=b"heightfuse: converged")
    names = {"DISTANCE_SENSOR", "TIMESYNC", "COMMAND_LONG", "STATUSTEXT"}

    def wanted(m: Any) -> bool:
        if not _ours(m):
            return False
        if m.get_type() == "HEARTBEAT":
            return m.system_status == 4
        if m.get_type() == "COMMAND_LONG":
            return m.command == 511
        return m.get_type() in names

    got = {m.get_type(): m for m in peer.received(
        want=wanted, stop=lambda ms: {m.get_type() for m in ms} >= names | {"HEARTBEAT"})}
    assert set(got) >= names | {"HEARTBEAT"}
    d = got["DISTANCE_SENSOR"]
    assert (d.current_distance, d.orientation, d.min_distance, d.max_distance) == (325, 25, 1,
                                                                                   10000)
    assert (d.time_boot_ms, d.covariance, d.type) == (4321, 4, 4)
    hb = got["HEARTBEAT"]
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (18, 8, 1, 197)
    assert (got["TIMESYNC"].tc1, got["TIMESYNC"].ts1) == (ts, 987654321012345)
    c = got["COMMAND_LONG"]
    assert (c.target_system, c.target_component, c.param1, c.param2) == (1, 1, 105.0, 4000.0)
    assert got["STATUSTEXT"].text == "heightfuse: converged"


def test_bad_send_raises_and_sends_nothing(link: tuple[MavsdkBackend, Peer]) -> None:
    backend, _ = link
    sent = backend.sent
    with pytest.raises(ValueError):
        backend.send("DISTANCE_SENSOR", current_distance=3, bogus=1)
    with pytest.raises(ValueError):
        backend.send("NOT_A_MESSAGE")
    assert backend.sent == sent


def test_set_source_changes_sender(link: tuple[MavsdkBackend, Peer]) -> None:
    backend, peer = link
    backend.set_source(7, 197)
    try:
        backend.send("STATUSTEXT", severity=6, text="as seven")
        got = peer.received(want=lambda m: m.get_type() == "STATUSTEXT" and m.text == "as seven",
                            stop=bool)
        assert got and (got[0].get_srcSystem(), got[0].get_srcComponent()) == (7, 197)
    finally:
        backend.set_source(1, 197)


def test_subscribed_types_cover_what_the_companion_reads(
        link: tuple[MavsdkBackend, Peer]) -> None:
    from companion.io.mavsdk_transport import WANTED
    from companion.pipeline import Pipeline

    assert Pipeline.wanted_types() | {"TIMESYNC", "COMMAND_ACK"} <= set(WANTED)
    backend, peer = link

    def feed() -> None:
        peer.conn.mav.sys_status_send(0, 0, 0, 500, 12000, 100, 50, 0, 0, 0, 0, 0, 0)
        peer.conn.mav.attitude_send(99, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    rx = collect(backend, lambda out: any(r.msg.get_type() == "ATTITUDE"
                                          and r.msg.time_boot_ms == 99 for r in out), feed)
    types = {r.msg.get_type() for r in rx}
    assert "ATTITUDE" in types and "SYS_STATUS" not in types  # not subscribed
