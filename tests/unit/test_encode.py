"""companion.output.encode: the fields each autopilot needs, against its acceptance rules."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.output import encode as E  # noqa: N812
from fusion.frames import up_to_down
from fusion.samples import Estimate, Health


def est(h: float = 3.5, s: float = 0.2) -> Estimate:
    return Estimate(t=12.0, height_m=h, vz_mps=0.1, height_std_m=s, vz_std_mps=0.05,
                    accel_bias_mps2=0.0, baro_bias_m=0.0,
                    health=Health.INITIALISED | Health.CONVERGED)


CTX = E.VehicleContext(x=1.5, y=-2.0, attitude=(0.05, -0.1, 1.2))


@settings(max_examples=200, deadline=None)
@given(st.floats(0.005, 20.0))
def test_px4_covariance_is_sigma_squared_at_index_11(sigma):
    cov = E.px4_pose_covariance(sigma)
    assert len(cov) == 21
    assert cov[11] == pytest.approx(sigma * sigma, rel=1e-12)
    assert math.isfinite(cov[0]) and math.isfinite(cov[6])  # else EKF2_EVP_NOISE for all


@settings(max_examples=200, deadline=None)
@given(st.floats(0.005, 20.0))
def test_ardupilot_covariance_reads_back_as_sigma(sigma):
    cov = E.ardupilot_pose_covariance(sigma)
    assert cov[0] == 0.0 and cov[6] == 0.0
    assert cov[11] == pytest.approx(sigma**1.5, rel=1e-12)
    # AP_VisualOdom: noise = cbrt(cov0² + cov6² + cov11²)
    noise = (cov[0] ** 2 + cov[6] ** 2 + cov[11] ** 2) ** (1.0 / 3.0)
    assert noise == pytest.approx(sigma, rel=1e-9)
    assert E.ardupilot_noise_from_covariance(cov) == pytest.approx(sigma, rel=1e-9)


def test_odometry_ardupilot_frames_quality_and_attitude():
    enc = E.encode_odometry(est(), "ardupilot", 123456789, CTX, quality=80)
    f = enc.fields
    assert enc.name == "ODOMETRY"
    assert f["frame_id"] == 20 and f["child_frame_id"] == 12  # LOCAL_FRD / BODY_FRD
    assert f["quality"] == 80
    assert (f["x"], f["y"]) == (1.5, -2.0)
    assert f["z"] == up_to_down(3.5) == -3.5
    assert f["time_usec"] == 123456789
    assert all(math.isfinite(v) for v in f["q"])
    assert math.hypot(*f["q"]) == pytest.approx(1.0)
    assert E.ardupilot_noise_from_covariance(f["pose_covariance"]) == pytest.approx(0.2)
    assert math.isnan(f["velocity_covariance"][0])  # "unknown" per the spec


def test_odometry_px4_frame_estimator_and_covariance():
    f = E.encode_odometry(est(s=0.3), "px4", 5, CTX).fields
    assert f["frame_id"] in (E.MAV_FRAME_LOCAL_NED, E.MAV_FRAME_LOCAL_FRD)
    assert f["child_frame_id"] == E.MAV_FRAME_BODY_FRD
    assert f["estimator_type"] in (E.MAV_ESTIMATOR_TYPE_VISION, E.MAV_ESTIMATOR_TYPE_VIO)
    assert f["pose_covariance"][11] == pytest.approx(0.09)
    assert math.isnan(f["q"][0])  # no attitude from us: EKF2 does not take our yaw
    assert f["z"] == -3.5


def test_px4_refuses_frames_and_estimators_ekf2_ignores():
    with pytest.raises(E.EncodeError):
        E.encode_odometry(est(), "px4", 1, CTX, px4_frame=14)  # MOCAP_NED
    with pytest.raises(E.EncodeError):
        E.encode_odometry(est(), "px4", 1, CTX, px4_estimator=6)  # MOCAP


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
@pytest.mark.parametrize("output", ["odometry", "vision"])
@pytest.mark.parametrize("xy", [(math.nan, math.inf), (1e30, 2.0), (3.0, -2e5)])
def test_xy_always_finite(autopilot, output, xy):
    ctx = E.VehicleContext(x=xy[0], y=xy[1], attitude=None)
    enc = E.encode(est(), autopilot, output, 10, ctx)
    assert (enc.fields["x"], enc.fields["y"]) == (0.0, 0.0)


def test_vision_position_estimate_fields():
    f = E.encode_vision(est(2.0, 0.5), "ardupilot", 77, CTX).fields
    assert f["usec"] == 77
    assert f["z"] == -2.0
    assert (f["roll"], f["pitch"], f["yaw"]) == CTX.attitude
    assert E.ardupilot_noise_from_covariance(f["covariance"]) == pytest.approx(0.5)
    g = E.encode_vision(est(2.0, 0.5), "px4", 77, E.VehicleContext()).fields
    assert g["covariance"][11] == pytest.approx(0.25)
    assert (g["roll"], g["pitch"], g["yaw"]) == (0.0, 0.0, 0.0)


def test_distance_is_slant_range_in_whole_cm():
    roll, pitch = 0.2, -0.15
    ctx = E.VehicleContext(attitude=(roll, pitch, 0.0))
    enc = E.encode_distance(est(5.0), 1000, ctx, min_cm=5, max_cm=4000)
    f = enc.fields
    assert f["orientation"] == 25
    assert isinstance(f["current_distance"], int)
    assert f["current_distance"] == round(500.0 / (math.cos(roll) * math.cos(pitch)))
    assert (f["min_distance"], f["max_distance"]) == (5, 4000)
    assert not enc.clamped and f["signal_quality"] == 100


def test_distance_below_ground_datum_is_clamped_and_marked():
    enc = E.encode_distance(est(-0.4), 1000, E.VehicleContext(), min_cm=5, max_cm=4000)
    assert enc.clamped
    assert enc.fields["current_distance"] == 5
    assert enc.fields["signal_quality"] == 1  # "invalid signal"
    hi = E.encode_distance(est(60.0), 1000, E.VehicleContext(), min_cm=5, max_cm=4000)
    assert hi.clamped and hi.fields["current_distance"] == 4000


def test_distance_covariance_fits_uint8():
    assert E.encode_distance(est(3.0, 0.05), 0, E.VehicleContext()).fields["covariance"] == 25
    assert E.encode_distance(est(3.0, 0.5), 0, E.VehicleContext()).fields["covariance"] == 255


@pytest.mark.parametrize("h,s", [(math.nan, 0.2), (1.0, math.nan), (math.inf, 0.2), (1.0, 0.0),
                                 (1e30, 0.2), (-1.0001e5, 0.2)])
def test_non_finite_estimates_are_refused(h, s):
    for out in E.OUTPUTS:
        with pytest.raises(E.EncodeError):
            E.encode(est(h, s), "px4", out, 1, CTX)


def test_too_much_tilt_for_a_range():
    with pytest.raises(E.EncodeError):
        E.encode_distance(est(), 0, E.VehicleContext(attitude=(1.2, 0.0, 0.0)))


def test_fields_pack_as_mavlink2():
    """Every encoded message packs with pymavlink (right names, types and lengths)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    m = mav2.MAVLink(None, srcSystem=1, srcComponent=197)
    for ap in E.AUTOPILOTS:
        for out in E.OUTPUTS:
            enc = E.encode(est(), ap, out, 2**40, CTX)
            msg = getattr(m, enc.name.lower() + "_encode")(**enc.fields)
            buf = msg.pack(m)
            back = m.decode(bytearray(buf))
            assert back.get_type() == enc.name
            if out != "distance":
                assert back.to_dict()["z"] == pytest.approx(-3.5)


def test_default_output_per_autopilot():
    assert E.default_output("px4") == "odometry"
    assert E.default_output("ardupilot") == "odometry"
    with pytest.raises(E.EncodeError):
        E.default_output("inav")
