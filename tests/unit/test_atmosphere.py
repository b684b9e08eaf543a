"""fusion.atmosphere: barometric height formulas and WGS-84 normal gravity vs closed forms."""

from __future__ import annotations

import itertools
import math

import pytest

from fusion.atmosphere import (
    G0,
    KELVIN,
    P0_PA,
    R_DRY_AIR,
    hypsometric_height,
    hypsometric_scale,
    isa_pressure,
    isothermal_pressure,
    local_gravity,
    normal_gravity,
    paper_height,
)


@pytest.mark.parametrize("p", [101325.0, 100000.0, 95000.0, 80000.0, 50000.0])
@pytest.mark.parametrize("p0", [101325.0, 98000.0])
def test_paper_height_closed_form(p: float, p0: float) -> None:
    expected = 44330.0 * (1.0 - math.pow(p / p0, 0.19))
    assert paper_height(p, p0) == pytest.approx(expected, rel=1e-12, abs=1e-9)


def test_paper_height_zero_at_datum_and_sign() -> None:
    assert paper_height(P0_PA, P0_PA) == 0.0
    assert paper_height(P0_PA - 12.0, P0_PA) > 0.0  # lower pressure: higher (up-positive)
    assert paper_height(P0_PA + 12.0, P0_PA) < 0.0
    # ~1 m per 12 Pa near sea level
    assert paper_height(P0_PA - 12.0, P0_PA) == pytest.approx(1.0, rel=0.02)


def test_hypsometric_closed_form() -> None:
    p, p0, tc = 99000.0, 101000.0, 21.5
    expected = R_DRY_AIR * (tc + 273.15) / 9.80665 * math.log(p0 / p)
    assert hypsometric_height(p, p0, tc) == pytest.approx(expected, rel=1e-13)
    assert hypsometric_scale(tc) == pytest.approx(R_DRY_AIR * (tc + KELVIN) / G0, rel=1e-15)
    assert hypsometric_height(p0, p0, tc) == 0.0


@pytest.mark.parametrize("h", [0.5, 3.42, 10.0, 50.0, 200.0])
def test_hypsometric_matches_isa_for_small_heights(h: float) -> None:
    p = isa_pressure(h)
    # with the ISA layer's mean temperature the isothermal formula is exact to 2nd order
    t_mean = 15.0 - 0.0065 * h / 2.0
    assert hypsometric_height(p, P0_PA, t_mean) == pytest.approx(h, rel=2e-5)
    # at the sea-level 15 °C the error is the lapse over half the layer: 0.0065 h / 2 / T
    rel = 0.0065 * h / 2.0 / 288.15
    assert hypsometric_height(p, P0_PA, 15.0) == pytest.approx(h * (1 + rel), rel=2e-5)
    # the paper's eq. 5 is the ISA formula with rounded constants: within 0.2 %
    assert paper_height(p, P0_PA) == pytest.approx(h, rel=2e-3)


def test_isa_pressure_anchor_values() -> None:
    assert isa_pressure(0.0) == P0_PA
    # ICAO standard atmosphere: 89 874.6 Pa at 1000 m, 79 495 Pa at 2000 m
    assert isa_pressure(1000.0) == pytest.approx(89874.6, rel=1e-4)
    assert isa_pressure(2000.0) == pytest.approx(79495.2, rel=1e-4)


def test_15c_formula_reads_short_at_25c() -> None:
    """The issue's example: the paper's 3.42 m staircase in 25 °C air."""
    h_true = 3.42
    p = isothermal_pressure(h_true, P0_PA, 25.0)
    assert hypsometric_height(p, P0_PA, 25.0) == pytest.approx(h_true, rel=1e-12)
    for h15 in (hypsometric_height(p, P0_PA, 15.0), paper_height(p, P0_PA)):
        short = h_true - h15
        assert 0.030 < short / h_true < 0.040  # ~3.5 %
        assert short == pytest.approx(0.12, abs=0.01)
    # exactly the temperature ratio for the isothermal form
    assert hypsometric_height(p, P0_PA, 15.0) / h_true == pytest.approx(
        288.15 / 298.15, rel=1e-12
    )


@pytest.mark.parametrize("h", [-50.0, 0.0, 1.0, 3.42, 120.0, 1500.0])
@pytest.mark.parametrize("tc", [-20.0, 15.0, 35.0])
def test_isothermal_pressure_inverts_hypsometric(h: float, tc: float) -> None:
    p0 = 97000.0
    p = isothermal_pressure(h, p0, tc)
    assert hypsometric_height(p, p0, tc) == pytest.approx(h, rel=1e-12, abs=1e-9)
    assert isothermal_pressure(hypsometric_height(p, p0, tc), p0, tc) == pytest.approx(
        p, rel=1e-13
    )


def test_normal_gravity_equator_and_poles() -> None:
    assert normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert normal_gravity(90.0) == pytest.approx(9.8321849379, abs=1e-9)
    assert normal_gravity(-90.0) == pytest.approx(9.8321849379, abs=1e-9)
    # symmetric in latitude and monotonic from equator to pole
    assert normal_gravity(37.0) == pytest.approx(normal_gravity(-37.0), rel=1e-15)
    gs = [normal_gravity(lat) for lat in range(0, 91, 5)]
    assert all(b > a for a, b in itertools.pairwise(gs))
    # 45°: the classic 9.806199 m/s²
    assert normal_gravity(45.0) == pytest.approx(9.806199, abs=2e-6)


@pytest.mark.parametrize("lat", [0.0, 45.0, 60.0, 90.0])
def test_free_air_gradient(lat: float) -> None:
    dh = 100.0
    grad = (normal_gravity(lat, dh) - normal_gravity(lat, 0.0)) / dh
    assert grad == pytest.approx(-3.086e-6, rel=2e-3)
    # second order: the gradient steepens by 6·γ·h/a² (the 3h²/a² term of TR8350.2 eq. 4-3)
    h = 3000.0
    grad_far = (normal_gravity(lat, h + dh) - normal_gravity(lat, h)) / dh
    gamma = normal_gravity(lat, 0.0)
    assert grad_far - grad == pytest.approx(6.0 * gamma * h / 6378137.0**2, rel=1e-6)


def test_local_gravity_fallbacks() -> None:
    assert local_gravity(None, None) == G0
    assert local_gravity(None, 500.0) == G0
    assert local_gravity(math.nan, 0.0) == G0
    assert local_gravity(math.inf, 0.0) == G0
    assert local_gravity(48.0, None) == normal_gravity(48.0, 0.0)
    assert local_gravity(48.0, math.nan) == normal_gravity(48.0, 0.0)
    assert local_gravity(48.0, 420.0) == normal_gravity(48.0, 420.0)
    assert local_gravity(48.0, 420.0) < local_gravity(48.0, 0.0)


def test_standard_temperature_at_the_pressure_altitude() -> None:
    """With no air temperature known, the estimator takes the standard atmosphere's at the
    pressure altitude (ArduPilot SITL's ground at 584 m: 11.2 °C)."""
    from fusion.atmosphere import isa_pressure, isa_temperature_c, pressure_altitude

    assert isa_temperature_c(101325.0) == pytest.approx(15.0)
    for alt in (0.0, 584.0, 1500.0, 4000.0):
        p = isa_pressure(alt)
        assert pressure_altitude(p) == pytest.approx(alt, abs=1e-6)
        assert isa_temperature_c(p) == pytest.approx(15.0 - 0.0065 * alt, abs=1e-9)
