"""The acceptance checker: what PX4's EKF2 and ArduPilot's EKF3 would do with our heights.

A mirror of the autopilots' rules, as verified on their SITL and read in their source (PX4
``ekf2/EKF/estimator_interface.cpp`` setExtVisionData and ``aid_sources/external_vision/``;
ArduPilot ``AP_NavEKF3_Measurements.cpp`` writeExtNavData, ``AP_NavEKF3_PosVelFusion.cpp``
selectHeightForFusion, ``AP_RTC/JitterCorrection.cpp``). The simulated autopilot runs every
height message it receives through it.

**Content** (refused and counted in ``violations``): x and y finite (else the whole message
is dropped), frames and estimator type the autopilot fuses, a covariance that gives a
finite noise, DISTANCE_SENSOR pointing down and within its range.

**PX4 EKF2.** ``time_usec`` is mapped through the autopilot's TIMESYNC once that has
converged (the arrival time before). A sample is kept only if its time is at least
:data:`PX4_MIN_INTERVAL_S` after the newest one kept ("EV data too fast"), so a sample from
the future blocks every later one until time has caught up with it (``poisoned``). No
sample for :data:`PX4_EV_TIMEOUT_S` (2 × EV_MAX_INTERVAL): "vision data stopped", the height
falls back to the next source (a *fallback*); the next sample starts EV height fusion again
and resets the EKF's height to it (a *reset*). A changed ``reset_counter`` resets the EKF's
height to the sample (EV as the height reference: resetAltitudeTo), at once.

**ArduPilot EKF3.** ``usec`` / ``time_usec`` are corrected by the link's jitter correction
(the lowest lag seen, at most :data:`AP_MAX_LAG_S`) in whole milliseconds; writeExtNavData
drops a sample less than :data:`AP_MIN_INTERVAL_S` (extNavIntervalMin_ms) after the
previous one kept (an unsigned difference: an *older* sample passes). External-nav height
older than :data:`AP_TIMEOUT_S` falls back to the barometer, and the return resets the
height to ours (every change of height source resets it: ResetPositionD). A changed
``reset_counter`` resets the height only when the horizontal position comes from external
navigation too (``posxy_extnav``); with external-nav height alone it is ignored (counted).
DISTANCE_SENSOR (a rangefinder): taken at arrival; the same fallback and reset on return.

**What is measured on top** (:class:`Timing`): output gaps on the autopilot's clock at
arrival; stamps not later than the previous one; the stamp's age at arrival against the
*true* relation of the companion's clock and the autopilot's (``stamp_true``), whose lower
envelope per :data:`MAP_WINDOW_S` moving by more than :data:`MAP_JUMP_S` is a *mapping jump*
(delivery jitter only ever adds to the age, so the envelope sees the stamps alone); steps
between consecutive kept heights beyond what the truth moved, by more than
:data:`STEP_TOL_M`, unless the EKF reset in between. Every kept message is recorded with the
true height at its time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from companion.mavlink import (
    ARDUPILOT,
    MAV_ESTIMATOR_TYPE_VIO,
    MAV_ESTIMATOR_TYPE_VISION,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_ENU,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_SENSOR_ROTATION_PITCH_270,
    PX4,
    Message,
)

log = logging.getLogger(__name__)

STALE_S = 0.5
FUTURE_TOL_S = 0.02
PX4_MIN_INTERVAL_S = 0.008  # EKF2's _min_obs_interval_us as seen in SIH (8000-8210 µs)
PX4_EV_TIMEOUT_S = 0.4  # 2 × EV_MAX_INTERVAL: "vision data stopped"
AP_MIN_INTERVAL_S = 0.020  # EKF3 extNavIntervalMin_ms
AP_TIMEOUT_S = 0.5  # EKF3: external-nav (or rangefinder) height stale: back to the barometer
AP_MAX_LAG_S = 0.5  # JitterCorrection max_lag_ms
AP_JITTER_LOOPS = 100  # JitterCorrection convergence_loops
GAP_S = (0.1, 0.5)  # output gaps counted
MAP_WINDOW_S = 0.5
MAP_JUMP_S = 0.010
STEP_TOL_M = 0.5


@dataclass(slots=True)
class HeightRecord:
    """One height message the autopilot kept, as it would read it."""

    recv_wall: float  # time.monotonic() at arrival
    t_vehicle: float  # the sample time on the dataset axis (mapped time_usec, or arrival)
    height_m: float
    sigma_m: float
    truth_m: float
    mapped: bool  # t_vehicle came from time_usec through TIMESYNC (else: arrival)
    name: str
    recv_v: float = math.nan  # arrival on the dataset axis
    stamp_s: float = math.nan  # time_usec / time_boot_ms as sent, s of the companion clock
    reset_counter: int = 0


@dataclass(slots=True)
class Timing:
    """What the autopilot's timing rules made of the stream (see the module docstring)."""

    messages: int = 0  # height messages whose content was acceptable
    gaps_100ms: int = 0  # arrival gaps on the autopilot's clock
    gaps_500ms: int = 0
    max_gap_s: float = 0.0
    too_fast: int = 0  # dropped by the EKF's minimum interval
    backwards: int = 0  # stamp not later than the previous message's
    mapping_jumps: int = 0  # the stamps' age at arrival (lower envelope) moved > 10 ms
    stamp_age_min_s: float = math.inf  # over the windows' envelopes
    stamp_age_max_s: float = -math.inf
    starts: int = 0  # the EKF started using our height (the first time)
    fallbacks: int = 0  # ... stopped (our height stale) and fell back to another source
    resets: int = 0  # its height was reset to ours: on return after a fallback, or a counter
    counter_changes: int = 0  # reset_counter changes seen
    counter_ignored: int = 0  # ... that this EKF does not act on (EKF3, height only)
    steps: int = 0  # steps beyond STEP_TOL_M between consecutive kept heights, no reset between
    max_step_m: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


class JitterCorrection:
    """ArduPilot's offboard-timestamp correction (``AP_RTC/JitterCorrection``), in seconds:
    a remote time plus the lowest lag seen (re-taken every ``loops`` samples), never more
    than ``max_lag_s`` before the local time."""

    def __init__(self, max_lag_s: float = AP_MAX_LAG_S, loops: int = AP_JITTER_LOOPS) -> None:
        self.max_lag_s = max_lag_s
        self.loops = loops
        self._offset: float | None = None
        self._min = math.inf
        self._n = 0

    def correct(self, remote: float, local: float) -> float:
        diff = local - remote
        if self._offset is None or diff < self._offset:
            self._offset = diff
        est = remote + self._offset
        if est + self.max_lag_s < local:
            est = local - self.max_lag_s
            self._offset = est - remote
        if self._n == 0:
            self._min = diff
        self._n += 1
        self._min = min(self._min, diff)
        if self._n == self.loops:
            self._offset = self._min
            self._n = 0
        return est


@dataclass
class AcceptanceChecker:
    """A mirror of the PX4 / ArduPilot acceptance rules for our height messages.

    ``posxy_extnav``: ArduPilot takes its horizontal position from external navigation too
    (EK3_SRC1_POSXY = 6), so a changed reset_counter resets its height. ``remote_rate``:
    how many autopilot seconds one second of our stamps is worth *by construction* (a
    time-compressed simulation runs the autopilot's clock that much faster; a real link has
    1): EKF3's jitter correction sees the stamps scaled by it, so that only a real skew is
    left for it to see.
    """

    autopilot: str
    posxy_extnav: bool = False
    remote_rate: float = 1.0
    violations: dict[str, int] = field(default_factory=dict)
    accepted: list[HeightRecord] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    poisoned: bool = False  # PX4 EKF2 kept a sample from the future: later ones are dropped
    clamped: int = 0
    timing: Timing = field(default_factory=Timing)
    _newest: float | None = None  # the newest sample time the EKF kept (its buffer)
    _kept_v: float | None = None  # arrival (autopilot clock) of the last kept message
    _kept_t: float | None = None  # its sample time
    _last_stamp: float | None = None
    _last_arrival: float | None = None
    _counter: int = 0
    _active: bool = False
    _reset_since_kept: bool = False
    _jitter: JitterCorrection = field(default_factory=JitterCorrection)
    _win_start: float | None = None
    _win_min: float = math.inf
    _prev_win_min: float | None = None

    def restart(self) -> None:
        """The autopilot rebooted: its EKF and link start over (our counts go on)."""
        self.poisoned = False
        self._newest = self._kept_v = self._kept_t = None
        self._counter = 0
        self._active = False
        self._reset_since_kept = True
        self._jitter = JitterCorrection()
        self._win_start, self._win_min, self._prev_win_min = None, math.inf, None

    def _bad(self, why: str) -> None:
        self.violations[why] = self.violations.get(why, 0) + 1
        log.debug("height message refused: %s", why)

    # ------------------------------------------------------------------ one message
    def check(self, msg: Message, now_v: float, to_vehicle: Callable[[int], float | None] | None,
              truth_at: Callable[[float], float], tilt_cos: float, recv_wall: float,
              stamp_true: Callable[[float], float] | None = None) -> HeightRecord | None:
        """Check one ODOMETRY / VISION_POSITION_ESTIMATE / DISTANCE_SENSOR; the record when
        the autopilot keeps it.

        ``now_v``: the autopilot's time now (dataset axis); ``to_vehicle(time_usec)``: the
        time_usec mapped through PX4's TIMESYNC, or None while it has not converged (then the
        arrival is used, as PX4 does); ``truth_at(t)``: the true height; ``stamp_true(s)``:
        the true autopilot time (dataset axis) of the instant ``s`` of the companion's clock
        (for the stamps' age; None: not measured).
        """
        name = msg.get_type()
        self.counts[name] = self.counts.get(name, 0) + 1
        parsed = (self._distance(msg, tilt_cos) if name == "DISTANCE_SENSOR"
                  else self._pose(msg))
        if parsed is None:
            return None
        h, sigma, stamp, counter = parsed
        self._arrival(now_v, stamp, stamp_true)
        if name == "DISTANCE_SENSOR":
            t_v, mapped = now_v, False
        elif self.autopilot == PX4:
            got = self._px4_time(stamp, now_v, to_vehicle)
            if got is None:
                return None
            t_v, mapped = got
        else:
            got = self._ardupilot_time(stamp, now_v)
            if got is None:
                return None
            t_v, mapped = got
        self._sources(now_v, t_v, counter, name)
        rec = HeightRecord(recv_wall, t_v, h, sigma, float(truth_at(t_v)), mapped, name,
                           now_v, stamp, counter)
        self._step(rec)
        self.accepted.append(rec)
        return rec

    def _pose(self, msg: Message) -> tuple[float, float, float, int] | None:
        """Height, σ, stamp (s) and reset counter of ODOMETRY / VISION_POSITION_ESTIMATE."""
        name = msg.get_type()
        x, y, z = msg.x, msg.y, msg.z
        if not (math.isfinite(x) and math.isfinite(y)):
            self._bad("x/y not finite (whole message dropped)")
            return None
        if not math.isfinite(z):
            self._bad("z not finite")
            return None
        cov = list(msg.pose_covariance if name == "ODOMETRY" else msg.covariance)
        if name == "ODOMETRY":
            frame, child, est = msg.frame_id, msg.child_frame_id, msg.estimator_type
            if self.autopilot == ARDUPILOT:
                if frame != MAV_FRAME_LOCAL_FRD or child != MAV_FRAME_BODY_FRD:
                    self._bad(f"ODOMETRY frames {frame}/{child} (ArduPilot needs 20/12)")
                    return None
            else:
                if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_ENU):
                    self._bad(f"ODOMETRY frame {frame} not used by EKF2")
                    return None
                if est not in (0, MAV_ESTIMATOR_TYPE_VISION, MAV_ESTIMATOR_TYPE_VIO):
                    self._bad(f"ODOMETRY estimator_type {est} not used by EKF2")
                    return None
        if self.autopilot == PX4:
            if not all(math.isfinite(cov[i]) for i in (0, 6, 11)) or cov[11] <= 0:
                self._bad("covariance 0/6/11 not finite: EKF2_EVP_NOISE used")
                return None
            sigma = math.sqrt(cov[11])
        else:
            if not math.isfinite(cov[0]):
                self._bad("covariance[0] NaN: VISO_POS_M_NSE used")
                return None
            sigma = (cov[0] ** 2 + cov[6] ** 2 + cov[11] ** 2) ** (1.0 / 3.0)
        if not (math.isfinite(sigma) and sigma > 0):
            self._bad("covariance gives no finite noise")
            return None
        usec = msg.time_usec if name == "ODOMETRY" else msg.usec
        return -z, sigma, usec * 1e-6, int(msg.reset_counter)

    def _distance(self, msg: Message,
                  tilt_cos: float) -> tuple[float, float, float, int] | None:
        """Height, σ (none), stamp (s) and the current counter of DISTANCE_SENSOR."""
        if msg.orientation != MAV_SENSOR_ROTATION_PITCH_270:
            self._bad(f"DISTANCE_SENSOR orientation {msg.orientation} (needs 25)")
            return None
        lo, hi, cur = msg.min_distance, msg.max_distance, msg.current_distance
        if not lo < hi:
            self._bad("DISTANCE_SENSOR min >= max")
            return None
        if not lo <= cur <= hi:
            self._bad("DISTANCE_SENSOR out of range")
            return None
        if msg.signal_quality == 1:
            self.clamped += 1
        return cur / 100.0 * tilt_cos, 0.0, msg.time_boot_ms * 1e-3, self._counter

    # ------------------------------------------------------------------ the rules
    def _arrival(self, now_v: float, stamp: float,
                 stamp_true: Callable[[float], float] | None) -> None:
        """Gaps, stamp order and the stamps' age: every message that arrived, kept or not."""
        tm = self.timing
        tm.messages += 1
        if self._last_arrival is not None:
            gap = now_v - self._last_arrival
            tm.max_gap_s = max(tm.max_gap_s, gap)
            tm.gaps_100ms += gap > GAP_S[0]
            tm.gaps_500ms += gap > GAP_S[1]
        self._last_arrival = now_v
        if self._last_stamp is not None and stamp <= self._last_stamp:
            tm.backwards += 1
        self._last_stamp = stamp
        if stamp_true is None:
            return
        age = now_v - float(stamp_true(stamp))
        if self._win_start is None or now_v - self._win_start >= MAP_WINDOW_S:
            self._close_window()
            self._win_start, self._win_min = now_v, age
        else:
            self._win_min = min(self._win_min, age)

    def _close_window(self) -> None:
        m = self._win_min
        if not math.isfinite(m):
            return
        tm = self.timing
        tm.stamp_age_min_s = min(tm.stamp_age_min_s, m)
        tm.stamp_age_max_s = max(tm.stamp_age_max_s, m)
        if self._prev_win_min is not None and abs(m - self._prev_win_min) > MAP_JUMP_S:
            tm.mapping_jumps += 1
        self._prev_win_min = m

    def finish(self) -> Timing:
        """Close the last window of the stamps' age; the timing figures."""
        self._close_window()
        self._win_min = math.inf
        return self.timing

    def _px4_time(self, stamp: float, now_v: float,
                  to_vehicle: Callable[[int], float | None] | None
                  ) -> tuple[float, bool] | None:
        """EKF2's time of the sample, or None when it drops it (the newest kept time)."""
        t_v = to_vehicle(round(stamp * 1e6)) if to_vehicle is not None else None
        mapped = t_v is not None
        if t_v is None:
            t_v = now_v
        newest = self._newest
        too_soon = newest is not None and t_v < newest + PX4_MIN_INTERVAL_S - 1e-9
        if self.poisoned:
            if too_soon:
                self._bad("after a future sample EKF2 rejects every sample")
                return None
            self.poisoned = False
        if t_v > now_v + FUTURE_TOL_S:
            self.poisoned = True
            self._newest = t_v
            self._bad(f"time_usec in the future by {t_v - now_v:.3f} s")
            return None
        if too_soon:
            self.timing.too_fast += 1
            return None
        if now_v - t_v > STALE_S:
            self._bad(f"time_usec stale by {now_v - t_v:.3f} s")
            return None
        self._newest = t_v
        return t_v, mapped

    def _ardupilot_time(self, stamp: float, now_v: float) -> tuple[float, bool] | None:
        """EKF3's time of the sample (jitter-corrected, whole ms), None when it drops it."""
        t_v = self._jitter.correct(stamp * self.remote_rate, now_v)
        t_ms = math.floor(t_v * 1000.0)
        if self._newest is not None:
            last_ms = math.floor(self._newest * 1000.0)
            if (t_ms - last_ms) % (1 << 32) < round(AP_MIN_INTERVAL_S * 1000):
                self.timing.too_fast += 1
                return None
        self._newest = t_v
        return t_v, True

    def _sources(self, now_v: float, t_v: float, counter: int, name: str) -> None:
        """Start, fallback and reset of the EKF's use of our height for a kept sample."""
        tm = self.timing
        timeout = PX4_EV_TIMEOUT_S if (self.autopilot == PX4 and name != "DISTANCE_SENSOR") \
            else AP_TIMEOUT_S
        if not self._active:  # starting: the EKF takes the height as it is, counter too
            self._active = True
            tm.starts += 1
            self._counter = counter
        elif self._kept_v is not None and self._kept_t is not None:
            # PX4 times out on the arrival of samples, EKF3 on the age of the last one's time
            last = self._kept_v if self.autopilot == PX4 else self._kept_t
            if now_v - last > timeout:
                tm.fallbacks += 1
                tm.resets += 1  # the return resets the height to ours
                self._reset_since_kept = True
        if counter != self._counter and name != "DISTANCE_SENSOR":
            tm.counter_changes += 1
            if self.autopilot == PX4 or self.posxy_extnav:
                tm.resets += 1
                self._reset_since_kept = True
            else:
                tm.counter_ignored += 1
        self._counter = counter
        self._kept_v, self._kept_t = now_v, t_v

    def _step(self, rec: HeightRecord) -> None:
        """A step between this kept height and the previous one, beyond the truth's."""
        tm = self.timing
        prev = self.accepted[-1] if self.accepted else None
        reset, self._reset_since_kept = self._reset_since_kept, False
        if prev is None or reset:
            return
        step = abs((rec.height_m - rec.truth_m) - (prev.height_m - prev.truth_m))
        tm.max_step_m = max(tm.max_step_m, step)
        if step > STEP_TOL_M:
            tm.steps += 1

    # ------------------------------------------------------------------ results
    def errors(self, after_v: float = -math.inf) -> np.ndarray:
        return np.array([r.height_m - r.truth_m for r in self.accepted if r.t_vehicle >= after_v])
