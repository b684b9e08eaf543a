"""``heightfuse replay LOG --out est.csv``: a recorded flight through the one pipeline.

LOG is a MAVLink tlog (read by the fast :mod:`companion.tlog` reader), an ArduPilot
DataFlash ``.bin`` (:mod:`companion.dataflash`), or a directory of them (replayed in
parallel with ``--jobs`` processes, or on a Dask cluster with ``--dask ADDRESS``; one CSV —
and plot — per log into the ``--out`` directory, and a fleet summary table).

CSV contract (other tools read it): the header starts ``time_s,height_m,vz_mps,
height_std_m`` followed by ``baro_height_m, reference_correction_m, accel_bias_mps2,
baro_bias_m, innovation_m`` (the last barometer innovation) and ``health`` (the
:class:`fusion.samples.Health` flags as an integer). ``time_s`` is the vehicle's own
clock (continuous over reboots), one row per IMU sample the filter used, ascending;
heights up-positive relative to the start; causal (what the live companion would have
sent) unless ``--smooth``.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.cli import UsageError

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "time_s", "height_m", "vz_mps", "height_std_m", "baro_height_m",
    "reference_correction_m", "accel_bias_mps2", "baro_bias_m", "innovation_m", "health",
)
_ROW_FMT = "%.6f,%.4f,%.4f,%.4f,%.4f,%.4f,%.5f,%.4f,%.4f,%d"
LOG_SUFFIXES = {".tlog", ".bin", ".BIN"}
DATAFLASH_MAGIC = b"\xa3\x95"


# ------------------------------------------------------------------------ the track

@dataclass(slots=True)
class Track:
    """One row per IMU sample used, collected in plain lists (fast to append)."""

    t: list[float] = field(default_factory=list)
    h: list[float] = field(default_factory=list)
    vz: list[float] = field(default_factory=list)
    std: list[float] = field(default_factory=list)
    baro_h: list[float] = field(default_factory=list)
    ref_corr: list[float] = field(default_factory=list)
    accel_bias: list[float] = field(default_factory=list)
    baro_bias: list[float] = field(default_factory=list)
    health: list[int] = field(default_factory=list)
    innovation: list[float] = field(default_factory=list)
    recv: list[float] = field(default_factory=list)  # receive time (NaN: none)
    before_init: int = 0  # IMU samples used before the filter initialised (no row)

    def __len__(self) -> int:
        return len(self.t)


class TrackRecorder:
    """The pipeline's ``on_imu`` hook: one row per IMU sample once the filter runs."""

    def __init__(self) -> None:
        self.track = Track()
        self.recv_t = math.nan  # set by the driver before each message

    def __call__(self, pipe: Any) -> None:
        est = pipe.est
        flt = est.filter
        tr = self.track
        if flt is None:
            tr.before_init += 1
            return
        tr.t.append(est.t)
        tr.h.append(est.height)
        tr.vz.append(est.vz)
        tr.std.append(flt.height_var())  # variance here: the square root is taken at once
        tr.baro_h.append(est.baro_height)
        tr.ref_corr.append(est.reference_correction)
        tr.accel_bias.append(est.accel_bias)
        tr.baro_bias.append(est.baro_bias)
        tr.health.append(int(est.health))
        tr.innovation.append(est.innovation)
        tr.recv.append(self.recv_t)


def track_arrays(track: Track) -> dict[str, Any]:
    import numpy as np

    return {
        "time_s": np.asarray(track.t, dtype=float),
        "height_m": np.asarray(track.h, dtype=float),
        "vz_mps": np.asarray(track.vz, dtype=float),
        "height_std_m": np.sqrt(np.maximum(np.asarray(track.std, dtype=float), 0.0)),
        "baro_height_m": np.asarray(track.baro_h, dtype=float),
        "reference_correction_m": np.asarray(track.ref_corr, dtype=float),
        "accel_bias_mps2": np.asarray(track.accel_bias, dtype=float),
        "baro_bias_m": np.asarray(track.baro_bias, dtype=float),
        "health": np.asarray(track.health, dtype=np.int64),
        "innovation_m": np.asarray(track.innovation, dtype=float),
        "recv_s": np.asarray(track.recv, dtype=float),
    }


def _finite_fill(a: Any, fill: float = 0.0) -> Any:
    """Non-finite entries replaced by the previous finite value (``fill`` at the start)."""
    import numpy as np

    bad = ~np.isfinite(a)
    if not bad.any():
        return a
    idx = np.where(~bad, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[~np.isfinite(out)] = fill
    return out


def write_csv(path: str | Path, cols: dict[str, Any]) -> None:
    """The CSV contract, written in chunks of formatted rows."""
    import numpy as np

    n = len(cols["time_s"])
    data = [cols[c] for c in CSV_COLUMNS]
    data = [_finite_fill(np.asarray(d, dtype=float)) if c != "health" else d
            for c, d in zip(CSV_COLUMNS, data, strict=True)]
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        fmt = _ROW_FMT
        chunk = 20000
        for i in range(0, n, chunk):
            rows = zip(*(d[i : i + chunk].tolist() for d in data), strict=True)
            fh.write("\n".join([fmt % r for r in rows]))
            fh.write("\n")


# ------------------------------------------------------------------------ one log

def detect_kind(path: Path) -> str:
    """"tlog" or "dataflash"; UsageError for a missing, empty or wrong-kind file."""
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory")
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if size == 0:
        raise UsageError(f"{path}: empty file")
    if head[:2] == DATAFLASH_MAGIC:
        return "dataflash"
    from companion.tlog import looks_like_tlog

    if looks_like_tlog(path):
        return "tlog"
    raise UsageError(f"{path}: neither a MAVLink tlog nor an ArduPilot DataFlash log")


@dataclass(slots=True)
class ReplayResult:
    """What one replay produced (picklable: it crosses process boundaries)."""

    path: str
    kind: str
    out: str | None
    rows: int
    summary: dict[str, Any]
    read_stats: dict[str, Any]
    wall_s: float
    info: dict[str, Any] = field(default_factory=dict)
    final: dict[str, float] = field(default_factory=dict)
    plot: str | None = None
    error: str | None = None


def _load_app_config(config_files: list[str] | None, use_reference: bool) -> Any:
    from companion.config import ConfigError, load_config

    try:
        cfg = load_config(config_files or [])
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    if not use_reference:
        cfg.estimator.reference.enabled = False
    return cfg


def run_pipeline_tlog(path: str | Path, pipe: Any, recorder: TrackRecorder | None,
                      progress: bool = False) -> dict[str, Any]:
    """Feed a tlog's messages through the pipeline; return the reader's counters."""
    from companion.tlog import TlogReader

    size = Path(path).stat().st_size
    bar = None
    if progress and size > 8 << 20:
        try:
            from tqdm import tqdm

            bar = tqdm(total=size, unit="B", unit_scale=True, desc=Path(path).name,
                       file=sys.stderr, leave=False)
        except ImportError:  # pragma: no cover
            bar = None
    last = [0]

    def tick(pos: int) -> None:
        if bar is not None:
            bar.update(pos - last[0])
            last[0] = pos

    reader = TlogReader(path, types=pipe.wanted_types(), progress=tick if bar else None)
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
    pipe.flush()
    if bar is not None:
        bar.close()
    stats = reader.stats.as_dict()
    return stats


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
    from companion.pipeline import Pipeline

    t0 = time.perf_counter()
    p = Path(path)
    kind = detect_kind(p)
    cfg = _load_app_config(config_files, use_reference)
    recorder = TrackRecorder()
    pipe = Pipeline(cfg.estimator, vehicle_sysid=vehicle_sysid,
                    reference_sysid=reference_sysid, use_reference=use_reference,
                    record=smooth, on_imu=recorder)
    if plot is not None:
        pipe.peer_log = []  # the autopilot's own height, for the figure
    if kind == "tlog":
        read_stats = run_pipeline_tlog(p, pipe, recorder, progress=progress)
    else:
        from companion.dataflash import run_pipeline_dataflash

        read_stats = run_pipeline_dataflash(p, pipe, progress=progress)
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
    try:
        info = {k: str(v) for k, v in pipe.est.info().items()}
    except AttributeError:
        info = {}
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
        "temperature_c": _temperature_c(pipe.est),
    }
    plot_path = None
    if plot is not None:
        from companion import plots

        plot_path = str(plots.plot_replay(cols, plot, title=p.name,
                                          peer=pipe.peer_log))
    res = ReplayResult(path=str(p), kind=kind, out=str(out) if out is not None else None,
                       rows=len(track), summary=summary, read_stats=read_stats,
                       wall_s=time.perf_counter() - t0, info=info, final=final,
                       plot=plot_path)
    if keep_track:
        res.info["_cols"] = cols  # type: ignore[assignment]
    return res


def _temperature_c(est: Any) -> float:
    """The air temperature the estimator scaled barometric heights with (NaN: unknown)."""
    try:
        return float(est.temperature.value_c)
    except (AttributeError, TypeError, ValueError):
        return math.nan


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

def find_logs(directory: Path) -> list[Path]:
    """Logs in a directory (recursively): *.tlog and DataFlash *.bin."""
    logs = [p for p in sorted(directory.rglob("*")) if p.is_file() and p.suffix in LOG_SUFFIXES]
    return logs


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
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as ex:
        results = list(_progress(ex.map(_replay_job, tasks), len(tasks)))
    return results


def _progress(it: Any, total: int) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return it
    return tqdm(it, total=total, desc="logs", file=sys.stderr, leave=False,
                disable=total < 2 or not sys.stderr.isatty())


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
        return client.gather(futures)
    finally:
        client.close()


# ------------------------------------------------------------------------ CLI

def add_parser(subparsers: Any) -> argparse.ArgumentParser:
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
    from companion import report

    src = Path(args.log)
    kw: dict[str, Any] = {
        "config_files": args.config,
        "vehicle_sysid": args.vehicle_sysid,
        "reference_sysid": args.reference_sysid,
        "use_reference": not args.no_reference,
        "smooth": args.smooth,
    }
    if args.config:
        _load_app_config(args.config, True)  # a bad config fails once, up front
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
