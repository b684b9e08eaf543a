"""Simulator building blocks: smooth paths, attitude kinematics, sensor error functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.sim import sensors as sn
from fusion.sim.trajectory import (
    MinJerkPath,
    MotionBuilder,
    WindowedSine,
    body_rates_from_euler_rates,
    thrust_attitude,
)


def _fd(fn, t: np.ndarray, h: float = 1e-5) -> np.ndarray:
    return (fn(t + h) - fn(t - h)) / (2 * h)


@pytest.mark.parametrize(
    "part",
    [
        MinJerkPath([0.0, 1.0, 2.5, 4.0], [0.0, 2.0, -1.0, 0.5]),
        WindowedSine(0.3, 1.7, 0.5, 3.5, ramp=0.8, phase=0.4),
    ],
    ids=["septic", "windowed-sine"],
)
def test_closed_form_derivatives(part):
    t = np.linspace(-0.5, 4.5, 2001)
    _, v, a = part.evaluate(t)
    np.testing.assert_allclose(v, _fd(lambda s: part.evaluate(s)[0], t), atol=1e-6)
    np.testing.assert_allclose(a, _fd(lambda s: part.evaluate(s)[1], t), atol=1e-5)

    # C³: the jerk has no jumps, so its largest sample-to-sample change halves with the
    # step (a jump would stay the same size)
    def max_jerk_step(n: int) -> float:
        tt = np.linspace(-0.5, 4.5, n)
        jerk = np.diff(part.evaluate(tt)[2]) / np.diff(tt)
        return float(np.max(np.abs(np.diff(jerk))))

    assert max_jerk_step(8001) < 0.6 * max_jerk_step(4001)


def test_septic_is_rest_to_rest_through_knots():
    p = MinJerkPath([1.0, 3.0], [0.0, 2.0])
    x, v, a = p.evaluate(np.array([0.0, 1.0, 2.0, 3.0, 9.0]))
    np.testing.assert_allclose(x, [0.0, 0.0, 1.0, 2.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(v[[0, 1, 3, 4]], 0.0, atol=1e-15)
    np.testing.assert_allclose(a[[0, 1, 3, 4]], 0.0, atol=1e-15)
    t = np.linspace(1.0, 3.0, 20001)
    _, v, a = p.evaluate(t)
    assert v.max() == pytest.approx(2.1875 * 2.0 / 2.0, rel=1e-6)
    assert a.max() == pytest.approx(7.513 * 2.0 / 4.0, rel=1e-3)
    with pytest.raises(ValueError):
        MinJerkPath([0.0, 0.0], [1.0, 2.0])


def test_builder_holds_axes_not_moved():
    b = MotionBuilder()
    b.rest(2.0).move(1.0, up=1.0).hold(1.0).move(2.0, north=3.0).move_by(1.0, up=-0.5)
    traj = b.build()
    assert traj.duration == pytest.approx(7.0)
    kin = traj.kinematics(np.array([1.0, 3.0, 3.5, 5.0, 7.0]))
    np.testing.assert_allclose(kin.height, [0.0, 1.0, 1.0, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(kin.pos_ned[:, 0], [0.0, 0.0, 0.0, 1.5, 3.0], atol=1e-12)
    assert traj.rest_intervals == [(0.0, 2.0)]
    with pytest.raises(ValueError):
        MotionBuilder(altitude=1.0)


def test_body_rates_from_euler_rates():
    # pure yaw rate on a level body: r = ψ̇
    pqr = body_rates_from_euler_rates(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1),
                                      np.array([0.3]))
    np.testing.assert_allclose(pqr, [[0.0, 0.0, 0.3]], atol=1e-15)
    # yaw rate on a pitched body splits between p and r; rolled: between q and r
    pqr = body_rates_from_euler_rates(np.zeros(1), np.array([0.5]), np.zeros(1), np.zeros(1),
                                      np.array([1.0]))
    np.testing.assert_allclose(pqr, [[-math.sin(0.5), 0.0, math.cos(0.5)]], atol=1e-15)
    # the norm of the body rate is the rotation speed: constant for a uniform yaw turn
    b = MotionBuilder(roll=0.2, pitch=-0.1)
    b.move(4.0, yaw=math.pi)
    traj = b.build()
    t = np.linspace(0.1, 3.9, 50)
    w = traj.body_rates(t)
    _, _, dyaw = traj.yaw.evaluate(t)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), np.abs(traj.yaw.evaluate(t)[1]),
                               rtol=1e-6)
    assert dyaw.shape == t.shape


def test_thrust_attitude_small_angle_and_exact():
    g = 9.8
    a = np.array([0.5, 1.0, 3.0])
    zero = np.zeros(3)
    roll, pitch = thrust_attitude(a, zero, zero, zero, g)  # forward acceleration
    np.testing.assert_allclose(pitch, -np.arctan(a / g), rtol=1e-12)
    np.testing.assert_allclose(roll, 0.0, atol=1e-15)
    roll, pitch = thrust_attitude(zero, a, zero, zero, g)  # to the right, heading north
    np.testing.assert_allclose(roll, np.arctan(a / g), rtol=1e-12)
    roll, pitch = thrust_attitude(zero, a, zero, np.full(3, math.pi / 2), g)  # heading east
    np.testing.assert_allclose(pitch, -np.arctan(a / g), rtol=1e-12)
    np.testing.assert_allclose(roll, 0.0, atol=1e-12)


def test_first_order_response_and_armed():
    tr = np.array([[0.0, 0.0], [10.0, 1.0], [30.0, 0.0]])
    t = np.array([0.0, 9.9, 10.0, 20.0, 30.0, 40.0])
    x = sn.first_order_response(t, tr, 10.0)
    e1 = 1 - math.exp(-1)
    e2 = 1 - math.exp(-2)
    np.testing.assert_allclose(x, [0, 0, 0, e1, e2, e2 * math.exp(-1)], atol=1e-12)
    np.testing.assert_array_equal(sn.armed_at(t, tr), [False, False, True, True, False, False])


def test_error_functions():
    thrust = np.array([0.0, 0.25, 1.0, 1.0])
    armed = np.array([False, True, True, True])
    hag = np.array([0.0, 0.0, 0.0, 2.0])
    ge = sn.ground_effect_m(hag, thrust, armed, 0.5, 0.3)
    np.testing.assert_allclose(ge, [0.0, -0.125, -0.5, -0.5 * math.exp(-2 / 0.3)])
    pw = sn.prop_wash_m(thrust, np.array([0, 0, 0, 5.0]), armed, 0.2, 0.002)
    np.testing.assert_allclose(pw, [0.0, 0.05, 0.2, 0.25])
    np.testing.assert_allclose(sn.quantise(np.array([0.04, 0.06, -0.16]), 0.1), [0.0, 0.1, -0.2])
    p = sn.weather_p0(np.array([0.0, 3600.0]), 1e5, 190.0)
    np.testing.assert_allclose(p, [1e5, 1e5 + 190.0])
    front = sn.weather_p0(np.array([0.0, 300.0, 1e5]), 1e5, 0.0, -200.0, 300.0, 60.0)
    # −200 Pa centred at 300 s, zero at t = 0
    np.testing.assert_allclose(front, [1e5, 1e5 - 100.0 * (0 - math.tanh(-5)),
                                       1e5 - 100.0 * (1 - math.tanh(-5))], rtol=1e-12)


def test_bias_walk_growth():
    rng = np.random.Generator(np.random.PCG64(1))
    t = np.arange(0, 100.0, 0.01)
    ends = np.array([sn.accel_bias_walk(rng, t, np.zeros(3), 1e-3)[-1] for _ in range(200)])
    # σ(T) = σ_rw·√T = 0.01 m/s² after 100 s
    assert ends.std() == pytest.approx(1e-3 * math.sqrt(t[-1]), rel=0.1)


def test_vibration_aliases_away_from_dc():
    rng = np.random.Generator(np.random.PCG64(2))
    model = sn.MULTICOPTER.vibration
    t = np.arange(0, 20.0, 1 / 200.0)
    for thrust in (0.25, 0.7, 1.0, 1.4):
        acc, _ = sn.vibration(rng, t, np.full(t.size, thrust), model)
        assert abs(acc[:, 2].mean()) < 0.01 * thrust + 0.005  # no rectified DC bias
        assert acc[:, 2].std() == pytest.approx(
            thrust * math.sqrt(sum(a * a / 2 for a in (model.rotor_amp_mps2[2],
                                                        model.blade_amp_mps2[2]))
                               + model.broadband_mps2[2] ** 2), rel=0.15)
    acc, _ = sn.vibration(rng, t, np.zeros(t.size), model)
    assert not acc.any()


def test_sample_times_monotonic_with_jitter():
    rng = np.random.Generator(np.random.PCG64(3))
    t = sn.sample_times(rng, 10.0, 200.0, 2e-3)
    assert t.size == 2000 and t[0] >= 0.0 and t[-1] < 10.0
    assert np.all(np.diff(t) > 0.0)
