"""The status record every measurement source fills in, after PX4's
``EstimatorAidSource1d`` (``msg/EstimatorAidSource1d.msg``): what was observed, with what
variance, how it compared with the prediction, whether the gate rejected it and whether it
was fused. :class:`~fusion.samples.Health`, the estimator's statistics and the CSV
diagnostics are derived from these records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

_FILTER_ALPHA = 0.1  # the low-passed innovation and test ratio (PX4 keeps both too)


@dataclass(slots=True)
class AidSourceStatus:
    """One source's last sample (PX4 EstimatorAidSource1d's fields; times in seconds on
    the vehicle clock, NaN before the first sample)."""

    timestamp_sample: float = math.nan  # when the last sample was measured
    observation: float = math.nan  # z, in the source's unit (m, or m/s)
    observation_variance: float = math.nan  # R
    innovation: float = math.nan  # ν = z − h(x̂)
    innovation_filtered: float = 0.0
    innovation_variance: float = math.nan  # S = H P Hᵀ + R
    test_ratio: float = math.nan  # ν² / (gate² S): above 1 the gate rejects
    test_ratio_filtered: float = 0.0
    innovation_rejected: bool = False
    fused: bool = False
    time_last_fuse: float = -math.inf
    n_fused: int = 0
    n_rejected: int = 0

    def record(self, t: float, z: float, r: float, nu: float, s: float, gate: float) -> bool:
        """Fill in one sample's numbers; returns whether it passes the gate."""
        self.timestamp_sample = t
        self.observation = z
        self.observation_variance = r
        self.innovation = nu
        self.innovation_variance = s
        ratio = nu * nu / (gate * gate * s) if s > 0.0 else math.inf
        self.test_ratio = ratio
        a = _FILTER_ALPHA
        self.innovation_filtered += a * (nu - self.innovation_filtered)
        if math.isfinite(ratio):
            self.test_ratio_filtered += a * (ratio - self.test_ratio_filtered)
        self.innovation_rejected = not ratio <= 1.0
        self.fused = False
        return not self.innovation_rejected

    def mark_fused(self, t: float) -> None:
        self.fused = True
        self.time_last_fuse = t
        self.n_fused += 1

    def mark_rejected(self) -> None:
        self.fused = False
        self.n_rejected += 1

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


STATUS_FIELDS = tuple(f.name for f in fields(AidSourceStatus))
