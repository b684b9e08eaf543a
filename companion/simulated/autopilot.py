"""The simulated autopilot: a :class:`fusion.sim.dataset.Dataset` streamed as real MAVLink.

The simulator plays one flight controller — PX4 or ArduPilot — and a ground reference
barometer (a second system, :data:`REFERENCE_SYSID`) over one UDP socket, in real time or
at a speed factor, and behaves towards the companion the way the real autopilots were seen
to behave on their SITL:

PX4 (autopilot 12): HIGHRES_IMU, ATTITUDE / ATTITUDE_QUATERNION, SCALED_PRESSURE (each new
barometer sample once), LOCAL_POSITION_NED from boot, TIMESYNC requests (tc1 = 0) at
:data:`TIMESYNC_REQUEST_HZ`; SET_MESSAGE_INTERVAL answered with COMMAND_ACK and honoured.
ArduPilot (autopilot 3): RAW_IMU / SCALED_IMU in milli-g and mrad/s (HIGHRES_IMU only with
``highres=True``, otherwise the request is refused), a 10 Hz barometer sent as
SCALED_PRESSURE at up to 20 Hz (every second message a repeat with a new time_boot_ms),
ATTITUDE, LOCAL_POSITION_NED once the "EKF origin" is set (:data:`ARDUPILOT_ORIGIN_S`).
The messages are encoded by :mod:`companion.simulated.messages`.

What the companion sends back is checked by
:class:`~companion.simulated.acceptance.AcceptanceChecker`, a mirror of the autopilots'
acceptance rules.

Faults (:class:`Fault`): ``link_drop`` (silence both ways), ``reboot`` (the autopilot clock
restarts, rates fall back to their defaults, TIMESYNC starts over), ``reference_silence``,
``imu_drop`` (only every ``value``-th IMU sample), ``malformed`` (corrupted frames and
garbage datagrams), ``baro_spike`` (``value`` Pa added to the barometer), ``stranger``
(another autopilot, system :data:`STRANGER_SYSID`, streaming nonsense).

Everything that crosses the link is written to a tlog (8-byte big-endian µs time, then the
frame); the tlog clock is the *simulated* one (``epoch + vehicle time``) so a time-compressed
recording reads like a real-time one. ``python -m companion.apps.record`` makes the
fixtures in ``sitl_fixtures/`` (tlog + truth CSV); ``python -m companion.simulated serve``
streams for a companion started separately.
"""

from __future__ import annotations

import contextlib
import logging
import math
import random
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from companion.mavlink import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_STATE_ACTIVE,
    MAV_STATE_STANDBY,
    MAV_TYPE_GENERIC,
    PX4,
    Message,
    dialect,
    msg_name,
)
from companion.simulated import messages as msgs
from companion.simulated.acceptance import AcceptanceChecker
from companion.simulated.scenario import BOOT_OFFSET_S, REBOOT_SILENCE_S, Fault
from fusion.sim.dataset import Dataset

log = logging.getLogger(__name__)

VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
REFERENCE_SYSID = 2
REFERENCE_COMPID = 1
STRANGER_SYSID = 7
REFERENCE_CLOCK_OFFSET_S = 1234.5  # the reference barometer's own boot clock
TIMESYNC_REQUEST_HZ = 20.0
TIMESYNC_CONVERGED_AFTER = 10  # replies before PX4 maps time_usec through the offset
ARDUPILOT_ORIGIN_S = 3.0  # LOCAL_POSITION_NED starts this long after the dataset start
ARDUPILOT_BARO_HZ = 10.0
ARDUPILOT_MAX_PRESSURE_HZ = 20.0
LPN_NOISE_M = 0.05
UNIX_EPOCH0 = 1.8e9  # tlog time of dataset t = 0

# the ground reference: streams from the start (a script), only once asked with
# SET_MESSAGE_INTERVAL (an ArduPilot board whose stream rate is not set), or never (refuses)
REFERENCE_MODES = ("stream", "on_request", "refuse")

STREAMED = ("SCALED_IMU", "RAW_IMU", "SCALED_PRESSURE", "ATTITUDE", "ATTITUDE_QUATERNION",
            "LOCAL_POSITION_NED", "HIGHRES_IMU")

# stream intervals (s) before the companion asks for anything
DEFAULT_RATES_HZ = {
    "px4": {"HIGHRES_IMU": 50.0, "ATTITUDE": 20.0, "SCALED_PRESSURE": 5.0,
            "LOCAL_POSITION_NED": 10.0},
    "ardupilot": {"RAW_IMU": 10.0, "ATTITUDE": 10.0, "SCALED_PRESSURE": 5.0,
                  "LOCAL_POSITION_NED": 3.0},
}


# --------------------------------------------------------------------------------------------
class _Out:
    """File-like sink for pymavlink's MAVLink.send: sends datagrams, records them."""

    def __init__(self, sim: SimAutopilot, target: tuple[str, int] | None = None) -> None:
        self.sim = sim
        self.target = target  # None: the main link

    def write(self, buf: bytes) -> None:
        self.sim._write(bytes(buf), self.target)


@dataclass(slots=True)
class SimStats:
    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    requests: list[tuple[str, float]] = field(default_factory=list)  # (message, rate Hz)
    reference_requests: list[tuple[str, float]] = field(default_factory=list)
    heartbeats: list[tuple[int, int, int, int]] = field(default_factory=list)  # sys, comp, type, ap
    statustext: list[str] = field(default_factory=list)  # whole texts (chunks reassembled)
    statustext_chunks: list[tuple[int, int, int, str]] = field(default_factory=list)
    statustext_parts: dict[int, list[str]] = field(default_factory=dict)
    statustext_bad_chunks: int = 0
    timesync_replies: int = 0  # companion answers to our requests
    timesync_answered: int = 0  # companion requests we answered
    bad_replies: int = 0
    lag_s: float = 0.0  # how far the sender fell behind its schedule at worst


class SimAutopilot:
    """Stream ``dataset`` as ``flavour`` ("px4" | "ardupilot") to ``target`` (host, port).

    Call :meth:`run` (blocking; :meth:`stop` from another thread ends it) or
    :meth:`start` for a background thread. ``speed`` > 1 compresses time.
    ``reference_target``: send the reference barometer there instead (a link of its own,
    the companion's ``--reference``); ``sink(t, frame)``: frames go to it, not the socket.
    """

    def __init__(
        self,
        dataset: Dataset,
        flavour: str = "px4",
        target: tuple[str, int] = ("127.0.0.1", 14540),
        speed: float = 1.0,
        reference: bool = True,
        faults: list[Fault] | None = None,
        tlog: str | Path | None = None,
        highres: bool = False,
        seed: int = 1,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        sink: Callable[[float, bytes], None] | None = None,
        reference_target: tuple[str, int] | None = None,
        reference_mode: str = "stream",
    ) -> None:
        if flavour not in ("px4", "ardupilot"):
            raise ValueError(f"flavour must be px4 or ardupilot, not {flavour!r}")
        if not speed > 0:
            raise ValueError("speed must be positive")
        if reference_mode not in REFERENCE_MODES:
            raise ValueError(f"reference_mode must be one of {REFERENCE_MODES}")
        self.reference_mode = reference_mode
        self.reference_streaming = reference_mode == "stream"
        self.ds = dataset
        self.flavour = flavour
        self.target = target
        self.speed = float(speed)
        self.use_reference = bool(reference and dataset.reference is not None
                                  and len(dataset.reference) > 0)
        self.faults = list(faults or [])
        self.highres = highres or flavour == "px4"
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)
        self.stats = SimStats()
        self.checker = AcceptanceChecker(flavour)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._tlog_path = Path(tlog) if tlog else None
        self._tlog: BinaryIO | None = None
        self._sink = sink  # sink(t, frame): frames go there instead of the socket
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        out = _Out(self)
        self.mav = dialect.MAVLink(out, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.mav_ref = dialect.MAVLink(_Out(self, reference_target), srcSystem=REFERENCE_SYSID,
                                        srcComponent=REFERENCE_COMPID)
        self.mav_str = dialect.MAVLink(out, srcSystem=STRANGER_SYSID, srcComponent=1)
        self.parser = dialect.MAVLink(None)
        self.parser.robust_parsing = True
        for m in (self.mav, self.mav_ref, self.mav_str):
            m.robust_parsing = True
        self._t0 = float(dataset.imu[0, 0])
        self._t_end = float(dataset.imu[-1, 0])
        self._wall0 = 0.0
        self.t_sim = self._t0  # the dataset time being streamed
        self._reboot_shift = 0.0  # vehicle clock = t + BOOT_OFFSET_S - shift
        self._rebooted: list[Fault] = []
        self._rates = dict(DEFAULT_RATES_HZ[flavour])
        self._last_sent: dict[str, float] = {}
        self._ts_samples: deque[tuple[float, float, float]] = deque(maxlen=10)  # rtt, off, tc
        self._ts_count = 0
        self._ts_pending: set[int] = set()
        self._ap_baro: tuple[float, float, float] | None = None  # ArduPilot held baro
        self._ap_baro_t = -math.inf
        self._last_baro: tuple[float, float, float] | None = None
        self._last_gyro = (0.0, 0.0, 0.0)
        self._last_att = (0.0, 0.0, 0.0)
        self._lpn_err = 0.0
        self.companion_addr: tuple[str, int] | None = None
        self.local_address = self._sock.getsockname()

    # -- clocks --------------------------------------------------------------------------------
    def vclock(self, t: float) -> float:
        """The autopilot's boot clock (s) at dataset time t."""
        return t + BOOT_OFFSET_S - self._reboot_shift

    def now_dataset(self) -> float:
        """Dataset time now, from the wall clock."""
        return self._t0 + (time.monotonic() - self._wall0) * self.speed

    def _faulty(self, kind: str, t: float) -> Fault | None:
        for f in self.faults:
            if f.kind == kind and f.active(t):
                return f
        return None

    # -- wire -------------------------------------------------------------------------------
    def _write(self, buf: bytes, target: tuple[str, int] | None = None) -> None:
        t = self.t_sim
        if self._faulty("link_drop", t):
            return
        if self._faulty("malformed", t) and self.rng.random() < 0.2:
            b = bytearray(buf)
            b[min(len(b) - 3, 12)] ^= 0x5A  # payload byte: the CRC no longer matches
            buf = bytes(b)
        self._record(buf, t)
        if self._sink is not None:
            self._sink(t, buf)
            return
        with contextlib.suppress(OSError):
            self._sock.sendto(buf, target or self.target)

    def _record(self, buf: bytes, t: float) -> None:
        if self._tlog is not None:
            self._tlog.write(msgs.tlog_record(UNIX_EPOCH0 + t, buf))

    def _send(self, mav: Any, name: str, **fields: Any) -> None:
        msg = getattr(mav, name.lower() + "_encode")(**fields)
        mav.send(msg)
        self.stats.sent[name] = self.stats.sent.get(name, 0) + 1

    # -- schedule ---------------------------------------------------------------------------
    def _due(self, name: str, t: float) -> bool:
        rate = self._rates.get(name, 0.0)
        if rate <= 0:
            return False
        last = self._last_sent.get(name, -math.inf)
        if t - last >= 0.9 / rate:  # a tenth of slack: timestamps jitter
            self._last_sent[name] = t
            return True
        return False

    def _events(self) -> list[tuple[np.ndarray, str]]:
        ds = self.ds
        ev = [(ds.imu[:, 0], "imu"), (ds.attitude[:, 0], "att"), (ds.baro[:, 0], "baro")]
        if self.use_reference and ds.reference is not None:
            ev.append((ds.reference[:, 0], "ref"))
        span = np.arange(self._t0, self._t_end, 1.0)
        ev.append((span, "hb"))
        ev.append((np.arange(self._t0, self._t_end, 1.0 / 50.0), "lpn"))
        if self.flavour == "px4":
            ev.append((np.arange(self._t0, self._t_end, 1.0 / TIMESYNC_REQUEST_HZ), "ts"))
        else:
            ev.append((np.arange(self._t0, self._t_end, 1.0 / ARDUPILOT_MAX_PRESSURE_HZ),
                       "apbaro"))
        if any(f.kind == "stranger" for f in self.faults):
            ev.append((np.arange(self._t0, self._t_end, 1.0 / 20.0), "stranger"))
        return ev

    def run(self, duration: float | None = None) -> SimStats:
        """Stream until the dataset ends, ``duration`` dataset seconds pass, or stop()."""
        if self._tlog_path is not None:
            self._tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = self._tlog_path.open("wb")
        t_stop = self._t_end if duration is None else min(self._t_end, self._t0 + duration)
        streams = self._events()
        idx = [0] * len(streams)
        self._wall0 = time.monotonic()
        try:
            while not self._stop.is_set():
                k, t_next = -1, math.inf
                for i, (times, _) in enumerate(streams):
                    j = idx[i]
                    if j < len(times) and times[j] < t_next:
                        k, t_next = i, float(times[j])
                if k < 0 or t_next > t_stop:
                    break
                self._wait_until(t_next)
                self.t_sim = t_next
                self._emit(streams[k][1], idx[k], t_next)
                idx[k] += 1
        finally:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
        return self.stats

    def _wait_until(self, t: float) -> None:
        """Sleep until dataset time t, then answer what the companion sent meanwhile.

        The socket is polled, never waited on: a companion's datagram does not wake this
        process (on a shared machine the wake-up would preempt the companion and show up in
        its latency); an autopilot, too, reads its link on its own schedule."""
        while True:
            lag = self.now_dataset() - t
            if lag >= 0:
                self.stats.lag_s = max(self.stats.lag_s, lag / self.speed)
                self._receive()
                return
            wait = min(-lag / self.speed, 0.005)
            if wait > 1e-4:
                time.sleep(wait)
            else:
                self._receive()

    def start(self, duration: float | None = None) -> threading.Thread:
        self._thread = threading.Thread(target=self.run, args=(duration,), daemon=True,
                                        name="sim-autopilot")
        self._thread.start()
        return self._thread

    @property
    def running(self) -> bool:
        """Streaming on its thread (started and not finished)."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def close(self) -> None:
        self.stop()
        self.join(5.0)
        with contextlib.suppress(OSError):
            self._sock.close()

    # -- what the autopilot sends ---------------------------------------------------------------
    def _emit(self, kind: str, i: int, t: float) -> None:
        if self._faulty("link_drop", t):
            return
        if self._reboot_check(t) and kind != "ref":
            return  # the autopilot is rebooting; the ground reference goes on
        if kind == "imu":
            self._emit_imu(i, t)
        elif kind == "att":
            self._emit_attitude(i, t)
        elif kind == "baro":
            self._emit_baro(i, t)
        elif kind == "apbaro":
            self._emit_ap_pressure(t)
        elif kind == "ref":
            self._emit_reference(i, t)
        elif kind == "hb":
            self._emit_heartbeat(t)
        elif kind == "lpn":
            self._emit_lpn(t)
        elif kind == "ts":
            self._emit_timesync(t)
        elif kind == "stranger":
            self._emit_stranger(t)
        if self._faulty("malformed", t) and self.rng.random() < 0.02:
            junk = bytes([0xFD, 9]) + bytes(self.rng.randrange(256) for _ in range(20))
            self._record(junk, t)
            with contextlib.suppress(OSError):
                self._sock.sendto(junk, self.target)

    def _reboot_check(self, t: float) -> bool:
        """True while a reboot keeps the autopilot silent; at its start the clock restarts
        (≈0.3 s when the first message comes out again), rates fall back to the defaults
        and TIMESYNC starts over."""
        for f in self.faults:
            if f.kind != "reboot" or not f.start <= t < f.start + REBOOT_SILENCE_S:
                continue
            if f not in self._rebooted:
                self._rebooted.append(f)
                self._reboot_shift = f.start + REBOOT_SILENCE_S + BOOT_OFFSET_S - 0.3
                self._rates = dict(DEFAULT_RATES_HZ[self.flavour])
                self._last_sent.clear()
                self._ts_samples.clear()
                self._ts_count = 0
                self.checker.poisoned = False
            return True
        return False

    def _armed(self, t: float) -> bool:
        a = self.ds.armed
        j = int(np.searchsorted(a[:, 0], t, side="right")) - 1
        return bool(a[j, 1]) if j >= 0 else False

    def _emit_heartbeat(self, t: float) -> None:
        ap = MAV_AUTOPILOT_PX4 if self.flavour == PX4 else MAV_AUTOPILOT_ARDUPILOTMEGA
        armed = self._armed(t)
        self._send(self.mav, "HEARTBEAT", **msgs.heartbeat_fields(
            ap, armed, MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY))
        if self.use_reference and not self._faulty("reference_silence", t):
            if self.reference_mode == "stream":  # a script, a generic device
                fields = msgs.heartbeat_fields(MAV_AUTOPILOT_INVALID, False, MAV_STATE_ACTIVE,
                                               MAV_TYPE_GENERIC, base_mode=0)
            else:  # an ArduPilot board on the ground
                fields = msgs.heartbeat_fields(MAV_AUTOPILOT_ARDUPILOTMEGA, False,
                                               MAV_STATE_STANDBY)
            self._send(self.mav_ref, "HEARTBEAT", **fields)

    def _emit_imu(self, i: int, t: float) -> None:
        row = self.ds.imu[i]
        self._last_gyro = (float(row[4]), float(row[5]), float(row[6]))
        drop = self._faulty("imu_drop", t)
        if drop is not None and i % max(2, int(drop.value or 4)) != 0:
            return
        us = round(self.vclock(t) * 1e6)
        ax, ay, az, gx, gy, gz = (float(v) for v in row[1:7])
        send_highres = self.flavour == PX4 or self._rates.get("HIGHRES_IMU", 0) > 0
        if send_highres and self.highres and self._due("HIGHRES_IMU", t):
            p = self._last_baro
            self._send(self.mav, "HIGHRES_IMU", **msgs.imu_fields(
                "HIGHRES_IMU", us, ax, ay, az, gx, gy, gz, pressure_pa=p[1] if p else None,
                temperature_c=p[2] if p else 20.0))
        if self.flavour != PX4:
            for name in ("RAW_IMU", "SCALED_IMU"):
                if self._due(name, t):
                    self._send(self.mav, name, **msgs.imu_fields(name, us, ax, ay, az, gx, gy,
                                                                  gz))

    def _emit_attitude(self, i: int, t: float) -> None:
        _, roll, pitch, yaw = (float(v) for v in self.ds.attitude[i])
        self._last_att = (roll, pitch, yaw)
        ms = int(self.vclock(t) * 1000)
        if self._due("ATTITUDE", t):
            self._send(self.mav, "ATTITUDE", **msgs.attitude_fields(
                "ATTITUDE", ms, roll, pitch, yaw, self._last_gyro))
        if self._rates.get("ATTITUDE_QUATERNION", 0) > 0 and self._due("ATTITUDE_QUATERNION", t):
            self._send(self.mav, "ATTITUDE_QUATERNION", **msgs.attitude_fields(
                "ATTITUDE_QUATERNION", ms, roll, pitch, yaw, self._last_gyro))

    def _baro_value(self, i: int, t: float) -> tuple[float, float, float]:
        _, p, temp = (float(v) for v in self.ds.baro[i])
        for f in self.faults:
            if f.kind == "baro_spike" and (f.active(t) or abs(t - f.start) < 0.5 / 50):
                p += f.value or 300.0
        return t, p, temp

    def _emit_baro(self, i: int, t: float) -> None:
        val = self._baro_value(i, t)
        self._last_baro = val
        if self.flavour == PX4:
            if self._due("SCALED_PRESSURE", t):
                self._send_pressure(self.mav, self.vclock(t), val[1], val[2])
        elif t - self._ap_baro_t >= 1.0 / ARDUPILOT_BARO_HZ - 1e-3:
            self._ap_baro, self._ap_baro_t = val, t  # the 10 Hz barometer driver

    def _emit_ap_pressure(self, t: float) -> None:
        """ArduPilot's SCALED_PRESSURE stream: the held 10 Hz value, up to 20 Hz."""
        if self._ap_baro is None:
            return
        rate = min(self._rates.get("SCALED_PRESSURE", 0.0), ARDUPILOT_MAX_PRESSURE_HZ)
        last = self._last_sent.get("SCALED_PRESSURE", -math.inf)
        if rate <= 0 or t - last < 0.9 / rate:
            return
        self._last_sent["SCALED_PRESSURE"] = t
        self._send_pressure(self.mav, self.vclock(t), self._ap_baro[1], self._ap_baro[2])

    def _send_pressure(self, mav: Any, vt: float, p: float, temp: float) -> None:
        self._send(mav, "SCALED_PRESSURE", **msgs.pressure_fields(int(vt * 1000), p, temp))

    def _emit_reference(self, i: int, t: float) -> None:
        ref = self.ds.reference
        if ref is None or self._faulty("reference_silence", t) or not self.reference_streaming:
            return
        _, p, temp = (float(v) for v in ref[i])
        self._send_pressure(self.mav_ref, t + REFERENCE_CLOCK_OFFSET_S, p, temp)

    def _emit_lpn(self, t: float) -> None:
        """The autopilot's own estimate: LOCAL_POSITION_NED (truth + a slow error), and on
        PX4 its own ODOMETRY and SIH's DISTANCE_SENSOR at 10 Hz (never ours: a companion
        must not mistake them for its own messages)."""
        if self.flavour == "ardupilot" and t - self._t0 < ARDUPILOT_ORIGIN_S:
            return
        h = float(self.ds.truth_height_at(np.array([t]))[0])
        vz = float(np.interp(t, self.ds.truth[:, 0], self.ds.truth[:, 2]))
        x, y = 0.3 * math.sin(0.05 * t), 0.2 * math.cos(0.05 * t)
        ms = int(self.vclock(t) * 1000) & 0xFFFFFFFF
        if self.flavour == PX4 and (round(t * 50) % 5) == 0:
            nan = math.nan
            self._send(self.mav, "ODOMETRY", time_usec=ms * 1000, frame_id=1, child_frame_id=1,
                       x=x, y=y, z=-(h + self._lpn_err), q=[1.0, 0.0, 0.0, 0.0], vx=0.0,
                       vy=0.0, vz=-vz, rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0,
                       pose_covariance=[0.04] + [nan] * 20,
                       velocity_covariance=[0.01] + [nan] * 20, reset_counter=0,
                       estimator_type=8, quality=0)
            self._send(self.mav, "DISTANCE_SENSOR", time_boot_ms=ms, min_distance=10,
                       max_distance=5000, current_distance=max(10, round(100 * h)), type=0,
                       id=0, orientation=25, covariance=0, horizontal_fov=0.0,
                       vertical_fov=0.0, quaternion=[0.0, 0.0, 0.0, 0.0], signal_quality=0)
        if not self._due("LOCAL_POSITION_NED", t):
            return
        self._lpn_err = 0.98 * self._lpn_err + 0.02 * self.np_rng.normal(0.0, LPN_NOISE_M * 5)
        self._send(self.mav, "LOCAL_POSITION_NED", **msgs.local_position_fields(
            ms, x, y, h + self._lpn_err, vz))

    def _emit_timesync(self, t: float) -> None:
        ts1 = int(self.vclock(self.now_dataset()) * 1e9)
        self._ts_pending.add(ts1)
        if len(self._ts_pending) > 50:
            self._ts_pending = set(sorted(self._ts_pending)[-50:])
        self._send(self.mav, "TIMESYNC", tc1=0, ts1=ts1)

    def _emit_stranger(self, t: float) -> None:
        if not self._faulty("stranger", t):
            return
        if int(t * 20) % 20 == 0:
            self._send(self.mav_str, "HEARTBEAT", **msgs.heartbeat_fields(
                MAV_AUTOPILOT_PX4, True, MAV_STATE_ACTIVE))
        self._send(self.mav_str, "HIGHRES_IMU", **msgs.imu_fields(
            "HIGHRES_IMU", int(t * 1e6) + 7_000_000, 3.0, -2.0, 5.0, 1.0, 0.0, 0.0))
        self._send_pressure(self.mav_str, t + 99.0, 90000.0, 20.0)

    # -- what the companion sends -----------------------------------------------------------
    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ECONNREFUSED from an earlier datagram: nobody listening yet
            now_t = self.now_dataset()
            if self._faulty("link_drop", now_t) or self._reboot_silent(now_t):
                continue
            self.companion_addr = addr
            self._record(data, now_t)
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # the companion must never send these; count them
                self.stats.bad_replies += 1
                continue
            for msg in msgs:
                self._handle(msg, now_t)

    def _statustext(self, msg: Message) -> None:
        """A STATUSTEXT: one text (id 0), or a chunk of one (reassembled by id, in order,
        as a ground station does); every chunk is kept in ``stats.statustext_chunks``."""
        raw = msg.text if isinstance(msg.text, bytes) else msg.text.encode("ascii", "replace")
        text = raw.rstrip(b"\x00").decode("ascii", "replace")
        tid, seq = int(getattr(msg, "id", 0)), int(getattr(msg, "chunk_seq", 0))
        st = self.stats
        st.statustext_chunks.append((tid, seq, len(raw.rstrip(b"\x00")), text))
        if tid == 0:
            st.statustext.append(text)
            return
        parts = st.statustext_parts.setdefault(tid, [])
        if seq != len(parts):
            st.statustext_bad_chunks += 1
            st.statustext_parts.pop(tid, None)
            return
        parts.append(text)
        if len(text) < 50:  # the short (NUL-ended) chunk is the last
            st.statustext.append("".join(parts))
            st.statustext_parts.pop(tid, None)

    def _reboot_silent(self, t: float) -> bool:
        return any(f.kind == "reboot" and f.start <= t < f.start + REBOOT_SILENCE_S
                   for f in self.faults)

    def to_vehicle(self, time_usec: int) -> float | None:
        """PX4's mapping of a companion time_usec onto the dataset axis (None: not yet)."""
        if self._ts_count < TIMESYNC_CONVERGED_AFTER or not self._ts_samples:
            return None
        _, offset, tc = min(self._ts_samples)  # vehicle − companion (s) at companion time tc
        tu = time_usec * 1e-6
        # the vehicle clock runs `speed` times the companion's: the offset grows with it
        offset += (self.speed - 1.0) * (tu - tc)
        return tu + offset - BOOT_OFFSET_S + self._reboot_shift

    def _handle(self, msg: Message, now_t: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats.bad_replies += 1
            return
        self.stats.received[kind] = self.stats.received.get(kind, 0) + 1
        if kind == "HEARTBEAT":
            self.stats.heartbeats.append((msg.get_srcSystem(), msg.get_srcComponent(),
                                          msg.type, msg.autopilot))
        elif kind == "COMMAND_LONG" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            if msg.target_system == REFERENCE_SYSID:
                self._reference_request(msg)
            else:
                self._set_interval(msg)
        elif kind == "TIMESYNC":
            self._timesync(msg, now_t)
        elif kind == "STATUSTEXT":
            self._statustext(msg)
        elif kind in ("ODOMETRY", "VISION_POSITION_ESTIMATE", "DISTANCE_SENSOR"):
            r, p = self._last_att[0], self._last_att[1]
            with self._lock:
                self.checker.check(msg, now_t, self.to_vehicle if self.flavour == "px4" else
                                   self._ardupilot_to_vehicle, self._truth_at,
                                   math.cos(r) * math.cos(p), time.monotonic())

    def _ardupilot_to_vehicle(self, time_usec: int) -> float | None:
        """ArduPilot jitter-corrects usec: it uses the sample's age, not its absolute value
        (a sample stamped later than its arrival is taken at arrival). None: use arrival."""
        return None

    def _truth_at(self, t: float) -> float:
        return float(np.interp(t, self.ds.truth[:, 0], self.ds.truth[:, 1]))

    def _set_interval(self, msg: Message) -> None:
        mid, interval_us = int(msg.param1), float(msg.param2)
        name = msg_name(mid)
        ok = name in STREAMED
        if name == "HIGHRES_IMU" and self.flavour == "ardupilot" and not self.highres:
            ok = False
        if name in ("RAW_IMU", "SCALED_IMU") and self.flavour == "px4":
            ok = False
        if ok and name is not None:
            rate = 0.0 if interval_us < 0 else (
                DEFAULT_RATES_HZ[self.flavour].get(name, 0.0) if interval_us == 0
                else 1e6 / interval_us)
            self._rates[name] = rate
            self.stats.requests.append((name, rate))
        self._send(self.mav, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL,
                   result=MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED, progress=0,
                   result_param2=0, target_system=msg.get_srcSystem(),
                   target_component=msg.get_srcComponent())

    def _reference_request(self, msg: Message) -> None:
        """The ground board asked for SCALED_PRESSURE: it streams (``on_request``) or says
        no (``refuse``)."""
        name = msg_name(int(msg.param1))
        self.stats.reference_requests.append((name or "?", 1e6 / msg.param2
                                              if msg.param2 > 0 else 0.0))
        ok = name == "SCALED_PRESSURE" and self.reference_mode != "refuse"
        if ok:
            self.reference_streaming = True
        self._send(self.mav_ref, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL,
                   result=MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED, progress=0,
                   result_param2=0, target_system=msg.get_srcSystem(),
                   target_component=msg.get_srcComponent())

    def _timesync(self, msg: Message, now_t: float) -> None:
        now_ns = int(self.vclock(now_t) * 1e9)
        if msg.tc1 == 0:
            self._send(self.mav, "TIMESYNC", tc1=now_ns, ts1=msg.ts1)
            self.stats.timesync_answered += 1
            return
        if msg.ts1 not in self._ts_pending:
            return
        self._ts_pending.discard(msg.ts1)
        rtt = (now_ns - msg.ts1) * 1e-9
        if rtt < 0:
            return
        # PX4: offset = vehicle − companion, from the (ts1 + now)/2 midpoint
        offset = ((msg.ts1 + now_ns) / 2.0 - msg.tc1) * 1e-9
        self._ts_samples.append((rtt, offset, msg.tc1 * 1e-9))
        self._ts_count += 1
        self.stats.timesync_replies += 1
