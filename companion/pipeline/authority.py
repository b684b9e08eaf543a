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
from companion.pipeline.clock import ClockMap, ClockStats, Timeline
from companion.pipeline.select import Key
from fusion.atmosphere import pressure_altitude

log = logging.getLogger(__name__)

# a reference barometer on a link of its own (``--reference URL``, CAN) keys its stream with
# this system id, apart from every system of the main link (its real ids are in
# Identity.reference_origin)
REFERENCE_LINK_SYSID = 250
MAX_SYSTEMS_TRACKED = 256  # other autopilots / reference candidates remembered
SIGMAS = 5.0  # a climb counts beyond this many standard errors of its fit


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

    __slots__ = ("_watch", "auto_reference", "autopilot", "candidates", "events", "limits",
                 "listeners", "other_vehicles", "own", "reference", "reference_origin",
                 "reference_pinned", "reference_sysid", "refused", "revoked",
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
        self.reference_pinned = False  # the reference has a link of its own
        self.other_vehicles: OrderedDict[int, int] = OrderedDict()  # sysid -> HEARTBEATs
        self.candidates: OrderedDict[int, int] = OrderedDict()  # unnamed baro systems
        self.refused: dict[int, str] = {}  # systems refused as the reference, and why
        self.own: tuple[int, int] | None = None  # our own (sysid, compid) on the link
        self.revoked = 0  # references dropped (a vehicle after all, or contradicting)
        self.listeners: list[Callable[[tuple[int, int], tuple[int, int] | None], None]] = []
        self.events: list[tuple[str, str]] = []  # (kind, text) for the companion to say
        self._watch: ReferenceWatch | None = None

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
            if autopilot is not None:
                log.warning("another autopilot, system %d (%s): not followed (%s)", sysid,
                            autopilot_label(autopilot),
                            f"the vehicle is system {v[0]}" if v else "not the one configured")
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
    def reference_link(self, sysid: int, compid: int) -> Key | None:
        """A barometer on the reference's own link: the first system heard there is the
        reference (that link is dedicated to it), whatever the main link carries. Returns
        its stream key, or None for another system on that link (or one refused)."""
        if not self.use_reference:
            return None
        if sysid in self.refused and self.reference_pinned and self.reference is None:
            return None
        if not self.reference_pinned:
            self.reference_pinned = True
            self.reference = ("SCALED_PRESSURE", REFERENCE_LINK_SYSID, compid)
            self.reference_origin = (sysid, compid)
            self._watch = ReferenceWatch(self.limits)
            log.info("reference barometer: system %d component %d on its own link", sysid,
                     compid)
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
            log.warning("system %d component %d sends SCALED_PRESSURE: not used as the "
                        "reference unless named (--reference-sysid %d)", sysid, compid, sysid)
        c[sysid] = c.get(sysid, 0) + 1

    def reference_sample(self, t: float, pressure_pa: float) -> bool:
        """A pressure of the reference that arrived at ``t`` (receive clock): True when it
        may be used; False on probation, or when it contradicts its role (the reference is
        then refused for good and reported)."""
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
        return f"sys {sysid} comp {compid}{where}"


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


class VehicleClock:
    """The vehicle's one continuous clock, the receive ↔ vehicle map and the reboot
    detection (see the module docstring)."""

    __slots__ = ("_epochs", "_tl_epochs", "last_imu_t", "listeners", "map", "stats",
                 "timeline")

    def __init__(self, timeline: Timeline | None = None, clock_map: ClockMap | None = None
                 ) -> None:
        self.timeline = timeline or Timeline()
        self.map = clock_map or ClockMap()
        self.stats = VehicleClockStats()
        self.listeners: list[Callable[[Epoch], None]] = []
        self.last_imu_t = -math.inf
        self._epochs = 0
        self._tl_epochs = 0

    def imu(self, t_raw: float, recv: float | None) -> float | None:
        """The continuous time of an IMU sample (the stream that drives the clock), or None
        when it is held, dropped or not later than the previous IMU sample."""
        t = self.timeline.map(t_raw, recv, drive=True)
        if t is None:
            self.stats.held += 1
            return None
        if self.timeline.stats.epochs != self._tl_epochs:
            self._new_epoch(t)
        if recv is not None:
            self.map.update(t, recv)
        if t <= self.last_imu_t:
            self.stats.backwards += 1
            return None
        self.last_imu_t = t
        return t

    def follow(self, t_raw: float, recv: float | None) -> float | None:
        """The continuous time of another vehicle stream's sample (barometer, attitude,
        position): it follows the IMU's epochs; None when it does not fit them."""
        return self.timeline.map(t_raw, recv, drive=False)

    def _new_epoch(self, t: float) -> None:
        st = self.timeline.stats
        self._tl_epochs = st.epochs
        self._epochs += 1
        before, after = st.last_jump or (math.nan, math.nan)
        epoch = Epoch(self._epochs, t, before, after)
        self.map.reset()
        log.warning("vehicle clock: %s, new epoch %d", epoch.describe(), epoch.index)
        for listener in self.listeners:
            listener(epoch)

    def restart(self, why: str) -> None:
        """Forget the clock (another vehicle): a new epoch for the listeners."""
        self.timeline = Timeline(self.timeline.jump_tol_s, self.timeline.confirm,
                                 self.timeline.back_tol_s)
        self.map.reset()
        self.last_imu_t = -math.inf
        self._tl_epochs = 0
        self._epochs += 1
        epoch = Epoch(self._epochs, math.nan, math.nan, math.nan, why)
        for listener in self.listeners:
            listener(epoch)

    @property
    def epochs(self) -> int:
        return self._epochs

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

