"""What the sources share about rejected samples: a *spike* is rejected and forgotten; a
*lasting step* — rejections for a while whose innovations agree with each other (same sign,
spread small against their mean) — is a change the source's control must decide about."""

from __future__ import annotations

import math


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
