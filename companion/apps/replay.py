"""``heightfuse replay LOG --out est.csv``: a recorded flight through the one pipeline.

LOG is a MAVLink tlog (read by the fast :mod:`companion.io.tlog` reader), an ArduPilot
DataFlash ``.bin`` (:mod:`companion.io.dataflash`), or a directory of them (replayed in
parallel with ``--jobs`` processes, or on a Dask cluster with ``--dask ADDRESS``; one CSV —
and plot — per log into the ``--out`` directory, and a fleet summary table).

A thin composition: a reader (:mod:`companion.io`) drives the pipeline with the log's own
clock, a :class:`~companion.output.track.TrackRecorder` keeps one row per IMU sample, and
the track goes out as the CSV (its contract is :mod:`companion.output.track`'s), a plot
and the report.
"""

from __future__ import annotations

import argparse
import logging
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from companion import decode
from companion.apps.progress import ByteProgress, items
from companion.config import AppConfig, load_config
from companion.errors import UsageError
from companion.io.dataflash import DataflashReader
from companion.io.logs import TLOG, detect_kind, find_logs
from companion.io.tlog import TlogReader
from companion.output import plots, report
from companion.output.report import ReplayResult
from companion.output.track import TrackRecorder, track_arrays, write_csv
from companion.pipeline import Pipeline

log = logging.getLogger(__name__)

DATAFLASH_TYPES = ("IMU", "BARO", "ATT", "EV", "GPS")


# ------------------------------------------------------------------------ one log

def load_app_config(config_files: Sequence[str | Path] | None, use_reference: bool = True
                    ) -> AppConfig:
    """The configuration of a replay (``use_reference=False``: the reference disabled)."""
    cfg = load_config(list(config_files or []))
    if not use_reference:
        cfg.estimator.reference.enabled = False
    return cfg


def run_pipeline_tlog(path: str | Path, pipe: Pipeline, recorder: TrackRecorder | None,
                      progress: bool = False) -> dict[str, Any]:
    """Feed a tlog's messages through the pipeline; return the reader's counters."""
    with ByteProgress(path, progress) as bar:
        reader = TlogReader(path, types=pipe.wanted_types(), progress=bar.tick)
        pipe.plan_hook = reader.set_plan  # skip the payloads of the streams not used
        feed = pipe.feed
        if recorder is not None:
            for msg in reader:
                t = msg[-1]  # the record's receive time (tuple-based records)
                recorder.recv_t = t
                feed(t, msg)
        else:
            for msg in reader:
                feed(msg[-1], msg)
        pipe.end_of_input()
    return reader.stats.as_dict()


def run_pipeline_dataflash(path: str | Path, pipe: Pipeline) -> dict[str, Any]:
    """Feed a DataFlash log's IMU, BARO, ATT and arming events through the pipeline (its
    sample-level entry points: the log has only the vehicle clock); return the counts."""
    reader = DataflashReader(path)
    counts = {"IMU": 0, "BARO": 0, "ATT": 0, "EV": 0, "GPS": 0, "other_instance": 0,
              "bad_time": 0}
    peer = pipe.peer_log  # a list when the caller wants the autopilot's EKF height
    types = DATAFLASH_TYPES + (("EKF1", "XKF1") if peer is not None else ())
    for m in reader.messages(types):
        name = m.get_type()
        if name == "EV":  # old firmware logs EV without a time: it applies now
            armed = decode.df_armed(m)
            if armed is not None:
                counts["EV"] += 1
                pipe.armed_sample(armed)
            continue
        if name == "GPS":
            fix = decode.df_gnss(m)
            if fix is not None and math.isfinite(fix[0]):
                counts["GPS"] += 1
                pipe.gnss_sample(*fix)
            continue
        t = decode.df_time_s(m)
        if not math.isfinite(t):
            counts["bad_time"] += 1
            continue
        if name in ("IMU", "BARO") and decode.df_instance(m) != 0:
            counts["other_instance"] += 1
            continue
        if name == "IMU":
            counts["IMU"] += 1
            pipe.imu_sample(t, *decode.df_imu(m), source="IMU")
        elif name == "BARO":
            counts["BARO"] += 1
            pipe.baro_sample(t, *decode.df_baro(m), source="BARO")
        elif name == "ATT":
            counts["ATT"] += 1
            pipe.attitude_sample(t, *decode.df_attitude(m), source="ATT")
        elif peer is not None:
            ekf = decode.df_ekf_height(m)
            if ekf is not None:
                peer.append((t, *ekf))
    if counts["IMU"] == 0:
        raise UsageError(f"{path}: DataFlash log without IMU messages")
    return {"frames": sum(counts[k] for k in DATAFLASH_TYPES), "crc_errors": 0,
            "bad_bytes": reader.complaints, "resyncs": 0, "truncated_tail": 0, **counts}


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
    progress: bool = False,
    keep_track: bool = False,
) -> ReplayResult:
    """Replay one log: the per-log job of the CLI, of ``--jobs`` and of ``--dask``."""
    t0 = time.perf_counter()
    p = Path(path)
    kind = detect_kind(p)
    cfg = load_app_config(config_files, use_reference)
    recorder = TrackRecorder()
    pipe = Pipeline(cfg.estimator, vehicle_sysid=vehicle_sysid,
                    reference_sysid=reference_sysid, use_reference=use_reference,
                    record=smooth, on_imu=recorder)
    if plot is not None:
        pipe.peer_log = []  # the autopilot's own height, for the figure
    if kind == TLOG:
        read_stats = run_pipeline_tlog(p, pipe, recorder, progress=progress)
    else:
        read_stats = run_pipeline_dataflash(p, pipe)
    track = recorder.track
    if len(track) == 0:
        raise UsageError(f"{p}: no usable IMU and barometer data from a vehicle "
                         f"({pipe.sel.imu[0] if pipe.sel.imu else 'no IMU messages'})")
    cols = track_arrays(track)
    if smooth:
        sm = pipe.est.smooth()
        if len(sm["t"]) == len(cols["time_s"]):
            cols["height_m"] = sm["height"]
            cols["vz_mps"] = sm["vz"]
            cols["height_std_m"] = sm["height_std"]
        else:  # pragma: no cover - the estimator records exactly the rows we keep
            log.warning("smoothed track has %d rows, causal %d: writing the causal track",
                        len(sm["t"]), len(cols["time_s"]))
    if out is not None:
        write_csv(out, cols)
    summary = pipe.summary()
    info = {k: str(v) for k, v in pipe.est.info().items()}
    info["config"] = cfg.source
    info["calibration"] = info.get("calibration", cfg.calibration_source)
    info["smoothed"] = str(bool(smooth))
    final = {
        "height_m": float(cols["height_m"][-1]),
        "height_std_m": float(cols["height_std_m"][-1]),
        "accel_bias_mps2": float(cols["accel_bias_mps2"][-1]),
        "baro_bias_m": float(cols["baro_bias_m"][-1]),
        "max_abs_height_m": float(abs(cols["height_m"]).max()),
        "before_init": float(track.before_init),
        "temperature_c": float(pipe.est.temperature.value_c),
    }
    plot_path = None
    if plot is not None:
        plot_path = str(plots.plot_replay(cols, plot, title=p.name,
                                          peer=pipe.peer_log))
    res = ReplayResult(path=str(p), kind=kind, out=str(out) if out is not None else None,
                       rows=len(track), summary=summary, read_stats=read_stats,
                       wall_s=time.perf_counter() - t0, info=info, final=final,
                       plot=plot_path, cols=cols if keep_track else None)
    return res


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
    plot_dir: Path | None = None, **kw: Any,
) -> list[ReplayResult]:
    """Replay every log of ``directory``: one CSV (and plot) each into ``out_dir``."""
    logs = find_logs(directory)
    if not logs:
        raise UsageError(f"{directory}: no *.tlog or *.bin logs in it")
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir}: --out must be a directory when LOG is a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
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
    if n_jobs <= 1:
        return [_replay_job(t) for t in tasks]
    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as ex:
        results = list(items(ex.map(_replay_job, tasks), len(tasks), "logs"))
    return results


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
        "replay", help="replay a tlog / DataFlash log (or a directory of them) to a CSV",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("log", metavar="LOG", help="a .tlog, a DataFlash .bin, or a directory")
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
    p.add_argument("--jobs", type=int, metavar="N",
                   help="parallel processes for a directory (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run a directory's logs on this Dask scheduler (tcp://host:8786)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    src = Path(args.log)
    kw: dict[str, Any] = {
        "config_files": args.config,
        "vehicle_sysid": args.vehicle_sysid,
        "reference_sysid": args.reference_sysid,
        "use_reference": not args.no_reference,
        "smooth": args.smooth,
    }
    if args.config:
        load_app_config(args.config)  # a bad config fails once, up front
    if src.is_dir():
        plot_dir = Path(args.plot) if args.plot else None
        if plot_dir is not None:
            plot_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        results = replay_fleet(src, Path(args.out), jobs=args.jobs, dask_address=args.dask,
                               plot_dir=plot_dir, **kw)
        print(report.fleet_table(results, wall_s=time.perf_counter() - t0))
        return 0 if all(r.error is None for r in results) else 2
    if args.dask:
        raise UsageError("--dask needs a directory of logs")
    if Path(args.out).is_dir():
        raise UsageError(f"{args.out}: is a directory (give a CSV file name)")
    res = replay_file(src, args.out, plot=args.plot,
                      progress=not args.no_progress and sys.stderr.isatty(), **kw)
    print(report.format_report(res))
    return 0
