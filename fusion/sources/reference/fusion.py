"""Reference barometer measurement model.

The reference sits still, so its apparent height ``y = s₀·ln(P_ref,0 / P_ref)`` (at the
vehicle's scale s₀, so that both barometers speak the same metres) is the weather plus the
reference's own offset — and it says nothing about the vehicle's height::

    y = w(t − Δ) + r + n,   n ~ N(0, R_ref)       H = [0, 0, 0, 0, 0, 1, −Δ, 0, 0, 1, 0, 0]

for a sample Δ seconds older than the filter. The weather w is the same state the vehicle's
barometer sees (``z = (1 + k)·h + d + w``): how much of the reference's noise reaches the
height follows from the noises and the weather's process noise, not from a hand-set time
constant, and a reference whose noise is learned honestly cannot make the height worse
than ignoring it.
"""

from __future__ import annotations

import numpy as np

from fusion.filters.height import N_STATES, R_, W_, WD_, HeightFilter


def reference_row(flt: HeightFilter, age_s: float) -> tuple[np.ndarray, float]:
    """(H, predicted y) for a reference sample ``age_s`` older than the (flushed) state."""
    flt.flush()
    hvec = np.zeros(N_STATES)
    hvec[W_] = 1.0
    hvec[WD_] = -age_s
    hvec[R_] = 1.0
    return hvec, flt.mean(W_) - flt.mean(WD_) * age_s + flt.mean(R_)
