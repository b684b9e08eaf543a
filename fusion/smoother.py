"""Rauch–Tung–Striebel smoothing for offline replay (``replay --smooth``).

The forward filter propagates its covariance only at measurement epochs (see
:mod:`fusion.filters.height`). Between two epochs j and j+1 no measurement is fused, so:

* at the epochs, the textbook RTS recursion (Rauch, Tung, Striebel 1965)::

      C_j   = P_j⁺ Φ_jᵀ (P_{j+1}⁻)⁻¹
      x_jˢ  = x_j⁺ + C_j (x_{j+1}ˢ − x_{j+1}⁻)
      P_jˢ  = P_j⁺ + C_j (P_{j+1}ˢ − P_{j+1}⁻) C_jᵀ

* at a sample s inside interval j, τ after epoch j, the same step taken from epoch j+1
  straight back to s (exact, because nothing is fused in between): with the filtered
  ``x_s`` and ``P_s = Φ(τ) P_j⁺ Φ(τ)ᵀ + Q(τ)``, ``C_s = P_s Φ(τ_j − τ)ᵀ (P_{j+1}⁻)⁻¹``.

:func:`rts_reference` is the per-step textbook form the tests compare against filterpy's
``rts_smoother`` and against :func:`smooth_track`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fusion.filters.height import HeightFilter, HeightNoise


class EpochRecorder:
    """Records what the smoother needs while the forward filter runs."""

    def __init__(self) -> None:
        self.post_x: list[list[float]] = []
        self.post_p: list[list[float]] = []
        self.noise: list[HeightNoise] = []
        self.prior_x: list[list[float]] = []
        self.prior_p: list[list[float]] = []
        self.tau: list[float] = []
        self.open = True  # the posterior of the current epoch is still to be taken
        self.sample_epoch: list[int] = []
        self.sample_tau: list[float] = []
        # samples taken at an epoch after its update(s): (sample index, h, v) as recorded
        self.sample_post: list[tuple[int, float, float]] = []

    def posterior(self, flt: HeightFilter) -> None:
        """Called before the first prediction after an epoch: its posterior is final."""
        self.post_x.append([flt.h, flt.v, flt.ba, flt.bb])
        self.post_p.append(list(flt.p))
        self.noise.append(flt.noise)
        self.open = False

    def prior(self, flt: HeightFilter, tau: float) -> None:
        """Called right after the covariance was propagated over ``tau`` (a new epoch)."""
        if self.open:  # no prediction since the last epoch: nothing to smooth over
            return
        self.prior_x.append([flt.h, flt.v, flt.ba, flt.bb])
        self.prior_p.append(list(flt.p))
        self.tau.append(tau)
        self.open = True

    def injected(self, index: int, var: float) -> None:
        """Called after ``flt.add_variance(index, var)`` between :meth:`prior` and the
        epoch's update: the injection is part of that epoch's prior."""
        if self.open and self.prior_p:
            self.prior_p[-1][5 * index] += var

    def sample(self, flt: HeightFilter) -> None:
        """Called once per IMU sample, after its prediction (and after any update fused at
        that sample: then the sample sits at the epoch that just closed, and its smoothed
        value is that epoch's, whatever the filter's mean was moved to by the update)."""
        if self.open:  # the interval was closed at this sample (prior taken since predict)
            self.sample_post.append((len(self.sample_epoch), flt.h, flt.v))
            self.sample_epoch.append(len(self.post_x) - 1)
            self.sample_tau.append(self.tau[-1])
            return
        self.sample_epoch.append(len(self.post_x) - 1)
        self.sample_tau.append(flt._tau)


def _phi_batch(tau: np.ndarray, baro_tau: np.ndarray) -> np.ndarray:
    n = tau.shape[0]
    f = np.zeros((n, 4, 4))
    f[:, 0, 0] = f[:, 1, 1] = f[:, 2, 2] = 1.0
    f[:, 0, 1] = tau
    f[:, 0, 2] = -0.5 * tau * tau
    f[:, 1, 2] = -tau
    f[:, 3, 3] = np.exp(-tau / baro_tau)
    return f


def _q_batch(
    tau: np.ndarray, qa: np.ndarray, qb: np.ndarray, qp: np.ndarray, baro_tau: np.ndarray
) -> np.ndarray:
    t2 = tau * tau
    t3 = t2 * tau
    q = np.zeros((tau.shape[0], 4, 4))
    q[:, 0, 0] = qa * t3 / 3 + qb * t3 * t2 / 20
    q[:, 0, 1] = q[:, 1, 0] = qa * t2 / 2 + qb * t2 * t2 / 8
    q[:, 1, 1] = qa * tau + qb * t3 / 3
    q[:, 0, 2] = q[:, 2, 0] = -qb * t3 / 6
    q[:, 1, 2] = q[:, 2, 1] = -qb * t2 / 2
    q[:, 2, 2] = qb * tau
    phi = np.exp(-tau / baro_tau)
    with np.errstate(invalid="ignore"):
        gm = qp * 0.5 * baro_tau * (1 - phi * phi)
    q[:, 3, 3] = np.where(np.isinf(baro_tau), qp * tau, gm)
    return q


def smooth_track(rec: EpochRecorder, flt: HeightFilter) -> dict[str, np.ndarray]:
    """Smoothed height, speed and height σ at every recorded IMU sample."""
    m = len(rec.prior_x)  # completed intervals
    post_x = np.array(rec.post_x[:m], dtype=float).reshape(m, 4)
    post_p = np.array(rec.post_p[:m], dtype=float).reshape(m, 4, 4)
    prior_x = np.array(rec.prior_x, dtype=float).reshape(m, 4)
    prior_p = np.array(rec.prior_p, dtype=float).reshape(m, 4, 4)
    tau = np.array(rec.tau, dtype=float)
    noise = rec.noise[:m]
    qa = np.array([n.q_accel for n in noise])
    qb = np.array([n.q_bias for n in noise])
    sp = np.array([n.q_baro for n in noise])
    btau = np.array([n.baro_bias_tau for n in noise])
    phis = _phi_batch(tau, btau)
    prior_inv = np.linalg.inv(prior_p)
    # backward pass over epochs; at the last epoch filtered = smoothed. When the filter has
    # just been flushed (Estimator.smooth() does) its state *is* that epoch's posterior,
    # including any update fused after the last prior was taken.
    xs = np.empty((m + 1, 4))
    ps = np.empty((m + 1, 4, 4))
    if m and flt._tau <= 0.0:
        xs[m] = [flt.h, flt.v, flt.ba, flt.bb]
        ps[m] = np.array(flt.p, dtype=float).reshape(4, 4)
    else:
        xs[m] = prior_x[m - 1] if m else np.zeros(4)
        ps[m] = prior_p[m - 1] if m else np.eye(4)
    for j in range(m - 1, -1, -1):
        c = post_p[j] @ phis[j].T @ prior_inv[j]
        xs[j] = post_x[j] + c @ (xs[j + 1] - prior_x[j])
        ps[j] = post_p[j] + c @ (ps[j + 1] - prior_p[j]) @ c.T
    # per-sample correction from the next epoch
    ep = np.array(rec.sample_epoch, dtype=np.int64)
    ts = np.array(rec.sample_tau, dtype=float)
    n = ep.shape[0]
    out_h = np.empty(n)
    out_v = np.empty(n)
    out_s = np.empty(n)
    # samples with ep >= m lie after the last completed interval: filtered values stand
    inside = ep < m
    idx = np.nonzero(inside)[0]
    if idx.size:
        j = ep[idx]
        tau_s = ts[idx]
        p_s = np.einsum(
            "nij,njk,nlk->nil", _phi_batch(tau_s, btau[j]), post_p[j], _phi_batch(tau_s, btau[j])
        ) + _q_batch(tau_s, qa[j], qb[j], sp[j], btau[j])
        phi_rest = _phi_batch(tau[j] - tau_s, btau[j])
        c_s = np.einsum("nij,nkj,nkl->nil", p_s, phi_rest, prior_inv[j])
        dx = xs[j + 1] - prior_x[j]
        dp = ps[j + 1] - prior_p[j]
        corr = np.einsum("nij,nj->ni", c_s, dx)
        p_sm = p_s + np.einsum("nij,njk,nlk->nil", c_s, dp, c_s)
        # a sample at the very end of its interval is at the epoch: its smoothed state is
        # the epoch's (exactly, also when variance was injected into the epoch's prior)
        end = tau_s >= tau[j]
        corr[end] = dx[end]
        p_sm[end] = ps[j[end] + 1]
        out_h[idx] = corr[:, 0]
        out_v[idx] = corr[:, 1]
        out_s[idx] = np.sqrt(np.maximum(p_sm[:, 0, 0], 0.0))
    rest = np.nonzero(~inside)[0]
    out_h[rest] = 0.0
    out_v[rest] = 0.0
    out_s[rest] = math.sqrt(max(flt.height_var(), 0.0))
    # samples recorded after an update at their epoch: smoothed = the epoch's smoothed state
    if rec.sample_post:
        post = np.array(rec.sample_post, dtype=float).reshape(-1, 3)
        i = post[:, 0].astype(np.int64)
        e = ep[i] + 1  # always <= m: the epoch's prior was taken
        out_h[i] = xs[e, 0] - post[:, 1]
        out_v[i] = xs[e, 1] - post[:, 2]
        out_s[i] = np.sqrt(np.maximum(ps[e, 0, 0], 0.0))
    return {"corr_h": out_h, "corr_v": out_v, "height_std": out_s}


def rts_reference(
    post_x: np.ndarray,
    post_p: np.ndarray,
    prior_x: np.ndarray,
    prior_p: np.ndarray,
    fs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Textbook per-step RTS: ``post_*[k]`` after step k's update, ``prior_*[k]`` the
    prediction into step k (index 0 unused), ``fs[k]`` the transition into step k."""
    n = post_x.shape[0]
    xs = post_x.copy()
    ps = post_p.copy()
    for k in range(n - 2, -1, -1):
        c = post_p[k] @ fs[k + 1].T @ np.linalg.inv(prior_p[k + 1])
        xs[k] = post_x[k] + c @ (xs[k + 1] - prior_x[k + 1])
        ps[k] = post_p[k] + c @ (ps[k + 1] - prior_p[k + 1]) @ c.T
    return xs, ps
