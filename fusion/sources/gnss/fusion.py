"""GNSS altitude measurement model.

A receiver's altitude (m AMSL, or above the ellipsoid: only changes matter) measures the
true height — no barometric scale, no weather — plus the altitude of our datum a (a
constant, learnt at the first fix), a slow error e (multipath, atmosphere, satellite
geometry: first-order Gauss-Markov, stationary σ from the receiver's vertical accuracy,
correlation time ``error_tau_s``) and a white part n (learned)::

    z = h(t − Δ) + a + e + n        H (sparse): h 1,  v −Δ,  a 1,  e 1

Against the barometer's ``(1 + k)·h + d + w`` this observes the drift d + w (bounded at
σ_e however long the flight) and, over climbs, the scale error k.
"""

from __future__ import annotations

from fusion.filters.height import GA_, GE_, H_, V_, HeightFilter, Row

_GNSS_IDX = (H_, V_, GA_, GE_)


def gnss_row(flt: HeightFilter, age_s: float) -> tuple[Row, float]:
    """(H, predicted z) for a GNSS altitude ``age_s`` older than the (flushed) state."""
    flt.flush()
    row = Row(_GNSS_IDX, (1.0, -age_s, 1.0, 1.0))
    return row, flt.h - flt.v * age_s + flt.mean(GA_) + flt.mean(GE_)
