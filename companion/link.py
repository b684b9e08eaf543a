"""Link management on top of a :class:`~companion.io.transport.Backend`.

What this module does on the autopilot link (issue 4):

* **Identity.** HEARTBEAT at ``LinkConfig.heartbeat_rate_hz`` (1 Hz) as
  MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID, component
  ``LinkConfig.source_component`` (197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY); the system id
  follows the autopilot's unless ``LinkConfig.source_system`` is set.
* **The autopilot.** The first system whose HEARTBEAT names a real autopilot (PX4 or
  ArduPilot; or ``LinkConfig.vehicle_sysid``). Messages from any other system are ignored,
  except SCALED_PRESSURE from the reference barometer (``LinkConfig.reference_sysid``, or
  the first other system sending it).
* **Streams.** MAV_CMD_SET_MESSAGE_INTERVAL (511) for HIGHRES_IMU at ``imu_rate_hz`` (250:
  PX4 delivers less than asked), ATTITUDE at ``attitude_rate_hz``, SCALED_PRESSURE at
  ``pressure_rate_hz`` and LOCAL_POSITION_NED; one command in flight at a time, each checked
  against its COMMAND_ACK (retried on time-out). On ArduPilot, where HIGHRES_IMU exists only
  on large boards and is in no default stream, RAW_IMU (then SCALED_IMU) is asked for when
  HIGHRES_IMU does not arrive. The rates that actually arrive are measured; streams that do
  not arrive are asked for again.
* **Reboot and link loss.** An autopilot timestamp that restarts (goes back by more than
  :data:`REBOOT_BACKSTEP_S`) or a HEARTBEAT silence longer than ``link_timeout_s`` followed
  by its return: the streams are asked for again and an event is raised for the companion.
* **TIMESYNC.** Requests from the autopilot (tc1 = 0) are answered at once with
  ``tc1 = time.monotonic_ns()`` and ts1 echoed. We also send our own requests and keep an
  offset estimate (autopilot − companion, from the reply with the smallest round trip).

Clock choice (the one rule PX4 enforces hard): **every timestamp we send is on the companion's
``time.monotonic`` clock — the same clock as the tc1 of our TIMESYNC replies.** PX4 maps
companion time through its TIMESYNC offset once that has converged (~11 s) and stamps on
arrival before; a time_usec on another clock puts samples in the future and EKF2 then rejects
every later sample. ArduPilot jitter-corrects ``usec`` against its own clock, which any
monotonic companion clock satisfies. The time an estimate is valid for is the vehicle time
of the newest IMU sample; a clock map carries it onto the companion clock (lower
envelope of IMU arrival − vehicle time, a line fit so clock skew is followed —
:class:`companion.pipeline.clock.ClockMap`, kept by the pipeline), and the companion never stamps
later than that IMU message's arrival (so never in the future).
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.config import LinkConfig
from companion.io.transport import Backend, Received
from companion.mavlink import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_SEVERITY_INFO,
    MAV_STATE_ACTIVE,
    MAV_TYPE_ONBOARD_CONTROLLER,
    msg_id,
    served_autopilot,
)

log = logging.getLogger(__name__)

IMU_TYPES = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU")  # asked for in this order (ArduPilot)

LOCAL_POSITION_RATE_HZ = 20.0
_TIMED = frozenset(("SCALED_IMU", "RAW_IMU", "SCALED_PRESSURE", "ATTITUDE", "ATTITUDE_QUATERNION",
                    "LOCAL_POSITION_NED", "HIGHRES_IMU"))
REBOOT_BACKSTEP_S = 1.0  # an autopilot timestamp going back more than this: it rebooted
ACK_TIMEOUT_S = 0.5
MAX_TRIES = 4
STREAM_CHECK_AFTER_S = 3.0  # asked this long ago and not arriving: ask again / fall back
REASK_PERIOD_S = 5.0
TIMESYNC_PERIOD_S = 0.5
RATE_WINDOW_S = 2.0
LOW_IMU_RATE_HZ = 50.0
LOW_BARO_RATE_HZ = 5.0


def vehicle_time_s(msg: Any) -> float | None:
    """The autopilot timestamp of a message (s since its boot), if it has one."""
    t = getattr(msg, "time_boot_ms", None)
    if t is not None:
        return t * 1e-3
    t = getattr(msg, "time_usec", None)
    if t is not None:
        return t * 1e-6
    return None


class RateMeter:
    """Messages per second by type over a sliding window."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = window_s
        self._times: dict[str, collections.deque[float]] = {}

    def tick(self, kind: str, t: float) -> None:
        dq = self._times.get(kind)
        if dq is None:
            dq = self._times[kind] = collections.deque()
        dq.append(t)
        while dq and dq[0] < t - self.window_s:
            dq.popleft()

    def rate(self, kind: str, now: float) -> float:
        dq = self._times.get(kind)
        if not dq:
            return 0.0
        while dq and dq[0] < now - self.window_s:
            dq.popleft()
        return len(dq) / self.window_s

    def rates(self, now: float) -> dict[str, float]:
        return {k: self.rate(k, now) for k in list(self._times)}

    def reset(self) -> None:
        self._times.clear()


@dataclass(slots=True)
class TimesyncState:
    """Our own TIMESYNC exchange with the autopilot (offset = autopilot − companion, ns)."""

    offset_ns: float = math.nan
    rtt_ns: float = math.nan
    answered: int = 0  # the autopilot's requests we answered
    replies: int = 0  # replies to our requests
    pending: dict[int, float] = field(default_factory=dict)  # ts1 → sent at (s)
    _samples: collections.deque[tuple[float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=20)
    )

    def add(self, offset_ns: float, rtt_ns: float) -> None:
        self._samples.append((rtt_ns, offset_ns))
        best = min(self._samples)
        self.rtt_ns, self.offset_ns = best
        self.replies += 1

    def reset(self) -> None:
        self.offset_ns = self.rtt_ns = math.nan
        self.pending.clear()
        self._samples.clear()


@dataclass(slots=True)
class StreamRequest:
    name: str
    rate_hz: float
    tries: int = 0
    acked: bool | None = None  # None: no answer yet; False: refused
    asked_at: float = -math.inf


@dataclass(slots=True)
class Vehicle:
    sysid: int
    compid: int
    autopilot: str
    mav_type: int
    last_heartbeat: float
    last_message: float
    last_time_s: float = -math.inf  # newest autopilot timestamp seen


class Link:
    """The autopilot link: call :meth:`handle` for every received message and :meth:`poll`
    every loop turn. ``events`` collects what the companion should report (and act on):
    ("vehicle", text), ("reboot", text), ("lost", text), ("regained", text),
    ("rates", text), ("ack", text)."""

    def __init__(
        self,
        backend: Backend,
        cfg: LinkConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.backend = backend
        self.cfg = cfg or LinkConfig()
        self.clock = clock
        self.clock_ns = clock_ns
        self.vehicle: Vehicle | None = None
        self.reference_id: tuple[int, int] | None = (
            (self.cfg.reference_sysid, -1) if self.cfg.reference_sysid is not None else None
        )
        self.rates = RateMeter()
        self.timesync = TimesyncState()
        self.requests: list[StreamRequest] = []
        self._inflight: StreamRequest | None = None
        self.events: list[tuple[str, str]] = []
        self.connected = False
        self.ignored = 0  # messages from unexpected systems
        self.other_autopilots: set[int] = set()  # other vehicles heard (never a reference)
        self.reboots = 0
        self._last_hb_sent = -math.inf
        self._last_ts_sent = -math.inf
        self._last_check = -math.inf
        self._started = self.clock()
        self._imu_fallback = 0  # index into IMU_TYPES being asked for
        self._low: set[str] = set()
        self._src = (self.cfg.source_system or 1, self.cfg.source_component)
        backend.set_source(*self._src)

    # -- identity ----------------------------------------------------------------------------
    @property
    def autopilot(self) -> str | None:
        return self.vehicle.autopilot if self.vehicle else None

    @property
    def source(self) -> tuple[int, int]:
        return self._src

    def _event(self, kind: str, text: str) -> None:
        log.info("%s", text)
        self.events.append((kind, text))

    def pop_events(self) -> list[tuple[str, str]]:
        ev, self.events = self.events, []
        return ev

    # -- receiving ---------------------------------------------------------------------------
    def handle(self, rx: Received) -> str | None:
        """Classify one message: "vehicle" (autopilot data for the pipeline), "reference"
        (the reference barometer), or None (link traffic consumed here, or ignored)."""
        msg = rx.msg
        try:
            kind = msg.get_type()
            sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        except (AttributeError, TypeError):
            self.ignored += 1
            return None
        if kind == "HEARTBEAT":
            return self._heartbeat(rx.t, msg, sysid, compid)
        v = self.vehicle
        if v is not None and sysid == v.sysid and compid == v.compid:
            return self._vehicle_message(rx, kind, msg)
        if kind == "SCALED_PRESSURE" and self._is_reference(sysid, compid):
            self.rates.tick("REFERENCE", rx.t)
            return "reference"
        self.ignored += 1
        return None

    def _is_reference(self, sysid: int, compid: int) -> bool:
        if (sysid, compid) == self._src:
            return False
        if self.vehicle is None:
            return False  # before the autopilot is known its own barometer looks alike
        if self.vehicle is not None and sysid == self.vehicle.sysid:
            return False  # the autopilot's own second barometer is not a ground reference
        if sysid in self.other_autopilots:
            return False  # another vehicle's barometer is not a ground reference
        ref = self.reference_id
        if ref is None:
            self.reference_id = (sysid, compid)
            log.info("reference barometer: system %d component %d", sysid, compid)
            return True
        return ref[0] == sysid and ref[1] in (-1, compid)

    def _heartbeat(self, t: float, msg: Any, sysid: int, compid: int) -> str | None:
        """The vehicle's HEARTBEAT goes on to the pipeline (armed state): "vehicle"."""
        name = served_autopilot(getattr(msg, "autopilot", None))
        v = self.vehicle
        if v is not None and sysid == v.sysid and compid == v.compid:
            v.last_heartbeat = t
            v.last_message = t
            if not self.connected:
                self.connected = True
                self._event("regained", "autopilot link regained")
                self._ask_streams(t)
            return "vehicle"
        if name is not None:
            self.other_autopilots.add(sysid)
        if v is not None or name is None:
            self.ignored += 1
            return None
        want = self.cfg.vehicle_sysid
        if want is not None and sysid != want:
            self.ignored += 1
            return None
        self.vehicle = Vehicle(sysid, compid, name, getattr(msg, "type", 0), t, t)
        self.connected = True
        if self.cfg.source_system is None:
            self._src = (sysid, self.cfg.source_component)
            self.backend.set_source(*self._src)
        self.other_autopilots.discard(sysid)
        self._event("vehicle", f"autopilot {name} system {sysid} component {compid}")
        self._ask_streams(t)
        self.send_heartbeat(t)
        return "vehicle"

    def _vehicle_message(self, rx: Received, kind: str, msg: Any) -> str | None:
        v = self.vehicle
        assert v is not None
        v.last_message = rx.t
        if not self.connected:
            self.connected = True
            self._event("regained", "autopilot link regained")
            self._ask_streams(rx.t)
        if kind == "TIMESYNC":
            self._timesync(rx.t, msg)
            return None
        if kind == "COMMAND_ACK":
            self._ack(msg)
            return None
        self.rates.tick(kind, rx.t)
        tv = vehicle_time_s(msg) if kind in _TIMED else None
        if tv is not None and math.isfinite(tv):
            if tv < v.last_time_s - REBOOT_BACKSTEP_S:
                self._reboot(rx.t, v.last_time_s, tv)
            v.last_time_s = max(v.last_time_s, tv)
        return "vehicle"

    def _reboot(self, t: float, before: float, after: float) -> None:
        self.reboots += 1
        assert self.vehicle is not None
        self.vehicle.last_time_s = -math.inf
        self.timesync.reset()
        self.rates.reset()
        self._imu_fallback = 0
        self._event("reboot", f"autopilot rebooted (clock {before:.1f} s -> {after:.1f} s)")
        self._ask_streams(t)

    # -- TIMESYNC ----------------------------------------------------------------------------
    def _timesync(self, t: float, msg: Any) -> None:
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            if self.cfg.answer_timesync:
                self.backend.send("TIMESYNC", tc1=self.clock_ns(), ts1=ts1)
                self.timesync.answered += 1
            return
        sent = self.timesync.pending.pop(ts1, None)
        if sent is None:
            return  # a reply to someone else's request
        now_ns = self.clock_ns()
        rtt = now_ns - ts1
        if rtt < 0:
            return
        self.timesync.add(tc1 - (ts1 + now_ns) / 2.0, float(rtt))

    def _send_timesync_request(self, t: float) -> None:
        ts1 = self.clock_ns()
        self.timesync.pending[ts1] = t
        if len(self.timesync.pending) > 20:
            for k in sorted(self.timesync.pending)[:-20]:
                del self.timesync.pending[k]
        self.backend.send("TIMESYNC", tc1=0, ts1=ts1)

    # -- streams -----------------------------------------------------------------------------
    def wanted_streams(self) -> list[StreamRequest]:
        c = self.cfg
        imu = IMU_TYPES[self._imu_fallback] if self.autopilot == "ardupilot" else "HIGHRES_IMU"
        return [
            StreamRequest(imu, c.imu_rate_hz),
            StreamRequest("ATTITUDE", c.attitude_rate_hz),
            StreamRequest("SCALED_PRESSURE", c.pressure_rate_hz),
            StreamRequest("LOCAL_POSITION_NED", LOCAL_POSITION_RATE_HZ),
        ]

    def _ask_streams(self, t: float) -> None:
        self.requests = self.wanted_streams()
        self._inflight = None
        self._last_check = t
        self._pump_requests(t)

    def _ask_one(self, t: float, req: StreamRequest) -> None:
        v = self.vehicle
        if v is None:
            return
        interval_us = 1e6 / req.rate_hz if req.rate_hz > 0 else -1.0
        req.tries += 1
        req.asked_at = t
        self._inflight = req
        self.backend.send(
            "COMMAND_LONG",
            target_system=v.sysid,
            target_component=v.compid,
            command=MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation=min(req.tries - 1, 255),
            param1=float(msg_id(req.name)),
            param2=float(interval_us),
            param3=0.0,
            param4=0.0,
            param5=0.0,
            param6=0.0,
            param7=0.0,
        )

    def _pump_requests(self, t: float) -> None:
        cur = self._inflight
        if cur is not None:
            if t - cur.asked_at < ACK_TIMEOUT_S:
                return
            if cur.tries < MAX_TRIES:
                self._ask_one(t, cur)
                return
            log.warning("no COMMAND_ACK for %s after %d tries", cur.name, cur.tries)
            self._inflight = None
        for req in self.requests:
            if req.acked is None and req.tries == 0:
                self._ask_one(t, req)
                return

    def _ack(self, msg: Any) -> None:
        if getattr(msg, "command", None) != MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        cur = self._inflight
        if cur is None:
            return
        result = getattr(msg, "result", -1)
        cur.acked = result == MAV_RESULT_ACCEPTED
        if not cur.acked:
            self._event("ack", f"autopilot refused {cur.name} at {cur.rate_hz:g} Hz "
                               f"(result {result})")
            if (cur.name in IMU_TYPES and self.autopilot == "ardupilot"
                    and self._imu_fallback < len(IMU_TYPES) - 1):
                self._imu_fallback += 1
                cur.name = IMU_TYPES[self._imu_fallback]
                cur.tries, cur.acked = 0, None
                self._event("rates", f"asking for {cur.name} instead")
        self._inflight = None
        self._pump_requests(self.clock())

    def _check_streams(self, t: float) -> None:
        """Ask again for what does not arrive; on ArduPilot fall back from HIGHRES_IMU."""
        if t - self._last_check < REASK_PERIOD_S:
            return
        self._last_check = t
        if self._inflight is not None:
            return
        for req in self.requests:
            if t - req.asked_at < STREAM_CHECK_AFTER_S:
                continue
            if self.rates.rate(req.name, t) > 0.0:
                continue
            if (
                req.name in IMU_TYPES
                and self.autopilot == "ardupilot"
                and self._imu_fallback < len(IMU_TYPES) - 1
                and not any(self.rates.rate(k, t) > 0 for k in IMU_TYPES)
            ):
                self._imu_fallback += 1
                new = IMU_TYPES[self._imu_fallback]
                self._event("rates", f"{req.name} does not arrive: asking for {new}")
                req.name = new
            req.tries, req.acked = 0, None
        self._pump_requests(t)

    def imu_rate(self, now: float | None = None) -> float:
        now = self.clock() if now is None else now
        return max(self.rates.rate(k, now) for k in IMU_TYPES)

    def _check_rates(self, t: float) -> None:
        if self.vehicle is None or not self.connected or t - self._started < 5.0:
            return
        checks = {
            "imu": (self.imu_rate(t), LOW_IMU_RATE_HZ),
            "baro": (self.rates.rate("SCALED_PRESSURE", t), LOW_BARO_RATE_HZ),
        }
        for name, (rate, low) in checks.items():
            if rate < low and name not in self._low:
                self._low.add(name)
                self._event("rates", f"{name} rate low: {rate:.0f} Hz")
            elif rate >= 1.5 * low and name in self._low:
                self._low.discard(name)
                self._event("rates", f"{name} rate back: {rate:.0f} Hz")

    # -- periodic ----------------------------------------------------------------------------
    def send_heartbeat(self, t: float) -> None:
        self._last_hb_sent = t
        self.backend.send(
            "HEARTBEAT",
            type=MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot=MAV_AUTOPILOT_INVALID,
            base_mode=0,
            custom_mode=0,
            system_status=MAV_STATE_ACTIVE,
            mavlink_version=3,
        )

    def send_statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        data = ("hf: " + text).encode("ascii", "replace")[:50]
        self.backend.send("STATUSTEXT", severity=severity, text=data)

    def poll(self, t: float | None = None) -> None:
        """Heartbeat, TIMESYNC requests, stream requests and link-loss checks."""
        t = self.clock() if t is None else t
        period = 1.0 / self.cfg.heartbeat_rate_hz if self.cfg.heartbeat_rate_hz > 0 else math.inf
        if t - self._last_hb_sent >= period:
            self.send_heartbeat(t)
        v = self.vehicle
        if v is None:
            return
        if self.connected and t - v.last_message > self.cfg.link_timeout_s:
            self.connected = False
            self._inflight = None
            self._event("lost", f"autopilot link lost (silent {t - v.last_message:.1f} s)")
            return
        if not self.connected:
            return
        if t - self._last_ts_sent >= TIMESYNC_PERIOD_S:
            self._last_ts_sent = t
            self._send_timesync_request(t)
        self._pump_requests(t)
        self._check_streams(t)
        self._check_rates(t)
