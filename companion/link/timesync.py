"""TIMESYNC with the autopilot: its requests answered on our clock, its clock estimated.

The autopilot's requests (``tc1 = 0``) are answered at once with ``tc1`` = our
``time.monotonic_ns()`` and ``ts1`` echoed: that is the clock PX4 maps our time stamps
through, so every time we send must be on it. Answers are rate-limited (a token bucket of
:data:`ANSWER_RATE_HZ`): a flood of requests gets no flood of answers.

Our own requests (every :data:`PERIOD_S`) give samples of the autopilot's clock: for a reply
that took ``rtt`` to come back, the autopilot's ``tc1`` was read about half-way, so
``offset = tc1 − (ts1 + now)/2`` (autopilot − companion) with an error of at most ``rtt/2``.
The model is a line, offset(t) = a + b·t — the offset *and* the rate at which the two
clocks drift apart (a crystal's ppm, a simulator running a few % slow):

* replies whose round trip is well above the smallest recent one are outliers (a queue, a
  retransmission) and are not used (:data:`RTT_KEEP`);
* the window of :data:`FIT_WINDOW_S` is cut into bins of :data:`BIN_S`; the reply with the
  smallest round trip of each bin is its point (the least asymmetric one);
* a Theil–Sen line through the points (the median of the pairwise slopes: one wild point
  cannot tilt it); before :data:`RATE_AFTER_S` of points, the offset alone;
* the mapping published (:meth:`Timesync.companion_to_autopilot`) **never jumps**: a new fit
  is joined by slewing at most :data:`SLEW` s per s from where the old one was; only a
  reply beyond :data:`STEP_S` from it (the autopilot's clock was set) steps it, forgets the
  samples of the old clock and is counted in the health's ``steps``.

Round trips of seconds (a slow radio) only widen the bound on each sample; the pending
requests are kept for :data:`MAX_PENDING` periods.

**Arrival times.** Where the transport stamps each message as it arrives (the kernel's
stamps, :mod:`companion.io.arrival_stamps`), a reply's round trip ends at its arrival,
not when the loop read it. The autopilot's requests are answered when they are read —
PX4 uses only round trips under 10 ms (``MAX_RTT_SAMPLE``), so the loop must read them
promptly: :class:`RequestCadence` learns when the next request will come (PX4 sends them
at a steady 10 Hz in onboard mode) for the loop's batched receive to be awake for it, and
the delay of every answer (read − arrival) is kept (:attr:`Timesync.answer_delays`).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.io.transport import Backend
from companion.mavlink import Message

PERIOD_S = 0.5  # our own requests
MAX_PENDING = 64  # requests awaiting their reply (round trips up to 32 s)
ANSWER_RATE_HZ = 50.0  # the autopilot's requests answered at most this often ...
ANSWER_BURST = 20  # ... with this many at once
FIT_WINDOW_S = 120.0
BIN_S = 5.0
RATE_AFTER_S = 10.0  # points spanning this long before the rate is fitted
RTT_KEEP = 1.5  # replies with a round trip above RTT_KEEP × the smallest (+1 ms) are outliers
SLEW = 0.005  # s per s: how fast the published mapping moves to a new fit
STEP_S = 0.5  # a discrepancy this large is a step (the autopilot's clock was set)
MAX_RATE = 0.1  # a fitted rate beyond ±10 % is not believed
CADENCE_INTERVALS = 8  # request intervals the cadence is learned from ...
CADENCE_MIN_S, CADENCE_MAX_S = 0.01, 30.0  # ... between these (PX4 0.1 s, ArduPilot 10 s)
CADENCE_JITTER_S = 0.002  # ... steady when their median deviation is within this ...
CADENCE_JITTER_SHARE = 0.005  # ... or this share of the interval, if more
CADENCE_QUIET_S = 3.0  # no request for this long (or 2 intervals): none are sent now
REQUEST_LEAD_S = 0.002  # awake this long before a request is due (+ 2 deviations) ...
REQUEST_MISS_S = 0.005  # ... until it is this late (+ 3 deviations): then it is missed


@dataclass(slots=True, frozen=True)
class TimesyncHealth:
    """How far the mapping can be trusted (for the output gate and the status)."""

    replies: int  # replies to our requests, in all
    points: int  # bins in the current fit
    rtt_min_s: float  # smallest round trip in the window (nan: none)
    offset_s: float  # autopilot − companion now (nan: no estimate)
    rate_ppm: float  # how much faster the autopilot's clock runs (ppm)
    residual_s: float  # spread of the points around the line (median absolute)
    converged: bool  # rate fitted over RATE_AFTER_S, round trips small against the window
    last_reply_age_s: float  # since the last reply (inf: none)
    steps: int  # times the mapping stepped instead of slewing
    generation: int  # +1 at every reset (a reboot): mappings of different generations differ


class _Line:
    """offset(t) = a + b·(t − t0) (seconds)."""

    __slots__ = ("a", "b", "t0")

    def __init__(self, a: float, b: float, t0: float) -> None:
        self.a, self.b, self.t0 = a, b, t0

    def __call__(self, t: float) -> float:
        return self.a + self.b * (t - self.t0)


class RequestCadence:
    """When the autopilot's next TIMESYNC request will arrive: its requests come at a
    steady rate (PX4 onboard: 10 Hz, PX4 SITL ~50 Hz; ArduPilot: every 10 s), learned from
    the median of the last :data:`CADENCE_INTERVALS` intervals between arrivals and their
    median deviation (which widens the window the loop is awake in)."""

    __slots__ = ("_intervals", "last")

    def __init__(self) -> None:
        self._intervals: collections.deque[float] = collections.deque(
            maxlen=CADENCE_INTERVALS)
        self.last = -math.inf

    def heard(self, t: float) -> None:
        """A request arrived at ``t`` (s, our clock)."""
        if not math.isfinite(t):
            return
        dt = t - self.last
        if dt <= 0.0:
            return
        if dt <= CADENCE_MAX_S:
            self._intervals.append(dt)
        else:
            self._intervals.clear()  # a pause: learned again
        self.last = t

    def steady(self) -> tuple[float, float] | None:
        """(interval, median deviation) of steady requests (s), or None when they are not
        (too few, or scattered beyond :data:`CADENCE_JITTER_S` /
        :data:`CADENCE_JITTER_SHARE`)."""
        iv = self._intervals
        if len(iv) < 3:
            return None
        s = sorted(iv)
        p = s[len(s) // 2]
        mad = sorted(abs(x - p) for x in s)[len(s) // 2]
        if (not CADENCE_MIN_S <= p <= CADENCE_MAX_S
                or mad > max(CADENCE_JITTER_S, CADENCE_JITTER_SHARE * p)):
            return None
        return p, mad

    def awake_from(self, now: float) -> float | None:
        """From when the loop must be awake for the next request not yet missed (its
        expected arrival less :data:`REQUEST_LEAD_S` and two deviations; missed once it is
        :data:`REQUEST_MISS_S` and three deviations late); ``-inf`` while requests come
        but not at a steady rate (the next may come any moment); None when none have come
        for :data:`CADENCE_QUIET_S` or two intervals."""
        st = self.steady()
        quiet = max(CADENCE_QUIET_S, 2.0 * st[0]) if st is not None else CADENCE_QUIET_S
        if now - self.last > quiet:
            return None
        if st is None:
            return -math.inf
        p, mad = st
        miss = REQUEST_MISS_S + 3.0 * mad
        k = max(1, math.ceil((now - miss - self.last) / p))
        return self.last + k * p - REQUEST_LEAD_S - 2.0 * mad


class Timesync:
    """The TIMESYNC exchange on one link (``clock_ns``: our monotonic clock)."""

    __slots__ = ("_backend", "_clock_ns", "_corr", "_corr_t", "_fit", "_last_reply",
                 "_last_sent", "_points", "_samples", "_tokens", "_tokens_t", "answer",
                 "answer_delays", "answered", "cadence", "generation", "pending", "replies",
                 "steps", "unanswered")

    def __init__(self, backend: Backend, clock_ns: Callable[[], int], answer: bool = True
                 ) -> None:
        self._backend = backend
        self._clock_ns = clock_ns
        self.answer = answer
        self.answered = 0  # the autopilot's requests we answered
        self.unanswered = 0  # ... and those beyond the answer rate
        self.cadence = RequestCadence()  # when the autopilot's next request comes
        self.answer_delays: collections.deque[float] = collections.deque(maxlen=4096)
        self.replies = 0  # replies to our requests
        self.steps = 0
        self.generation = 0
        self._tokens = float(ANSWER_BURST)
        self._tokens_t = -math.inf
        self._last_sent = -math.inf
        self.pending: collections.OrderedDict[int, float] = collections.OrderedDict()
        self._samples: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=int(FIT_WINDOW_S / PERIOD_S) * 2)  # (t mid, offset, rtt), seconds
        self._points = 0
        self._fit: _Line | None = None
        self._corr = 0.0  # published − fit, at _corr_t; slewed towards 0
        self._corr_t = 0.0
        self._last_reply = -math.inf

    def reset(self) -> None:
        """Forget the exchange (the autopilot rebooted: its clock starts over)."""
        self.pending.clear()
        self._samples.clear()
        self._fit = None
        self._corr = 0.0
        self._points = 0
        self.generation += 1

    # ------------------------------------------------------------------ the exchange
    def handle(self, msg: Message, arrival_ns: int | None = None) -> None:
        """A TIMESYNC from the autopilot: its request, or the reply to one of ours.
        ``arrival_ns``: when it arrived on ``clock_ns``'s clock, where the transport
        stamps arrivals (None: now)."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        now_ns = self._clock_ns()
        arrived_ns = now_ns if arrival_ns is None else min(arrival_ns, now_ns)
        if tc1 == 0:
            self.cadence.heard(arrived_ns * 1e-9)
            if self.answer and self._answer(ts1):
                self.answer_delays.append((now_ns - arrived_ns) * 1e-9)
            return
        sent = self.pending.pop(ts1, None)
        if sent is None:
            return  # a reply to someone else's request (or a stale one)
        now_ns = arrived_ns
        rtt = now_ns - ts1
        if rtt < 0:
            return
        mid_ns = (ts1 + now_ns) / 2.0
        self.add_sample(mid_ns * 1e-9, (tc1 - mid_ns) * 1e-9, rtt * 1e-9)

    def _answer(self, ts1: int) -> bool:
        now = self._clock_ns() * 1e-9
        self._tokens = min(float(ANSWER_BURST),
                           self._tokens + (now - self._tokens_t) * ANSWER_RATE_HZ)
        self._tokens_t = now
        if self._tokens < 1.0:
            self.unanswered += 1
            return False
        self._tokens -= 1.0
        self._backend.send("TIMESYNC", tc1=self._clock_ns(), ts1=ts1)
        self.answered += 1
        return True

    def request_awake_from(self, now: float) -> float | None:
        """From when the loop must be awake for the autopilot's next request (s; see
        :meth:`RequestCadence.awake_from`), or None when it sends none we answer."""
        return self.cadence.awake_from(now) if self.answer else None

    def poll(self, t: float) -> None:
        """Send our own request every :data:`PERIOD_S`."""
        if t - self._last_sent < PERIOD_S:
            return
        self._last_sent = t
        ts1 = self._clock_ns()
        self.pending[ts1] = t
        while len(self.pending) > MAX_PENDING:
            self.pending.popitem(last=False)
        self._backend.send("TIMESYNC", tc1=0, ts1=ts1)

    # ------------------------------------------------------------------ the model
    def add_sample(self, t: float, offset: float, rtt: float) -> None:
        """One reply: at our time ``t`` (s, mid-way) the autopilot's clock read ``t +
        offset``, measured with a round trip of ``rtt`` s."""
        if not (math.isfinite(t) and math.isfinite(offset) and math.isfinite(rtt)) or rtt < 0:
            return
        self.replies += 1
        self._last_reply = t
        published = self.offset_at(t)
        if published is not None and rtt < STEP_S and abs(offset - published) > STEP_S:
            # the autopilot's clock was set: the old samples say nothing of the new clock
            self.steps += 1
            self._samples.clear()
            self._fit = None
        self._samples.append((t, offset, rtt))
        while self._samples and self._samples[0][0] < t - FIT_WINDOW_S:
            self._samples.popleft()
        self._refit(t)

    def _points_now(self) -> list[tuple[float, float, float]]:
        """The min-round-trip sample of each bin, outliers by round trip left out."""
        samples = self._samples
        rtt_min = min(s[2] for s in samples)
        keep = RTT_KEEP * rtt_min + 0.001
        best: dict[int, tuple[float, float, float]] = {}
        for s in samples:
            if s[2] > keep:
                continue
            k = int(s[0] // BIN_S)
            b = best.get(k)
            if b is None or s[2] < b[2]:
                best[k] = s
        return [best[k] for k in sorted(best)]

    def _refit(self, t: float) -> None:
        pts = self._points_now()
        self._points = len(pts)
        if pts[-1][0] - pts[0][0] >= RATE_AFTER_S and len(pts) >= 3:
            slopes = sorted((q[1] - p[1]) / (q[0] - p[0]) for i, p in enumerate(pts)
                            for q in pts[i + 1:] if q[0] - p[0] > 1e-3)
            b = slopes[len(slopes) // 2] if slopes else 0.0
            if not abs(b) <= MAX_RATE:
                b = 0.0
        else:
            b = 0.0
        t0 = pts[-1][0]
        a = sorted(p[1] - b * (p[0] - t0) for p in pts)[len(pts) // 2]
        new = _Line(a, b, t0)
        old = self._fit
        if old is None:
            self._fit, self._corr, self._corr_t = new, 0.0, t
            return
        corr = old(t) + self._correction(t) - new(t)
        self._fit, self._corr, self._corr_t = new, corr, t

    def _correction(self, t: float) -> float:
        """published − fit at our time ``t``: slewed towards 0 at :data:`SLEW`."""
        c = self._corr
        if c == 0.0:
            return 0.0
        left = abs(c) - SLEW * max(0.0, t - self._corr_t)
        return math.copysign(left, c) if left > 0 else 0.0

    def offset_at(self, t: float) -> float | None:
        """autopilot − companion (s) at our time ``t``, as published (None: no estimate)."""
        fit = self._fit
        if fit is None:
            return None
        return fit(t) + self._correction(t)

    def companion_to_autopilot(self, t: float) -> float | None:
        """The autopilot's clock (s) at our ``time.monotonic()`` time ``t``: continuous and
        monotonic in ``t`` (the published mapping never jumps; see :meth:`health`)."""
        off = self.offset_at(t)
        return None if off is None else t + off

    def autopilot_to_companion(self, ta: float) -> float | None:
        """Our ``time.monotonic()`` time at the autopilot's clock ``ta`` (s)."""
        fit = self._fit
        if fit is None:
            return None
        t = ta - fit.a  # a first guess, then fixed-point steps (|rate| ≤ 10 %)
        for _ in range(4):
            off = self.offset_at(t)
            if off is None:
                return None
            t = ta - off
        return t

    def health(self, now: float) -> TimesyncHealth:
        """The mapping's state at our time ``now``."""
        fit = self._fit
        samples = self._samples
        rtt_min = min((s[2] for s in samples), default=math.nan)
        resid = math.nan
        if fit is not None and samples:
            pts = self._points_now()
            r = sorted(abs(p[1] - fit(p[0])) for p in pts)
            resid = r[len(r) // 2]
        span = samples[-1][0] - samples[0][0] if samples else 0.0
        converged = (fit is not None and self._points >= 3 and span >= RATE_AFTER_S
                     and math.isfinite(rtt_min))
        off = self.offset_at(now)
        return TimesyncHealth(
            self.replies, self._points, rtt_min, off if off is not None else math.nan,
            fit.b * 1e6 if fit is not None else math.nan, resid, converged,
            now - self._last_reply, self.steps, self.generation)

    # the estimate in the units of the message (compatibility with the earlier API)
    @property
    def offset_ns(self) -> float:
        off = self.offset_at(self._last_reply) if self._fit is not None else None
        return off * 1e9 if off is not None else math.nan

    @property
    def rtt_ns(self) -> float:
        return min((s[2] for s in self._samples), default=math.nan) * 1e9
