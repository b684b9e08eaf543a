"""The population accuracy benchmark: every member of the randomised population
(:mod:`fusion.sim.population`) run through four filters, the metrics per member, and the
report per family.

Per member (:func:`run_member`):

* **default** — :class:`fusion.estimator.Estimator` with the default configuration (only a
  static calibration, when the member had one: the sensors' noises are not configured —
  the estimator is meant to be right on sensors it was not tuned for), fed every stream in
  arrival order by :func:`fusion.evaluation.run_default` (GNSS too, once the estimator has
  a ``gnss`` method);
* **no reference** — the same with the reference barometer ignored (members with one);
* **PaperFilter** — :func:`fusion.evaluation.run_paper` with the same calibration;
* **oracle** — :func:`fusion.sim.oracle.run_oracle` told the weather, the bound; and beside
  it the same oracle with the weather left in its barometer when no sensor of the member
  observes it (no reference, no GNSS: in motion nothing tells the weather from a climb) —
  a tighter comparison on those members but not a strict bound (its offset is a random
  walk, the weather a trend and a front: a filter with a weather-rate state can beat it).

Metrics: RMS of the relative height error of each (track and truth referred to their means
over a window at the start: the last 5 s of the first rest when the record starts at rest,
else its first 5 s — a start in motion is measured from its first seconds); NEES of the
default filter and of the oracle (mean (error/σ)² over the same rows: NEES is one draw per
member of errors dominated by a few slow constants — scale, bias, weather — so even the
oracle, the true model's Kalman filter, is outside [0.5, 2] on a share of the members, which
the report prints beside ours); after a logging gap, the largest |height − barometric
height| over the rows after it that carry a height (rows the filter marks as not knowing
it, σ ≥ ``UNKNOWN_STD_M`` — the IMU back before the barometer — are counted apart), the
barometric height being the vehicle barometer through the true scale, averaged over ±1 s,
with the weather removed when the run observes it (a reference or GNSS) and left in when
not.

The RMS of the default filter and of the oracle is also measured against the barometer's
frame (true height + the offsets no sensor observes: thermal drift, prop wash, ground
effect; :func:`barometer_frame`), where the oracle bounds every member: against the true
height a filter whose own errors happen to cancel those offsets can come out below it.

Report (:func:`report`): per family the median and worst RMS / oracle, the share of members
worse than PaperFilter, the share worse with the reference than without it, the NEES range
and the members outside [0.5, 2], the after-gap worst, and the members where the default
filter beats the oracle (there should be none); then the worst members with their
parameters, to reproduce with ``--member family:seed``.

The budget (``--budget``, :mod:`fusion.sim.budget`): the default filter again, told one
piece of the oracle's knowledge at a time (the air temperature, the calibration, the true
attitude, the noises, the offsets' powers, the true rests) and all of them together, with
the median ratio to the oracle per family and special case — where the distance to the
bound goes.

    python -m fusion.benchmark --members 200 --processes 2 --write BENCHMARKS.md
    python -m fusion.benchmark --member multicopter:17
    python -m fusion.benchmark --budget --members 200 --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import copy
import functools
import math
import multiprocessing
import re
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fusion import evaluation as ev
from fusion.config import EstimatorConfig
from fusion.imu_model import AccelCalibration
from fusion.numeric import finite_median
from fusion.sim.budget import BudgetResult, budget_report, member_budget
from fusion.sim.dataset import Dataset
from fusion.sim.oracle import oracle_baro_height, run_oracle, weather_observed
from fusion.sim.population import FAMILIES, MemberParams, draw, member, parse_member, population

try:  # tqdm is a dependency of the package, not of fusion/: without it, no bar
    from tqdm import tqdm
except ImportError:  # pragma: no cover
    tqdm = None

WINDOW_S = 5.0
UNKNOWN_STD_M = 50.0  # a row with σ at or beyond this says "height unknown"
AFTER_GAP_BARO_MEAN_S = 1.0
NEES_RANGE = (0.5, 2.0)
GOALS = {"median_ratio": 1.1, "worst_ratio": 1.5, "after_gap_m": 3.0}
SECTION_KEY = "population"
BUDGET_KEY = "population-budget"


@dataclass
class MemberResult:
    """The figures of one member (NaN where a figure does not apply)."""

    name: str
    family: str
    seed: int
    case: str
    summary: str
    rows: int = 0
    has_reference: bool = False
    rms_default: float = math.nan
    rms_noref: float = math.nan
    rms_paper: float = math.nan
    rms_oracle: float = math.nan
    rms_oracle_untold: float = math.nan  # the weather left in an unobserved barometer
    # the same against the barometer's frame: truth + the offsets no sensor observes
    rms_default_baro_frame: float = math.nan
    rms_oracle_baro_frame: float = math.nan
    nees: float = math.nan
    nees_oracle: float = math.nan
    after_gap_m: float = math.nan
    after_gap_unknown_rows: int = 0  # rows after a gap with σ ≥ UNKNOWN_STD_M
    nonfinite_rows: int = 0  # rows where the default filter's height or σ is not finite
    seconds: float = 0.0
    error: str = ""

    @property
    def ratio(self) -> float:
        return self.rms_default / self.rms_oracle if self.rms_oracle > 0 else math.nan

    @property
    def ratio_untold(self) -> float:
        o = self.rms_oracle_untold
        return self.rms_default / o if o > 0 else math.nan

    @property
    def worse_than_paper(self) -> bool:
        return self.rms_default > self.rms_paper

    @property
    def worse_with_reference(self) -> bool:
        return self.has_reference and self.rms_default > self.rms_noref

    @property
    def beats_oracle(self) -> bool:
        return self.rms_default < self.rms_oracle

    @property
    def ratio_baro_frame(self) -> float:
        o = self.rms_oracle_baro_frame
        return self.rms_default_baro_frame / o if o > 0 else math.nan

    @property
    def beats_oracle_baro_frame(self) -> bool:
        return self.rms_default_baro_frame < self.rms_oracle_baro_frame


# ------------------------------------------------------------------------ metrics
def member_window(ds: Dataset, window_s: float = WINDOW_S) -> tuple[float, float]:
    """The datum window: the last ``window_s`` of the first rest when the record starts
    at rest, else the record's first ``window_s``."""
    t0 = float(ds.t[0])
    rests = ds.rest_intervals
    if rests and rests[0][0] <= t0 + 0.5:
        a, b = rests[0]
        return max(a, b - window_s), b
    return t0, t0 + window_s


def _centred_mean(t: np.ndarray, x: np.ndarray, half_s: float) -> np.ndarray:
    lo = np.searchsorted(t, t - half_s, side="left")
    hi = np.searchsorted(t, t + half_s, side="right")
    cs = np.concatenate([[0.0], np.cumsum(x)])
    out: np.ndarray = (cs[hi] - cs[lo]) / (hi - lo)
    return out


def barometric_height(ds: Dataset, with_reference: bool) -> np.ndarray:
    """The barometer's height at its sample times in the truth's frame (module docstring),
    averaged over ±``AFTER_GAP_BARO_MEAN_S``: the weather removed when the run observes it
    (its reference, when ``with_reference``, or GNSS)."""
    observed = weather_observed(ds) if with_reference else ds.gnss is not None
    z = oracle_baro_height(ds, remove_weather=observed)
    return _centred_mean(ds.baro[:, 0], z, AFTER_GAP_BARO_MEAN_S)


def after_gap_error(ds: Dataset, track: ev.Track, window: tuple[float, float],
                    with_reference: bool = True) -> tuple[float, int]:
    """The largest |height − barometric height| over the rows after each logging gap that
    carry a height (NaN without a gap), and the number of rows after a gap that do not
    (σ ≥ ``UNKNOWN_STD_M``)."""
    gaps = ds.meta.get("gaps", [])
    if not gaps:
        return math.nan, 0
    t = ds.t
    ok = np.isfinite(track.height)
    m = (t >= window[0]) & (t <= window[1]) & ok
    if not m.any():
        return math.inf, 0
    offset = float(track.height[m].mean() - ds.truth[m, 1].mean())
    zb = barometric_height(ds, with_reference)
    std = track.std if track.std is not None else np.zeros_like(track.height)
    known = std < UNKNOWN_STD_M
    worst = 0.0
    unknown = 0
    for _, g1 in gaps:
        rows = t >= g1
        if not rows.any():
            continue
        if not ok[rows].all():
            return math.inf, unknown
        unknown += int((rows & ~known).sum())
        rows &= known
        if not rows.any():
            continue
        d = track.height[rows] - offset - np.interp(t[rows], ds.baro[:, 0], zb)
        worst = max(worst, float(np.abs(d).max()))
    return worst, unknown


def barometer_frame(ds: Dataset) -> Dataset:
    """``ds`` with the truth moved to the barometer's frame: true height + thermal drift
    + prop wash + ground effect (the offsets no sensor of the vehicle observes)."""
    x = ds.extras
    d = x["baro_thermal_m"] + x["baro_prop_wash_m"] + x["baro_ground_effect_m"]
    out = copy.copy(ds)
    out.truth = ds.truth.copy()
    if len(ds.baro):
        out.truth[:, 1] += np.interp(ds.t, ds.baro[:, 0], d)
    return out


def member_config(ds: Dataset, calibration: AccelCalibration | None,
                  base: EstimatorConfig | None = None) -> EstimatorConfig:
    """The default configuration (or a copy of ``base``: a variant measured on the
    population), with the member's static calibration if it had one — always the member's,
    never one the base configuration carries."""
    cfg = EstimatorConfig() if base is None else copy.deepcopy(base)
    cfg.calibration = calibration
    return cfg


# ------------------------------------------------------------------------ runner
def evaluate_member(ds: Dataset, params: MemberParams,
                    base: EstimatorConfig | None = None) -> MemberResult:
    """Run the four filters on a built member and measure them (the default filter, and
    the same without the reference, configured by :func:`member_config` from ``base``)."""
    res = MemberResult(params.name, params.family, params.seed, params.case, params.summary(),
                       rows=len(ds.imu), has_reference=ds.reference is not None)
    cal = ev.static_calibration(ds, params.seed) if params.calibrated else None
    window = member_window(ds)
    track, _ = ev.run_default(ds, member_config(ds, cal, base))
    m = ev.metrics(ds, track, window)
    res.rms_default, res.nees = m.rms, m.nees
    std = track.std if track.std is not None else np.full_like(track.height, np.nan)
    started = np.isfinite(track.height) | np.isfinite(std)
    if started.any():
        first = int(np.argmax(started))
        bad = ~(np.isfinite(track.height[first:]) & np.isfinite(std[first:]))
        res.nonfinite_rows = int(bad.sum())
    else:
        res.nonfinite_rows = len(track.height)
    res.after_gap_m, res.after_gap_unknown_rows = after_gap_error(ds, track, window,
                                                                  with_reference=True)
    if ds.reference is not None:
        noref, _ = ev.run_default(ds, member_config(ds, cal, base), with_reference=False)
        res.rms_noref = ev.metrics(ds, noref, window).rms
    res.rms_paper = ev.metrics(ds, ev.run_paper(ds, cal), window).rms
    h, s = run_oracle(ds, window)
    oracle = ev.Track(ds.t.copy(), h, s)
    mo = ev.metrics(ds, oracle, window)
    res.rms_oracle, res.nees_oracle = mo.rms, mo.nees
    if weather_observed(ds):
        res.rms_oracle_untold = res.rms_oracle
    else:
        hu, su = run_oracle(ds, window, told_weather=False)
        res.rms_oracle_untold = ev.metrics(ds, ev.Track(ds.t.copy(), hu, su), window).rms
    framed = barometer_frame(ds)
    res.rms_default_baro_frame = ev.metrics(framed, track, window).rms
    res.rms_oracle_baro_frame = ev.metrics(framed, oracle, window).rms
    return res


def run_member(name: tuple[str, int], base: EstimatorConfig | None = None) -> MemberResult:
    """Build and run member ``(family, seed)`` (``base``: see :func:`member_config`); an
    exception becomes ``error`` (the benchmark reports it rather than dying)."""
    family, seed = name
    t0 = time.perf_counter()
    try:
        mb = member(family, seed)
        res = evaluate_member(mb.dataset, mb.params, base)
    except Exception as exc:  # a broken member is reported, the others still run
        p = draw(family, seed)
        res = MemberResult(p.name, family, seed, p.case, p.summary(),
                           error=f"{type(exc).__name__}: {exc}")
        res.error += " | " + traceback.format_exc(limit=3).replace("\n", " ")
    res.seconds = time.perf_counter() - t0
    return res


def _pool_map(fn: Callable[[tuple[str, int]], Any], names: list[tuple[str, int]],
              processes: int, progress: bool, desc: str) -> list[Any]:
    """``fn`` over the members on a pool of ``processes`` (1: in this process), with a
    progress bar on stderr; results in the order of ``names``."""
    bar: Callable[[Iterable], Iterable]
    if progress and tqdm is not None:
        def bar(it: Iterable) -> Iterable:
            wrapped: Iterable = tqdm(it, total=len(names), desc=desc, unit="member",
                                     file=sys.stderr, smoothing=0.05)
            return wrapped
    else:
        def bar(it: Iterable) -> Iterable:
            return it
    if processes <= 1 or len(names) <= 1:
        return list(bar(map(fn, names)))
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        return list(bar(pool.imap(fn, names, chunksize=1)))


def run_population(names: Iterable[tuple[str, int]], processes: int = 2,
                   progress: bool = True, base: EstimatorConfig | None = None
                   ) -> list[MemberResult]:
    """Run the members on a pool of ``processes`` (1: in this process), with a progress
    bar on stderr; results in (family, seed) order."""
    return _pool_map(functools.partial(run_member, base=base), list(names), processes,
                     progress, "population")


def run_budget_member(name: tuple[str, int], base: EstimatorConfig | None = None
                      ) -> BudgetResult:
    """Member ``(family, seed)`` through the budget (:mod:`fusion.sim.budget`); an
    exception becomes ``error``."""
    family, seed = name
    try:
        mb = member(family, seed)
        ds, p = mb.dataset, mb.params
        cal = ev.static_calibration(ds, p.seed) if p.calibrated else None
        return member_budget(ds, p, lambda: member_config(ds, cal, base), member_window(ds))
    except Exception as exc:  # a broken member is reported, the others still run
        p = draw(family, seed)
        return BudgetResult(p.name, family, p.case, error=f"{type(exc).__name__}: {exc}")


def budget(n: int = 200, processes: int = 2, progress: bool = True,
           base: EstimatorConfig | None = None) -> str:
    """The budget of the first ``n`` members, as a report."""
    t0 = time.perf_counter()
    results = _pool_map(functools.partial(run_budget_member, base=base), population(n),
                        processes, progress, "budget")
    return budget_report(results, time.perf_counter() - t0)


# ------------------------------------------------------------------------ report
def _fmt(x: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def _share(flags: list[bool]) -> str:
    return "–" if not flags else f"{sum(flags)}/{len(flags)} ({sum(flags) / len(flags):.0%})"


def _names(rs: list[MemberResult], limit: int = 40) -> str:
    names = [r.name for r in rs]
    more = f" … and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more if names else "none"


def family_row(label: str, rs: list[MemberResult]) -> str:
    ok = [r for r in rs if not r.error]
    ratios = np.array([r.ratio for r in ok if math.isfinite(r.ratio)])
    told = np.array([r.ratio_untold for r in ok if math.isfinite(r.ratio_untold)])
    framed = np.array([r.ratio_baro_frame for r in ok if math.isfinite(r.ratio_baro_frame)])
    nees = np.array([r.nees for r in ok if math.isfinite(r.nees)])
    lo, hi = NEES_RANGE
    outside = [r for r in ok if not (lo <= r.nees <= hi)]
    outside_oracle = [r for r in ok if not (lo <= r.nees_oracle <= hi)]
    unknown = sum(r.after_gap_unknown_rows for r in ok)
    gaps = [r.after_gap_m for r in ok if not math.isnan(r.after_gap_m)]
    goal = GOALS["after_gap_m"]
    gap_text = (f"{_fmt(max(gaps))} ({sum(g > goal for g in gaps)}/{len(gaps)} > {goal:g} m;"
                f" {unknown} rows σ ≥ {UNKNOWN_STD_M:g} m)" if gaps else "–")
    nees_text = f"{_fmt(nees.min())} – {_fmt(nees.max())}" if nees.size else "–"
    return (
        f"| {label} | {len(rs)} | {_fmt(np.median(ratios)) if ratios.size else '–'} | "
        f"{_fmt(ratios.max()) if ratios.size else '–'} | "
        f"{_fmt(np.median(told)) if told.size else '–'} / "
        f"{_fmt(told.max()) if told.size else '–'} | "
        f"{_share([r.worse_than_paper for r in ok])} | "
        f"{_share([r.worse_with_reference for r in ok if r.has_reference])} | "
        f"{nees_text} | {len(outside)} ({len(outside_oracle)}) | {gap_text} | "
        f"{sum(r.beats_oracle for r in ok)} / {sum(r.beats_oracle_baro_frame for r in ok)} | "
        f"{_fmt(np.median(framed)) if framed.size else '–'} / "
        f"{_fmt(framed.max()) if framed.size else '–'} | {len(rs) - len(ok)} |"
    )


def report(results: list[MemberResult], worst: int = 10, seconds: float | None = None,
           processes: int | None = None) -> str:
    """The Markdown report of a population run (module docstring)."""
    fams = [f for f in FAMILIES if any(r.family == f for r in results)]
    run = (f" in {seconds:.0f} s on {processes} process{'es' if processes != 1 else ''}"
           if seconds is not None else "")
    lines = [
        f"Population of {len(results)} members ({', '.join(fams)}){run}. RMS of the relative "
        f"height error (datum: the last {WINDOW_S:g} s of the first rest, or the first "
        f"{WINDOW_S:g} s of a record that starts moving); ratio = default / oracle. Goals: "
        f"median ≤ {GOALS['median_ratio']}×, worst ≤ {GOALS['worst_ratio']}×, none worse than "
        f"PaperFilter, none worse with the reference, NEES in [{NEES_RANGE[0]}, "
        f"{NEES_RANGE[1]}] everywhere, after a gap no row more than "
        f"{GOALS['after_gap_m']:g} m from the barometer. The oracle is told the weather; "
        "beside, the ratio to the same oracle with the weather left in its barometer where "
        "no reference or GNSS observes it, as it is in ours (tighter there, not a strict "
        "bound: its offset is a random walk, the weather a trend). \"NEES "
        "outside\" in brackets: the oracle's own count — one member's NEES is one draw of "
        "a few slow errors, so the true model's filter misses [0.5, 2] on a share too. "
        "\"Baro frame\": the same errors "
        "against the true height plus the barometer offsets no sensor observes (thermal "
        "drift, prop wash, ground effect), where the oracle is a bound on every member; "
        "against the true height a filter whose own errors (a wrong scale, the weather) "
        "happen to cancel those offsets can come out below it (see fusion/sim/oracle.py).",
        "",
        "| family | members | median RMS/oracle | worst RMS/oracle | "
        "median / worst ÷ oracle, weather unobserved left in | worse than PaperFilter | "
        "worse with reference | NEES range | NEES outside (oracle's) | after-gap worst (m) | "
        "beats oracle (truth / baro frame) | baro frame median / worst ratio | failed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in fams:
        lines.append(family_row(f, [r for r in results if r.family == f]))
    lines.append(family_row("all", results))
    ok = [r for r in results if not r.error]
    lines += ["", "| family | median RMS default (m) | median RMS oracle (m) | "
              "median RMS PaperFilter (m) | median RMS without reference (m) |",
              "|---|---|---|---|---|"]
    for f in fams:
        rs = [r for r in ok if r.family == f]
        med = [finite_median([getattr(r, k) for r in rs])
               for k in ("rms_default", "rms_oracle", "rms_paper", "rms_noref")]
        lines.append(f"| {f} | " + " | ".join(_fmt(v, 3) for v in med) + " |")
    lines += ["", "NEES outside [0.5, 2]:"]
    for f in fams:
        rs = [r for r in ok if r.family == f and not (NEES_RANGE[0] <= r.nees <= NEES_RANGE[1])]
        lines.append(f"- {f}: {_names(rs)}")
    beaten = [r for r in ok if r.beats_oracle]
    lines.append(f"\nDefault filter below the oracle: {_names(beaten)}; in the barometer's "
                 f"frame: {_names([r for r in ok if r.beats_oracle_baro_frame])}")
    cases = sorted({r.case for r in ok})
    lines += ["", "Median RMS / oracle by special case: " + "; ".join(
        f"{c} {_fmt(finite_median([r.ratio for r in ok if r.case == c]))}"
        for c in cases)]
    failed = [r for r in results if r.error]
    if failed:
        lines += ["", "Failed members:"] + [f"- {r.name}: {r.error[:300]}" for r in failed]
    lines += ["", f"Worst {worst} by RMS / oracle (reproduce: `python -m fusion.benchmark "
              "--member FAMILY:SEED`):", "",
              "| member | RMS default (m) | oracle (m) | ratio | PaperFilter (m) | "
              "no reference (m) | NEES | after gap (m) | parameters |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(ok, key=lambda r: -r.ratio if math.isfinite(r.ratio) else -math.inf)[:worst]:
        lines.append(
            f"| {r.name} | {_fmt(r.rms_default, 3)} | {_fmt(r.rms_oracle, 3)} | "
            f"{_fmt(r.ratio)} | {_fmt(r.rms_paper, 3)} | {_fmt(r.rms_noref, 3)} | "
            f"{_fmt(r.nees)} | {_fmt(r.after_gap_m)} | {r.summary} |")
    return "\n".join(lines)


def member_report(r: MemberResult) -> str:
    """All figures of one member."""
    return "\n".join([
        f"{r.name} ({r.case}): {r.summary}",
        f"  rows {r.rows}, reference {'yes' if r.has_reference else 'no'}, {r.seconds:.1f} s",
        f"  RMS default {_fmt(r.rms_default, 4)} m, without reference {_fmt(r.rms_noref, 4)} m, "
        f"PaperFilter {_fmt(r.rms_paper, 4)} m, oracle {_fmt(r.rms_oracle, 4)} m, "
        f"ratio {_fmt(r.ratio, 3)}; barometer frame: default "
        f"{_fmt(r.rms_default_baro_frame, 4)} m, oracle {_fmt(r.rms_oracle_baro_frame, 4)} m",
        f"  oracle with an unobserved weather left in {_fmt(r.rms_oracle_untold, 4)} m, "
        f"ratio {_fmt(r.ratio_untold, 3)}; NEES {_fmt(r.nees, 3)} "
        f"(oracle {_fmt(r.nees_oracle, 3)}), "
        f"after gap {_fmt(r.after_gap_m, 3)} m ({r.after_gap_unknown_rows} rows unknown), "
        f"non-finite rows {r.nonfinite_rows}" + (f"\n  ERROR {r.error}" if r.error else ""),
    ])


def population_report(n: int = 200, processes: int = 2, progress: bool = True,
                      worst: int = 10, base: EstimatorConfig | None = None) -> str:
    """Run the first ``n`` members and return the report (the function the CLIs call)."""
    t0 = time.perf_counter()
    results = run_population(population(n), processes, progress, base)
    return report(results, worst, time.perf_counter() - t0, processes)


def write_section(path: Path, key: str, body: str) -> None:
    """Replace (or append) the section between ``<!-- key:begin -->`` and ``<!-- key:end -->``."""
    begin, end = f"<!-- {key}:begin -->", f"<!-- {key}:end -->"
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    block = f"{begin}\n{body}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _m: block, text)
    else:
        text = text + "\n" + block + "\n"
    path.write_text(text, encoding="utf-8")


def main(argv: list[str] | None = None, base: EstimatorConfig | None = None,
         command: str | None = None) -> int:
    """The command line. ``base``: the configuration variant to measure (the default
    configuration when None; ``heightfuse bench accuracy --population N --config FILE``
    reads one from TOML), ``command`` the command written above the report with
    ``--write`` (default: this module's own)."""
    ap = argparse.ArgumentParser(prog="python -m fusion.benchmark",
                                 description="the randomised population accuracy benchmark")
    ap.add_argument("--members", type=int, default=200, help="population size (default 200)")
    ap.add_argument("--member", action="append", metavar="FAMILY:SEED",
                    help="run only this member and print all its figures (repeatable)")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--worst", type=int, default=10)
    ap.add_argument("--write", metavar="FILE", help="write the report into FILE (BENCHMARKS.md)")
    ap.add_argument("--quiet-progress", action="store_true")
    ap.add_argument("--budget", action="store_true",
                    help="the budget instead: the default filter told one piece of the "
                         "oracle's knowledge at a time (fusion/sim/budget.py)")
    args = ap.parse_args(argv)
    if args.member:
        try:
            names = [parse_member(m) for m in args.member]
        except ValueError as exc:
            ap.error(str(exc))
        for r in run_population(names, args.processes, not args.quiet_progress, base):
            print(member_report(r))
        return 0
    if args.members < 1:
        ap.error("--members must be >= 1")
    if args.budget:
        text = budget(args.members, args.processes, not args.quiet_progress, base)
        key, flags = BUDGET_KEY, f"--budget --members {args.members}"
    else:
        text = population_report(args.members, args.processes, not args.quiet_progress,
                                 args.worst, base)
        key, flags = SECTION_KEY, f"--members {args.members}"
    print(text)
    if args.write:
        cmd = command or f"`python -m fusion.benchmark {flags}`"
        write_section(Path(args.write), key, f"Command: {cmd}\n\n{text}")
        print(f"written to {args.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
