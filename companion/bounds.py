"""Plausibility bounds: the range a value from a link, a log or the command line must fall in.

One set for the whole companion (the estimator in ``fusion/`` keeps its own configurable
limits). A value outside is refused and counted where it is read, never passed on.
"""

from __future__ import annotations

import math

# static pressure: 20 kPa is ~11.8 km in the standard atmosphere (above any drone and any
# ground station); 120 kPa is above the highest sea-level pressure ever recorded
PRESSURE_MIN_PA = 20_000.0
PRESSURE_MAX_PA = 120_000.0
# air or sensor temperature
TEMPERATURE_MIN_K = 150.0
TEMPERATURE_MAX_K = 400.0
# local gravity on the Earth's surface (normal gravity spans 9.78-9.83 m/s²)
GRAVITY_MIN_MPS2 = 9.7
GRAVITY_MAX_MPS2 = 9.9
# a site: latitude and ellipsoidal height
LATITUDE_MAX_DEG = 90.0
ALTITUDE_MIN_M = -500.0
ALTITUDE_MAX_M = 10_000.0
# an accelerometer's clip level below half a g cannot hold the vehicle's weight
CLIP_MIN_G = 0.5
# wall-clock receive times in a log (tlog): 1990-01-01 .. 2100-01-01, µs since the epoch
RECEIVE_TIME_MIN_US = 631_152_000 * 1_000_000
RECEIVE_TIME_MAX_US = 4_102_444_800 * 1_000_000


def plausible_pressure(pressure_pa: float) -> bool:
    """A static pressure a barometer on or above the ground can read (False for NaN)."""
    return PRESSURE_MIN_PA <= pressure_pa <= PRESSURE_MAX_PA


def plausible_temperature_k(temperature_k: float) -> bool:
    return TEMPERATURE_MIN_K <= temperature_k <= TEMPERATURE_MAX_K


def plausible_gravity(g_mps2: float) -> bool:
    return math.isfinite(g_mps2) and GRAVITY_MIN_MPS2 < g_mps2 < GRAVITY_MAX_MPS2


def plausible_latitude(lat_deg: float) -> bool:
    return math.isfinite(lat_deg) and -LATITUDE_MAX_DEG <= lat_deg <= LATITUDE_MAX_DEG


def plausible_altitude(alt_m: float) -> bool:
    return math.isfinite(alt_m) and ALTITUDE_MIN_M <= alt_m <= ALTITUDE_MAX_M


def plausible_receive_time_us(t_us: int) -> bool:
    return RECEIVE_TIME_MIN_US <= t_us <= RECEIVE_TIME_MAX_US
