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

The accelerometer bias is a vector fixed in the body: the vertical acceleration measured
through the attitude's down row ρ (:func:`fusion.frames.down_row_from_euler`) carries its
projection ``ρ·b``. At rest and level only b_z is seen; as the vehicle tilts the horizontal
components enter (a 0.3 m/s² bias on x is 0.05 m/s² of vertical acceleration at 10°), and
become observable — no tilt-dependent variance has to be invented.

Continuous model, input ``a_m`` = measured vertical (kinematic) acceleration::

    ḣ = v        v̇ = a_m − ρ(t)·b + w_a   ḃ = w_b (each axis)
    ḋ = ḋ + w_d  (ḋ)˙ = w_ḋ               ẇ = ẇ + w_w   (ẇ)˙ = w_ẇ
    k̇ = w_k      ċ = w_c      ṙ = w_r     ȧ = 0         ė = −e/T_e + w_e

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

For a constant attitude this is exact (Van Loan in closed form): Φ(τ₁+τ₂) = Φ(τ₂)Φ(τ₁) and
Q(τ₁+τ₂) = Φ(τ₂)Q(τ₁)Φ(τ₂)ᵀ + Q(τ₂), so propagating the covariance once over many IMU
intervals equals propagating it at every sample (as ``filterpy`` does); with a changing
attitude Φ stays exact and only the tiny bias-random-walk share of Q uses the interval's
mean attitude. The hot path therefore moves only the mean of h and v at the IMU rate and
propagates the covariance when a measurement arrives; the height variance in between is a
closed form. The noise may change only at those propagation points.

Measurements are scalar, ``z = h(x) + n``, ``n ~ N(0, R)``, linearised at the current mean
(an extended Kalman filter: only the barometer's ``(1 + k)·h`` is not linear). The sources
(:mod:`fusion.sources`) build their rows; :meth:`HeightFilter.innovate` returns the
innovation and its variance once, and :meth:`HeightFilter.fuse` applies it in Joseph form
``P ← (I − K Hᵀ) P (I − K Hᵀ)ᵀ + K R Kᵀ`` (it cannot lose positive semi-definiteness, and
stays right for a gain with "consider" states held at zero), then forces symmetry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

N_STATES = 14
H_, V_, BX_, BY_, BZ_, D_, DD_, W_, WD_, K_, C_, R_, GA_, GE_ = range(N_STATES)
B_ = (BX_, BY_, BZ_)
STATE_NAMES = ("h", "v", "bx", "by", "bz", "d", "dd", "w", "wd", "k", "c", "r", "a", "e")
LEVEL = (0.0, 0.0, 1.0)  # the down row of a level vehicle
_EYE = np.eye(N_STATES)
_EYE.flags.writeable = False
_Q_PAIRS = ((H_, H_), (H_, V_), (V_, V_), (H_, BX_), (H_, BY_), (H_, BZ_), (V_, BX_),
            (V_, BY_), (V_, BZ_), (BX_, BX_), (BY_, BY_), (BZ_, BZ_), (D_, D_), (D_, DD_),
            (DD_, DD_), (W_, W_), (W_, WD_), (WD_, WD_), (K_, K_), (C_, C_), (R_, R_),
            (GE_, GE_))
_Q_UPPER = np.array([i * N_STATES + j for i, j in _Q_PAIRS])


@dataclass(slots=True, frozen=True)
class HeightNoise:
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


@dataclass(slots=True)
class Innovation:
    """One scalar measurement, evaluated against the (flushed) state: innovation ν,
    its variance S = H P Hᵀ + R, and what the update needs (H, P Hᵀ, R)."""

    nu: float
    s: float
    r: float
    hvec: np.ndarray
    ph: np.ndarray

    @property
    def hph(self) -> float:
        return self.s - self.r

    def test_ratio(self, gate_sigma: float) -> float:
        """ν² / (gate² · S), PX4's test ratio: above 1 the sample fails the gate."""
        return self.nu * self.nu / (gate_sigma * gate_sigma * self.s)

    def with_noise(self, r: float) -> Innovation:
        """The same innovation with another measurement noise (down-weighting)."""
        return Innovation(self.nu, self.s - self.r + r, r, self.hvec, self.ph)


# ------------------------------------------------------------------ reference forms
def _integrals(tau: float, row: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(I₁, I₂) of a constant attitude row over τ."""
    r = np.array(row, dtype=float)
    return r * tau, r * (0.5 * tau * tau)


def transition(tau: float, gnss_tau: float = math.inf,
               row: tuple[float, float, float] = LEVEL,
               integrals: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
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


def control_matrix(tau: float) -> np.ndarray:
    """B(τ) for the acceleration input."""
    b = np.zeros((N_STATES, 1))
    b[H_, 0] = 0.5 * tau * tau
    b[V_, 0] = tau
    return b


def process_noise(tau: float, noise: HeightNoise,
                  row: tuple[float, float, float] = LEVEL) -> np.ndarray:
    """Q(τ), the exact discrete process noise for a constant attitude ``row``."""
    return process_noise_batch(np.array([tau]), [noise], np.array([row], dtype=float))[0]


def height_matrices(tau: float, noise: HeightNoise, row: tuple[float, float, float] = LEVEL
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, B, Q) for one step of τ at attitude ``row``: the reference form run through
    filterpy in the tests."""
    return (transition(tau, noise.gnss_tau, row), control_matrix(tau),
            process_noise(tau, noise, row))


def transition_batch(tau: np.ndarray, gnss_tau: np.ndarray, i1: np.ndarray, i2: np.ndarray
                     ) -> np.ndarray:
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


def noise_arrays(noises: list[HeightNoise]) -> dict[str, np.ndarray]:
    """The fields of many :class:`HeightNoise` as arrays (for the batch forms)."""
    names = HeightNoise.__slots__
    return {k: np.array([getattr(n, k) for n in noises], dtype=float) for k in names}


def process_noise_batch(tau: np.ndarray, noises: list[HeightNoise] | dict[str, np.ndarray],
                        mean_row: np.ndarray) -> np.ndarray:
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


# ------------------------------------------------------------------ the filter
class HeightFilter:
    """The fast filter (see the module docstring for the model).

    ``predict(dt, a, row)`` moves the mean of h and v only and accumulates the attitude
    integrals; the covariance (and the slow states' means) are propagated lazily over the
    accumulated interval by :meth:`flush`, which :meth:`innovate` calls first.
    """

    __slots__ = ("_c", "_i1x", "_i1y", "_i1z", "_i2x", "_i2y", "_i2z", "_tau", "bx", "by",
                 "bz", "h", "noise", "p", "row", "v", "x")

    def __init__(self, noise: HeightNoise, x0: np.ndarray | list[float] | None = None,
                 p0_diag: np.ndarray | list[float] | None = None) -> None:
        self.noise = noise
        x = np.zeros(N_STATES) if x0 is None else np.array(x0, dtype=float)
        self.x = x  # the full mean; h, v and the bias live in the attributes between flushes
        self._sync_out()
        d = np.full(N_STATES, 1.0) if p0_diag is None else np.array(p0_diag, dtype=float)
        self.p = np.diag(d)
        self.row = LEVEL  # the attitude's down row of the last prediction
        self._tau = 0.0  # time accumulated since the covariance was last propagated
        self._clear_integrals()
        self._c: tuple[float, ...] = ()
        self._cache()

    def _cache(self) -> None:
        """The (h, v, b) block of P as plain floats, for the hot-path closed forms."""
        p = self.p
        self._c = (
            float(p[H_, H_]), float(p[H_, V_]), float(p[V_, V_]),
            float(p[H_, BX_]), float(p[H_, BY_]), float(p[H_, BZ_]),
            float(p[V_, BX_]), float(p[V_, BY_]), float(p[V_, BZ_]),
            float(p[BX_, BX_]), float(p[BX_, BY_]), float(p[BX_, BZ_]),
            float(p[BY_, BY_]), float(p[BY_, BZ_]), float(p[BZ_, BZ_]),
        )

    def _clear_integrals(self) -> None:
        self._i1x = self._i1y = self._i1z = 0.0
        self._i2x = self._i2y = self._i2z = 0.0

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
                row: tuple[float, float, float] = LEVEL) -> None:
        """Advance the mean by dt with measured vertical acceleration ``accel_up``, taken
        through the attitude ``row``."""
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

    @property
    def pending(self) -> float:
        """Time since the covariance was last propagated (s)."""
        return self._tau

    def pending_integrals(self) -> tuple[np.ndarray, np.ndarray]:
        """(I₁, I₂) of the attitude row since the covariance was last propagated."""
        return (np.array([self._i1x, self._i1y, self._i1z]),
                np.array([self._i2x, self._i2y, self._i2z]))

    # ---------------------------------------------------------------- covariance
    def set_noise(self, noise: HeightNoise) -> None:
        """Change the process noise from now on (flushes the interval so far first)."""
        self.flush()
        self.noise = noise

    def flush(self) -> None:
        """Propagate the covariance and the slow states' means over the pending interval:
        ``P ← Φ P Φᵀ + Q``."""
        tau = self._tau
        if tau <= 0.0:
            return
        n = self.noise
        i1 = (self._i1x, self._i1y, self._i1z)
        i2 = (self._i2x, self._i2y, self._i2z)
        self._tau = 0.0
        self._clear_integrals()
        phi = math.exp(-tau / n.gnss_tau)
        x = self.x
        x[D_] += x[DD_] * tau
        x[W_] += x[WD_] * tau
        x[GE_] *= phi
        # Φ and Q as matrices: P ← Φ P Φᵀ + Q (two small products beat row operations)
        f = _EYE.copy()
        f[H_, V_] = tau
        f[H_, BX_], f[H_, BY_], f[H_, BZ_] = -i2[0], -i2[1], -i2[2]
        f[V_, BX_], f[V_, BY_], f[V_, BZ_] = -i1[0], -i1[1], -i1[2]
        f[D_, DD_] = tau
        f[W_, WD_] = tau
        f[GE_, GE_] = phi
        qa, qb = n.q_accel, n.q_bias
        t2 = tau * tau
        t3 = t2 * tau
        rx, ry, rz = i1[0] / tau, i1[1] / tau, i1[2] / tau
        rr = rx * rx + ry * ry + rz * rz
        hb, vb = -qb * t3 / 6.0, -qb * t2 / 2.0
        qdd, qwd = n.q_drift_rate, n.q_weather_rate
        qv = np.zeros(N_STATES * N_STATES)
        # the upper triangle's entries, in the order of _Q_UPPER
        qv[_Q_UPPER] = (
            qa * t3 / 3.0 + qb * rr * t3 * t2 / 20.0, qa * t2 / 2.0 + qb * rr * t2 * t2 / 8.0,
            qa * tau + qb * rr * t3 / 3.0,
            hb * rx, hb * ry, hb * rz, vb * rx, vb * ry, vb * rz, qb * tau, qb * tau, qb * tau,
            n.q_drift * tau + qdd * t3 / 3.0, qdd * t2 / 2.0, qdd * tau,
            n.q_weather * tau + qwd * t3 / 3.0, qwd * t2 / 2.0, qwd * tau,
            n.q_scale * tau, n.q_thrust * tau, n.q_reference * tau,
            n.gnss_var * (1.0 - phi * phi),
        )
        qu = qv.reshape(N_STATES, N_STATES)
        q = qu + qu.T - np.diag(np.diag(qu))
        p = f @ self.p @ f.T + q
        self.p = 0.5 * (p + p.T)
        self._cache()

    def _ahead(self, extra: float) -> tuple[float, np.ndarray, np.ndarray]:
        """(τ, I₁, I₂) of the pending interval extended by ``extra`` at the last attitude."""
        tau = self._tau
        i1, i2 = self.pending_integrals()
        if extra > 0.0:
            r = np.array(self.row)
            i2 = i2 + i1 * extra + r * (0.5 * extra * extra)
            i1 = i1 + r * extra
            tau += extra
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
         pxx, pxy, pxz, pyy, pyz, pzz) = self._c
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

    def velocity_var(self, extra: float = 0.0) -> float:
        """Var(v) now (or ``extra`` seconds ahead), without propagating (plain floats)."""
        (_, _, pvv, _, _, _, pvx, pvy, pvz,
         pxx, pxy, pxz, pyy, pyz, pzz) = self._c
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
        (_, _, _, _, _, _, _, _, _, pxx, pxy, pxz, pyy, pyz, pzz) = self._c
        return (x * (pxx * x + pxy * y + pxz * z) + y * (pxy * x + pyy * y + pyz * z)
                + z * (pxz * x + pyz * y + pzz * z))

    def var(self, index: int) -> float:
        """Var of one state now."""
        if index == H_:
            return self.height_var()
        if index == V_:
            return self.velocity_var()
        return float(self.covariance()[index, index])

    def covariance(self) -> np.ndarray:
        """The full covariance now (propagated without flushing)."""
        tau = self._tau
        if tau <= 0.0:
            return self.p.copy()
        i1, i2 = self.pending_integrals()
        f = transition(tau, self.noise.gnss_tau, integrals=(i1, i2))
        q = process_noise_batch(np.array([tau]), [self.noise], (i1 / tau)[None, :])[0]
        return f @ self.p @ f.T + q

    def state(self) -> np.ndarray:
        """The mean now, as an array in the order of :data:`STATE_NAMES`."""
        x = self.x.copy()
        x[H_], x[V_] = self.h, self.v
        x[BX_], x[BY_], x[BZ_] = self.bx, self.by, self.bz
        tau = self._tau
        if tau > 0.0:
            x[D_] += x[DD_] * tau
            x[W_] += x[WD_] * tau
            x[GE_] *= math.exp(-tau / self.noise.gnss_tau)
        return x

    def mean(self, index: int) -> float:
        """One state's mean as of the last flush (h, v, the bias: now)."""
        if index == H_:
            return self.h
        if index == V_:
            return self.v
        if index == BX_:
            return self.bx
        if index == BY_:
            return self.by
        if index == BZ_:
            return self.bz
        return float(self.x[index])

    # ---------------------------------------------------------------- measurements
    def innovate(self, hvec: np.ndarray, predicted: float, z: float, r: float) -> Innovation:
        """Flush, then evaluate z against the prediction ``predicted`` (= h(x̂)) with
        Jacobian row ``hvec``: ν = z − predicted, S = H P Hᵀ + r. Nothing changes yet."""
        self.flush()
        ph = self.p @ hvec
        s = float(hvec @ ph) + r
        return Innovation(z - predicted, s, r, hvec, ph)

    def fuse(self, inn: Innovation, consider: tuple[int, ...] = ()) -> bool:
        """Apply an innovation (Joseph form, then symmetry). False — and nothing changed —
        when its variance is not positive and finite.

        ``consider``: states whose uncertainty counts (it is in S) but that this update
        does not move — the Schmidt-Kalman "consider" filter: their gain is set to zero,
        and the Joseph form keeps the covariance right for that sub-optimal gain."""
        s = inn.s
        if not (s > 0.0 and math.isfinite(s) and math.isfinite(inn.nu)):
            return False
        self.flush()
        k = inn.ph / s
        for i in consider:
            k[i] = 0.0
        self._sync_in()
        self.x += k * inn.nu
        self._sync_out()
        a = _EYE - np.outer(k, inn.hvec)
        p = a @ self.p @ a.T + inn.r * np.outer(k, k)
        self.p = 0.5 * (p + p.T)
        self._cache()
        return True

    def _sync_in(self) -> None:
        x = self.x
        x[H_], x[V_] = self.h, self.v
        x[BX_], x[BY_], x[BZ_] = self.bx, self.by, self.bz

    def _sync_out(self) -> None:
        x = self.x
        self.h, self.v = float(x[H_]), float(x[V_])
        self.bx, self.by, self.bz = float(x[BX_]), float(x[BY_]), float(x[BZ_])

    # ---------------------------------------------------------------- control hooks
    def add_variance(self, index: int, var: float) -> None:
        """Inject extra uncertainty on one state."""
        self.flush()
        self.p[index, index] += var
        self._cache()

    def add_covariance(self, q: np.ndarray) -> None:
        """Inject extra process noise (a gap bridged with an unknown acceleration)."""
        self.flush()
        p = self.p + q
        self.p = 0.5 * (p + p.T)
        self._cache()

    def reset_state(self, index: int, value: float, var: float) -> None:
        """Re-initialise one state: new mean and variance, no correlation with the rest."""
        self.flush()
        self._sync_in()
        self.x[index] = value
        self._sync_out()
        self.p[index, :] = 0.0
        self.p[:, index] = 0.0
        self.p[index, index] = var
        self._cache()
