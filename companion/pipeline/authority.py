"""The one authority on who is the vehicle, who is the reference, and the vehicle's clock.

Live (the link and the pipeline), replay and the library API ask these objects and nothing
else:

:class:`Identity` — which system is the vehicle and which is the ground reference
barometer:

* **The vehicle** is the configured system (``vehicle_sysid``), else on a live link the
  first PX4 / ArduPilot HEARTBEAT heard, else (a log) the first system sending IMU data. It
  is pinned: another autopilot's HEARTBEAT is logged and counted, never followed — unless
  the vehicle has been silent for ``RoleLimits.vehicle_timeout_s`` and the other one speaks
  (a hijacker's one HEARTBEAT before the real autopilot cannot lock the companion out). The
  listeners are told of every change (the pipeline starts afresh, the link asks the new
  vehicle for its streams).
* **The reference** is used only when it is named: ``reference_sysid`` on the main link, a
  link of its own (``--reference URL``, CAN: :meth:`Identity.reference_link`), or — the
  ``auto_reference`` policy of a log replay — the first other system's SCALED_PRESSURE,
  with a note of which system it was and how to select it. Live, a system sending
  SCALED_PRESSURE unasked is a candidate that is named in the log, never used. Another
  vehicle's barometer is never a reference.
* **Roles are checked** (:class:`ReferenceWatch`): a "reference" whose pressure says it
  climbs faster than any weather moves a ground barometer, or changes by more than a
  weather front in minutes, is refused for the rest of the run and reported; a new
  reference is watched for ``RoleLimits.reference_probation_s`` before it is used. A
  vehicle whose clock runs backwards at random is refused while it does
  (:meth:`Identity.refuse_vehicle`, from the :class:`VehicleClock`'s count).
  What is refused and why is in :attr:`Identity.events` (the companion says it).

Its learning methods may be called more than once for one message (the link on arrival,
the pipeline when it processes it): they are idempotent.

:class:`VehicleClock` — the vehicle's boot clock made one continuous, monotonic time
(:class:`~companion.pipeline.clock.Timeline`: reboots and jumps become epochs, backwards
steps are dropped), the map between the receive clock and the vehicle clock
(:class:`~companion.pipeline.clock.ClockMap`), and the one reboot detection: every new epoch
is told to the listeners (the pipeline, the link, the output gate) as an :class:`Epoch`.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink import autopilot_label, is_autopilot, served_autopilot
from companion.pipeline.clock import ClockMap, ClockStats, Timeline, Unwrap
from companion.pipeline.select import Key
from fusion.atmosphere import pressure_altitude

log = logging.getLogger(__name__)

# a reference barometer on a link of its own (``--reference URL``, CAN) keys its stream with
# this system id, apart from every system of the main link (its real ids are in
# Identity.reference_origin)
REFERENCE_LINK_SYSID = 250
MAX_SYSTEMS_TRACKED = 256  # other autopilots / reference candidates remembered
SIGMAS = 5.0  # a climb counts beyond this many standard errors of its fit
MAX_NOTES = 20  # strangers logged one by one; beyond, one line in a thousand


@dataclass(slots=True)
class RoleLimits:
    """What a role allows (the defaults are what a real vehicle and a ground barometer do)."""

    vehicle_timeout_s: float = 3.0  # the vehicle silent this long: another may take over
    reference_max_climb_mps: float = 0.3  # a ground barometer's height rate (weather: < 0.15)
    reference_max_change_m: float = 15.0  # ... and its change within reference_window_s
    reference_window_s: float = 120.0
    reference_probation_s: float = 3.0  # a new reference is watched this long before use
    reference_fit_s: float = 20.0  # the climb is fitted over this window


class ReferenceWatch:
    """Does a ground barometer behave like one? Its pressures (as heights, ISA) over the
    last ``reference_fit_s`` (and its last quarter and tenth, where a fast ramp shows
    first): the fitted climb must stay within ``reference_max_climb_mps`` (:data:`SIGMAS`
    standard errors of the fit allowed for noise, checked 4 times a second for hours); the
    1-s medians within ``reference_window_s`` may not span more than
    ``reference_max_change_m``. :meth:`add` says why not."""

    __slots__ = ("_bin", "_bin_t", "_bins", "_fit", "_last_check", "first_t", "limits")

    MIN_SPAN_S = 1.5
    MIN_SAMPLES = 8
    CHECK_PERIOD_S = 0.25

    def __init__(self, limits: RoleLimits) -> None:
        self.limits = limits
        self._fit: deque[tuple[float, float]] = deque(maxlen=4096)
        self._bins: deque[float] = deque(maxlen=int(limits.reference_window_s) + 2)
        self._bin: list[float] = []
        self._bin_t = -math.inf
        self._last_check = -math.inf
        self.first_t: float | None = None

    def add(self, t: float, pressure_pa: float) -> str | None:
        """One pressure that arrived at ``t`` (s): None while it behaves, else why not."""
        if not (math.isfinite(t) and math.isfinite(pressure_pa) and pressure_pa > 0):
            return None
        if self.first_t is None:
            self.first_t = t
        h = pressure_altitude(pressure_pa)
        fit = self._fit
        fit.append((t, h))
        while fit and fit[0][0] < t - self.limits.reference_fit_s:
            fit.popleft()
        if t - self._bin_t >= 1.0:
            if self._bin:
                self._bin.sort()
                self._bins.append(self._bin[len(self._bin) // 2])
            self._bin, self._bin_t = [], t
        self._bin.append(h)
        if t - self._last_check < self.CHECK_PERIOD_S:
            return None
        self._last_check = t
        return self._climb() or self._change()

    def _climb(self) -> str | None:
        """The climb fitted over the whole window and over its last quarter and tenth (a
        fast ramp shows there first)."""
        fit = self._fit
        if len(fit) < self.MIN_SAMPLES:
            return None
        t_end = fit[-1][0]
        full = self.limits.reference_fit_s
        for span in (full / 10.0, full / 4.0, full):
            why = self._climb_over([x for x in fit if x[0] >= t_end - span])
            if why is not None:
                return why
        return None

    def _climb_over(self, pts: list[tuple[float, float]]) -> str | None:
        n = len(pts)
        if n < self.MIN_SAMPLES or pts[-1][0] - pts[0][0] < self.MIN_SPAN_S:
            return None
        t0 = pts[0][0]
        st = sh = 0.0
        for t, h in pts:
            st += t - t0
            sh += h
        tm, hm = st / n, sh / n
        stt = sth = 0.0
        for t, h in pts:
            dt = t - t0 - tm
            stt += dt * dt
            sth += dt * (h - hm)
        if stt <= 0:
            return None
        b = sth / stt
        ss = 0.0
        for t, h in pts:
            r = h - hm - b * (t - t0 - tm)
            ss += r * r
        sigma_b = math.sqrt(ss / max(n - 2, 1) / stt)
        if abs(b) - SIGMAS * sigma_b > self.limits.reference_max_climb_mps:
            return f"it climbs {b:+.1f} m/s"
        return None

    def _change(self) -> str | None:
        bins = self._bins
        if len(bins) < 2:
            return None
        span = max(bins) - min(bins)
        if span > self.limits.reference_max_change_m:
            return f"it moved {span:.0f} m in {len(bins)} s"
        return None

    def on_probation(self, t: float) -> bool:
        return self.first_t is None or t - self.first_t < self.limits.reference_probation_s


class Identity:
    """Who is the vehicle and who is the reference (see the module docstring).

    ``vehicle_from_heartbeat``: on a live link the vehicle is the first autopilot HEARTBEAT
    of PX4 or ArduPilot (the companion must know whom to ask for streams); in a log it is
    the first system sending IMU data (a DataFlash log has no HEARTBEAT at all).
    ``auto_reference``: without a named reference, the first other system's barometer is
    the reference (log replay); live it is off.
    """

    __slots__ = ("_notes", "_watch", "auto_reference", "autopilot", "candidates", "events",
                 "limits", "listeners", "other_vehicles", "own", "reference", "reference_name",
                 "reference_origin", "reference_pinned", "reference_sysid", "refused", "revoked",
                 "use_reference", "vehicle", "vehicle_from_heartbeat", "vehicle_heard_t",
                 "vehicle_refused", "vehicle_sysid", "vehicle_type")

    def __init__(self, vehicle_sysid: int | None = None, reference_sysid: int | None = None,
                 use_reference: bool = True, vehicle_from_heartbeat: bool = False,
                 auto_reference: bool = False, limits: RoleLimits | None = None) -> None:
        self.vehicle_sysid = vehicle_sysid
        self.reference_sysid = reference_sysid
        self.use_reference = use_reference
        self.vehicle_from_heartbeat = vehicle_from_heartbeat
        self.auto_reference = auto_reference
        self.limits = limits or RoleLimits()
        self.vehicle: tuple[int, int] | None = None  # (sysid, compid)
        self.vehicle_heard_t: float | None = None  # the vehicle's last message (live)
        self.vehicle_refused: str | None = None  # why the vehicle is not served now
        self.autopilot: int | None = None  # the vehicle's HEARTBEAT autopilot (MAV_AUTOPILOT)
        self.vehicle_type: int | None = None
        self.reference: Key | None = None  # the reference stream (type, sysid, compid)
        self.reference_origin: tuple[int, int] | None = None  # its real (sysid, compid)
        self.reference_name: str | None = None  # what it is, when ids say little (CAN)
        self.reference_pinned = False  # the reference has a link of its own
        self.other_vehicles: OrderedDict[int, int] = OrderedDict()  # sysid -> HEARTBEATs
        self.candidates: OrderedDict[int, int] = OrderedDict()  # unnamed baro systems
        self.refused: dict[int, str] = {}  # systems refused as the reference, and why
        self.own: tuple[int, int] | None = None  # our own (sysid, compid) on the link
        self.revoked = 0  # references dropped (a vehicle after all, or contradicting)
        self.listeners: list[Callable[[tuple[int, int], tuple[int, int] | None], None]] = []
        self.events: list[tuple[str, str]] = []  # (kind, text) for the companion to say
        self._watch: ReferenceWatch | None = None
        self._notes = 0  # systems logged (a flood of strangers must not flood the log)

    def _note(self) -> bool:
        """Log this stranger? The first :data:`MAX_NOTES`, then one in a thousand."""
        self._notes += 1
        return self._notes <= MAX_NOTES or self._notes % 1000 == 0

    def _event(self, kind: str, text: str) -> None:
        log.warning("%s", text)
        self.events.append((kind, text))
        if len(self.events) > 64:
            del self.events[:-64]

    def pop_events(self) -> list[tuple[str, str]]:
        ev, self.events = self.events, []
        return ev

    # ------------------------------------------------------------------ the vehicle
    def is_vehicle(self, sysid: int) -> bool:
        """A message from the vehicle's system (any of its components)."""
        v = self.vehicle
        return v is not None and sysid == v[0]

    def is_vehicle_component(self, sysid: int, compid: int) -> bool:
        """A message from the vehicle's own component (its IMU, its link traffic)."""
        v = self.vehicle
        return v is not None and sysid == v[0] and compid == v[1]

    @property
    def autopilot_name(self) -> str | None:
        """"px4" / "ardupilot" from the vehicle's HEARTBEAT (None: unknown or not served)."""
        return served_autopilot(self.autopilot)

    def vehicle_heard(self, t: float) -> None:
        """A message from the vehicle arrived at ``t`` (it is alive)."""
        if self.vehicle_heard_t is None or t > self.vehicle_heard_t:
            self.vehicle_heard_t = t

    def heartbeat(self, sysid: int, compid: int, autopilot: int, mav_type: int,
                  t: float | None = None) -> bool:
        """A HEARTBEAT (arrived at ``t``, receive clock): True when it is the vehicle's (its
        autopilot type is then known)."""
        if not is_autopilot(autopilot, mav_type):
            return False  # a ground station, a companion, a script, a reference board
        v = self.vehicle
        if v is None:
            if self.vehicle_sysid is not None and sysid != self.vehicle_sysid:
                self._other_vehicle(sysid, autopilot, t)
                return False
            if self.vehicle_from_heartbeat:
                if served_autopilot(autopilot) is None:
                    self._other_vehicle(sysid, autopilot, t)
                    return False
                self.autopilot, self.vehicle_type = autopilot, mav_type
                self._set_vehicle((sysid, compid), t)
        elif sysid != v[0]:
            if not self._may_replace(sysid, autopilot, t):
                self._other_vehicle(sysid, autopilot, t)
                return False
            self.autopilot, self.vehicle_type = autopilot, mav_type
            self._set_vehicle((sysid, compid), t)
        elif compid != v[1]:
            return False  # another component of the vehicle's system
        self.autopilot, self.vehicle_type = autopilot, mav_type
        if t is not None:
            self.vehicle_heard(t)
        return True

    def _may_replace(self, sysid: int, autopilot: int, t: float | None) -> bool:
        """The vehicle fell silent and another autopilot speaks: it takes over (live only,
        never a configured vehicle)."""
        if not self.vehicle_from_heartbeat or self.vehicle_sysid is not None or t is None:
            return False
        if served_autopilot(autopilot) is None:
            return False
        heard = self.vehicle_heard_t
        return heard is not None and t - heard > self.limits.vehicle_timeout_s

    def _set_vehicle(self, key: tuple[int, int], t: float | None) -> None:
        old = self.vehicle
        self.vehicle = key
        self.vehicle_heard_t = t
        self.vehicle_refused = None
        self.other_vehicles.pop(key[0], None)
        if old is None:
            log.info("vehicle: system %d component %d", *key)
        else:
            self._event("vehicle", f"vehicle now sys {key[0]} (sys {old[0]} silent)")
            self.other_vehicles[old[0]] = 0
        ref = self.reference
        if ref is not None and not self.reference_pinned and ref[1] == key[0]:
            self.reference = self.reference_origin = None
            self._watch = None
        for listener in self.listeners:
            listener(key, old)

    def imu(self, sysid: int, compid: int) -> bool:
        """IMU data from ``(sysid, compid)``: True when it is the vehicle's IMU component
        (in a log, the first such sender becomes the vehicle)."""
        if self.vehicle is None and not self.vehicle_from_heartbeat and (
                self.vehicle_sysid is None or sysid == self.vehicle_sysid):
            self._set_vehicle((sysid, compid), None)
        if self.is_vehicle_component(sysid, compid):
            return True
        if self.vehicle is not None and sysid != self.vehicle[0]:
            self._other_vehicle(sysid, None, None)
        return False

    def _other_vehicle(self, sysid: int, autopilot: int | None, t: float | None) -> None:
        """Another system shows itself as a vehicle: logged and counted, never followed;
        its barometer is no ground reference (one already taken from it is dropped, unless
        it was named)."""
        others = self.other_vehicles
        n = others.get(sysid)
        if n is None:
            if len(others) >= MAX_SYSTEMS_TRACKED:
                others.popitem(last=False)
            v = self.vehicle
            if autopilot is not None and self._note():
                log.warning("another autopilot, system %d (%s): not followed (%s; %d other "
                            "systems so far)", sysid, autopilot_label(autopilot),
                            f"the vehicle is system {v[0]}" if v else "not the one configured",
                            self._notes)
            n = 0
        others[sysid] = n + (1 if autopilot is not None else 0)
        ref = self.reference
        if ref is not None and ref[1] == sysid and self.reference_sysid is None \
                and not self.reference_pinned:
            log.warning("system %d sends IMU/autopilot data: not a ground reference", sysid)
            self.reference = self.reference_origin = None
            self._watch = None
            self.revoked += 1

    def refuse_vehicle(self, reason: str | None) -> None:
        """The vehicle contradicts its role (``reason``), or no longer (None)."""
        if reason == self.vehicle_refused:
            return
        if reason is not None and self.vehicle is not None:
            self._event("vehicle_refused", f"vehicle sys {self.vehicle[0]} refused: {reason}")
        elif reason is None and self.vehicle_refused is not None:
            self._event("vehicle_accepted", "vehicle clock consistent again")
        self.vehicle_refused = reason

    # ------------------------------------------------------------------ the reference
    def reference_link(self, sysid: int, compid: int, name: str | None = None) -> Key | None:
        """A barometer on the reference's own link: the first system heard there is the
        reference (that link is dedicated to it), whatever the main link carries. Returns
        its stream key, or None for another system on that link (or one refused).
        ``name``: what it is, for a person ("DroneCAN node 42")."""
        if not self.use_reference:
            return None
        if sysid in self.refused and self.reference_pinned and self.reference is None:
            return None
        if not self.reference_pinned:
            self.reference_pinned = True
            self.reference = ("SCALED_PRESSURE", REFERENCE_LINK_SYSID, compid)
            self.reference_origin = (sysid, compid)
            self.reference_name = name
            self._watch = ReferenceWatch(self.limits)
            log.info("reference barometer: %s on its own link",
                     name or f"system {sysid} component {compid}")
        if self.reference is None or self.reference_origin != (sysid, compid):
            return None
        return self.reference

    def is_reference(self, key: Key) -> bool:
        """Is this main-link barometer stream the ground reference? (see the module
        docstring; the first one that qualifies is locked on)."""
        if not self.use_reference or self.reference_pinned:
            return False
        _, sysid, compid = key
        if self.own == (sysid, compid) or sysid == self.vehicle_sysid or self.is_vehicle(sysid):
            return False
        if sysid in self.refused:
            return False
        if self.reference_sysid is not None:
            if sysid != self.reference_sysid:
                return False
        elif sysid in self.other_vehicles:
            return False  # another autopilot's barometer flies too
        if self.reference is None:
            if self.vehicle is None and self.vehicle_sysid is None:
                return False  # before the vehicle is known its own barometer looks alike
            if self.reference_sysid is None and not self.auto_reference:
                self._candidate(sysid, compid)
                return False
            self.reference = key
            self.reference_origin = (sysid, compid)
            self._watch = ReferenceWatch(self.limits)
            if self.reference_sysid is None:
                log.info("reference barometer: %s from system %d component %d, picked "
                         "automatically (select it with --reference-sysid %d, or "
                         "--no-reference)", key[0], sysid, compid, sysid)
            else:
                log.info("reference barometer: %s from system %d component %d", *key)
            return True
        return key == self.reference

    def _candidate(self, sysid: int, compid: int) -> None:
        c = self.candidates
        if sysid not in c:
            if len(c) >= MAX_SYSTEMS_TRACKED:
                c.popitem(last=False)
            if self._note():
                log.warning("system %d component %d sends SCALED_PRESSURE: not used as the "
                            "reference unless named (--reference-sysid %d)", sysid, compid,
                            sysid)
        c[sysid] = c.get(sysid, 0) + 1

    def reference_sample(self, t: float, pressure_pa: float) -> bool:
        """A pressure of the reference that arrived at ``t`` (its arrival on the vehicle
        clock): True when it may be used; False on probation, or when it contradicts its
        role (the reference is then refused for good and reported)."""
        watch = self._watch
        if watch is None or self.reference is None:
            return False
        why = watch.add(t, pressure_pa)
        if why is None:
            return not watch.on_probation(t)
        origin = self.reference_origin or (self.reference[1], self.reference[2])
        self.refused[origin[0]] = why
        self.reference = None
        self._watch = None
        self.revoked += 1
        self._event("reference_refused", f"ref sys {origin[0]} refused: {why}")
        return False

    def reference_label(self) -> str | None:
        """Who the reference is, for a person: "sys 42 comp 1 (own link)"."""
        if self.reference is None:
            return None
        sysid, compid = self.reference_origin or (self.reference[1], self.reference[2])
        where = " (own link)" if self.reference_pinned else ""
        return f"{self.reference_name or f'sys {sysid} comp {compid}'}{where}"


@dataclass(slots=True, frozen=True)
class Epoch:
    """A new epoch of the vehicle clock: ``index`` (1, 2, ...), the continuous time ``t``
    where it starts, the boot clock before and after."""

    index: int
    t: float
    boot_before: float
    boot_after: float
    kind: str = "clock"  # "clock": the vehicle's clock; "vehicle": another vehicle

    @property
    def reboot(self) -> bool:
        """The boot clock went back (a reboot), rather than forward (a jump)."""
        return self.kind == "clock" and self.boot_after < self.boot_before

    def describe(self) -> str:
        if self.kind != "clock":
            return f"new vehicle clock ({self.kind})"
        what = "autopilot rebooted" if self.reboot else "autopilot clock jumped"
        return f"{what} (clock {self.boot_before:.1f} s -> {self.boot_after:.1f} s)"


@dataclass(slots=True)
class VehicleClockStats:
    held: int = 0  # IMU samples the timeline held or dropped (jumps, non-finite times)
    backwards: int = 0  # IMU samples not later than the previous one (dropped)
    refused_epochs: int = 0  # runs of jumped samples that were not a consistent reboot
    future: int = 0  # samples stamped later than their arrival allows (dropped)


class _Family:
    """One of the vehicle's two clocks (``time_usec`` or ``time_boot_ms``): its timeline,
    the wrap of a uint32 of milliseconds, and where it sits on the continuous axis (the
    follower's ``offset``: continuous = its own continuous time + offset)."""

    __slots__ = ("epochs_seen", "name", "offset", "timeline", "unwrap")

    def __init__(self, name: str, timeline: Timeline, wraps: bool) -> None:
        self.name = name
        self.timeline = timeline
        self.unwrap = Unwrap() if wraps else None
        self.offset: float | None = None
        self.epochs_seen = 0

    def raw(self, t_raw: float, recv: float | None) -> float:
        return self.unwrap(t_raw, recv) if self.unwrap is not None else t_raw


class VehicleClock:
    """The vehicle's one continuous clock, the receive ↔ vehicle map and the reboot
    detection (see the module docstring).

    The vehicle has two clocks that a MAVLink message may carry: ``time_usec`` (µs, the
    IMU's HIGHRES_IMU / RAW_IMU) and ``time_boot_ms`` (a uint32 of ms that wraps after 49.7
    days: SCALED_IMU, the barometer, attitude, position). They are tracked apart, each with
    its own :class:`~companion.pipeline.clock.Timeline`: the IMU's clock drives the
    continuous time, the other follows it at an offset (zero when both read the same boot
    clock, as on PX4 and ArduPilot). A jump of the driving clock is a new epoch (a reboot
    when it goes back) only when it is consistent: at least ``confirm`` samples spanning
    ``confirm_span_s`` that agree among themselves, no epoch in the last
    ``min_epoch_gap_s``, and either the other clock jumped as well (or is silent) and the
    vehicle's HEARTBEAT paused (an autopilot does not send it while it reboots), or the old
    clock has been gone for :data:`OLD_EPOCH_GONE_S`. Alternating times therefore make no
    reboot storm: the samples that do not fit are dropped and counted, and a vehicle whose
    clock leaves no usable samples is :attr:`contradiction` (the pipeline refuses it).
    """

    __slots__ = ("_buckets", "_epochs", "_families", "_future_since", "_hb_gap_end",
                 "_last_hb", "confirm_span_s", "contradiction", "driver", "heartbeat_gap_s",
                 "last_imu_t", "listeners", "map", "min_epoch_gap_s", "stats")

    FUTURE_TOL_S = 0.05  # a sample later than the receive clock allows (map + this): dropped
    FUTURE_PERSIST_S = 1.0  # ... unless nothing else arrives this long (the latency fell)

    OLD_EPOCH_GONE_S = 2.0  # no sample of the old clock this long: the new one is all there is
    BUCKET_S = 1.0
    BUCKETS = 10  # the contradiction is judged over this many seconds
    CONTRADICTION_MIN_BAD = 100
    CONTRADICTION_MAX_USED_HZ = 10.0

    def __init__(self, timeline: Timeline | None = None, clock_map: ClockMap | None = None,
                 *, confirm_span_s: float = 0.05, min_epoch_gap_s: float = 5.0,
                 heartbeat_gap_s: float = 1.5) -> None:
        self.confirm_span_s = confirm_span_s
        self.min_epoch_gap_s = min_epoch_gap_s
        self.heartbeat_gap_s = heartbeat_gap_s
        self.map = clock_map or ClockMap()
        self.stats = VehicleClockStats()
        self.listeners: list[Callable[[Epoch], None]] = []
        self.last_imu_t = -math.inf
        self.contradiction: str | None = None
        self._epochs = 0
        self._last_hb: float | None = None
        self._hb_gap_end = -math.inf
        self._buckets: deque[list[float]] = deque(maxlen=self.BUCKETS)  # [start, used, bad]
        self._future_since: float | None = None
        self._families = {"us": _Family("us", timeline or self._timeline("us"), False),
                          "ms": _Family("ms", self._timeline("ms"), True)}
        self.driver = "us"

    def _timeline(self, family: str) -> Timeline:
        return Timeline(confirm_span_s=self.confirm_span_s,
                        min_epoch_gap_s=self.min_epoch_gap_s,
                        approve=lambda raw, first_recv, now: self._approve(family, raw,
                                                                           first_recv, now))

    @property
    def timeline(self) -> Timeline:
        """The driving clock's timeline."""
        return self._families[self.driver].timeline

    # ------------------------------------------------------------------ epochs
    def heartbeat(self, recv: float | None) -> None:
        """The vehicle's HEARTBEAT arrived (an autopilot pauses it while it reboots)."""
        if recv is None:
            return
        last = self._last_hb
        if last is not None and recv - last >= self.heartbeat_gap_s:
            self._hb_gap_end = recv
        if last is None or recv > last:
            self._last_hb = recv

    def _approve(self, family: str, first_raw: float, first_recv: float | None,
                 now: float | None) -> bool:
        """May the run of candidates of ``family``'s clock start a new epoch?"""
        if family != self.driver:
            return False  # the other clock jumps with the driving one, never alone
        fam = self._families[family]
        if now is None or first_recv is None:
            return True  # a log without a receive clock: the timeline's rules alone
        if now - fam.timeline.last_consistent_recv >= self.OLD_EPOCH_GONE_S:
            return True  # the old clock is gone: the new one is all there is
        other = self._families["ms" if family == "us" else "us"]
        other_agrees = other.timeline.last_consistent_recv < first_recv - 0.5
        hb = self._last_hb
        paused = hb is None or now - hb >= self.heartbeat_gap_s or \
            self._hb_gap_end >= first_recv - self.heartbeat_gap_s
        if other_agrees and paused:
            return True
        self.stats.refused_epochs += 1
        return False

    def _new_epoch(self, t: float) -> None:
        fam = self._families[self.driver]
        st = fam.timeline.stats
        fam.epochs_seen = st.epochs
        if fam.unwrap is not None:
            fam.unwrap.reset()
        other = self._families["ms" if self.driver == "us" else "us"]
        other.offset = None  # the other clock restarted too: placed afresh
        other.timeline.restart(0.0)
        if other.unwrap is not None:
            other.unwrap.reset()
        self._epochs += 1
        before, after = st.last_jump or (math.nan, math.nan)
        epoch = Epoch(self._epochs, t, before, after)
        self.map.reset()
        log.warning("vehicle clock: %s, new epoch %d", epoch.describe(), epoch.index)
        for listener in self.listeners:
            listener(epoch)

    def restart(self, why: str) -> None:
        """Forget the clock (another vehicle): a new epoch for the listeners."""
        self._families = {"us": _Family("us", self._timeline("us"), False),
                          "ms": _Family("ms", self._timeline("ms"), True)}
        self.driver = "us"
        self.map.reset()
        self.last_imu_t = -math.inf
        self._last_hb = None
        self._buckets.clear()
        self.contradiction = None
        self._epochs += 1
        epoch = Epoch(self._epochs, math.nan, math.nan, math.nan, why)
        for listener in self.listeners:
            listener(epoch)

    @property
    def epochs(self) -> int:
        return self._epochs

    @property
    def wraps(self) -> int:
        """time_boot_ms wraps undone."""
        u = self._families["ms"].unwrap
        return u.wraps if u is not None else 0

    # ------------------------------------------------------------------ samples
    def _count(self, recv: float | None, used: bool) -> None:
        """Per second of receive time: samples used and not; judge the contradiction."""
        if recv is None:
            return
        b = self._buckets
        if not b or recv - b[-1][0] >= self.BUCKET_S:
            if b:
                self._judge()
            b.append([recv, 0.0, 0.0])
        b[-1][1 if used else 2] += 1.0

    def _judge(self) -> None:
        used = sum(x[1] for x in self._buckets)
        bad = sum(x[2] for x in self._buckets)
        span = max(self.BUCKET_S, len(self._buckets) * self.BUCKET_S)
        if bad >= self.CONTRADICTION_MIN_BAD and used / span < self.CONTRADICTION_MAX_USED_HZ:
            if self.contradiction is None:
                self.contradiction = (f"its clock jumps ({bad:.0f} of {bad + used:.0f} "
                                      f"IMU samples in {span:.0f} s)")
        elif self.contradiction is not None and bad < 0.1 * max(used, 1.0):
            self.contradiction = None

    def imu(self, t_raw: float, recv: float | None, boot_ms: bool = False) -> float | None:
        """The continuous time of an IMU sample (the stream that drives the clock), or None
        when it is held, dropped or not later than the previous IMU sample. ``boot_ms``:
        its time is a ``time_boot_ms`` (SCALED_IMU), else a ``time_usec``."""
        name = "ms" if boot_ms else "us"
        if name != self.driver:
            self._switch_driver(name)
        fam = self._families[name]
        tl = fam.timeline
        t = tl.map(fam.raw(t_raw, recv), recv, drive=True)
        if t is None:
            self.stats.held += 1
            self._count(recv, False)
            return None
        if tl.stats.epochs != fam.epochs_seen:
            self._new_epoch(t)
        elif recv is not None and self._from_the_future(t, recv):
            self.stats.held += 1
            self._count(recv, False)
            return None
        if recv is not None:
            self.map.update(t, recv)
        if t <= self.last_imu_t:
            self.stats.backwards += 1
            self._count(recv, False)
            return None
        self.last_imu_t = t
        self._count(recv, True)
        return t

    def _from_the_future(self, t: float, recv: float) -> bool:
        """Stamped later than it could have been sent, by the receive clock's map (a
        spoofed sample; it would hold every real one back): True to drop it. A latency that
        fell for good (nothing else arrived for :data:`FUTURE_PERSIST_S`) resets the map."""
        v = self.map.to_vehicle(recv)
        if v is None or t <= v + self.FUTURE_TOL_S:
            self._future_since = None
            return False
        since = self._future_since
        if since is None:
            self._future_since = recv
        elif recv - since >= self.FUTURE_PERSIST_S:
            self._future_since = None
            self.map.reset()
            return False
        self.stats.future += 1
        return True

    def _switch_driver(self, name: str) -> None:
        """The IMU stream now carries the other clock (a failover to SCALED_IMU): that
        clock drives, on the same continuous axis."""
        new, old = self._families[name], self._families[self.driver]
        if new.offset is not None:
            new.timeline.shift += new.offset
        new.offset = None
        old.offset = 0.0
        self.driver = name

    def follow(self, t_raw: float, recv: float | None, *, boot_ms: bool = True,
               stream: object = None) -> float | None:
        """The continuous time of another vehicle stream's sample (barometer, attitude,
        position; ``boot_ms``: its time is a ``time_boot_ms``): it follows the IMU's
        epochs; None when it does not fit them. In a log without a receive clock,
        ``stream`` (its key) lets a stream that still fits its own history go on when the
        IMU's clock jumped alone."""
        name = "ms" if boot_ms else "us"
        fam = self._families[name]
        raw = fam.raw(t_raw, recv)
        if name == self.driver:
            if recv is None and stream is not None:
                return fam.timeline.follow_log(stream, raw)
            t = fam.timeline.map(raw, recv, drive=False)
        else:
            t = fam.timeline.map(raw, recv, drive=True)  # its own epochs are never approved
            if t is None:
                return None
            if fam.offset is None:
                fam.offset = self._place(fam, raw, t, recv)
                if fam.offset is None:
                    return None
            t += fam.offset
        if t is not None and recv is not None:
            v = self.map.to_vehicle(recv)
            if v is not None and t > v + self.FUTURE_TOL_S:
                self.stats.future += 1
                return None
        return t

    def _place(self, fam: _Family, raw: float, t: float, recv: float | None) -> float | None:
        """The offset of the other clock: zero when it reads the same boot clock as the
        driving one (within half a second at the same arrival), else from the receive
        clock."""
        drv = self._families[self.driver].timeline
        if drv.last_raw is None:
            return None
        if recv is None:
            return drv.shift - fam.timeline.shift
        expected = drv.last_raw + (recv - drv.last_recv)
        if abs(raw - expected) <= 0.5:
            return drv.shift - fam.timeline.shift
        v = self.map.to_vehicle(recv)
        return None if v is None else v - t

    # ------------------------------------------------------------------ receive clock
    def to_vehicle(self, recv: float) -> float | None:
        """Vehicle (continuous) time of a receive time (None before the first IMU sample)."""
        return self.map.to_vehicle(recv)

    def to_receive(self, t: float) -> float | None:
        """Receive time of a vehicle time (None before the first IMU sample)."""
        return self.map.to_receive(t)

    @property
    def skew(self) -> float:
        return self.map.skew

    @property
    def map_stats(self) -> ClockStats:
        return self.map.stats

