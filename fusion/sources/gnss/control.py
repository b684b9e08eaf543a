"""When to fuse GNSS altitude.

* **Validity**: a finite altitude between −1000 m and 20 000 m; the vertical accuracy the
  receiver reports (``vacc``; ``default_vacc_m`` when it gives none), at least
  ``min_vacc_m``; a fix worse than ``max_vacc_m`` is skipped (counted).
* **Policy**: without a reference barometer it observes the weather and drift the
  reference would; with one it still observes the vehicle barometer's own drift (heat,
  downwash), so by default it is fused alongside (``with_reference = false``: not).
* **Time**: the fix describes the height ``delay_s`` before its time stamp; outside the
  delay window it is refused.
* **Noise**: the receiver's vertical accuracy is the σ of the slow error e; the white part
  is learned from second differences of the altitude minus the IMU's dead-reckoned height
  (prior ``noise_m``).
* **Start and steps**: the first fix sets the datum state a; a lasting step (rejections
  for ``fault_after_s`` that agree: a receiver re-acquiring, a change of datum) re-learns
  a and e. Neither moves the height.
"""

from __future__ import annotations

import math

from fusion.config import GnssConfig
from fusion.sources.gate import OffsetSourceControl

MAX_AGE_S = 2.0
MAX_EARLY_S = 0.5


class GnssControl(OffsetSourceControl):
    __slots__ = ("cfg", "datum_known", "last_t", "n_bad_accuracy", "n_invalid", "vacc_var")

    def __init__(self, cfg: GnssConfig) -> None:
        super().__init__(cfg, 120.0, max_span_s=5.0)
        self.cfg = cfg
        self.datum_known = False
        self.last_t = -math.inf
        self.vacc_var = cfg.default_vacc_m ** 2
        self.n_invalid = 0
        self.n_bad_accuracy = 0

    def accept(self, t: float, alt_m: float, vacc_m: float | None) -> bool:
        """Validity of one fix (counted when refused); sets its slow-error variance."""
        if not (-1000.0 < alt_m < 20000.0 and -1e12 < t < 1e12) or t <= self.last_t:
            self.n_invalid += 1
            return False
        c = self.cfg
        if vacc_m is None or not (math.isfinite(vacc_m) and vacc_m > 0.0):
            vacc = c.default_vacc_m
        else:
            vacc = vacc_m
        if vacc > c.max_vacc_m:
            self.n_bad_accuracy += 1
            return False
        self.vacc_var = max(vacc, c.min_vacc_m) ** 2
        self.last_t = t
        return True

    def age(self, t_filter: float, t: float) -> float | None:
        age = t_filter - (t - self.cfg.delay_s)
        if not -MAX_EARLY_S < age < MAX_AGE_S:
            return None
        return max(age, 0.0)

    @property
    def slow_error_var(self) -> float:
        """σ_e²: the reported accuracy less the white part (at least a tenth of it)."""
        return max(self.vacc_var - self.noise_var, 0.1 * self.vacc_var)

    def fused(self, t: float) -> None:
        super().fused(t)
        self.n_used += 1

    def active(self, t: float) -> bool:
        return self.status.time_last_fuse >= t - 5.0
