"""fusion.attitude_check: the tilt between two down rows in closed form, and an attitude
sample no rotation reaches refused unless the next one confirms it."""

from __future__ import annotations

import math

import pytest

from fusion.attitude_check import MARGIN_RAD, MAX_RATE_RPS, AttitudeCheck, reachable, row_angle
from fusion.frames import down_row_from_euler

LEVEL = (0.0, 0.0, 1.0)


@pytest.mark.parametrize("roll,pitch", [(0.0, 0.0), (0.3, 0.0), (0.0, -0.7), (math.pi, 0.0),
                                        (1e-9, 0.0), (0.0, math.pi / 2)])
def test_the_angle_from_level_is_the_tilt(roll: float, pitch: float) -> None:
    # from level, the tilt of a ZYX attitude: cos θ = cos roll · cos pitch
    want = math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))
    got = row_angle(LEVEL, down_row_from_euler(roll, pitch))
    assert got == pytest.approx(want, abs=1e-9)
    assert row_angle(down_row_from_euler(roll, pitch), LEVEL) == pytest.approx(got, abs=1e-12)


def test_reachable_at_the_gyro_full_scale() -> None:
    dt = 0.01
    ok = down_row_from_euler(MAX_RATE_RPS * dt + MARGIN_RAD - 1e-6, 0.0)
    far = down_row_from_euler(MAX_RATE_RPS * dt + MARGIN_RAD + 1e-3, 0.0)
    assert reachable(LEVEL, ok, dt) and not reachable(LEVEL, far, dt)
    assert not reachable(LEVEL, down_row_from_euler(0.1, 0.0), -1.0)  # backwards: margin only
    assert reachable(LEVEL, down_row_from_euler(math.pi, 0.0), 1.0)  # a second: anything


def test_a_glitch_is_refused_and_a_real_jump_taken_one_sample_late() -> None:
    c = AttitudeCheck()
    t = 0.0
    assert c.take(t, LEVEL)
    upside = down_row_from_euler(math.pi, 0.0)
    assert not c.take(t + 0.01, upside)  # one glitch: refused
    assert c.take(t + 0.02, down_row_from_euler(0.01, 0.0))  # the next is normal: taken
    assert c.refused == 1 and c.confirmed == 0
    tilted = down_row_from_euler(1.2, 0.0)  # an attitude estimator's own reset: lasting
    assert not c.take(t + 0.03, tilted)
    assert c.take(t + 0.04, down_row_from_euler(1.21, 0.0))  # confirmed by the next
    assert c.confirmed == 1 and c.row == down_row_from_euler(1.21, 0.0)
    assert c.take(t + 0.05, down_row_from_euler(1.22, 0.0))
