"""Stream selection: which IMU, barometer and attitude stream feeds the filter, and failover.

The selection window (:class:`SelectionWindow`) holds the first messages until every
stream on offer has been seen.

A vehicle often sends one quantity in several streams (HIGHRES_IMU and RAW_IMU, a second
barometer, ATTITUDE and ATTITUDE_QUATERNION). Exactly one stream of each kind feeds the
estimator; :class:`StreamSelector` makes that choice for one kind, once for all three:

* **First choice**, from what arrived in the selection window: the best message type by
  the kind's order of preference (:mod:`companion.mavlink`), the vehicle's own component
  first, then the stream with the most messages, then the first heard.
* **Failover**: the selected stream stays; another one takes over only when the selected
  stream has been silent for ``silent_s`` while the other kept arriving (``min_count``
  messages since the selected stream's last one) — a joint outage (link loss, reboot) is no
  reason to switch.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from companion.mavlink import ATTITUDE_TYPES, BARO_TYPES, IMU_TYPES, Message

log = logging.getLogger(__name__)

Key = tuple[str, int, int]  # (message type, sysid, compid)
KIND = {**dict.fromkeys(IMU_TYPES, "imu"), **dict.fromkeys(BARO_TYPES, "baro"),
        **dict.fromkeys(ATTITUDE_TYPES, "attitude")}
Held = tuple[float | None, Message]  # (receive time, message)
HOLD_MAX = 20_000  # messages held in the selection window at most ...
HOLD_MAX_WITHOUT_IMU = 200_000  # ... and while no vehicle IMU has appeared at all

OTHER_COMPONENT_RANK = 10  # a stream from another component of the vehicle ranks after all own

# what offer() says about a message
CURRENT = 0  # from the selected stream: use it
FIRST = 1  # the first stream of this kind: now selected, use it
SWITCHED = 2  # the selected stream fell silent: this one took over, use it
OTHER = 3  # another stream: do not use it


GAP_MIN_S = 1.0  # a silence shorter than this is never a gap of a stream ...
GAP_PERIODS = 5.0  # ... nor one shorter than this many of its mean periods
GAP_JUDGED_AFTER = 10  # periods heard before a silence can be judged a gap
GAPS_KEPT = 8  # the largest gaps of a stream kept for the report


@dataclass(slots=True)
class StreamInfo:
    """Arrivals of one (type, sysid, compid) stream: counts, the span heard, and its gaps
    (silences longer than :data:`GAP_MIN_S` and :data:`GAP_PERIODS` mean periods), so that
    its rate is that of the spans where it is present."""

    count: int = 0
    used: int = 0
    first_recv: float = math.nan
    last_recv: float = math.nan
    gaps: int = 0
    gap_s: float = 0.0  # time spent in gaps
    largest_gaps: list[tuple[float, float]] = field(default_factory=list)  # (start, length)

    def silence(self, t: float, dt: float) -> None:
        """The stream was silent for ``dt`` (> GAP_MIN_S) before ``t``: a gap when that is
        long for its own rate (called by the arrival bookkeeping, rarely)."""
        n = self.count - 2 - self.gaps  # periods before this one, gaps left out
        span = self.last_recv - self.first_recv - self.gap_s
        mean = span / n if n > 0 and span > 0 else 0.0
        if n < GAP_JUDGED_AFTER or dt <= GAP_PERIODS * mean:
            return  # too few periods heard to know its rate; or no longer than it says
        self.gaps += 1
        self.gap_s += dt
        gaps = self.largest_gaps
        gaps.append((t - dt, dt))
        if len(gaps) > GAPS_KEPT:
            gaps.sort(key=lambda g: -g[1])
            del gaps[GAPS_KEPT:]

    def rate_hz(self) -> float:
        """Messages per second over the spans where the stream is present."""
        span = self.last_recv - self.first_recv - self.gap_s
        n = self.count - 1 - self.gaps
        return n / span if n > 0 and span > 0 else 0.0


class StreamSelector:
    """The selected stream of one kind (``name``: "IMU", "barometer", "attitude")."""

    __slots__ = ("_last_current", "_since", "current", "min_count", "name", "priority",
                 "silent_s", "switches")

    def __init__(self, name: str, types: Sequence[str], silent_s: float,
                 min_count: int = 5) -> None:
        self.name = name
        self.priority: Mapping[str, int] = {t: i for i, t in enumerate(types)}
        self.silent_s = silent_s
        self.min_count = min_count
        self.current: Key | None = None
        self.switches = 0
        self._last_current = -math.inf
        self._since: dict[Key, int] = {}

    def rank(self, key: Key, vehicle_compid: int | None) -> int:
        """Order of preference of a stream (lower is better)."""
        own = vehicle_compid is None or key[2] == vehicle_compid
        return self.priority[key[0]] + (0 if own else OTHER_COMPONENT_RANK)

    def choose(self, counts: Mapping[Key, int], vehicle_compid: int | None,
               heard_at: float | None) -> Key | None:
        """The first choice among the streams heard (``counts``: messages per stream, in
        the order first heard); ``heard_at``: when the window started (receive clock), so
        that no failover can happen before the chosen stream had its chance."""
        order = {k: i for i, k in enumerate(counts)}
        best = min(counts, default=None,
                   key=lambda k: (self.rank(k, vehicle_compid), -counts[k], order[k]))
        if best is not None:
            self._select(best, heard_at)
        return best

    def offer(self, key: Key, recv_t: float | None) -> int:
        """A message of stream ``key`` arrived (``recv_t``: receive time, None without a
        receive clock): CURRENT, FIRST, SWITCHED or OTHER."""
        cur = self.current
        if key == cur:
            self._heard(recv_t)
            return CURRENT
        if cur is None:
            self._select(key, recv_t)
            return FIRST
        if recv_t is None:
            return OTHER
        n = self._since.get(key, 0) + 1
        self._since[key] = n
        if n >= self.min_count and recv_t - self._last_current > self.silent_s:
            self.switches += 1
            log.warning("%s stream %s silent: switching to %s", self.name, cur[0], key[0])
            self._select(key, recv_t)
            return SWITCHED
        return OTHER

    def _select(self, key: Key, recv_t: float | None) -> None:
        if self.current is None:
            log.info("%s: %s (system %d component %d)", self.name, *key)
        self.current = key
        self._heard(recv_t)

    def _heard(self, recv_t: float | None) -> None:
        if recv_t is not None:
            self._last_current = recv_t
        if self._since:
            self._since.clear()


class SelectionWindow:
    """The first ``window_s`` of a stream: every message is held from the vehicle's first
    IMU message until the window has passed (receive time) or :data:`HOLD_MAX` messages
    are held, so that the first choice sees every stream on offer; then the held messages
    are processed in order. Without any vehicle IMU, holding stops after
    :data:`HOLD_MAX_WITHOUT_IMU` messages."""

    __slots__ = ("deadline", "held", "open", "window_s")

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self.open = True
        self.deadline: float | None = None
        self.held: list[Held] = []

    def start(self, recv_t: float | None) -> None:
        """The vehicle's first IMU message arrived: the window runs from here."""
        if self.deadline is None:
            self.deadline = (recv_t if recv_t is not None else 0.0) + self.window_s

    def hold(self, recv_t: float | None, msg: Message) -> bool:
        """Hold one message; True when the window is over (decide now)."""
        self.held.append((recv_t, msg))
        n = len(self.held)
        if self.deadline is not None and ((recv_t is not None and recv_t >= self.deadline)
                                          or n >= HOLD_MAX):
            return True
        return n >= HOLD_MAX_WITHOUT_IMU

    def close(self, vehicle: tuple[int, int] | None
              ) -> tuple[dict[str, dict[Key, int]], float | None, list[Held]]:
        """End the window: the vehicle's streams heard per kind ("imu", "baro", "attitude";
        messages per stream, in the order first heard; an IMU only from the vehicle's own
        component), when the window started, and the held messages."""
        self.open = False
        counts: dict[str, dict[Key, int]] = {"imu": {}, "baro": {}, "attitude": {}}
        for _, msg in self.held:
            name = msg.get_type()
            key = (name, msg.get_srcSystem(), msg.get_srcComponent())
            if vehicle is None or key[1] != vehicle[0]:
                continue
            kind = KIND.get(name)
            if kind is None or (kind == "imu" and key[2] != vehicle[1]):
                continue
            counts[kind][key] = counts[kind].get(key, 0) + 1
        held, self.held = self.held, []
        started = self.deadline - self.window_s if self.deadline is not None else None
        if started is None and held and held[-1][0] is not None:
            started = held[-1][0]
        return counts, started, held
