"""fusion.calibration and fusion.static_detect: the static multi-orientation fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.atmosphere import G0, normal_gravity
from fusion.calibration import (
    MG,
    ORIENTATIONS,
    SIX_FACES,
    TILTED_POSES,
    CalibrationOptions,
    assess,
    classify_orientation,
    coverage,
    fit_ellipsoid,
    simulate_static_session,
)
from fusion.static_detect import (
    StillConfig,
    StillTracker,
    clean_imu,
    find_still_segments,
)

BIAS = np.array([0.12, -0.08, 0.20])
GAIN = np.array([1.002, 0.997, 1.004])


def _detect(sess, cfg: StillConfig | None = None):
    t, a, g, _ = clean_imu(sess.t, sess.accel, sess.gyro)
    return find_still_segments(t, a, g, cfg or StillConfig())


def _report(sess, options: CalibrationOptions | None = None, cfg: StillConfig | None = None):
    det = _detect(sess, cfg)
    cfg = cfg or StillConfig()
    return assess(det.segments, options, det.longest_still_s, cfg.min_duration_s)


# --------------------------------------------------------------------------- frames


def test_level_at_rest_reads_minus_g_and_is_plus_z_down():
    assert classify_orientation((0.0, 0.0, -G0)) == "+z down"
    assert classify_orientation((G0, 0.0, 0.0)) == "-x down"  # nose up: x reads +g
    assert classify_orientation((0.0, -G0, 0.0)) == "+y down"
    assert classify_orientation((0.0, 0.0, G0)) == "-z down"
    assert classify_orientation((5.0, 5.0, -6.0)) == "tilted"
    sess = simulate_static_session(poses=[(0.0, 0.0, 0.0)], still_s=2.0, bias=(0, 0, 0),
                                   gain=(1, 1, 1), accel_noise_mps2=0.0)
    np.testing.assert_allclose(sess.accel[0], (0.0, 0.0, -G0), atol=1e-12)


def test_simulated_faces_are_the_labelled_orientations():
    det = _detect(simulate_static_session(seed=1))
    labels = [classify_orientation(s.accel_mean) for s in det.segments]
    assert labels == [*SIX_FACES, "tilted", "tilted", "tilted"]
    present, missing = coverage(labels)
    assert present == list(ORIENTATIONS) and missing == []


# --------------------------------------------------------------------------- detection


def test_still_segments_lie_inside_the_true_still_spans():
    sess = simulate_static_session(seed=2)
    det = _detect(sess)
    assert len(det.segments) == len(sess.poses)
    for seg, (t0, t1) in zip(det.segments, sess.still_spans, strict=True):
        assert t0 - 1e-9 <= seg.t0 and seg.t1 <= t1 + 1e-9
        assert seg.duration > 0.7 * (t1 - t0)  # a window's margin at each end, no more
        assert not seg.saturated(25)


def test_min_duration_and_a_moving_vehicle():
    sess = simulate_static_session(seed=3)
    assert _detect(sess, StillConfig(min_duration_s=3.6)).segments == []
    moving = simulate_static_session(still_s=0.3, move_s=1.5, seed=4)
    det = _detect(moving)
    assert det.segments == [] and det.longest_still_s < 2.0
    rep = assess(det.segments, None, det.longest_still_s, 2.0)
    assert rep.refused and rep.reason.startswith("no still segments: the vehicle was moving")
    assert "need 2 s" in rep.reason


def test_nonfinite_and_backwards_samples_are_skipped_and_counted():
    sess = simulate_static_session(seed=5)
    t, a, g = sess.t.copy(), sess.accel.copy(), sess.gyro.copy()
    a[100, 0] = np.nan
    g[200, 2] = np.inf
    t[300] = t[299]  # duplicate time
    t[400] = t[10]  # backwards
    t2, a2, g2, stats = clean_imu(t, a, g)
    assert stats.as_dict() == {"total": len(t), "nonfinite": 2, "backwards": 2}
    assert len(t2) == len(t) - 4 and np.all(np.diff(t2) > 0)
    assert np.isfinite(a2).all() and np.isfinite(g2).all()


def test_a_time_gap_splits_a_still_segment():
    sess = simulate_static_session(poses=[(0.0, 0.0, 0.0)], still_s=10.0, seed=6)
    t = sess.t.copy()
    t[1000:] += 1.0  # one second without samples in the middle
    det = find_still_segments(t, sess.accel, sess.gyro, StillConfig())
    assert len(det.segments) == 2
    assert det.segments[0].t1 < t[1000] - 0.5 and det.segments[1].t0 >= t[1000]


@pytest.mark.slow
def test_streaming_tracker_matches_the_batch_detector():
    sess = simulate_static_session(seed=7)
    tracker = StillTracker(StillConfig())
    got = []
    for ti, a, g in zip(sess.t, sess.accel, sess.gyro, strict=True):
        seg = tracker.add(float(ti), tuple(a), tuple(g))
        if seg is not None:
            got.append(seg)
    batch = _detect(sess).segments
    assert len(got) == len(batch) == len(sess.poses)
    for s_live, s_batch in zip(got, batch, strict=True):
        assert s_live.duration >= 2.0
        # same pose, different samples: means agree to the noise of a ~400-sample mean
        assert np.abs(np.subtract(s_live.accel_mean, s_batch.accel_mean)).max() < 0.005


# --------------------------------------------------------------------------- the fit


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_bias_within_1_mg_and_gain_within_0_05_percent(seed):
    sess = simulate_static_session(bias=tuple(BIAS), gain=tuple(GAIN), seed=seed)
    rep = _report(sess)
    assert rep.verdict == "good", rep.reason
    f = rep.fit
    assert np.abs(f.bias - BIAS).max() < MG
    assert np.abs(f.gain / GAIN - 1.0).max() < 5e-4
    assert np.abs(f.residuals_mg).max() < 1.0
    assert f.condition < 3.0 and f.dof == len(sess.poses) - 6
    # the reported 1σ is honest: errors within 4σ
    assert np.all(np.abs(f.bias - BIAS) < 4 * f.bias_std + 1e-5)
    cal = rep.calibration("sim")
    fx, fy, fz = cal.correct(*sess.accel[0])
    assert math.hypot(fx, fy, fz) == pytest.approx(G0, abs=0.1)


def test_six_faces_alone_are_exact_and_marginal():
    sess = simulate_static_session(poses=list(SIX_FACES.values()), seed=8)
    rep = _report(sess)
    assert rep.verdict == "marginal" and "exactly determined" in rep.reason
    assert np.abs(rep.fit.bias - BIAS).max() < MG
    assert np.abs(rep.fit.gain / GAIN - 1.0).max() < 5e-4
    assert np.abs(rep.fit.residuals_mg).max() < 1e-6


def test_noise_free_fit_is_exact_at_local_gravity():
    g = normal_gravity(45.0, 300.0)
    sess = simulate_static_session(gravity=g, accel_noise_mps2=0.0, gyro_noise_rps=0.0,
                                   seed=9)
    # noise-free samples repeat exactly: switch the clipping-by-repeats check off here
    rep = _report(sess, CalibrationOptions(gravity=g, gravity_source="test", repeat_run=10**9),
                  StillConfig(repeat_run=10**9))
    np.testing.assert_allclose(rep.fit.bias, BIAS, atol=1e-9)
    np.testing.assert_allclose(rep.fit.gain, GAIN, rtol=1e-10)


def test_common_gain_and_g_cannot_be_told_apart():
    """Scaling g by c scales every gain by c with the same residuals: the data cannot pick
    one, so the fit fixes g and says so."""
    sess = simulate_static_session(seed=10)
    segs = _detect(sess).segments
    means = np.array([s.accel_mean for s in segs])
    a = fit_ellipsoid(means, G0)
    c = 1.003
    b = fit_ellipsoid(means, G0 * c)
    np.testing.assert_allclose(b.gain, a.gain / c, rtol=1e-9)
    np.testing.assert_allclose(b.bias, a.bias, atol=1e-9)
    np.testing.assert_allclose(b.residuals, a.residuals * c, atol=1e-9)
    rep = assess(segs)
    assert any("cannot be told apart" in n for n in rep.notes)
    assert rep.gravity == G0


def test_cross_axis_terms_noise_free():
    rng = np.random.default_rng(11)
    M = np.array([[1.002, 0.004, -0.003], [0.0, 0.997, 0.002], [0.0, 0.0, 1.004]])
    dirs = rng.normal(size=(14, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    Y = (dirs * -G0) @ M.T + BIAS
    fit = fit_ellipsoid(Y, G0, cross_axis=True)
    assert fit.converged
    np.testing.assert_allclose(fit.matrix, M, atol=1e-9)
    np.testing.assert_allclose(fit.bias, BIAS, atol=1e-8)


def test_cross_axis_needs_more_than_the_six_faces():
    sess = simulate_static_session(poses=list(SIX_FACES.values()), seed=12)
    rep = _report(sess, CalibrationOptions(cross_axis=True))
    assert rep.refused and "need at least 9" in rep.reason
    sess = simulate_static_session(poses=[*SIX_FACES.values(), *TILTED_POSES,
                                          (60.0, -20.0, 0.0), (-120.0, 40.0, 0.0),
                                          (10.0, -55.0, 0.0)], seed=13)
    rep = _report(sess, CalibrationOptions(cross_axis=True))
    assert not rep.refused, rep.reason
    assert np.abs(rep.fit.bias - BIAS).max() < MG
    assert np.abs(rep.fit.gain / GAIN - 1.0).max() < 5e-4
    # the true sensor has none: the fitted cross-axis terms are noise (~1e-3 here)
    assert np.abs(rep.fit.matrix - np.diag(np.diag(rep.fit.matrix))).max() < 2e-3


# --------------------------------------------------------------------------- refusals


def test_too_few_orientations_is_refused_with_the_missing_ones():
    sess = simulate_static_session(poses=list(SIX_FACES.values())[:5], seed=14)
    rep = _report(sess)
    assert rep.refused and rep.fit is None
    assert rep.reason.startswith("too few orientations: 5 distinct directions")
    assert rep.missing == ["-z down"]
    with pytest.raises(Exception, match="too few orientations"):
        rep.calibration()


def test_poorly_conditioned_geometry_is_refused():
    # seven poses, all within 60° of level: enough directions, too little leverage
    poses = [(0, 0, 0), (60, 0, 0), (-60, 0, 0), (0, 60, 0), (0, -60, 0), (40, 40, 0),
             (-40, -40, 0)]
    rep = _report(simulate_static_session(poses=poses, seed=15))
    assert rep.refused and rep.reason.startswith("poorly conditioned geometry")
    assert rep.fit is not None and rep.fit.condition > 100.0


def test_saturation_is_refused():
    sess = simulate_static_session(seed=16)
    clipped = np.clip(sess.accel, -9.0, 9.0)  # a sensor range that cannot hold 1 g
    t, a, g, _ = clean_imu(sess.t, clipped, sess.gyro)
    det = find_still_segments(t, a, g, StillConfig(clip_level_mps2=9.0))
    assert det.clipped_total > 0
    rep = assess(det.segments)
    assert rep.refused and rep.reason.startswith("saturation:")
    # without the level: the exact repeats at the extreme give it away
    det = find_still_segments(t, a, g, StillConfig())
    rep = assess(det.segments)
    assert rep.refused and "identical samples at the extreme" in rep.reason


def test_inconsistent_pose_is_refused_not_fitted():
    sess = simulate_static_session(seed=17)
    segs = _detect(sess).segments
    bad = segs[6]

    def with_offset(dx: float):
        shifted = type(bad)(bad.t0, bad.t1, bad.n, tuple(np.add(bad.accel_mean, (dx, 0, 0))),
                            bad.accel_std, bad.gyro_mean)
        return assess([*segs[:6], shifted, *segs[7:]])

    # a "still" pose 0.5 m/s² off (e.g. a steady push): no longer good ...
    rep = with_offset(0.5)
    assert rep.verdict == "marginal" and rep.reason.startswith("residuals")
    # ... and 1 m/s² off: refused
    rep = with_offset(1.0)
    assert rep.refused and rep.reason.startswith("residual of")
    assert "tilted segment at t=" in rep.reason


def test_wrong_units_are_refused_as_implausible():
    sess = simulate_static_session(seed=18)
    segs = _detect(sess).segments
    milli_g = [type(s)(s.t0, s.t1, s.n, tuple(np.asarray(s.accel_mean) / MG), s.accel_std,
                       s.gyro_mean) for s in segs]
    rep = assess(milli_g)
    assert rep.refused and rep.reason.startswith("implausible gains")
