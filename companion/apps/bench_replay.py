"""Replay speed: ``heightfuse bench replay [LOG ...] [--synthetic-minutes N]``.

For each log it prints

* pymavlink parse-only: ``mavutil.mavlink_connection(path)`` and a ``recv_match()`` loop
  over every message (the yardstick);
* our fast reader alone (the message types replay uses, CRC-checked) and the ratio;
* the whole replay (parse, select, fuse, write the CSV): seconds, messages/s, × real time,
  the ratio of its time to pymavlink's parse-only pass, and the peak memory (resident set)
  of a replay in a process of its own;
* with ``--jobs 1,2``: a directory of ``--fleet`` copies of the log replayed with each
  number of worker processes (``heightfuse replay DIR --jobs N``), and the speed-up.

Without LOG it writes a synthetic tlog (the fusion simulator's multicopter flight,
:func:`companion.simulated.synthetic.write_synthetic_tlog`) and measures that.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from pymavlink import mavutil

from companion.apps.argtypes import positive_float, positive_int, positive_int_list
from companion.apps.replay import replay_file, replay_fleet
from companion.io.tlog import TlogReader
from companion.pipeline import Pipeline
from companion.simulated.synthetic import write_synthetic_tlog

# ------------------------------------------------------------------ benchmark

T = TypeVar("T")


def _timed(fn: Callable[[], T]) -> tuple[float, T]:
    t0 = time.perf_counter()
    r = fn()
    return time.perf_counter() - t0, r


def pymavlink_parse_only(path: str | Path) -> int:
    """Iterate every message with pymavlink (the yardstick)."""
    conn = mavutil.mavlink_connection(str(path))
    n = 0
    try:
        while conn.recv_match() is not None:
            n += 1
    finally:
        conn.close()
    return n


def fast_parse_only(path: str | Path) -> int:
    n = 0
    for _ in TlogReader(path, Pipeline.wanted_types()):
        n += 1
    return n


def _peak_rss_mb() -> float:
    """This process's peak resident set, MB: Linux's VmHWM (of this program image; the
    rusage maximum would carry the forking parent's over exec), else the rusage one."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _replay_peak_mb(path: str, out: str) -> float:
    """Replay one log; the process's peak resident set, MB (run in a fresh process)."""
    replay_file(path, out)
    return _peak_rss_mb()


def replay_peak_mb(path: Path, out: Path) -> float:
    """Peak memory of a replay of ``path`` in an interpreter of its own (imports and all,
    none of this process's)."""
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(_replay_peak_mb, str(path), str(out)).result()


def bench_jobs(path: Path, work: Path, jobs: list[int], fleet: int) -> list[dict[str, Any]]:
    """``fleet`` copies of a log in a directory, replayed with each number of ``jobs``."""
    src = work / "fleet"
    src.mkdir(exist_ok=True)
    for i in range(fleet):
        dst = src / f"copy{i}{path.suffix}"
        if not dst.exists():
            try:
                os.link(path, dst)
            except OSError:
                shutil.copyfile(path, dst)
    rows = []
    for n in jobs:
        out = work / f"fleet_out_{n}"
        out.mkdir(exist_ok=True)
        t0 = time.perf_counter()
        res = replay_fleet(src, out, jobs=n, progress=False)
        t = time.perf_counter() - t0
        bad = [r.error for r in res if r.error]
        if bad:
            raise RuntimeError(f"fleet replay failed: {bad[0]}")
        rows.append({"jobs": n, "logs": len(res), "s": t, "logs_per_s": len(res) / t})
    base = rows[0]["s"] if rows else 1.0
    for r in rows:
        r["speedup"] = base / r["s"]
    return rows


def bench_log(path: Path, out_dir: Path, repeat: int = 1) -> dict[str, Any]:
    t_pm, n_pm = min((_timed(lambda: pymavlink_parse_only(path)) for _ in range(repeat)),
                     key=lambda x: x[0])
    t_fast, n_fast = min((_timed(lambda: fast_parse_only(path)) for _ in range(repeat)),
                         key=lambda x: x[0])
    out = out_dir / (path.stem + ".csv")
    t_rep, res = min((_timed(lambda: replay_file(path, out)) for _ in range(repeat)),
                     key=lambda x: x[0])
    dur = res.summary.get("receive_span_s") or res.summary.get("duration_s", 0.0)
    return {
        "log": path.name, "MB": path.stat().st_size / 1e6, "messages": n_pm,
        "pymavlink_s": t_pm, "fast_read_s": t_fast, "read_ratio": t_pm / t_fast,
        "replay_s": t_rep, "msgs_per_s": n_pm / t_rep, "x_realtime": dur / t_rep,
        "replay_ratio": t_rep / t_pm, "rows": res.rows, "decoded": n_fast,
        "peak_mb": replay_peak_mb(path, out_dir / (path.stem + ".peak.csv")),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="heightfuse bench replay", description=__doc__)
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--synthetic-minutes", type=positive_float, default=10.0,
                    help="length of the synthetic log when no LOG is given")
    ap.add_argument("--repeat", type=positive_int, default=1, help="best of N runs")
    ap.add_argument("--jobs", type=positive_int_list, default=[],
                    help="directory replay scaling: comma-separated worker counts, e.g. 1,2")
    ap.add_argument("--fleet", type=positive_int, default=4,
                    help="copies of the (first) log in the --jobs directory")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory(prefix="hf-bench-") as tmp:
        tmpd = Path(tmp)
        logs = list(args.logs)
        if not logs:
            p = tmpd / f"synthetic_{args.synthetic_minutes:g}min.tlog"
            t_w, _ = _timed(lambda: write_synthetic_tlog(
                p, duration_s=60.0 * args.synthetic_minutes, imu=("HIGHRES_IMU", "RAW_IMU"),
                baro=("SCALED_PRESSURE", "SCALED_PRESSURE2"), baro_repeats=True))
            print(f"synthetic log {p.name}: {p.stat().st_size / 1e6:.1f} MB written in "
                  f"{t_w:.1f} s")
            logs = [p]
        print("| log | MB | messages | pymavlink parse s | fast reader s | reader × | "
              "replay s | msgs/s | × real time | replay / pymavlink parse | peak MB |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for p in logs:
            r = bench_log(p, tmpd, args.repeat)
            print(f"| {r['log']} | {r['MB']:.1f} | {r['messages']} | {r['pymavlink_s']:.2f} | "
                  f"{r['fast_read_s']:.2f} | {r['read_ratio']:.1f} | {r['replay_s']:.2f} | "
                  f"{r['msgs_per_s']:.0f} | {r['x_realtime']:.0f} | "
                  f"{r['replay_ratio']:.3f}× | {r['peak_mb']:.0f} |")
        jobs = args.jobs
        if jobs:
            print(f"\ndirectory replay, {args.fleet} copies of {logs[0].name} "
                  f"({os.cpu_count()} cores):\n")
            print("| --jobs | logs | s | logs/s | speed-up |")
            print("|---|---|---|---|---|")
            for j in bench_jobs(logs[0], tmpd, jobs, args.fleet):
                print(f"| {j['jobs']} | {j['logs']} | {j['s']:.2f} | {j['logs_per_s']:.2f} | "
                      f"{j['speedup']:.2f}× |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
