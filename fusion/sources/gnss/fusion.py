"""GNSS altitude measurement model.

A receiver's altitude (m AMSL, or above the ellipsoid: only changes matter) measures the
true height — no barometric scale, no weather — plus the altitude of our datum a (a
constant, learnt at the first fix), a slow error e (multipath, atmosphere, satellite
geometry: first-order Gauss-Markov, stationary σ from the receiver's vertical accuracy,
correlation time ``error_tau_s``) and a white part n (learned)::

    z = h(t − Δ) + a + e + n        H = [1, −Δ, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1]

Against the barometer's ``(1 + k)·h + d + w`` this observes the drift d + w (bounded at
σ_e however long the flight) and, over climbs, the scale error k.
"""

from __future__ import annotations

import numpy as np

from fusion.filters.height import GA_, GE_, H_, N_STATES, V_, HeightFilter


def gnss_row(flt: HeightFilter, age_s: float) -> tuple[np.ndarray, float]:
    """(H, predicted z) for a GNSS altitude ``age_s`` older than the (flushed) state."""
    flt.flush()
    hvec = np.zeros(N_STATES)
    hvec[H_] = 1.0
    hvec[V_] = -age_s
    hvec[GA_] = 1.0
    hvec[GE_] = 1.0
    return hvec, flt.h - flt.v * age_s + flt.mean(GA_) + flt.mean(GE_)
