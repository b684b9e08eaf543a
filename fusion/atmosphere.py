"""Pressure <-> height, and WGS-84 normal gravity.

References
----------
* Tanigawa, Luinge, Schipper, Slycke, "Drift-Free Dynamic Height Sensor using MEMS IMU
  Aided by MEMS Pressure Sensor", WPNC 2008, eq. 5:
  ``Δh = 44330 · (1 − (P/P₀)^0.19) − h_init`` (the standard atmosphere at 15 °C).
* Hypsometric equation for an isothermal layer: ``Δh = (R_d · T / g₀) · ln(P₀ / P)``.
  Over the few hundred metres a drone flies, the layer's mean temperature T sets the scale:
  at 25 °C the 15 °C formula reads ~3.5 % short.
* NIMA TR8350.2 (WGS-84), eq. 4-1 (Somigliana normal gravity) and eq. 4-3 (free-air
  correction to second order in height).
"""

from __future__ import annotations

import math

from fusion.numeric import Num

R_DRY_AIR = 287.05287  # J/(kg·K), ICAO
G0 = 9.80665  # m/s², standard gravity (also the geopotential reference)
T0_K = 288.15  # K, ISA sea-level temperature
P0_PA = 101325.0  # Pa, ISA sea-level pressure
LAPSE_K_PER_M = 0.0065  # ISA tropospheric lapse rate
KELVIN = 273.15

PAPER_SCALE_M = 44330.0
PAPER_EXPONENT = 0.19

# WGS-84
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_GE = 9.7803253359  # normal gravity at the equator, m/s²
WGS84_K = 0.00193185265241  # Somigliana constant
WGS84_E2 = 0.00669437999013  # first eccentricity squared
WGS84_M = 0.00344978650684  # ω²a²b/GM


def paper_height(pressure_pa: Num, p0_pa: float) -> Num:
    """The paper's eq. 5 (without h_init): height of ``pressure_pa`` (a float or an array)
    above the level of ``p0_pa``, standard atmosphere at 15 °C."""
    h: Num = PAPER_SCALE_M * (1.0 - (pressure_pa / p0_pa) ** PAPER_EXPONENT)
    return h


def hypsometric_height(pressure_pa: float, p0_pa: float, temperature_c: float = 15.0) -> float:
    """Height of ``pressure_pa`` above the level of ``p0_pa`` for a layer at mean
    temperature ``temperature_c`` (°C)."""
    return (R_DRY_AIR * (temperature_c + KELVIN) / G0) * math.log(p0_pa / pressure_pa)


def hypsometric_scale(temperature_c: float) -> float:
    """Metres per unit of ln(P₀/P) at ``temperature_c``: dh = -scale · dP/P."""
    return R_DRY_AIR * (temperature_c + KELVIN) / G0


def isa_pressure(altitude_m: Num, p0_pa: float = P0_PA, t0_c: float = 15.0) -> Num:
    """ISA troposphere pressure at geopotential ``altitude_m`` (a float or an array) above
    the p0 level (the simulator's truth)."""
    t0 = t0_c + KELVIN
    exponent = G0 / (R_DRY_AIR * LAPSE_K_PER_M)
    p: Num = p0_pa * (1.0 - LAPSE_K_PER_M * altitude_m / t0) ** exponent
    return p


def pressure_altitude(pressure_pa: Num) -> Num:
    """ISA (geopotential) altitude of ``pressure_pa`` (a float or an array) above the
    101325 Pa level."""
    exponent = R_DRY_AIR * LAPSE_K_PER_M / G0
    h: Num = T0_K / LAPSE_K_PER_M * (1.0 - (pressure_pa / P0_PA) ** exponent)
    return h


def isa_temperature_c(pressure_pa: float) -> float:
    """Standard-atmosphere air temperature (°C) at the pressure altitude of
    ``pressure_pa``: the best guess when no air temperature is known (an onboard
    barometer's die reads 5–20 K warmer than the air)."""
    return T0_K - KELVIN - LAPSE_K_PER_M * pressure_altitude(pressure_pa)


def isothermal_pressure(height_m: float, p0_pa: float, temperature_c: float) -> float:
    """Inverse of :func:`hypsometric_height`."""
    return p0_pa * math.exp(-height_m / hypsometric_scale(temperature_c))


def normal_gravity(latitude_deg: float, altitude_m: float = 0.0) -> float:
    """WGS-84 normal gravity (m/s²) at geodetic latitude and ellipsoidal height, with the
    second-order free-air correction."""
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    g_surface = WGS84_GE * (1.0 + WGS84_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    h = altitude_m
    return g_surface * (
        1.0
        - (2.0 / WGS84_A) * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h
        + 3.0 / WGS84_A**2 * h * h
    )


def local_gravity(latitude_deg: float | None, altitude_m: float | None) -> float:
    """Local g from latitude/altitude when known, standard gravity otherwise (the filter's
    accelerometer-bias state absorbs what remains)."""
    if latitude_deg is None or not math.isfinite(latitude_deg):
        return G0
    alt = altitude_m if altitude_m is not None and math.isfinite(altitude_m) else 0.0
    return normal_gravity(latitude_deg, alt)
