"""``heightfuse replay LOG --out est.csv``: a recorded flight through the one pipeline.

LOG is a MAVLink tlog (read by the fast :mod:`companion.io.tlog` reader), an ArduPilot
DataFlash ``.bin`` (:mod:`companion.io.dataflash`, on the project's own DataFlash reader),
a PX4 ULog ``.ulg`` (:mod:`companion.io.ulog`, the ``ulog`` extra), or a directory of
them (replayed in parallel with ``--jobs`` processes, or on a Dask cluster with ``--dask
ADDRESS``; one CSV — and plot — per log into the ``--out`` directory, and a fleet summary
table). The kind is told by the file's bytes.

Hostile input: LOG must be a regular file (a FIFO or a device is refused, never waited
on); the outputs are checked before any work (a missing directory, ``/proc``, a full
device); every error a reader or a writer meets is one line and exit status 2.

A thin composition: a reader (:mod:`companion.io`) drives the pipeline with the log's own
clock, a :class:`~companion.output.track.TrackRecorder` keeps one row per IMU sample, and
the track goes out as the CSV (its contract is :mod:`companion.output.track`'s), a plot
and the report.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from companion import mavlink
from companion.apps.argtypes import positive_int
from companion.apps.progress import ByteProgress, Progress, items
from companion.config import AppConfig, load_config
from companion.errors import UsageError
from companion.io.dataflash import DataflashInput
from companion.io.dataflash_parser import DataFlashError
from companion.io.files import MappedLog, zero_runs
from companion.io.logs import DATAFLASH, TLOG, ULOG, detect_kind, find_logs
from companion.io.tlog import ReadStats, TlogReader
from companion.io.ulog import ULogError, read_ulog
from companion.output import plots, report
from companion.output.files import (
    check_directory,
    check_distinct,
    check_writable,
    write_error,
)
from companion.output.report import ReplayResult
from companion.output.track import CsvWriter, TrackRecorder
from companion.pipeline import Pipeline

log = logging.getLogger(__name__)

# the stream names a log's samples carry in the pipeline, per log kind
LOG_SOURCES = {
    DATAFLASH: {"imu": "IMU", "baro": "BARO", "attitude": "ATT", "ekf": "EKF", "gnss": "GPS"},
    ULOG: {"imu": "sensor_combined", "baro": "vehicle_air_data",
           "attitude": "vehicle_attitude", "ekf": "vehicle_local_position",
           "gnss": "vehicle_gps_position"},
}
READ_ERRORS = (DataFlashError, ULogError, OSError)
RELEASE_BEHIND = 1 << 20  # bytes of a mapped tlog kept resident behind the reader
TLOG_ZERO_RUN = 1 << 16  # zero bytes in a row no tlog record holds (a record is < 300 B)
MIN_RECEIVE_PERIOD_S = 1e-4  # IMU messages closer than this on average: no real receive clock


# ------------------------------------------------------------------------ one log

def load_app_config(config_files: Sequence[str | Path] | None, use_reference: bool = True
                    ) -> AppConfig:
    """The configuration of a replay (``use_reference=False``: the reference disabled)."""
    cfg = load_config(list(config_files or []))
    if not use_reference:
        cfg.estimator.reference.enabled = False
    return cfg


def run_pipeline_tlog(path: str | Path, pipe: Pipeline, recorder: TrackRecorder | None,
                      bar: Progress | None = None) -> dict[str, Any]:
    """Feed a tlog's messages through the pipeline; return the reader's counters.

    The log is mapped here and its pages released behind the reader (bounded memory). Runs
    of zero bytes longer than any record (a block never written) are skipped in one search
    and counted as bad bytes: the parts between them are read as logs of their own (no
    frame can span such a run)."""
    tick = bar.tick if bar is not None else None
    total: dict[str, Any] = {}
    prefix = 0  # zero bytes the reader saw (and counted) again at the segments' starts
    with MappedLog(path, OSError) as mapped:
        if mapped.mm is None:
            return ReadStats().as_dict()
        runs = zero_runs(mapped.mm, TLOG_ZERO_RUN, mapped.release_below)
        mapped.release_below(mapped.size)
        starts = [0] + [e for _, e in runs]
        ends = [s for s, _ in runs] + [mapped.size]
        for a, b in zip(starts, ends, strict=True):
            if b <= a:
                continue
            if not runs:  # the common case: the whole file, as it is
                buf, lead = mapped.mm, 0
            else:  # maps start on a page: ``lead`` bytes of the run before ``a`` come too
                buf, lead = mapped.segment(a, b)
                prefix += lead
            try:
                stats = _feed_tlog(buf, a - lead, pipe, recorder, tick, mapped.release_below)
            finally:
                if buf is not mapped.mm:
                    buf.close()
            for k, v in stats.items():
                total[k] = total.get(k, 0) + v
        pipe.end_of_input()
    if runs:
        skipped = sum(e - s for s, e in runs)
        total["bad_bytes"] = total.get("bad_bytes", 0) + skipped - prefix
        total["bytes_total"] = mapped.size
        total["zero_runs"] = len(runs)
        log.info("%s: %d runs of zero bytes (%d B) skipped", path, len(runs), skipped)
    return total


def _feed_tlog(buf: Any, origin: int, pipe: Pipeline, recorder: TrackRecorder | None,
               tick: Callable[[float], None] | None, release: Callable[[int], None]
               ) -> dict[str, Any]:
    """One mapped stretch of a tlog (``origin``: the file offset of its first byte)
    through the pipeline."""

    def progress(pos: float) -> None:
        release(origin + int(pos) - RELEASE_BEHIND)
        if tick is not None:
            tick(origin + pos)

    reader = TlogReader(buf, types=pipe.wanted_types(), progress=progress)
    pipe.plan_hook = reader.set_plan  # skip the payloads of the streams not used
    pipe.feed_records(reader, recorder)  # each record's receive time to the recorder too
    return reader.stats.as_dict()


def run_pipeline_samples(events: Iterable[tuple[Any, ...]], pipe: Pipeline,
                         sources: dict[str, str],
                         tick: Callable[[float], None] | None = None) -> None:
    """Feed a log's samples (:meth:`companion.io.dataflash.DataflashInput.events`) through
    the pipeline's sample-level entry points (the log has only the vehicle clock);
    ``tick(samples done)``: a progress bar's callback."""
    imu, baro = pipe.imu_sample, pipe.baro_sample
    src_imu, src_baro, src_att = sources["imu"], sources["baro"], sources["attitude"]
    src_ekf, src_gnss = sources["ekf"], sources["gnss"]
    for i, ev in enumerate(events):
        if tick is not None and not i & 0xFFFF:
            tick(i)
        kind = ev[0]
        if kind == "imu":
            imu(ev[1], ev[2], ev[3], ev[4], ev[5], ev[6], ev[7], src_imu)
        elif kind == "baro":
            baro(ev[1], ev[2], ev[3], src_baro)
        elif kind == "attitude":
            pipe.attitude_sample(ev[1], ev[2], ev[3], ev[4], src_att)
        elif kind == "attitude_q":
            pipe.attitude_quaternion_sample(ev[1], ev[2], ev[3], ev[4], ev[5], src_att)
        elif kind == "armed":
            pipe.armed_sample(bool(ev[2]))
        elif kind == "ekf_height":
            pipe.peer_sample(ev[1], ev[2], ev[3], src_ekf)
        elif kind == "gnss":
            pipe.gnss_sample(ev[1], ev[2], ev[3], src_gnss)
    pipe.end_of_input()


def run_pipeline_dataflash(path: str | Path, pipe: Pipeline, bar: Progress | None = None
                           ) -> dict[str, Any]:
    """Feed a DataFlash log's IMU, barometer, attitude, arming and GPS samples through the
    pipeline (and the autopilot's EKF height when ``pipe.peer_log`` is a list); return
    the reader's counts."""
    with DataflashInput(path, ekf=pipe.peer_log is not None, gnss=True) as src:
        sources = dict(LOG_SOURCES[DATAFLASH])
        sources["baro"] = src.stream("baro") or sources["baro"]
        sources["ekf"] = src.stream("ekf_height") or sources["ekf"]
        run_pipeline_samples(src.events(bar.tick if bar is not None else None), pipe,
                             sources)
        stats = src.read_stats()
    for note in stats["notes"][:5]:
        log.warning("%s: %s", path, note)
    return stats


def check_outputs(out: str | Path | None, plot: str | Path | None,
                  inputs: Sequence[str | Path] = ()) -> None:
    """The CSV and the plot can be written, and neither is an input nor the other
    (UsageError, one line, before any work)."""
    check_distinct([("--out", out), ("--plot", plot)], inputs)
    if out is not None:
        check_writable(out, "--out", make_parent=True)
    if plot is not None:
        plots.check_available()
        check_writable(plot, "--plot", make_parent=True)


def run_pipeline_ulog(path: str | Path, pipe: Pipeline, bar: Progress | None = None
                      ) -> dict[str, Any]:
    """Feed a PX4 ULog's IMU, barometer, attitude, arming and GNSS samples through the
    pipeline (and EKF2's height when ``pipe.peer_log`` is a list); return the reader's
    counts."""
    data = read_ulog(path)  # pyulog reads it at once: the bar counts samples from here
    st = data.stats
    sources = dict(LOG_SOURCES[ULOG])
    for kind, key in (("imu", "imu"), ("baro", "baro"), ("attitude", "attitude"),
                      ("local_position", "ekf"), ("gnss", "gnss")):
        if kind in st.streams:
            s = st.streams[kind]
            sources[key] = s.topic if not s.instance else f"{s.topic}.{s.instance}"
    kinds = {"imu", "baro", "attitude", "armed", "gnss"}
    if pipe.peer_log is not None:
        kinds.add("local_position")
    if bar is not None:
        bar.set_total(sum(data.streams[k]["t"].size for k in kinds if k in data.streams),
                      "samples")
    run_pipeline_samples(data.events(kinds), pipe, sources,
                         bar.tick if bar is not None else None)
    for note in st.notes[:5]:
        log.warning("%s: %s", path, note)
    for kind, why in st.missing.items():
        log.info("%s: no %s (%s)", path, kind, why)
    rows = {k: v.rows for k, v in st.streams.items()}
    left_out = sum(v.nonfinite + v.non_monotonic + v.other for v in st.streams.values())
    return {"frames": sum(rows.values()), "crc_errors": 0, "bad_bytes": 0, "resyncs": 0,
            "truncated_tail": 0, "rows_left_out": left_out, "dropouts": st.dropouts,
            "dropout_s": st.dropout_s, "corrupt": int(st.corrupt),
            **{k.upper(): v.kept for k, v in st.streams.items()}}


def replay_file(
    path: str | Path,
    out: str | Path | None,
    *,
    config_files: list[str] | None = None,
    vehicle_sysid: int | None = None,
    reference_sysid: int | None = None,
    use_reference: bool = True,
    smooth: bool = False,
    plot: str | Path | None = None,
    progress: bool | None = False,
    keep_track: bool = False,
) -> ReplayResult:
    """Replay one log: the per-log job of the CLI, of ``--jobs`` and of ``--dask``.
    UsageError (one line) for anything a user can mend: an unreadable, non-regular or
    foreign LOG, a log without the data replay needs, an output that cannot be written."""
    t0 = time.perf_counter()
    p = Path(path)
    check_outputs(out, plot, [p])
    kind = detect_kind(p)
    cfg = load_app_config(config_files, use_reference)
    # the whole track is kept only for what needs it; else it streams into the CSV
    keep = smooth or keep_track or plot is not None
    writer = CsvWriter(out) if out is not None else None
    recorder = TrackRecorder(sink=writer.write if writer is not None and not smooth else None,
                             keep=keep)
    pipe = Pipeline(cfg.estimator, vehicle_sysid=vehicle_sysid,
                    reference_sysid=reference_sysid, use_reference=use_reference,
                    record=smooth, on_imu=recorder)
    want_lines = plot is not None or keep_track
    if want_lines:  # the autopilot's own height and GNSS altitude, for the figure, compare
        pipe.peer_log = []
        pipe.gnss_log = []
    bar = ByteProgress(p, progress)
    ok = False
    try:
        try:
            if kind == TLOG:
                read_stats = run_pipeline_tlog(p, pipe, recorder, bar)
            elif kind == ULOG:
                read_stats = run_pipeline_ulog(p, pipe, bar)
            else:
                read_stats = run_pipeline_dataflash(p, pipe, bar)
            recorder.flush()
        except READ_ERRORS as exc:
            raise UsageError(_one_line(p, exc)) from None
        if len(recorder) == 0:
            raise UsageError(f"{p}: no usable IMU and barometer data from a vehicle "
                             f"({_why_no_rows(pipe)})")
        cols = recorder.columns() if keep else {}
        if smooth:
            _smoothed(pipe, cols)
            if writer is not None:
                writer.write(cols)
        if writer is not None:
            writer.close()
        ok = True
    finally:
        if not ok:
            bar.close()
            if writer is not None:
                with contextlib.suppress(OSError):
                    writer.close(ok=False)
    summary = pipe.summary()
    info = {k: str(v) for k, v in pipe.est.info().items()}
    info["config"] = cfg.source
    info["calibration"] = info.get("calibration", cfg.calibration_source)
    info["smoothed"] = str(bool(smooth))
    last = {k: float(v[-1]) for k, v in cols.items()} if smooth else recorder.last
    final = {
        "height_m": last["height_m"],
        "height_std_m": last["height_std_m"],
        "accel_bias_mps2": last["accel_bias_mps2"],
        "baro_bias_m": last["baro_bias_m"],
        "max_abs_height_m": (float(np.nanmax(np.abs(cols["height_m"]))) if smooth
                             else recorder.max_abs_height),
        "before_init": float(recorder.before_init),
        "temperature_c": float(pipe.est.temperature.value_c),
    }
    lines = _lines(pipe) if want_lines else {}
    plot_path = None
    if plot is not None:
        try:
            plot_path = str(plots.plot_replay(cols, plot, title=p.name, lines=lines))
        except OSError as exc:
            raise write_error("--plot", plot, exc) from None
    res = ReplayResult(path=str(p), kind=kind, out=str(out) if out is not None else None,
                       rows=len(recorder), summary=summary, read_stats=read_stats,
                       wall_s=time.perf_counter() - t0, info=info, final=final,
                       plot=plot_path, cols=cols if keep_track else None,
                       lines=lines if keep_track else {})
    bar.finish(figures(res))
    return res


def _smoothed(pipe: Pipeline, cols: dict[str, Any]) -> None:
    """The RTS-smoothed heights in place of the causal ones."""
    sm = pipe.est.smooth()
    if len(sm["t"]) == len(cols["time_s"]):
        cols["height_m"] = sm["height"]
        cols["vz_mps"] = sm["vz"]
        cols["height_std_m"] = sm["height_std"]
    else:  # pragma: no cover - the estimator records exactly the rows we keep
        log.warning("smoothed track has %d rows, causal %d: writing the causal track",
                    len(sm["t"]), len(cols["time_s"]))


def figures(res: ReplayResult) -> str:
    """The figures of a finished replay in a few words (the progress bar's last line)."""
    dur = float(res.summary.get("duration_s", 0.0))
    x = f", {dur / res.wall_s:.0f}× real time" if res.wall_s > 0 and dur > 0 else ""
    return f"{res.rows} rows, {dur:.0f} s of flight in {res.wall_s:.1f} s{x}"


def _one_line(path: Path, exc: BaseException) -> str:
    """A reader's error as one line that names the file."""
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
    return text if str(path) in text else f"{path}: {text}"


def _why_no_rows(pipe: Pipeline) -> str:
    """What was missing when a replay produced no row (for its error message)."""
    sel = pipe.sel
    heard = sorted({k[0] for k in pipe.streams})
    has = f"the log has {', '.join(heard)}" if heard else "no message replay reads"
    if sel.imu is None:
        return f"no IMU message ({', '.join(mavlink.IMU_TYPES)}) from a vehicle; {has}"
    if sel.baro is None:
        return (f"IMU {sel.imu[0]}, but no barometer "
                f"({', '.join(mavlink.BARO_TYPES)}) from the vehicle; {has}")
    c = pipe.counters
    why = (f"IMU {sel.imu[0]} and barometer {sel.baro[0]}, but the filter never started: "
           f"{c.imu_rejected} IMU samples refused, {c.baro_rejected} barometer samples "
           f"refused, {c.time_dropped} off the vehicle clock")
    imu = pipe.streams.get(sel.imu)
    if c.time_dropped and imu is not None and imu.count >= 100:
        span = imu.last_recv - imu.first_recv
        if span < imu.count * MIN_RECEIVE_PERIOD_S:  # no IMU streams this fast
            why += (f" — its {imu.count} {sel.imu[0]} messages arrived within {span:.6f} s "
                    f"on the log's receive clock: the receive clock did not run while it was "
                    f"written (a tlog written faster than real time), and replay places "
                    f"messages by it")
    return why


def _lines(pipe: Pipeline) -> dict[str, tuple[list[float], list[float]]]:
    """The log's own heights beside ours: the autopilot's EKF, GNSS altitude."""
    lines = {}
    if pipe.peer_log:
        lines["ekf"] = ([x[0] for x in pipe.peer_log], [x[1] for x in pipe.peer_log])
    if pipe.gnss_log:
        lines["gnss"] = ([x[0] for x in pipe.gnss_log], [x[1] for x in pipe.gnss_log])
    return lines


def _replay_job(args: tuple[str, str, dict[str, Any]]) -> ReplayResult:
    """One log of a fleet (top-level so that it pickles): errors become results."""
    path, out, kw = args
    try:
        return replay_file(path, out, **kw)
    except UsageError as exc:
        return ReplayResult(path=path, kind="?", out=None, rows=0, summary={},
                            read_stats={}, wall_s=0.0, error=str(exc))
    except Exception as exc:
        log.exception("replay of %s failed", path)
        return ReplayResult(path=path, kind="?", out=None, rows=0, summary={},
                            read_stats={}, wall_s=0.0, error=f"{type(exc).__name__}: {exc}")


# ------------------------------------------------------------------------ fleets

def replay_fleet(
    directory: Path, out_dir: Path, *, jobs: int | None = None, dask_address: str | None = None,
    plot_dir: Path | None = None, progress: bool | None = None, **kw: Any,
) -> list[ReplayResult]:
    """Replay every log of ``directory``: one CSV (and plot) each into ``out_dir``, with a
    bar over the logs (``progress``: see :mod:`companion.apps.progress`)."""
    logs = find_logs(directory)
    if not logs:
        raise UsageError(f"{directory}: no *.tlog, *.bin or *.ulg logs in it")
    check_directory(out_dir, "--out")
    if plot_dir is not None:
        check_directory(plot_dir, "--plot")
    tasks = []
    used_names: set[str] = set()
    for p in logs:
        stem = p.relative_to(directory).with_suffix("").as_posix().replace("/", "__")
        while stem in used_names:
            stem += "_"
        used_names.add(stem)
        job_kw = dict(kw)
        if plot_dir is not None:
            job_kw["plot"] = str(plot_dir / f"{stem}.png")
        tasks.append((str(p), str(out_dir / f"{stem}.csv"), job_kw))
    if dask_address:
        return _run_dask(dask_address, tasks)
    n_jobs = jobs if jobs and jobs > 0 else (os.cpu_count() or 1)
    n_jobs = min(n_jobs, len(tasks))
    tally = _Tally()
    if n_jobs <= 1:
        return list(items(map(_replay_job, tasks), len(tasks), "logs", progress, tally))
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as ex:
        results = list(items(ex.map(_replay_job, tasks), len(tasks), "logs", progress,
                             tally))
    return results


class _Tally:
    """The figures of a fleet so far (the bar's postfix): logs ok and failed, flight time."""

    def __init__(self) -> None:
        self.ok = self.failed = 0
        self.flight_s = 0.0

    def __call__(self, res: ReplayResult) -> str:
        if res.error is None:
            self.ok += 1
            self.flight_s += float(res.summary.get("duration_s", 0.0))
        else:
            self.failed += 1
        return f"{self.ok} ok, {self.failed} failed, {self.flight_s / 3600:.2f} h of flight"


def _run_dask(address: str, tasks: list[tuple[str, str, dict[str, Any]]]) -> list[ReplayResult]:
    """The same per-log job on a Dask cluster (the optional ``dask`` extra)."""
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise UsageError("--dask needs dask.distributed: pip install 'heightfuse[dask]'") \
            from exc
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"cannot connect to the Dask scheduler at {address}: {exc}") from exc
    try:
        futures = client.map(_replay_job, tasks, pure=False)
        results: list[ReplayResult] = client.gather(futures)
        return results
    finally:
        client.close()


# ------------------------------------------------------------------------ CLI

def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
               ) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay", help="replay a tlog / DataFlash / ULog (or a directory of them) to a CSV",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("log", metavar="LOG",
                   help="a .tlog, a DataFlash .bin, a PX4 .ulg, or a directory of them")
    p.add_argument("--out", required=True,
                   help="CSV to write (a directory when LOG is a directory)")
    p.add_argument("--plot", metavar="PNG",
                   help="the paper's figures as a PNG (a directory for a directory LOG)")
    p.add_argument("--smooth", action="store_true", help="write the RTS-smoothed track")
    p.add_argument("--config", action="append", metavar="FILE",
                   help="TOML config (repeatable; later files win)")
    p.add_argument("--vehicle-sysid", type=int, metavar="N",
                   help="the vehicle's system id (default: the system sending IMU data)")
    p.add_argument("--reference-sysid", type=int, metavar="N",
                   help="the reference barometer's system id (default: any other system)")
    p.add_argument("--no-reference", action="store_true",
                   help="ignore any reference barometer")
    p.add_argument("--jobs", type=positive_int, metavar="N",
                   help="parallel processes for a directory (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run a directory's logs on this Dask scheduler (tcp://host:8786)")
    bars = p.add_mutually_exclusive_group()
    bars.add_argument("--progress", action="store_true", default=None,
                      help="a progress bar even when stderr is not a terminal or the log "
                           "is small (default: on a terminal, for large logs and "
                           "directories), the figures in its last line")
    bars.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    src = Path(args.log)
    bars: bool | None = True if args.progress else False if args.no_progress else None
    kw: dict[str, Any] = {
        "config_files": args.config,
        "vehicle_sysid": args.vehicle_sysid,
        "reference_sysid": args.reference_sysid,
        "use_reference": not args.no_reference,
        "smooth": args.smooth,
    }
    # a bad config or id fails once, up front (an id as a live link's: "link.vehicle_sysid
    # = 999: must be within 1 … 255", not "no IMU from a vehicle" at the end)
    load_config(args.config or [], {"link.vehicle_sysid": args.vehicle_sysid,
                                    "link.reference_sysid": args.reference_sysid})
    if src.is_dir():
        plot_dir = Path(args.plot) if args.plot else None
        if plot_dir is not None:
            plots.check_available()
        t0 = time.perf_counter()
        results = replay_fleet(src, Path(args.out), jobs=args.jobs, dask_address=args.dask,
                               plot_dir=plot_dir, progress=bars, **kw)
        print(report.fleet_table(results, wall_s=time.perf_counter() - t0))
        return 0 if all(r.error is None for r in results) else 2
    if args.dask:
        raise UsageError("--dask needs a directory of logs")
    res = replay_file(src, args.out, plot=args.plot, progress=bars, **kw)
    print(report.format_report(res))
    return 0
