"""Where the default filter's distance to the oracle goes: the population benchmark's
budget.

The oracle (:mod:`fusion.sim.oracle`) is told what no sensor of the vehicle says. This
budget runs the default filter (:class:`fusion.estimator.Estimator`, default configuration)
on each population member again, told **one piece** of that knowledge at a time, and then
all of them together, and reports the median ratio of its RMS to the oracle's (the same
measure as :mod:`fusion.benchmark`). What one piece buys is what learning it better could
buy at most; what is left with everything told is the filter's structure — its models of
the offsets (random walks, where the simulator has fronts and thermal curves), its rest
detector against the true rest intervals, its start, its gaps.

The pieces (:data:`TOLD`), each a function ``(config, params, dataset) → (dataset,
estimator type)`` that may change the configuration in place:

* ``air_temperature`` — the true air temperature (``[site] air_temperature_c``): the
  barometric scale, which the filter otherwise learns over excursions with the motors off
  and carries as a consider state in flight;
* ``calibration`` — the accelerometer's true bias at the start, gains and local g, with a
  σ of 10⁻⁴ m/s² (the bias's random walk stays unknown);
* ``attitude`` — the true attitude at every IMU sample instead of the AHRS's, and an
  inclination σ of 10⁻⁴ rad;
* ``noise`` — the barometers' true white noise (quantisation included), not learned;
* ``offset_power`` — the random walks of the barometer's drift and of the weather set to
  the true local powers of the simulator's offsets (:func:`fusion.sim.oracle.baro_offset_power`,
  :func:`weather_power`; the oracle's ``q_d``), averaged over the record;
* ``rests`` — the true rest intervals (:class:`ToldRest`): a zero-velocity update every
  ``interval_s`` inside them, none outside, every one fused (the oracle's rest model).

Run: ``python -m fusion.benchmark --budget --members 200`` (about 10 runs per member).
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fusion import evaluation as ev
from fusion.config import EstimatorConfig, ZeroVelocityConfig
from fusion.estimator import Estimator
from fusion.filters.height import Innovation
from fusion.imu_model import AccelCalibration
from fusion.numeric import finite_median
from fusion.sim.dataset import Dataset
from fusion.sim.oracle import baro_offset_power, run_oracle, weather_observed, weather_power
from fusion.sim.population import MemberParams
from fusion.sources.zero_velocity.control import RestDetector, ZuptDecision

TOLD_BIAS_STD_MPS2 = 1e-4
TOLD_TILT_STD_RAD = 1e-4
MIN_RANDOM_WALK = 1e-4  # m/√s: the told random walks are never exactly zero
REST_MARGIN_S = 0.05  # the told rests start and end this far inside the true intervals

Told = Callable[[EstimatorConfig, MemberParams, Dataset], tuple[Dataset, type[Estimator]]]


class ToldRest(RestDetector):
    """A rest detector told the true rest intervals: a zero-velocity update is due every
    ``interval_s`` inside them (``REST_MARGIN_S`` inside each end), never outside, and
    every one is fused. The detector's own tests still run (its climb rate and creep
    watch feed the estimator as they do by default), but they decide nothing."""

    __slots__ = ("_ends", "_starts")

    def __init__(self, cfg: ZeroVelocityConfig,
                 intervals: Sequence[tuple[float, float]]) -> None:
        super().__init__(cfg)
        iv = sorted((a + REST_MARGIN_S, b - REST_MARGIN_S) for a, b in intervals
                    if b - a > 2.0 * REST_MARGIN_S)
        self._starts = [a for a, _ in iv]
        self._ends = [b for _, b in iv]

    def _interval(self, t: float) -> float | None:
        """The start of the told interval holding t, or None."""
        i = bisect.bisect_right(self._starts, t) - 1  # the last start ≤ t
        if i >= 0 and t <= self._ends[i]:
            return self._starts[i]
        return None

    def sample(self, t: float, e: float, gyro_norm2: float,
               sigmas: Callable[[], tuple[float, float]]) -> bool:
        last = self.last_zupt_t
        super().sample(t, e, gyro_norm2, sigmas)  # its statistics only
        self.last_zupt_t = last
        start = self._interval(t)
        if start is None:
            self.still_since = math.inf
            return False
        # at rest "since" the told start, as far as the rest of the estimator asks
        self.still_since = min(start, t - self.cfg.min_duration_s)
        if t - self.last_zupt_t >= self.cfg.interval_s:
            self.last_zupt_t = t
            return True
        return False

    def decide(self, t: float, inn: Innovation) -> ZuptDecision:
        self.status.record(t, 0.0, inn.r, inn.nu, inn.s, math.inf)
        self.status.innovation_rejected = False
        return ZuptDecision.FUSE


def told_rest_estimator(intervals: Sequence[tuple[float, float]]) -> type[Estimator]:
    """An :class:`Estimator` whose rest detector is a :class:`ToldRest` on ``intervals``."""
    spans = list(intervals)

    class ToldRestEstimator(Estimator):
        def __init__(self, config: EstimatorConfig | None = None) -> None:
            super().__init__(config)
            self.rest = ToldRest(self.config.zero_velocity, spans)

    return ToldRestEstimator


# ------------------------------------------------------------------ the pieces
def told_nothing(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
                 ) -> tuple[Dataset, type[Estimator]]:
    """The default filter as it is (the budget's first column)."""
    return ds, Estimator


def told_air_temperature(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
                         ) -> tuple[Dataset, type[Estimator]]:
    cfg.site.air_temperature_c = p.air_temperature_c
    return ds, Estimator


def told_calibration(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
                     ) -> tuple[Dataset, type[Estimator]]:
    m = ds.meta
    b = [float(x) for x in m["accel_bias_mps2"]]
    g = [float(x) for x in m["accel_gain"]]
    cfg.calibration = AccelCalibration(bias=(b[0], b[1], b[2]), gain=(g[0], g[1], g[2]),
                                       gravity=float(m["gravity_mps2"]),
                                       source="told (the simulation's truth)")
    cfg.filter.accel_bias_calibrated_std_mps2 = TOLD_BIAS_STD_MPS2
    return ds, Estimator


def told_attitude(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
                  ) -> tuple[Dataset, type[Estimator]]:
    cfg.filter.tilt_error_std_rad = TOLD_TILT_STD_RAD
    att = np.column_stack([ds.imu[:, 0], ds.truth_attitude])
    return dataclasses.replace(ds, attitude=att), Estimator


def told_noise(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
               ) -> tuple[Dataset, type[Estimator]]:
    cfg.baro.noise_m = math.hypot(p.baro_noise_m, p.baro_resolution_m / math.sqrt(12.0))
    cfg.baro.learn_noise = False
    cfg.reference.noise_m = math.hypot(p.reference_noise_m,
                                       p.reference_resolution_m / math.sqrt(12.0))
    cfg.reference.learn_noise = False
    return ds, Estimator


def told_offset_power(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
                      ) -> tuple[Dataset, type[Estimator]]:
    q_d = float(np.mean(baro_offset_power(ds))) if ds.t.size else 0.0
    q_w = float(np.mean(weather_power(ds))) if ds.t.size else 0.0
    cfg.filter.baro_drift_m_per_sqrt_s = max(math.sqrt(max(q_d, 0.0)), MIN_RANDOM_WALK)
    cfg.filter.weather_m_per_sqrt_s = max(math.sqrt(max(q_w, 0.0)), MIN_RANDOM_WALK)
    return ds, Estimator


def told_rests(cfg: EstimatorConfig, p: MemberParams, ds: Dataset
               ) -> tuple[Dataset, type[Estimator]]:
    return ds, told_rest_estimator(ds.rest_intervals)


TOLD: dict[str, Told] = {
    "air_temperature": told_air_temperature,
    "calibration": told_calibration,
    "attitude": told_attitude,
    "noise": told_noise,
    "offset_power": told_offset_power,
    "rests": told_rests,
}
ALL = "all"
DEFAULT = "default"


def told_all(cfg: EstimatorConfig, p: MemberParams, ds: Dataset,
             skip: Sequence[str] = ()) -> tuple[Dataset, type[Estimator]]:
    """Every piece of :data:`TOLD` but those in ``skip``, applied in order (the estimator
    type is the last one a piece chose other than the default)."""
    est: type[Estimator] = Estimator
    for name, fn in TOLD.items():
        if name in skip:
            continue
        ds, e = fn(cfg, p, ds)
        if e is not Estimator:
            est = e
    return ds, est


# ------------------------------------------------------------------ one member
@dataclass
class BudgetResult:
    """One member's RMS ratios to the oracle: ``ratios[name]`` for ``default``, each
    piece of :data:`TOLD` and ``all``; ``weather_observed``: the member has a sensor that
    observes the weather (a reference or GNSS; else the bound knows what no sensor says)."""

    name: str
    family: str
    case: str
    rms_oracle: float = math.nan
    ratios: dict[str, float] = field(default_factory=dict)
    weather_observed: bool = True
    error: str = ""


def member_budget(ds: Dataset, p: MemberParams, config: Callable[[], EstimatorConfig],
                  window: tuple[float, float],
                  pieces: Sequence[str] | None = None) -> BudgetResult:
    """The default filter on ``ds`` as it is (``config()``: a fresh default configuration
    with the member's own calibration), told each piece of ``pieces`` (default: all of
    :data:`TOLD`), and told all of those together; ratios to the oracle over ``window``."""
    res = BudgetResult(p.name, p.family, p.case, weather_observed=weather_observed(ds))
    h, s = run_oracle(ds, window)
    res.rms_oracle = ev.metrics(ds, ev.Track(ds.t.copy(), h, s), window).rms
    names = list(TOLD) if pieces is None else list(pieces)
    skip = tuple(n for n in TOLD if n not in names)
    runs: list[tuple[str, Told]] = [(DEFAULT, told_nothing), *((n, TOLD[n]) for n in names),
                                    (ALL, functools.partial(told_all, skip=skip))]
    for name, fn in runs:
        cfg = config()
        data, est = fn(cfg, p, ds)
        track, _ = ev.run_default(data, cfg, estimator_type=est)
        rms = ev.metrics(ds, track, window).rms
        res.ratios[name] = rms / res.rms_oracle if res.rms_oracle > 0 else math.nan
    return res


# ------------------------------------------------------------------ report
def budget_report(results: list[BudgetResult], seconds: float | None = None) -> str:
    """Markdown: per family, per special case and over all, the median ratio of RMS to the
    oracle for the default filter, told each piece alone, and told all of them."""
    ok = [r for r in results if not r.error]
    cols = [DEFAULT, *[n for n in TOLD if any(n in r.ratios for r in ok)], ALL]
    head = (f"Budget of {len(ok)} members"
            + (f" in {seconds:.0f} s" if seconds is not None else "")
            + ": median RMS / oracle of the default filter, told one piece of the oracle's"
            " knowledge at a time, and all of them (fusion/sim/budget.py). Lower is"
            " better; what a piece buys is the most that learning it better could buy.")
    lines = [head, "",
             "| members | n | " + " | ".join(c.replace("_", " ") for c in cols) + " |",
             "|---|---|" + "---|" * len(cols)]

    def row(label: str, rs: list[BudgetResult]) -> str:
        meds = [finite_median([r.ratios.get(c, math.nan) for r in rs]) for c in cols]
        return f"| {label} | {len(rs)} | " + " | ".join(f"{m:.2f}" for m in meds) + " |"

    families = sorted({r.family for r in ok})
    cases = sorted({r.case for r in ok})
    for fam in families:
        lines.append(row(fam, [r for r in ok if r.family == fam]))
    for case in cases:
        lines.append(row(f"case {case}", [r for r in ok if r.case == case]))
    lines.append(row("weather observed (reference or GNSS)",
                     [r for r in ok if r.weather_observed]))
    lines.append(row("weather not observed", [r for r in ok if not r.weather_observed]))
    lines.append(row("all", ok))
    failed = [r for r in results if r.error]
    if failed:
        lines += ["", "Failed: " + ", ".join(f"{r.name} ({r.error.split(' | ')[0]})"
                                             for r in failed)]
    return "\n".join(lines)


__all__ = [
    "ALL",
    "DEFAULT",
    "TOLD",
    "BudgetResult",
    "ToldRest",
    "budget_report",
    "member_budget",
    "told_all",
    "told_rest_estimator",
]
