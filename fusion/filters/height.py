"""The default height filter: one Kalman filter for the vehicle's motion, its
accelerometer's bias, its barometer's errors, the weather, the reference barometer and GNSS.

State ``x`` (index, name, unit)::

    0  h    height above the datum (m, up)
    1  v    vertical speed (m/s, up)
    2  bₓ   accelerometer bias, body x (m/s², "up-equivalent": −(bias of the sensor))
    3  b_y  … body y
    4  b_z  … body z
    5  d    the vehicle barometer's own drift (m): thermal drift, prop wash left over
    6  ḋ    its rate (m/s): a die warming up after power-on drifts for minutes
    7  w    weather: apparent height of the pressure change at the site since start (m)
    8  ẇ    the weather's rate (m/s)
    9  k    barometric scale error: the barometer reads (1 + k)·h
   10  c    thrust error: rotor downwash on the static port, m per g of acceleration
   11  r    reference offset: the reference's apparent height minus the weather (m)
   12  a    GNSS datum: GNSS altitude of the datum (m)
   13  e    GNSS slow error (m)
   14  l    the height at the output's datum instant (m): a copy of h taken when the
            output's zero is set (:meth:`HeightFilter.latch_height`), refined since

The accelerometer bias is a vector fixed in the body: the vertical acceleration measured
through the attitude's down row ρ (:func:`fusion.frames.down_row_from_euler`) carries its
projection ``ρ·b``. At rest and level only b_z is seen; as the vehicle tilts the horizontal
components enter (a 0.3 m/s² bias on x is 0.05 m/s² of vertical acceleration at 10°), and
become observable — no tilt-dependent variance has to be invented.

Continuous model, input ``a_m`` = measured vertical (kinematic) acceleration::

    ḣ = v        v̇ = a_m − ρ(t)·b + w_a   ḃ = w_b (each axis)
    ḋ = ḋ + w_d  (ḋ)˙ = w_ḋ               ẇ = ẇ + w_w   (ẇ)˙ = w_ẇ
    k̇ = w_k      ċ = w_c      ṙ = w_r     ȧ = 0         ė = −e/T_e + w_e     l̇ = 0

with white noises of PSD q_a, q_b, q_d, q_ḋ, q_w, q_ẇ, q_k, q_c, q_r and q_e = 2σ_e²/T_e (e
is a first-order Gauss-Markov process of stationary variance σ_e²). The drift and the
weather are each a level with a rate (an integrated random walk): a steady ramp is followed
without lag, and told apart from the scale error, which reverses with the height.

Discretisation over τ, with the attitude integrals ``I₁ = ∫ρ dt`` and ``I₂ = ∫∫ρ dt²``
accumulated at the IMU rate (exact for a piecewise-constant attitude) and φ = e^{−τ/T_e}::

    Φ(τ) = I  with  Φ[h,v] = τ, Φ[h,bᵢ] = −I₂ᵢ, Φ[v,bᵢ] = −I₁ᵢ, Φ[d,ḋ] = τ, Φ[w,ẇ] = τ,
                    Φ[e,e] = φ
    Q(τ) on (h, v): q_a·[[τ³/3, τ²/2], [τ²/2, τ]]
         bias random walk, with ρ̄ = I₁/τ:  q_b·|ρ̄|²·[[τ⁵/20, τ⁴/8], [τ⁴/8, τ³/3]] on (h, v),
                    −q_b·ρ̄ᵢ·[τ³/6, τ²/2] between (h, v) and bᵢ,  q_b·τ on each bᵢ
         on (d, ḋ):  q_d·[[τ, 0], [0, 0]] + q_ḋ·[[τ³/3, τ²/2], [τ²/2, τ]]
         on (w, ẇ):  q_w·[[τ, 0], [0, 0]] + q_ẇ·[[τ³/3, τ²/2], [τ²/2, τ]]
         k: q_k·τ    c: q_c·τ    r: q_r·τ    a: 0    e: σ_e²(1 − φ²)

The last state, l, is the fixed-point smoother of the output's datum, in its augmented
form (Gelb, *Applied Optimal Estimation*, 1974, §5.2; Simon, *Optimal State Estimation*,
2006, §9.2): when the output's zero is set at t_L (:meth:`HeightFilter.latch_height`), l
becomes a copy of h — its mean and its covariance with every state — and, having no
dynamics and no process noise, is refined by every later measurement through that
correlation, so that its mean is E[h(t_L) | the data so far]. A height sent relative to the
datum, h − l, then does not carry the error h had at t_L (a start transient, the first
samples' noise) for ever, and its variance, ``Var(h) + Var(l) − 2 Cov(h, l)``
(:meth:`MeanPath.relative_height_var`), is that of the height relative to the datum.
Before the latch l is outside the covariance and its mean is 0.

For a constant attitude this is exact (Van Loan in closed form): Φ(τ₁+τ₂) = Φ(τ₂)Φ(τ₁) and
Q(τ₁+τ₂) = Φ(τ₂)Q(τ₁)Φ(τ₂)ᵀ + Q(τ₂), so propagating the covariance once over many IMU
intervals equals propagating it at every sample (as ``filterpy`` does); with a changing
attitude Φ stays exact and only the tiny bias-random-walk share of Q uses the interval's
mean attitude. The hot path therefore moves only the mean of h and v at the IMU rate and
propagates the covariance when a measurement arrives; the height variance in between is a
closed form. The noise may change only at those propagation points.

Measurements are scalar, ``z = h(x) + n``, ``n ~ N(0, R)``, linearised at the current mean
(an extended Kalman filter: only the barometer's ``(1 + k)·h`` is not linear). The sources
(:mod:`fusion.sources`) build their rows as sparse :class:`Row` s; :meth:`HeightFilter.innovate`
returns the innovation and its variance once, and :meth:`HeightFilter.fuse` applies it in
Joseph form ``P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ`` (right also for a gain with
"consider" states held at zero).

Implementation (the fast path; :class:`fusion.filters.height_dense.DenseHeightFilter` is the
reference, the same filter written with dense matrices, and the tests hold the two equal to
1e-9 and both equal to ``filterpy``):

* **Only the states in use are carried.** The reference offset r, the GNSS datum a and
  slow error e, and the downwash coefficient c are *lazy*: until a measurement row first
  gives one of them a non-zero coefficient it is uncorrelated with everything (no row
  has seen it) and is kept as a scalar mean and variance with its own dynamics
  (``var ← φ²·var + q·τ``); then it joins the covariance, uncorrelated, which is exactly
  what carrying it all along would have given. A flight without reference or GNSS runs
  10 states (11 once the motors run); all 14 only with both.
* **Block-sparse Φ**: Φ differs from I only in the (h, v) rows over (v, b), in (d, ḋ),
  (w, ẇ) and e's decay, so ``Φ P Φᵀ`` is two small dense products with a preallocated
  Φ whose few entries are rewritten, and Q's non-zero entries (the (h, v, b) block, the
  two level-and-rate blocks and a diagonal) are added at fixed flat indices.
* **Sparse rows**: ``g = P Hᵀ`` from the row's few columns, ``S = H g + R``.
* **Joseph form in O(n²)**: with g = P Hᵀ the Joseph form is
  ``P − K gᵀ − g Kᵀ + S K Kᵀ``. For the gain K = g/S it is ``P − u uᵀ`` with
  ``u = g/√S`` (a symmetric rank-one update, one outer product); a consider state c
  (K_c = 0) keeps its own block, ``P_cc`` unchanged, while its cross-covariances get the
  same rank-one share (``P_ic − g_i g_c/S``) — the Joseph form for that gain, term by term.
  With R > 0, ``P_ii − g_i²/S > 0`` by Cauchy–Schwarz (``g_i² ≤ P_ii·H P Hᵀ < P_ii·S``):
  the update cannot make a variance negative; one that is not positive and finite is
  refused, and nothing changes.
* **Lazy propagation**: the IMU rate moves only h, v and the attitude integrals (plain
  floats, no allocation); the height and speed variances in between are closed forms in
  the cached (h, v, b) block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

N_STATES = 15
H_, V_, BX_, BY_, BZ_, D_, DD_, W_, WD_, K_, C_, R_, GA_, GE_, L_ = range(N_STATES)
B_ = (BX_, BY_, BZ_)
STATE_NAMES = ("h", "v", "bx", "by", "bz", "d", "dd", "w", "wd", "k", "c", "r", "a", "e", "l")
LEVEL = (0.0, 0.0, 1.0)  # the down row of a level vehicle
LAZY_STATES = (C_, R_, GA_, GE_, L_)
"""States that may start outside the covariance (see the module docstring)."""
_N_FIXED = K_ + 1  # h … k: always carried, at compact positions equal to their indices

FloatArray = np.ndarray


class HeightNoise(NamedTuple):
    """Process noise of :class:`HeightFilter` (continuous-time spectral densities)."""

    q_accel: float  # m²/s³: (per-sample accel σ)² × IMU interval
    q_bias: float  # m²/s⁵: (bias instability)² per second, each axis
    q_drift: float  # m²/s: the vehicle barometer's own drift d
    q_drift_rate: float = 0.0  # m²/s³: random walk of its rate ḋ
    q_weather: float = 0.0  # m²/s: random walk of the weather w
    q_weather_rate: float = 0.0  # m²/s³: random walk of the weather's rate ẇ
    q_scale: float = 0.0  # 1/s: random walk of the scale error k
    q_thrust: float = 0.0  # m²/s: random walk of the thrust error c
    q_reference: float = 0.0  # m²/s: random walk of the reference offset r
    gnss_var: float = 0.0  # m²: stationary variance σ_e² of the GNSS slow error e
    gnss_tau: float = math.inf  # s: its correlation time T_e


class Row(NamedTuple):
    """A sparse measurement row: the states it touches and their coefficients."""

    idx: tuple[int, ...]
    val: tuple[float, ...]

    def dense(self) -> FloatArray:
        """The row as a full vector of :data:`N_STATES` entries."""
        h = np.zeros(N_STATES)
        for i, v in zip(self.idx, self.val, strict=True):
            h[i] += v
        return h


@dataclass(slots=True)
class Innovation:
    """One scalar measurement, evaluated against the (flushed) state: innovation ν,
    its variance S = H P Hᵀ + R, and what the update needs (the row, P Hᵀ, R). ``g`` is
    the filter's own P Hᵀ (in its internal layout, ``layout`` its version)."""

    nu: float
    s: float
    r: float
    row: Row
    g: FloatArray
    layout: int = 0

    @property
    def hph(self) -> float:
        return self.s - self.r

    def test_ratio(self, gate_sigma: float) -> float:
        """ν² / (gate² · S), PX4's test ratio: above 1 the sample fails the gate."""
        return self.nu * self.nu / (gate_sigma * gate_sigma * self.s)

    def with_noise(self, r: float) -> Innovation:
        """The same innovation with another measurement noise (down-weighting)."""
        return Innovation(self.nu, self.s - self.r + r, r, self.row, self.g, self.layout)


def checked_s(s: float, r: float) -> float:
    """The innovation variance S = H P Hᵀ + R as computed, or ∞ when H P Hᵀ came out
    negative or not finite — a covariance broken by rounding (propagated over centuries of
    a corrupt clock): the filter cannot say what it expects, so the sample is worth
    nothing (a gain of zero, a test ratio of zero) and :meth:`HeightFilter.fuse` refuses
    it, instead of a negative variance reaching a square root."""
    hph = s - r
    if hph >= -1e-9 * max(r, 1e-12) and math.isfinite(s):
        return s
    return math.inf


# ------------------------------------------------------------------ reference forms
def _integrals(tau: float, row: tuple[float, float, float]) -> tuple[FloatArray, FloatArray]:
    """(I₁, I₂) of a constant attitude row over τ."""
    r = np.array(row, dtype=float)
    return r * tau, r * (0.5 * tau * tau)


def transition(tau: float, gnss_tau: float = math.inf,
               row: tuple[float, float, float] = LEVEL,
               integrals: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
    """Φ(τ) as a matrix, for a constant attitude ``row`` (or the given (I₁, I₂))."""
    i1, i2 = integrals if integrals is not None else _integrals(tau, row)
    f = np.eye(N_STATES)
    f[H_, V_] = tau
    for j, b in enumerate(B_):
        f[H_, b] = -i2[j]
        f[V_, b] = -i1[j]
    f[D_, DD_] = tau
    f[W_, WD_] = tau
    f[GE_, GE_] = math.exp(-tau / gnss_tau)
    return f


def control_matrix(tau: float) -> FloatArray:
    """B(τ) for the acceleration input."""
    b = np.zeros((N_STATES, 1))
    b[H_, 0] = 0.5 * tau * tau
    b[V_, 0] = tau
    return b


def process_noise(tau: float, noise: HeightNoise,
                  row: tuple[float, float, float] = LEVEL) -> FloatArray:
    """Q(τ), the exact discrete process noise for a constant attitude ``row``."""
    q: FloatArray = process_noise_batch(np.array([tau]), [noise], np.array([row], dtype=float))[0]
    return q


def height_matrices(tau: float, noise: HeightNoise, row: tuple[float, float, float] = LEVEL
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(F, B, Q) for one step of τ at attitude ``row``: the reference form run through
    filterpy in the tests."""
    return (transition(tau, noise.gnss_tau, row), control_matrix(tau),
            process_noise(tau, noise, row))


def transition_batch(tau: FloatArray, gnss_tau: FloatArray, i1: FloatArray, i2: FloatArray
                     ) -> FloatArray:
    """Φ for many intervals at once, shape (n, N, N); ``i1``, ``i2`` shape (n, 3)."""
    n = tau.shape[0]
    f = np.zeros((n, N_STATES, N_STATES))
    idx = np.arange(N_STATES)
    f[:, idx, idx] = 1.0
    f[:, H_, V_] = tau
    for j, b in enumerate(B_):
        f[:, H_, b] = -i2[:, j]
        f[:, V_, b] = -i1[:, j]
    f[:, D_, DD_] = tau
    f[:, W_, WD_] = tau
    f[:, GE_, GE_] = np.exp(-tau / gnss_tau)
    return f


def noise_arrays(noises: list[HeightNoise]) -> dict[str, FloatArray]:
    """The fields of many :class:`HeightNoise` as arrays (for the batch forms)."""
    return {k: np.array([getattr(n, k) for n in noises], dtype=float)
            for k in HeightNoise._fields}


def process_noise_batch(tau: FloatArray, noises: list[HeightNoise] | dict[str, FloatArray],
                        mean_row: FloatArray) -> FloatArray:
    """Q for many intervals at once, shape (n, N, N); ``mean_row`` (n, 3) = I₁/τ."""
    a = noises if isinstance(noises, dict) else noise_arrays(noises)
    qa, qb = a["q_accel"], a["q_bias"]
    t2 = tau * tau
    t3 = t2 * tau
    rr = np.einsum("ni,ni->n", mean_row, mean_row)
    q = np.zeros((tau.shape[0], N_STATES, N_STATES))
    q[:, H_, H_] = qa * t3 / 3.0 + qb * rr * t3 * t2 / 20.0
    q[:, H_, V_] = q[:, V_, H_] = qa * t2 / 2.0 + qb * rr * t2 * t2 / 8.0
    q[:, V_, V_] = qa * tau + qb * rr * t3 / 3.0
    for j, b in enumerate(B_):
        r = mean_row[:, j]
        q[:, H_, b] = q[:, b, H_] = -qb * r * t3 / 6.0
        q[:, V_, b] = q[:, b, V_] = -qb * r * t2 / 2.0
        q[:, b, b] = qb * tau
    qdd = a["q_drift_rate"]
    q[:, D_, D_] = a["q_drift"] * tau + qdd * t3 / 3.0
    q[:, D_, DD_] = q[:, DD_, D_] = qdd * t2 / 2.0
    q[:, DD_, DD_] = qdd * tau
    qwd = a["q_weather_rate"]
    q[:, W_, W_] = a["q_weather"] * tau + qwd * t3 / 3.0
    q[:, W_, WD_] = q[:, WD_, W_] = qwd * t2 / 2.0
    q[:, WD_, WD_] = qwd * tau
    q[:, K_, K_] = a["q_scale"] * tau
    q[:, C_, C_] = a["q_thrust"] * tau
    q[:, R_, R_] = a["q_reference"] * tau
    phi = np.exp(-tau / a["gnss_tau"])
    q[:, GE_, GE_] = a["gnss_var"] * (1.0 - phi * phi)
    return q


# ------------------------------------------------------------------ the mean path
Block = tuple[float, float, float, float, float, float, float, float, float, float, float,
              float, float, float, float]
"""The (h, v, b) block of P as plain floats: hh, hv, vv, hb(3), vb(3), bb (xx xy xz yy yz
zz)."""


class MeanPath:
    """What both forms of the filter share: the mean of h and v at the IMU rate, the
    attitude integrals of the pending interval, and the closed-form variances of h, v and
    the bias share in between propagations (from :meth:`block`)."""

    __slots__ = ("_i1x", "_i1y", "_i1z", "_i2x", "_i2y", "_i2z", "_tau", "bx", "by", "bz",
                 "h", "latched", "noise", "row", "v")

    def __init__(self, noise: HeightNoise) -> None:
        self.noise = noise
        self.latched = False  # l holds the height at a datum instant (latch_height)
        self.h = self.v = self.bx = self.by = self.bz = 0.0
        self.row = LEVEL  # the attitude's down row of the last prediction
        self._tau = 0.0  # time accumulated since the covariance was last propagated
        self._clear_integrals()

    def _clear_integrals(self) -> None:
        self._i1x = self._i1y = self._i1z = 0.0
        self._i2x = self._i2y = self._i2z = 0.0

    def _store_fast(self, x: FloatArray) -> None:
        """h, v and the bias (plain floats between updates) into the mean vector ``x``."""
        x[:5] = (self.h, self.v, self.bx, self.by, self.bz)

    def _load_fast(self, x: FloatArray) -> None:
        """h, v and the bias back from the mean vector ``x``."""
        self.h, self.v, self.bx, self.by, self.bz = x[:5].tolist()

    def _now(self, x: FloatArray) -> FloatArray:
        """The full mean ``x`` as of the last flush (all :data:`N_STATES`), brought to now:
        h, v and the bias from the hot path, the slow states over the pending interval."""
        x[H_], x[V_] = self.h, self.v
        x[BX_], x[BY_], x[BZ_] = self.bx, self.by, self.bz
        tau = self._tau
        if tau > 0.0:
            x[D_] += x[DD_] * tau
            x[W_] += x[WD_] * tau
            x[GE_] *= math.exp(-tau / self.noise.gnss_tau)
        return x

    def block(self) -> Block:  # pragma: no cover - provided by each form
        raise NotImplementedError

    # ---------------------------------------------------------------- mean (hot path)
    def bias_up(self, row: tuple[float, float, float] | None = None) -> float:
        """The bias's share of the vertical acceleration at attitude ``row`` (ρ·b)."""
        r = self.row if row is None else row
        return r[0] * self.bx + r[1] * self.by + r[2] * self.bz

    @property
    def ba(self) -> float:
        """The vertical accelerometer bias at the current attitude (m/s²)."""
        r = self.row
        return r[0] * self.bx + r[1] * self.by + r[2] * self.bz

    def predict(self, dt: float, accel_up: float,
                row: tuple[float, float, float] = LEVEL) -> float:
        """Advance the mean by dt with measured vertical acceleration ``accel_up``, taken
        through the attitude ``row``; returns the bias-corrected acceleration."""
        rx, ry, rz = row
        self.row = row
        acc = accel_up - (rx * self.bx + ry * self.by + rz * self.bz)
        self.h += (self.v + 0.5 * acc * dt) * dt
        self.v += acc * dt
        h2 = 0.5 * dt * dt
        self._i2x += self._i1x * dt + rx * h2
        self._i2y += self._i1y * dt + ry * h2
        self._i2z += self._i1z * dt + rz * h2
        self._i1x += rx * dt
        self._i1y += ry * dt
        self._i1z += rz * dt
        self._tau += dt
        return acc

    @property
    def pending(self) -> float:
        """Time since the covariance was last propagated (s)."""
        return self._tau

    def pending_integrals(self) -> tuple[FloatArray, FloatArray]:
        """(I₁, I₂) of the attitude row since the covariance was last propagated."""
        return (np.array([self._i1x, self._i1y, self._i1z]),
                np.array([self._i2x, self._i2y, self._i2z]))

    def _take_pending(self) -> tuple[float, tuple[float, float, float],
                                     tuple[float, float, float]]:
        """(τ, I₁, I₂) of the pending interval, which is then cleared."""
        tau = self._tau
        i1 = (self._i1x, self._i1y, self._i1z)
        i2 = (self._i2x, self._i2y, self._i2z)
        self._tau = 0.0
        self._clear_integrals()
        return tau, i1, i2

    def _pending(self, extra: float) -> tuple[float, float, float, float, float, float, float]:
        """(τ, I₁x, I₁y, I₁z, I₂x, I₂y, I₂z), plain floats, ``extra`` seconds ahead."""
        tau = self._tau
        a1x, a1y, a1z = self._i1x, self._i1y, self._i1z
        a2x, a2y, a2z = self._i2x, self._i2y, self._i2z
        if extra > 0.0:
            rx, ry, rz = self.row
            e2 = 0.5 * extra * extra
            a2x += a1x * extra + rx * e2
            a2y += a1y * extra + ry * e2
            a2z += a1z * extra + rz * e2
            a1x += rx * extra
            a1y += ry * extra
            a1z += rz * extra
            tau += extra
        return tau, a1x, a1y, a1z, a2x, a2y, a2z

    def height_var(self, extra: float = 0.0) -> float:
        """Var(h) now (or ``extra`` seconds ahead with the current noise and attitude),
        without propagating: a closed form in the pending interval (plain floats: it is
        read at every IMU sample)."""
        (phh, phv, pvv, phx, phy, phz, pvx, pvy, pvz,
         pxx, pxy, pxz, pyy, pyz, pzz) = self.block()
        tau, a1x, a1y, a1z, x, y, z = self._pending(extra)
        if tau <= 0.0:
            return phh
        # h' = h + τ·v − I₂·b  (+ process noise)
        ibb = (x * (pxx * x + pxy * y + pxz * z) + y * (pxy * x + pyy * y + pyz * z)
               + z * (pxz * x + pyz * y + pzz * z))
        n = self.noise
        t2 = tau * tau
        rr = (a1x * a1x + a1y * a1y + a1z * a1z) / t2
        return (phh + 2.0 * tau * phv + t2 * pvv
                - 2.0 * (x * phx + y * phy + z * phz) - 2.0 * tau * (x * pvx + y * pvy + z * pvz)
                + ibb + n.q_accel * t2 * tau / 3.0 + n.q_bias * rr * t2 * t2 * tau / 20.0)

    def latched_cov(self) -> tuple[float, float, float, float, float, float] | None:
        """(P_hl, P_vl, P_bₓl, P_byl, P_bzl, P_ll) as of the last flush, or None before
        :meth:`latch_height`."""
        raise NotImplementedError  # pragma: no cover - provided by each form

    def relative_height_var(self, extra: float = 0.0) -> float:
        """Var(h − l): the height's variance relative to the datum instant (the module
        docstring), now or ``extra`` seconds ahead; Var(h) before a latch. With
        h' = h + τ·v − I₂·b over the pending interval and l constant,
        Cov(h', l) = P_hl + τ·P_vl − I₂·P_bl."""
        var = self.height_var(extra)
        return self._relative_var(var, extra) if self.latched else var

    def output_height_var(self, extra: float = 0.0) -> float:
        """The variance reported with the output's height h − l: Var(h), or Var(h − l)
        where that is larger (once a height reset has cut the correlation with l). Var(h)
        is kept where it is larger — mostly — because the autopilot reads the height in its
        own frame, whose own error at the datum instant Var(h − l) leaves out."""
        var = self.height_var(extra)
        return max(var, self._relative_var(var, extra)) if self.latched else var

    def _relative_var(self, var: float, extra: float) -> float:
        c = self.latched_cov()
        assert c is not None
        hl, vl, xl, yl, zl, ll = c
        tau, _, _, _, x, y, z = self._pending(extra)
        return var + ll - 2.0 * (hl + tau * vl - (x * xl + y * yl + z * zl))

    def velocity_var(self, extra: float = 0.0) -> float:
        """Var(v) now (or ``extra`` seconds ahead), without propagating (plain floats)."""
        (_, _, pvv, _, _, _, pvx, pvy, pvz,
         pxx, pxy, pxz, pyy, pyz, pzz) = self.block()
        tau, x, y, z, _, _, _ = self._pending(extra)
        if tau <= 0.0:
            return pvv
        ibb = (x * (pxx * x + pxy * y + pxz * z) + y * (pxy * x + pyy * y + pyz * z)
               + z * (pxz * x + pyz * y + pzz * z))
        n = self.noise
        rr = (x * x + y * y + z * z) / (tau * tau)
        return (pvv - 2.0 * (x * pvx + y * pvy + z * pvz) + ibb
                + n.q_accel * tau + n.q_bias * rr * tau**3 / 3.0)

    def bias_up_var(self, row: tuple[float, float, float] | None = None) -> float:
        """Var(ρ·b) at attitude ``row`` (as of the last flush: the bias barely moves)."""
        x, y, z = self.row if row is None else row
        (_, _, _, _, _, _, _, _, _, pxx, pxy, pxz, pyy, pyz, pzz) = self.block()
        return (x * (pxx * x + pxy * y + pxz * z) + y * (pxy * x + pyy * y + pyz * z)
                + z * (pxz * x + pyz * y + pzz * z))

    def var(self, index: int) -> float:
        """Var of one state now."""
        if index == H_:
            return self.height_var()
        if index == V_:
            return self.velocity_var()
        return float(self.covariance()[index, index])

    def covariance(self) -> FloatArray:  # pragma: no cover - provided by each form
        raise NotImplementedError


def block_of(p: FloatArray) -> Block:
    """The (h, v, b) block of a covariance as plain floats (:data:`Block`)."""
    r0, r1, r2, r3, r4 = p[:5, :5].tolist()
    return (r0[0], r0[1], r1[1], r0[2], r0[3], r0[4], r1[2], r1[3], r1[4],
            r2[2], r2[3], r2[4], r3[3], r3[4], r4[4])


def propagate_full(p: FloatArray, noise: HeightNoise, tau: float,
                   i1: FloatArray, i2: FloatArray) -> FloatArray:
    """``Φ P Φᵀ + Q`` over τ with the attitude integrals (I₁, I₂), full matrices."""
    f = transition(tau, noise.gnss_tau, integrals=(i1, i2))
    q = process_noise_batch(np.array([tau]), [noise], (i1 / tau)[None, :])[0]
    out: FloatArray = f @ p @ f.T + q
    return out


# ------------------------------------------------------------------ the filter
class HeightFilter(MeanPath):
    """The fast filter (see the module docstring for the model and the implementation).

    ``predict(dt, a, row)`` moves the mean of h and v only and accumulates the attitude
    integrals; the covariance (and the slow states' means) are propagated lazily over the
    accumulated interval by :meth:`flush`, which :meth:`innovate` calls first.
    ``inactive``: lazy states (:data:`LAZY_STATES`) that start outside the covariance.
    """

    __slots__ = (
        "_F",
        "_Ff",
        "_Ft",
        "_P",
        "_Pf",
        "_T",
        "_act",
        "_blk",
        "_cols",
        "_flushes",
        "_layout",
        "_lazy_m",
        "_lazy_v",
        "_lblk",
        "_pe",
        "_phi_idx",
        "_pos",
        "_q_c",
        "_q_e",
        "_q_r",
        "_qidx",
        "_x",
    )

    def __init__(self, noise: HeightNoise, x0: FloatArray | list[float] | None = None,
                 p0_diag: FloatArray | list[float] | None = None,
                 inactive: tuple[int, ...] = ()) -> None:
        super().__init__(noise)
        if any(i not in LAZY_STATES for i in inactive):
            raise ValueError(f"only {LAZY_STATES} may start inactive")
        x = np.zeros(N_STATES) if x0 is None else np.array(x0, dtype=float)
        d = np.full(N_STATES, 1.0) if p0_diag is None else np.array(p0_diag, dtype=float)
        self._lazy_m = x.tolist()  # mean and variance of a state while it is inactive
        self._lazy_v = d.tolist()
        self._act = [i for i in range(N_STATES) if i not in inactive]
        self._x = x[self._act].copy()
        self._P = np.diag(d[self._act])
        self._flushes = 0
        self._layout = 0
        self._relayout()
        self._load_fast(self._x)

    # ---------------------------------------------------------------- layout
    def _relayout(self) -> None:
        """Positions, the Φ buffer and Q's flat indices for the active states."""
        act = self._act
        n = len(act)
        pos = [-1] * N_STATES
        for p, i in enumerate(act):
            pos[i] = p
        self._pos = pos
        self._Pf = self._P.reshape(-1)  # a view: P is only ever changed in place
        self._T = np.empty((n, n))
        self._F = np.eye(n)
        self._Ff = self._F.reshape(-1)  # views of the one Φ buffer
        self._Ft = self._F.T
        self._pe = pos[GE_]
        # Φ's entries off the identity, at flat indices: (h, v), (h, b), (v, b), (d, ḋ), (w, ẇ)
        self._phi_idx = np.array([H_ * n + V_] + [H_ * n + b for b in B_]
                                 + [V_ * n + b for b in B_] + [D_ * n + DD_, W_ * n + WD_],
                                 dtype=np.intp)
        # a row's states → (their columns, True when all are carried), per layout
        self._cols: dict[tuple[int, ...], tuple[FloatArray, tuple[int, ...] | None]] = {}
        self._blk: Block | None = None
        self._lblk: tuple[float, float, float, float, float, float] | None = None
        self._layout += 1
        pairs = [(H_, H_), (H_, V_), (V_, H_), (V_, V_)]
        for b in B_:
            pairs += [(H_, b), (b, H_)]
        for b in B_:
            pairs += [(V_, b), (b, V_)]
        pairs += [(b, b) for b in B_]
        pairs += [(D_, D_), (D_, DD_), (DD_, D_), (DD_, DD_),
                  (W_, W_), (W_, WD_), (WD_, W_), (WD_, WD_), (K_, K_)]
        self._q_c, self._q_r, self._q_e = pos[C_] >= 0, pos[R_] >= 0, pos[GE_] >= 0
        pairs += [(i, i) for i, on in ((C_, self._q_c), (R_, self._q_r), (GE_, self._q_e))
                  if on]
        self._qidx = np.array([pos[i] * n + pos[j] for i, j in pairs], dtype=np.intp)

    def _activate(self, i: int) -> None:
        """Bring lazy state ``i`` into the covariance (flushed first), uncorrelated."""
        self.flush()
        self._store_fast(self._x)
        n = len(self._act)
        p = np.zeros((n + 1, n + 1))
        p[:n, :n] = self._P
        p[n, n] = self._lazy_v[i]
        self._P = p
        self._x = np.append(self._x, self._lazy_m[i])
        self._act.append(i)
        self._relayout()

    @property
    def active(self) -> tuple[int, ...]:
        """The states carried in the covariance, in their internal order."""
        return tuple(self._act)

    def block(self) -> Block:
        b = self._blk
        if b is None:
            b = self._blk = block_of(self._P)
            pl = self._pos[L_]
            self._lblk = None if pl < 0 else (*self._P[:5, pl].tolist(), float(self._P[pl, pl]))
        return b

    def latched_cov(self) -> tuple[float, float, float, float, float, float] | None:
        if self._blk is None:
            self.block()
        return self._lblk

    def latch_height(self) -> None:
        """Set l to a copy of h now, mean and covariance (the datum's fixed-point smoother,
        module docstring); again after a later call."""
        if self._pos[L_] < 0:
            self._activate(L_)
        self.flush()
        self._store_fast(self._x)
        ph, pl = self._pos[H_], self._pos[L_]
        self._x[pl] = self._x[ph]
        p = self._P
        p[pl, :] = p[ph, :]
        p[:, pl] = p[:, ph]
        p[pl, pl] = p[ph, ph]
        self.latched = True
        self._blk = None

    # ---------------------------------------------------------------- covariance
    def set_noise(self, noise: HeightNoise) -> None:
        """Change the process noise from now on (flushes the interval so far first)."""
        self.flush()
        self.noise = noise

    def flush(self) -> None:
        """Propagate the covariance and the slow states' means over the pending interval:
        ``P ← Φ P Φᵀ + Q``."""
        if self._tau <= 0.0:
            return
        tau, (a1x, a1y, a1z), (a2x, a2y, a2z) = self._take_pending()
        n = self.noise
        x = self._x
        x[D_] += x[DD_] * tau
        x[W_] += x[WD_] * tau
        f = self._F
        self._Ff[self._phi_idx] = (tau, -a2x, -a2y, -a2z, -a1x, -a1y, -a1z, tau, tau)
        pe = self._pe
        phi = 1.0
        if pe >= 0 or self._lazy_m[GE_] != 0.0 or self._lazy_v[GE_] != 0.0:
            phi = math.exp(-tau / n.gnss_tau)
            if pe >= 0:
                f[pe, pe] = phi
                x[pe] *= phi
        p = self._P
        np.dot(f, p, out=self._T)
        np.dot(self._T, self._Ft, out=p)
        # Q at its fixed flat indices (the order of _relayout's pairs)
        qa, qb = n.q_accel, n.q_bias
        t2 = tau * tau
        t3 = t2 * tau
        rx, ry, rz = a1x / tau, a1y / tau, a1z / tau
        rr = rx * rx + ry * ry + rz * rz
        hb, vb = -qb * t3 / 6.0, -qb * t2 / 2.0
        qdd, qwd = n.q_drift_rate, n.q_weather_rate
        qhv = qa * t2 / 2.0 + qb * rr * t2 * t2 / 8.0
        hx, hy, hz, vx, vy, vz = hb * rx, hb * ry, hb * rz, vb * rx, vb * ry, vb * rz
        qbb = qb * tau
        qd1, qw1 = qdd * t2 / 2.0, qwd * t2 / 2.0
        q = [qa * t3 / 3.0 + qb * rr * t3 * t2 / 20.0, qhv, qhv, qa * tau + qb * rr * t3 / 3.0,
             hx, hx, hy, hy, hz, hz, vx, vx, vy, vy, vz, vz, qbb, qbb, qbb,
             n.q_drift * tau + qdd * t3 / 3.0, qd1, qd1, qdd * tau,
             n.q_weather * tau + qwd * t3 / 3.0, qw1, qw1, qwd * tau, n.q_scale * tau]
        lv = self._lazy_v
        qc, qr = n.q_thrust * tau, n.q_reference * tau
        qe = n.gnss_var * (1.0 - phi * phi)
        if self._q_c:
            q.append(qc)
        else:
            lv[C_] += qc
        if self._q_r:
            q.append(qr)
        else:
            lv[R_] += qr
        if self._q_e:
            q.append(qe)
        else:
            self._lazy_m[GE_] *= phi
            lv[GE_] = phi * phi * lv[GE_] + qe
        self._Pf[self._qidx] += q
        self._flushes += 1
        if not self._flushes & 15:
            self._symmetrise()
        self._blk = None

    def _symmetrise(self) -> None:
        p = self._P
        np.add(p, p.T, out=self._T)
        np.multiply(self._T, 0.5, out=p)

    @property
    def p(self) -> FloatArray:
        """The full covariance as of the last flush (a new array; lazy states on the
        diagonal, uncorrelated)."""
        out = np.diag(np.array(self._lazy_v, dtype=float))
        a = self._act
        out[np.ix_(a, a)] = 0.5 * (self._P + self._P.T)
        return out

    def covariance(self) -> FloatArray:
        """The full covariance now (propagated without flushing)."""
        tau = self._tau
        if tau <= 0.0:
            return self.p
        i1, i2 = self.pending_integrals()
        return propagate_full(self.p, self.noise, tau, i1, i2)

    def state(self) -> FloatArray:
        """The mean now, as an array in the order of :data:`STATE_NAMES`."""
        x = np.array(self._lazy_m, dtype=float)
        x[self._act] = self._x
        return self._now(x)

    def mean(self, index: int) -> float:
        """One state's mean as of the last flush (h, v, the bias: now)."""
        if index < BZ_ + 1:
            return (self.h, self.v, self.bx, self.by, self.bz)[index]
        p = self._pos[index]
        return float(self._x[p]) if p >= 0 else self._lazy_m[index]

    # ---------------------------------------------------------------- measurements
    def innovate(self, row: Row, predicted: float, z: float, r: float) -> Innovation:
        """Flush, then evaluate z against the prediction ``predicted`` (= h(x̂)) with the
        sparse Jacobian ``row``: ν = z − predicted, S = H P Hᵀ + r. Nothing changes yet
        (but a lazy state with a non-zero coefficient joins the covariance)."""
        self.flush()
        idx, val = row
        cached = self._cols.get(idx)
        if cached is None or cached[1] is not None:  # a state of the row may not be carried
            pos = self._pos
            for i, v in zip(idx, val, strict=True):
                if v != 0.0 and pos[i] < 0:
                    self._activate(i)
                    pos = self._pos
            cached = self._cols.get(idx)
        if cached is None:
            on = tuple(j for j, i in enumerate(idx) if pos[i] >= 0)
            cached = self._cols[idx] = (np.array([pos[idx[j]] for j in on], dtype=np.intp),
                                        None if len(on) == len(idx) else on)
        c, keep = cached
        if keep is not None:  # states not carried: their coefficients are zero
            val = tuple(val[j] for j in keep)
        p = self._P
        if len(val) == 1:
            v = val[0]
            k = int(c[0])
            g = p[:, k] * v
            s = float(g[k]) * v + r
        elif val:
            g = np.dot(p.take(c, axis=1), val)
            s = float(np.dot(g.take(c), val)) + r
        else:
            g = np.zeros(len(self._act))
            s = r
        return Innovation(z - predicted, checked_s(s, r), r, row, g, self._layout)

    def fuse(self, inn: Innovation, consider: tuple[int, ...] = ()) -> bool:
        """Apply an innovation (Joseph form for a scalar measurement in O(n²), module
        docstring). False — and nothing changed — when its variance is not positive and
        finite.

        ``consider``: states whose uncertainty counts (it is in S) but that this update
        does not move — the Schmidt-Kalman "consider" filter: their gain is set to zero,
        and the covariance is the Joseph form's for that sub-optimal gain."""
        s = inn.s
        if not (s > 0.0 and math.isfinite(s) and math.isfinite(inn.nu)):
            return False
        self.flush()
        g = inn.g
        if inn.layout != self._layout:  # the layout changed since: P Hᵀ again
            g = self.innovate(inn.row, 0.0, 0.0, inn.r).g
        nu = inn.nu
        x = self._x
        self._store_fast(x)
        x += g * (nu / s)
        p = self._P
        u = g * (1.0 / math.sqrt(s))
        p -= np.multiply.outer(u, u)
        if consider:
            pos = self._pos
            cs = [pos[i] for i in consider if pos[i] >= 0]
            for a in cs:
                ga = float(g[a])
                x[a] -= ga * nu / s
                for b in cs:
                    p[a, b] += ga * float(g[b]) / s
        self._load_fast(x)
        self._blk = None
        return True

    # ---------------------------------------------------------------- control hooks
    def add_variance(self, index: int, var: float) -> None:
        """Inject extra uncertainty on one state."""
        self.flush()
        p = self._pos[index]
        if p >= 0:
            self._P[p, p] += var
            self._blk = None
        else:
            self._lazy_v[index] += var

    def add_covariance(self, q: FloatArray) -> None:
        """Inject extra process noise (full :data:`N_STATES` square; a gap bridged with an
        unknown acceleration). Only the carried states' part may be non-zero off the
        diagonal."""
        self.flush()
        a = self._act
        qa = 0.5 * (q + q.T)
        self._P += qa[np.ix_(a, a)]
        for i in range(N_STATES):
            if self._pos[i] < 0:
                self._lazy_v[i] += float(qa[i, i])
        self._blk = None

    def clamp_mean(self, index: int, bound: float) -> bool:
        """Keep one of the states after the bias (d … e) within ±``bound``, its covariance
        untouched (a physical limit, as ArduPilot's EKF3 ``ConstrainStates`` keeps its
        states); True when it was outside."""
        p = self._pos[index]
        m = float(self._x[p]) if p >= 0 else self._lazy_m[index]
        if -bound <= m <= bound:
            return False
        if p >= 0:
            self._x[p] = math.copysign(bound, m)
        else:
            self._lazy_m[index] = math.copysign(bound, m)
        return True

    def reset_state(self, index: int, value: float, var: float) -> None:
        """Re-initialise one state: new mean and variance, no correlation with the rest."""
        self.flush()
        p = self._pos[index]
        if p < 0:
            self._lazy_m[index] = value
            self._lazy_v[index] = var
            return
        self._store_fast(self._x)
        self._x[p] = value
        self._load_fast(self._x)
        pm = self._P
        pm[p, :] = 0.0
        pm[:, p] = 0.0
        pm[p, p] = var
        self._blk = None
