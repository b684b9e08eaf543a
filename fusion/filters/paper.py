"""The published baseline: the paper's 2-state (height, vertical speed) Kalman filter.

Tanigawa et al. (2008), section III: state ``x = [h, v]``, predicted at the IMU rate with
the calibrated vertical acceleration as input, corrected by the barometric height of eq. 5::

    x_k = F x_{k−1} + B a_k,   F = [[1, Δt], [0, 1]],   B = [Δt²/2, Δt]ᵀ
    Q   = σ_a² B Bᵀ                (σ_a = 0.008 m/s², the accelerometer noise)
    z   = h + n,  R = σ_b²         (σ_b = 1 m, the barometer noise)

Kept exactly as published — no bias state, no gating — as the baseline every scenario of
the accuracy benchmark compares the default filter against.
"""

from __future__ import annotations

import numpy as np

PAPER_ACCEL_STD = 0.008  # m/s²
PAPER_BARO_STD = 1.0  # m


class PaperFilter:
    """The paper's filter in plain floats (P stored as its three distinct entries)."""

    __slots__ = ("h", "p00", "p01", "p11", "q", "r", "v")

    def __init__(
        self,
        accel_std: float = PAPER_ACCEL_STD,
        baro_std: float = PAPER_BARO_STD,
        h0: float = 0.0,
        p0: tuple[float, float] = (1.0, 0.01),
    ) -> None:
        self.q = accel_std * accel_std
        self.r = baro_std * baro_std
        self.h, self.v = h0, 0.0
        self.p00, self.p01, self.p11 = p0[0], 0.0, p0[1]

    def predict(self, dt: float, accel_up: float) -> None:
        b0, b1 = 0.5 * dt * dt, dt
        self.h += self.v * dt + b0 * accel_up
        self.v += b1 * accel_up
        p00, p01, p11 = self.p00, self.p01, self.p11
        q = self.q
        self.p00 = p00 + 2.0 * dt * p01 + dt * dt * p11 + q * b0 * b0
        self.p01 = p01 + dt * p11 + q * b0 * b1
        self.p11 = p11 + q * b1 * b1

    def update(self, z: float) -> float:
        s = self.p00 + self.r
        k0, k1 = self.p00 / s, self.p01 / s
        nu = z - self.h
        self.h += k0 * nu
        self.v += k1 * nu
        p00, p01, p11 = self.p00, self.p01, self.p11
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p11 = p11 - k1 * p01
        return nu

    @property
    def height_std(self) -> float:
        return float(np.sqrt(self.p00))


def paper_matrices(dt: float, accel_std: float = PAPER_ACCEL_STD) -> tuple[np.ndarray, ...]:
    """(F, B, Q) of one step: the reference form for filterpy."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[0.5 * dt * dt], [dt]])
    q = accel_std**2 * (b @ b.T)
    return f, b, q
