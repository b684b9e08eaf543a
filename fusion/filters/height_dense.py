"""The reference form of the default height filter: the model of
:mod:`fusion.filters.height` written with dense matrices, for the tests.

Every state is carried from the start; the covariance is propagated as
``P ← Φ P Φᵀ + Q`` with the full Φ(τ) and Q(τ) of :func:`~fusion.filters.height.transition`
and :func:`~fusion.filters.height.process_noise_batch`; an update is the textbook Joseph form
``P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ`` with the dense row, then symmetry is forced. It is
slow on purpose — nothing clever — and :class:`~fusion.filters.height.HeightFilter` (sparse
rows, block-sparse Φ, lazy states, the Joseph form in O(n²)) must agree with it to 1e-9;
both are checked against ``filterpy.kalman.KalmanFilter`` stepped sample by sample.
"""

from __future__ import annotations

import math

import numpy as np

from fusion.filters.height import (
    BZ_,
    D_,
    DD_,
    GE_,
    H_,
    L_,
    N_STATES,
    W_,
    WD_,
    Block,
    FloatArray,
    HeightNoise,
    Innovation,
    MeanPath,
    Row,
    block_of,
    checked_s,
    propagate_full,
)


class DenseHeightFilter(MeanPath):
    """The same interface as :class:`~fusion.filters.height.HeightFilter`, dense."""

    __slots__ = ("_blk", "p", "x")

    def __init__(self, noise: HeightNoise, x0: FloatArray | list[float] | None = None,
                 p0_diag: FloatArray | list[float] | None = None,
                 inactive: tuple[int, ...] = ()) -> None:
        super().__init__(noise)
        self.x = np.zeros(N_STATES) if x0 is None else np.array(x0, dtype=float)
        d = np.full(N_STATES, 1.0) if p0_diag is None else np.array(p0_diag, dtype=float)
        self.p = np.diag(d)
        self._blk: Block | None = None
        self._load_fast(self.x)

    def block(self) -> Block:
        if self._blk is None:
            self._blk = block_of(self.p)
        return self._blk

    def latched_cov(self) -> tuple[float, float, float, float, float, float] | None:
        if not self.latched:
            return None
        c = self.p[:5, L_].tolist()
        return (c[0], c[1], c[2], c[3], c[4], float(self.p[L_, L_]))

    def latch_height(self) -> None:
        self.flush()
        self._store_fast(self.x)
        self.x[L_] = self.x[H_]
        self.p[L_, :] = self.p[H_, :]
        self.p[:, L_] = self.p[:, H_]
        self.p[L_, L_] = self.p[H_, H_]
        self.latched = True
        self._blk = None

    def set_noise(self, noise: HeightNoise) -> None:
        self.flush()
        self.noise = noise

    def flush(self) -> None:
        if self._tau <= 0.0:
            return
        tau, i1, i2 = self._take_pending()
        self._store_fast(self.x)
        x = self.x
        x[D_] += x[DD_] * tau
        x[W_] += x[WD_] * tau
        x[GE_] *= math.exp(-tau / self.noise.gnss_tau)
        p = propagate_full(self.p, self.noise, tau, np.array(i1), np.array(i2))
        self.p = 0.5 * (p + p.T)
        self._blk = None

    def covariance(self) -> FloatArray:
        tau = self._tau
        if tau <= 0.0:
            return self.p.copy()
        i1, i2 = self.pending_integrals()
        return propagate_full(self.p, self.noise, tau, i1, i2)

    def state(self) -> FloatArray:
        return self._now(self.x.copy())

    def mean(self, index: int) -> float:
        return float(self.state()[index]) if index <= BZ_ else float(self.x[index])

    def innovate(self, row: Row, predicted: float, z: float, r: float) -> Innovation:
        self.flush()
        h = row.dense()
        ph = self.p @ h
        return Innovation(z - predicted, checked_s(float(h @ ph) + r, r), r, row, ph)

    def fuse(self, inn: Innovation, consider: tuple[int, ...] = ()) -> bool:
        s = inn.s
        if not (s > 0.0 and math.isfinite(s) and math.isfinite(inn.nu)):
            return False
        self.flush()
        k = inn.g / s
        for i in consider:
            k[i] = 0.0
        self._store_fast(self.x)
        self.x = self.x + k * inn.nu
        self._load_fast(self.x)
        a = np.eye(N_STATES) - np.outer(k, inn.row.dense())
        p = a @ self.p @ a.T + inn.r * np.outer(k, k)
        self.p = 0.5 * (p + p.T)
        self._blk = None
        return True

    def add_variance(self, index: int, var: float) -> None:
        self.flush()
        self.p[index, index] += var
        self._blk = None

    def add_covariance(self, q: FloatArray) -> None:
        self.flush()
        p = self.p + q
        self.p = 0.5 * (p + p.T)
        self._blk = None

    def clamp_mean(self, index: int, bound: float) -> bool:
        m = float(self.x[index])
        if -bound <= m <= bound:
            return False
        self._store_fast(self.x)
        self.x[index] = math.copysign(bound, m)
        self._load_fast(self.x)
        return True

    def reset_state(self, index: int, value: float, var: float) -> None:
        self.flush()
        self._store_fast(self.x)
        self.x[index] = value
        self._load_fast(self.x)
        self.p[index, :] = 0.0
        self.p[:, index] = 0.0
        self.p[index, index] = var
        self._blk = None
