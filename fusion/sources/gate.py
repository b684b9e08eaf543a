"""What the sources share about rejected samples: a *spike* is rejected and forgotten; a
*lasting step* — rejections for a while whose innovations agree with each other (same sign,
spread small against their mean) — is a change the source's control must decide about."""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Protocol

from fusion.filters.height import Innovation
from fusion.noise import NoiseEstimate, SecondDifferences
from fusion.sources.status import AidSourceStatus


class RejectionStreak:
    """The current run of consecutive rejected samples."""

    __slots__ = ("innovations", "since")

    def __init__(self) -> None:
        self.since: float | None = None  # time of the first rejection of the run
        self.innovations: list[float] = []

    def clear(self) -> None:
        self.since = None
        self.innovations.clear()

    def add(self, t: float, nu: float) -> None:
        if self.since is None:
            self.since = t
            self.innovations.clear()
        self.innovations.append(nu)
        if len(self.innovations) > 1000:
            del self.innovations[:500]

    def duration(self, t: float) -> float:
        return t - self.since if self.since is not None else 0.0

    def consistent(self) -> bool:
        """The innovations agree: at least 5, one sign, spread below half their mean."""
        s = self.innovations
        if len(s) < 5:
            return False
        mean = sum(s) / len(s)
        if any((v > 0) != (mean > 0) for v in s):
            return False
        var = sum((v - mean) ** 2 for v in s) / (len(s) - 1)
        return math.sqrt(var) < 0.5 * abs(mean)

    def median(self) -> float:
        s = sorted(self.innovations)
        return s[len(s) // 2] if s else 0.0


class OffsetDecision(IntEnum):
    FUSE = 0
    REJECT = 1
    RELEARN = 2  # a lasting step of the source's own offset: learn it again


def offset_gate(status: AidSourceStatus, streak: RejectionStreak, t: float, z: float,
                inn: Innovation, gate_sigma: float, fault_after_s: float) -> OffsetDecision:
    """The gate of a source with an offset of its own (the reference, GNSS): a rejected
    spike is forgotten; a lasting consistent step is the offset changing (a ground station
    moved, a receiver re-acquiring), learnt again — it never moves the height."""
    if status.record(t, z, inn.r, inn.nu, inn.s, gate_sigma):
        streak.clear()
        return OffsetDecision.FUSE
    status.mark_rejected()
    streak.add(t, inn.nu)
    if streak.duration(t) >= fault_after_s and streak.consistent():
        streak.clear()
        return OffsetDecision.RELEARN
    return OffsetDecision.REJECT


class OffsetSourceConfig(Protocol):
    """The options :class:`OffsetSourceControl` reads (ReferenceConfig, GnssConfig)."""

    noise_m: float
    learn_noise: bool
    min_noise_m: float
    max_noise_m: float
    gate_sigma: float
    fault_after_s: float


class OffsetSourceControl:
    """What the reference's and GNSS's controls share: the status record, the learned white
    noise (second differences, the configured ``noise_m`` its prior, bounded), the gate
    with re-learning of the source's own offset, and the counters."""

    __slots__ = ("_cfg", "n_steps", "n_used", "noise", "status", "streak")

    def __init__(self, cfg: OffsetSourceConfig, noise_tau_s: float, max_span_s: float) -> None:
        self._cfg = cfg
        self.status = AidSourceStatus()
        self.streak = RejectionStreak()
        self.n_used = 0
        self.n_steps = 0
        lo, hi = cfg.min_noise_m, cfg.max_noise_m
        self.noise = SecondDifferences(
            NoiseEstimate(min(max(cfg.noise_m, lo), hi), noise_tau_s, lo=lo, hi=hi),
            max_span_s=max_span_s)

    def learn(self, t: float, y: float) -> None:
        """One sample with its signal removed as far as it is known."""
        if self._cfg.learn_noise:
            self.noise.add(t, y)

    @property
    def noise_var(self) -> float:
        c = self._cfg
        if not c.learn_noise:
            return min(max(c.noise_m, c.min_noise_m), c.max_noise_m) ** 2
        return self.noise.est.var

    def decide(self, t: float, z: float, inn: Innovation) -> OffsetDecision:
        c = self._cfg
        d = offset_gate(self.status, self.streak, t, z, inn, c.gate_sigma, c.fault_after_s)
        if d == OffsetDecision.RELEARN:
            self.n_steps += 1
        return d

    def fused(self, t: float) -> None:
        self.status.mark_fused(t)
