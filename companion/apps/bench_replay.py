"""Replay speed: ``heightfuse bench replay [LOG ...] [--synthetic-minutes N]``.

For each log it prints

* pymavlink parse-only: ``mavutil.mavlink_connection(path)`` and a ``recv_match()`` loop
  over every message (the yardstick);
* our fast reader alone (the message types replay uses, CRC-checked) and the ratio;
* the whole replay (parse, select, fuse, write the CSV): seconds, messages/s, × real time,
  and the ratio to pymavlink's parse-only pass (goal ≥ 1, moonshot ≥ 4).

Without LOG it writes a synthetic tlog (the fusion simulator's multicopter flight,
:func:`companion.simulated.synthetic.write_synthetic_tlog`) and measures that.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pymavlink import mavutil

from companion.apps.replay import replay_file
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
        "replay_ratio": t_pm / t_rep, "rows": res.rows, "decoded": n_fast,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="heightfuse bench replay", description=__doc__)
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--synthetic-minutes", type=float, default=10.0,
                    help="length of the synthetic log when no LOG is given")
    ap.add_argument("--repeat", type=int, default=1, help="best of N runs")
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
              "replay s | msgs/s | × real time | replay vs pymavlink parse |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for p in logs:
            r = bench_log(p, tmpd, args.repeat)
            print(f"| {r['log']} | {r['MB']:.1f} | {r['messages']} | {r['pymavlink_s']:.2f} | "
                  f"{r['fast_read_s']:.2f} | {r['read_ratio']:.1f} | {r['replay_s']:.2f} | "
                  f"{r['msgs_per_s']:.0f} | {r['x_realtime']:.0f} | "
                  f"{r['replay_ratio']:.2f}× |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
