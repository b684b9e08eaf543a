"""Zero-velocity measurement: ``z = v = 0`` with noise σ_zv, ``H = [0, 1, 0, 0]``.

At rest the accelerometer bias is what keeps the integrated velocity from staying at zero,
so these updates make the vertical bias observable within seconds (Foxlin's ZUPT for
pedestrian navigation; the paper calibrated the bias from static orientations instead).
"""

from __future__ import annotations

ZUPT_HVEC = (0.0, 1.0, 0.0, 0.0)


def zupt_noise(noise_mps: float) -> float:
    return noise_mps * noise_mps
