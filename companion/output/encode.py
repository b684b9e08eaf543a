"""Estimate → MAVLink message fields, per autopilot and output type (the outgoing boundary).

What the autopilots accept was verified on ArduCopter 4.7-dev and PX4 v1.16 SITL; every
rule below is one of those findings.

Common to VISION_POSITION_ESTIMATE and ODOMETRY, both autopilots
    * x and y are **always finite**: with NaN x, y the whole message is dropped, z included.
      We echo the autopilot's own LOCAL_POSITION_NED x, y (or send 0, 0).
    * ``z = up_to_down(height)`` (:mod:`fusion.frames`, the one sign boundary).
    * velocities are NaN (we know only the vertical speed, in NED; ODOMETRY's twist is in
      the body frame) and ``velocity_covariance[0]`` is NaN ("unknown", per the spec).

Covariance (the 21-element upper-right triangle of the 6×6 pose covariance, row-major:
index 0 = xx, 6 = yy, 11 = zz)
    * PX4 EKF2 uses index 11 as the z variance, and needs 0 and 6 finite too (else all three
      fall back to EKF2_EVP_NOISE): ``cov[11] = σ²``, ``cov[0] = cov[6] = PX4_XY_VARIANCE``
      (large: we do not know x, y; we only echo them), the rest NaN.
    * ArduPilot takes the position noise as ``cbrt(cov[0]² + cov[6]² + cov[11]²)`` (floored
      at VISO_POS_M_NSE): ``cov[0] = cov[6] = 0`` and ``cov[11] = σ^1.5`` make it σ.

ODOMETRY
    * ArduPilot: frame_id MAV_FRAME_LOCAL_FRD (20), child MAV_FRAME_BODY_FRD (12) — LOCAL_NED
      is silently dropped; ``quality`` ≥ VISO_QUAL_MIN; q = the autopilot's attitude.
    * PX4: frame_id LOCAL_NED (1) (x, y echoed from LOCAL_POSITION_NED are NED) or LOCAL_FRD,
      child BODY_FRD, estimator_type VISION (2) or VIO (3) — MOCAP is ignored, LIDAR/GPS
      refused; q NaN (first element NaN: "no attitude"), so EKF2 does not take our yaw.

DISTANCE_SENSOR (ArduPilot rangefinder, RNGFND1_TYPE=10, RNGFND1_ORIENT=25)
    * orientation 25 (ROTATION_PITCH_270), whole cm, min/max bound the range, covariance
      ignored by ArduPilot (sent as σ² in cm², 255 = unknown when it does not fit).
    * the EKF takes it as slant range (height = range · cos tilt): we send height / cos tilt.
    * a rangefinder cannot carry a height below the ground datum (or above its max):
      the range is clamped to [min, max] and marked (``signal_quality = 1``, "invalid", and
      :attr:`Encoded.clamped`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from companion.mavlink import (
    ARDUPILOT,
    AUTOPILOTS,
    MAV_DISTANCE_SENSOR_UNKNOWN,
    MAV_ESTIMATOR_TYPE_VIO,
    MAV_ESTIMATOR_TYPE_VISION,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_SENSOR_ROTATION_PITCH_270,
    PX4,
)
from fusion.frames import down_row_from_euler, quaternion_from_euler, tilt_cosine, up_to_down
from fusion.samples import Estimate

OUTPUTS = ("odometry", "vision", "distance")

PX4_XY_VARIANCE = 100.0  # m²: finite as EKF2 needs, large because x, y are only echoed
MIN_TILT_COSINE = 0.5  # beyond 60° of tilt a slant range means nothing: not sent
NAN = float("nan")


HEIGHT_LIMIT_M = 1e5
"""No height farther than this from the origin (ours or the autopilot's) is sent or taken
as a datum, and no x, y farther is echoed: 100 km is beyond any vehicle this serves, and a
float32 field can claim 3e38."""


class EncodeError(ValueError):
    """The estimate cannot be encoded safely (non-finite value, impossible geometry)."""


@dataclass(slots=True, frozen=True)
class VehicleContext:
    """What the encoder needs from the autopilot besides our estimate.

    x, y: the autopilot's LOCAL_POSITION_NED x, y (m) or 0, 0; attitude: (roll, pitch, yaw)
    in rad from its ATTITUDE, or None when unknown.
    """

    x: float = 0.0
    y: float = 0.0
    attitude: tuple[float, float, float] | None = None


@dataclass(slots=True)
class Encoded:
    """A message ready for ``Backend.send(name, **fields)``."""

    name: str
    fields: dict[str, Any] = field(default_factory=dict)
    clamped: bool = False  # DISTANCE_SENSOR: the range had to be clamped to [min, max]


def default_output(autopilot: str) -> str:
    """The output type used when none is configured: ODOMETRY on both autopilots."""
    if autopilot not in AUTOPILOTS:
        raise EncodeError(f"unknown autopilot {autopilot!r}")
    return "odometry"


def px4_pose_covariance(sigma_m: float) -> list[float]:
    """PX4 EKF2: cov[11] = σ² (z variance), cov[0] = cov[6] finite, others NaN."""
    cov = [NAN] * 21
    cov[0] = PX4_XY_VARIANCE
    cov[6] = PX4_XY_VARIANCE
    cov[11] = sigma_m * sigma_m
    return cov


def ardupilot_pose_covariance(sigma_m: float) -> list[float]:
    """ArduPilot: noise = cbrt(cov0² + cov6² + cov11²); cov0 = cov6 = 0, cov11 = σ^1.5 → σ."""
    cov = [0.0] * 21
    cov[11] = sigma_m**1.5
    return cov


def ardupilot_noise_from_covariance(cov: list[float]) -> float:
    """ArduPilot's reading of a pose covariance (AP_VisualOdom): cbrt(cov0² + cov6² + cov11²)."""
    return float((cov[0] ** 2 + cov[6] ** 2 + cov[11] ** 2) ** (1.0 / 3.0))


def pose_covariance(autopilot: str, sigma_m: float) -> list[float]:
    if autopilot == PX4:
        return px4_pose_covariance(sigma_m)
    if autopilot == ARDUPILOT:
        return ardupilot_pose_covariance(sigma_m)
    raise EncodeError(f"unknown autopilot {autopilot!r}")


def _finite_xy(ctx: VehicleContext) -> tuple[float, float]:
    x, y = float(ctx.x), float(ctx.y)
    if not (abs(x) <= HEIGHT_LIMIT_M and abs(y) <= HEIGHT_LIMIT_M):
        # never NaN x, y (the autopilot would drop z with them), nor 1e30 echoed back
        return 0.0, 0.0
    return x, y


def _finite_attitude(ctx: VehicleContext) -> tuple[float, float, float] | None:
    if ctx.attitude is None:
        return None
    if not all(math.isfinite(a) for a in ctx.attitude):
        return None
    return ctx.attitude


def _check_estimate(est: Estimate) -> tuple[float, float]:
    h, s = float(est.height_m), float(est.height_std_m)
    if not math.isfinite(h):
        raise EncodeError(f"non-finite height {h}")
    if not abs(h) <= HEIGHT_LIMIT_M:
        raise EncodeError(f"height {h:.6g} m beyond ±{HEIGHT_LIMIT_M:.0f} m")
    if not (math.isfinite(s) and s > 0.0):
        raise EncodeError(f"non-finite or non-positive height σ {s}")
    return h, s


def encode_odometry(
    est: Estimate,
    autopilot: str,
    time_usec: int,
    ctx: VehicleContext,
    quality: int = 100,
    px4_frame: int = MAV_FRAME_LOCAL_NED,
    px4_estimator: int = MAV_ESTIMATOR_TYPE_VISION,
) -> Encoded:
    """ODOMETRY (#331) fields for ``autopilot`` (see the module docstring for the rules)."""
    h, s = _check_estimate(est)
    x, y = _finite_xy(ctx)
    att = _finite_attitude(ctx)
    if autopilot == ARDUPILOT:
        frame, estimator = MAV_FRAME_LOCAL_FRD, MAV_ESTIMATOR_TYPE_VIO
        q = list(quaternion_from_euler(*att)) if att else [1.0, 0.0, 0.0, 0.0]
    elif autopilot == PX4:
        if px4_frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            raise EncodeError(f"PX4 ODOMETRY frame {px4_frame} is not LOCAL_NED/LOCAL_FRD")
        if px4_estimator not in (MAV_ESTIMATOR_TYPE_VISION, MAV_ESTIMATOR_TYPE_VIO):
            raise EncodeError(f"PX4 estimator_type {px4_estimator} is not VISION/VIO")
        frame, estimator = px4_frame, px4_estimator
        q = [NAN, NAN, NAN, NAN]  # no attitude from us
    else:
        raise EncodeError(f"unknown autopilot {autopilot!r}")
    fields = {
        "time_usec": int(time_usec),
        "frame_id": frame,
        "child_frame_id": MAV_FRAME_BODY_FRD,
        "x": x,
        "y": y,
        "z": up_to_down(h),
        "q": q,
        "vx": NAN,
        "vy": NAN,
        "vz": NAN,
        "rollspeed": NAN,
        "pitchspeed": NAN,
        "yawspeed": NAN,
        "pose_covariance": pose_covariance(autopilot, s),
        "velocity_covariance": [NAN] * 21,
        "reset_counter": 0,
        "estimator_type": estimator,
        "quality": max(1, min(100, int(quality))),
    }
    return Encoded("ODOMETRY", fields)


def encode_vision(est: Estimate, autopilot: str, time_usec: int, ctx: VehicleContext) -> Encoded:
    """VISION_POSITION_ESTIMATE (#102): finite x, y, z down, the autopilot's attitude echoed
    (0, 0, 0 when unknown), covariance per autopilot."""
    h, s = _check_estimate(est)
    x, y = _finite_xy(ctx)
    roll, pitch, yaw = _finite_attitude(ctx) or (0.0, 0.0, 0.0)
    fields = {
        "usec": int(time_usec),
        "x": x,
        "y": y,
        "z": up_to_down(h),
        "roll": roll,
        "pitch": pitch,
        "yaw": yaw,
        "covariance": pose_covariance(autopilot, s),
        "reset_counter": 0,
    }
    return Encoded("VISION_POSITION_ESTIMATE", fields)


def encode_distance(
    est: Estimate,
    time_boot_ms: int,
    ctx: VehicleContext,
    min_cm: int = 1,
    max_cm: int = 10000,
) -> Encoded:
    """DISTANCE_SENSOR (#132) as a downward rangefinder: range = height / cos(tilt), whole cm,
    clamped to [min_cm, max_cm] (and marked) since a range cannot go below the ground."""
    h, s = _check_estimate(est)
    if not (0 <= min_cm < max_cm <= 65535):
        raise EncodeError(f"bad rangefinder limits {min_cm}..{max_cm} cm")
    att = _finite_attitude(ctx)
    cos_tilt = tilt_cosine(down_row_from_euler(att[0], att[1])) if att else 1.0
    if cos_tilt < MIN_TILT_COSINE:
        raise EncodeError(f"tilt too large for a slant range (cos {cos_tilt:.2f})")
    range_cm = round(100.0 * h / cos_tilt)
    clamped = not (min_cm <= range_cm <= max_cm)
    range_cm = max(min_cm, min(max_cm, range_cm))
    var_cm2 = (100.0 * s) ** 2
    fields = {
        "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
        "min_distance": int(min_cm),
        "max_distance": int(max_cm),
        "current_distance": int(range_cm),
        "type": MAV_DISTANCE_SENSOR_UNKNOWN,
        "id": 0,
        "orientation": MAV_SENSOR_ROTATION_PITCH_270,
        "covariance": int(var_cm2) if var_cm2 < 254.5 else 255,
        "horizontal_fov": 0.0,
        "vertical_fov": 0.0,
        "quaternion": [0.0, 0.0, 0.0, 0.0],
        "signal_quality": 1 if clamped else 100,
    }
    return Encoded("DISTANCE_SENSOR", fields, clamped=clamped)


def encode(
    est: Estimate,
    autopilot: str,
    output: str,
    time_usec: int,
    ctx: VehicleContext,
    quality: int = 100,
    distance_min_cm: int = 1,
    distance_max_cm: int = 10000,
) -> Encoded:
    """The message for ``output`` ("odometry" | "vision" | "distance"), ``time_usec`` being
    the time the estimate is valid for on the companion clock (see companion.link.session)."""
    if output == "odometry":
        return encode_odometry(est, autopilot, time_usec, ctx, quality=quality)
    if output == "vision":
        return encode_vision(est, autopilot, time_usec, ctx)
    if output == "distance":
        return encode_distance(est, time_usec // 1000, ctx, distance_min_cm, distance_max_cm)
    raise EncodeError(f"unknown output {output!r} (odometry, vision or distance)")
