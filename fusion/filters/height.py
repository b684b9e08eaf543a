"""The default height filter: 4 states, exact discretisation, lazy covariance.

State ``x = [h, v, b_a, b_p]`` — height (m, up), vertical speed (m/s, up), vertical
accelerometer bias (m/s²) and barometer bias (m). Continuous model, input a = measured
vertical (kinematic) acceleration::

    ḣ   = v
    v̇   = a − b_a + w_a          w_a: white, PSD q_a  (accelerometer noise, vibration)
    ḃ_a = w_b                    w_b: white, PSD q_b  (bias instability: random walk)
    ḃ_p = −b_p/T + w_p           w_p: white, PSD q_p  (baro drift: Gauss-Markov with
                                 time constant T, or a random walk when T = ∞, the default)

Exact discretisation over τ (Van Loan, done in closed form)::

    Φ(τ) = [[1, τ, −τ²/2, 0], [0, 1, −τ, 0], [0, 0, 1, 0], [0, 0, 0, φ]],  φ = e^{−τ/T}
    B(τ) = [τ²/2, τ, 0, 0]ᵀ
    Q(τ) = q_a·[[τ³/3, τ²/2], [τ²/2, τ]] ⊕ (on h, v)
           q_b·[[τ⁵/20, τ⁴/8, −τ³/6], [τ⁴/8, τ³/3, −τ²/2], [−τ³/6, −τ²/2, τ]] (on h, v, b_a)
           ⊕ q_p·T/2·(1 − φ²)  (on b_p; q_p·τ when T = ∞)

Because the discretisation is exact, Φ(τ₁+τ₂) = Φ(τ₂)Φ(τ₁) and
Q(τ₁+τ₂) = Φ(τ₂)Q(τ₁)Φ(τ₂)ᵀ + Q(τ₂): propagating the covariance once over many IMU
intervals equals propagating it at every sample (as ``filterpy`` does). The fast path
therefore moves only the mean at the IMU rate (a few float operations) and propagates the
covariance when a measurement arrives; the height variance between measurements is a closed
form polynomial in τ. Noise parameters may change only at those propagation points.

Measurements are scalar: ``z = H·x + n``, ``n ~ N(0, r)``, with any 4-vector H (barometer
``[1, −Δ, 0, 1]`` for a sample Δ seconds old, zero velocity ``[0, 1, 0, 0]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(slots=True, frozen=True)
class HeightNoise:
    """Process noise of :class:`HeightFilter` (continuous-time spectral densities)."""

    q_accel: float  # m²/s³: (per-sample accel σ)² × IMU interval
    q_bias: float  # m²/s⁵: (bias instability)² per second
    q_baro: float  # m²/s: PSD of the baro drift
    baro_bias_tau: float = math.inf  # s, its correlation time (∞: random walk)

    def baro_var(self, tau: float, phi: float) -> float:
        """Q₃₃(τ), with φ = e^{−τ/T}."""
        if math.isinf(self.baro_bias_tau):
            return self.q_baro * tau
        return self.q_baro * 0.5 * self.baro_bias_tau * (1.0 - phi * phi)


def transition(tau: float, baro_tau: float) -> np.ndarray:
    """Φ(τ) as a matrix (reference form)."""
    phi = math.exp(-tau / baro_tau)
    return np.array(
        [
            [1.0, tau, -0.5 * tau * tau, 0.0],
            [0.0, 1.0, -tau, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, phi],
        ]
    )


def control_matrix(tau: float) -> np.ndarray:
    """B(τ) for the acceleration input (reference form)."""
    return np.array([[0.5 * tau * tau], [tau], [0.0], [0.0]])


def process_noise(tau: float, noise: HeightNoise) -> np.ndarray:
    """Q(τ), the exact discrete process noise (reference form)."""
    qa, qb = noise.q_accel, noise.q_bias
    t2, t3 = tau * tau, tau * tau * tau
    t4, t5 = t3 * tau, t3 * t2
    phi = math.exp(-tau / noise.baro_bias_tau)
    q = np.zeros((4, 4))
    q[0, 0] = qa * t3 / 3.0 + qb * t5 / 20.0
    q[0, 1] = q[1, 0] = qa * t2 / 2.0 + qb * t4 / 8.0
    q[1, 1] = qa * tau + qb * t3 / 3.0
    q[0, 2] = q[2, 0] = -qb * t3 / 6.0
    q[1, 2] = q[2, 1] = -qb * t2 / 2.0
    q[2, 2] = qb * tau
    q[3, 3] = noise.baro_var(tau, phi)
    return q


class HeightFilter:
    """Fast 4-state height filter (plain floats). See the module docstring for the model.

    ``predict(dt, a)`` moves the mean only; the covariance is propagated lazily over the
    accumulated interval by :meth:`flush`, which :meth:`update` calls first.
    """

    __slots__ = (
        "_ba_prior_var",
        "_tau",
        "ba",
        "bb",
        "h",
        "noise",
        "p",
        "v",
    )

    def __init__(
        self,
        noise: HeightNoise,
        x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        p0_diag: tuple[float, float, float, float] = (0.25, 0.09, 0.25, 0.04),
    ) -> None:
        self.noise = noise
        self.h, self.v, self.ba, self.bb = (float(v) for v in x0)
        self.p = [0.0] * 16  # row-major 4x4 covariance at the last flush
        for i, d in enumerate(p0_diag):
            self.p[5 * i] = float(d)
        self._tau = 0.0  # time accumulated since the covariance was last propagated
        self._ba_prior_var = float(p0_diag[2])

    # ---------------------------------------------------------------- mean (hot path)
    def predict(self, dt: float, accel_up: float) -> None:
        """Advance the mean by dt with measured vertical acceleration ``accel_up``."""
        acc = accel_up - self.ba
        self.h += (self.v + 0.5 * acc * dt) * dt
        self.v += acc * dt
        self._tau += dt

    # ---------------------------------------------------------------- covariance
    def set_noise(self, noise: HeightNoise) -> None:
        """Change the process noise from now on (flushes the interval so far first)."""
        self.flush()
        self.noise = noise

    def flush(self) -> None:
        """Propagate the covariance (and the baro-bias mean) over the pending interval."""
        tau = self._tau
        if tau <= 0.0:
            return
        self._tau = 0.0
        n = self.noise
        qa, qb = n.q_accel, n.q_bias
        phi = math.exp(-tau / n.baro_bias_tau)
        self.bb *= phi
        p = self.p
        t2 = tau * tau
        t3 = t2 * tau
        h2 = -0.5 * t2
        # A = Φ P (rows), with Φ = [[1, τ, −τ²/2, 0], [0, 1, −τ, 0], [0,0,1,0], [0,0,0,φ]]
        a0 = [p[0] + tau * p[4] + h2 * p[8], p[1] + tau * p[5] + h2 * p[9],
              p[2] + tau * p[6] + h2 * p[10], p[3] + tau * p[7] + h2 * p[11]]
        a1 = [p[4] - tau * p[8], p[5] - tau * p[9], p[6] - tau * p[10], p[7] - tau * p[11]]
        a2 = [p[8], p[9], p[10], p[11]]
        a3 = [phi * p[12], phi * p[13], phi * p[14], phi * p[15]]
        # P' = A Φᵀ + Q (symmetric: compute the upper triangle)
        p00 = a0[0] + tau * a0[1] + h2 * a0[2] + qa * t3 / 3.0 + qb * t3 * t2 / 20.0
        p01 = a0[1] - tau * a0[2] + qa * t2 / 2.0 + qb * t2 * t2 / 8.0
        p02 = a0[2] - qb * t3 / 6.0
        p03 = phi * a0[3]
        p11 = a1[1] - tau * a1[2] + qa * tau + qb * t3 / 3.0
        p12 = a1[2] - qb * t2 / 2.0
        p13 = phi * a1[3]
        p22 = a2[2] + qb * tau
        p23 = phi * a2[3]
        p33 = phi * a3[3] + n.baro_var(tau, phi)
        self.p = [p00, p01, p02, p03,
                  p01, p11, p12, p13,
                  p02, p12, p22, p23,
                  p03, p13, p23, p33]

    def height_var(self) -> float:
        """Var(h) now, without propagating (closed form in the pending τ)."""
        tau = self._tau
        p = self.p
        if tau <= 0.0:
            return p[0]
        n = self.noise
        t2 = tau * tau
        return (
            p[0] + 2.0 * tau * p[1] - t2 * p[2] + t2 * p[5] - t2 * tau * p[6]
            + 0.25 * t2 * t2 * p[10]
            + n.q_accel * t2 * tau / 3.0 + n.q_bias * t2 * t2 * tau / 20.0
        )

    def velocity_var(self) -> float:
        """Var(v) now, without propagating."""
        tau = self._tau
        p = self.p
        if tau <= 0.0:
            return p[5]
        n = self.noise
        return (p[5] - 2.0 * tau * p[6] + tau * tau * p[10]
                + n.q_accel * tau + n.q_bias * tau**3 / 3.0)

    def covariance(self) -> np.ndarray:
        """The full covariance now, as a 4x4 array (propagated without flushing)."""
        p = np.array(self.p).reshape(4, 4)
        tau = self._tau
        if tau <= 0.0:
            return p
        f = transition(tau, self.noise.baro_bias_tau)
        return f @ p @ f.T + process_noise(tau, self.noise)

    def state(self) -> np.ndarray:
        """The mean now, as an array [h, v, b_a, b_p]."""
        phi = math.exp(-self._tau / self.noise.baro_bias_tau) if self._tau > 0 else 1.0
        return np.array([self.h, self.v, self.ba, self.bb * phi])

    # ---------------------------------------------------------------- measurements
    def _ph(self, hvec: tuple[float, float, float, float]) -> list[float]:
        """P Hᵀ (the covariance flushed)."""
        self.flush()
        p = self.p
        h0, h1, h2, h3 = hvec
        return [
            p[4 * i] * h0 + p[4 * i + 1] * h1 + p[4 * i + 2] * h2 + p[4 * i + 3] * h3
            for i in range(4)
        ]

    def _predicted(self, hvec: tuple[float, float, float, float]) -> float:
        return hvec[0] * self.h + hvec[1] * self.v + hvec[2] * self.ba + hvec[3] * self.bb

    def innovation(self, hvec: tuple[float, float, float, float], z: float) -> tuple[float, float]:
        """(ν, S − r): innovation and predicted measurement variance without r. Flushes."""
        ph = self._ph(hvec)
        hph = hvec[0] * ph[0] + hvec[1] * ph[1] + hvec[2] * ph[2] + hvec[3] * ph[3]
        return z - self._predicted(hvec), hph

    def update(self, hvec: tuple[float, float, float, float], z: float, r: float) -> float:
        """Scalar Kalman update, ``P ← P − (P Hᵀ)(P Hᵀ)ᵀ / S``; returns ν."""
        ph = self._ph(hvec)
        s = hvec[0] * ph[0] + hvec[1] * ph[1] + hvec[2] * ph[2] + hvec[3] * ph[3] + r
        nu = z - self._predicted(hvec)
        k = [v / s for v in ph]
        self.h += k[0] * nu
        self.v += k[1] * nu
        self.ba += k[2] * nu
        self.bb += k[3] * nu
        p = self.p
        self.p = [p[4 * i + j] - k[i] * ph[j] for i in range(4) for j in range(4)]
        return nu

    # ---------------------------------------------------------------- control hooks
    def add_variance(self, index: int, var: float) -> None:
        """Inject extra uncertainty on one state (resets, tilt-dependent bias changes)."""
        self.flush()
        self.p[5 * index] += var


def height_matrices(tau: float, noise: HeightNoise) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, B, Q) for one step of τ: the reference form run through filterpy in the tests."""
    return transition(tau, noise.baro_bias_tau), control_matrix(tau), process_noise(tau, noise)
