"""The oracle of the population benchmark: a causal Kalman filter told everything that a
calibration, a perfect atmosphere model and a perfect rest detector could tell a filter,
run on the same samples as the filters it bounds.

What it is told (the simulation's truth):

* the vertical acceleration from the same raw accelerometer samples with the **true** bias
  b(t) (its random walk included), gain, local g(h) and attitude —
  ``Dataset.oracle_accel_up`` = truth + the projected white noise and vibration;
* the vehicle barometer with the **true** scale ``H = R_d·T_air/g₀`` and, when the member
  has a sensor that observes the weather (a reference barometer or GNSS altitude), the
  **weather removed**: ``z_j = H·ln(P_start/P_j) − w(t_j)``, ``w = H·ln(P_start/P₀(t))`` the
  height error of the start-level pressure change. What is left is ``h + noise +
  quantisation + thermal drift + prop wash + ground effect``: offsets that no sensor of the
  vehicle can observe stay in its barometer, as they stay in every filter's. Without a
  reference or GNSS the weather is such an offset too (in motion nothing tells it from a
  climb; at rest the barometer alone shows it): it stays in the oracle's barometer and
  its local power joins the offset's (below) — with ``told_weather=False``; the benchmark's
  bound is told the weather on every member (``told_weather=True``), and reports the other
  beside it;
* where the vehicle truly rests (``Dataset.rest_intervals``): there v ≡ 0 and h is
  constant;
* its true speed at the start (a record that starts moving) and after a logging gap — but
  not its height there;
* the true noise variances: the barometer's ``σ_b² + res²/12``; the local power of the
  acceleration error and of the change of the barometer's offsets (below); the GNSS error
  model;
* GNSS altitude, when the member has it: ``altitude − site altitude = h + ε + n``, with ε
  the receiver's Gauss-Markov error (true σ_ε, τ) and n its white noise (true σ_n).

It is not told the noise itself, the offsets themselves, nor the reference barometer (it
knows the weather, so the reference adds nothing).

Model and equations. State ``x = [h, v, ε, d]``: height, vertical speed, the GNSS error
(moves only when the member has GNSS) and the barometer's offset d (a random walk whose
local power is told, so the oracle attributes a slow barometer change to d as far as its
perfect accelerometer allows — at rest fully, in flight partly; a filter with a baro-drift
state does the same with a worse accelerometer). Between IMU samples ``t_{k−1}`` and
``t_k`` (Δ = t_k − t_{k−1}), with the trapezoid of the two samples
``ā = (a_{k−1} + a_k)/2``::

    h ← h + v·Δ + ā·Δ²/2,   v ← v + ā·Δ,   ε ← φ·ε,   d ← d,   φ = e^{−Δ/τ}
    P ← F·P·Fᵀ + q_k·[[Δ³/3, Δ²/2], [Δ²/2, Δ]] (on h, v) + σ_ε²(1 − φ²) (on ε)
        + q_d,k·Δ (on d),       F = [[1, Δ, 0, 0], [0, 1, 0, 0], [0, 0, φ, 0], [0, 0, 0, 1]]

``q_k`` is the true local power (m²/s³) of the acceleration error at the time scale that
integration sees: with ``E(t)`` the velocity error accumulated by the trapezoid input,
``E(t_k) = Σ (v_true(t_i) − v_true(t_{i−1})) − ā_i·Δ_i``, and T = max(1 s, 2 samples),
``q = (E(t + T/2) − E(t − T/2))²/T`` averaged over ±2 s. White noise of σ per sample
gives σ²Δ/2 (the PSD of the trapezoid input); motor vibration, a sum of tones whose
integral stays bounded, gives little; at low rates the motion the samples miss shows.
``q_d,k`` is the local power (m²/s) of the change of the offsets d_true = thermal drift +
prop wash + ground effect (+ the weather when it is not told) at the time scale T = 5 s:
``(d(t + T/2) − d(t − T/2))²/T``
averaged over ±T (0 for a hand-held sensor). ``d₀ = 0``, ``P_dd = 0``: the offset at the
start is part of the datum, which the relative error removes.

* At rest (both samples in a true rest interval) h and v do not move and get no process
  noise; on entering a rest, ``v = 0`` is fused with a variance of 10⁻¹⁰ (m/s)², which
  conditions h on it.
* After a logging gap (Δ > max(1 s, 5 × the median interval)): the true speed with
  σ 0.05 m/s, ``P_hh = (100 m)²``, the cross terms of h and v 0.
* A barometer sample taken at ``t_j ≤ t_k`` is fused at ``t_k`` with
  ``H = [1, −(t_k − t_j), 0, 1]``, ``R = σ_b² + res²/12``; a GNSS sample with
  ``H = [1, −(t_k − t_j), 1, 0]``, ``R = σ_n²``. Update: ``K = P·Hᵀ/S``,
  ``S = H·P·Hᵀ + R``, ``x += K·(z − H·x)``, ``P −= K·S·Kᵀ``.
* Start: ``h = z₀`` with ``P_hh = R``; v the true speed with σ 0.01 m/s; ``ε = 0``,
  ``P_εε = σ_ε²``.

Why it is a bound: on the linear-Gaussian part of the simulation (white accelerometer and
barometer noise, a Gauss-Markov GNSS error, offsets as random walks) this is the Kalman
filter of the true model with the true parameters, so no causal filter on the same samples
has a smaller expected squared error; every other error of the simulator is either removed
for it (bias, gain, g, attitude, scale, weather, the rest detector, the speed at the start)
or stays in its inputs exactly as it stays in everyone's (barometer offsets, vibration). It
is causal, as the default filter is. It is a bound in expectation, not on every draw: a
filter whose uncorrected errors happen to cancel an offset (a falling weather drift against
a rising thermal drift, when the filter has no reference) can come out below it on that
member. :mod:`fusion.benchmark` counts and lists the members where the default filter
beats it.
"""

from __future__ import annotations

import math

import numpy as np

from fusion.sim.dataset import Dataset

GAP_MIN_S = 1.0
GAP_MEDIAN_FACTOR = 5.0
START_SPEED_STD = 0.01  # m/s: the true speed at the start is told
GAP_SPEED_STD = 0.05  # m/s: and after a gap
UNKNOWN_HEIGHT_STD = 100.0  # m: after a gap the height is not told
OFFSET_SCALE_S = 5.0
ZUPT_VAR = 1e-10
Q_SCALE_S = 1.0
Q_WINDOW_S = 2.0


def weather_observed(ds: Dataset) -> bool:
    """Whether the member has a sensor that observes the weather: a reference barometer
    or GNSS altitude."""
    return ds.reference is not None or ds.gnss is not None


def oracle_baro_height(ds: Dataset, remove_weather: bool = True) -> np.ndarray:
    """The vehicle barometer through the true scale, the weather removed unless
    ``remove_weather`` is false (module docstring)."""
    scale = float(ds.meta["scale_height_m"])
    p_start = float(ds.meta["p_start_pa"])
    out: np.ndarray = scale * np.log(p_start / ds.baro[:, 1])
    if remove_weather:
        out = out - ds.extras["baro_weather_m"]
    return out


def baro_variance(ds: Dataset) -> float:
    """The barometer's white noise and quantisation variance (true values)."""
    res = float(ds.meta.get("baro_resolution_m", 0.0))
    return float(ds.meta["baro_noise_std_m"]) ** 2 + res * res / 12.0


def _gap_threshold(t: np.ndarray) -> float:
    med = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return max(GAP_MIN_S, GAP_MEDIAN_FACTOR * med)


def _increment_power(t: np.ndarray, x: np.ndarray, scale: float,
                     window: float) -> np.ndarray:
    """Local power of the increments of ``x`` at the time scale ``scale``:
    ``(x(t + scale/2) − x(t − scale/2))²/scale``, averaged over ±``window``."""
    half = 0.5 * scale
    inc = np.interp(t + half, t, x) - np.interp(t - half, t, x)
    val = inc * inc / scale
    lo = np.searchsorted(t, t - window, side="left")
    hi = np.searchsorted(t, t + window, side="right")
    cs = np.concatenate([[0.0], np.cumsum(val)])
    out: np.ndarray = (cs[hi] - cs[lo]) / (hi - lo)
    return out


def accel_error_power(ds: Dataset) -> np.ndarray:
    """q_k (m²/s³) for each interval (t_{k−1}, t_k], index k (q_0 = 0): the local power
    of the velocity error at the integration time scale T = max(``Q_SCALE_S``, 2 samples)
    (module docstring); gap intervals are left out (the gap reset handles them)."""
    t = ds.t
    n = t.size
    q = np.zeros(n)
    if n < 3:
        return q
    dt = np.diff(t)
    a = ds.oracle_accel_up
    abar = 0.5 * (a[1:] + a[:-1])
    ok = dt <= _gap_threshold(t)
    e = np.where(ok, np.diff(ds.truth[:, 2]) - abar * dt, 0.0)
    big_e = np.concatenate([[0.0], np.cumsum(e)])  # velocity error accumulated, at t
    tau = np.concatenate([[0.0], np.cumsum(np.where(ok, dt, 0.0))])  # time without gaps
    scale = max(Q_SCALE_S, 2.0 * float(np.median(dt)))
    qn = _increment_power(tau, big_e, scale, Q_WINDOW_S)
    q[1:] = np.where(ok, 0.5 * (qn[1:] + qn[:-1]), 0.0)
    return q


class OracleFilter:
    """The 4-state filter of the module docstring, ``x = [h, v, ε, d]``, in plain floats
    (P as its ten distinct entries ``pij``, i ≤ j)."""

    __slots__ = ("c", "d", "eps", "gm_tau", "gm_var", "h", "p00", "p01", "p02", "p03", "p11",
                 "p12", "p13", "p22", "p23", "p33", "pc0", "pc1", "pc2", "pc3", "pcc", "v")

    def __init__(self, h0: float, p_h0: float, v0: float, p_v0: float, gm_std: float = 0.0,
                 gm_tau: float = math.inf) -> None:
        self.h, self.v, self.eps, self.d = h0, v0, 0.0, 0.0
        self.p00, self.p01, self.p02, self.p03 = p_h0, 0.0, 0.0, 0.0
        self.p11, self.p12, self.p13 = p_v0, 0.0, 0.0
        self.gm_var, self.gm_tau = gm_std * gm_std, gm_tau
        self.p22, self.p23 = self.gm_var, 0.0
        self.p33 = 0.0
        # the datum c = mean of h over the window samples so far: its mean, its covariance
        # with the state (pcj) and its variance
        self.c = 0.0
        self.pc0 = self.pc1 = self.pc2 = self.pc3 = self.pcc = 0.0

    def _gnss_and_offset(self, dt: float, q_offset: float) -> None:
        self.p33 += q_offset * dt
        if self.gm_var > 0.0:
            phi = math.exp(-dt / self.gm_tau)
            self.eps *= phi
            self.p02 *= phi
            self.p12 *= phi
            self.p23 *= phi
            self.pc2 *= phi
            self.p22 = phi * phi * self.p22 + self.gm_var * (1.0 - phi * phi)

    def accumulate_datum(self, weight: float) -> None:
        """``c ← c + weight·h`` (a window sample of the datum, weight 1/N)."""
        w = weight
        self.pcc += 2.0 * w * self.pc0 + w * w * self.p00
        self.pc0 += w * self.p00
        self.pc1 += w * self.p01
        self.pc2 += w * self.p02
        self.pc3 += w * self.p03
        self.c += w * self.h

    def predict(self, dt: float, abar: float, q: float, q_offset: float) -> None:
        self.h += (self.v + 0.5 * abar * dt) * dt
        self.v += abar * dt
        p01, p11 = self.p01, self.p11
        d2 = dt * dt
        self.p00 += 2.0 * dt * p01 + d2 * p11 + q * d2 * dt / 3.0
        self.p01 = p01 + dt * p11 + q * d2 / 2.0
        self.p11 = p11 + q * dt
        self.p02 += dt * self.p12
        self.p03 += dt * self.p13
        self.pc0 += dt * self.pc1
        self._gnss_and_offset(dt, q_offset)

    def hold(self, dt: float, q_offset: float) -> None:
        """At rest: h and v do not move; the GNSS error and the offset do."""
        self._gnss_and_offset(dt, q_offset)

    def reset_after_gap(self, v: float) -> None:
        """After a gap: the speed told (``v``), the height unknown."""
        self.v = v
        self.p00 = UNKNOWN_HEIGHT_STD**2
        self.p11 = GAP_SPEED_STD**2
        self.p01 = self.p02 = self.p03 = self.p12 = self.p13 = 0.0
        self.pc0 = self.pc1 = 0.0

    def update(self, c0: float, c1: float, c2: float, c3: float, z: float, r: float) -> float:
        """Fuse ``z = c0·h + c1·v + c2·ε + c3·d + n``, ``n ~ N(0, r)``; returns the
        innovation."""
        p00, p01, p02, p03 = self.p00, self.p01, self.p02, self.p03
        p11, p12, p13 = self.p11, self.p12, self.p13
        p22, p23, p33 = self.p22, self.p23, self.p33
        g0 = c0 * p00 + c1 * p01 + c2 * p02 + c3 * p03
        g1 = c0 * p01 + c1 * p11 + c2 * p12 + c3 * p13
        g2 = c0 * p02 + c1 * p12 + c2 * p22 + c3 * p23
        g3 = c0 * p03 + c1 * p13 + c2 * p23 + c3 * p33
        s = c0 * g0 + c1 * g1 + c2 * g2 + c3 * g3 + r
        nu = z - (c0 * self.h + c1 * self.v + c2 * self.eps + c3 * self.d)
        k0, k1, k2, k3 = g0 / s, g1 / s, g2 / s, g3 / s
        self.h += k0 * nu
        self.v += k1 * nu
        self.eps += k2 * nu
        self.d += k3 * nu
        self.p00 = max(p00 - k0 * g0, 0.0)
        self.p01 = p01 - k0 * g1
        self.p02 = p02 - k0 * g2
        self.p03 = p03 - k0 * g3
        self.p11 = max(p11 - k1 * g1, 0.0)
        self.p12 = p12 - k1 * g2
        self.p13 = p13 - k1 * g3
        self.p22 = max(p22 - k2 * g2, 0.0)
        self.p23 = p23 - k2 * g3
        self.p33 = max(p33 - k3 * g3, 0.0)
        gc = c0 * self.pc0 + c1 * self.pc1 + c2 * self.pc2 + c3 * self.pc3
        kc = gc / s
        self.c += kc * nu
        self.pc0 -= kc * g0
        self.pc1 -= kc * g1
        self.pc2 -= kc * g2
        self.pc3 -= kc * g3
        self.pcc = max(self.pcc - kc * gc, 0.0)
        return nu


def _power_at_imu(ds: Dataset, x: np.ndarray) -> np.ndarray:
    """The local power (m²/s) of ``x`` (at the barometer's times) at the time scale
    T = ``OFFSET_SCALE_S``, ``(x(t + T/2) − x(t − T/2))²/T`` averaged over ±T, at each IMU
    sample."""
    tb = ds.baro[:, 0]
    if tb.size < 2:
        return np.zeros(ds.t.size)
    out: np.ndarray = np.interp(ds.t, tb, _increment_power(tb, x, OFFSET_SCALE_S,
                                                          OFFSET_SCALE_S))
    return out


def baro_offset_power(ds: Dataset, with_weather: bool = False) -> np.ndarray:
    """q_d (m²/s) at each IMU sample: the local power of the change of the barometer's
    offsets (thermal drift + prop wash + ground effect, and the weather when
    ``with_weather``) at the time scale T = ``OFFSET_SCALE_S`` (:func:`_power_at_imu`)."""
    x = ds.extras
    d = x["baro_thermal_m"] + x["baro_prop_wash_m"] + x["baro_ground_effect_m"]
    if with_weather:
        d = d + x["baro_weather_m"]
    return _power_at_imu(ds, d)


def weather_power(ds: Dataset) -> np.ndarray:
    """q_w (m²/s) at each IMU sample: the local power of the weather's apparent height
    change at the barometer, as :func:`baro_offset_power` for the offsets."""
    return _power_at_imu(ds, ds.extras["baro_weather_m"])


def run_oracle(ds: Dataset, window: tuple[float, float] | None = None,
               told_weather: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Height and its σ at every IMU sample of ``ds`` (module docstring). With the
    benchmark's datum ``window``, the rows after it are the best estimate of the height
    change since the window (module docstring, "Datum"). ``told_weather``: whether the
    weather is removed from its barometer (the bound; false: left in, as it is for a
    member without a sensor that observes it, :func:`weather_observed`)."""
    t = ds.t
    n = t.size
    h_out = np.full(n, np.nan)
    s_out = np.full(n, np.nan)
    if n == 0 or len(ds.baro) == 0:
        return h_out, s_out
    r = max(baro_variance(ds), 1e-12)
    zb = oracle_baro_height(ds, told_weather).tolist()
    tb = ds.baro[:, 0].tolist()
    rest = ds.rest_mask().tolist()
    q = accel_error_power(ds).tolist()
    qd = baro_offset_power(ds, not told_weather).tolist()
    vz = ds.truth[:, 2].tolist()
    acc = ds.oracle_accel_up.tolist()
    tl = t.tolist()
    gap = _gap_threshold(t)
    gnss = ds.gnss
    gm = ds.meta.get("gnss") if gnss is not None else None
    if gm is not None and gnss is not None:
        tg = gnss[:, 0].tolist()
        zg = (gnss[:, 1] - float(ds.meta["altitude_m"])).tolist()
        rg = max(float(gm["white_m"]) ** 2, 1e-12)
        gm_std, gm_tau = float(gm["correlated_m"]), float(gm["tau_s"])
    else:
        tg, zg, rg = [], [], 0.0
        gm_std, gm_tau = 0.0, math.inf
    # causal start: at the first IMU sample at or after the first barometer sample
    k0 = int(np.searchsorted(t, ds.baro[0, 0], side="left"))
    if k0 >= n:
        return h_out, s_out
    flt = OracleFilter(zb[0], r, vz[k0], START_SPEED_STD**2, gm_std, gm_tau)
    nb, ng = len(tb), len(tg)
    j = 1
    m = 0
    while m < ng and tg[m] <= tl[k0]:
        m += 1
    upd = flt.update
    while j < nb and tb[j] <= tl[k0]:
        upd(1.0, tb[j] - tl[k0], 0.0, 1.0, zb[j], r)
        j += 1
    in_w = np.zeros(n, dtype=bool)
    if window is not None:
        in_w = (t >= window[0]) & (t <= window[1])
        in_w[:k0] = False
    n_w = int(in_w.sum())
    w_end = int(np.nonzero(in_w)[0][-1]) if n_w else n
    wgt = 1.0 / n_w if n_w else 0.0
    in_wl = in_w.tolist()
    out_sum = 0.0
    if in_wl[k0]:
        flt.accumulate_datum(wgt)
        out_sum += flt.h
    h_out[k0], s_out[k0] = flt.h, math.sqrt(flt.p00)
    for k in range(k0 + 1, n):
        tk = tl[k]
        dt = tk - tl[k - 1]
        if dt > gap:
            flt.hold(dt, qd[k])
            flt.reset_after_gap(vz[k])
        elif rest[k] and rest[k - 1]:
            flt.hold(dt, qd[k])
        else:
            flt.predict(dt, 0.5 * (acc[k] + acc[k - 1]), q[k], qd[k])
            if rest[k]:  # entering a rest: v = 0
                upd(0.0, 1.0, 0.0, 0.0, 0.0, ZUPT_VAR)
                flt.v = 0.0
        while j < nb and tb[j] <= tk:
            upd(1.0, tb[j] - tk, 0.0, 1.0, zb[j], r)
            j += 1
        while m < ng and tg[m] <= tk:
            upd(1.0, tg[m] - tk, 1.0, 0.0, zg[m], rg)
            m += 1
        if k <= w_end:
            if in_wl[k]:
                flt.accumulate_datum(wgt)
                out_sum += flt.h
            h_out[k] = flt.h
            s_out[k] = math.sqrt(flt.p00)
        else:  # the change since the datum, put on the track's own window mean
            h_out[k] = flt.h - flt.c + out_sum * wgt
            s_out[k] = math.sqrt(max(flt.p00 - 2.0 * flt.pc0 + flt.pcc, 0.0))
    return h_out, s_out


__all__ = ["OracleFilter", "accel_error_power", "baro_offset_power", "baro_variance",
           "oracle_baro_height", "run_oracle", "weather_observed", "weather_power"]
