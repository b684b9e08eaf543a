"""The barometric scale: which air temperature turns ln(P₀/P) into metres, how sure it is,
and where it came from.

The hypsometric scale ``s = R_d·T/g₀`` needs the *air's* mean temperature T. Known for
sure only when configured (``[site] air_temperature_c``) or read from a reference barometer
declared an air-temperature sensor (``[reference] temperature_is_air``); an onboard or
ground barometer's die runs 5–25 K warmer than the air and is never taken as the air's.
Otherwise the standard atmosphere at the pressure altitude of the first reading is used.

The filter's scale-error state k (the barometer reads ``(1 + k)·h``) starts at 0 with the
prior σ of the choice (``scale_std_standard_atmosphere`` ≈ 15 K / 288 K, or
``scale_std_air_known``) and learns the rest from the IMU over vertical excursions and from
GNSS altitude. A temperature that becomes known later (a reference's air temperature) is
not a change of s₀ (the heights would step) but an observation of k:
``k = s₀/s(T) − 1`` with the variance of a 1 K error.
"""

from __future__ import annotations

import math

from fusion.atmosphere import (
    G0,
    KELVIN,
    PAPER_EXPONENT,
    PAPER_SCALE_M,
    R_DRY_AIR,
    hypsometric_scale,
    isa_temperature_c,
)

AIR_TEMPERATURE_STD_K = 1.0  # a known air temperature's error


def valid_temperature(temperature_c: float | None) -> bool:
    return temperature_c is not None and math.isfinite(temperature_c) \
        and -60.0 < temperature_c < 70.0


class BaroScale:
    """s₀ and the prior of k (see the module docstring)."""

    __slots__ = ("formula", "known", "prior_std", "scale_m", "source", "temperature_c")

    def __init__(self, formula: str = "hypsometric") -> None:
        self.formula = formula
        self.temperature_c = 15.0
        self.scale_m = hypsometric_scale(15.0)
        self.source = "ISA 15 °C (no barometer yet)"
        self.known = False
        self.prior_std = 0.0

    def choose(self, p0_pa: float, air_temperature_c: float | None,
               std_isa: float, std_known: float) -> None:
        """Decide s₀ at the first barometer reading ``p0_pa``."""
        if self.formula == "paper":
            # eq. 5's slope at P₀: d/dP of 44330·(1 − (P/P₀)^0.19) = 44330·0.19/P₀
            self.temperature_c = PAPER_SCALE_M * PAPER_EXPONENT * G0 / R_DRY_AIR - KELVIN
            self.scale_m = PAPER_SCALE_M * PAPER_EXPONENT
            self.source = "the paper's eq. 5 (standard atmosphere, 15 °C)"
            self.known, self.prior_std = False, std_isa
        elif valid_temperature(air_temperature_c):
            assert air_temperature_c is not None
            self.temperature_c = air_temperature_c
            self.scale_m = hypsometric_scale(air_temperature_c)
            self.source = "configured air temperature"
            self.known, self.prior_std = True, std_known
        else:
            self.temperature_c = isa_temperature_c(p0_pa)
            self.scale_m = hypsometric_scale(self.temperature_c)
            self.source = "standard atmosphere at the pressure altitude"
            self.known, self.prior_std = False, std_isa

    def scale_error_for(self, air_temperature_c: float) -> tuple[float, float]:
        """(k, var k) that a known air temperature implies for the chosen s₀."""
        s = hypsometric_scale(air_temperature_c)
        k = self.scale_m / s - 1.0
        sd = (1.0 + k) * AIR_TEMPERATURE_STD_K / (air_temperature_c + KELVIN)
        return k, sd * sd

    def effective_temperature_c(self, k: float) -> float:
        """The air temperature the scale s₀/(1 + k) corresponds to."""
        if not (math.isfinite(k) and k > -0.5):
            return self.temperature_c
        return self.scale_m / (1.0 + k) * G0 / R_DRY_AIR - KELVIN
