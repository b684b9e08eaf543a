"""Frames, attitude and the one NED/up sign boundary.

MAVLink's body frame is FRD (x forward, y right, z down) and its local frame NED. An
accelerometer measures specific force f = a − g (at rest and level: f = (0, 0, −g) in FRD).
With R the body→NED rotation, the paper's eq. 1 reads in NED::

    a_down = r_d · f + g          (r_d: the "down" row of R, g > 0)

Height in heightfuse is **up-positive**. The only sign flips between MAVLink's "down" and
our "up" are :func:`down_to_up` / :func:`up_to_down`; every module that meets a MAVLink z
(LOCAL_POSITION_NED, ODOMETRY, VISION_POSITION_ESTIMATE) goes through them.
"""

from __future__ import annotations

import math

from fusion.numeric import Num


def down_to_up(z_down: Num) -> Num:
    """The NED boundary: a MAVLink down-positive quantity (a float or an array of them) as
    our up-positive one."""
    return -z_down


def up_to_down(h_up: Num) -> Num:
    """The NED boundary, outwards: our up-positive quantity as MAVLink's down-positive."""
    return -h_up


def down_row_from_euler(roll: float, pitch: float) -> tuple[float, float, float]:
    """Third row of the ZYX body→NED rotation (independent of yaw)."""
    cp = math.cos(pitch)
    return (-math.sin(pitch), math.sin(roll) * cp, math.cos(roll) * cp)


def down_row_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Third row of the body→NED rotation of the unit quaternion (w, x, y, z) (MAVLink's
    ATTITUDE_QUATERNION q1..q4). The quaternion is normalised here."""
    n = w * w + x * x + y * y + z * z
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("quaternion with zero or non-finite norm")
    s = 2.0 / n
    return (s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y))


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of the body→NED quaternion."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("quaternion with zero or non-finite norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_euler(
    roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """Body→NED quaternion (w, x, y, z) of ZYX Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """Full ZYX body→NED rotation matrix (rows N, E, D)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ]


def vertical_accel_up(
    down_row: tuple[float, float, float], fx: float, fy: float, fz: float, gravity: float
) -> float:
    """The paper's eq. 1, up-positive: the vertical kinematic acceleration (m/s²) from the
    body specific force (FRD) and the body→NED down row."""
    a_down = down_row[0] * fx + down_row[1] * fy + down_row[2] * fz + gravity
    return -a_down


def tilt_cosine(down_row: tuple[float, float, float]) -> float:
    """cos of the angle between body z and the vertical (1 when level)."""
    return down_row[2]
