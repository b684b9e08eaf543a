"""The acceptance checker: what PX4's EKF2 and ArduPilot's EKF3 would do with our heights.

A mirror of the autopilots' acceptance rules as verified on their SITL (the simulated
autopilot runs every height message it receives through it): x and y must be finite, the
frames and estimator type must be ones the autopilot fuses, the covariance gives the noise
the autopilot would read, ``time_usec`` must be on the clock of our TIMESYNC replies — once
PX4's TIMESYNC has converged a sample from the future poisons EKF2, which then refuses
every later one — and not stale; DISTANCE_SENSOR must point down and lie in its range.
Every accepted message is kept with the true height at its time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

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


@dataclass(slots=True)
class HeightRecord:
    """One height message as the autopilot would read it."""

    recv_wall: float  # time.monotonic() at arrival
    t_vehicle: float  # the sample time on the dataset axis (mapped time_usec, or arrival)
    height_m: float
    sigma_m: float
    truth_m: float
    mapped: bool  # t_vehicle came from time_usec through TIMESYNC (else: arrival)
    name: str


@dataclass
class AcceptanceChecker:
    """A mirror of the PX4 / ArduPilot acceptance rules for our height messages."""

    autopilot: str
    violations: dict[str, int] = field(default_factory=dict)
    accepted: list[HeightRecord] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    poisoned: bool = False  # PX4 EKF2 got a sample from the future: rejects all later ones
    clamped: int = 0

    def _bad(self, why: str) -> None:
        self.violations[why] = self.violations.get(why, 0) + 1
        log.debug("height message refused: %s", why)

    def check(self, msg: Message, now_v: float, to_vehicle: Callable[[int], float | None] | None,
              truth_at: Callable[[float], float], tilt_cos: float,
              recv_wall: float) -> HeightRecord | None:
        """Check one ODOMETRY / VISION_POSITION_ESTIMATE / DISTANCE_SENSOR.

        ``now_v``: the vehicle time now (dataset axis); ``to_vehicle(time_usec)``: the
        time_usec mapped through the autopilot's TIMESYNC offset, or None while it has not
        converged (then arrival time is used, as PX4 does); ``truth_at(t)``: true height.
        """
        name = msg.get_type()
        self.counts[name] = self.counts.get(name, 0) + 1
        if name == "DISTANCE_SENSOR":
            return self._distance(msg, now_v, truth_at, tilt_cos, recv_wall)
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
        t_v = to_vehicle(usec) if to_vehicle is not None else None
        mapped = t_v is not None
        if self.poisoned:
            self._bad("after a future sample EKF2 rejects every sample")
            return None
        if t_v is None:
            t_v = now_v
        elif t_v > now_v + FUTURE_TOL_S:
            if self.autopilot == PX4:
                self.poisoned = True
            self._bad(f"time_usec in the future by {t_v - now_v:.3f} s")
            return None
        elif now_v - t_v > STALE_S:
            self._bad(f"time_usec stale by {now_v - t_v:.3f} s")
            return None
        h = -z
        rec = HeightRecord(recv_wall, t_v, h, sigma, float(truth_at(t_v)), mapped, name)
        self.accepted.append(rec)
        return rec

    def _distance(self, msg: Message, now_v: float, truth_at: Callable[[float], float],
                  tilt_cos: float, recv_wall: float) -> HeightRecord | None:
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
        h = cur / 100.0 * tilt_cos
        rec = HeightRecord(recv_wall, now_v, h, 0.0, float(truth_at(now_v)), False,
                           "DISTANCE_SENSOR")
        self.accepted.append(rec)
        return rec

    def errors(self, after_v: float = -math.inf) -> np.ndarray:
        return np.array([r.height_m - r.truth_m for r in self.accepted if r.t_vehicle >= after_v])
