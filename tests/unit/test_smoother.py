"""fusion.smoother: the RTS smoother against filterpy and against a per-step textbook RTS.

(a) ``rts_reference`` (per-step textbook form) equals ``filterpy``'s ``rts_smoother`` on a
    sequence without control input (filterpy's smoother ignores B u).
(b) ``smooth_track``, fed by :class:`EpochRecorder` while a :class:`HeightFilter` is driven
    exactly as :class:`fusion.estimator.Estimator` drives it, equals ``rts_reference`` run
    on the per-IMU-step model (``height_matrices`` at every step, control input in the
    priors), at every IMU sample.
(c) ``Estimator(record=True).smooth()`` on a short rest scenario: finite, aligned, and
    consistent with the forward filter where no later measurement can change it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusion.atmosphere import G0, P0_PA, isothermal_pressure
from fusion.estimator import Estimator
from fusion.filters.height import (
    D_,
    H_,
    N_STATES,
    V_,
    W_,
    HeightFilter,
    HeightNoise,
    Row,
    height_matrices,
)
from fusion.smoother import EpochRecorder, rts_reference, smooth_track
from fusion.sources.zero_velocity.fusion import ZUPT_ROW

N = N_STATES
P0 = (0.25, 0.09, 0.25, 0.25, 0.04, 1e-4, 1e-3, 1e-4, 2.5e-3, 2.5e-3, 0.04, 1.0, 1.0, 1.0, 1.0)


def _noise(k: int) -> HeightNoise:
    return HeightNoise(
        q_accel=(0.05 + 0.02 * k) ** 2 * 0.005,
        q_bias=0.002**2 * (1 + k),
        q_drift=1e-3 * (1 + k),
        q_drift_rate=1e-7 * (1 + k),
        q_weather=1e-4,
        q_weather_rate=1e-8,
        q_scale=1e-10,
        q_thrust=1e-6,
        q_reference=1e-6,
        gnss_var=1.0,
        gnss_tau=math.inf if k % 2 else 300.0 - 50.0 * k,
    )


def _baro_h(rng: np.random.Generator) -> np.ndarray:
    """A barometer-like row at a fixed linearisation (linear for the textbook)."""
    h = np.zeros(N)
    h[H_], h[V_], h[D_], h[W_] = 1.0, -rng.uniform(0, 0.2), 1.0, 1.0
    return h


def test_rts_reference_matches_filterpy_without_control() -> None:
    rng = np.random.default_rng(7)
    noise = _noise(0)
    kf = KalmanFilter(dim_x=N, dim_z=1)
    kf.x = rng.normal(0.0, 0.3, (N, 1))
    kf.P = np.diag(P0)
    n = 400
    post_x, post_p, prior_x, prior_p, fs, qs = [], [], [], [], [], []
    xs_kf, ps_kf = [], []
    for k in range(n):
        dt = rng.uniform(0.004, 0.02) if rng.uniform() > 0.02 else rng.uniform(0.5, 2.0)
        f, _, q = height_matrices(dt, noise)
        kf.predict(F=f, Q=q)
        prior_x.append(kf.x.ravel().copy())
        prior_p.append(kf.P.copy())
        if k % 5 == 0:
            hvec = _baro_h(rng).reshape(1, N)
            kf.update(np.array([[rng.normal(0.0, 0.5)]]), R=np.array([[0.25]]), H=hvec)
        elif k % 7 == 0:
            kf.update(np.array([[0.0]]), R=np.array([[4e-4]]), H=ZUPT_ROW.dense().reshape(1, N))
        post_x.append(kf.x.ravel().copy())
        post_p.append(kf.P.copy())
        fs.append(f)
        qs.append(q)
        xs_kf.append(kf.x.copy())
        ps_kf.append(kf.P.copy())
    xs_ref, ps_ref = rts_reference(
        np.array(post_x), np.array(post_p), np.array(prior_x), np.array(prior_p), np.array(fs)
    )
    # filterpy's Fs[k], Qs[k] are the transition into step k, as in rts_reference
    xs_fp, ps_fp, _, _ = kf.rts_smoother(
        np.array(xs_kf), np.array(ps_kf), np.array(fs), np.array(qs)
    )
    np.testing.assert_allclose(xs_ref, xs_fp.reshape(n, N), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ps_ref, ps_fp, rtol=1e-9, atol=1e-9)
    # smoothing helps: the smoothed height variance never exceeds the filtered one
    assert np.all(ps_ref[:, 0, 0] <= np.array(post_p)[:, 0, 0] * (1 + 1e-12))


class _TextbookRun:
    """Per-IMU-step textbook Kalman filter with the control input (numpy, reference)."""

    def __init__(self, x0, p0) -> None:
        self.x = np.array(x0, float)
        self.p = np.diag(np.array(p0, float))
        self.post_x, self.post_p = [self.x.copy()], [self.p.copy()]
        self.prior_x, self.prior_p = [self.x.copy()], [self.p.copy()]
        self.fs = [np.eye(N)]

    def predict(self, dt: float, a: float, noise: HeightNoise, row=(0.0, 0.0, 1.0)) -> None:
        f, b, q = height_matrices(dt, noise, row)
        self.x = f @ self.x + b.ravel() * a
        self.p = f @ self.p @ f.T + q
        self.prior_x.append(self.x.copy())
        self.prior_p.append(self.p.copy())
        self.post_x.append(self.x.copy())
        self.post_p.append(self.p.copy())
        self.fs.append(f)

    def update(self, hvec, z: float, r: float) -> None:
        h = np.array(hvec, float)
        ph = self.p @ h
        s = h @ ph + r
        k = ph / s
        self.x = self.x + k * (z - h @ self.x)
        a = np.eye(N) - np.outer(k, h)
        self.p = a @ self.p @ a.T + r * np.outer(k, k)
        self.post_x[-1] = self.x.copy()
        self.post_p[-1] = self.p.copy()

    def smooth(self) -> tuple[np.ndarray, np.ndarray]:
        return rts_reference(
            np.array(self.post_x),
            np.array(self.post_p),
            np.array(self.prior_x),
            np.array(self.prior_p),
            np.array(self.fs),
        )


def _drive(seed: int, pattern: str, n: int = 1200):
    """Drive HeightFilter + EpochRecorder as the estimator does, and the textbook run.

    pattern "zupt": the update happens inside the IMU step (the estimator's zero-velocity
    path: predict, flush → prior, update, then the sample is recorded);
    pattern "baro": the update arrives between IMU samples (the estimator's baro path:
    the sample is recorded after the predict, then flush → prior, update);
    pattern "mixed": both, plus noise changes at propagation points;
    pattern "tilt": mixed with the attitude changing at every IMU step (the bias share
    then moves with it; no bias random walk, whose Q uses the interval's mean attitude).
    """
    rng = np.random.default_rng(seed)
    x0 = np.zeros(N)
    p0 = P0
    tilt = pattern == "tilt"
    if tilt:
        pattern = "mixed"

    def _noise_for(k: int) -> HeightNoise:
        n = _noise(k)
        return n._replace(q_bias=0.0) if tilt else n

    noise = _noise_for(0)
    flt = HeightFilter(noise, x0=x0, p0_diag=p0)
    rec = EpochRecorder()
    ref = _TextbookRun(x0, p0)
    rec_h, rec_v = [], []

    def propagate(new_noise: HeightNoise | None) -> None:
        tau = flt.pending
        ints = flt.pending_integrals()
        flt.flush()
        if tau > 0.0:
            rec.prior(flt, tau, ints)
        if new_noise is not None:
            flt.noise = new_noise

    for k in range(n):
        dt = rng.uniform(0.004, 0.006) if rng.uniform() > 0.01 else rng.uniform(0.3, 1.0)
        a = rng.normal(0.0, 1.0)
        if rec.open:
            rec.posterior(flt)
        if tilt:
            rl, pt = rng.normal(0.0, 0.2, 2)
            row = (-np.sin(pt), np.sin(rl) * np.cos(pt), np.cos(rl) * np.cos(pt))
        else:
            row = (0.0, 0.0, 1.0)
        flt.predict(dt, a, row)
        ref.predict(dt, a, flt.noise, row)
        kind = pattern
        if pattern == "mixed":
            kind = "zupt" if rng.uniform() < 0.5 else "baro"
        due = k % int(rng.integers(3, 12)) == 0
        new_noise = _noise_for(int(rng.integers(0, 4))) if pattern == "mixed" else None
        if due and kind == "zupt":
            propagate(new_noise)
            z, r = rng.normal(0.0, 0.02), 0.02**2
            assert flt.fuse(flt.innovate(ZUPT_ROW, flt.v, z, r))
            rec.fused()
            ref.update(ZUPT_ROW.dense(), z, r)
        rec_h.append(flt.h)
        rec_v.append(flt.v)
        rec.sample(flt)
        if due and kind == "baro":
            propagate(new_noise)
            hvec = _baro_h(rng)
            hrow = Row(tuple(range(N)), tuple(hvec.tolist()))
            z, r = float(np.dot(hvec, ref.x)) + rng.normal(0.0, 0.5), 0.25
            if pattern == "mixed" and rng.uniform() < 0.1:
                # the estimator's re-initialisation after a gap: a state set afresh
                var = rng.uniform(0.5, 9.0)
                i = int(rng.integers(0, N))
                m = float(flt.state()[i])
                flt.reset_state(i, m, var)
                rec.modified(flt)
                for pp in (ref.p, ref.prior_p[-1]):
                    pp[i, :] = 0.0
                    pp[:, i] = 0.0
                    pp[i, i] = var
                z += rng.uniform(-3.0, 3.0)
            assert flt.fuse(flt.innovate(hrow, float(hvec @ flt.state()), z, r))
            rec.fused()
            ref.update(hvec, z, r)
            if rng.uniform() < 0.3:  # a second barometer sample at the same IMU time
                z2 = z + rng.normal(0.0, 0.5)
                assert flt.fuse(flt.innovate(hrow, float(hvec @ flt.state()), z2, r))
                rec.fused()
                ref.update(hvec, z2, r)
            if pattern == "mixed" and rng.uniform() < 0.1:
                # a state set afresh after the epoch's update (a reset the update decided):
                # part of the epoch's posterior, the update's prior kept
                var = rng.uniform(0.5, 9.0)
                i = int(rng.integers(0, N))
                flt.reset_state(i, float(flt.state()[i]), var)
                rec.modified(flt)
                for pp in (ref.p, ref.post_p[-1]):
                    pp[i, :] = 0.0
                    pp[:, i] = 0.0
                    pp[i, i] = var
    propagate(None)  # what Estimator.smooth() does: close the last interval
    return flt, rec, ref, np.array(rec_h), np.array(rec_v)


@pytest.mark.parametrize("pattern,n", [("baro", 1200), ("zupt", 1200), ("mixed", 1200),
                                       ("tilt", 1200),
                                       ("baro", 71)])  # 15 epochs: as many as states
def test_smooth_track_matches_per_step_rts(pattern: str, n: int) -> None:
    flt, rec, ref, rec_h, rec_v = _drive(11, pattern, n)
    # the forward fast filter equals the per-step textbook filter at the end
    np.testing.assert_allclose(flt.state(), ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(flt.covariance(), ref.p, rtol=1e-9, atol=1e-9)
    xs, ps = ref.smooth()
    sm = smooth_track(rec, flt)
    h_s = rec_h + sm["corr_h"]
    v_s = rec_v + sm["corr_v"]
    # step 0 of the reference is the initial state; IMU sample i is step i + 1
    np.testing.assert_allclose(h_s, xs[1:, 0], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(v_s, xs[1:, 1], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sm["height_std"], np.sqrt(ps[1:, 0, 0]), rtol=1e-8, atol=1e-8)


def test_recorded_filtered_means_match_textbook() -> None:
    """What the recorder sees (rec_h) is the per-step filter's mean at each sample."""
    _flt, _rec, ref, rec_h, rec_v = _drive(5, "zupt", n=300)
    post = np.array(ref.post_x)[1:]
    np.testing.assert_allclose(rec_h, post[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rec_v, post[:, 1], rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- through the estimator
def _rest_scenario(est: Estimator, duration: float, seed: int = 3) -> None:
    rng = np.random.default_rng(seed)
    n = int(duration * 200)
    t = np.arange(1, n + 1) * 0.005
    # lifted by 1 m in 2 s half-way (a smooth bump of acceleration the IMU sees), then rest
    t0 = duration / 2
    s_ = np.clip((t - t0) / 2.0, 0.0, 1.0)
    h_true = s_ - np.sin(2 * np.pi * s_) / (2 * np.pi)
    a_true = np.where((t > t0) & (t < t0 + 2.0), np.pi * np.sin(2 * np.pi * s_) / 2.0, 0.0)
    az = -G0 - a_true + 0.1 + rng.normal(0.0, 0.02, n)
    est.attitude(0.0, 0.0, 0.0)
    for i in range(n):
        ti = float(t[i])
        acc = az[i]
        est.imu(ti, 0.0, 0.0, float(acc))
        if i % 4 == 0:
            p = isothermal_pressure(float(h_true[i]), P0_PA, 15.0) + rng.normal(0.0, 3.0)
            est.baro(ti, float(p))


def test_estimator_smooth_is_aligned_and_finite() -> None:
    est = Estimator(record=True)
    _rest_scenario(est, 20.0)
    out = est.smooth()
    n = est.stats.imu_used - 1  # the first IMU sample comes before the filter starts
    assert set(out) == {"t", "height", "vz", "height_std"}
    for k in ("t", "height", "vz", "height_std"):
        assert out[k].shape == (n,), k
        assert np.all(np.isfinite(out[k])), k
    assert np.all(np.diff(out["t"]) > 0)
    assert np.all(out["height_std"] > 0)
    # the last sample is filtered = smoothed
    assert out["height"][-1] == pytest.approx(est.height, abs=1e-9)
    # smoothing tightens the track: σ never above the forward filter's at the end
    assert out["height_std"][-1] <= est.height_std * (1 + 1e-9)


def test_estimator_without_record_refuses_to_smooth() -> None:
    est = Estimator()
    with pytest.raises(RuntimeError):
        est.smooth()
    assert math.isnan(Estimator(record=True).height)


def test_smoothed_track_across_a_gap_reinitialisation() -> None:
    """A 10 s gap with a 3 m change across it: the smoothed track keeps the old level
    before the gap and the new one after it (no smoothing through the re-initialisation)."""
    est = Estimator(record=True)
    rng = np.random.default_rng(5)
    est.attitude(0.0, 0.0, 0.0)
    n = 30 * 200
    for i in range(1, n + 1):
        t = i * 0.005 + (10.0 if i * 0.005 >= 15.0 else 0.0)
        est.imu(t, 0.0, 0.0, -G0 + rng.normal(0.0, 0.02))
        if i % 4 == 0:
            h = (3.0 if t >= 15.0 else 0.0) + rng.normal(0.0, 0.05)
            est.baro(t, isothermal_pressure(h, P0_PA, 15.0))
    assert est.height_resets == 1
    sm = est.smooth()
    assert np.all(np.isfinite(sm["height"]))
    before = sm["t"] < 14.0
    assert np.max(np.abs(sm["height"][before])) < 0.1
    after = sm["t"] > 26.0
    assert np.max(np.abs(sm["height"][after] - 3.0)) < 0.15


def test_estimator_smooth_has_no_jumps_at_zupt_samples() -> None:
    """Regression: samples recorded right after a zero-velocity update used to be smoothed
    as if they sat at the previous epoch (2.5 cm / 6 cm/s jumps at rest)."""
    est = Estimator(record=True)
    _rest_scenario(est, 20.0)
    assert est.stats.zupt_updates > 100
    out = est.smooth()
    still = (out["t"][1:] < 10.0) | (out["t"][1:] > 12.5)  # the lift is 10–12 s
    assert np.max(np.abs(np.diff(out["height"]))[still]) < 1e-3
    assert np.max(np.abs(np.diff(out["vz"]))[still]) < 5e-3
