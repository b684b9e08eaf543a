"""When and how to use the reference barometer.

* **Time**: samples arrive over a radio on the ground station's own clock. The driver maps
  their *arrival* onto the vehicle clock; here the configured latency is removed
  (``t − latency_s``) and samples out of order are skipped and counted.
* **Start**: the first sample sets the reference's datum pressure; its offset r (the filter
  state) starts at what the weather state says, with the sample's noise.
* **Noise** is learned from second differences of its apparent height (it sits still: the
  weather is smooth, what is left is its noise); the configured ``noise_m`` is the prior.
* **Gate**: a sample outside the gate is rejected; a lasting step (rejections for
  ``fault_after_s`` that agree) is a change of the reference's own offset — the ground
  station was moved, or its sensor stepped — and the offset is learnt again (counted). It
  never moves the height: the offset is the reference's, not the vehicle's.
* **Loss**: ACTIVE while a sample came within ``timeout_s``; LOST after that. Nothing is
  held or frozen: the weather state goes on with its process noise, so its σ grows
  honestly, and a regained reference is simply fused again (its offset is still known).
"""

from __future__ import annotations

import math

from fusion.config import ReferenceConfig
from fusion.sources.baro.fusion import pressure_height
from fusion.sources.gate import OffsetSourceControl

MAX_AGE_S = 5.0  # a reference sample older than this (after latency) is not fused


class ReferenceState:
    NONE = "none"  # never heard
    ACTIVE = "active"
    LOST = "lost"  # stale: the weather state goes on alone


class ReferenceControl(OffsetSourceControl):
    __slots__ = ("cfg", "last_t", "n_invalid", "n_out_of_order", "offset_known", "p0",
                 "temperature_c")

    def __init__(self, cfg: ReferenceConfig) -> None:
        super().__init__(cfg, cfg.noise_tau_s, max_span_s=cfg.timeout_s)
        self.cfg = cfg
        self.p0 = math.nan
        self.last_t = -math.inf
        self.temperature_c: float | None = None
        self.offset_known = False  # the filter's offset state was initialised
        self.n_invalid = 0
        self.n_out_of_order = 0

    def accept(self, t_arrival: float, pressure_pa: float,
               temperature_c: float | None) -> float | None:
        """Validity and order of one sample; its measurement time, or None (counted)."""
        if not (10000.0 < pressure_pa < 120000.0 and -1e12 < t_arrival < 1e12):
            self.n_invalid += 1
            return None
        t = t_arrival - self.cfg.latency_s
        if t <= self.last_t:
            self.n_out_of_order += 1
            return None
        if temperature_c is not None and math.isfinite(temperature_c):
            self.temperature_c = temperature_c
        if not math.isfinite(self.p0):
            self.p0 = pressure_pa
        self.last_t = t
        self.n_used += 1
        return t

    def apparent_height(self, pressure_pa: float, scale_m: float, formula: str) -> float:
        return pressure_height(pressure_pa, self.p0, scale_m, formula)

    def state(self, t: float) -> str:
        if not math.isfinite(self.p0):
            return ReferenceState.NONE
        if t - self.last_t <= self.cfg.timeout_s:
            return ReferenceState.ACTIVE
        return ReferenceState.LOST
