"""The session with the autopilot on one link: who we are, who it is, and keeping it alive.

What :class:`Link` does on top of a :class:`~companion.io.transport.Backend`:

* **Our identity.** HEARTBEAT at ``LinkConfig.heartbeat_rate_hz`` (1 Hz) as
  MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID, component
  ``LinkConfig.source_component`` (197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY); the system id
  follows the autopilot's unless ``LinkConfig.source_system`` is set.
* **Who is who** is the :class:`~companion.pipeline.authority.Identity`'s answer (shared with
  the pipeline): the autopilot is the first HEARTBEAT of PX4 or ArduPilot (or
  ``LinkConfig.vehicle_sysid``); messages from any other system are ignored, except the
  reference barometer's SCALED_PRESSURE.
* **Streams** (:mod:`companion.link.streams`), **TIMESYNC** (:mod:`companion.link.timesync`)
  and **STATUSTEXT** (:mod:`companion.link.statustext`).
* **Reboot and link loss.** A reboot is the vehicle clock's answer
  (:class:`~companion.pipeline.authority.VehicleClock` tells the link of every new epoch); a
  HEARTBEAT silence longer than ``link_timeout_s`` is link loss. Either way the streams are
  asked for again once the autopilot is back, and an event is raised for the companion.

Clock choice (the one rule PX4 enforces hard): **every timestamp we send is on the companion's
``time.monotonic`` clock — the same clock as the tc1 of our TIMESYNC replies.** PX4 maps
companion time through its TIMESYNC offset once that has converged (~11 s) and stamps on
arrival before; a time_usec on another clock puts samples in the future and EKF2 then rejects
every later sample. ArduPilot jitter-corrects ``usec`` against its own clock, which any
monotonic companion clock satisfies. The output gate (:mod:`companion.output.gate`) stamps
each estimate with its IMU sample's arrival on that clock.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from companion.config import LinkConfig
from companion.io.transport import Arrival, Backend
from companion.link.statustext import StatusTexts
from companion.link.streams import IMU_FALLBACK, RateMeter, StreamRequest, StreamRequests
from companion.link.timesync import Timesync
from companion.mavlink import (
    BARO_TYPES,
    MAV_AUTOPILOT_INVALID,
    MAV_SEVERITY_INFO,
    MAV_STATE_ACTIVE,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Message,
)
from companion.pipeline.authority import Epoch, Identity, VehicleClock

log = logging.getLogger(__name__)

LOW_IMU_RATE_HZ = 50.0
LOW_BARO_RATE_HZ = 5.0
RATE_CHECK_AFTER_S = 5.0  # no rate warnings in the first seconds


class Link:
    """The autopilot link: call :meth:`handle` for every received message and :meth:`poll`
    every loop turn. ``events`` collects what the companion should report (and act on):
    ("vehicle", text), ("reboot", text), ("lost", text), ("regained", text),
    ("rates", text), ("ack", text).

    ``identity``: the authority to ask (and teach, from HEARTBEATs) who the autopilot and
    the reference are; ``vehicle_clock``: the pipeline's clock, whose epochs are reboots.
    Without them (a link on its own) the link keeps its own identity and no reboots."""

    def __init__(
        self,
        backend: Backend,
        cfg: LinkConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        identity: Identity | None = None,
        vehicle_clock: VehicleClock | None = None,
    ) -> None:
        self.backend = backend
        self.cfg = cfg = cfg or LinkConfig()
        self.clock = clock
        self.identity = identity if identity is not None else Identity(
            cfg.vehicle_sysid, cfg.reference_sysid, vehicle_from_heartbeat=True)
        if vehicle_clock is not None:
            vehicle_clock.listeners.append(self.vehicle_rebooted)
        self.identity.listeners.append(self._vehicle_changed)
        self.rates = RateMeter()
        self.timesync = Timesync(backend, clock_ns, answer=cfg.answer_timesync)
        # arrivals are on the backend's clock: the same as clock_ns's only for the defaults
        self._arrival_on_ns_clock = clock is time.monotonic and clock_ns is time.monotonic_ns
        self.streams = StreamRequests(backend, cfg, self._event)
        self.texts = StatusTexts(backend)
        self.events: list[tuple[str, str]] = []
        self.connected = False
        self.ignored = 0  # messages from unexpected systems
        self.reboots = 0
        self.last_heartbeat = -math.inf  # the autopilot's, on our clock
        self.last_message = -math.inf
        self._last_hb_sent = -math.inf
        self._started = self.clock()
        self._low: set[str] = set()
        self._set_source((cfg.source_system or 1, cfg.source_component))

    # -- identity ----------------------------------------------------------------------------
    @property
    def vehicle(self) -> tuple[int, int] | None:
        """The autopilot (sysid, compid), once its HEARTBEAT was heard."""
        return self.identity.vehicle

    @property
    def autopilot(self) -> str | None:
        return self.identity.autopilot_name if self.identity.vehicle else None

    @property
    def source(self) -> tuple[int, int]:
        return self._src

    @property
    def requests(self) -> list[StreamRequest]:
        return self.streams.requests

    def _set_source(self, src: tuple[int, int]) -> None:
        self._src = src
        self.identity.own = src
        self.backend.set_source(*src)

    def _event(self, kind: str, text: str) -> None:
        log.info("%s", text)
        self.events.append((kind, text))

    def pop_events(self) -> list[tuple[str, str]]:
        ev, self.events = self.events, []
        return ev

    # -- receiving ---------------------------------------------------------------------------
    def handle(self, rx: Arrival) -> str | None:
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
        if self.identity.is_vehicle_component(sysid, compid):
            return self._vehicle_message(rx, kind, msg)
        if kind in BARO_TYPES and self.identity.is_reference((kind, sysid, compid)):
            self.rates.tick("REFERENCE", rx.t)
            self.backend.pin("reference", sysid, compid)
            return "reference"
        self.ignored += 1
        return None

    def _heartbeat(self, t: float, msg: Message, sysid: int, compid: int) -> str | None:
        """The vehicle's HEARTBEAT goes on to the pipeline (armed state): "vehicle"."""
        ident = self.identity
        before = ident.vehicle
        from_vehicle = ident.heartbeat(sysid, compid, getattr(msg, "autopilot",
                                                              MAV_AUTOPILOT_INVALID),
                                       getattr(msg, "type", 0), t)
        if not from_vehicle or not ident.is_vehicle_component(sysid, compid):
            self.ignored += 1
            return None
        self.last_heartbeat = self.last_message = t
        self.backend.pin("vehicle", sysid, compid)
        if ident.vehicle != before:  # the first autopilot, or one taking over a silent one
            self.connected = True
            if self.cfg.source_system is None:
                self._set_source((sysid, self.cfg.source_component))
            self._event("vehicle", f"{self.autopilot} sys {sysid} comp {compid}")
            self._ask_streams(t)
            self.send_heartbeat(t)
        elif not self.connected:
            self._regained(t)
        return "vehicle"

    def _vehicle_message(self, rx: Arrival, kind: str, msg: Message) -> str | None:
        self.last_message = rx.t
        self.identity.vehicle_heard(rx.t)
        if not self.connected:
            self._regained(rx.t)
        if kind == "TIMESYNC":  # its arrival, where that is on the clock TIMESYNC uses
            self.timesync.handle(msg, int(rx.t * 1e9) if self._arrival_on_ns_clock else None)
            return None
        if kind == "COMMAND_ACK":
            self.streams.ack(msg, self.clock())
            return None
        self.rates.tick(kind, rx.t)
        return "vehicle"

    def _regained(self, t: float) -> None:
        self.connected = True
        self._event("regained", "autopilot link regained")
        self._ask_streams(t)

    def _vehicle_changed(self, new: tuple[int, int], old: tuple[int, int] | None) -> None:
        """Another autopilot became the vehicle (the old one fell silent): it is asked for
        everything, from scratch."""
        if old is None:
            return  # the first vehicle: handled by its HEARTBEAT
        self.timesync.reset()
        self.rates.reset()
        self.streams.restart()
        if self.cfg.source_system is None:
            self._set_source((new[0], self.cfg.source_component))
        self.connected = False  # its HEARTBEAT (being handled) brings the link up again

    def vehicle_rebooted(self, epoch: Epoch) -> None:
        """The vehicle clock started a new epoch: the autopilot restarted (its defaults are
        back, its TIMESYNC starts over), so everything is asked for again."""
        if self.identity.vehicle is None or not epoch.reboot:
            return
        self.reboots += 1
        self.timesync.reset()
        self.rates.reset()
        self.streams.restart()
        self._event("reboot", epoch.describe())
        self._ask_streams(self.clock())

    def _ask_streams(self, t: float) -> None:
        v = self.identity.vehicle
        if v is not None:
            self.streams.ask_all(t, v, self.autopilot)

    # -- rates -------------------------------------------------------------------------------
    def imu_rate(self, now: float | None = None) -> float:
        now = self.clock() if now is None else now
        return max(self.rates.rate(k, now) for k in IMU_FALLBACK)

    def _check_rates(self, t: float) -> None:
        if self.identity.vehicle is None or not self.connected \
                or t - self._started < RATE_CHECK_AFTER_S:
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

    # -- sending -----------------------------------------------------------------------------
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
        """One STATUSTEXT now (unpaced; :attr:`texts` queues and paces)."""
        self.texts.send_now(text, severity)

    def poll(self, t: float | None = None) -> None:
        """Heartbeat, link-loss check, TIMESYNC requests, stream requests, rate checks and
        the next queued STATUSTEXT."""
        t = self.clock() if t is None else t
        period = 1.0 / self.cfg.heartbeat_rate_hz if self.cfg.heartbeat_rate_hz > 0 else math.inf
        if t - self._last_hb_sent >= period:
            self.send_heartbeat(t)
        if self.identity.vehicle is not None:
            self._poll_vehicle(t)
        self.texts.send_due(t, self.connected)

    def _poll_vehicle(self, t: float) -> None:
        if self.connected and t - self.last_message > self.cfg.link_timeout_s:
            self.connected = False
            self.streams.inflight = None
            self._event("lost", f"autopilot link lost (silent {t - self.last_message:.1f} s)")
            return
        if not self.connected:
            return
        self.timesync.poll(t)
        self.streams.pump(t)
        self.streams.check(t, self.rates)
        self._check_rates(t)
