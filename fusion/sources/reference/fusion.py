"""Reference barometer measurement model.

The reference sits still, so its apparent height ``y = s₀·ln(P_ref,0 / P_ref)`` (at the
vehicle's scale s₀, so that both barometers speak the same metres) is the weather plus the
reference's own offset — and it says nothing about the vehicle's height::

    y = w(t − Δ) + r + n,   n ~ N(0, R_ref)       H (sparse): w 1,  ẇ −Δ,  r 1

for a sample Δ seconds older than the filter. The weather w is the same state the vehicle's
barometer sees (``z = (1 + k)·h + d + w``): how much of the reference's noise reaches the
height follows from the noises and the weather's process noise, not from a hand-set time
constant, and a reference whose noise is learned honestly cannot make the height worse
than ignoring it.
"""

from __future__ import annotations

from fusion.filters.height import R_, W_, WD_, HeightFilter, Row

_REFERENCE_IDX = (W_, WD_, R_)


def reference_row(flt: HeightFilter, age_s: float) -> tuple[Row, float]:
    """(H, predicted y) for a reference sample ``age_s`` older than the (flushed) state."""
    flt.flush()
    row = Row(_REFERENCE_IDX, (1.0, -age_s, 1.0))
    return row, flt.mean(W_) - flt.mean(WD_) * age_s + flt.mean(R_)
