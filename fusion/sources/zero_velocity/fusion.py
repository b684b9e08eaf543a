"""Zero-velocity measurement: ``z = v = 0`` with noise σ_zv, ``H`` (sparse): v 1.

At rest the accelerometer bias is what keeps the integrated velocity from staying at zero,
so these updates make the vertical bias observable within seconds (Foxlin's ZUPT for
pedestrian navigation; the paper calibrated the bias from static orientations instead).
"""

from __future__ import annotations

from fusion.filters.height import V_, HeightFilter, Row

ZUPT_ROW = Row((V_,), (1.0,))


def zupt_row(flt: HeightFilter) -> tuple[Row, float]:
    """(H, predicted z) of a zero-velocity update."""
    flt.flush()
    return ZUPT_ROW, flt.v


def zupt_noise(noise_mps: float) -> float:
    return noise_mps * noise_mps
