"""The CAN reference barometer: DroneCAN StaticPressure/StaticTemperature on python-can's
virtual bus, with a simulated node (good, silent, garbage) and the URL form."""

from __future__ import annotations

import itertools
import math
import random
import time
import uuid

import pytest

can = pytest.importorskip("can")
pytest.importorskip("dronecan")

from dronecan import transport  # noqa: E402
from dronecan.dsdl import common as dc_common  # noqa: E402

from companion.io.can_reference import (  # noqa: E402
    DTID_STATIC_PRESSURE,
    DTID_STATIC_TEMPERATURE,
    STATIC_PRESSURE,
    CanReference,
    CanReferenceBackend,
    CanUrl,
    CanUrlError,
    ReferenceReading,
    is_can_url,
    parse_can_url,
    scaled_pressure_message,
)
from companion.simulated.can_node import SimulatedStaticPressureNode  # noqa: E402


@pytest.fixture
def channel() -> str:
    return f"hf-{uuid.uuid4().hex[:12]}"  # virtual channels are process-wide: one per test


def drain(ref: CanReference, want: int, max_polls: int = 50) -> list[ReferenceReading]:
    out: list[ReferenceReading] = []
    for _ in range(max_polls):
        out += ref.poll(0.05)
        if len(out) >= want:
            break
    return out


# --- URL -------------------------------------------------------------------------------------
def test_parse_url_forms() -> None:
    assert parse_can_url("can:socketcan:can0") == CanUrl("socketcan", "can0", None)
    assert parse_can_url("can:virtual:bench:42") == CanUrl("virtual", "bench", 42)
    u = parse_can_url("can:slcan:/dev/ttyACM0@115200:7?bitrate=1000000")
    assert (u.interface, u.channel, u.node_id) == ("slcan", "/dev/ttyACM0@115200", 7)
    assert u.options == {"bitrate": 1_000_000}
    # a channel with a colon whose last field is no node id (port 5000 > 127)
    u = parse_can_url("can:slcan:socket://10.0.0.2:5000")
    assert (u.channel, u.node_id) == ("socket://10.0.0.2:5000", None)
    u = parse_can_url("can:slcan:socket://10.0.0.2:5000:3")
    assert (u.channel, u.node_id) == ("socket://10.0.0.2:5000", 3)
    assert str(parse_can_url("can:virtual:x:9")) == "can:virtual:x:9"
    assert is_can_url("CAN:virtual:x") and not is_can_url("udpin:0.0.0.0:14550")
    assert not is_can_url(None)


@pytest.mark.parametrize("bad", ["udpin:0.0.0.0:14550", "can:", "can:virtual", "can::x",
                                 "can:virtual:x:0", "can:virtual:x:128"])
def test_parse_url_errors(bad: str) -> None:
    with pytest.raises(CanUrlError):
        parse_can_url(bad)


def test_node_id_out_of_range() -> None:
    with pytest.raises(CanUrlError):
        parse_can_url("can:virtual:x:0")
    with pytest.raises(CanUrlError):
        CanReference("virtual", "x", node_id=200)


# --- decoding --------------------------------------------------------------------------------
def test_pressure_and_temperature_decoded(channel: str) -> None:
    with CanReference.from_url(f"can:virtual:{channel}:42") as ref, \
            SimulatedStaticPressureNode(channel, 42, temperature_c=21.5) as node:
        sent = [node.publish(100_000.0 + 12.25 * i) for i in range(8)]
        t0 = time.monotonic()
        got = drain(ref, len(sent))
    assert [r.pressure_pa for r in got] == sent  # float32 carries these exactly
    assert all(r.node_id == 42 for r in got)
    assert all(r.temperature_c == pytest.approx(21.5, abs=0.13) for r in got)  # float16 K
    assert all(abs(r.t - t0) < 5.0 for r in got)  # monotonic clock, not wall clock
    assert all(a.t <= b.t for a, b in itertools.pairwise(got))
    c = ref.counters
    assert c.pressure == 8 and c.temperature == 2 and c.decoded == 10
    assert c.garbage == 0 and c.dropped == 0 and c.other >= 1  # NodeStatus
    assert ref.last_pressure_pa == sent[-1] and not ref.stale


def test_no_temperature_gives_none(channel: str) -> None:
    with CanReference("virtual", channel) as ref, \
            SimulatedStaticPressureNode(channel, 5, temperature_c=None) as node:
        node.publish(99_000.0)
        got = drain(ref, 1)
    assert got == [ReferenceReading(got[0].t, 99_000.0, None, 5)]


def test_multi_frame_transfer_with_crc(channel: str) -> None:
    """A StaticPressure split over two frames (legal, if unusual) goes through dronecan's
    reassembly and CRC check; a corrupted copy does not."""
    value = STATIC_PRESSURE(static_pressure=98_765.5, static_pressure_variance=1.0)
    raw = bytes(transport.bytes_from_bits(value._pack(tao=True)))  # dronecan's own packing
    assert len(raw) == 6
    crc = dc_common.crc16_from_bytes(raw, initial=STATIC_PRESSURE.base_crc)
    body = bytes([crc & 0xFF, crc >> 8]) + raw  # 8 bytes: 7 + 1
    can_id = (16 << 24) | (DTID_STATIC_PRESSURE << 8) | 42
    tid = 9
    good = [body[:7] + bytes([0x80 | tid]), body[7:] + bytes([0x40 | 0x20 | tid])]
    bad_body = bytes([body[0] ^ 0xFF]) + body[1:]
    bad = [bad_body[:7] + bytes([0x80 | 10]), bad_body[7:] + bytes([0x40 | 0x20 | 10])]
    with CanReference("virtual", channel, 42) as ref, \
            can.Bus(interface="virtual", channel=channel) as bus:
        for data in good + bad:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))
        got = drain(ref, 1, max_polls=5)
    assert [r.pressure_pa for r in got] == [98_765.5]
    assert ref.counters.garbage == 2


# --- node filter -----------------------------------------------------------------------------
def test_node_id_filter(channel: str) -> None:
    with CanReference("virtual", channel, node_id=42) as ref, \
            SimulatedStaticPressureNode(channel, 42) as ours, \
            SimulatedStaticPressureNode(channel, 7, seed=1) as theirs:
        for i in range(5):
            theirs.publish(90_000.0 + i)
            ours.publish(101_000.0 + i)
        got = drain(ref, 5)
    assert [r.pressure_pa for r in got] == [101_000.0 + i for i in range(5)]
    assert {r.node_id for r in got} == {42}
    assert ref.counters.filtered == 5 + 1  # node 7's pressures and its one temperature
    assert ref.nodes_heard == {7, 42}


def test_without_filter_locks_on_first_node(channel: str) -> None:
    with CanReference("virtual", channel) as ref, \
            SimulatedStaticPressureNode(channel, 11) as first, \
            SimulatedStaticPressureNode(channel, 12) as second:
        first.publish(100_500.0)
        assert [r.node_id for r in drain(ref, 1)] == [11]
        second.publish(90_000.0)
        first.publish(100_501.0)
        got = drain(ref, 1)
    assert [(r.node_id, r.pressure_pa) for r in got] == [(11, 100_501.0)]
    assert ref.locked_node == 11 and ref.counters.filtered >= 1


# --- dropouts --------------------------------------------------------------------------------
def test_transfer_id_gap_counts_dropped_and_repeat_is_duplicate(channel: str) -> None:
    with CanReference("virtual", channel, 42) as ref, \
            SimulatedStaticPressureNode(channel, 42, temperature_c=None,
                                        node_status=False) as node, \
            can.Bus(interface="virtual", channel=channel) as tap:
        node.publish(100_000.0)
        node._tid[DTID_STATIC_PRESSURE] += 3  # three transfers "lost on the wire"
        node.publish(100_001.0)
        assert tap.recv(1.0) is not None
        repeat = tap.recv(1.0)  # the second pressure frame, sent again (redundant iface)
        assert repeat is not None and repeat.data[:4] != b"\x00\x00\x00\x00"
        tap.send(repeat)
        got = drain(ref, 2)
    assert [r.pressure_pa for r in got] == [100_000.0, 100_001.0]
    assert ref.counters.dropped == 3
    assert ref.counters.duplicates == 1


def test_stale_and_dropout_deterministic(channel: str) -> None:
    """Arrival times given by hand: silence longer than stale_after_s is one dropout,
    counted once per episode; the next reading clears it."""
    ref = CanReference("virtual", channel, 42, stale_after_s=0.5)
    frames: list[can.Message] = []
    with can.Bus(interface="virtual", channel=channel) as bus, \
            SimulatedStaticPressureNode(channel, 42, temperature_c=None,
                                        node_status=False) as node:
        for i in range(3):
            node.publish(100_000.0 + i)
        for _ in range(3):
            m = bus.recv(1.0)
            assert m is not None
            frames.append(m)
    assert ref.feed(frames[0], 10.0) is not None
    assert not ref.check_stale(10.4)
    assert ref.check_stale(10.6) and ref.counters.dropouts == 1
    assert ref.check_stale(20.0) and ref.counters.dropouts == 1  # same episode
    assert ref.age(20.0) == pytest.approx(10.0)
    r = ref.feed(frames[1], 21.0)
    assert r is not None and r.t == 21.0 and not ref.stale
    assert ref.counters.dropped == 0  # a long silence is a dropout, not a tid gap
    ref.feed(frames[2], 21.1)
    assert ref.check_stale(22.0) and ref.counters.dropouts == 2


def test_node_that_stops_goes_stale(channel: str) -> None:
    node = SimulatedStaticPressureNode(channel, 42, rate_hz=50.0)
    with CanReference("virtual", channel, 42, stale_after_s=0.2) as ref:
        node.start()
        try:
            got = drain(ref, 5)
            assert len(got) >= 5 and not ref.stale
        finally:
            node.stop()
        ref.poll(0.0)
        for _ in range(40):  # bounded: at most ~2 s
            if ref.poll(0.05) == [] and ref.stale:
                break
        assert ref.stale and ref.counters.dropouts == 1
        assert ref.age() > 0.2
        node.publish(100_000.0)  # back
        back = drain(ref, 1)
    node.close()
    assert back and back[-1].pressure_pa == 100_000.0 and not ref.stale


# --- garbage ---------------------------------------------------------------------------------
def test_garbage_frames_are_counted_not_fatal(channel: str) -> None:
    with CanReference("virtual", channel, 42) as ref, \
            SimulatedStaticPressureNode(channel, 42, seed=3) as node:
        sent = []
        for i in range(10):
            sent.append(node.publish(100_000.0 + i))
            node.publish_garbage(15)
        got = drain(ref, len(sent))
        for _ in range(3):  # take in whatever is left
            ref.poll(0.02)
    assert [r.pressure_pa for r in got] == sent
    c = ref.counters
    assert node.garbage_sent == 150
    # every garbage frame is either counted as garbage or still held as the start of a
    # multi-frame transfer that never ended (dropped as garbage after 1 s)
    held = sum(len(v) for v in ref._transfers.active_transfers.values())
    assert c.garbage + held == 150
    assert c.frames == 150 + c.pressure + c.temperature + c.other
    assert c.dropped == 0 and c.duplicates == 0 and c.filtered == 0


def test_random_garbage_never_raises(channel: str) -> None:
    """Seeded random frames of every shape on the wanted ids and elsewhere."""
    rng = random.Random(7)
    ref = CanReference("virtual", channel)
    for _ in range(3000):
        dtid = rng.choice([DTID_STATIC_PRESSURE, DTID_STATIC_TEMPERATURE, 341, rng.getrandbits(16)])
        can_id = (rng.getrandbits(5) << 24) | (dtid << 8) | rng.getrandbits(8)
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=rng.random() < 0.9)
        r = ref.feed(msg, 1.0 + _ * 0.001)
        if r is not None:
            assert 20_000.0 <= r.pressure_pa <= 120_000.0
    c = ref.counters
    assert c.frames == 3000 and c.garbage > 0 and c.other > 0


def test_poll_before_open_is_an_error() -> None:
    with pytest.raises(RuntimeError):
        CanReference("virtual", "never-opened").poll(0.0)


# --- into the companion's reference path ------------------------------------------------------
def test_backend_adapter_yields_scaled_pressure(channel: str) -> None:
    from companion import decode

    with CanReferenceBackend(f"can:virtual:{channel}:42", 250) as backend, \
            SimulatedStaticPressureNode(channel, 42, temperature_c=12.0) as node:
        node.publish(100_123.5)
        got = []
        for _ in range(20):
            got += backend.recv(0.05)
            if got:
                break
        with pytest.raises(OSError):
            backend.send("HEARTBEAT")
    assert len(got) == 1 and backend.received == 1
    msg = got[0].msg
    assert (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent()) == (
        "SCALED_PRESSURE", 250, 42)
    _, p, temp = decode.baro_scaled_pressure(msg)
    assert p == pytest.approx(100_123.5, abs=1e-9)
    assert temp == pytest.approx(12.0, abs=0.13)
    assert backend.counters.pressure == 1
    no_temp = scaled_pressure_message(ReferenceReading(1.0, 99_000.0, None, 7), 250)
    assert math.isnan(decode.baro_scaled_pressure(no_temp)[2])


def test_can_reference_feeds_the_pipeline(channel: str) -> None:
    """DroneCAN frames → CanReference (arrival times given) → the pipeline's reference path
    (arrival mapped onto the vehicle clock) → the estimator uses them."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from companion.pipeline import Pipeline
    from fusion.config import EstimatorConfig

    frames: list[can.Message] = []
    with can.Bus(interface="virtual", channel=channel) as tap, \
            SimulatedStaticPressureNode(channel, 42, temperature_c=10.0,
                                        node_status=False) as node:
        for i in range(60):
            node.publish(101_300.0 - 0.1 * i)
            while (m := tap.recv(0.5 if len(frames) < i + 1 else 0.0)) is not None:
                frames.append(m)
    ref = CanReference("virtual", channel, 42)
    pipe = Pipeline(EstimatorConfig())
    offset = 1000.002  # companion clock = vehicle clock + 1000 s + 2 ms latency
    heartbeat = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    heartbeat._header = mav.MAVLink_header(0, srcSystem=1, srcComponent=1)
    readings = 0
    it = iter(frames)
    for k in range(200 * 12):  # 12 s at 200 Hz
        t = k / 200.0
        imu = mav.MAVLink_highres_imu_message(int(t * 1e6), 0.0, 0.0, -9.80665, 0.0, 0.0,
                                              0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 20.0,
                                              0x1FFF, 0)
        imu._header = mav.MAVLink_header(105, srcSystem=1, srcComponent=1)
        pipe.feed(t + offset, imu)
        if k % 200 == 0:
            pipe.feed(t + offset, heartbeat)
        if k % 4 == 0:
            baro = mav.MAVLink_scaled_pressure_message(int(t * 1e3), 1013.0 + 1e-4 * (k % 7),
                                                       0.0, 2000, 0)
            baro._header = mav.MAVLink_header(29, srcSystem=1, srcComponent=1)
            pipe.feed(t + offset, baro)
        if k % 40 == 20 and t > 1.0:  # 5 Hz reference, from the second second on
            frame = next(it, None)
            if frame is not None:
                r = ref.feed(frame, t + offset + 0.01)
                if r is not None:
                    readings += 1
                    pipe.feed(r.t, scaled_pressure_message(r, sysid=250))
    assert readings >= 40  # 55 frames taken, every sixth a StaticTemperature
    assert pipe.sel.reference == ("SCALED_PRESSURE", 250, 42)
    used = pipe.est.stats.reference_used
    # all but what came before the clock map existed, or in the reference's probation
    assert used + pipe.counters.reference_held >= readings - 2
    assert used >= readings - 2 - 5 * 3 - 1
    assert pipe.counters.reference_rejected == 0


@pytest.mark.slow
@pytest.mark.e2e
def test_live_companion_with_a_can_reference(channel: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """``heightfuse run --reference can:virtual:CH:42``: the simulated autopilot (no MAVLink
    reference) plus a simulated DroneCAN node; the companion's reference link is the CAN
    bus and its readings reach the estimator as the reference barometer."""
    import threading

    from companion.apps import run as run_mod
    from companion.config import load_config
    from companion.simulated.autopilot import SimAutopilot
    from companion.simulated.loopback import free_udp_port
    from companion.simulated.scenario import load_scenario

    original = run_mod.make_backend

    def make_backend(name: str, url: str, sysid: int = 1, compid: int = 197,
                     **kw: object) -> object:
        if is_can_url(url):  # the one-line hook run.make_backend needs for can: URLs
            return CanReferenceBackend(url, sysid, compid)
        return original(name, url, sysid, compid, **kw)

    monkeypatch.setattr(run_mod, "make_backend", make_backend)
    port = free_udp_port()
    cfg = load_config([], {"output.status_period_s": 3600.0})
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    cfg.link.reference = f"can:virtual:{channel}:42"
    comp = run_mod.Companion(cfg, backend_name="pymavlink", status_stream=None)
    comp.open()
    node = SimulatedStaticPressureNode(channel, 42, rate_hz=10.0, noise_pa=0.5, seed=2)
    sim = SimAutopilot(load_scenario("multicopter", 3, 60.0), flavour="px4",
                       target=("127.0.0.1", port), speed=1.8, reference=False, seed=5)
    done = threading.Event()

    def loop() -> None:
        while not done.is_set():
            comp.step(0.01)

    th = threading.Thread(target=loop, daemon=True)
    try:
        node.start()
        th.start()
        sim.start(duration=12.0)
        sim.join(40.0)
    finally:
        done.set()
        th.join(5.0)
        node.close()
        sim.close()
        comp.close()
    pipe = comp.pipeline
    assert pipe.sel.reference == ("SCALED_PRESSURE", 250, 42)
    assert pipe.est.stats.reference_used > 20
    assert comp.ref_backend.counters.pressure >= pipe.est.stats.reference_used
    assert sim.checker.violations == {} and len(sim.checker.accepted) > 0
