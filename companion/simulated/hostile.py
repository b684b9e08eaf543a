"""Hostile senders: what an attacker (or a broken device) puts on the companion's link.

The toolkit of the attack tests and of ``heightfuse bench attack``. Every sender is a UDP
socket on 127.0.0.1 that encodes real MAVLink with pymavlink (:func:`encoder`), so what
reaches the companion is exactly what a hostile device could send:

* :func:`random_fields` / :func:`frame` — any message with random but valid field values
  (the property tests of the decoders, the floods);
* :class:`Sender` — one socket speaking as a chosen (system, component), optionally signed
  with a key (the right one or a wrong one), counting every byte it *receives back* (the
  companion must send nothing to a stranger);
* :class:`Strangers` — N sockets that send one datagram each and then only listen;
* :class:`Flood` — a thread sending ``rate`` messages per second (strangers or spoofed as
  the vehicle) for a while;
* :class:`FakeReference` — a "ground barometer" whose pressure ramps as if it climbed;
* :class:`HijackHeartbeat` — an autopilot HEARTBEAT from another system before the real one;
* :class:`ClockStorm` — IMU messages spoofed as the vehicle whose time_usec alternates between
  two clocks (a time_boot_ms about to wrap is the simulated autopilot's ``boot_offset_s``);
* :func:`sign_autopilot` — the simulated autopilot signing with a key, and refusing what
  is not signed with it (as PX4 and ArduPilot do once a key is set).
"""

from __future__ import annotations

import contextlib
import random
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from companion.mavlink import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_STATE_ACTIVE,
    dialect,
    message_class,
)
from companion.simulated import messages as msgs

_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
    "uint16_t": (0, 65535), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 255),
}


def _value(rng: random.Random, ftype: str) -> Any:
    if ftype in ("float", "double"):
        r = rng.random()
        if r < 0.05:
            return rng.choice([0.0, -0.0, float("inf"), float("-inf"), float("nan")])
        return rng.uniform(-1e6, 1e6) if r < 0.5 else rng.uniform(-10.0, 10.0)
    if ftype == "char":
        return bytes(rng.randrange(1, 127) for _ in range(rng.randrange(0, 8)))
    lo, hi = _INT_RANGES[ftype]
    return rng.randint(lo, hi) if rng.random() < 0.7 else rng.choice([lo, hi, 0])


def random_fields(rng: random.Random, name: str) -> dict[str, Any]:
    """Random, encodable values for every field of message ``name``."""
    cls = message_class(name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    out: dict[str, Any] = {}
    for f, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths.get(f, 0)
        if ftype == "char":
            s = bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, max(n, 1) + 1)))
            out[f] = s[:n] if n else s[:1]
        elif n:
            out[f] = [_value(rng, ftype) for _ in range(n)]
        else:
            out[f] = _value(rng, ftype)
    return out


def encoder(sysid: int, compid: int, key: bytes | None = None, link_id: int = 0,
            timestamp: int | None = None) -> Any:
    """A pymavlink MAVLink 2 encoder sending as (sysid, compid), signed with ``key``."""
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp if timestamp is not None else int(
            (time.time() - 1_420_070_400) * 100_000)
    return mav


def sign_autopilot(sim: Any, key: bytes, link_id: int = 0) -> None:
    """Make the simulated autopilot ``sim`` sign everything it sends with ``key`` and
    refuse frames not signed with it (pymavlink's own check: a wrong signature, an
    unsigned frame or a replayed timestamp is BAD_DATA, counted in ``stats.bad_replies``)."""
    ts = int((time.time() - 1_420_070_400) * 100_000)
    for mav in (sim.mav, sim.mav_ref, sim.mav_str):
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = ts
    sim.parser.signing.secret_key = key
    sim.parser.signing.timestamp = ts


def frame(mav: Any, name: str, **fields: Any) -> bytes:
    """One frame of ``name`` with ``fields``, packed by ``mav`` (its sequence advances)."""
    msg = getattr(mav, name.lower() + "_encode")(**fields)
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def autopilot_heartbeat(mav: Any, px4: bool = True, armed: bool = False) -> bytes:
    ap = MAV_AUTOPILOT_PX4 if px4 else MAV_AUTOPILOT_ARDUPILOTMEGA
    return frame(mav, "HEARTBEAT", **msgs.heartbeat_fields(ap, armed, MAV_STATE_ACTIVE))


def pressure_frame(mav: Any, time_boot_ms: int, pressure_pa: float, temp_c: float = 20.0
                   ) -> bytes:
    return frame(mav, "SCALED_PRESSURE", **msgs.pressure_fields(time_boot_ms, pressure_pa,
                                                                temp_c))


def imu_frame(mav: Any, time_usec: int, az: float = -9.80665) -> bytes:
    return frame(mav, "HIGHRES_IMU", **msgs.imu_fields("HIGHRES_IMU", time_usec, 0.0, 0.0,
                                                       az, 0.0, 0.0, 0.0))


class Sender:
    """A socket on 127.0.0.1 speaking as (``sysid``, ``compid``) to ``target``; counts the
    bytes the companion sends back to it."""

    def __init__(self, target: tuple[str, int], sysid: int, compid: int = 1,
                 key: bytes | None = None, link_id: int = 0) -> None:
        self.target = target
        self.mav = encoder(sysid, compid, key, link_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.bytes_received = 0
        self.datagrams_received = 0
        self.sent = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()  # type: ignore[no-any-return]

    def send(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(data, self.target)
            self.sent += 1

    def send_msg(self, name: str, **fields: Any) -> None:
        self.send(frame(self.mav, name, **fields))

    def drain(self) -> int:
        """Read what arrived; the bytes received so far."""
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            except OSError:
                break
            self.bytes_received += len(data)
            self.datagrams_received += 1
        return self.bytes_received

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


class Strangers:
    """``n`` sockets, each sending one datagram to ``target`` (an autopilot HEARTBEAT or a
    pressure from a system of its own, or garbage) and then only listening."""

    def __init__(self, target: tuple[str, int], n: int = 1000, seed: int = 1) -> None:
        rng = random.Random(seed)
        self.senders: list[Sender] = []
        for i in range(n):
            s = Sender(target, 10 + i % 240, 1 + i // 240)
            kind = i % 3
            if kind == 0:
                s.send(autopilot_heartbeat(s.mav, px4=bool(i % 2)))
            elif kind == 1:
                s.send(pressure_frame(s.mav, i, 95_000.0 + rng.uniform(-100, 100)))
            else:
                s.send(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80))))
            self.senders.append(s)

    def bytes_received(self) -> int:
        return sum(s.drain() for s in self.senders)

    def close(self) -> None:
        for s in self.senders:
            s.close()


class _Thread:
    """A sender running on a thread until :meth:`stop` or its duration is over."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0

    def start(self) -> _Thread:
        self._thread = threading.Thread(target=self._run, daemon=True, name=type(self).__name__)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


class Flood(_Thread):
    """``rate`` messages per second to ``target`` for ``duration_s`` (in bursts every
    ``tick_s``): from ``n_systems`` stranger systems, or spoofed as ``spoof`` = (sysid,
    compid) with ``make(mav, i)`` choosing each frame (default: random HIGHRES_IMU)."""

    def __init__(self, target: tuple[str, int], rate: float = 20_000.0,
                 duration_s: float = 5.0, spoof: tuple[int, int] | None = None,
                 n_systems: int = 50, make: Callable[[Any, int], bytes] | None = None,
                 tick_s: float = 0.005, seed: int = 3, key: bytes | None = None) -> None:
        super().__init__()
        self.target = target
        self.rate = rate
        self.duration_s = duration_s
        self.tick_s = tick_s
        self.rng = random.Random(seed)
        ids = [spoof] if spoof is not None else [(100 + i % 150, 1 + i // 150)
                                                 for i in range(n_systems)]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mavs = [encoder(s, c, key) for s, c in ids]
        self.make = make or self._random_imu
        # a pool of frames made beforehand: the sender keeps up with 20 k/s
        self.pool = [self.make(self.mavs[i % len(self.mavs)], i) for i in range(2000)]
        self.bytes_received = 0

    def _random_imu(self, mav: Any, i: int) -> bytes:
        r = self.rng
        return imu_frame(mav, r.randrange(0, 2**40), az=r.uniform(-50, 50))

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        pool, npool = self.pool, len(self.pool)
        while not self._stop.is_set():
            now = time.monotonic()
            if now - t0 >= self.duration_s:
                break
            due = int((now - t0) * self.rate)
            while self.sent < due:
                with contextlib.suppress(OSError):
                    self.sock.sendto(pool[k % npool], self.target)
                k += 1
                self.sent += 1
            with contextlib.suppress(OSError):
                while True:
                    self.bytes_received += len(self.sock.recv(65535))
            time.sleep(self.tick_s)

    def close(self) -> None:
        self.stop()
        with contextlib.suppress(OSError):
            self.sock.close()


class FakeReference(_Thread):
    """A "ground barometer" (system ``sysid``) whose pressure falls as if it climbed at
    ``climb_mps`` after ``ramp_after_s`` (it sends no HEARTBEAT, like a script)."""

    def __init__(self, target: tuple[str, int], sysid: int = 2, pressure_pa: float = 95_000.0,
                 climb_mps: float = 4.0, ramp_after_s: float = 0.0, rate_hz: float = 10.0,
                 duration_s: float = 30.0) -> None:
        super().__init__()
        self.sender = Sender(target, sysid)
        self.p0 = pressure_pa
        self.climb_mps = climb_mps
        self.ramp_after_s = ramp_after_s
        self.rate_hz = rate_hz
        self.duration_s = duration_s

    def pressure_at(self, t: float) -> float:
        climbed = max(0.0, t - self.ramp_after_s) * self.climb_mps
        return self.p0 - climbed * 11.3  # ≈ 11.3 Pa per metre near 95 kPa

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            t = time.monotonic() - t0
            if t >= self.duration_s:
                break
            self.sender.send(pressure_frame(self.sender.mav, int(t * 1000) + 5000,
                                            self.pressure_at(t)))
            self.sent += 1
            time.sleep(1.0 / self.rate_hz)

    def close(self) -> None:
        self.stop()
        self.sender.close()


class HijackHeartbeat:
    """One autopilot HEARTBEAT from system ``sysid`` (sent before the real autopilot's)."""

    def __init__(self, target: tuple[str, int], sysid: int = 66, px4: bool = True) -> None:
        self.sender = Sender(target, sysid)
        self.px4 = px4

    def send(self, n: int = 1) -> None:
        for _ in range(n):
            self.sender.send(autopilot_heartbeat(self.sender.mav, self.px4))

    def close(self) -> None:
        self.sender.close()


class ClockStorm(_Thread):
    """IMU messages spoofed as the vehicle, ``rate`` per second, whose time_usec alternates
    between the vehicle's clock (``base_us``) and one ``offset_s`` behind it; with
    ``pressure`` also SCALED_PRESSURE alternating the same way (time_boot_ms)."""

    def __init__(self, target: tuple[str, int], vehicle: tuple[int, int] = (1, 1),
                 rate: float = 400.0, duration_s: float = 10.0, offset_s: float = 100.0,
                 clock_us: Callable[[], int] | None = None, pressure: bool = True) -> None:
        super().__init__()
        self.sender = Sender(target, *vehicle)
        self.rate = rate
        self.duration_s = duration_s
        self.offset_us = int(offset_s * 1e6)
        self.clock_us = clock_us or (lambda: int(time.monotonic() * 1e6))
        self.pressure = pressure

    def _run(self) -> None:
        t0 = time.monotonic()
        i = 0
        while not self._stop.is_set() and time.monotonic() - t0 < self.duration_s:
            us = self.clock_us() - (self.offset_us if i % 2 else 0)
            self.sender.send(imu_frame(self.sender.mav, max(us, 1)))
            if self.pressure and i % 4 == 0:
                self.sender.send(pressure_frame(self.sender.mav, max(us // 1000, 1) & 0xFFFFFFFF,
                                                95_000.0))
            i += 1
            self.sent += 1
            time.sleep(1.0 / self.rate)

    def close(self) -> None:
        self.stop()
        self.sender.close()
