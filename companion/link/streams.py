"""The streams asked of the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL) and the rates that arrive.

HIGHRES_IMU at ``imu_rate_hz`` (250: PX4 delivers less than asked), ATTITUDE at
``attitude_rate_hz``, SCALED_PRESSURE at ``pressure_rate_hz`` and LOCAL_POSITION_NED;
one command in flight at a time, each checked against its COMMAND_ACK (retried on
time-out). On ArduPilot, where HIGHRES_IMU exists only on large boards and is in no
default stream, RAW_IMU (then SCALED_IMU) is asked for when HIGHRES_IMU is refused or does
not arrive. The rates that actually arrive are measured (:class:`RateMeter`); streams that
do not arrive are asked for again.

Rate limits (whatever arrives, a storm of reboots or link losses cannot make the companion
flood the autopilot with commands): the whole set is asked for at most once per
:data:`MIN_SET_PERIOD_S` (a request that comes sooner waits for its turn), each command is
tried at most :data:`MAX_TRIES` times, and a single stream is asked again at most every
:data:`REASK_PERIOD_S`.
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.config import LinkConfig
from companion.io.transport import Backend
from companion.mavlink import (
    ARDUPILOT,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    Message,
    msg_id,
)

log = logging.getLogger(__name__)

IMU_FALLBACK = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU")  # asked for in this order (ArduPilot)
LOCAL_POSITION_RATE_HZ = 20.0
ACK_TIMEOUT_S = 0.5
MAX_TRIES = 4
STREAM_CHECK_AFTER_S = 3.0  # asked this long ago and not arriving: ask again / fall back
REASK_PERIOD_S = 5.0
MIN_SET_PERIOD_S = 5.0  # the whole set at most this often
RATE_WINDOW_S = 2.0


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
class StreamRequest:
    name: str
    rate_hz: float
    tries: int = 0
    acked: bool | None = None  # None: no answer yet; False: refused
    asked_at: float = -math.inf


class StreamRequests:
    """The set of stream requests towards one autopilot (see the module docstring).

    ``event(kind, text)`` reports what the companion should say ("ack", "rates")."""

    def __init__(self, backend: Backend, cfg: LinkConfig,
                 event: Callable[[str, str], None]) -> None:
        self.backend = backend
        self.cfg = cfg
        self.event = event
        self.requests: list[StreamRequest] = []
        self.inflight: StreamRequest | None = None
        self.target: tuple[int, int] | None = None  # the autopilot (sysid, compid)
        self.autopilot: str | None = None
        self.imu_fallback = 0  # index into IMU_FALLBACK being asked for
        self._last_check = -math.inf
        self._last_set = -math.inf
        self._deferred = False  # a set asked for too soon: done when its turn comes
        self.sets = 0  # sets asked for
        self.sets_deferred = 0
        self.commands = 0  # COMMAND_LONG sent

    def wanted(self) -> list[StreamRequest]:
        c = self.cfg
        imu = IMU_FALLBACK[self.imu_fallback] if self.autopilot == ARDUPILOT else "HIGHRES_IMU"
        return [
            StreamRequest(imu, c.imu_rate_hz),
            StreamRequest("ATTITUDE", c.attitude_rate_hz),
            StreamRequest("SCALED_PRESSURE", c.pressure_rate_hz),
            StreamRequest("LOCAL_POSITION_NED", LOCAL_POSITION_RATE_HZ),
        ]

    def ask_all(self, t: float, target: tuple[int, int], autopilot: str | None) -> None:
        """(Again) ask ``target`` for every stream: a new autopilot, a reboot, a link back
        (at most once per :data:`MIN_SET_PERIOD_S`; sooner, it waits for its turn)."""
        new_target = target != self.target
        self.target, self.autopilot = target, autopilot
        if not new_target and t - self._last_set < MIN_SET_PERIOD_S:
            if not self._deferred:
                self.sets_deferred += 1
            self._deferred = True
            return
        self._start_set(t)

    def _start_set(self, t: float) -> None:
        self._deferred = False
        self._last_set = t
        self.sets += 1
        self.requests = self.wanted()
        self.inflight = None
        self._last_check = t
        self.pump(t)

    def restart(self) -> None:
        """The autopilot rebooted: its defaults are back, so is our first IMU choice."""
        self.imu_fallback = 0

    def _ask_one(self, t: float, req: StreamRequest) -> None:
        if self.target is None:
            return
        interval_us = 1e6 / req.rate_hz if req.rate_hz > 0 else -1.0
        req.tries += 1
        req.asked_at = t
        self.inflight = req
        self.commands += 1
        self.backend.send(
            "COMMAND_LONG",
            target_system=self.target[0],
            target_component=self.target[1],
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

    def pump(self, t: float) -> None:
        """The next command: retry the one in flight after its time-out, else ask the
        next stream not asked yet (a deferred set starts when its turn has come)."""
        if self._deferred and t - self._last_set >= MIN_SET_PERIOD_S:
            self._start_set(t)
            return
        cur = self.inflight
        if cur is not None:
            if t - cur.asked_at < ACK_TIMEOUT_S:
                return
            if cur.tries < MAX_TRIES:
                self._ask_one(t, cur)
                return
            log.warning("no COMMAND_ACK for %s after %d tries", cur.name, cur.tries)
            self.inflight = None
        for req in self.requests:
            if req.acked is None and req.tries == 0:
                self._ask_one(t, req)
                return

    def _fall_back(self, req: StreamRequest) -> bool:
        """On ArduPilot, ask for the next IMU message instead of ``req``'s."""
        if not (req.name in IMU_FALLBACK and self.autopilot == ARDUPILOT
                and self.imu_fallback < len(IMU_FALLBACK) - 1):
            return False
        self.imu_fallback += 1
        req.name = IMU_FALLBACK[self.imu_fallback]
        req.tries, req.acked = 0, None
        return True

    def ack(self, msg: Message, t: float) -> None:
        """A COMMAND_ACK: the command in flight was accepted or refused."""
        if getattr(msg, "command", None) != MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        cur = self.inflight
        if cur is None:
            return
        result = getattr(msg, "result", -1)
        cur.acked = result == MAV_RESULT_ACCEPTED
        if not cur.acked:
            self.event("ack", f"{cur.name} {cur.rate_hz:g} Hz refused (result {result})")
            if self._fall_back(cur):
                self.event("rates", f"asking for {cur.name} instead")
        self.inflight = None
        self.pump(t)

    def check(self, t: float, rates: RateMeter) -> None:
        """Ask again for what does not arrive; on ArduPilot fall back from HIGHRES_IMU."""
        if t - self._last_check < REASK_PERIOD_S:
            return
        self._last_check = t
        if self.inflight is not None:
            return
        for req in self.requests:
            if t - req.asked_at < STREAM_CHECK_AFTER_S:
                continue
            if rates.rate(req.name, t) > 0.0:
                continue
            old = req.name
            if not any(rates.rate(k, t) > 0 for k in IMU_FALLBACK) and self._fall_back(req):
                self.event("rates", f"{old} does not arrive: asking for {req.name}")
            req.tries, req.acked = 0, None
        self.pump(t)
