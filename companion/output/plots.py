"""The paper's figures for one replayed flight (matplotlib, Agg backend, imported lazily).

Four panels sharing the time axis (vehicle clock, s):

1. fused height with the raw barometric heights as dots (Tanigawa et al., fig. 6/7 style),
   with the ±1σ band, the autopilot's own height (its EKF: LOCAL_POSITION_NED, EKF1/NKF1/
   XKF1, EKF2's vehicle_local_position) and GNSS altitude when the log has them. The axis
   is the range of those heights: the band is clipped to it, and the spans where it was
   clipped are shaded;
2. height with and without the reference correction (``baro_height`` and
   ``baro_height + reference_correction`` against the fused height);
3. vertical speed;
4. health / innovation strip: the barometer innovation, and the health flags as a
   raster (one row per flag that ever occurred).

And one member of the randomised population (:func:`plot_member`, ``heightfuse bench
accuracy --member F:S --plot DIR``): truth, ours and the barometer; the errors of the
default filter, the oracle and PaperFilter with the true rests; σ against |error|.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.errors import UsageError
from fusion.samples import Health

if TYPE_CHECKING:  # the population's trace: only its type here
    from fusion.sim.trace import MemberTrace

PLOTS_HINT = "pip install 'heightfuse[plots]'"
EPOCH_CLOCK_S = 1.0e8  # a vehicle clock beyond this counts from the Unix epoch (SITL)
LINE_REFER_S = 5.0  # a comparison line is referred to our height over its first seconds
MAX_SPANS = 200  # clipped spans drawn at most (closer ones merged)


def data_range(series: list[np.ndarray], pad: float = 0.05, min_span: float = 1.0
               ) -> tuple[float, float]:
    """The range of the heights drawn (their finite values), padded: the axis the σ band
    is clipped to, so that a σ of kilometres after a gap cannot flatten the flight."""
    vals = [np.asarray(x, dtype=float) for x in series]
    vals = [v[np.isfinite(v)] for v in vals]
    vals = [v for v in vals if v.size]
    if not vals:
        return -1.0, 1.0
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    return mid - span * (0.5 + pad), mid + span * (0.5 + pad)


def clipped_spans(t: np.ndarray, clipped: np.ndarray, max_spans: int = MAX_SPANS
                  ) -> list[tuple[float, float]]:
    """The time spans where ``clipped`` holds, neighbours merged so that at most
    ``max_spans`` remain."""
    if not clipped.any():
        return []
    edges = np.diff(np.concatenate(([0], clipped.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    spans = [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]
    if len(spans) > max_spans:
        total = float(t[-1] - t[0]) or 1.0
        merged = [spans[0]]
        gap = total / max_spans
        for a, b in spans[1:]:
            if a - merged[-1][1] <= gap:
                merged[-1] = (merged[-1][0], b)
            else:
                merged.append((a, b))
        spans = merged[:max_spans]
    return spans


def check_available() -> None:
    """UsageError unless matplotlib (the ``plots`` extra) can be imported."""
    try:
        import matplotlib  # noqa: F401 - the optional plots extra
    except ImportError:
        raise UsageError(f"--plot needs matplotlib: {PLOTS_HINT}") from None


def plot_replay(cols: dict[str, Any], out: str | Path, title: str = "",
                lines: dict[str, tuple[list[float], list[float]]] | None = None,
                max_points: int = 20000) -> Path:
    """Write the PNG; returns its path. ``cols`` as :func:`companion.output.track.track_arrays`;
    ``lines``: the log's own heights ("ekf", "gnss": times and heights on the vehicle
    clock), drawn shifted to our height where they start."""
    import matplotlib  # the optional plots extra

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    t_vehicle = np.asarray(cols["time_s"])
    n = len(t_vehicle)
    # a clock counting from the Unix epoch (SITL) is shown from the log's start
    t_origin = float(t_vehicle[0]) if n and t_vehicle[0] > EPOCH_CLOCK_S else 0.0
    t = t_vehicle - t_origin
    step = max(1, n // max_points)
    sl = slice(None, None, step)
    h = np.asarray(cols["height_m"])
    std = np.asarray(cols["height_std_m"])
    std = np.where(np.isfinite(std), std, 0.0)
    baro = np.asarray(cols["baro_height_m"])
    corr = np.asarray(cols["reference_correction_m"])
    # raw barometer dots: only where the raw value changed (one dot per measurement)
    change = np.ones(n, dtype=bool)
    if n > 1:
        change[1:] = baro[1:] != baro[:-1]
    change &= np.isfinite(baro)

    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 1.5, 1.5]})
    ax = axes[0]
    has_ref = bool(np.any(corr[np.isfinite(corr)] != 0.0))
    shown = [h, baro[change] + corr[change]]
    ax.plot(t[change], baro[change] + corr[change], ".", ms=2, color="0.6",
            label="barometer (reference-corrected)" if has_ref else "barometer (raw)")
    for name, color, label in (("ekf", "C3", "autopilot EKF"), ("gnss", "C8", "GNSS altitude")):
        lt, lh = (np.asarray(x, dtype=float) for x in (lines or {}).get(name, ([], [])))
        ok = np.isfinite(lt) & np.isfinite(lh)
        lt, lh = lt[ok] - t_origin, lh[ok]
        if lt.size and n:
            # its own zero differs: refer it to our height over its first seconds
            first = lt <= lt[0] + LINE_REFER_S
            offset = float(np.median(np.interp(lt[first], t, h) - lh[first]))
            ax.plot(lt, lh + offset, color=color, lw=0.8, alpha=0.8,
                    label=f"{label} (shifted to ours at its start)")
            shown.append(lh + offset)
    lo, hi = data_range(shown)
    band_lo, band_hi = h - std, h + std
    ax.fill_between(t[sl], np.clip(band_lo, lo, hi)[sl], np.clip(band_hi, lo, hi)[sl],
                    color="C0", alpha=0.2, lw=0, label="±1σ")
    spans = clipped_spans(t, (band_lo < lo) | (band_hi > hi))
    for i, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color="C3", alpha=0.07, lw=0,
                   label="±1σ beyond the axis (band clipped)" if i == 0 else None)
    ax.plot(t[sl], h[sl], color="C0", lw=1.2, label="fused height")
    ax.set_ylim(lo, hi)
    ax.set_ylabel("height (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "replay")
    ax.grid(alpha=0.3)

    ax = axes[1]
    ax.plot(t[change], baro[change], ".", ms=1.5, color="C1", alpha=0.6,
            label="barometer without reference")
    ax.plot(t[change], baro[change] + corr[change], ".", ms=1.5, color="C2", alpha=0.6,
            label="barometer with reference correction")
    ax.plot(t[sl], h[sl], color="C0", lw=1.0, label="fused height")
    ax.plot(t[sl], corr[sl], color="k", lw=0.8, label="reference correction")
    ax.set_ylabel("height (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axes[2]
    ax.plot(t[sl], np.asarray(cols["vz_mps"])[sl], color="C4", lw=0.8)
    ax.set_ylabel("vz up (m/s)")
    ax.grid(alpha=0.3)

    ax = axes[3]
    innov = cols.get("innovation_m")
    if innov is not None:
        inn = np.asarray(innov)
        ax.plot(t[change], inn[change], ".", ms=1.5, color="C5", label="baro innovation")
        ax.set_ylabel("innovation (m)")
    health = np.asarray(cols["health"], dtype=np.int64)
    ax2 = ax.twinx()
    flags = [f for f in Health if f.value and (health & f.value).any()]
    for i, f in enumerate(flags):
        on = (health & f.value) != 0
        ax2.plot(t[sl][on[sl]], np.full(int(on[sl].sum()), i), "|", ms=4,
                 color=f"C{i % 10}")
    ax2.set_yticks(range(len(flags)))
    ax2.set_yticklabels([f.name or "" for f in flags], fontsize=6)
    ax2.set_ylim(-1, max(len(flags), 1))
    ax.set_xlabel(f"vehicle time − {t_origin:.0f} s (s)" if t_origin else "vehicle time (s)")
    ax.grid(alpha=0.3)
    return _save(fig, out, 110)


def _save(fig: Any, out: str | Path, dpi: int) -> Path:
    """Lay the figure out, write it (its folder made if need be) and close it."""
    import matplotlib.pyplot as plt  # the optional plots extra

    fig.tight_layout()
    p = Path(out)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    plt.close(fig)
    return p


def plot_member(tr: MemberTrace, out: str | Path, max_points: int = 20000) -> Path:
    """One population member (:func:`fusion.sim.trace.trace_member`) as a PNG; returns its
    path. Three panels sharing the time axis: the true height with ours and the barometer's
    (the true weather beside them); the height error of the default filter, the oracle,
    PaperFilter (and the run without the reference), the true rests shaded; our σ against
    |error| on a log scale. Without a picture, ``state_table`` prints the same history."""
    import matplotlib  # the optional plots extra

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    t = tr.t
    sl = slice(None, None, max(1, t.size // max_points))
    bsl = slice(None, None, max(1, tr.baro_t.size // max_points))
    err = tr.error["default"]
    ours = tr.truth + err
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True,
                             gridspec_kw={"height_ratios": [2, 2, 1.3]})
    ax = axes[0]
    ax.plot(tr.baro_t[bsl], tr.baro_height[bsl], ".", ms=1.5, color="0.65",
            label="barometer, true scale (weather removed where a sensor observes it)")
    ax.plot(t[sl], tr.truth[sl], color="k", lw=1.2, label="truth")
    ax.plot(t[sl], ours[sl], color="C3", lw=0.8, label="default filter")
    if np.isfinite(tr.weather_m).any():
        w = tr.weather_m - tr.weather_m[np.isfinite(tr.weather_m)][0]
        ax.plot(tr.baro_t[bsl], w[bsl], color="C4", lw=0.8,
                label="the weather's height error (true)")
    ax.set_ylim(*data_range([tr.truth, ours]))
    ax.set_ylabel("height (m)")
    ax.set_title("\n".join(textwrap.wrap(f"{tr.name}: {tr.summary}", 160)), fontsize=8)
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)

    ax = axes[1]
    colors = {"default": "C3", "oracle": "C0", "paper": "C2", "no reference": "C1"}
    for name, e in tr.error.items():
        ax.plot(t[sl], e[sl], color=colors.get(name, "C7"), lw=0.8,
                label=f"{name} (RMS {tr.rms(name):.3f} m)")
    for i, (a, b) in enumerate(tr.rest_intervals):
        ax.axvspan(a, b, color="C2", alpha=0.08, lw=0, label="true rest" if i == 0 else None)
    ax.axvspan(*tr.window, color="0.5", alpha=0.1, lw=0, label="datum window")
    ax.set_ylabel("height error (m)")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)

    ax = axes[2]
    ok = np.isfinite(err) & np.isfinite(tr.std)
    esl = slice(None, None, max(1, int(ok.sum()) // max_points))
    ax.semilogy(t[ok][esl], np.abs(err[ok])[esl] + 1e-4, color="0.4", lw=0.4,
                label="|error| (default)")
    ax.semilogy(t[sl], tr.std[sl], color="C3", lw=1.0, label="σ (default)")
    ax.set_ylabel("m")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, out, 100)
