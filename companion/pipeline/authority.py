"""The one authority on who is the vehicle, who is the reference, and the vehicle's clock.

Live (the link and the pipeline), replay and the library API ask these two objects and
nothing else:

:class:`Identity` — which system is the vehicle (configured, else the first autopilot
HEARTBEAT on a live link or the first system sending IMU data in a log), which is the
ground reference barometer (configured, else the first other system's SCALED_PRESSURE, or
the one on a link of its own), and which systems are other vehicles (an autopilot HEARTBEAT
or IMU data): their barometers are never a reference, and a reference that turns out to be
one is dropped. Its learning methods may be called more than once for one message (the link
on arrival, the pipeline when it processes it): they are idempotent.

:class:`VehicleClock` — the vehicle's boot clock made one continuous, monotonic time
(:class:`~companion.pipeline.clock.Timeline`: reboots and jumps become epochs, backwards
steps are dropped), the map between the receive clock and the vehicle clock
(:class:`~companion.pipeline.clock.ClockMap`), and the one reboot detection: every new epoch
is told to the listeners (the pipeline, the link, the output gate) as an :class:`Epoch`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink import is_autopilot, served_autopilot
from companion.pipeline.clock import ClockMap, ClockStats, Timeline
from companion.pipeline.select import Key

log = logging.getLogger(__name__)

# a reference barometer on a link of its own (``--reference URL``, CAN) appears as this system
REFERENCE_LINK_SYSID = 250


class Identity:
    """Who is the vehicle and who is the reference (see the module docstring).

    ``vehicle_from_heartbeat``: on a live link the vehicle is the first autopilot HEARTBEAT
    of PX4 or ArduPilot (the companion must know whom to ask for streams); in a log it is
    the first system sending IMU data (a DataFlash log has no HEARTBEAT at all).
    """

    __slots__ = ("autopilot", "other_vehicles", "own", "reference", "reference_pinned",
                 "reference_sysid", "revoked", "use_reference", "vehicle",
                 "vehicle_from_heartbeat", "vehicle_sysid", "vehicle_type")

    def __init__(self, vehicle_sysid: int | None = None, reference_sysid: int | None = None,
                 use_reference: bool = True, vehicle_from_heartbeat: bool = False) -> None:
        self.vehicle_sysid = vehicle_sysid
        self.reference_sysid = reference_sysid
        self.use_reference = use_reference
        self.vehicle_from_heartbeat = vehicle_from_heartbeat
        self.vehicle: tuple[int, int] | None = None  # (sysid, compid)
        self.autopilot: int | None = None  # the vehicle's HEARTBEAT autopilot (MAV_AUTOPILOT)
        self.vehicle_type: int | None = None
        self.reference: Key | None = None  # the reference stream (type, sysid, compid)
        self.reference_pinned = False  # the reference has a link of its own
        self.other_vehicles: set[int] = set()
        self.own: tuple[int, int] | None = None  # our own (sysid, compid) on the link
        self.revoked = 0  # references dropped because their system turned out a vehicle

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

    def heartbeat(self, sysid: int, compid: int, autopilot: int, mav_type: int) -> bool:
        """A HEARTBEAT: True when it is the vehicle's (its autopilot type is then known)."""
        if not is_autopilot(autopilot, mav_type):
            return False  # a ground station, a companion, a script, a reference board
        v = self.vehicle
        if v is None:
            if self.vehicle_sysid is not None and sysid != self.vehicle_sysid:
                self._other_vehicle(sysid)
                return False
            if self.vehicle_from_heartbeat:
                if served_autopilot(autopilot) is None:
                    return False
                self.vehicle = (sysid, compid)
                log.info("vehicle: system %d component %d", sysid, compid)
        elif sysid != v[0]:
            self._other_vehicle(sysid)
            return False
        self.autopilot, self.vehicle_type = autopilot, mav_type
        return True

    def imu(self, sysid: int, compid: int) -> bool:
        """IMU data from ``(sysid, compid)``: True when it is the vehicle's IMU component
        (in a log, the first such sender becomes the vehicle)."""
        if self.vehicle is None and not self.vehicle_from_heartbeat and (
                self.vehicle_sysid is None or sysid == self.vehicle_sysid):
            self.vehicle = (sysid, compid)
            log.info("vehicle: system %d component %d", sysid, compid)
        if self.is_vehicle_component(sysid, compid):
            return True
        if self.vehicle is not None and sysid != self.vehicle[0]:
            self._other_vehicle(sysid)
        return False

    def _other_vehicle(self, sysid: int) -> None:
        """Another system shows itself as a vehicle: its barometer is no ground reference;
        one already taken from it is dropped (unless it was configured)."""
        if sysid in self.other_vehicles:
            return
        self.other_vehicles.add(sysid)
        ref = self.reference
        if ref is not None and ref[1] == sysid and self.reference_sysid is None \
                and not self.reference_pinned:
            log.warning("system %d sends IMU/autopilot data: not a ground reference", sysid)
            self.reference = None
            self.revoked += 1

    # ------------------------------------------------------------------ the reference
    def reference_link(self, compid: int) -> Key:
        """The reference barometer has a link of its own: it is the reference, whatever the
        main link carries. Returns its stream key (system :data:`REFERENCE_LINK_SYSID`)."""
        key = ("SCALED_PRESSURE", REFERENCE_LINK_SYSID, compid)
        if not self.reference_pinned:
            self.reference_pinned = True
            self.reference = key
            log.info("reference barometer: on its own link (component %d)", compid)
        return self.reference or key

    def is_reference(self, key: Key) -> bool:
        """Is this barometer stream the ground reference? The first one that qualifies is
        locked on (see the module docstring)."""
        if not self.use_reference:
            return False
        if self.reference_pinned:
            return key[1] == REFERENCE_LINK_SYSID
        _, sysid, compid = key
        if self.own == (sysid, compid) or sysid == self.vehicle_sysid or self.is_vehicle(sysid):
            return False
        if self.reference_sysid is not None:
            if sysid != self.reference_sysid:
                return False
        elif sysid in self.other_vehicles:
            return False  # another autopilot's barometer flies too
        if self.reference is None:
            if self.vehicle is None and self.vehicle_sysid is None:
                return False  # before the vehicle is known its own barometer looks alike
            self.reference = key
            log.info("reference barometer: %s from system %d component %d", *key)
            return True
        return key == self.reference


@dataclass(slots=True, frozen=True)
class Epoch:
    """A new epoch of the vehicle clock: ``index`` (1, 2, ...), the continuous time ``t``
    where it starts, the boot clock before and after."""

    index: int
    t: float
    boot_before: float
    boot_after: float

    @property
    def reboot(self) -> bool:
        """The boot clock went back (a reboot), rather than forward (a jump)."""
        return self.boot_after < self.boot_before

    def describe(self) -> str:
        what = "autopilot rebooted" if self.reboot else "autopilot clock jumped"
        return f"{what} (clock {self.boot_before:.1f} s -> {self.boot_after:.1f} s)"


@dataclass(slots=True)
class VehicleClockStats:
    held: int = 0  # IMU samples the timeline held or dropped (jumps, non-finite times)
    backwards: int = 0  # IMU samples not later than the previous one (dropped)


class VehicleClock:
    """The vehicle's one continuous clock, the receive ↔ vehicle map and the reboot
    detection (see the module docstring)."""

    __slots__ = ("_epochs", "last_imu_t", "listeners", "map", "stats", "timeline")

    def __init__(self, timeline: Timeline | None = None, clock_map: ClockMap | None = None
                 ) -> None:
        self.timeline = timeline or Timeline()
        self.map = clock_map or ClockMap()
        self.stats = VehicleClockStats()
        self.listeners: list[Callable[[Epoch], None]] = []
        self.last_imu_t = -math.inf
        self._epochs = 0

    def imu(self, t_raw: float, recv: float | None) -> float | None:
        """The continuous time of an IMU sample (the stream that drives the clock), or None
        when it is held, dropped or not later than the previous IMU sample."""
        t = self.timeline.map(t_raw, recv, drive=True)
        if t is None:
            self.stats.held += 1
            return None
        if self.timeline.stats.epochs != self._epochs:
            self._new_epoch(t)
        if recv is not None:
            self.map.update(t, recv)
        if t <= self.last_imu_t:
            self.stats.backwards += 1
            return None
        self.last_imu_t = t
        return t

    def follow(self, t_raw: float, recv: float | None, stream: object = None
               ) -> float | None:
        """The continuous time of another vehicle stream's sample (barometer, attitude,
        position): it follows the IMU's epochs; None when it does not fit them. In a log
        without a receive clock, ``stream`` (its key) lets a stream that still fits its
        own history go on when the IMU's clock jumped alone."""
        if recv is None and stream is not None:
            return self.timeline.follow_log(stream, t_raw)
        return self.timeline.map(t_raw, recv, drive=False)

    def _new_epoch(self, t: float) -> None:
        st = self.timeline.stats
        self._epochs = st.epochs
        before, after = st.last_jump or (math.nan, math.nan)
        epoch = Epoch(st.epochs, t, before, after)
        self.map.reset()
        log.warning("vehicle clock: %s, new epoch %d", epoch.describe(), epoch.index)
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

