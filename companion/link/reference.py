"""The session with a reference barometer on a link of its own (``--reference URL``, CAN).

That link is dedicated to the ground barometer, so the first system there that sends
SCALED_PRESSURE (or, before it sends anything, the first that sends a HEARTBEAT) is the
reference (:meth:`companion.pipeline.authority.Identity.reference_link`); what it is — a
PX4 or ArduPilot board on the ground, a ground-station script, a DroneCAN node — is shown
by its real ids, never an internal one.

* **Asking for the stream.** An autopilot board on the ground streams nothing on a link
  until its stream rate is set (ArduPilot: ``MAVn_RAW_SENS`` from 4.7, ``SRn_RAW_SENS``
  before; PX4: a ``mavlink stream`` for that port), so the reference is asked for
  SCALED_PRESSURE at ``LinkConfig.reference_rate_hz`` with MAV_CMD_SET_MESSAGE_INTERVAL as
  soon as it is heard, asked again (every :data:`REASK_S`, :data:`MAX_ASKS` times) while
  nothing arrives or after it fell silent (a board that rebooted forgot the interval),
  never after it refused, and our HEARTBEAT goes out at 1 Hz (a board answers a peer it
  hears).
* **Saying what is wrong.** Nothing within :data:`WARN_AFTER_S`, a refused request, or
  the pressure stopping: an event (the companion says it, in one STATUSTEXT) naming the
  parameter to set; the log has the whole advice.
* **What arrives**: its rate (:attr:`ReferenceLink.rates`) and who it is
  (:meth:`ReferenceLink.describe`), for the status line and the log.

A CAN link is receive-only: no requests, the same warnings.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from companion.config import LinkConfig
from companion.io.transport import Arrival, Backend
from companion.link.streams import RateMeter
from companion.mavlink import (
    BARO_TYPES,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    msg_id,
)
from companion.pipeline.authority import Identity

log = logging.getLogger(__name__)

WARN_AFTER_S = 5.0
REASK_S = 5.0
MAX_ASKS = 3
SILENT_AFTER_S = 5.0  # a reference that streamed and stopped for this long is silent

TEXT_MAX = 46  # one STATUSTEXT: char[50] less the "hf: " prefix

# (short, long) of what to set on a board that streams nothing: the short one fits in one
# STATUSTEXT with the event that says it, the long one goes to the log
HINTS = {
    MAV_AUTOPILOT_ARDUPILOTMEGA: ("MAVn_RAW_SENS=10 (<4.7: SRn_)",
                                  "ArduPilot: set MAVn_RAW_SENS=10 (4.7 and later; SRn_RAW_SENS "
                                  "before) for the port of this link, n its MAVLink instance"),
    MAV_AUTOPILOT_PX4: ("PX4: stream SCALED_PRESSURE",
                        "PX4: 'mavlink stream -d <port> -s SCALED_PRESSURE -r 10' (e.g. in "
                        "etc/extras.txt on the SD card) for the port of this link"),
}
GENERIC_HINT = ("send SCALED_PRESSURE",
                "make the reference send SCALED_PRESSURE (ArduPilot: MAVn_RAW_SENS or "
                "SRn_RAW_SENS; PX4: mavlink stream -s SCALED_PRESSURE; a script: at 5-20 Hz)")
CAN_HINT = ("check the DroneCAN node",
            "check the DroneCAN node publishes uavcan.equipment.air_data.StaticPressure on "
            "this bus (and its node id)")


class ReferenceLink:
    """The reference's own link: call :meth:`handle` for every message received on it
    (True: the reference's pressure, for the pipeline) and :meth:`poll` every turn;
    :meth:`pop_events` has what to say."""

    def __init__(self, backend: Backend, cfg: LinkConfig, identity: Identity,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.backend = backend
        self.cfg = cfg
        self.identity = identity
        self.clock = clock
        self.can = backend.name == "can"
        self.rates = RateMeter()
        self.events: list[tuple[str, str]] = []
        self.system: tuple[int, int] | None = None  # the reference's real ids
        self.autopilot: int | None = None  # its HEARTBEAT's autopilot, if any
        self.opened_at = clock()
        self.asks = 0
        self.refused = False
        self.ignored = 0  # other systems on this link
        self.last_pressure = -math.inf
        self._asked_at = -math.inf
        self._last_hb_sent = -math.inf
        self._warned = False
        self._silent = False

    def _event(self, kind: str, text: str, detail: str | None = None) -> None:
        log.warning("%s", detail or text)
        self.events.append((kind, text))

    def pop_events(self) -> list[tuple[str, str]]:
        ev, self.events = self.events, []
        return ev

    def describe(self) -> str | None:
        """Who the reference is ("sys 42 comp 1 (own link)", "DroneCAN node 42")."""
        if self.system is None:
            return None
        if self.can:
            return f"DroneCAN node {self.system[1]}"
        return self.identity.reference_label() or f"sys {self.system[0]} comp {self.system[1]}"

    def hint(self) -> tuple[str, str]:
        """(short, long) of what to set on the reference so that it streams."""
        if self.can:
            return CAN_HINT
        return HINTS.get(self.autopilot or -1, GENERIC_HINT)

    # -- receiving ---------------------------------------------------------------------------
    def handle(self, rx: Arrival) -> bool:
        msg = rx.msg
        try:
            kind = msg.get_type()
            ids = (msg.get_srcSystem(), msg.get_srcComponent())
        except (AttributeError, TypeError):
            return False
        if kind in BARO_TYPES:
            if self.system is None:
                self._found(ids, rx.t)
            if ids != self.system:
                self.ignored += 1
                return False
            self.rates.tick("SCALED_PRESSURE", rx.t)
            self.last_pressure = rx.t
            self.backend.pin("reference", *ids)
            if self._silent:
                self._silent = False
                self._event("reference", "ref: pressure back")
            return True
        if kind == "HEARTBEAT":
            if getattr(msg, "type", None) in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
                return False
            if self.system is None:
                self._found(ids, rx.t)
            if ids == self.system:
                self.autopilot = getattr(msg, "autopilot", None)
                self.backend.pin("reference", *ids)
            return False
        if kind == "COMMAND_ACK" and ids == self.system and \
                getattr(msg, "command", None) == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = getattr(msg, "result", -1)
            if result != MAV_RESULT_ACCEPTED and not self.refused:
                self.refused = True
                if self.last_pressure > -math.inf:  # it streams anyway: nothing to set
                    log.info("the reference (%s) refused SET_MESSAGE_INTERVAL (result %s) "
                             "but streams SCALED_PRESSURE", self.describe(), result)
                    return False
                short, detail = self.hint()
                self._event("reference", f"ref refused: {short}",
                            f"the reference ({self.describe()}) refused SCALED_PRESSURE at "
                            f"{self.cfg.reference_rate_hz:g} Hz (result {result}): {detail}")
        return False

    def _found(self, ids: tuple[int, int], t: float) -> None:
        self.system = ids
        log.info("reference link: system %d component %d", *ids)
        self.backend.pin("reference", *ids)  # before asking: the request must reach it
        self._ask(t)

    # -- sending -----------------------------------------------------------------------------
    def _ask(self, t: float) -> None:
        """SET_MESSAGE_INTERVAL for SCALED_PRESSURE to the reference."""
        if self.can or self.system is None or self.asks >= MAX_ASKS or self.refused:
            return
        self.asks += 1
        self._asked_at = t
        rate = self.cfg.reference_rate_hz
        try:
            self.backend.send(
                "COMMAND_LONG", target_system=self.system[0], target_component=self.system[1],
                command=MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=min(self.asks - 1, 255),
                param1=float(msg_id("SCALED_PRESSURE")),
                param2=1e6 / rate if rate > 0 else -1.0, param3=0.0, param4=0.0, param5=0.0,
                param6=0.0, param7=0.0)
        except (OSError, ValueError) as exc:
            log.debug("reference request failed: %s", exc)

    def _heartbeat(self, t: float) -> None:
        self._last_hb_sent = t
        try:
            self.backend.send("HEARTBEAT", type=MAV_TYPE_ONBOARD_CONTROLLER,
                              autopilot=MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
                              system_status=MAV_STATE_ACTIVE, mavlink_version=3)
        except (OSError, ValueError) as exc:
            log.debug("reference heartbeat failed: %s", exc)

    def poll(self, t: float | None = None) -> None:
        t = self.clock() if t is None else t
        if not self.can and t - self._last_hb_sent >= 1.0:
            self._heartbeat(t)
        if self.last_pressure == -math.inf:  # nothing yet
            if self.system is not None and t - self._asked_at >= REASK_S:
                self._ask(t)
            if not self._warned and not self.refused and t - self.opened_at >= WARN_AFTER_S:
                self._warned = True  # (a refusal has said it already)
                short, detail = self.hint()
                who = self.describe() or "nothing heard"
                self._event("reference", f"ref none in {WARN_AFTER_S:g} s: {short}",
                            f"no SCALED_PRESSURE on the reference link within "
                            f"{WARN_AFTER_S:g} s ({who}): {detail}")
            return
        if t - self.last_pressure < SILENT_AFTER_S:
            return
        if not self._silent:
            self._silent = True
            self.asks = 0  # a board that rebooted forgot the interval: ask again
            self._event("reference", f"ref silent {SILENT_AFTER_S:g} s",
                        f"the reference ({self.describe()}) has been silent for "
                        f"{SILENT_AFTER_S:g} s")
        if t - self._asked_at >= REASK_S:
            self._ask(t)

    def rate(self, now: float) -> float:
        return self.rates.rate("SCALED_PRESSURE", now)
