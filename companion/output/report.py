"""What a replay produced (ReplayResult), its summary printed on stdout, and the fleet table.

One replay: duration, the messages used per type and source with their rates, corrupt and
dropped counts, gaps, rejected barometer samples, reference coverage, the final bias
estimates, and which IMU / barometer / attitude / calibration / temperature source was
used. A fleet: one line per log.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any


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
    cols: dict[str, Any] | None = None  # the track's columns (keep_track=True)
    # the log's own heights (keep_track=True): name -> (times, heights), vehicle clock
    lines: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)


def _fmt_counts(d: dict[str, Any], keys: list[str] | None = None) -> str:
    items = [(k, v) for k, v in d.items() if (keys is None or k in keys)
             and isinstance(v, int | float) and v]
    return ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in items) \
        or "none"


def format_report(res: ReplayResult) -> str:
    """The summary of one replay."""
    s = res.summary
    rs = res.read_stats
    c = s.get("counters", {})
    est = s.get("estimator", {})
    lines = []
    lines.append(f"replay {res.path} ({res.kind}) -> {res.out or '-'}: {res.rows} rows "
                 f"in {res.wall_s:.2f} s")
    dur = s.get("duration_s", 0.0)
    span = s.get("receive_span_s", 0.0)
    lines.append(f"duration      {dur:.1f} s on the vehicle clock"
                 + (f" (receive span {span:.1f} s, clock skew {s.get('clock_skew', 0.0):+.4f})"
                    if span else ""))
    v = s.get("vehicle")
    who = f"system {v[0]} component {v[1]}" if v else "unknown"
    lines.append(f"vehicle       {who}, "
                 f"autopilot {s.get('autopilot')}")
    streams = {(x["type"], x["sysid"], x["compid"]): x for x in s.get("streams", [])}

    def rate_of(name: str | None) -> str:
        if not name:
            return ""
        best = [x for k, x in streams.items() if k[0] == name]
        if not best:
            return ""
        x = max(best, key=lambda x: x["used"])
        return f" ({x['rate_hz']:.1f} Hz, {x['used']} used)" if x["rate_hz"] else \
            f" ({x['used']} used)"

    imu_hist = s.get("imu_history") or []
    switches = f", switched {len(imu_hist) - 1}x" if len(imu_hist) > 1 else ""
    lines.append(f"IMU           {s.get('imu') or 'none'}{rate_of(s.get('imu'))}{switches}"
                 " — the only IMU stream fed to the filter")
    lines.append(f"barometer     {s.get('baro') or 'none'}{rate_of(s.get('baro'))}")
    lines.append(f"attitude      {s.get('attitude') or 'none'}{rate_of(s.get('attitude'))}")
    if not s.get("reference_enabled", True):
        ref = "disabled (--no-reference)"
    elif s.get("reference"):
        ref = f"{s['reference']}, coverage {100.0 * s.get('reference_coverage', 0.0):.0f} %"
    else:
        ref = "none in the log"
    lines.append(f"reference     {ref}")
    info = res.info or {}
    for k in ("calibration", "gravity", "temperature", "baro_formula", "config"):
        if k in info:
            lines.append(f"{k:<13} {info[k]}")
    lines.append("messages      type sysid/compid: count, used, rate where present, gaps")
    for x in s.get("streams", []):
        gaps = (f"  {_plural(x['gaps'], 'gap')}, {x['gap_s']:.1f} s" if x.get("gaps")
                else "")
        lines.append(f"  {x['type']:<24} {x['sysid']:>3}/{x['compid']:<3} {x['count']:>8} "
                     f"{x['used']:>8} {x['rate_hz']:8.1f} Hz{gaps}")
    lines.extend(_gap_lines(s.get("streams", []), s.get("streams_t0", 0.0)))
    if rs:
        lines.append(f"reader        {rs.get('frames', 0)} frames ok, "
                     f"crc errors {rs.get('crc_errors', 0)}, bad bytes {rs.get('bad_bytes', 0)}"
                     f", resyncs {rs.get('resyncs', 0)}, truncated tail "
                     f"{rs.get('truncated_tail', 0)} B"
                     + (f", unknown ids {rs['unknown_ids']}" if rs.get("unknown_ids") else ""))
    lines.append(f"gaps          IMU gaps {c.get('imu_gaps', 0)} (largest "
                 f"{c.get('max_imu_gap_s', 0.0):.2f} s), estimator gaps {est.get('imu_gaps', 0)}"
                 f", clock epochs {c.get('epochs', 0)}")
    lines.append("barometer     used {}, rejected {}, down-weighted {}, repeats skipped {}, "
                 "invalid {}, stuck {}, resets {}".format(
                     est.get("baro_used", 0), est.get("baro_rejected", 0),
                     est.get("baro_downweighted", 0), c.get("baro_repeats", 0),
                     est.get("baro_invalid", 0), est.get("baro_stuck", 0),
                     est.get("baro_resets", 0)))
    lines.append("skipped       " + _fmt_counts(c, [
        "other_system_imu", "other_imu_stream", "imu_not_updated", "imu_rejected",
        "imu_backwards",
        "other_baro_stream", "other_attitude_stream", "reference_repeats",
        "reference_ignored", "reference_before_clock", "reference_rejected", "reference_revoked",
        "reference_bad_time", "time_dropped", "undecodable"]))
    lines.append("estimator     " + _fmt_counts(est, [
        "imu_nonfinite", "imu_backwards", "imu_no_attitude", "attitude_invalid", "attitude_jumps",
        "baro_early", "reference_used", "reference_invalid", "reference_out_of_order",
        "reference_regained", "zupt_updates"]))
    f = res.final or {}
    if f:
        lines.append(f"final         height {f.get('height_m', 0.0):+.2f} m "
                     f"(σ {f.get('height_std_m', 0.0):.2f} m), accel bias "
                     f"{f.get('accel_bias_mps2', 0.0):+.3f} m/s², baro bias "
                     f"{f.get('baro_bias_m', 0.0):+.2f} m")
    if res.plot:
        lines.append(f"plot          {res.plot}")
    return "\n".join(lines)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _gap_lines(streams: list[dict[str, Any]], t0: float, shown: int = 3) -> list[str]:
    """The gaps of the streams used, largest first (from the log's start)."""
    out = []
    for x in streams:
        if not x.get("gaps") or not x.get("used"):
            continue
        big = ", ".join(f"{dt:.1f} s at +{t - t0:.1f} s" for t, dt in x["largest_gaps"][:shown])
        more = f" (and {x['gaps'] - shown} more)" if x["gaps"] > shown else ""
        out.append(f"  gaps of {x['type']} {x['sysid']}/{x['compid']}: {big}{more}")
    return out


def fleet_table(results: list[ReplayResult], wall_s: float | None = None) -> str:
    """One line per log: what it was, what was used, how it ended."""
    head = (f"{'log':<32} {'kind':<9} {'dur s':>7} {'rows':>7} {'IMU':<15} {'baro':<16} "
            f"{'ref':>5} {'crc':>5} {'h end':>7} {'σ end':>6} {'bias':>7} {'wall s':>6}  status")
    lines = [head, "-" * len(head)]
    ok = 0
    total_dur = 0.0
    paths = [r.path for r in results]
    try:
        root = os.path.commonpath(paths) if len(paths) > 1 else os.path.dirname(paths[0])
    except (ValueError, IndexError):
        root = ""
    for r in results:
        name = os.path.relpath(r.path, root) if root else r.path
        name = name if len(name) <= 32 else "…" + name[-31:]
        if r.error:
            lines.append(f"{name:<32} {'':<9} {'':>7} {'':>7} {'':<15} {'':<16} {'':>5} "
                         f"{'':>5} {'':>7} {'':>6} {'':>7} {'':>6}  ERROR {r.error}")
            continue
        ok += 1
        s = r.summary
        f = r.final
        total_dur += s.get("duration_s", 0.0)
        ref = f"{100 * s.get('reference_coverage', 0.0):.0f}%" if s.get("reference") else "-"
        lines.append(
            f"{name:<32} {r.kind:<9} {s.get('duration_s', 0.0):7.1f} {r.rows:7d} "
            f"{(s.get('imu') or '-'):<15} {(s.get('baro') or '-'):<16} {ref:>5} "
            f"{r.read_stats.get('crc_errors', 0):5d} {f.get('height_m', 0.0):+7.2f} "
            f"{f.get('height_std_m', 0.0):6.2f} {f.get('accel_bias_mps2', 0.0):+7.3f} "
            f"{r.wall_s:6.2f}  ok")
    tail = f"{ok}/{len(results)} logs ok, {total_dur:.0f} s of flight"
    if wall_s is not None:
        tail += f" in {wall_s:.1f} s wall"
        if wall_s > 0 and total_dur > 0:
            tail += f" ({total_dur / wall_s:.0f}× real time)"
    lines.append(tail)
    return "\n".join(lines)
