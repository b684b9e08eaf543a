"""Zero-velocity measurement: ``z = v = 0`` with noise σ_zv, ``H = [0, 1, 0, …, 0]``.

At rest the accelerometer bias is what keeps the integrated velocity from staying at zero,
so these updates make the vertical bias observable within seconds (Foxlin's ZUPT for
pedestrian navigation; the paper calibrated the bias from static orientations instead).
"""

from __future__ import annotations

import numpy as np

from fusion.filters.height import N_STATES, V_, HeightFilter

ZUPT_HVEC = np.zeros(N_STATES)
ZUPT_HVEC[V_] = 1.0
ZUPT_HVEC.flags.writeable = False


def zupt_row(flt: HeightFilter) -> tuple[np.ndarray, float]:
    """(H, predicted z) of a zero-velocity update."""
    flt.flush()
    return ZUPT_HVEC, flt.v


def zupt_noise(noise_mps: float) -> float:
    return noise_mps * noise_mps
