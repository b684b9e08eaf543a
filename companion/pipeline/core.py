"""The Pipeline: decoded messages in arrival order → selection → samples → the estimator.

Replay, the live companion and the library API all run it; only the driver differs::

    pipe = Pipeline(app_config.estimator)
    for recv_t, msg in messages:            # msg: pymavlink message or tlog record
        if pipe.feed(recv_t, msg):          # True: the estimator took a new IMU sample
            est = pipe.est                  # est.t, est.height, est.health, ...
    pipe.end_of_input()                     # a log shorter than the selection window

``recv_t`` is the receive time in seconds (the tlog timestamp, or ``time.monotonic()``
live). A DataFlash log has no receive clock: its reader calls the sample-level entry points
(:meth:`Pipeline.imu_sample`, :meth:`baro_sample`, ...) with vehicle times directly.

Who is the vehicle and who is the reference is :class:`~companion.pipeline.authority.Identity`'s
answer, what time it is on the vehicle :class:`~companion.pipeline.authority.VehicleClock`'s
(reboots and jumps become epochs of one continuous, monotonic clock; a reference's time is
its *arrival* mapped onto that clock, never its own time_boot_ms). Which stream feeds the
filter is a :class:`~companion.pipeline.select.StreamSelector`'s, one per kind:

* **IMU**: the messages of the first ``select_window_s`` (receive time) after the first
  vehicle IMU message are held; then the best IMU stream seen is locked in —
  HIGHRES_IMU > SCALED_IMU > SCALED_IMU2 > SCALED_IMU3 > RAW_IMU — and the held messages
  are processed in order. Should it go silent for ``failover_s`` while another vehicle IMU
  stream is alive, the pipeline switches (counted).
* **Barometer**: the vehicle's SCALED_PRESSURE (> 2 > 3 by the same rule). A message
  repeating the previous pressure *and* temperature is no new measurement (ArduPilot
  streams its 10 Hz barometer at 20 Hz): skipped and counted — except from PX4, which
  sends each reading once (``[baro] repeat_is_stale`` turns the check off).
* **Attitude**: ATTITUDE, or ATTITUDE_QUATERNION when that is all there is.

Everything skipped is counted in :attr:`Pipeline.counters`; :meth:`summary` gathers the
counters, the selection and the estimator's own statistics for the report.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from companion import decode, mavlink
from companion.mavlink import Message
from companion.pipeline.authority import Epoch, Identity, RoleLimits, VehicleClock
from companion.pipeline.select import (
    CURRENT,
    GAP_MIN_S,
    OTHER,
    SWITCHED,
    Key,
    SelectionWindow,
    StreamInfo,
    StreamSelector,
)
from companion.pipeline.summary import Counters, summarize
from fusion.config import EstimatorConfig
from fusion.estimator import Estimator
from fusion.samples import Health

log = logging.getLogger(__name__)

# a reference arriving further than this from the vehicle's newest IMU time (vehicle clock)
# cannot be placed on it: its receive time is wrong, or the vehicle fell silent
REFERENCE_TIME_TOL_S = 10.0


@dataclass(slots=True, frozen=True)
class Selection:
    """What the pipeline uses: the vehicle, its streams, the reference (a snapshot)."""

    vehicle: tuple[int, int] | None = None  # (sysid, compid)
    imu: Key | None = None
    baro: Key | None = None
    attitude: Key | None = None
    reference: Key | None = None
    autopilot: int | None = None
    vehicle_type: int | None = None
    imu_history: list[tuple[float, str]] = field(default_factory=list)  # (t, type) choices


class Pipeline:
    """Messages in, estimator fed; see the module docstring.

    ``identity``: the :class:`Identity` to ask (a live companion shares the link's); when
    None, one is made from ``vehicle_sysid``, ``reference_sysid``, ``use_reference`` and
    ``auto_reference`` (a log's first other barometer is the reference unless one is
    named: replay's policy; the live companion names its reference or has none).
    ``on_imu(pipeline)`` is called after every IMU sample the estimator used.
    """

    def __init__(
        self,
        config: EstimatorConfig | None = None,
        *,
        vehicle_sysid: int | None = None,
        reference_sysid: int | None = None,
        use_reference: bool = True,
        auto_reference: bool = True,
        record: bool = False,
        estimator: Estimator | None = None,
        identity: Identity | None = None,
        select_window_s: float = 0.5,
        failover_s: float = 1.0,
        baro_failover_s: float = 2.0,
        gap_s: float = 0.1,
        on_imu: Callable[[Pipeline], None] | None = None,
    ) -> None:
        self.config = config if config is not None else EstimatorConfig()
        self._record = record
        self.est = estimator if estimator is not None else Estimator(self.config, record=record)
        # a log's reference is checked for its role, used without probation
        self.identity = identity if identity is not None else Identity(
            vehicle_sysid, reference_sysid, use_reference, auto_reference=auto_reference,
            limits=RoleLimits(reference_probation_s=0.0))
        self.identity.listeners.append(self._on_vehicle_change)
        self._select_window_s = select_window_s
        self.clock = VehicleClock()
        self.clock.listeners.append(self._on_epoch)
        self.imu = StreamSelector("IMU", mavlink.IMU_TYPES, failover_s)
        self.baro = StreamSelector("barometer", mavlink.BARO_TYPES, baro_failover_s)
        self.attitude = StreamSelector("attitude", mavlink.ATTITUDE_TYPES, failover_s)
        self.gap_s = gap_s
        self.on_imu = on_imu
        # a reader that can skip payloads (companion.io.tlog.TlogReader.set_plan) is told
        # which types the pipeline needs decoded, and which only as arrivals
        self.plan_hook: Callable[[set[str], set[str]], None] | None = None
        self.counters = Counters()
        self.streams: dict[Key, StreamInfo] = {}
        self.imu_history: list[tuple[float, str]] = []  # (vehicle time, type) per choice
        self.ignored_types = 0
        self.armed: bool | None = None
        # what the vehicle reports of itself (its own estimate, for the output gate)
        self.peer: tuple[float, float, float] | None = None  # (t, height up, vz up)
        self.vehicle_xy: tuple[float, float] | None = None  # LOCAL_POSITION_NED x, y
        self.vehicle_attitude: tuple[float, float, float] | None = None  # ATTITUDE, rad
        self.peer_log: list[tuple[float, float, float]] | None = None  # set to a list to keep
        self.gnss_log: list[tuple[float, float]] | None = None  # GNSS altitudes, to keep
        self.first_recv: float | None = None
        self.last_recv: float | None = None
        self.first_t: float | None = None  # first continuous vehicle time used
        self.last_t: float | None = None
        self._window = SelectionWindow(select_window_s)
        # state of the streams in use
        self._last_baro: tuple[float, float] | None = None
        self._last_ref: tuple[Key, float, float] | None = None
        self._last_ref_t = -math.inf
        self._ref_covered_s = 0.0
        self._ref_timeout_s = self.config.reference.timeout_s
        self._imu_decoder: Callable[[Message], decode.ImuTuple | None] = decode.imu_highres
        self._imu_boot_ms = False  # the IMU's time is a time_boot_ms (else a time_usec)
        self._handlers: dict[str, Callable[[float | None, Message], bool]] = {}
        for name in mavlink.IMU_TYPES:
            self._handlers[name] = self._on_imu_msg
        for name in mavlink.BARO_TYPES:
            self._handlers[name] = self._on_baro_msg
        for name in mavlink.ATTITUDE_TYPES:
            self._handlers[name] = self._on_attitude_msg
        for name in mavlink.GNSS_TYPES:
            self._handlers[name] = self._on_gnss_msg
        self._handlers["HEARTBEAT"] = self._on_heartbeat
        self._handlers["LOCAL_POSITION_NED"] = self._on_local_position

    # ------------------------------------------------------------------ public

    @staticmethod
    def wanted_types() -> set[str]:
        """The message types the pipeline reads (for a reader that decodes selectively)."""
        return set(mavlink.READ_TYPES)

    @property
    def sel(self) -> Selection:
        """The current selection (a snapshot)."""
        ident = self.identity
        return Selection(ident.vehicle, self.imu.current, self.baro.current,
                         self.attitude.current, ident.reference if ident.use_reference else None,
                         ident.autopilot, ident.vehicle_type, list(self.imu_history))

    def feed(self, recv_t: float | None, msg: Message) -> bool:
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
        if self._window.open:
            return self._hold(recv_t, msg, name)
        try:
            return handler(recv_t, msg)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.counters.undecodable += 1
            return False

    def feed_records(self, records: Iterable[Any], stamp: Any = None) -> None:
        """Records of the project's reader (:mod:`companion.io.frames`: tuples with the
        receive time last), in order: what ``feed(rec[-1], rec)`` does for each — the
        reference, tested equal — with the dispatch's per-message work taken out of the
        loop (a replay's hot path). ``stamp``: an object whose ``recv_t`` is set to each
        record's receive time before it is fed (the track recorder), or None."""
        handlers = self._handlers
        counters = self.counters
        for rec in records:
            t = rec[-1]
            if stamp is not None:
                stamp.recv_t = t
            name = rec._NAME
            handler = handlers.get(name)
            if handler is None:
                self.ignored_types += 1
                continue
            if self.first_recv is None:
                self.first_recv = t
            self.last_recv = t
            if self._window.open:
                self._hold(t, rec, name)
                continue
            try:
                handler(t, rec)
            except (AttributeError, TypeError, ValueError, OverflowError):
                counters.undecodable += 1

    def feed_reference_link(self, recv_t: float, msg: Message, name: str | None = None
                            ) -> bool:
        """A message from a link that carries only the reference barometer (``--reference
        URL``, a CAN bus): the first system's SCALED_PRESSURE there is the reference
        (``name``: what it is, for a person)."""
        try:
            if msg.get_type() not in mavlink.BARO_TYPES:
                self.ignored_types += 1
                return False
            key = self.identity.reference_link(msg.get_srcSystem(), msg.get_srcComponent(), name)
            if key is None:
                self.counters.reference_ignored += 1
                return False
            return self._on_reference(recv_t, msg, key, self._stream(key, recv_t))
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.counters.undecodable += 1
            return False

    def end_of_input(self) -> None:
        """No more messages: decide the selection and process what was held (a log shorter
        than the selection window)."""
        if self._window.open:
            self._decide()

    def decode_plan(self) -> tuple[set[str], set[str]]:
        """(types needed with their fields, types needed only as arrivals): once the IMU
        and attitude streams are chosen, the others only count and wait for a failover."""
        full = self.wanted_types()
        header: set[str] = set()
        imu, att = self.imu.current, self.attitude.current
        if imu is not None and not self._window.open:
            header |= {n for n in mavlink.IMU_TYPES if n != imu[0]}
            if att is not None:
                header |= {n for n in mavlink.ATTITUDE_TYPES if n != att[0]}
        return full - header, header

    def _update_plan(self) -> None:
        if self.plan_hook is not None:
            self.plan_hook(*self.decode_plan())

    # ------------------------------------------------------------------ selection

    def _repeats_are_stale(self) -> bool:
        """ArduPilot streams its 10 Hz barometer at 20 Hz, repeating each reading; PX4 sends
        each reading once, so a repeated value there is a real (quantised) reading."""
        if not self.config.baro.repeat_is_stale:
            return False
        return self.identity.autopilot != mavlink.MAV_AUTOPILOT_PX4

    def _stream(self, key: Key, recv_t: float | None) -> StreamInfo:
        """Count one arrival (``recv_t``: receive time, or vehicle time without one)."""
        s = self.streams.get(key)
        if s is None:
            s = self.streams[key] = StreamInfo()
            if recv_t is not None:
                s.first_recv = recv_t
        s.count += 1
        if recv_t is not None:
            if recv_t - s.last_recv > GAP_MIN_S:  # NaN before the first: False
                s.silence(recv_t, recv_t - s.last_recv)
            s.last_recv = recv_t
        return s

    def _hold(self, recv_t: float | None, msg: Message, name: str) -> bool:
        """Selection window: keep messages until the best IMU stream is known."""
        ident = self.identity
        if name in mavlink.IMU_TYPES:
            if ident.vehicle is None:
                ident.imu(msg.get_srcSystem(), msg.get_srcComponent())
            if ident.vehicle is not None:
                self._window.start(recv_t)
        return self._decide() if self._window.hold(recv_t, msg) else False

    def _decide(self) -> bool:
        """End of the window: the first choice of each stream, then the held messages."""
        vehicle = self.identity.vehicle
        counts, started, held = self._window.close(vehicle)
        # the chosen streams count as heard at the window's start (no instant failover)
        compid = vehicle[1] if vehicle is not None else None
        imu = self.imu.choose(counts["imu"], compid, started)
        if imu is not None:
            self._imu_chosen(imu, math.nan)
        self.baro.choose(counts["baro"], compid, started)
        self.attitude.choose(counts["attitude"], compid, started)
        self._update_plan()
        used = False
        for recv_t, msg in held:
            handler = self._handlers[msg.get_type()]
            try:
                used = handler(recv_t, msg) or used
            except (AttributeError, TypeError, ValueError, OverflowError):
                self.counters.undecodable += 1
        return used

    def _imu_chosen(self, key: Key, t: float) -> None:
        self._imu_decoder = decode.IMU_DECODERS[key[0]]
        self._imu_boot_ms = key[0] in mavlink.IMU_TIME_BOOT_MS
        self.imu_history.append((t, key[0]))
        if not self._window.open:
            self._update_plan()

    def _on_vehicle_change(self, new: tuple[int, int], old: tuple[int, int] | None) -> None:
        """Another system became the vehicle (the old one fell silent): everything learnt
        of the old one is forgotten — streams, clock, estimator."""
        if old is None:
            return
        self.est = Estimator(self.config, record=self._record)
        self.imu = StreamSelector("IMU", mavlink.IMU_TYPES, self.imu.silent_s)
        self.baro = StreamSelector("barometer", mavlink.BARO_TYPES, self.baro.silent_s)
        self.attitude = StreamSelector("attitude", mavlink.ATTITUDE_TYPES, self.attitude.silent_s)
        self._window = SelectionWindow(self._select_window_s)
        self._last_baro = None
        self._last_ref = None
        self.last_t = None
        self.peer = None
        self.armed = None
        self.counters.vehicle_changes += 1
        self.clock.restart("vehicle changed")

    def _on_epoch(self, epoch: Epoch) -> None:
        """The vehicle rebooted (or its clock jumped): its barometer starts afresh."""
        self.counters.epochs = epoch.index
        self._last_baro = None

    # ------------------------------------------------------------------ handlers

    def _on_imu_msg(self, recv_t: float | None, msg: Message) -> bool:
        name = msg.get_type()
        key = (name, msg.get_srcSystem(), msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if key != self.imu.current:
            ident = self.identity
            v = ident.vehicle  # its own component's: what Identity.imu would only say
            is_vehicle = (v is not None and v[0] == key[1] and v[1] == key[2]) \
                or ident.imu(key[1], key[2])
            self.counters.reference_revoked = ident.revoked
            if not is_vehicle:
                self.counters.other_system_imu += 1
                return False
            verdict = self.imu.offer(key, recv_t)
            if verdict == OTHER:
                self.counters.other_imu_stream += 1
                return False
            if verdict == SWITCHED:
                self.counters.imu_switches += 1
            self._imu_chosen(key, self.last_t if self.last_t is not None else math.nan)
            if getattr(msg, "_HEADER_ONLY", False):
                self.counters.header_only += 1
                return False
        else:
            self.imu.offer(key, recv_t)
        s = self._imu_decoder(msg)
        if s is None:
            self.counters.imu_not_updated += 1
            return False
        t = self.clock.imu(s[0], recv_t, self._imu_boot_ms)
        refused = self.clock.contradiction
        if refused != self.identity.vehicle_refused:
            self.identity.refuse_vehicle(refused)
        if t is None:
            return False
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

    def _on_baro_msg(self, recv_t: float | None, msg: Message) -> bool:
        name = msg.get_type()
        sysid = msg.get_srcSystem()
        key = (name, sysid, msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if not self.identity.is_vehicle(sysid):
            return self._on_reference(recv_t, msg, key, stream)
        verdict = self.baro.offer(key, recv_t)
        if verdict == OTHER:
            self.counters.other_baro_stream += 1
            return False
        if verdict != CURRENT:
            if verdict == SWITCHED:
                self.counters.baro_switches += 1
            self._last_baro = None
        t_raw, p, temp = decode.baro_scaled_pressure(msg)
        if self._last_baro == (p, temp) and self._repeats_are_stale():
            self.counters.baro_repeats += 1
            return False
        self._last_baro = (p, temp)
        t = self.clock.follow(t_raw, recv_t)
        if t is None:
            self.counters.time_dropped += 1
            return False
        if self.est.baro(t, p, temp):
            stream.used += 1
        else:
            self.counters.baro_rejected += 1
        return False

    def _on_reference(self, recv_t: float | None, msg: Message, key: Key,
                      stream: StreamInfo) -> bool:
        ident = self.identity
        if key != ident.reference and not ident.is_reference(key):
            self.counters.reference_ignored += 1
            return False
        _, p, temp = decode.baro_scaled_pressure(msg)
        if self._last_ref == (key, p, temp):
            self.counters.reference_repeats += 1
            return False
        self._last_ref = (key, p, temp)
        if recv_t is None:
            self.counters.reference_ignored += 1
            return False
        # its role is judged on the vehicle clock: a simulation run faster than real time
        # compresses the receive clock, and the weather with it
        t_v = self.clock.to_vehicle(recv_t)
        if t_v is None:
            self.counters.reference_before_clock += 1
            return False
        if not ident.reference_sample(t_v, p):
            self.counters.reference_held += 1  # on probation, or refused just now
            self.counters.reference_revoked = ident.revoked
            return False
        return self._reference_arrived(t_v, p, temp, stream)

    def _on_attitude_msg(self, recv_t: float | None, msg: Message) -> bool:
        name = msg.get_type()
        sysid = msg.get_srcSystem()
        key = (name, sysid, msg.get_srcComponent())
        stream = self._stream(key, recv_t)
        if not self.identity.is_vehicle(sysid):
            return False
        if name == "ATTITUDE" and not getattr(msg, "_HEADER_ONLY", False):
            self.vehicle_attitude = (msg.roll, msg.pitch, msg.yaw)
        verdict = self.attitude.offer(key, recv_t)
        if verdict == OTHER:
            self.counters.other_attitude_stream += 1
            return False
        if verdict != CURRENT:
            if verdict == SWITCHED:
                self.counters.attitude_switches += 1
            self._update_plan()
            if getattr(msg, "_HEADER_ONLY", False):
                self.counters.header_only += 1
                return False
        euler = name == "ATTITUDE"
        t_raw, *att = (decode.attitude_euler(msg) if euler
                       else decode.attitude_quaternion(msg))
        t = self.clock.follow(t_raw, recv_t)
        if t is None:
            self.counters.time_dropped += 1
            return False
        used = (self.est.attitude(t, *att) if euler
                else self.est.attitude_quaternion(t, *att))
        if used:
            stream.used += 1
        return False

    def _on_gnss_msg(self, recv_t: float | None, msg: Message) -> bool:
        """GPS_RAW_INT of the vehicle: its fix time on the vehicle clock (or, when the
        receiver stamps in another clock, its arrival mapped onto it)."""
        sysid = msg.get_srcSystem()
        stream = self._stream((msg.get_type(), sysid, msg.get_srcComponent()), recv_t)
        if not self.identity.is_vehicle(sysid):
            return False
        fix = decode.gnss_raw_int(msg)
        if fix is None:
            self.counters.gnss_no_fix += 1
            return False
        t = self.clock.follow(fix[0], recv_t, boot_ms=False)  # time_usec
        if t is None and recv_t is not None:
            t = self.clock.to_vehicle(recv_t)
        if t is None:
            self.counters.time_dropped += 1
            return False
        return self._feed_gnss(t, fix[1], fix[2], stream)

    def _feed_gnss(self, t: float, alt_m: float, vacc_m: float | None,
                   stream: StreamInfo) -> bool:
        if self.gnss_log is not None:
            self.gnss_log.append((t, alt_m))
        if self.est.gnss(t, alt_m, vacc_m):
            stream.used += 1
            return True
        self.counters.gnss_rejected += 1
        return False

    def _on_heartbeat(self, recv_t: float | None, msg: Message) -> bool:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        stream = self._stream(("HEARTBEAT", sysid, compid), recv_t)
        armed, autopilot, mav_type = decode.heartbeat(msg)
        is_vehicle = self.identity.heartbeat(sysid, compid, autopilot, mav_type, recv_t)
        self.counters.reference_revoked = self.identity.revoked
        if not is_vehicle:
            return False
        stream.used += 1
        self.clock.heartbeat(recv_t)
        self.armed_sample(armed)
        return False

    def _on_local_position(self, recv_t: float | None, msg: Message) -> bool:
        sysid = msg.get_srcSystem()
        stream = self._stream(("LOCAL_POSITION_NED", sysid, msg.get_srcComponent()), recv_t)
        if not self.identity.is_vehicle(sysid):
            return False
        t_raw, h, vz = decode.local_position_up(msg)
        x, y = msg.x, msg.y
        if math.isfinite(x) and math.isfinite(y):
            self.vehicle_xy = (x, y)
        t = self.clock.follow(t_raw, recv_t)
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
        self._window.open = False  # samples of a log: no window, the reader chose
        key = (source, 0, 0)
        if self.imu.offer(key, None) != CURRENT:
            self.imu_history.append((t_raw, source))
        stream = self._stream(key, t_raw)
        t = self.clock.imu(t_raw, None)
        if t is None:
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
        t, stream = self._log_sample_time(self.baro, source, t_raw)
        if t is None:
            return False
        if self.est.baro(t, pressure_pa, temperature_c):
            stream.used += 1
            return True
        self.counters.baro_rejected += 1
        return False

    def attitude_sample(self, t_raw: float, roll: float, pitch: float, yaw: float = 0.0,
                        source: str = "ATT") -> bool:
        """An attitude sample (Euler angles, rad) on the vehicle clock (DataFlash logs)."""
        t, stream = self._log_sample_time(self.attitude, source, t_raw)
        if t is None:
            return False
        if self.est.attitude(t, roll, pitch, yaw):
            stream.used += 1
            return True
        return False

    def attitude_quaternion_sample(self, t_raw: float, w: float, x: float, y: float,
                                   z: float, source: str = "vehicle_attitude") -> bool:
        """An attitude sample (the body FRD → NED quaternion) on the vehicle clock (ULog)."""
        t, stream = self._log_sample_time(self.attitude, source, t_raw)
        if t is None:
            return False
        if self.est.attitude_quaternion(t, w, x, y, z):
            stream.used += 1
            return True
        return False

    def peer_sample(self, t_raw: float, height_m: float, vz_mps: float,
                    source: str = "EKF") -> bool:
        """The autopilot's own height (up) and vertical speed from a log (its EKF), on the
        vehicle clock: what LOCAL_POSITION_NED gives on a link."""
        key = (source, 0, 0)
        stream = self._stream(key, t_raw)
        t = self.clock.follow(t_raw, None, boot_ms=False, stream=key)
        if t is None:
            return False
        stream.used += 1
        self.peer = (t, height_m, vz_mps)
        if self.peer_log is not None:
            self.peer_log.append(self.peer)
        return True

    def _log_sample_time(self, selector: StreamSelector, source: str, t_raw: float
                         ) -> tuple[float | None, StreamInfo]:
        """The stream of a log's sample counted, and its continuous time (None: dropped)."""
        key = (source, 0, 0)
        selector.offer(key, None)
        stream = self._stream(key, t_raw)
        t = self.clock.follow(t_raw, None, boot_ms=False, stream=key)
        if t is None:
            self.counters.time_dropped += 1
        return t, stream

    def gnss_sample(self, t_raw: float, alt_m: float, vacc_m: float | None,
                    source: str = "GPS") -> bool:
        """A GNSS altitude (m MSL) and vertical accuracy (m, None: unknown) on the vehicle
        clock (DataFlash and ULog logs)."""
        key = (source, 0, 0)
        stream = self._stream(key, t_raw)
        t = self.clock.follow(t_raw, None, boot_ms=False, stream=key)
        if t is None:
            self.counters.time_dropped += 1
            return False
        return self._feed_gnss(t, alt_m, vacc_m, stream)

    def armed_sample(self, armed: bool) -> None:
        """The vehicle's arming state (its HEARTBEAT, or a DataFlash EV message)."""
        if armed != self.armed:
            self.armed = armed
            self.est.set_armed(self.last_t if self.last_t is not None else 0.0, armed)

    def reference_at_receive(self, recv_t: float, pressure_pa: float,
                             temperature_c: float | None,
                             stream: StreamInfo | None = None) -> bool:
        """A reference pressure that arrived at ``recv_t`` (receive clock): placed on the
        vehicle clock by its arrival. False before the clock map exists, or when the
        estimator did not use it."""
        t = self.clock.to_vehicle(recv_t)
        if t is None:
            self.counters.reference_before_clock += 1
            return False
        return self._reference_arrived(t, pressure_pa, temperature_c, stream)

    def _reference_arrived(self, t: float, pressure_pa: float, temperature_c: float | None,
                           stream: StreamInfo | None) -> bool:
        """A reference pressure whose arrival ``t`` is on the vehicle clock: used unless it
        is far from the vehicle's time."""
        now = self.est.t
        if math.isfinite(now) and abs(t - now) > REFERENCE_TIME_TOL_S:
            # a receive time far from the vehicle's (a tlog's time has no checksum: one
            # flipped bit moves a record by hours): no place on the vehicle clock
            self.counters.reference_bad_time += 1
            return False
        return self.reference_sample(t, pressure_pa, temperature_c, stream)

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

    def summary(self) -> dict[str, Any]:
        """Everything the report prints (plain data, JSON-friendly)."""
        return summarize(self)
