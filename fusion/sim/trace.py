"""One population member taken apart over time: what the default filter believed, beside
what the simulation knows.

:func:`fusion.benchmark.run_member` condenses a member into a few figures (RMS, NEES,
ratios). To see *why* a member is far from its bound, one needs its history: the height
error of the default filter, of PaperFilter and of the oracle against the truth; the
filter's σ; the barometer's height and the true weather; the true rests; and, every
``step_s``, the filter's whole state with its σ beside the truth it estimates (height,
speed, weather) and what the rest detector was doing. :func:`trace_member` collects that
(pure computation, no I/O); ``heightfuse bench accuracy --member F:S --trace S --plot F``
prints and draws it.

The errors are :func:`fusion.evaluation.relative_error` over the member's datum window
(:func:`fusion.benchmark.member_window`), exactly as the benchmark measures them, and the
filter run is the benchmark's own (:func:`fusion.evaluation.run_default` with
:func:`fusion.benchmark.member_config`): the traced run's height is the benchmark's to the
bit, the tracing reads the state and changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fusion import evaluation as ev
from fusion.benchmark import member_config, member_window
from fusion.config import EstimatorConfig
from fusion.estimator import Estimator
from fusion.filters.height import STATE_NAMES
from fusion.sim.oracle import oracle_baro_height, run_oracle, weather_observed
from fusion.sim.population import member

FloatArray = np.ndarray


@dataclass(frozen=True)
class StateRow:
    """The filter's state at one IMU sample, beside the simulation's truth there."""

    t: float
    mean: tuple[float, ...]  # in the order of STATE_NAMES
    std: tuple[float, ...]
    at_rest: bool
    zupt_updates: int
    zupt_rejected: int
    zupt_creeps: int
    true_height: float  # relative to the datum window, as the height error is
    true_speed: float
    true_weather_m: float  # the barometer's height error from the weather (NaN: none)


@dataclass
class MemberTrace:
    name: str
    summary: str
    has_reference: bool
    t: FloatArray  # IMU times (s)
    truth: FloatArray  # true height, relative to the datum window (m)
    error: dict[str, FloatArray]  # "default", "paper", "oracle" (+ "no reference")
    std: FloatArray  # the default filter's σ of the height (m)
    baro_t: FloatArray
    baro_height: FloatArray  # the barometer's height at the true scale, relative to the
    # datum window, the weather removed where the member observes it (reference or GNSS)
    weather_m: FloatArray  # the barometer's height error from the weather, true (m; NaN:
    # not simulated); the filter's w state estimates it (from 0 at its start)
    rest_intervals: list[tuple[float, float]]
    window: tuple[float, float]
    states: list[StateRow] = field(default_factory=list)

    def rms(self, name: str) -> float:
        e = self.error[name]
        e = e[np.isfinite(e)]
        return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def _interp(t: float, x: FloatArray, y: FloatArray) -> float:
    return float(np.interp(t, x, y)) if x.size else math.nan


class _Sampler:
    """Reads an estimator's state every ``step_s`` (IMU time) into :class:`StateRow`."""

    def __init__(self, step_s: float, t: FloatArray, truth: FloatArray, speed: FloatArray,
                 baro_t: FloatArray, weather: FloatArray) -> None:
        self.step_s = step_s
        self.rows: list[StateRow] = []
        self._next = -math.inf
        self._t, self._truth, self._speed = t, truth, speed
        self._baro_t, self._weather = baro_t, weather

    def __call__(self, est: Estimator, t: float) -> None:
        flt = est.filter
        if flt is None or t < self._next:
            return
        self._next = t + self.step_s
        p = flt.covariance()
        st = est.stats
        self.rows.append(StateRow(
            t=t,
            mean=tuple(float(v) for v in flt.state()),
            std=tuple(math.sqrt(max(float(v), 0.0)) for v in np.diag(p)),
            at_rest=bool(est.rest.at_rest(t)),
            zupt_updates=st.zupt_updates, zupt_rejected=st.zupt_rejected,
            zupt_creeps=st.zupt_creeps,
            true_height=_interp(t, self._t, self._truth),
            true_speed=_interp(t, self._t, self._speed),
            true_weather_m=_interp(t, self._baro_t, self._weather),
        ))


def trace_member(family: str, seed: int, step_s: float = 1.0,
                 base: EstimatorConfig | None = None) -> MemberTrace:
    """Build member ``(family, seed)``, run the benchmark's filters on it and collect its
    history (module docstring). ``step_s``: the spacing of the state rows (> 0)."""
    if not step_s > 0.0:
        raise ValueError(f"step_s must be > 0, not {step_s}")
    mb = member(family, seed)
    ds, p = mb.dataset, mb.params
    cal = ev.static_calibration(ds, p.seed) if p.calibrated else None
    window = member_window(ds)
    t = ds.t.copy()
    m = (t >= window[0]) & (t <= window[1])
    truth = ds.truth[:, 1] - (ds.truth[m, 1].mean() if m.any() else ds.truth[0, 1])
    baro_t = ds.baro[:, 0].copy()
    weather = np.asarray(ds.extras.get("baro_weather_m", np.full(baro_t.size, np.nan)),
                         dtype=float)
    if weather.shape != baro_t.shape:
        weather = np.full(baro_t.size, np.nan)
    sampler = _Sampler(step_s, t, truth, ds.truth[:, 2], baro_t, weather)

    class Tracing(Estimator):
        """The default estimator, its state read after every IMU sample."""

        def imu(self, t: float, ax: float, ay: float, az: float, gx: float = 0.0,
                gy: float = 0.0, gz: float = 0.0) -> bool:
            ok = super().imu(t, ax, ay, az, gx, gy, gz)
            sampler(self, t)
            return ok

    track, _ = ev.run_default(ds, member_config(ds, cal, base), estimator_type=Tracing)
    errors = {"default": ev.relative_error(ds, track, window),
              "paper": ev.relative_error(ds, ev.run_paper(ds, cal), window)}
    h, s = run_oracle(ds, window)
    errors["oracle"] = ev.relative_error(ds, ev.Track(t, h, s), window)
    if ds.reference is not None:
        noref, _ = ev.run_default(ds, member_config(ds, cal, base), with_reference=False)
        errors["no reference"] = ev.relative_error(ds, noref, window)
    std = track.std if track.std is not None else np.full(t.size, np.nan)
    zb = oracle_baro_height(ds, remove_weather=weather_observed(ds))
    mb_ = (baro_t >= window[0]) & (baro_t <= window[1]) & np.isfinite(zb)
    zb = zb - (zb[mb_].mean() if mb_.any() else 0.0)
    return MemberTrace(p.name, p.summary(), ds.reference is not None, t, truth, errors,
                       np.asarray(std, dtype=float), baro_t, zb, weather,
                       list(ds.rest_intervals), window, sampler.rows)


def state_table(tr: MemberTrace, states: tuple[str, ...] = STATE_NAMES) -> str:
    """The state rows as a fixed-width table: per row the time, the truth (height, speed,
    weather), the rest detector, then each state's mean ± σ."""
    idx = [STATE_NAMES.index(s) for s in states]
    head = (f"{'t':>7} {'h true':>7} {'v true':>7} {'w true':>7} rest {'zupt':>6} "
            f"{'rej':>4} {'creep':>5} " + " ".join(f"{s:>15}" for s in states))
    out = [head]
    for r in tr.states:
        cells = " ".join(f"{r.mean[i]:+8.3f}±{r.std[i]:<6.3f}" for i in idx)
        out.append(f"{r.t:7.1f} {r.true_height:+7.2f} {r.true_speed:+7.3f} "
                   f"{r.true_weather_m:+7.2f} {'  yes' if r.at_rest else '   no'} "
                   f"{r.zupt_updates:6d} {r.zupt_rejected:4d} {r.zupt_creeps:5d} {cells}")
    return "\n".join(out)
