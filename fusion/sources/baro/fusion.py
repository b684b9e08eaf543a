"""Barometer measurement model.

The barometric height (see :mod:`fusion.atmosphere`) measures ``h + b_p`` (the baro drift
state absorbs slow errors: weather left after the reference, thermal drift, prop wash). A
sample Δ seconds older than the filter's time measures ``h(t−Δ) ≈ h − vΔ``, hence
``H = [1, −Δ, 0, 1]``.

Outliers: a normalised innovation ``|ν|/√S`` beyond the gate is rejected outright (χ² test
with one degree of freedom); between ``huber_k`` and the gate the sample is down-weighted
(Huber: R scaled by (|ν|/(k√S))²), so that no single sample can pull the height by more
than a k-σ sample would.
"""

from __future__ import annotations

import math

from fusion.atmosphere import hypsometric_scale, paper_height


def pressure_height(pressure_pa: float, p0_pa: float, temperature_c: float, formula: str) -> float:
    """Height (m, up) of ``pressure_pa`` above the datum pressure ``p0_pa``."""
    if formula == "paper":
        return paper_height(pressure_pa, p0_pa)
    return hypsometric_scale(temperature_c) * math.log(p0_pa / pressure_pa)


def baro_hvec(delay_s: float) -> tuple[float, float, float, float]:
    """Measurement row for a sample ``delay_s`` seconds older than the filter state."""
    return (1.0, -delay_s, 0.0, 1.0)


def normalised_innovation(nu: float, hph: float, r: float) -> float:
    """|ν| / √S with S = H P Hᵀ + R."""
    return abs(nu) / math.sqrt(hph + r)


def huber_noise(r: float, nis: float, huber_k: float) -> float:
    """R for a sample with normalised innovation ``nis`` (Huber down-weighting)."""
    if nis <= huber_k:
        return r
    return r * (nis / huber_k) ** 2
