"""Barometer measurement model.

The barometric height ``z = s₀·ln(P₀/P)`` (the hypsometric equation at the scale s₀ the
estimator chose, :mod:`fusion.sources.baro.scale`; or the paper's eq. 5) measures::

    z = (1 + k)·h(t − Δ) + d(t − Δ) + w(t − Δ) + c·u + n,     n ~ N(0, R)

— the height scaled by the scale error k, the barometer's own drift d, the weather w and
the rotor downwash on the static port, c·u with u = ā/g the mean vertical acceleration
since the last sample in g while the motors run (thrust above or below hover; ArduPilot
configures the same effect as ``BARO1_THST_SCALE``, here it is learned; 0 when disarmed)
— for a sample Δ seconds older than the filter's time (``h(t − Δ) ≈ h − vΔ``, and so for d
and w with their rates). Linearised at the mean (an EKF row)::

    H (sparse): h 1 + k̂,  v −(1 + k̂)Δ,  d 1,  ḋ −Δ,  w 1,  ẇ −Δ,  k ĥ − v̂Δ,  c u

The thrust term keeps the downwash of an oscillation (more thrust at the bottom, less at
the top: the barometer's swing looks smaller than the IMU's) from posing as a scale error.

Outliers: a sample whose test ratio exceeds 1 fails the gate; between ``huber_sigma`` and
the gate the sample is down-weighted (Huber: R scaled by (|ν|/(k√S))²), so that no single
sample can pull the height by more than a k-σ sample would.
"""

from __future__ import annotations

import math

from fusion.atmosphere import paper_height
from fusion.filters.height import C_, D_, DD_, H_, K_, V_, W_, WD_, HeightFilter, Row

_BARO_IDX = (H_, V_, D_, DD_, W_, WD_, K_, C_)


def pressure_height(pressure_pa: float, p0_pa: float, scale_m: float, formula: str) -> float:
    """Height (m, up) of ``pressure_pa`` above the datum pressure ``p0_pa``."""
    if formula == "paper":
        return paper_height(pressure_pa, p0_pa)
    return scale_m * math.log(p0_pa / pressure_pa)


def baro_row(flt: HeightFilter, age_s: float, thrust_u: float = 0.0) -> tuple[Row, float]:
    """(H, predicted z) for a barometer sample ``age_s`` older than the (flushed) state,
    ``thrust_u`` the mean vertical acceleration in g (0 with the motors off)."""
    flt.flush()
    m = flt.mean
    k1 = 1.0 + m(K_)
    h_then = flt.h - flt.v * age_s
    row = Row(_BARO_IDX, (k1, -k1 * age_s, 1.0, -age_s, 1.0, -age_s, h_then, thrust_u))
    d_then = m(D_) - m(DD_) * age_s
    w_then = m(W_) - m(WD_) * age_s
    return row, k1 * h_then + d_then + w_then + m(C_) * thrust_u


def huber_noise(r: float, nis: float, huber_k: float) -> float:
    """R for a sample with normalised innovation ``nis`` = |ν|/√S (Huber down-weighting)."""
    if nis <= huber_k:
        return r
    return r * (nis / huber_k) ** 2
