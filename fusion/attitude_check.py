"""Attitude samples checked against what a rotation can do between two of them.

The estimator takes the vertical out of the accelerometer through the autopilot's attitude
(the down row ρ of the body→NED rotation, :mod:`fusion.frames`), so one wrong attitude
sample is a wrong vertical acceleration for every IMU sample until the next one: an
ATTITUDE of roll = π at rest (a corrupt frame that passed the CRC, a spoof on an unsigned
link) reads 2 g upwards, 0.2 m/s in the 10 ms it lasts, and sent a vehicle at rest 0.8 m
off with σ 0.03 m. No vehicle turns faster than its gyro can measure, so a sample whose
down row is farther from the last one taken than :data:`MAX_RATE_RPS` × the time between
them (plus :data:`MARGIN_RAD`) is refused — unless the next sample confirms it (an
attitude estimator's own reset is a real jump: taken one sample late).

The angle between two down rows is the tilt between them (yaw does not enter ρ):
``θ = atan2(|ρ₁ × ρ₂|, ρ₁·ρ₂)``, well conditioned at 0 and π.
"""

from __future__ import annotations

import math

MAX_RATE_RPS = 35.0  # 2000 °/s, a MEMS gyro's full scale: no attitude moves faster
MARGIN_RAD = 0.05  # the autopilots' own attitude noise and time-stamp jitter

Row = tuple[float, float, float]


def row_angle(a: Row, b: Row) -> float:
    """The angle between two down rows (rad, 0 … π)."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def reachable(a: Row, b: Row, dt: float) -> bool:
    """Whether a rotation at no more than :data:`MAX_RATE_RPS` goes from ``a`` to ``b``
    in ``dt`` seconds (a time going backwards allows only the margin)."""
    return row_angle(a, b) <= MAX_RATE_RPS * max(dt, 0.0) + MARGIN_RAD


class AttitudeCheck:
    """The last down row taken and its time; a refused sample kept as the candidate the
    next one may confirm."""

    __slots__ = ("_cand", "_cand_t", "confirmed", "refused", "row", "t")

    def __init__(self) -> None:
        self.row: Row | None = None
        self.t = -math.inf
        self._cand: Row | None = None
        self._cand_t = -math.inf
        self.refused = 0  # samples farther from the last one than a rotation goes
        self.confirmed = 0  # jumps taken because the next sample confirmed them

    def take(self, t: float, row: Row) -> bool:
        """True when ``row`` (at vehicle time ``t``) is to be used."""
        last = self.row
        if last is None or reachable(last, row, t - self.t):
            self._accept(t, row)
            return True
        cand = self._cand
        if cand is not None and reachable(cand, row, t - self._cand_t):
            self.confirmed += 1
            self._accept(t, row)
            return True
        self._cand, self._cand_t = row, t
        self.refused += 1
        return False

    def _accept(self, t: float, row: Row) -> None:
        self.row, self.t = row, t
        self._cand = None
