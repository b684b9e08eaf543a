"""Still-segment detection for the static multi-orientation calibration (pure numpy).

A sample belongs to a *still* segment when every sliding window of ``window_s`` that
contains it is quiet: on each axis the accelerometer standard deviation is below
``accel_std_max_mps2`` and the gyro standard deviation below ``gyro_std_max_rps``, and the
mean rotation rate is below ``gyro_rate_max_rps`` (a slow steady turn has little variance).
Requiring *all* covering windows to be quiet keeps a window's length of margin against the
onset of motion at both ends. Runs shorter than ``min_duration_s`` are dropped; a time gap
longer than ``max_gap_s`` ends a run.

Saturation: a sample with any axis at or beyond ``clip_level_mps2`` in magnitude is
clipped; an axis that repeats the segment's extreme value exactly for ``repeat_run``
consecutive samples is clipped (or stuck) at a level we were not told. A live sensor's noise
spans several LSB, so a long exact repeat at the extreme is not a measurement.

:class:`StillTracker` is the streaming form used by the live, guided calibration.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fusion.atmosphere import G0

DEFAULT_CLIP_G = 16.0  # ±16 g: the usual full-scale range of autopilot accelerometers


@dataclass(slots=True, frozen=True)
class StillConfig:
    window_s: float = 0.5
    min_duration_s: float = 2.0
    accel_std_max_mps2: float = 0.1
    gyro_std_max_rps: float = 0.02
    gyro_rate_max_rps: float = 0.05
    max_gap_s: float = 0.2
    clip_level_mps2: float = DEFAULT_CLIP_G * G0
    repeat_run: int = 25


@dataclass(slots=True, frozen=True)
class StillSegment:
    """One still segment: its time span, sample count and per-axis statistics."""

    t0: float
    t1: float
    n: int
    accel_mean: tuple[float, float, float]
    accel_std: tuple[float, float, float]
    gyro_mean: tuple[float, float, float]
    clipped: int = 0  # samples at or beyond the clip level
    max_repeat: int = 0  # longest exact repeat of an axis's extreme value

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    def saturated(self, repeat_run: int) -> bool:
        return self.clipped > 0 or self.max_repeat >= repeat_run


@dataclass(slots=True)
class CleanStats:
    """What :func:`clean_imu` dropped (skipped and counted, never silently)."""

    total: int = 0
    nonfinite: int = 0
    backwards: int = 0  # timestamps not after the previous kept one

    def as_dict(self) -> dict[str, int]:
        return {"total": self.total, "nonfinite": self.nonfinite, "backwards": self.backwards}


def clean_imu(
    t: np.ndarray, accel: np.ndarray, gyro: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, CleanStats]:
    """Drop samples with a non-finite value and samples whose time does not increase."""
    t = np.asarray(t, dtype=float).reshape(-1)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    gyro = np.asarray(gyro, dtype=float).reshape(-1, 3)
    if not (len(t) == len(accel) == len(gyro)):
        raise ValueError("t, accel and gyro need the same number of samples")
    stats = CleanStats(total=len(t))
    finite = np.isfinite(t) & np.isfinite(accel).all(axis=1) & np.isfinite(gyro).all(axis=1)
    stats.nonfinite = int((~finite).sum())
    t, accel, gyro = t[finite], accel[finite], gyro[finite]
    if len(t):
        # keep a sample only when it is later than every kept sample before it
        running_max = np.maximum.accumulate(t)
        keep = np.ones(len(t), dtype=bool)
        keep[1:] = t[1:] > running_max[:-1]
        stats.backwards = int((~keep).sum())
        t, accel, gyro = t[keep], accel[keep], gyro[keep]
    return t, accel, gyro, stats


def _rolling_std(x: np.ndarray, w: int) -> np.ndarray:
    """Per-axis standard deviation of every window of ``w`` samples: shape (N-w+1, 3)."""
    x = x - x.mean(axis=0)  # centre first: the cumulative sums stay well conditioned
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(x * x, axis=0)])
    s1 = c1[w:] - c1[:-w]
    s2 = c2[w:] - c2[:-w]
    var = np.maximum(s2 / w - (s1 / w) ** 2, 0.0)
    out: np.ndarray = np.sqrt(var)
    return out


def _rolling_mean(x: np.ndarray, w: int) -> np.ndarray:
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    out: np.ndarray = (c1[w:] - c1[:-w]) / w
    return out


def window_samples(t: np.ndarray, window_s: float) -> int:
    """Window length in samples from the median sample interval (at least 3)."""
    if len(t) < 2:
        return 3
    dt = float(np.median(np.diff(t)))
    if not dt > 0.0:
        return 3
    return max(3, round(window_s / dt))


def still_mask(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, cfg: StillConfig) -> np.ndarray:
    """Boolean per sample: every window of ``cfg.window_s`` containing it is quiet."""
    n = len(t)
    mask = np.zeros(n, dtype=bool)
    w = window_samples(t, cfg.window_s)
    if n < w:
        return mask
    quiet = (
        (_rolling_std(accel, w) <= cfg.accel_std_max_mps2).all(axis=1)
        & (_rolling_std(gyro, w) <= cfg.gyro_std_max_rps).all(axis=1)
        & (np.linalg.norm(_rolling_mean(gyro, w), axis=1) <= cfg.gyro_rate_max_rps)
    )
    # a window that spans a time gap is never quiet
    gaps = np.concatenate([[0], np.cumsum(np.diff(t) > cfg.max_gap_s)])
    quiet &= gaps[w - 1 :] == gaps[: n - w + 1]
    loud = np.concatenate([[0], np.cumsum(~quiet)])  # loud[j] = loud windows among 0..j-1
    idx = np.arange(n)
    first = np.maximum(idx - w + 1, 0)  # windows containing sample i: first..last
    last = np.minimum(idx, n - w)
    covered = last >= first
    mask[covered] = (loud[last[covered] + 1] - loud[first[covered]]) == 0
    return mask


def _longest_repeat_at_extreme(x: np.ndarray) -> int:
    """Longest run of exactly equal consecutive values at the largest |value| of ``x``."""
    if len(x) == 0:
        return 0
    extreme = x[np.argmax(np.abs(x))]
    at = np.concatenate([[0], (x == extreme).astype(np.int8), [0]])
    edges = np.diff(at)
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int((ends - starts).max()) if len(starts) else 0


def segment_stats(
    t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, clip_level: float
) -> StillSegment:
    """Mean, spread and saturation counts of one block of still samples."""
    clipped = int((np.abs(accel) >= clip_level).any(axis=1).sum())
    max_repeat = max(_longest_repeat_at_extreme(accel[:, k]) for k in range(3))
    m = accel.mean(axis=0)
    s = accel.std(axis=0)
    gm = gyro.mean(axis=0)
    return StillSegment(
        t0=float(t[0]),
        t1=float(t[-1]),
        n=len(t),
        accel_mean=(float(m[0]), float(m[1]), float(m[2])),
        accel_std=(float(s[0]), float(s[1]), float(s[2])),
        gyro_mean=(float(gm[0]), float(gm[1]), float(gm[2])),
        clipped=clipped,
        max_repeat=max_repeat,
    )


@dataclass(slots=True)
class Detection:
    segments: list[StillSegment]
    longest_still_s: float  # longest still run found, kept or not (for the refusal message)
    clipped_total: int  # samples at the clip level anywhere in the log


def find_still_segments(
    t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, cfg: StillConfig | None = None
) -> Detection:
    """Still segments of at least ``cfg.min_duration_s`` (inputs already cleaned)."""
    cfg = cfg or StillConfig()
    t = np.asarray(t, dtype=float)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    gyro = np.asarray(gyro, dtype=float).reshape(-1, 3)
    clipped_total = int((np.abs(accel) >= cfg.clip_level_mps2).any(axis=1).sum()) if len(t) else 0
    mask = still_mask(t, accel, gyro, cfg)
    segments: list[StillSegment] = []
    longest = 0.0
    if not mask.any():
        return Detection(segments, longest, clipped_total)
    # split at mask edges and at time gaps
    brk = np.zeros(len(t), dtype=bool)
    brk[1:] = (mask[1:] != mask[:-1]) | (np.diff(t) > cfg.max_gap_s)
    starts = np.flatnonzero(brk | (np.arange(len(t)) == 0))
    ends = np.append(starts[1:], len(t))
    for a, b in zip(starts, ends, strict=True):
        if not mask[a] or b - a < 2:
            continue
        dur = float(t[b - 1] - t[a])
        longest = max(longest, dur)
        if dur >= cfg.min_duration_s:
            segments.append(segment_stats(t[a:b], accel[a:b], gyro[a:b], cfg.clip_level_mps2))
    return Detection(segments, longest, clipped_total)


@dataclass(slots=True)
class StillTracker:
    """Streaming still detector: feed samples one by one with :meth:`add`.

    A run starts at the first sample whose trailing window is quiet and grows while it
    stays quiet. :meth:`add` returns a :class:`StillSegment` once the run reaches
    ``min_duration_s``; after that the tracker waits for motion before it starts another
    run (the same pose is not collected twice by holding still longer).
    """

    cfg: StillConfig = field(default_factory=StillConfig)
    rate_hz: float = 200.0  # sets the window length until the samples tell otherwise
    _buf: deque = field(default_factory=deque)
    _run_t: list[float] = field(default_factory=list)
    _run_a: list[tuple[float, float, float]] = field(default_factory=list)
    _run_g: list[tuple[float, float, float]] = field(default_factory=list)
    _need_motion: bool = False
    _last_t: float = -math.inf

    @property
    def still_for(self) -> float:
        """Seconds of the current still run (0 when moving or already collected)."""
        return self._run_t[-1] - self._run_t[0] if len(self._run_t) > 1 else 0.0

    @property
    def last_t(self) -> float:
        """Time of the last sample taken (−inf before the first)."""
        return self._last_t

    @property
    def waiting_for_motion(self) -> bool:
        return self._need_motion

    def current_mean(self) -> tuple[float, float, float] | None:
        if not self._run_a:
            return None
        m = np.mean(np.asarray(self._run_a), axis=0)
        return float(m[0]), float(m[1]), float(m[2])

    def _reset_run(self) -> None:
        self._run_t.clear()
        self._run_a.clear()
        self._run_g.clear()

    def add(self, t: float, accel: tuple[float, float, float],
            gyro: tuple[float, float, float]) -> StillSegment | None:
        vals = (t, *accel, *gyro)
        if not all(math.isfinite(v) for v in vals) or t <= self._last_t:
            return None  # the caller counts these
        if t - self._last_t > self.cfg.max_gap_s:
            self._buf.clear()
            self._reset_run()
        self._last_t = t
        w = max(3, round(self.cfg.window_s * self.rate_hz))
        self._buf.append((t, *accel, *gyro))
        while len(self._buf) > w:
            self._buf.popleft()
        if len(self._buf) < w:
            return None
        arr = np.asarray(self._buf)
        a, g = arr[:, 1:4], arr[:, 4:7]
        quiet = (
            bool((a.std(axis=0) <= self.cfg.accel_std_max_mps2).all())
            and bool((g.std(axis=0) <= self.cfg.gyro_std_max_rps).all())
            and float(np.linalg.norm(g.mean(axis=0))) <= self.cfg.gyro_rate_max_rps
        )
        if len(arr) > 2:  # follow the real rate
            dt = float(np.median(np.diff(arr[:, 0])))
            if dt > 0.0:
                self.rate_hz = 1.0 / dt
        if not quiet:
            self._need_motion = False
            self._reset_run()
            return None
        if self._need_motion:
            return None
        self._run_t.append(t)
        self._run_a.append(accel)
        self._run_g.append(gyro)
        if self.still_for >= self.cfg.min_duration_s:
            seg = segment_stats(np.asarray(self._run_t), np.asarray(self._run_a),
                                np.asarray(self._run_g), self.cfg.clip_level_mps2)
            self._reset_run()
            self._need_motion = True
            return seg
        return None
