"""Accelerometer error model (the paper's eq. 2–4) and applying a calibration.

The accelerometer output is modelled as ``y = (I + Δ) f + b + n`` with f the true specific
force, Δ = diag(k − 1) the per-axis gain error, b the bias vector and n white noise. A
wrong local g acts like a bias along the vertical. A calibration (see
:mod:`fusion.calibration`) inverts the deterministic part: ``f̂ = (y − b) / k``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fusion.atmosphere import G0


@dataclass(slots=True, frozen=True)
class AccelCalibration:
    """Per-axis bias (m/s², body FRD), gain (1 + Δ) and the local gravity to use."""

    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gravity: float = G0
    source: str = "none"

    def __post_init__(self) -> None:
        vals = (*self.bias, *self.gain, self.gravity)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("calibration values must be finite")
        if any(k <= 0.5 or k >= 1.5 for k in self.gain):
            raise ValueError(f"implausible accelerometer gain {self.gain}")
        if not 9.7 < self.gravity < 9.9:
            raise ValueError(f"implausible gravity {self.gravity} m/s²")

    def correct(self, ax: float, ay: float, az: float) -> tuple[float, float, float]:
        """Calibrated specific force from a raw measurement."""
        b, k = self.bias, self.gain
        return (ax - b[0]) / k[0], (ay - b[1]) / k[1], (az - b[2]) / k[2]

    def apply(self, f: tuple[float, float, float]) -> tuple[float, float, float]:
        """The forward model without noise: what the sensor reads for true force f."""
        b, k = self.bias, self.gain
        return f[0] * k[0] + b[0], f[1] * k[1] + b[1], f[2] * k[2] + b[2]
