"""TIMESYNC with the autopilot: its requests answered on our clock, our own offset estimate.

The autopilot's requests (``tc1 = 0``) are answered at once with ``tc1`` = our
``time.monotonic_ns()`` and ``ts1`` echoed: that is the clock PX4 maps our time stamps
through, so every time we send must be on it. We also send requests of our own and keep
an offset estimate (autopilot − companion, from the reply with the smallest round trip of
the last 20).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

from companion.io.transport import Backend
from companion.mavlink import Message

PERIOD_S = 0.5  # our own requests
MAX_PENDING = 20


class Timesync:
    """The TIMESYNC exchange on one link (``clock_ns``: our monotonic clock; offset =
    autopilot − companion, ns)."""

    __slots__ = ("_backend", "_clock_ns", "_last_sent", "_samples", "answer", "answered",
                 "offset_ns", "pending", "replies", "rtt_ns")

    def __init__(self, backend: Backend, clock_ns: Callable[[], int], answer: bool = True
                 ) -> None:
        self._backend = backend
        self._clock_ns = clock_ns
        self._last_sent = -math.inf
        self.answer = answer
        self.offset_ns = math.nan
        self.rtt_ns = math.nan
        self.answered = 0  # the autopilot's requests we answered
        self.replies = 0  # replies to our requests
        self.pending: dict[int, float] = {}  # ts1 → sent at (s)
        self._samples: collections.deque[tuple[float, float]] = collections.deque(maxlen=20)

    def reset(self) -> None:
        """Forget the exchange (the autopilot rebooted)."""
        self.offset_ns = self.rtt_ns = math.nan
        self.pending.clear()
        self._samples.clear()

    def _add(self, offset_ns: float, rtt_ns: float) -> None:
        self._samples.append((rtt_ns, offset_ns))
        self.rtt_ns, self.offset_ns = min(self._samples)
        self.replies += 1

    def handle(self, msg: Message) -> None:
        """A TIMESYNC from the autopilot: its request, or the reply to one of ours."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            if self.answer:
                self._backend.send("TIMESYNC", tc1=self._clock_ns(), ts1=ts1)
                self.answered += 1
            return
        sent = self.pending.pop(ts1, None)
        if sent is None:
            return  # a reply to someone else's request
        now_ns = self._clock_ns()
        rtt = now_ns - ts1
        if rtt < 0:
            return
        self._add(tc1 - (ts1 + now_ns) / 2.0, float(rtt))

    def poll(self, t: float) -> None:
        """Send our own request every :data:`PERIOD_S`."""
        if t - self._last_sent < PERIOD_S:
            return
        self._last_sent = t
        ts1 = self._clock_ns()
        self.pending[ts1] = t
        if len(self.pending) > MAX_PENDING:
            for k in sorted(self.pending)[:-MAX_PENDING]:
                del self.pending[k]
        self._backend.send("TIMESYNC", tc1=0, ts1=ts1)
