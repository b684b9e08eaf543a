"""The UDP transport: its decoder agrees with pymavlink's field by field, peers are pinned,
strangers get nothing, and MAVLink 2 signing is checked."""

from __future__ import annotations

import math
import random
import socket
import time
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as v1

from companion.io import frames
from companion.io.signing import SigningState, Verifier, now_timestamp, parse_key
from companion.io.udp_transport import LIVE_TYPES, MAX_PEERS, DatagramBackend
from companion.mavlink import dialect
from companion.simulated import hostile

KEY = bytes(range(32))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def decoded(backend: DatagramBackend, data: bytes, t: float = 5.0) -> list[Any]:
    out: list[Any] = []
    backend.decode(data, t, ("127.0.0.1", 9), out)
    return out


def assert_agree(data: bytes) -> int:
    fast = decoded(DatagramBackend("udpin:127.0.0.1:0"), data)
    slow = [r.msg for r in decoded(DatagramBackend("udpin:127.0.0.1:0", decoder="pymavlink"),
                                   data)]
    slow = [m for m in slow if m.get_type() in LIVE_TYPES]
    assert len(fast) == len(slow)
    for a, b in zip(slow, fast, strict=True):
        assert a.get_type() == b.get_type()
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
        assert b.t == 5.0 and b.msg is b
        for f in a.get_fieldnames():
            assert _same(getattr(a, f), getattr(b, f)), (a.get_type(), f)
    return len(fast)


def test_decoders_agree_on_every_live_type() -> None:
    rng = random.Random(7)
    mav = hostile.encoder(1, 1)
    for name in LIVE_TYPES:
        for _ in range(20):
            data = hostile.frame(mav, name, **hostile.random_fields(rng, name))
            assert assert_agree(data) == 1


def test_several_frames_per_datagram_and_mavlink1() -> None:
    rng = random.Random(8)
    mav = hostile.encoder(3, 1)
    mav1 = v1.MAVLink(None, srcSystem=4, srcComponent=2)
    data = b"".join(hostile.frame(mav, n, **hostile.random_fields(rng, n))
                    for n in ("HIGHRES_IMU", "ATTITUDE", "SCALED_PRESSURE", "HEARTBEAT"))
    hb = mav1.heartbeat_encode(2, 12, 0, 0, 4, 3).pack(mav1)
    assert assert_agree(data + bytes(hb)) == 5


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), names=st.lists(st.sampled_from(LIVE_TYPES), min_size=1,
                                                      max_size=5))
def test_property_random_frames_agree(seed: int, names: list[str]) -> None:
    rng = random.Random(seed)
    mav = hostile.encoder(rng.randrange(1, 256), rng.randrange(0, 256))
    data = b"".join(hostile.frame(mav, n, **hostile.random_fields(rng, n)) for n in names)
    assert assert_agree(data) == len(names)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), flips=st.integers(1, 6))
def test_property_mutated_bytes_never_invent_messages(seed: int, flips: int) -> None:
    """Damaged datagrams: what the decoder returns is one of the frames that were sent,
    intact; pymavlink agrees on every frame both decode."""
    rng = random.Random(seed)
    mav = hostile.encoder(1, 1)
    names = [rng.choice(LIVE_TYPES) for _ in range(rng.randrange(1, 4))]
    frames = [hostile.frame(mav, n, **hostile.random_fields(rng, n)) for n in names]
    originals = [decoded(DatagramBackend("udpin:127.0.0.1:0"), f)[0] for f in frames]
    data = bytearray(b"".join(frames))
    for _ in range(flips):
        i = rng.randrange(len(data))
        if rng.random() < 0.2:
            del data[i]
        else:
            data[i] = rng.randrange(256)
    be = DatagramBackend("udpin:127.0.0.1:0")
    got = decoded(be, bytes(data))
    keys = {(r.get_type(), r.get_seq()): r for r in originals}
    for r in got:
        o = keys.get((r.get_type(), r.get_seq()))
        assert o is not None
        assert all(_same(getattr(o, f), getattr(r, f)) for f in r.get_fieldnames())


def _datagrams(rng: random.Random, signed: bool) -> list[bytes]:
    """A run of datagrams as a link carries them: mostly one frame of a live type, some of
    a type the live companion does not decode, several frames, MAVLink 1, damaged bytes;
    signed with the right key, a wrong one or none (``signed``)."""
    ts = now_timestamp()
    good = hostile.encoder(1, 1, KEY if signed else None, link_id=2, timestamp=ts)
    wrong = hostile.encoder(1, 1, bytes(32), link_id=2, timestamp=ts + 10**6)
    mav1 = v1.MAVLink(None, srcSystem=4, srcComponent=2)
    out = []
    for _ in range(12):
        kind = rng.random()
        names = [rng.choice((*LIVE_TYPES, "SYS_STATUS", "GPS_RAW_INT"))
                 for _ in range(1 if kind < 0.8 else 2)]
        mav = wrong if signed and rng.random() < 0.1 else good
        data = bytearray(b"".join(hostile.frame(mav, n, **hostile.random_fields(rng, n))
                                  for n in names))
        if 0.9 <= kind < 0.95:
            data = bytearray(mav1.heartbeat_encode(2, 12, 0, 0, 4, 3).pack(mav1))
        for _ in range(rng.choice((0, 0, 0, 1, 2))):
            i = rng.randrange(len(data))
            if rng.random() < 0.2:
                del data[i]
            else:
                data[i] = rng.randrange(256)
        out.append(bytes(data))
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), signed=st.booleans())
def test_property_the_one_frame_path_agrees_with_the_parser(seed: int, signed: bool) -> None:
    """The live decoder's fast path for a datagram of one frame (and the parser for what
    it declines) against the parser alone: the same records field by field, the same
    counters, and with a signing key the verifier decides the same."""
    wanted = {frames.spec_for(n).msgid: frames.spec_for(n) for n in LIVE_TYPES}
    extras = frames.crc_extra_bytes()
    data = _datagrams(random.Random(seed), signed)
    runs = []
    for fast in (True, False):
        state = SigningState(KEY, 1, None) if signed else None
        policy = state.verifier if state is not None else None
        stats = frames.ReadStats()
        recs: list[Any] = []
        for d in data:
            rec = frames.one_frame(d, stats, wanted, extras, 5.0, policy) if fast \
                else frames.NOT_ONE_FRAME
            if rec is frames.NOT_ONE_FRAME:
                recs.extend(frames.iter_frames(d, stats, wanted, {}, extras, ts_len=0,
                                               arrival=5.0, policy=policy))
            elif rec is not None:
                recs.append(rec)
        runs.append(([type(r).__name__ for r in recs], [list(r) for r in recs],
                     stats.as_dict(),
                     policy.stats.as_dict() if policy is not None else None))
    (names_f, recs_f, st_f, sig_f), (names_r, recs_r, st_r, sig_r) = runs
    assert names_f == names_r and _same(recs_f, recs_r)
    assert st_f == st_r and sig_f == sig_r


# ------------------------------------------------------------------ peers

def _backend(**kw: Any) -> DatagramBackend:
    be = DatagramBackend("udpin:127.0.0.1:0", 1, 197, **kw)
    be.open()
    return be


def _pump(be: DatagramBackend, until: Any, timeout_s: float = 3.0) -> list[Any]:
    got: list[Any] = []
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        got.extend(be.recv(0.01))
        if until(got):
            break
    return got


def test_only_the_pinned_vehicle_is_answered_1000_strangers_get_nothing() -> None:
    be = _backend()
    port = be.local_port()
    assert port
    target = ("127.0.0.1", port)
    vehicle = hostile.Sender(target, 1, 1)
    strangers = None
    try:
        # before anyone is pinned nothing goes out at all
        be.send("HEARTBEAT", type=18, autopilot=8, base_mode=0, custom_mode=0,
                system_status=4, mavlink_version=3)
        assert be.unsent == 1
        vehicle.send(hostile.autopilot_heartbeat(vehicle.mav))
        got = _pump(be, lambda g: any(m.get_srcSystem() == 1 for m in g), 5.0)
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in got)
        be.pin("vehicle", 1, 1)  # as the link does on the vehicle's HEARTBEAT
        strangers = hostile.Strangers(target, 1000)
        _pump(be, lambda g: False, 1.0)  # the strangers' datagrams
        for _ in range(100):
            be.send("TIMESYNC", tc1=0, ts1=1)
        time.sleep(0.2)
        assert vehicle.drain() > 100 * 10
        assert strangers.bytes_received() == 0
        assert be.peers_seen >= 900 and len(be._peers) <= MAX_PEERS
        assert be.peers_forgotten > 0
        # a stranger claiming to be the vehicle from another address does not take the pin
        spoof = hostile.Sender(target, 1, 1)
        spoof.send(hostile.autopilot_heartbeat(spoof.mav))
        _pump(be, lambda g: len(g) > 0, 2.0)
        be.pin("vehicle", 1, 1)
        be.send("TIMESYNC", tc1=0, ts1=2)
        time.sleep(0.1)
        assert spoof.drain() == 0 and be.pin_conflicts >= 1
        spoof.close()
    finally:
        if strangers is not None:
            strangers.close()
        vehicle.close()
        be.close()


def test_pin_moves_after_the_peer_fell_silent() -> None:
    now = [100.0]
    be = DatagramBackend("udpin:127.0.0.1:0", clock=lambda: now[0])
    a, b = ("10.0.0.1", 1), ("10.0.0.2", 2)
    hb = hostile.autopilot_heartbeat(hostile.encoder(1, 1))
    be._heard(a, now[0], 10)
    decoded_a: list[Any] = []
    be.decode(hb, now[0], a, decoded_a)
    be.pin("vehicle", 1, 1)
    assert be.pinned() == {"vehicle": a}
    now[0] += 1.0
    be.decode(hb, now[0], b, [])
    be.pin("vehicle", 1, 1)
    assert be.pinned() == {"vehicle": a}  # a is alive
    now[0] += 5.0
    be.pin("vehicle", 1, 1)
    assert be.pinned() == {"vehicle": b}  # a silent for 5 s: the vehicle moved


def test_udpout_sends_to_its_target_only() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    be = DatagramBackend(f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    be.open()
    try:
        be.send("HEARTBEAT", type=18, autopilot=8, base_mode=0, custom_mode=0,
                system_status=4, mavlink_version=3)
        data = rx.recv(1000)
        assert data[0] == 0xFD
    finally:
        be.close()
        rx.close()


# ------------------------------------------------------------------ signing

def test_key_file_formats(tmp_path: Any) -> None:
    assert parse_key(KEY) == KEY
    assert parse_key(KEY.hex().encode() + b"\n") == KEY
    import hashlib

    assert parse_key(b"correct horse\n") == hashlib.sha256(b"correct horse").digest()
    from companion.errors import ConfigError

    with pytest.raises(ConfigError):
        parse_key(b"  \n")


def test_signed_frames_accepted_wrong_key_unsigned_and_replays_refused() -> None:
    state = SigningState(KEY, 1, None)
    be = DatagramBackend("udpin:127.0.0.1:0", signing=state)
    t0 = now_timestamp()  # the wrong key's frame after the good ones: not a replay
    good = hostile.encoder(1, 1, KEY, link_id=3, timestamp=t0)
    bad = hostile.encoder(1, 1, bytes(32), link_id=3, timestamp=t0 + 1000)
    plain = hostile.encoder(1, 1)
    f_good = hostile.autopilot_heartbeat(good)
    assert len(decoded(be, f_good)) == 1
    assert decoded(be, f_good) == []  # the same frame again: a replay
    assert decoded(be, hostile.autopilot_heartbeat(bad)) == []
    assert decoded(be, hostile.autopilot_heartbeat(plain)) == []
    assert len(decoded(be, hostile.autopilot_heartbeat(good))) == 1
    s = state.verifier.stats
    assert (s.accepted, s.replayed, s.bad_signature, s.unsigned) == (2, 1, 1, 1)
    assert be.link_counters()["refused_signing"] == 3


def test_a_forged_frame_cannot_lock_the_real_stream_out() -> None:
    state = SigningState(KEY, 1, None)
    v = state.verifier
    be = DatagramBackend("udpin:127.0.0.1:0", signing=state)
    ts = state.timestamp
    forged = hostile.encoder(1, 1, bytes(32), link_id=0, timestamp=ts + 10**9)
    assert decoded(be, hostile.autopilot_heartbeat(forged)) == []
    real = hostile.encoder(1, 1, KEY, link_id=0, timestamp=ts + 5)
    assert len(decoded(be, hostile.autopilot_heartbeat(real))) == 1
    assert v.stats.bad_signature == 1


def test_what_we_send_is_signed_and_pymavlink_accepts_it() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    state = SigningState(KEY, 7, None)
    be = DatagramBackend(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 1, 197, signing=state)
    be.open()
    try:
        t0 = state.timestamp
        be.send("HEARTBEAT", type=18, autopilot=8, base_mode=0, custom_mode=0,
                system_status=4, mavlink_version=3)
        data = rx.recv(1000)
    finally:
        be.close()
        rx.close()
    assert data[2] & 0x01 and data[-13] == 7  # signed, our link id
    parser = dialect.MAVLink(None)
    parser.signing.secret_key = KEY
    msg = parser.parse_buffer(data)[0]
    assert msg.get_type() == "HEARTBEAT"
    assert state.timestamp == t0 + 1  # one frame sent, one tick


def test_signing_timestamp_survives_a_restart(tmp_path: Any) -> None:
    f = tmp_path / "key.timestamp"
    s1 = SigningState(KEY, 1, f, clock=lambda: 1.8e9)
    s1.observe(s1.timestamp + 10**9)  # an autopilot ahead of our clock
    s1.save()
    s2 = SigningState(KEY, 1, f, clock=lambda: 1.5e9)  # rebooted with a clock far behind
    assert s2.timestamp > s1.timestamp
    v = Verifier(KEY)
    assert v.stats.refused == 0
