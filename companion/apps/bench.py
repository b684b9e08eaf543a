"""``heightfuse bench``: figures that are measured, not asserted.

* ``bench accuracy`` — per scenario (the paper's two experiments with paper-grade sensors,
  the 20-minute multicopter flight): RMS, max and p95 height error of the default filter,
  of PaperFilter and of the oracle (the noise limit), over several noise seeds, the ratio
  to the oracle, NEES (is σ honest?), the staircase's upper floor, and with ``--budget``
  the error budget (each error source removed in turn). ``--write`` puts the tables into
  BENCHMARKS.md between markers. ``--population N``: the randomised population instead
  (:mod:`fusion.benchmark`); ``--member FAMILY:SEED``: one of its members, all its
  figures, with ``--trace S`` the filter's state every S seconds beside the truth and
  with ``--plot DIR`` its picture (:mod:`fusion.sim.trace`).
* ``bench speed`` — the default filter's cost per IMU sample (µs, median over a long run).
* ``bench replay`` / ``bench live`` / ``bench attack`` — see
  :mod:`companion.apps.bench_replay`, :mod:`companion.apps.bench_live`,
  :mod:`companion.apps.bench_attack`.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.apps.argtypes import positive_float, positive_int
from companion.config import load_config
from companion.errors import UsageError
from companion.output import plots
from companion.output.files import check_writable, write_error
from fusion import evaluation as ev
from fusion.benchmark import main as population_main
from fusion.benchmark import member_report, run_member, write_section
from fusion.calibration import SIX_FACES, assess, simulate_static_session
from fusion.estimator import Estimator
from fusion.imu_model import AccelCalibration
from fusion.sim import SCENARIOS, ErrorSources
from fusion.sim.dataset import Dataset
from fusion.sim.population import parse_member
from fusion.sim.trace import state_table, trace_member
from fusion.static_detect import StillConfig, clean_imu, find_still_segments

BUDGET_SOURCES = (
    "inclination", "accel_bias", "gain", "wrong_g", "baro_noise", "weather", "prop_wash",
    "thermal_drift", "vibration", "bias_instability",
)
# the goals of the accuracy benchmark
GOAL_RATIO = 1.3
GOAL_STAIR_M = 0.05
GOAL_FLIGHT_RMS_M = 0.15


@dataclass
class Run:
    default: ev.Metrics
    paper: ev.Metrics
    oracle: ev.Metrics
    plateau: float = math.nan


def _dataset(name: str, seed: int, duration: float, errors: ErrorSources | None = None
             ) -> Dataset:
    kw = {"duration_s": duration} if name == "multicopter" else {}
    return SCENARIOS[name](seed=seed, errors=errors, **kw)


def _calibration(name: str, ds: Dataset, seed: int) -> AccelCalibration | None:
    # the paper calibrated before each experiment; the flight uses the autopilot's data as is
    return ev.static_calibration(ds, seed) if name.startswith("paper") else None


def run_scenario(name: str, seed: int, duration: float) -> Run:
    ds = _dataset(name, seed, duration)
    cal = _calibration(name, ds, seed)
    track, _ = ev.run_default(ds, ev.default_config(ds, cal))
    run = Run(
        default=ev.metrics(ds, track),
        paper=ev.metrics(ds, ev.run_paper(ds, cal)),
        oracle=ev.metrics(ds, ev.run_oracle(ds)),
    )
    if name == "paper_exp2":
        tops = ev.plateau_heights(ds, track)[:2]  # the two rests on the upper floor
        run.plateau = float(np.mean(tops))
    return run


def _ms(values: list[float]) -> str:
    a = np.array(values)
    return f"{a.mean():.3f} ± {a.std():.3f}"


def accuracy_table(
    names: list[str], seeds: int, duration: float, progress: bool
) -> tuple[str, bool]:
    """The accuracy table (Markdown) and whether every goal was met."""
    lines = [
        f"Seeds 0–{seeds - 1} per scenario (mean ± std over seeds); heights relative to the "
        "mean over the last 5 s of the first rest. Oracle: perfect bias, gain, g, attitude, "
        "weather and barometer drift; same noise. NEES: mean (error/σ)² of the default "
        "filter (1 = honest σ).",
        "",
        "| scenario | filter | RMS (m) | p95 (m) | max (m) | RMS / oracle | NEES |",
        "|---|---|---|---|---|---|---|",
    ]
    ok = True
    notes = []
    for name in names:
        runs = []
        for seed in range(seeds):
            if progress:
                print(f"  {name} seed {seed}", file=sys.stderr)
            runs.append(run_scenario(name, seed, duration))
        o_rms = np.mean([r.oracle.rms for r in runs])
        for label, key in (("default", "default"), ("PaperFilter", "paper"), ("oracle", "oracle")):
            ms = [getattr(r, key) for r in runs]
            ratio = np.mean([m.rms for m in ms]) / o_rms
            nees_text = _ms([m.nees for m in ms]) if key == "default" else ""
            lines.append(
                f"| {name} | {label} | {_ms([m.rms for m in ms])} | {_ms([m.p95 for m in ms])} "
                f"| {_ms([m.max for m in ms])} | {ratio:.2f} | {nees_text} |"
            )
        d_rms = np.mean([r.default.rms for r in runs])
        p_rms = np.mean([r.paper.rms for r in runs])
        nees = np.mean([r.default.nees for r in runs])
        goals = [("better than PaperFilter", d_rms < p_rms), ("NEES in [0.5, 2]", 0.5 <= nees <= 2)]
        if name.startswith("paper"):
            goals.append((f"RMS ≤ {GOAL_RATIO}× oracle", d_rms <= GOAL_RATIO * o_rms))
        if name == "paper_exp2":
            top = np.mean([r.plateau for r in runs])
            goals.append((f"upper floor {top:.3f} m vs 3.42 m (±{GOAL_STAIR_M})",
                          abs(top - 3.42) <= GOAL_STAIR_M))
        if name == "multicopter":
            goals.append((f"RMS ≤ {GOAL_FLIGHT_RMS_M} m", d_rms <= GOAL_FLIGHT_RMS_M))
        for text, met in goals:
            notes.append(f"- {name}: {text}: **{'met' if met else 'not met'}**")
            ok &= met
    return "\n".join([*lines, "", "Goals:", *notes]), ok


def _budget_rms(name: str, errors: ErrorSources, seeds: int, duration: float) -> float:
    vals = []
    for seed in range(seeds):
        ds = _dataset(name, seed, duration, errors)
        cal = _calibration(name, ds, seed)
        track, _ = ev.run_default(ds, ev.default_config(ds, cal))
        vals.append(ev.metrics(ds, track).rms)
    return float(np.mean(vals))


def budget_table(names: list[str], seeds: int, duration: float, progress: bool) -> str:
    """Each error source's share: RMS with all sources minus RMS without that one."""
    lines = [
        "Default filter RMS (m) with every error source, and with one removed at a time "
        f"(seeds 0–{seeds - 1}); share = the drop in mean-square error when it is removed.",
        "",
        "| scenario | all sources | " + " | ".join(f"−{s}" for s in BUDGET_SOURCES) + " |",
        "|---|---|" + "---|" * len(BUDGET_SOURCES),
    ]
    for name in names:
        if progress:
            print(f"  budget {name}", file=sys.stderr)
        full = _budget_rms(name, ErrorSources(), seeds, duration)
        cells = []
        for src in BUDGET_SOURCES:
            r = _budget_rms(name, ErrorSources().without(src), seeds, duration)
            share = max(0.0, 1.0 - r * r / (full * full)) if full > 0 else 0.0
            cells.append(f"{r:.3f} ({share:.0%})")
        lines.append(f"| {name} | {full:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_sample_cost(duration: float = 1200.0) -> dict[str, float]:
    """µs per IMU sample of the default estimator: the IMU call alone (median, p99) and the
    whole feed (every stream) divided by the IMU samples."""
    ds = _dataset("multicopter", 0, duration)
    est_cfg = ev.default_config(ds)
    est = Estimator(est_cfg)
    _, kind, idx = ev._events(ds, True)
    assert ds.reference is not None  # the multicopter flight has a ground reference
    imu, att, baro, ref = (ds.imu.tolist(), ds.attitude.tolist(), ds.baro.tolist(),
                           ds.reference.tolist())
    times = np.empty(len(imu))
    clock = time.perf_counter_ns
    t_all = time.perf_counter()
    for k, i in zip(kind.tolist(), idx.tolist(), strict=True):
        if k == 1:
            r = imu[i]
            t0 = clock()
            est.imu(r[0], r[1], r[2], r[3], r[4], r[5], r[6])
            times[i] = clock() - t0
        elif k == 0:
            r = att[i]
            est.attitude(r[0], r[1], r[2], r[3])
        elif k == 2:
            r = baro[i]
            est.baro(r[0], r[1], r[2])
        elif k == 3:
            r = ref[i]
            est.reference(r[0], r[1], r[2])
        else:
            est.set_armed(float(ds.armed[i, 0]), bool(ds.armed[i, 1]))
    total = time.perf_counter() - t_all
    return {
        "imu_median_us": float(np.median(times) / 1e3),
        "imu_p99_us": float(np.percentile(times, 99) / 1e3),
        "all_streams_us_per_imu_sample": total / len(imu) * 1e6,
        "imu_samples": float(len(imu)),
    }


# ---------------------------------------------------------------------------------- CLI
def _members(args: argparse.Namespace) -> int:
    """``--member FAMILY:SEED``: each member's figures, and with ``--trace S`` its state
    every S seconds beside the truth, with ``--plot DIR`` its picture
    (``DIR/FAMILY_SEED.png``; :mod:`fusion.sim.trace`)."""
    try:
        names = [parse_member(m) for m in args.member]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.trace is not None and not 0.0 < args.trace < math.inf:
        raise UsageError(f"--trace takes a step in seconds > 0, not {args.trace}")
    pngs = {name: Path(args.plot) / f"{name[0]}_{name[1]}.png" for name in names
            } if args.plot else {}
    if pngs:
        plots.check_available()
        for png in pngs.values():  # before any member runs
            check_writable(png, "--plot", make_parent=True)
    base = load_config(args.config).estimator if args.config else None
    for family, seed in names:
        print(member_report(run_member((family, seed), base)))
        if args.trace is None and not pngs:
            continue
        tr = trace_member(family, seed, args.trace or 1.0, base)
        if args.trace is not None:
            print(state_table(tr))
        if pngs:
            png = pngs[(family, seed)]
            try:
                plots.plot_member(tr, png)
            except OSError as exc:
                raise write_error("--plot", png, exc) from None
            print(f"plot: {png}", file=sys.stderr)
    return 0


def _accuracy(args: argparse.Namespace) -> int:
    if args.member:
        return _members(args)
    if args.trace is not None or args.plot:
        raise UsageError("--trace and --plot apply to --member")
    if args.config and not args.population:
        raise UsageError("--config applies to --population and --member "
                         "(the scenarios carry their own)")
    if args.population:  # the randomised population: fusion.benchmark's own command line
        argv = ["--members", str(args.population), "--processes", str(args.processes)]
        argv += ["--quiet-progress"] if args.quiet_progress else []
        argv += ["--write", args.write] if args.write else []
        base = load_config(args.config).estimator if args.config else None
        files = "".join(f" --config {f}" for f in args.config or [])
        cmd = f"`heightfuse bench accuracy --population {args.population}{files}`"
        rc = population_main(argv, base, cmd if base is not None else None)
        if args.budget:  # ... and where its distance to the oracle goes (fusion.sim.budget)
            cmd = f"`heightfuse bench accuracy --population {args.population} --budget{files}`"
            rc = population_main([*argv, "--budget"], base,
                                 cmd if base is not None else None) or rc
        return rc
    names = args.scenario or list(SCENARIOS)
    print("Accuracy benchmark (simulated; `heightfuse bench accuracy`)", file=sys.stderr)
    table, ok = accuracy_table(names, args.seeds, args.duration, not args.quiet_progress)
    print(table)
    sections = [("accuracy", table)]
    if args.budget:
        budget = budget_table(names, args.budget_seeds, args.duration, not args.quiet_progress)
        print()
        print(budget)
        sections.append(("budget", budget))
    cost = per_sample_cost(args.duration)
    cost_text = (
        f"Default filter, {int(cost['imu_samples'])} IMU samples of the multicopter flight: "
        f"IMU call median {cost['imu_median_us']:.2f} µs (p99 {cost['imu_p99_us']:.2f} µs); "
        f"all streams (attitude, barometer, reference, updates) "
        f"{cost['all_streams_us_per_imu_sample']:.2f} µs per IMU sample. Goal ≤ 5 µs."
    )
    print()
    print(cost_text)
    sections.append(("cost", cost_text))
    if args.write:
        for key, body in sections:
            write_section(Path(args.write), key, body)
        print(f"written to {args.write}", file=sys.stderr)
    return 0 if ok or not args.strict else 1


def _speed(args: argparse.Namespace) -> int:
    cost = per_sample_cost(args.duration)
    for k, v in cost.items():
        print(f"{k}: {v:.3f}")
    return 0


def calibration_recovery(seeds: int = 20) -> str:
    """Bias and gain recovered by the static calibration from simulated bench
    sessions with known errors, over seeds: six faces + three tilted poses, and the six
    faces alone."""
    bias = np.array([0.12, -0.08, 0.20])
    gain = np.array([1.002, 0.997, 1.004])
    lines = [
        f"Static calibration, {seeds} seeds: true bias {bias.tolist()} m/s², gain "
        f"{gain.tolist()}, white noise 0.02 m/s², 200 Hz, 4 s per pose. Goal: 1 mg, 0.05 %.",
        "",
        "| poses | bias error median / max (mg) | gain error median / max (%) | verdicts |",
        "|---|---|---|---|",
    ]
    cfg = StillConfig()
    for label, poses in (("6 faces + 3 tilted", None), ("6 faces", list(SIX_FACES.values()))):
        b_err, g_err, verdicts = [], [], []
        for seed in range(seeds):
            sess = simulate_static_session(poses=poses, bias=tuple(bias), gain=tuple(gain),
                                           seed=seed)
            t, a, g, _ = clean_imu(sess.t, sess.accel, sess.gyro)
            det = find_still_segments(t, a, g, cfg)
            rep = assess(det.segments, None, det.longest_still_s, cfg.min_duration_s)
            verdicts.append(rep.verdict)
            if rep.fit is not None:
                b_err.append(np.abs(rep.fit.bias - bias).max() / 9.80665e-3)
                g_err.append(np.abs(rep.fit.gain / gain - 1.0).max() * 100.0)
        counts = ", ".join(f"{v} {verdicts.count(v)}" for v in sorted(set(verdicts)))
        lines.append(
            f"| {label} | {np.median(b_err):.3f} / {np.max(b_err):.3f} | "
            f"{np.median(g_err):.4f} / {np.max(g_err):.4f} | {counts} |"
        )
    return "\n".join(lines)


def _calibration_cmd(args: argparse.Namespace) -> int:
    text = calibration_recovery(args.seeds)
    print(text)
    if args.write:
        write_section(Path(args.write), "calibration", text)
    return 0


def _delegate(module: str) -> Callable[[argparse.Namespace], int]:
    """A bench with a command line of its own (``main(argv)`` of ``module``, imported when
    it runs: each loads what it measures): the rest of the arguments go to it."""

    def run(args: argparse.Namespace) -> int:
        main: Callable[[list[str] | None], int] = importlib.import_module(module).main
        return int(main(args.rest) or 0)

    return run


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bench", help="benchmarks that print measured figures")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    a = bsub.add_parser("accuracy", help="accuracy on simulated scenarios vs the noise limit")
    a.add_argument("--scenario", action="append", choices=list(SCENARIOS),
                   help="scenario to run (repeatable; default all)")
    a.add_argument("--seeds", type=positive_int, default=5, help="noise seeds per scenario")
    a.add_argument("--duration", type=positive_float, default=1200.0,
                   help="multicopter flight length (s)")
    a.add_argument("--budget", action="store_true",
                   help="also the error budget (with --population: the population's budget,"
                        " the default filter told one piece of the oracle's knowledge at a"
                        " time)")
    a.add_argument("--budget-seeds", type=positive_int, default=3)
    a.add_argument("--write", metavar="FILE", help="write the tables into FILE (BENCHMARKS.md)")
    a.add_argument("--strict", action="store_true", help="exit 1 when a goal is not met")
    a.add_argument("--quiet-progress", action="store_true")
    a.add_argument("--population", type=positive_int, metavar="N", default=0,
                   help="the randomised population of N members instead (200: the benchmark)")
    a.add_argument("--processes", type=positive_int, default=2,
                   help="worker processes (population)")
    a.add_argument("--config", action="append", metavar="FILE",
                   help="(with --population or --member) measure this configuration "
                        "instead of the default (TOML, repeatable, later wins)")
    a.add_argument("--member", action="append", metavar="FAMILY:SEED",
                   help="one member of the population (repeatable): all its figures")
    a.add_argument("--trace", type=float, metavar="S",
                   help="(with --member) the filter's state every S seconds beside the truth")
    a.add_argument("--plot", metavar="DIR",
                   help="(with --member) a picture of each member: DIR/FAMILY_SEED.png")
    a.set_defaults(func=_accuracy)
    s = bsub.add_parser("speed", help="the default filter's cost per IMU sample")
    s.add_argument("--duration", type=positive_float, default=1200.0)
    s.set_defaults(func=_speed)
    c = bsub.add_parser("calibration", help="static calibration recovery on simulated poses")
    c.add_argument("--seeds", type=positive_int, default=20)
    c.add_argument("--write", metavar="FILE")
    c.set_defaults(func=_calibration_cmd)
    for name, module, text in (
        ("replay", "companion.apps.bench_replay", "replay speed against pymavlink"),
        ("live", "companion.apps.bench_live", "live companion CPU share and latency"),
        ("attack", "companion.apps.bench_attack", "the companion attacked on its link, per attack"),
        ("compare", "companion.apps.compare", "recorded flights replayed against their truth"),
    ):
        d = bsub.add_parser(name, help=text, add_help=False)
        d.add_argument("rest", nargs=argparse.REMAINDER)
        d.set_defaults(func=_delegate(module), pass_through=True)
