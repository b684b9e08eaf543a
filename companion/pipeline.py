"""The one pipeline: decoded MAVLink messages in arrival order → source selection →
samples → :class:`fusion.estimator.Estimator`. Replay and the live companion both run it.

Usage (both drivers)::

    pipe = Pipeline(app_config.estimator, vehicle_sysid=None, reference_sysid=None,
                    use_reference=True)
    for recv_t, msg in messages:            # msg: pymavlink message or tlog record
        if pipe.feed(recv_t, msg):          # True: the estimator took a new IMU sample
            est = pipe.est                  # est.t, est.height, est.health, ...

``recv_t`` is the receive time in seconds (the tlog timestamp, or ``time.monotonic()``
live). A DataFlash log has no receive clock: it calls the sample-level entry points
(:meth:`Pipeline.imu_sample`, :meth:`baro_sample`, ...) with vehicle times directly.

Selection (all online, so replay does exactly what live would have done):

* **Vehicle**: ``vehicle_sysid`` if configured, else the system (and component) of the
  first IMU message. IMU messages of other systems are ignored and counted.
* **IMU**: the messages of the first ``select_window_s`` (receive time) after the first
  vehicle IMU message are held; then the best IMU stream seen is locked in —
  HIGHRES_IMU > SCALED_IMU > SCALED_IMU2 > SCALED_IMU3 > RAW_IMU — and the held messages
  are processed in order. Only that stream feeds the filter; should it go silent for
  ``failover_s`` while another vehicle IMU stream is alive, the pipeline switches (counted).
* **Barometer**: the vehicle's SCALED_PRESSURE (> 2 > 3 by the same rule). A message
  repeating the previous pressure *and* temperature is no new measurement (ArduPilot
  streams its 10 Hz barometer at 20 Hz): skipped and counted — except from PX4, which
  sends each reading once (``[baro] repeat_is_stale`` turns the check off).
* **Attitude**: ATTITUDE, or ATTITUDE_QUATERNION when that is all there is.
* **Reference barometer**: SCALED_PRESSURE* from another system (``reference_sysid`` if
  configured; the first one heard otherwise; ``use_reference=False`` ignores it). Its time
  is its *arrival* mapped onto the vehicle clock through :class:`companion.clock.ClockMap`
  (fed with the vehicle IMU's (vehicle time, arrival) pairs) — never its own time_boot_ms.
* **Vehicle time** goes through :class:`companion.clock.Timeline`: a reboot or a time jump
  starts a new epoch, so the estimator (and the CSV) see one ascending clock.

Everything skipped is counted in :attr:`Pipeline.counters`; :meth:`summary` gathers the
counters, the selection and the estimator's own statistics for the report.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion import decode
from companion.clock import ClockMap, Timeline
from fusion.samples import Health

log = logging.getLogger(__name__)

IMU_PRIORITY = {name: i for i, name in enumerate(decode.IMU_TYPES)}
BARO_PRIORITY = {name: i for i, name in enumerate(decode.BARO_TYPES)}
ATT_PRIORITY = {"ATTITUDE": 0, "ATTITUDE_QUATERNION": 1}

Key = tuple[str, int, int]  # (message type, sysid, compid)


@dataclass(slots=True)
class StreamInfo:
    """Arrivals of one (type, sysid, compid) stream."""

    count: int = 0
    used: int = 0
    first_recv: float = math.nan
    last_recv: float = math.nan

    def rate_hz(self) -> float:
        span = self.last_recv - self.first_recv
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(slots=True)
class Counters:
    """What the pipeline skipped, and why."""

    other_system_imu: int = 0  # IMU messages from a system that is not the vehicle
    other_imu_stream: int = 0  # vehicle IMU messages of a stream not selected
    imu_not_updated: int = 0  # HIGHRES_IMU whose fields_updated has no accel bits
    imu_rejected: int = 0  # IMU samples the estimator refused (non-finite, backwards)
    other_baro_stream: int = 0
    baro_repeats: int = 0  # identical pressure and temperature repeated
    baro_rejected: int = 0  # samples the estimator did not use (gate, invalid, ...)
    other_attitude_stream: int = 0
    reference_repeats: int = 0
    reference_ignored: int = 0  # other reference systems, or the reference disabled
    reference_before_clock: int = 0  # arrived before the clock map existed
    reference_rejected: int = 0
    reference_revoked: int = 0  # a reference system that turned out to be a vehicle
    time_dropped: int = 0  # samples held/dropped by the timeline (jumps, non-finite)
    gnss_no_fix: int = 0  # GPS_RAW_INT without a 3-D fix
    gnss_rejected: int = 0  # GNSS altitudes the estimator did not use
    imu_switches: int = 0
    baro_switches: int = 0
    attitude_switches: int = 0
    epochs: int = 0  # reboots / time jumps
    undecodable: int = 0  # messages whose fields could not be read
    header_only: int = 0  # the first message of a stream switched to, read header-only
    imu_gaps: int = 0  # consecutive used IMU samples more than gap_s apart
    max_imu_gap_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(slots=True)
class Selection:
    vehicle: tuple[int, int] | None = None  # (sysid, compid)
    imu: Key | None = None
    baro: Key | None = None
    attitude: Key | None = None
    reference: Key | None = None
    autopilot: int | None = None
    vehicle_type: int | None = None
    imu_history: list[tuple[float, str]] = field(default_factory=list)  # (t, type) switches


class Failover:
    """Stay on the selected stream; move to another one only when the selected stream has
    been silent for ``silent_s`` while the other kept arriving (``min_count`` messages
    since the selected stream's last one) — a joint outage (link loss, reboot) is no
    reason to switch."""

    __slots__ = ("_since", "last_current", "min_count", "silent_s")

    def __init__(self, silent_s: float, min_count: int = 5) -> None:
        self.silent_s = silent_s
        self.min_count = min_count
        self.last_current = -math.inf
        self._since: dict[Key, int] = {}

    def heard_current(self, recv_t: float | None) -> None:
        if recv_t is not None:
            self.last_current = recv_t
        if self._since:
            self._since.clear()

    def candidate(self, key: Key, recv_t: float | None) -> bool:
        """Another stream's message arrived: True when it is time to switch to it."""
        if recv_t is None:
            return False
        n = self._since.get(key, 0) + 1
        self._since[key] = n
        return n >= self.min_count and recv_t - self.last_current > self.silent_s


def _make_estimator(config: Any, record: bool) -> Any:
    from fusion.estimator import Estimator

    return Estimator(config, record=record)


class Pipeline:
    """Messages in, estimator fed; see the module docstring."""

    def __init__(
        self,
        config: Any = None,
        *,
        vehicle_sysid: int | None = None,
        reference_sysid: int | None = None,
        use_reference: bool = True,
        record: bool = False,
        estimator: Any = None,
        select_window_s: float = 0.5,
        failover_s: float = 1.0,
        baro_failover_s: float = 2.0,
        gap_s: float = 0.1,
        on_imu: Callable[[Pipeline], None] | None = None,
    ) -> None:
        self.config = config
        self.est = estimator if estimator is not None else _make_estimator(config, record)
        self.vehicle_sysid = vehicle_sysid
        self.reference_sysid = reference_sysid
        self.use_reference = use_reference
        self.select_window_s = select_window_s
        self.failover_s = failover_s
        self.baro_failover_s = baro_failover_s
        self.gap_s = gap_s
        self.on_imu = on_imu
        # a reader that can skip payloads (companion.tlog.TlogReader.set_plan) is told
        # which types the pipeline needs decoded, and which only as arrivals
        self.plan_hook: Callable[[set[str], set[str]], None] | None = None
        self.sel = Selection()
        self.counters = Counters()
        self.streams: dict[Key, StreamInfo] = {}
        self.timeline = Timeline()
        self.clock = ClockMap()
        self.ignored_types = 0
        self.armed: bool | None = None
        self.peer: tuple[float, float, float] | None = None  # (t, height up, vz up)
        self.peer_log: list[tuple[float, float, float]] | None = None  # set to a list to keep
        self.first_recv: float | None = None
        self.last_recv: float | None = None
        self.first_t: float | None = None  # first continuous vehicle time used
        self.last_t: float | None = None
        # selection window
        self._selecting = True
        self._select_deadline: float | None = None
        self._held: list[tuple[float | None, Any]] = []
        self._imu_fo = Failover(failover_s)
        self._baro_fo = Failover(baro_failover_s)
        self._att_fo = Failover(failover_s)
        # state of the streams in use
        self._last_baro: tuple[float, float] | None = None
        self._last_ref: tuple[float, float] | None = None
        self._last_ref_t = -math.inf
        self._other_vehicles: set[int] = set()  # systems that look like autopilots
        self._ref_covered_s = 0.0
        self._ref_timeout_s = self._reference_timeout(config)
        self._imu_decoder: Callable[[Any], Any] | None = None
        self._handlers: dict[str, Callable[[float | None, Any], bool]] = {}
        for name in decode.IMU_TYPES:
            self._handlers[name] = self._on_imu_msg
        for name in decode.BARO_TYPES:
            self._handlers[name] = self._on_baro_msg
        for name in decode.ATTITUDE_TYPES:
            self._handlers[name] = self._on_attitude_msg
        for name in decode.GNSS_TYPES:
            self._handlers[name] = self._on_gnss_msg
        self._handlers["HEARTBEAT"] = self._on_heartbeat
        self._handlers["LOCAL_POSITION_NED"] = self._on_local_position

    @staticmethod
    def _reference_timeout(config: Any) -> float:
        try:
            return float(config.reference.timeout_s)
        except AttributeError:
            return 5.0

    # ------------------------------------------------------------------ public

    @staticmethod
    def wanted_types() -> set[str]:
        """The message types the pipeline reads (for a reader that decodes selectively)."""
        return set(decode.ALL_TYPES)

    def feed(self, recv_t: float | None, msg: Any) -> bool:
        """One message as it arrived. True when the estimator used a new IMU sample."""
        try:
            name = msg.get_type()
        except AttributeError:
            self.counters.undecodable += 1
            return False
        handler = self._handlers.get(name)
        if handler is None:
            self.ignored_types += 1
            return False
        if recv_t is not None:
            if self.first_recv is None:
                self.first_recv = recv_t
            self.last_recv = recv_t
        if self._selecting:
            return self._hold(recv_t, msg, name)
        try:
            return handler(recv_t, msg)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.counters.undecodable += 1
            return False

    def decode_plan(self) -> tuple[set[str], set[str]]:
        """(types needed with their fields, types needed only as arrivals): once the IMU
        and attitude streams are chosen, the others only count and wait for a failover."""
        full = self.wanted_types()
        header: set[str] = set()
        if self.sel.imu is not None and not self._selecting:
            header |= {n for n in decode.IMU_TYPES if n != self.sel.imu[0]}
            if self.sel.attitude is not None:
                header |= {n for n in decode.ATTITUDE_TYPES if n != self.sel.attitude[0]}
        return full - header, header

    def _update_plan(self) -> None:
        if self.plan_hook is not None:
            self.plan_hook(*self.decode_plan())

    def flush(self) -> None:
        """End of input: decide the selection and process what was held (a log shorter
        than the selection window)."""
        if self._selecting:
            self._decide()

    # ------------------------------------------------------------------ selection

    def _repeats_are_stale(self) -> bool:
        """ArduPilot streams its 10 Hz barometer at 20 Hz, repeating each reading; PX4 sends
        each reading once, so a repeated value there is a real (quantised) reading."""
        if self.config is not None and not self.config.baro.repeat_is_stale:
            return False
        return self.sel.autopilot != decode.MAV_AUTOPILOT_PX4

    def _stream(self, key: Key, recv_t: float | None) -> StreamInfo:
        """Count one arrival (``recv_t``: receive time, or vehicle time without one)."""
        s = self.streams.get(key)
        if s is None:
            s = self.streams[key] = StreamInfo()
            if recv_t is not None:
                s.first_recv = recv_t
        s.count += 1
        if recv_t is not None:
            s.last_recv = recv_t
        return s

    def _hold(self, recv_t: float | None, msg: Any, name: str) -> bool:
        """Selection window: keep messages until the best IMU stream is known."""
        self._held.append((recv_t, msg))
        if name in IMU_PRIORITY:
            sysid = msg.get_srcSystem()
            if self.sel.vehicle is None and (self.vehicle_sysid is None
                                             or sysid == self.vehicle_sysid):
                self.sel.vehicle = (sysid, msg.get_srcComponent())
                log.info("vehicle: system %d component %d", *self.sel.vehicle)
            if self.sel.vehicle is not None and self._select_deadline is None:
                self._select_deadline = (recv_t if recv_t is not None else 0.0) \
                    + self.select_window_s
        deadline = self._select_deadline
        if deadline is not None and ((recv_t is not None and recv_t >= deadline)
                                     or len(self._held) >= 20000):
            return self._decide()
        if len(self._held) >= 200000:  # a log with no usable IMU at all: stop holding
            self._decide()
        return False

    def _decide(self) -> bool:
        self._selecting = False
        vehicle = self.sel.vehicle
        best: tuple[int, Key] | None = None
        att: dict[Key, int] = {}
        baro: tuple[int, Key] | None = None
        for _, msg in self._held:
            name = msg.get_type()
            key = (name, msg.get_srcSystem(), msg.get_srcComponent())
            if vehicle is None or key[1] != vehicle[0]:
                continue
            if name in IMU_PRIORITY and key[2] == vehicle[1]:
                cand = (IMU_PRIORITY[name], key)
                if best is None or cand < best:
                    best = cand
            elif name in BARO_PRIORITY:
                cand = (BARO_PRIORITY[name] + (0 if key[2] == vehicle[1] else 10), key)
                if baro is None or cand < baro:
                    baro = cand
            elif name in ATT_PRIORITY:
                att[key] = att.get(key, 0) + 1
        if best is not None:
            self._select_imu(best[1], None)
        if baro is not None:
            self.sel.baro = baro[1]
            log.info("barometer: %s", baro[1][0])
        if att:
            self.sel.attitude = min(att, key=lambda k: (ATT_PRIORITY[k[0]], -att[k]))
        held, self._held = self._held, []
        self._update_plan()
        # the chosen streams count as heard at the window's start (no instant failover)
        t_first = (self._select_deadline - self.select_window_s
                   if self._select_deadline is not None else None)
        if held and held[-1][0] is not None:
            t_first = held[-1][0] if t_first is None else t_first
        if t_first is not None:
            for fo in (self._imu_fo, self._baro_fo, self._att_fo):
                fo.heard_current(t_first)
        used = False
        for recv_t, msg in held:
            handler = self._handlers[msg.get_type()]
            try:
                used = handler(recv_t, msg) or used
            except (AttributeError, TypeError, ValueError, OverflowError):
                self.counters.undecodable += 1
        return used

    def _select_imu(self, key: Key, t: float | None) -> None:
        if self.sel.imu is not None:
            self.counters.imu_switches += 1
            log.warning("IMU stream %s silent: switching to %s", self.sel.imu[0], key[0])
        else:
            log.info("IMU: %s (system %d component %d)", *key)
        self.sel.imu = key
        self._imu_decoder = decode.IMU_DECODERS[key[0]]
        self.sel.imu_history.append((t if t is not None else math.nan, key[0]))
        if not self._selecting:
            self._update_plan()

    # ------------------------------------------------------------------ handlers

    def _is_vehicle(self, sysid: int) -> bool:
        v = self.sel.vehicle
        return v is not None and sysid == v[0]

    def _on_imu_msg(self, recv_t: float | None, msg: Any) -> bool:
        name = msg.get_type()
        key = (name, msg.get_srcSystem(), msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        sel = self.sel
        if key != sel.imu:
            if sel.vehicle is None and (self.vehicle_sysid is None
                                        or key[1] == self.vehicle_sysid):
                sel.vehicle = (key[1], key[2])
            if sel.vehicle is None or key[1] != sel.vehicle[0] or key[2] != sel.vehicle[1]:
                self.counters.other_system_imu += 1
                if sel.vehicle is not None and key[1] != sel.vehicle[0]:
                    self._vehicle_like(key[1])
                return False
            if sel.imu is None or self._imu_fo.candidate(key, recv_t):
                self._select_imu(key, self.last_t)
                self._imu_fo.heard_current(recv_t)
                if getattr(msg, "_HEADER_ONLY", False):
                    self.counters.header_only += 1
                    return False
            else:
                self.counters.other_imu_stream += 1
                return False
        else:
            self._imu_fo.heard_current(recv_t)
        s = self._imu_decoder(msg)  # type: ignore[misc]
        if s is None:
            self.counters.imu_not_updated += 1
            return False
        t = self.timeline.map(s[0], recv_t, drive=True)
        if t is None:
            self.counters.time_dropped += 1
            return False
        if self.timeline.stats.epochs != self.counters.epochs:
            self.counters.epochs = self.timeline.stats.epochs
            self.clock.reset()
            self._last_baro = None
            log.warning("vehicle clock jumped (reboot?): new epoch %d", self.counters.epochs)
        if recv_t is not None:
            self.clock.update(t, recv_t)
        if not self.est.imu(t, s[1], s[2], s[3], s[4], s[5], s[6]):
            self.counters.imu_rejected += 1
            return False
        self._imu_used(stream, t)
        return True

    def _imu_used(self, stream: StreamInfo, t: float) -> None:
        """Bookkeeping after an IMU sample was fed: gaps, reference coverage, the hook."""
        stream.used += 1
        last_t = self.last_t
        if last_t is None:
            self.first_t = t
        else:
            dt = t - last_t
            if dt > self.gap_s:
                self.counters.imu_gaps += 1
                if dt > self.counters.max_imu_gap_s:
                    self.counters.max_imu_gap_s = dt
            if t - self._last_ref_t <= self._ref_timeout_s and dt > 0:
                self._ref_covered_s += min(dt, self._ref_timeout_s)
        self.last_t = t
        if self.on_imu is not None:
            self.on_imu(self)

    def _on_baro_msg(self, recv_t: float | None, msg: Any) -> bool:
        name = msg.get_type()
        sysid = msg.get_srcSystem()
        key = (name, sysid, msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if self._is_vehicle(sysid):
            sel = self.sel
            if key != sel.baro:
                cur = sel.baro
                if cur is None or self._baro_fo.candidate(key, recv_t):
                    self._baro_fo.heard_current(recv_t)
                    if cur is not None:
                        self.counters.baro_switches += 1
                    sel.baro = key
                    self._last_baro = None
                    log.info("barometer: %s", name)
                else:
                    self.counters.other_baro_stream += 1
                    return False
            else:
                self._baro_fo.heard_current(recv_t)
            t_raw, p, temp = decode.baro_scaled_pressure(msg)
            if self._last_baro == (p, temp) and self._repeats_are_stale():
                self.counters.baro_repeats += 1
                return False
            self._last_baro = (p, temp)
            t = self.timeline.map(t_raw, recv_t, drive=False)
            if t is None:
                self.counters.time_dropped += 1
                return False
            if self.est.baro(t, p, temp):
                stream.used += 1
            else:
                self.counters.baro_rejected += 1
            return False
        return self._on_reference(recv_t, msg, key, stream)

    def _on_reference(self, recv_t: float | None, msg: Any, key: Key,
                      stream: StreamInfo) -> bool:
        if not self.use_reference or (self.reference_sysid is not None
                                      and key[1] != self.reference_sysid):
            self.counters.reference_ignored += 1
            return False
        sel = self.sel
        if key[1] in self._other_vehicles and self.reference_sysid is None:
            # another autopilot's barometer flies too: not a ground reference
            self.counters.reference_ignored += 1
            return False
        if sel.reference is None:
            if self.sel.vehicle is None and self.vehicle_sysid is None:
                # no vehicle yet: cannot tell a reference from the vehicle's own barometer
                self.counters.reference_ignored += 1
                return False
            sel.reference = key
            log.info("reference barometer: %s from system %d component %d", *key)
        elif key != sel.reference:
            self.counters.reference_ignored += 1
            return False
        _, p, temp = decode.baro_scaled_pressure(msg)
        if self._last_ref == (p, temp):
            self.counters.reference_repeats += 1
            return False
        self._last_ref = (p, temp)
        if recv_t is None:
            self.counters.reference_ignored += 1
            return False
        t = self.clock.to_vehicle(recv_t)
        if t is None:
            self.counters.reference_before_clock += 1
            return False
        return self.reference_sample(t, p, temp, stream)

    def _vehicle_like(self, sysid: int) -> None:
        """Another system shows itself as a vehicle (IMU data, an autopilot HEARTBEAT): its
        barometer is no ground reference; one already taken from it is dropped."""
        if sysid in self._other_vehicles:
            return
        self._other_vehicles.add(sysid)
        ref = self.sel.reference
        if ref is not None and ref[1] == sysid and self.reference_sysid is None:
            log.warning("system %d sends IMU/autopilot data: not a ground reference", sysid)
            self.sel.reference = None
            self._last_ref = None
            self.counters.reference_revoked += 1

    def _on_attitude_msg(self, recv_t: float | None, msg: Any) -> bool:
        name = msg.get_type()
        sysid = msg.get_srcSystem()
        key = (name, sysid, msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if not self._is_vehicle(sysid):
            return False
        sel = self.sel
        if key != sel.attitude:
            cur = sel.attitude
            if cur is None or self._att_fo.candidate(key, recv_t):
                self._att_fo.heard_current(recv_t)
                if cur is not None:
                    self.counters.attitude_switches += 1
                sel.attitude = key
                self._update_plan()
                if getattr(msg, "_HEADER_ONLY", False):
                    self.counters.header_only += 1
                    return False
            else:
                self.counters.other_attitude_stream += 1
                return False
        else:
            self._att_fo.heard_current(recv_t)
        if name == "ATTITUDE":
            t_raw, roll, pitch, yaw = decode.attitude_euler(msg)
            t = self.timeline.map(t_raw, recv_t, drive=False)
            if t is None:
                self.counters.time_dropped += 1
                return False
            if self.est.attitude(t, roll, pitch, yaw):
                stream.used += 1
        else:
            t_raw, w, x, y, z = decode.attitude_quaternion(msg)
            t = self.timeline.map(t_raw, recv_t, drive=False)
            if t is None:
                self.counters.time_dropped += 1
                return False
            if self.est.attitude_quaternion(t, w, x, y, z):
                stream.used += 1
        return False

    def _on_gnss_msg(self, recv_t: float | None, msg: Any) -> bool:
        """GPS_RAW_INT of the vehicle: its fix time on the vehicle clock (or, when the
        receiver stamps in another clock, its arrival mapped onto it)."""
        sysid = msg.get_srcSystem()
        stream = self._stream((msg.get_type(), sysid, msg.get_srcComponent()), recv_t)
        if not self._is_vehicle(sysid):
            return False
        s = decode.gnss_raw_int(msg)
        if s is None:
            self.counters.gnss_no_fix += 1
            return False
        t = self.timeline.map(s[0], recv_t, drive=False)
        if t is None and recv_t is not None:
            t = self.clock.to_vehicle(recv_t)
        if t is None:
            self.counters.time_dropped += 1
            return False
        return self._feed_gnss(t, s[1], s[2], stream)

    def _feed_gnss(self, t: float, alt_m: float, vacc_m: float | None,
                   stream: StreamInfo) -> bool:
        if self.est.gnss(t, alt_m, vacc_m):
            stream.used += 1
            return True
        self.counters.gnss_rejected += 1
        return False

    def _on_heartbeat(self, recv_t: float | None, msg: Any) -> bool:
        sysid = msg.get_srcSystem()
        key = ("HEARTBEAT", sysid, msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if not decode.is_autopilot_heartbeat(msg):
            return False
        if self.sel.vehicle is None:
            if self.vehicle_sysid is not None and sysid != self.vehicle_sysid:
                self._vehicle_like(sysid)
                return False
        elif sysid != self.sel.vehicle[0]:
            self._vehicle_like(sysid)
            return False
        armed, autopilot, vtype = decode.heartbeat(msg)
        stream.used += 1
        self.sel.autopilot, self.sel.vehicle_type = autopilot, vtype
        if armed != self.armed:
            self.armed = armed
            t = self.last_t if self.last_t is not None else 0.0
            self.est.set_armed(t, armed)
        return False

    def _on_local_position(self, recv_t: float | None, msg: Any) -> bool:
        sysid = msg.get_srcSystem()
        stream = self._stream(("LOCAL_POSITION_NED", sysid, msg.get_srcComponent()), recv_t)
        if not self._is_vehicle(sysid):
            return False
        t_raw, h, vz = decode.local_position_up(msg)
        t = self.timeline.map(t_raw, recv_t, drive=False)
        if t is None:
            return False
        stream.used += 1
        self.peer = (t, h, vz)
        if self.peer_log is not None:
            self.peer_log.append(self.peer)
        return False

    # ------------------------------------------------------------------ sample level

    def imu_sample(self, t_raw: float, ax: float, ay: float, az: float,
                   gx: float = 0.0, gy: float = 0.0, gz: float = 0.0,
                   source: str = "IMU") -> bool:
        """An IMU sample already in SI units on the vehicle clock (DataFlash logs)."""
        self._selecting = False
        if self.sel.imu is None:
            self.sel.imu = (source, 0, 0)
            self.sel.imu_history.append((t_raw, source))
        key = self.sel.imu
        stream = self._stream(key, t_raw)
        t = self.timeline.map(t_raw, None, drive=True)
        if t is None:
            self.counters.time_dropped += 1
            return False
        if not self.est.imu(t, ax, ay, az, gx, gy, gz):
            self.counters.imu_rejected += 1
            return False
        self._imu_used(stream, t)
        return True

    def baro_sample(self, t_raw: float, pressure_pa: float, temperature_c: float | None,
                    source: str = "BARO") -> bool:
        """A barometer sample from a DataFlash log (one record per new reading: a repeated
        value there is a real, quantised reading)."""
        key = (source, 0, 0)
        if self.sel.baro is None:
            self.sel.baro = key
        stream = self._stream(key, t_raw)
        self._last_baro = (pressure_pa, temperature_c)
        t = self.timeline.map(t_raw, None, drive=False)
        if t is None:
            self.counters.time_dropped += 1
            return False
        if self.est.baro(t, pressure_pa, temperature_c):
            stream.used += 1
            return True
        self.counters.baro_rejected += 1
        return False

    def attitude_sample(self, t_raw: float, roll: float, pitch: float, yaw: float = 0.0,
                        source: str = "ATT") -> bool:
        key = (source, 0, 0)
        if self.sel.attitude is None:
            self.sel.attitude = key
        stream = self._stream(key, t_raw)
        t = self.timeline.map(t_raw, None, drive=False)
        if t is None:
            self.counters.time_dropped += 1
            return False
        if self.est.attitude(t, roll, pitch, yaw):
            stream.used += 1
            return True
        return False

    def gnss_sample(self, t_raw: float, alt_m: float, vacc_m: float | None,
                    source: str = "GPS") -> bool:
        """A GNSS altitude (m) and vertical accuracy (m, None: unknown) from a DataFlash
        log, on its boot clock."""
        stream = self._stream((source, 0, 0), t_raw)
        t = self.timeline.map(t_raw, None, drive=False)
        if t is None:
            self.counters.time_dropped += 1
            return False
        return self._feed_gnss(t, alt_m, vacc_m, stream)

    def armed_sample(self, armed: bool) -> None:
        """Arming state from a source without HEARTBEATs (DataFlash EV messages)."""
        if armed != self.armed:
            self.armed = armed
            self.est.set_armed(self.last_t if self.last_t is not None else 0.0, armed)

    def reference_sample(self, t: float, pressure_pa: float, temperature_c: float | None,
                         stream: StreamInfo | None = None) -> bool:
        """A reference pressure whose time is already on the (continuous) vehicle clock."""
        if self.est.reference(t, pressure_pa, temperature_c):
            if stream is not None:
                stream.used += 1
            self._last_ref_t = t
            return True
        self.counters.reference_rejected += 1
        return False

    # ------------------------------------------------------------------ summary

    @property
    def duration_s(self) -> float:
        if self.first_t is None or self.last_t is None:
            return 0.0
        return self.last_t - self.first_t

    @property
    def reference_coverage(self) -> float:
        """Share of the IMU time span during which a fresh reference was in use."""
        d = self.duration_s
        return min(1.0, self._ref_covered_s / d) if d > 0 else 0.0

    def health_at_receive(self, now: float) -> Health:
        """The estimator's health as of ``now`` on the receive clock: time-outs count from
        the newest sample or from ``now`` mapped onto the vehicle clock, whichever is later."""
        est = self.est
        v = self.clock.to_vehicle(now)
        t = est.t if v is None else max(est.t, v)
        return est.health_at(t) if math.isfinite(t) else Health.NONE

    def why_silent(self, now: float) -> str | None:
        """None when the estimate may go to an autopilot at ``now`` (receive clock), else
        why not: the one rule the live companion and the library API share — never an
        uninitialised, unconverged, timed-out or non-finite height, never one without a
        clock to stamp it with."""
        h = self.health_at_receive(now)
        if not h & Health.INITIALISED:
            return "not initialised (no barometer yet)"
        for flag, text in ((Health.IMU_TIMEOUT, "IMU timeout"),
                           (Health.BARO_TIMEOUT, "barometer timeout"),
                           (Health.BARO_REJECTED_TOO_LONG, "barometer rejected too long")):
            if h & flag:
                return text
        est = self.est
        if not h & Health.CONVERGED:
            return f"not converged (sigma {est.height_std:.2f} m)"
        if not h.healthy:
            return "unhealthy"
        if not (math.isfinite(est.height) and math.isfinite(est.height_std)):
            return "estimate not finite"
        if self.clock.to_receive(est.t) is None:
            return "no clock map yet"
        return None

    def summary(self) -> dict[str, Any]:
        """Everything the report prints (plain data, JSON-friendly)."""
        est = self.est
        sel = self.sel
        streams = []
        for key, s in sorted(self.streams.items(), key=lambda kv: (-kv[1].count, kv[0])):
            streams.append({"type": key[0], "sysid": key[1], "compid": key[2],
                            "count": s.count, "used": s.used, "rate_hz": s.rate_hz()})
        try:
            est_stats = est.stats.as_dict()
        except AttributeError:
            est_stats = {}
        recv_span = (self.last_recv - self.first_recv) if (
            self.first_recv is not None and self.last_recv is not None) else 0.0
        return {
            "duration_s": self.duration_s,
            "receive_span_s": recv_span,
            "vehicle": sel.vehicle,
            "autopilot": decode.autopilot_name(sel.autopilot),
            "imu": sel.imu[0] if sel.imu else None,
            "imu_history": sel.imu_history,
            "baro": sel.baro[0] if sel.baro else None,
            "attitude": sel.attitude[0] if sel.attitude else None,
            "reference": (f"{sel.reference[0]} sys {sel.reference[1]}"
                          if sel.reference else None),
            "reference_enabled": self.use_reference,
            "reference_coverage": self.reference_coverage,
            "clock_skew": self.clock.skew,
            "clock": {"samples": self.clock.stats.samples,
                      "outliers": self.clock.stats.outliers,
                      "resets": self.clock.stats.resets},
            "streams": streams,
            "counters": self.counters.as_dict(),
            "timeline_dropped": self.timeline.stats.dropped,
            "ignored_types": self.ignored_types,
            "estimator": est_stats,
            "accel_bias_mps2": _finite_or_nan(getattr(est, "accel_bias", math.nan)),
            "baro_bias_m": _finite_or_nan(getattr(est, "baro_bias", math.nan)),
        }


def _finite_or_nan(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v
