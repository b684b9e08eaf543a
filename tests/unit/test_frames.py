"""fusion.frames: the down row, Euler/quaternion conversions, eq. 1 and the NED boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.atmosphere import G0
from fusion.frames import (
    down_row_from_euler,
    down_row_from_quaternion,
    down_to_up,
    euler_from_quaternion,
    quaternion_from_euler,
    rotation_from_euler,
    tilt_cosine,
    up_to_down,
    vertical_accel_up,
)

RNG = np.random.default_rng(20260212)
# roll, yaw in (-π, π), pitch away from the gimbal-lock singularity
ANGLES = np.column_stack(
    [
        RNG.uniform(-math.pi, math.pi, 200),
        RNG.uniform(-1.5, 1.5, 200),
        RNG.uniform(-math.pi, math.pi, 200),
    ]
)


def test_down_row_matches_rotation_and_quaternion() -> None:
    for roll, pitch, yaw in ANGLES:
        r = np.array(rotation_from_euler(roll, pitch, yaw))
        row_e = np.array(down_row_from_euler(roll, pitch))
        q = quaternion_from_euler(roll, pitch, yaw)
        row_q = np.array(down_row_from_quaternion(*q))
        np.testing.assert_allclose(row_e, r[2], atol=1e-14)
        np.testing.assert_allclose(row_q, r[2], atol=1e-14)
        # non-unit quaternion: normalised inside
        row_q3 = np.array(down_row_from_quaternion(*(3.0 * c for c in q)))
        np.testing.assert_allclose(row_q3, r[2], atol=1e-14)


def test_rotation_is_orthonormal() -> None:
    for roll, pitch, yaw in ANGLES[:50]:
        r = np.array(rotation_from_euler(roll, pitch, yaw))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)


def test_euler_quaternion_round_trip() -> None:
    for roll, pitch, yaw in ANGLES:
        q = quaternion_from_euler(roll, pitch, yaw)
        assert sum(c * c for c in q) == pytest.approx(1.0, abs=1e-14)
        back = euler_from_quaternion(*q)
        np.testing.assert_allclose(back, (roll, pitch, yaw), atol=1e-9)
        # −q is the same rotation
        back_neg = euler_from_quaternion(*(-c for c in q))
        np.testing.assert_allclose(back_neg, (roll, pitch, yaw), atol=1e-9)


def test_quaternion_rejects_zero_and_nonfinite() -> None:
    for q in [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0)]:
        with pytest.raises(ValueError):
            down_row_from_quaternion(*q)
        with pytest.raises(ValueError):
            euler_from_quaternion(*q)


def test_vertical_accel_at_rest_is_zero() -> None:
    g = 9.81
    # level, FRD: specific force (0, 0, −g)
    assert vertical_accel_up(down_row_from_euler(0.0, 0.0), 0.0, 0.0, -g, g) == 0.0
    # tilted and at rest: specific force is −g along the body image of "down"
    for roll, pitch, yaw in ANGLES[:50]:
        r = np.array(rotation_from_euler(roll, pitch, yaw))
        f_body = r.T @ np.array([0.0, 0.0, -g])  # NED → body
        a = vertical_accel_up(down_row_from_euler(roll, pitch), *f_body, g)
        assert a == pytest.approx(0.0, abs=1e-12)


def test_vertical_accel_sign_and_tilt() -> None:
    row = down_row_from_euler(0.0, 0.0)
    # accelerating up at 1 m/s²: the accelerometer reads −(g + 1) on z (FRD)
    assert vertical_accel_up(row, 0.0, 0.0, -(G0 + 1.0), G0) == pytest.approx(1.0)
    # free fall: zero specific force, a_up = −g
    assert vertical_accel_up(row, 0.0, 0.0, 0.0, G0) == pytest.approx(-G0)
    # 30° roll, thrust along body −z of magnitude g / cos(30°): level hover
    roll = math.radians(30.0)
    row = down_row_from_euler(roll, 0.0)
    assert tilt_cosine(row) == pytest.approx(math.cos(roll))
    assert vertical_accel_up(row, 0.0, 0.0, -G0 / math.cos(roll), G0) == pytest.approx(
        0.0, abs=1e-12
    )


def test_ned_boundary() -> None:
    assert down_to_up(2.5) == -2.5
    assert up_to_down(2.5) == -2.5
    for v in (-3.0, 0.0, 1e-9, 123.4):
        assert down_to_up(up_to_down(v)) == v
        assert up_to_down(down_to_up(v)) == v
