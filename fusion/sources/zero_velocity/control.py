"""Rest detection: when zero-velocity updates may be fused — and never during real motion.

An accelerometer cannot tell rest from a steady climb, and a vehicle carried while
disarmed moves although its motors are off. So rest is assumed only when *all* of these
hold, for ``min_duration_s``:

* **still**: the bias-corrected vertical acceleration ``e = a_up − b̂`` within
  ``accel_tol + 3σ(b̂)`` and ``|ω| < gyro_tol`` (catches the onset of motion at once), and
  over a short window (exponential, time constant ``min_duration_s / 2``, at least about
  three samples) the mean of e within ``0.3·accel_tol + 3σ(b̂)`` and its standard
  deviation below ``accel_tol / 2`` (a gentle steady acceleration passes the first test
  but not this one);
* **the barometer agrees**: its own climb rate (the slope of its heights over
  ``climb_rate_window_s``, σ from the barometer's learned noise) within
  3σ + ``climb_rate_tol``; the heights are the barometer's less the weather while a
  reference or GNSS observes it (the estimator's ``_observed_weather``), so a front
  neither hides a slow climb nor passes for one;
* **the speed is known**: the filter's velocity σ at most ``max_velocity_std_mps`` — at a
  start (or restart) in flight the speed is unknown, and no rest is assumed until the
  barometer and the IMU have said what it is;
* **not armed**: while armed the motors run.

Every zero-velocity update then passes an innovation test: a speed beyond the gate (and
above ``min_speed_mps``: a few cm/s are the filter's own velocity error) means the vehicle
moves, and rest is released at once. Once an update was refused for a speed, the vehicle
is known to move: until the IMU has seen it slow down (the refused speed down to
:data:`RELEASE_SHARE` of it), the gate is :data:`MOVING_GATE_SIGMA` σ and the tolerance
under which an update failing it is still fused :data:`MOVING_FLOOR_SHARE` ×
``min_speed_mps``. Without that, a slow climb (5–8 cm/s, invisible to the accelerometer)
is offered a rest every ``min_duration_s``, and the first offer that passes by chance is
taken — the filter's speed drifted under 5 cm/s with its bias error (table:21 of the
population), or a 5.2 cm/s speed at 2.9σ passed the 3σ gate (table:41): the update
clamps the climb, the bias takes it, and the vehicle's stop reads as a climb (table:21
0.478 → 0.044 m RMS, table:41 0.314 → 0.185 m).

During a rest the barometer's slope since it began
(:class:`Creep`) is watched: a climb too slow for the windowed rate (a few cm/s on a noisy
barometer, which the filter would otherwise put down to weather) releases the rest once
it is resolved (beyond 4σ + ``creep_tol_mps`` after ``creep_min_s``), with the speed and
height given the uncertainty of what the rest hid. And should the barometer still come to
disagree, a disagreement that grew into its gate is taken as the IMU path being wrong
(:mod:`fusion.sources.baro.control`): the barometer is never locked out by a σ the
zero-velocity updates gave the filter.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from enum import IntEnum

from fusion.config import ZeroVelocityConfig
from fusion.filters.height import Innovation
from fusion.sources.status import AidSourceStatus


class ClimbRate:
    """The barometer's own climb rate: the least-squares slope of its heights over the last
    ``climb_rate_window_s``, with the honest σ of that slope for white noise of the
    barometer's learned σ_b (``σ_slope = σ_b / √Σ(tᵢ − t̄)²``). A window, not a recursive
    filter: after the vehicle stops, the rate is back to zero one window later."""

    __slots__ = ("_s", "_t", "_t0", "_z", "_z0", "cfg", "rate", "rate_std")

    def __init__(self, cfg: ZeroVelocityConfig) -> None:
        self.cfg = cfg
        self._t: deque[float] = deque()
        self._z: deque[float] = deque()
        self.reset()

    def reset(self) -> None:
        self._t.clear()
        self._z.clear()
        self._t0 = self._z0 = 0.0  # the origin of the running sums
        self._s = [0.0, 0.0, 0.0, 0.0]  # Σx, Σy, Σx², Σxy of the window (x = t − t₀)
        self.rate = math.nan
        self.rate_std = math.inf

    def _sums(self, x: float, y: float, sign: float) -> None:
        s = self._s
        s[0] += sign * x
        s[1] += sign * y
        s[2] += sign * x * x
        s[3] += sign * x * y

    def update(self, t: float, z: float, noise_std: float) -> None:
        ts, zs = self._t, self._z
        if ts and t <= ts[-1]:
            self.reset()
        if not ts or t - self._t0 > 600.0:
            # a new origin keeps the running sums exact (recomputed from the window)
            self._t0, self._z0 = t, z
            self._s = [0.0, 0.0, 0.0, 0.0]
            for ti, zi in zip(ts, zs, strict=True):
                self._sums(ti - t, zi - z, 1.0)
        ts.append(t)
        zs.append(z)
        self._sums(t - self._t0, z - self._z0, 1.0)
        w = self.cfg.climb_rate_window_s
        while t - ts[0] > w:
            self._sums(ts.popleft() - self._t0, zs.popleft() - self._z0, -1.0)
        n = len(ts)
        if n < 3 or t - ts[0] < 0.5 * w:
            self.rate, self.rate_std = math.nan, math.inf
            return
        sx, sy, sxx, sxy = self._s
        stt = sxx - sx * sx / n
        if stt <= 0.0:
            self.rate, self.rate_std = math.nan, math.inf
            return
        self.rate = (sxy - sx * sy / n) / stt
        self.rate_std = noise_std / math.sqrt(stt)

    def still(self) -> bool:
        """The climb rate is consistent with zero (False while it is not known)."""
        return abs(self.rate) < 3.0 * self.rate_std + self.cfg.climb_rate_tol_mps


class Creep:
    """The barometer's slope since a rest began (least squares, running sums): a steady
    climb too slow for the windowed climb rate (a few cm/s on a noisy barometer) shows
    here once the rest has lasted long enough to resolve it."""

    __slots__ = ("_st", "_stt", "_stz", "_sz", "_t0", "_z0", "cfg", "n", "slope", "slope_std")

    def __init__(self, cfg: ZeroVelocityConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._t0 = math.nan
        self._z0 = 0.0
        self.n = 0
        self._st = self._sz = self._stt = self._stz = 0.0
        self.slope = 0.0
        self.slope_std = math.inf

    @property
    def duration(self) -> float:
        return self._st / self.n * 2.0 if self.n else 0.0

    def add(self, t: float, z: float, noise_std: float) -> bool:
        """One barometer height during the rest; True when the rest is a slow climb."""
        if self.n == 0:
            self._t0, self._z0 = t, z
        x, y = t - self._t0, z - self._z0
        self.n += 1
        self._st += x
        self._sz += y
        self._stt += x * x
        self._stz += x * y
        n = self.n
        sxx = self._stt - self._st * self._st / n
        if n < 10 or x < self.cfg.creep_min_s or sxx <= 0.0:
            return False
        self.slope = (self._stz - self._st * self._sz / n) / sxx
        self.slope_std = noise_std / math.sqrt(sxx)
        return abs(self.slope) > 4.0 * self.slope_std + self.cfg.creep_tol_mps


_MAX_WINDOW_WEIGHT = 1.0 / 3.0
"""The stillness window spans at least about three samples: at a few Hz one sample is
most of a ``min_duration_s`` window, and a single quiet sample is no rest. (Before, an
interval of 0.1 s or more kept the window's last weight — 0.02 at an IMU slower than
10 Hz from its start, a window of 50 samples: on the population's low-rate members a
vehicle that stopped was found at rest ~15 s late or not at all; with this weight
table:28 0.358 → 0.290 m, table:23, table:33, table:43 20–30 % better, staircase:13
6.8 → 5.0 m, multicopter:26 12 % worse.)"""

_SLOWING_MAX_DT_S = 1.0
"""An IMU interval longer than this tells nothing of a slowing down: a pause, or the
first sample (its interval is infinite). Inside the estimator a gap also ends the hold
(:meth:`RestDetector.forget_motion`); the detector guards itself for any other caller."""

RELEASE_SHARE = 0.5
"""The hold on rests after a refused update ends once the IMU's speed change since
brought the refused speed down to this share of it (the vehicle slowed down)."""

MOVING_FLOOR_SHARE = 0.5
"""While the hold lasts, the tolerance ``min_speed_mps`` for updates that fail the gate
is this share of it ..."""

MOVING_GATE_SIGMA = 2.0
"""... and the gate is this many σ instead of ``gate_sigma``."""


class ZuptDecision(IntEnum):
    FUSE = 0
    REJECT = 1


class RestDetector:
    __slots__ = ("_alpha", "_enabled", "_gyro_tol2", "_k_alpha", "_mean", "_t_prev", "_var",
                 "armed", "cfg", "climb", "creep", "last_zupt_t", "moving_dv", "moving_speed",
                 "status", "still_since")

    def __init__(self, cfg: ZeroVelocityConfig) -> None:
        self.cfg = cfg
        self.status = AidSourceStatus()
        self.climb = ClimbRate(cfg)
        self.creep = Creep(cfg)
        self.armed: bool | None = None
        self.still_since = math.inf
        self.last_zupt_t = -math.inf
        self._mean = 0.0
        self._var = 0.0
        self._t_prev = -math.inf
        self._alpha = 0.02
        self._k_alpha = 2.0 / cfg.min_duration_s
        self._gyro_tol2 = cfg.gyro_tol_rps * cfg.gyro_tol_rps
        self._enabled = cfg.enabled
        self.moving_speed = 0.0  # the speed an update was refused at (0: no hold)
        self.moving_dv = 0.0  # the IMU's speed change since

    def set_armed(self, armed: bool) -> None:
        self.armed = armed
        if armed:
            self.release()

    def release(self) -> None:
        """Motion (or doubt): no rest until the tests pass again for the full duration."""
        self.still_since = math.inf
        if self.creep.n:
            self.creep.reset()

    def sample(self, t: float, e: float, gyro_norm2: float,
               sigmas: Callable[[], tuple[float, float]]) -> bool:
        """Feed one IMU sample (e: bias-corrected vertical acceleration); True when a
        zero-velocity update is due now. ``sigmas()`` gives (σ of the bias share, σ of the
        speed); it is asked only when the cheaper tests have passed."""
        dt = t - self._t_prev
        self._t_prev = t
        if dt > 0.0:
            # the window's weight for this interval, at any IMU rate
            a = self._alpha = min(_MAX_WINDOW_WEIGHT, dt * self._k_alpha)
            if self.moving_speed and dt <= _SLOWING_MAX_DT_S:
                self._slowing(e * dt)
        else:
            a = self._alpha
        d = e - self._mean
        self._mean += a * d
        self._var += a * (d * d - self._var)
        if self.armed or not self._enabled:
            return False
        cfg = self.cfg
        tol = cfg.accel_tol_mps2
        if not (gyro_norm2 < self._gyro_tol2 and self._var < 0.25 * tol * tol
                and self.climb.still()):
            self.release()
            return False
        bias_std, velocity_std = sigmas()
        widen = 3.0 * bias_std
        if not (
            -tol - widen < e < tol + widen
            and abs(self._mean) < 0.3 * tol + widen
            and velocity_std <= cfg.max_velocity_std_mps
        ):
            self.release()
            return False
        if self.still_since == math.inf:
            self.still_since = t
        if t - self.still_since >= cfg.min_duration_s and t - self.last_zupt_t >= cfg.interval_s:
            self.last_zupt_t = t
            return True
        return False

    def decide(self, t: float, inn: Innovation) -> ZuptDecision:
        """The innovation test of one zero-velocity update."""
        cfg = self.cfg
        st = self.status
        if self.moving_speed:
            gate, floor = MOVING_GATE_SIGMA, cfg.min_speed_mps * MOVING_FLOOR_SHARE
        else:
            gate, floor = cfg.gate_sigma, cfg.min_speed_mps
        passes = st.record(t, 0.0, inn.r, inn.nu, inn.s, gate)
        if not passes and abs(inn.nu) > floor:
            # still, but the filter sees it moving (a steady climb): not at rest
            st.mark_rejected()
            self.release()
            if not self.moving_speed:
                self.moving_speed, self.moving_dv = -inn.nu, 0.0
            return ZuptDecision.REJECT
        st.innovation_rejected = False
        return ZuptDecision.FUSE

    def forget_motion(self) -> None:
        """An IMU gap: whether the vehicle slowed down in it is unknown, so a refusal's
        hold ends (the speed's σ, which a gap widens, guards the next rest)."""
        self.moving_speed = 0.0

    def _slowing(self, dv: float) -> None:
        """The IMU's speed change ``dv`` while an update's refusal holds: the hold ends
        once the refused speed is down to :data:`RELEASE_SHARE` of it."""
        self.moving_dv += dv
        v = self.moving_speed
        if abs(v + self.moving_dv) <= RELEASE_SHARE * abs(v):
            self.moving_speed = 0.0

    def fused(self, t: float) -> None:
        self.status.mark_fused(t)

    def at_rest(self, t: float) -> bool:
        return t - self.still_since >= self.cfg.min_duration_s
