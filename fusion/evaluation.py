"""Accuracy evaluation on simulated datasets: the default filter, the paper's filter and an
oracle, with the metrics of the accuracy benchmark. Pure computation (numpy).

* **default**: :class:`fusion.estimator.Estimator` fed every stream of the dataset in
  arrival order, as the companion would.
* **paper**: :class:`fusion.filters.paper.PaperFilter` — the seed method: calibrated
  acceleration from the AHRS attitude, eq. 5 height minus the reference's eq. 5 height.
* **oracle**: the same 2-state filter given what no real filter has — the true vertical
  acceleration plus only its random noise (``oracle_accel_up``), the barometric height with
  only its random noise and quantisation (``oracle_baro_height``), and the true noise
  variances. Its error is the noise limit of the sensors.

Heights are relative: each track and the truth are referred to their mean over the last
``ref_window_s`` seconds of the first rest (the paper's convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion.atmosphere import G0, paper_height
from fusion.config import EstimatorConfig, FilterConfig
from fusion.estimator import Estimator
from fusion.filters.height import D_, H_, N_STATES, V_, HeightFilter, HeightNoise, Row
from fusion.filters.paper import PaperFilter
from fusion.imu_model import AccelCalibration
from fusion.sim.dataset import Dataset
from fusion.sources.zero_velocity.fusion import ZUPT_ROW

REF_WINDOW_S = 5.0


@dataclass(slots=True)
class Track:
    """A height track at the IMU sample times."""

    t: np.ndarray
    height: np.ndarray
    std: np.ndarray | None = None


@dataclass(slots=True)
class Metrics:
    rms: float
    max: float
    p95: float
    nees: float = math.nan  # mean (error / σ)², 1 when σ is honest


# ------------------------------------------------------------------ configuration
def static_calibration(ds: Dataset, seed: int = 0, bias_err_mps2: float = 1e-3,
                       gain_err: float = 2e-4) -> AccelCalibration:
    """What a static multi-orientation calibration before the run leaves (the paper's
    procedure): the bias at the start and the gains, each with a small residual error, and
    the local g."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(99,)))
    m = ds.meta
    bias = np.array(m["accel_bias_mps2"]) + rng.normal(0.0, bias_err_mps2, 3)
    gain = np.array(m["accel_gain"]) * (1.0 + rng.normal(0.0, gain_err, 3))
    return AccelCalibration(
        bias=(float(bias[0]), float(bias[1]), float(bias[2])),
        gain=(float(gain[0]), float(gain[1]), float(gain[2])),
        gravity=float(m["gravity_mps2"]), source="static pre-calibration (simulated)",
    )


def default_config(ds: Dataset, calibration: AccelCalibration | None = None) -> EstimatorConfig:
    """The estimator configuration a user would write for this dataset's sensors, from
    their data sheets: barometer noise and resolution, accelerometer white noise and bias
    instability, AHRS accuracy; indoors (no motors, no heating) the barometer's own drift
    is small. Nothing here is the simulation's hidden truth."""
    m = ds.meta
    cfg = EstimatorConfig()
    res = m.get("baro_resolution_m", 0.0)
    cfg.baro.noise_m = math.sqrt(m["baro_noise_std_m"] ** 2 + res * res / 12.0)
    fc = FilterConfig(
        accel_noise_mps2=m["accel_noise_std_mps2"],
        accel_bias_instability_mps2=max(m.get("accel_bias_instability_mps2_sqrt_s", 0.0), 5e-5),
        # an AHRS data sheet gives a bound: take half of it as 1σ
        tilt_error_std_rad=0.5 * math.radians(m.get("ahrs_tilt_error_max_deg", 2.0)),
    )
    if m.get("grade") == "paper":
        fc.baro_drift_m_per_sqrt_s = 0.003
        fc.accel_bias_calibrated_std_mps2 = 0.0005  # what a six-pose calibration reports
    cfg.filter = fc
    cfg.calibration = calibration
    return cfg


# ------------------------------------------------------------------ runners
def _events(ds: Dataset, with_reference: bool,
            with_gnss: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merged (time, kind, index) of all streams, in arrival order; at equal times the
    attitude comes before the IMU sample, the IMU before the barometers (kinds: 0 attitude,
    1 IMU, 2 barometer, 3 reference, 4 arming, 5 GNSS)."""
    parts = [(ds.attitude[:, 0], 0), (ds.imu[:, 0], 1), (ds.baro[:, 0], 2), (ds.armed[:, 0], 4)]
    if with_reference and ds.reference is not None:
        parts.append((ds.reference[:, 0], 3))
    gnss = getattr(ds, "gnss", None)
    if with_gnss and gnss is not None:
        parts.append((gnss[:, 0], 5))
    t = np.concatenate([p[0] for p in parts])
    kind = np.concatenate([np.full(p[0].size, p[1], dtype=np.int8) for p in parts])
    idx = np.concatenate([np.arange(p[0].size) for p in parts])
    order = np.lexsort((kind, t))
    return t[order], kind[order], idx[order]


def run_default(ds: Dataset, config: EstimatorConfig | None = None, with_reference: bool = True,
                use_armed: bool | None = None, estimator_type: type[Estimator] = Estimator,
                ) -> tuple[Track, Estimator]:
    """Run the default estimator over a dataset; one output per IMU sample. Arming is fed
    when the dataset has any (``use_armed=None``): a hand-held sensor that never arms has
    no arming information, not a "disarmed on the ground" one. GNSS altitude rows (t,
    altitude, vertical accuracy) are fed when the dataset has them and the estimator has a
    ``gnss(t, alt_m, vacc_m)`` method (an estimator without one never sees them)."""
    if use_armed is None:
        use_armed = bool(np.any(ds.armed[:, 1] > 0))
    est = estimator_type(config or default_config(ds))
    e_gnss = est.gnss
    gnss_rows = getattr(ds, "gnss", None)
    _, kind, idx = _events(ds, with_reference, with_gnss=True)
    imu = ds.imu.tolist()
    att = ds.attitude.tolist()
    baro = ds.baro.tolist()
    ref = ds.reference.tolist() if ds.reference is not None else []
    gnss = gnss_rows.tolist() if gnss_rows is not None else []
    armed = ds.armed.tolist()
    n = len(imu)
    h = np.full(n, np.nan)
    s = np.full(n, np.nan)
    e_imu, e_att, e_baro, e_ref = est.imu, est.attitude, est.baro, est.reference
    for k, i in zip(kind.tolist(), idx.tolist(), strict=True):
        if k == 1:
            r = imu[i]
            e_imu(r[0], r[1], r[2], r[3], r[4], r[5], r[6])
            if est.filter is not None:
                h[i] = est.height
                s[i] = est.height_std
        elif k == 0:
            r = att[i]
            e_att(r[0], r[1], r[2], r[3])
        elif k == 2:
            r = baro[i]
            e_baro(r[0], r[1], r[2])
        elif k == 3:
            r = ref[i]
            e_ref(r[0], r[1], r[2])
        elif k == 5:
            r = gnss[i]
            e_gnss(r[0], r[1], r[2])
        elif use_armed:
            r = armed[i]
            est.set_armed(r[0], bool(r[1]))
    return Track(ds.imu[:, 0].copy(), h, s), est


def _accel_up_series(ds: Dataset, calibration: AccelCalibration | None,
                     gravity: float) -> np.ndarray:
    """Vertical acceleration at the IMU samples from the AHRS attitude (held) and the
    (calibrated) accelerometer — eq. 1, the vectorised form of
    :func:`fusion.frames.down_row_from_euler` and :func:`fusion.frames.vertical_accel_up`."""
    imu = ds.imu
    f = imu[:, 1:4]
    if calibration is not None:
        f = (f - np.array(calibration.bias)) / np.array(calibration.gain)
    j = np.searchsorted(ds.attitude[:, 0], imu[:, 0], side="right") - 1
    j = np.clip(j, 0, len(ds.attitude) - 1)
    roll, pitch = ds.attitude[j, 1], ds.attitude[j, 2]
    rows = np.stack(
        [-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch)], axis=1
    )
    out: np.ndarray = -(np.einsum("ij,ij->i", rows, f) + gravity)
    return out


def _run_two_state(t: np.ndarray, acc: np.ndarray, tb: np.ndarray, zb: np.ndarray,
                   accel_std: float, baro_std: float) -> Track:
    """The paper's 2-state filter over IMU inputs and baro heights (merged by time)."""
    flt = PaperFilter(accel_std=accel_std, baro_std=baro_std,
                      h0=float(zb[0]) if zb.size else 0.0, p0=(baro_std**2, 0.1**2))
    n = t.size
    h = np.empty(n)
    s = np.empty(n)
    j = 0
    nb = tb.size
    tl, al, tbl, zbl = t.tolist(), acc.tolist(), tb.tolist(), zb.tolist()
    t_prev = tl[0]
    for i in range(n):
        ti = tl[i]
        flt.predict(ti - t_prev, al[i])
        t_prev = ti
        while j < nb and tbl[j] <= ti:
            flt.update(zbl[j])
            j += 1
        h[i] = flt.h
        s[i] = math.sqrt(flt.p00)
    return Track(t.copy(), h, s)


def true_rest_mask(ds: Dataset, settle_s: float = 0.5) -> np.ndarray:
    """IMU samples inside a true rest interval, ``settle_s`` after its start."""
    t = ds.t
    m = np.zeros(t.size, dtype=bool)
    for a, b in ds.rest_intervals:
        m |= (t >= a + settle_s) & (t <= b)
    return m


def run_paper(ds: Dataset, calibration: AccelCalibration | None = None,
              with_reference: bool = True) -> Track:
    """PaperFilter as published: σ_a 0.008, σ_b 1 m, eq. 5, reference subtracted."""
    g = calibration.gravity if calibration is not None else G0
    acc = _accel_up_series(ds, calibration, g)
    tb, pb = ds.baro[:, 0], ds.baro[:, 1]
    zb = np.asarray(paper_height(pb, pb[0]))
    if with_reference and ds.reference is not None and len(ds.reference) > 1:
        tr, pr = ds.reference[:, 0] - 0.1, ds.reference[:, 1]
        zr = np.asarray(paper_height(pr, pr[0]))
        zb = zb - np.interp(tb, tr, zr)
    return _run_two_state(ds.imu[:, 0], acc, tb, zb, 0.008, 1.0)


def run_oracle(ds: Dataset) -> Track:
    """The noise limit: :class:`HeightFilter` knowing the true acceleration (bias 0, no
    instability), the weather-free barometer, the true noise σs, and where the vehicle
    truly rests (zero-velocity updates). Like any real filter it does not know the noise
    of its first barometer reading, so it learns that datum offset (state b_p, constant)."""
    acc = ds.oracle_accel_up
    truth_acc = ds.extras.get("truth_accel_up")
    if truth_acc is not None:
        accel_std = float(np.std(acc - truth_acc))
    else:
        accel_std = float(ds.meta["accel_noise_std_mps2"])
    res = ds.meta.get("baro_resolution_m", 0.0)
    r = ds.meta["baro_noise_std_m"] ** 2 + res * res / 12.0
    t = ds.imu[:, 0]
    dt = float(np.median(np.diff(t)))
    p0 = np.zeros(N_STATES)
    p0[D_] = r  # the datum offset: the first reading's noise
    flt = HeightFilter(HeightNoise(accel_std**2 * dt, 0.0, 0.0), p0_diag=p0)
    zb = (ds.oracle_baro_height - ds.oracle_baro_height[0]).tolist()
    tb = ds.baro[:, 0].tolist()
    rest = true_rest_mask(ds).tolist()
    tl, al = t.tolist(), acc.tolist()
    n = len(tl)
    h = np.empty(n)
    s = np.empty(n)
    j, nb = 1, len(tb)
    t_prev = tl[0]
    rz = 0.005**2
    for i in range(n):
        ti = tl[i]
        flt.predict(ti - t_prev, al[i])
        t_prev = ti
        if rest[i] and i % 10 == 0:
            flt.fuse(flt.innovate(ZUPT_ROW, flt.v, 0.0, rz))
        while j < nb and tb[j] <= ti:
            age = ti - tb[j]
            hb = Row((H_, V_, D_), (1.0, -age, 1.0))
            flt.fuse(flt.innovate(hb, flt.h - flt.v * age + flt.mean(D_), zb[j], r))
            j += 1
        h[i] = flt.h
        s[i] = math.sqrt(max(flt.height_var(), 0.0))
    return Track(t.copy(), h, s)


# ------------------------------------------------------------------ metrics
def reference_window(ds: Dataset, window_s: float = REF_WINDOW_S) -> tuple[float, float]:
    """The last ``window_s`` of the first rest."""
    rests = ds.rest_intervals
    if not rests:
        return float(ds.t[0]), float(ds.t[0] + window_s)
    a, b = rests[0]
    return max(a, b - window_s), b


def relative_error(ds: Dataset, track: Track,
                   window: tuple[float, float] | None = None) -> np.ndarray:
    """Track minus truth, each referred to its mean over the reference window; NaN where
    the track has no estimate yet."""
    a, b = window or reference_window(ds)
    t = ds.t
    truth = ds.truth[:, 1]
    m = (t >= a) & (t <= b) & np.isfinite(track.height)
    if not m.any():
        return np.full(t.size, np.nan)
    err: np.ndarray = (track.height - track.height[m].mean()) - (truth - truth[m].mean())
    err[t < a] = np.nan
    return err


def metrics(ds: Dataset, track: Track, window: tuple[float, float] | None = None) -> Metrics:
    """RMS, max, p95 and NEES (mean (error/σ)²) of the relative error (referred to
    ``window``, default :func:`reference_window`). The default filter's σ is that of the
    height change since its datum (the start), which is what the relative error measures."""
    err = relative_error(ds, track, window)
    ok = np.isfinite(err)
    e = err[ok]
    if e.size == 0:
        return Metrics(math.nan, math.nan, math.nan)
    nees = math.nan
    if track.std is not None:
        a = e
        s = track.std[ok]
        good = s > 0
        nees = float(np.mean((a[good] / s[good]) ** 2))
    ae = np.abs(e)
    return Metrics(float(np.sqrt(np.mean(e * e))), float(ae.max()),
                   float(np.percentile(ae, 95)), nees)


def plateau_heights(ds: Dataset, track: Track) -> list[float]:
    """Mean relative height of the track over each rest interval after the first."""
    a, b = reference_window(ds)
    t = ds.t
    m = (t >= a) & (t <= b) & np.isfinite(track.height)
    h0 = track.height[m].mean()
    out = []
    for r0, r1 in ds.rest_intervals[1:]:
        mm = (t >= r0) & (t <= r1)
        out.append(float(track.height[mm].mean() - h0))
    return out


__all__ = [
    "Metrics",
    "Track",
    "default_config",
    "metrics",
    "plateau_heights",
    "relative_error",
    "run_default",
    "run_oracle",
    "run_paper",
    "static_calibration",
]
