"""Online noise estimation shared by the sources: each sensor's white noise learned from
the data, the configured value a prior.

The signal is removed by a *second difference*: for three samples ``y_i`` at times
``t_i`` the combination ::

    δ = c₀y₀ + c₁y₁ + c₂y₂,   c₀ = 1/((t₁−t₀)(t₂−t₀)),  c₁ = −1/((t₁−t₀)(t₂−t₁)),
                              c₂ = 1/((t₂−t₁)(t₂−t₀))

annihilates any straight line (a constant offset, a steady climb or weather trend), so for
white noise of variance σ² on a smooth signal ``E[δ²] = σ²·Σcᵢ²``: each δ²/Σcᵢ² is an
unbiased sample of σ² (for equal spacing, the familiar ``E[(y₀ − 2y₁ + y₂)²] = 6σ²``).
What the signal leaves in δ (its curvature times the spacing squared) is removed before
where a model of the signal exists (the barometer: the IMU's dead-reckoned height).

:class:`NoiseEstimate` averages those samples with exponential forgetting (time constant
``tau_s``), starts from the configured prior worth ``prior_weight`` samples (forgotten
like any old sample: the data take over within a few time constants), clips each
sample at ``clip`` times the current estimate (one spike cannot inflate it; a real rise is
still followed within a few samples) and keeps the result within ``[lo, hi]``.
"""

from __future__ import annotations

import math


def second_difference(t0: float, y0: float, t1: float, y1: float, t2: float, y2: float
                      ) -> float:
    """δ²/Σcᵢ² for three samples (see the module docstring); NaN for repeated times."""
    a, b = t1 - t0, t2 - t1
    c = t2 - t0
    if not (a > 0.0 and b > 0.0):
        return math.nan
    c0 = 1.0 / (a * c)
    c1 = -1.0 / (a * b)
    c2 = 1.0 / (b * c)
    d = c0 * y0 + c1 * y1 + c2 * y2
    return d * d / (c0 * c0 + c1 * c1 + c2 * c2)


class NoiseEstimate:
    """A variance learned online with a prior, forgetting, clipping and bounds."""

    __slots__ = ("_sum", "_w", "clip", "hi2", "lo2", "n", "prior_var", "prior_weight",
                 "tau_s", "var")

    def __init__(self, prior_std: float, tau_s: float, *, prior_weight: float = 10.0,
                 lo: float = 1e-4, hi: float = 1e3, clip: float = 25.0) -> None:
        self.lo2, self.hi2 = lo * lo, hi * hi
        self.prior_var = min(max(prior_std * prior_std, self.lo2), self.hi2)
        self.prior_weight = prior_weight
        self.tau_s = tau_s
        self.clip = clip
        self._sum = prior_weight * self.prior_var
        self._w = prior_weight
        self.n = 0  # samples taken
        self.var = self.prior_var

    @property
    def std(self) -> float:
        return math.sqrt(self.var)

    def add(self, x2: float, dt: float) -> None:
        """One sample of σ² (δ²/Σcᵢ²), ``dt`` seconds after the previous one."""
        if not (x2 >= 0.0 and math.isfinite(x2)):
            return
        keep = math.exp(-dt / self.tau_s) if dt > 0.0 else 1.0
        x2 = min(x2, self.clip * self.var)
        self._sum = keep * self._sum + x2
        self._w = keep * self._w + 1.0
        self.n += 1
        self.var = min(max(self._sum / self._w, self.lo2), self.hi2)


class SecondDifferences:
    """Feeds a :class:`NoiseEstimate` from a stream of (t, y): the last three samples'
    second difference at each new sample. ``reset`` after a gap or a discontinuity."""

    __slots__ = ("_n", "_t0", "_t1", "_t2", "_y0", "_y1", "_y2", "est", "max_span_s")

    def __init__(self, est: NoiseEstimate, max_span_s: float = math.inf) -> None:
        self.est = est
        self.max_span_s = max_span_s
        self._t0 = self._t1 = self._t2 = self._y0 = self._y1 = self._y2 = 0.0
        self._n = 0  # samples held (at most three: the oldest is _t0/_y0)

    def reset(self) -> None:
        self._n = 0

    def add(self, t: float, y: float) -> None:
        n = self._n
        if n and (t <= self._t2 or t - self._t2 > self.max_span_s):
            n = 0
        self._t0, self._y0 = self._t1, self._y1
        self._t1, self._y1 = self._t2, self._y2
        self._t2, self._y2 = t, y
        if n < 2:
            self._n = n + 1
            return
        self._n = 3
        self.est.add(second_difference(self._t0, self._y0, self._t1, self._y1, t, y),
                     t - self._t1)
