"""The clock models: the vehicle's boot clocks made continuous, and receive ↔ vehicle time.

They are pure models; :class:`companion.pipeline.authority.VehicleClock` owns them and is
what everything else asks:

:class:`Timeline` — one boot clock made continuous. An autopilot reboot makes its
``time_boot_ms`` / ``time_usec`` jump backwards; a glitch can make one timestamp jump
anywhere. A sample whose vehicle time goes back by more than ``back_tol_s``, or runs ahead
of the receive time elapsed by more than ``jump_tol_s`` (plus 10 %), is held as a candidate
(a jump of the receive clock alone is no vehicle event). Candidates that agree among
themselves — at least ``confirm`` of them, spanning ``confirm_span_s`` — may start a new
epoch, shifted so that the continuous vehicle time goes on by the receive-time gap (the
estimator then sees an ordinary gap), if no epoch started within ``min_epoch_gap_s`` and the
``approve`` hook agrees (the vehicle clock checks the other clock and the HEARTBEAT there).
Candidates that do not confirm, or are not approved, are dropped and counted; a sample
consistent with the current epoch ends a run of candidates. Smaller backwards steps
(duplicates, jitter) pass through: the vehicle clock drops them.

:class:`Unwrap` — ``time_boot_ms`` is a uint32 of milliseconds: it wraps after 49.7 days.
A step back by almost 2³² ms that matches the receive time elapsed is a wrap (the clock is
unwrapped), not a reboot.

A log without a receive clock (DataFlash, ULog) has its other streams as the witness: a
forward jump of the driving stream by more than ``log_jump_s`` is held too, and the first
other stream to speak decides — one that jumped as well makes it a pause of the whole log
(kept as a gap), one that did not makes it a jump of the driving stream alone, which then
starts a new epoch that continues by the stream's own sample period (never dead-reckoned
across). An other stream that no longer fits the driving stream's epoch continues on its
own history (:meth:`Timeline.follow_log`).

:class:`ClockMap` — a running map between the receive clock r (the tlog timestamp, or
``time.monotonic()`` live) and the vehicle clock v. The offset o = r − v is the transport
latency plus a clock offset that drifts: a crystal's ppm, or a simulator running at 0.95×
real time (a skew of 1/0.95 − 1 ≈ 5 %), or one run ten times faster (SITL's speed-up: the
receive clock then runs at a tenth of the vehicle's; up to 50× is believed). Latency is
never negative and mostly small, so the
*lower envelope* of o is the clock relation. Per window of ``window_s`` of vehicle time
the minimum offset is kept; a weighted least-squares line o(v) = a + b·(v − v_ref)
through the last ``windows`` minima (exponential forgetting, time constant
``memory_s``) tracks offset and skew; the current window's running minimum enters as a
provisional point, so the map is usable from the first samples. Then

    v(r) = (r − a + b·v_ref) / (1 + b).

A persistent step of the offset (a reboot, a link re-routing, a paused simulator) larger
than ``step_tol_s`` resets the model; isolated outliers are ignored and counted.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

REBOOT_BACKSTEP_S = 1.0  # the boot clock going back more than this is a reboot candidate
WRAP_MS_S = 2**32 / 1000.0  # time_boot_ms wraps after this many seconds (49.7 days)
LOG_JUMP_S = 10.0  # a log's clock going forward more than this between two samples is held
LOG_HOLD_MAX = 64  # samples held at most for another stream of a log to speak
MAX_PERIOD_S = 1.0  # the longest sample period a new epoch of a log continues by
# the receive clock's rate against the vehicle's that the map believes, dr/dv = 1 + b: a
# simulation run up to 50× faster than real time (SITL --speedup, PX4_SIM_SPEED_FACTOR)
# or 2× slower; a fit beyond (a log written as fast as it could be) is no clock relation
RECEIVE_RATE_MIN, RECEIVE_RATE_MAX = 1.0 / 50.0, 2.0

# approve(first candidate raw time, its receive time, receive time now) -> start the epoch?
Approve = Callable[[float, float | None, float | None], bool]


@dataclass(slots=True)
class TimelineStats:
    epochs: int = 0  # new epochs started (reboots or time jumps)
    dropped: int = 0  # samples dropped as unconfirmed jumps (incl. the confirming ones)
    refused: int = 0  # runs of candidates that agreed but were not allowed an epoch
    last_jump: tuple[float, float] | None = None  # boot time before and after the last epoch
    pauses: int = 0  # forward jumps of a whole log (every stream): kept as gaps
    realigned: int = 0  # samples of another stream placed by that stream's own history


class Timeline:
    """Vehicle boot time → continuous vehicle time over reboots and time jumps."""

    __slots__ = ("_c_first_raw", "_c_first_recv", "_c_last_raw", "_c_last_recv", "_c_n",
                 "_contradicted", "_last_cont", "_last_epoch_at", "_last_raw", "_last_recv",
                 "_own", "_period", "approve", "back_tol_s", "confirm", "confirm_span_s",
                 "jump_tol_s", "last_consistent_recv", "log_jump_s", "min_epoch_gap_s",
                 "shift", "stats")

    def __init__(self, jump_tol_s: float = 2.0, confirm: int = 5,
                 back_tol_s: float = REBOOT_BACKSTEP_S, confirm_span_s: float = 0.0,
                 min_epoch_gap_s: float = 0.0, approve: Approve | None = None,
                 log_jump_s: float = LOG_JUMP_S) -> None:
        self.jump_tol_s = jump_tol_s
        self.back_tol_s = back_tol_s
        self.log_jump_s = log_jump_s
        self.confirm = confirm
        self.confirm_span_s = confirm_span_s
        self.min_epoch_gap_s = min_epoch_gap_s
        self.approve = approve
        self.shift = 0.0  # continuous = raw + shift
        self._last_raw: float | None = None
        self._last_recv = 0.0
        self._last_cont = 0.0
        self._last_epoch_at = -math.inf  # receive (a log: continuous) time of the last epoch
        self.last_consistent_recv = -math.inf  # a sample of the current epoch arrived then
        self._c_n = 0  # candidates held: count, first and last (raw, receive time)
        self._c_first_raw = self._c_first_recv = self._c_last_raw = self._c_last_recv = 0.0
        self._period = 1e-3  # the driving stream's last sample period (a log's new epoch)
        self._contradicted = False  # another stream of a log spoke on the old time
        self._own: dict[object, tuple[float, float]] = {}  # a log's streams: (raw, cont)
        self.stats = TimelineStats()

    @property
    def last_raw(self) -> float | None:
        return self._last_raw

    @property
    def last_recv(self) -> float:
        return self._last_recv

    @property
    def candidates(self) -> int:
        return self._c_n

    @property
    def candidates_since(self) -> float | None:
        """Receive time of the first candidate held (None: none held)."""
        return self._c_first_recv if self._c_n else None

    def _drop_candidates(self) -> None:
        self.stats.dropped += self._c_n
        self._c_n = 0
        self._contradicted = False

    def map(self, t_raw: float, recv: float | None, drive: bool = True) -> float | None:
        """Continuous vehicle time of a sample, or None when it is held or dropped.

        ``recv`` is the receive time (None: no receive clock, e.g. a DataFlash log — then
        only backwards jumps larger than ``back_tol_s`` count). ``drive``: this stream may
        start a new epoch (the IMU); other streams only follow.
        """
        if not math.isfinite(t_raw):
            return None
        last = self._last_raw
        r = recv if recv is not None else 0.0
        if last is None:
            self._last_raw, self._last_recv = t_raw, r
            self._last_cont = t_raw + self.shift
            if recv is not None:
                self.last_consistent_recv = recv
            return self._last_cont
        if recv is None:
            # a log: no receive clock to say how much time passed; a jump far forward is
            # held until another stream confirms or contradicts it
            consistent = last - self.back_tol_s < t_raw <= last + self.log_jump_s
            if not drive and self._held_forward():
                if t_raw >= self._c_first_raw - self.jump_tol_s:
                    last = self._pause()  # another stream jumped too: the whole log paused
                    consistent = last - self.back_tol_s < t_raw <= last + self.log_jump_s
                elif consistent:
                    self._contradicted = True  # it did not: the driving stream jumped
        else:
            # the vehicle clock may not go back, nor run ahead of the receive clock (which
            # may itself jump: a host clock step is no vehicle event)
            dr = recv - self._last_recv
            dv = t_raw - last
            consistent = -self.back_tol_s <= dv <= max(dr, 0.0) + self.jump_tol_s + 0.1 * abs(dr)
        if consistent:
            if recv is not None and recv > self.last_consistent_recv:
                self.last_consistent_recv = recv
            if drive:
                if self._c_n:  # the held candidates were outliers after all
                    self._drop_candidates()
                if t_raw > last:
                    if t_raw - last <= MAX_PERIOD_S:
                        self._period = t_raw - last
                    self._last_raw, self._last_recv = t_raw, r
                    self._last_cont = t_raw + self.shift
            return t_raw + self.shift
        if not drive:
            self.stats.dropped += 1
            return None
        if self._c_n:
            ok = (t_raw >= self._c_last_raw - 1e-6) and (
                t_raw - self._c_last_raw <= self.log_jump_s if recv is None
                else abs((t_raw - self._c_last_raw) - (r - self._c_last_recv)) <= self.jump_tol_s)
            if not ok:
                self._drop_candidates()
        if not self._c_n:
            self._c_first_raw, self._c_first_recv = t_raw, r
        self._c_n += 1
        self._c_last_raw, self._c_last_recv = t_raw, r
        span = (r - self._c_first_recv) if recv is not None else (t_raw - self._c_first_raw)
        if self._c_n < self.confirm or span < self.confirm_span_s:
            return None
        if recv is None and self._held_forward() and not self._contradicted:
            # a log's clock jumped forward: a new epoch only when another stream says the
            # driving stream jumped alone; none speaking for long is a pause of the log
            if self._c_n < LOG_HOLD_MAX:
                return None
            return self._pause(keep_last=True) + self.shift
        self._contradicted = False
        # confirmed: a new epoch, if one may start now (a log: on the continuous time, as
        # its boot time goes back at every reboot)
        now = r if recv is not None else self._last_cont
        if now - self._last_epoch_at < self.min_epoch_gap_s or (
                self.approve is not None
                and not self.approve(self._c_first_raw,
                                     self._c_first_recv if recv is not None else None, recv)):
            self.stats.refused += 1
            self._drop_candidates()
            return None
        # a new epoch continuing the continuous time by the receive-time gap (a log: by
        # the driving stream's own sample period)
        first_raw, first_recv = self._c_first_raw, self._c_first_recv
        gap = (first_recv - self._last_recv) if recv is not None else self._period
        gap = max(gap, 1e-3)
        self.shift = self._last_cont + gap - first_raw
        self.stats.epochs += 1
        self.stats.last_jump = (last, first_raw)
        self.stats.dropped += self._c_n - 1
        self._c_n = 0
        self._last_epoch_at = now
        self._last_raw, self._last_recv = t_raw, r
        self._last_cont = t_raw + self.shift
        if recv is not None:
            self.last_consistent_recv = recv
        return self._last_cont

    def _held_forward(self) -> bool:
        """A jump forward of a log's driving stream is held (not a step back)."""
        last = self._last_raw
        return bool(self._c_n) and last is not None and \
            self._c_first_raw > last + self.log_jump_s

    def _pause(self, keep_last: bool = False) -> float:
        """The held forward jump was the whole log's: a gap, kept as one (the held samples
        dropped, but the last with ``keep_last``). Returns the boot time the log goes on
        from."""
        raw = self._c_last_raw
        self.stats.pauses += 1
        self.stats.dropped += self._c_n - (1 if keep_last else 0)
        self._c_n = 0
        self._contradicted = False
        self._last_raw = raw
        self._last_cont = raw + self.shift
        return raw

    def follow_log(self, key: object, t_raw: float) -> float | None:
        """Continuous time of a sample of stream ``key`` (not the driving one) of a log
        without a receive clock: the driving stream's epoch when the sample fits it, else
        the stream's own history (the driving stream's clock jumped alone), else None."""
        t = self.map(t_raw, None, drive=False) if self._fits_log(t_raw) else None
        own = self._own.get(key)
        if t is None and own is not None and math.isfinite(t_raw):
            raw, cont = own
            if raw - self.back_tol_s < t_raw <= raw + self.log_jump_s:
                t = cont + (t_raw - raw)
                self.stats.realigned += 1
        if t is None:
            self.stats.dropped += 1
            return None
        if own is None or t_raw > own[0]:
            self._own[key] = (t_raw, t)
        return t

    def _fits_log(self, t_raw: float) -> bool:
        last = self._last_raw
        if last is None or not math.isfinite(t_raw):
            return last is None and math.isfinite(t_raw)
        if self._held_forward() and t_raw >= self._c_first_raw - self.jump_tol_s:
            return True  # confirms a held jump (a pause)
        return last - self.back_tol_s < t_raw <= last + self.log_jump_s

    def restart(self, shift: float) -> None:
        """Continue on the same continuous axis from ``shift`` (a new epoch of the other
        clock): the next sample is taken as it comes."""
        self.shift = shift
        self._last_raw = None
        self._c_n = 0
        self._contradicted = False


class Unwrap:
    """``time_boot_ms`` (as seconds) with its uint32 wraps undone (see the module
    docstring). Only plausible forward motion moves it on; anything else is left to the
    timeline to judge."""

    __slots__ = ("_last", "_last_recv", "offset", "tol_s", "wraps")

    def __init__(self, tol_s: float = 2.0) -> None:
        self.tol_s = tol_s
        self.offset = 0.0
        self.wraps = 0
        self._last: float | None = None
        self._last_recv: float | None = None

    def reset(self) -> None:
        """A new epoch (a reboot): the next sample starts afresh."""
        self._last = self._last_recv = None

    def _plausible(self, dv: float, recv: float | None) -> bool:
        if dv < -self.tol_s:
            return False
        if recv is None or self._last_recv is None:
            return True
        dr = recv - self._last_recv
        return dv <= max(dr, 0.0) + self.tol_s + 0.1 * abs(dr)

    def __call__(self, t_s: float, recv: float | None) -> float:
        last = self._last
        if last is None or not math.isfinite(t_s):
            if math.isfinite(t_s):
                self._last, self._last_recv = t_s, recv
            return t_s + self.offset
        if t_s < last - WRAP_MS_S / 2:  # back by almost 2^32 ms: wrapped?
            if self._plausible(t_s + WRAP_MS_S - last, recv):
                self.offset += WRAP_MS_S
                self.wraps += 1
                self._last, self._last_recv = t_s, recv
            return t_s + self.offset
        if t_s > last + WRAP_MS_S / 2:  # from before the last wrap, arriving late
            return t_s + self.offset - WRAP_MS_S
        if t_s >= last and self._plausible(t_s - last, recv):
            self._last, self._last_recv = t_s, recv
        return t_s + self.offset


@dataclass(slots=True)
class ClockStats:
    samples: int = 0
    outliers: int = 0  # samples far from the model (ignored)
    resets: int = 0  # persistent steps that restarted the model


class ClockMap:
    """Running receive-clock ↔ vehicle-clock map: lower envelope of r − v, with skew."""

    __slots__ = ("_a", "_b", "_cur_min", "_cur_r", "_cur_start", "_cur_v", "_mins",
                 "_off_count", "_off_first_v", "_ref", "_valid", "memory_s", "stats",
                 "step_tol_s", "window_s", "windows")

    def __init__(self, window_s: float = 0.5, windows: int = 60, memory_s: float = 20.0,
                 step_tol_s: float = 0.5) -> None:
        self.window_s = window_s
        self.windows = windows
        self.memory_s = memory_s
        self.step_tol_s = step_tol_s
        self.stats = ClockStats()
        self._reset_state()

    def _reset_state(self) -> None:
        self._mins: deque[tuple[float, float]] = deque(maxlen=self.windows)
        self._cur_start: float | None = None
        self._cur_min = math.inf
        self._cur_v = 0.0
        self._cur_r = 0.0
        self._a = 0.0
        self._b = 0.0
        self._ref = 0.0
        self._valid = False
        self._off_count = 0
        self._off_first_v = 0.0

    def reset(self) -> None:
        """Forget everything (the vehicle rebooted)."""
        self.stats.resets += 1
        self._reset_state()

    @property
    def valid(self) -> bool:
        return self._valid

    @property
    def skew(self) -> float:
        """d(r − v)/dv: 0 when both clocks run alike, ≈0.053 for a 0.95× simulator."""
        return self._b

    def offset_at(self, v: float) -> float:
        """Modelled r − v at vehicle time v (the minimum latency included)."""
        return self._a + self._b * (v - self._ref)

    def update(self, v: float, r: float) -> None:
        """One (vehicle time, receive time) pair of a vehicle message."""
        if not (math.isfinite(v) and math.isfinite(r)):
            return
        st = self.stats
        st.samples += 1
        o = r - v
        if self._valid:
            resid = o - self.offset_at(v)
            if abs(resid) > self.step_tol_s:
                # far from the model: an outlier, or the start of a lasting step
                if self._off_count == 0:
                    self._off_first_v = v
                self._off_count += 1
                if self._off_count >= 20 and v - self._off_first_v >= self.window_s:
                    self.reset()
                    self._start_window(v, o, r)
                    self._refit()
                else:
                    st.outliers += 1
                return
            self._off_count = 0
        if self._cur_start is None:
            self._start_window(v, o, r)
            self._refit()
            return
        if v - self._cur_start >= self.window_s or v < self._cur_start - self.window_s:
            self._mins.append((self._cur_v, self._cur_min))
            self._start_window(v, o, r)
            self._refit()
            return
        if o < self._cur_min:
            self._cur_min, self._cur_v, self._cur_r = o, v, r
            # refit at once while starting up, or when the new minimum undercuts the line
            if len(self._mins) < 2 or o < self.offset_at(v) - 0.002:
                self._refit()

    def _start_window(self, v: float, o: float, r: float) -> None:
        self._cur_start = v
        self._cur_min, self._cur_v, self._cur_r = o, v, r

    def _refit(self) -> None:
        """Weighted LS line through the window minima and the running one."""
        pts = list(self._mins)
        pts.append((self._cur_v, self._cur_min))
        v_last = pts[-1][0]
        if len(pts) == 1:
            self._a, self._b, self._ref = pts[0][1], 0.0, pts[0][0]
            self._valid = True
            return
        sw = swv = swo = 0.0
        for v, o in pts:
            w = math.exp(-(v_last - v) / self.memory_s)
            sw += w
            swv += w * v
            swo += w * o
        vm, om = swv / sw, swo / sw
        svv = svo = 0.0
        for v, o in pts:
            w = math.exp(-(v_last - v) / self.memory_s)
            dv = v - vm
            svv += w * dv * dv
            svo += w * dv * (o - om)
        b = svo / svv if svv > 1e-9 else 0.0
        if not (math.isfinite(b) and RECEIVE_RATE_MIN <= 1.0 + b <= RECEIVE_RATE_MAX):
            b = 0.0
        # the line through the weighted mean, then lowered so no recent minimum lies below
        a = om
        lowest = min(o - (a + b * (v - vm)) for v, o in pts[-4:])
        if lowest < 0.0:
            a += lowest
        self._a, self._b, self._ref = a, b, vm
        self._valid = True

    def to_vehicle(self, r: float) -> float | None:
        """Vehicle time of receive time r (None before the first vehicle sample)."""
        if not self._valid:
            return None
        b = self._b
        return (r - self._a + b * self._ref) / (1.0 + b)

    def to_receive(self, v: float) -> float | None:
        if not self._valid:
            return None
        return v + self.offset_at(v)
