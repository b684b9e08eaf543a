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

A change the estimator makes to the state between an epoch's prior and its update (variance
injected, a state re-initialised after a gap) belongs to that epoch's prior: the recorder
takes the prior again (:meth:`EpochRecorder.modified`).

:func:`rts_reference` is the per-step textbook form the tests compare against filterpy's
``rts_smoother`` and against :func:`smooth_track`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fusion.filters.height import (
    H_,
    L_,
    N_STATES,
    V_,
    noise_arrays,
    process_noise_batch,
    transition_batch,
)

if TYPE_CHECKING:
    from fusion.filters.height import HeightFilter, HeightNoise


class EpochRecorder:
    """Records what the smoother needs while the forward filter runs."""

    def __init__(self) -> None:
        self.post_x: list[np.ndarray] = []
        self.post_p: list[np.ndarray] = []
        self.noise: list[HeightNoise] = []
        self.prior_x: list[np.ndarray] = []
        self.prior_p: list[np.ndarray] = []
        self.tau: list[float] = []
        self.i1: list[np.ndarray] = []  # the attitude integrals of each interval
        self.i2: list[np.ndarray] = []
        self.open = True  # the posterior of the current epoch is still to be taken
        self.updated = False  # a measurement was fused at the current epoch
        self.sample_epoch: list[int] = []
        self.sample_tau: list[float] = []
        self.sample_i1: list[np.ndarray] = []
        self.sample_i2: list[np.ndarray] = []
        # samples taken at an epoch after its update(s): (sample index, h, v) as recorded
        self.sample_post: list[tuple[int, float, float]] = []

    def posterior(self, flt: HeightFilter) -> None:
        """Called before the first prediction after an epoch: its posterior is final."""
        self.post_x.append(flt.state())
        self.post_p.append(flt.p.copy())
        self.noise.append(flt.noise)
        self.open = False

    def prior(self, flt: HeightFilter, tau: float,
              integrals: tuple[np.ndarray, np.ndarray]) -> None:
        """Called right after the covariance was propagated over ``tau`` (a new epoch),
        with the interval's attitude integrals (taken before the propagation)."""
        if self.open:  # no prediction since the last epoch: nothing to smooth over
            return
        self.prior_x.append(flt.state())
        self.prior_p.append(flt.p.copy())
        self.tau.append(tau)
        self.i1.append(integrals[0])
        self.i2.append(integrals[1])
        self.open = True
        self.updated = False

    def fused(self) -> None:
        """Called after every measurement fused."""
        self.updated = True

    def modified(self, flt: HeightFilter) -> None:
        """Called after the estimator changed the flushed state outside an update
        (injected variance, a re-initialised state). Between :meth:`prior` and the epoch's
        update the change is part of that epoch's prior; after an update at the epoch it is
        part of the epoch's posterior, which :meth:`posterior` takes as it is then (taking
        the prior again there would put the update's result in place of the prior, and the
        backward pass would lose what that update said)."""
        if self.open and self.prior_p and not self.updated:
            self.prior_x[-1] = flt.state()
            self.prior_p[-1] = flt.p.copy()

    def sample(self, flt: HeightFilter) -> None:
        """Called once per IMU sample, after its prediction (and after any update fused at
        that sample: then the sample sits at the epoch that just closed, and its smoothed
        value is that epoch's, whatever the filter's mean was moved to by the update)."""
        if self.open:  # the interval was closed at this sample (prior taken since predict)
            self.sample_post.append((len(self.sample_epoch), flt.h, flt.v))
            self.sample_epoch.append(len(self.post_x) - 1)
            self.sample_tau.append(self.tau[-1])
            self.sample_i1.append(self.i1[-1])
            self.sample_i2.append(self.i2[-1])
            return
        i1, i2 = flt.pending_integrals()
        self.sample_epoch.append(len(self.post_x) - 1)
        self.sample_tau.append(flt.pending)
        self.sample_i1.append(i1)
        self.sample_i2.append(i2)


_SMOOTHED = np.array([i for i in range(N_STATES) if i != L_], dtype=np.intp)
"""The states the backward pass runs over: all but the datum state l, a copy of h taken
at one instant (:meth:`~fusion.filters.height.HeightFilter.latch_height`) that adds no
information — the other states' smoothed values are the same with or without it, and
its own is its last filtered value (it has no dynamics) — while its perfect correlation
with h at the latch would make that epoch's prior covariance singular."""


def _vec(a: np.ndarray) -> np.ndarray:
    """State vectors (…, N) restricted to :data:`_SMOOTHED`."""
    return a[..., _SMOOTHED]


def _mat(a: np.ndarray) -> np.ndarray:
    """State matrices (…, N, N) restricted to :data:`_SMOOTHED`."""
    return a[..., _SMOOTHED[:, None], _SMOOTHED]


def smooth_track(rec: EpochRecorder, flt: HeightFilter) -> dict[str, np.ndarray]:
    """Smoothed height, speed and height σ at every recorded IMU sample."""
    n_s = len(_SMOOTHED)
    m = len(rec.prior_x)  # completed intervals
    post_x = _vec(np.array(rec.post_x[:m], dtype=float).reshape(m, N_STATES))
    post_p = _mat(np.array(rec.post_p[:m], dtype=float).reshape(m, N_STATES, N_STATES))
    prior_x = _vec(np.array(rec.prior_x, dtype=float).reshape(m, N_STATES))
    prior_p = _mat(np.array(rec.prior_p, dtype=float).reshape(m, N_STATES, N_STATES))
    tau = np.array(rec.tau, dtype=float)
    i1 = np.array(rec.i1, dtype=float).reshape(m, 3)
    i2 = np.array(rec.i2, dtype=float).reshape(m, 3)
    na = noise_arrays(rec.noise[:m])
    phis = _mat(transition_batch(tau, na["gnss_tau"], i1, i2))
    try:
        prior_inv = np.linalg.inv(prior_p)
    except np.linalg.LinAlgError:  # a state never excited (no noise, no prior)
        prior_inv = np.linalg.pinv(prior_p, hermitian=True)
    # backward pass over epochs; at the last epoch filtered = smoothed. When the filter has
    # just been flushed (Estimator.smooth() does) its state *is* that epoch's posterior,
    # including any update fused after the last prior was taken.
    xs = np.empty((m + 1, n_s))
    ps = np.empty((m + 1, n_s, n_s))
    if m and flt.pending <= 0.0:
        xs[m] = _vec(flt.state())
        ps[m] = _mat(flt.p)
    else:
        xs[m] = prior_x[m - 1] if m else np.zeros(n_s)
        ps[m] = prior_p[m - 1] if m else np.eye(n_s)
    for j in range(m - 1, -1, -1):
        c = post_p[j] @ phis[j].T @ prior_inv[j]
        xs[j] = post_x[j] + c @ (xs[j + 1] - prior_x[j])
        ps[j] = post_p[j] + c @ (ps[j + 1] - prior_p[j]) @ c.T
    # per-sample correction from the next epoch
    ep = np.array(rec.sample_epoch, dtype=np.int64)
    ts = np.array(rec.sample_tau, dtype=float)
    si1 = np.array(rec.sample_i1, dtype=float).reshape(-1, 3)
    si2 = np.array(rec.sample_i2, dtype=float).reshape(-1, 3)
    n = ep.shape[0]
    out_h = np.empty(n)
    out_v = np.empty(n)
    out_s = np.empty(n)
    # samples with ep >= m lie after the last completed interval: filtered values stand
    inside = ep < m
    idx = np.nonzero(inside)[0]
    if idx.size:
        je = ep[idx]
        tau_s = ts[idx]
        a1, a2 = si1[idx], si2[idx]
        nj = {k: v[je] for k, v in na.items()}
        f_s = _mat(transition_batch(tau_s, nj["gnss_tau"], a1, a2))
        safe = np.where(tau_s > 0.0, tau_s, 1.0)[:, None]
        p_s = np.einsum("nij,njk,nlk->nil", f_s, post_p[je], f_s) \
            + _mat(process_noise_batch(tau_s, nj, a1 / safe))
        # from the sample to the end of its interval: the integrals of the rest
        tau_r = tau[je] - tau_s
        r1 = i1[je] - a1
        r2 = i2[je] - a2 - a1 * tau_r[:, None]
        phi_rest = _mat(transition_batch(tau_r, nj["gnss_tau"], r1, r2))
        c_s = np.einsum("nij,nkj,nkl->nil", p_s, phi_rest, prior_inv[je])
        dx = xs[je + 1] - prior_x[je]
        dp = ps[je + 1] - prior_p[je]
        corr = np.einsum("nij,nj->ni", c_s, dx)
        p_sm = p_s + np.einsum("nij,njk,nlk->nil", c_s, dp, c_s)
        # a sample at the very end of its interval is at the epoch: its smoothed state is
        # the epoch's (exactly, also when the epoch's prior was modified)
        end = tau_s >= tau[je]
        corr[end] = dx[end]
        p_sm[end] = ps[je[end] + 1]
        out_h[idx] = corr[:, H_]
        out_v[idx] = corr[:, V_]
        out_s[idx] = np.sqrt(np.maximum(p_sm[:, H_, H_], 0.0))
    rest = np.nonzero(~inside)[0]
    out_h[rest] = 0.0
    out_v[rest] = 0.0
    out_s[rest] = math.sqrt(max(flt.height_var(), 0.0))
    # samples recorded after an update at their epoch: smoothed = the epoch's smoothed state
    if rec.sample_post:
        post = np.array(rec.sample_post, dtype=float).reshape(-1, 3)
        i = post[:, 0].astype(np.int64)
        e = ep[i] + 1  # always <= m: the epoch's prior was taken
        out_h[i] = xs[e, H_] - post[:, 1]
        out_v[i] = xs[e, V_] - post[:, 2]
        out_s[i] = np.sqrt(np.maximum(ps[e, H_, H_], 0.0))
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
