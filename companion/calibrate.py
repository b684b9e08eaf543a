"""``heightfuse calibrate``: accelerometer bias and gain from static orientations.

From a log::

    heightfuse calibrate LOG [--out FILE.toml] [--latitude DEG --altitude M | --gravity G]
                             [--min-still S] [--cross-axis] [--sysid N] [--clip-g G]

LOG is a MAVLink telemetry log (.tlog: HIGHRES_IMU preferred, else SCALED_IMU,
SCALED_IMU2 or RAW_IMU, whose accelerations are in milli-g and rates in mrad/s) or an
ArduPilot DataFlash log (.bin: the IMU message, m/s² and rad/s).

Live and guided::

    heightfuse calibrate --connect udpin:0.0.0.0:14550 [--min-orientations 6] [--tilted N]
                         [--timeout S] [--out FILE.toml]

asks for each of the six faces in turn, waits until the vehicle is still, shows progress on
stderr and fits once all are collected. The math is :mod:`fusion.calibration` and
:mod:`fusion.static_detect`; this module only reads data, prints and writes the TOML table
that :func:`companion.config.load_config` reads back (``[calibration]``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.bounds import (
    ALTITUDE_MAX_M,
    ALTITUDE_MIN_M,
    CLIP_MIN_G,
    GRAVITY_MAX_MPS2,
    GRAVITY_MIN_MPS2,
    LATITUDE_MAX_DEG,
    plausible_altitude,
    plausible_gravity,
    plausible_latitude,
)
from companion.errors import UsageError
from companion.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL, msg_id
from fusion.atmosphere import G0, normal_gravity
from fusion.calibration import (
    ORIENTATIONS,
    PROMPTS,
    TILTED,
    CalibrationOptions,
    CalibrationReport,
    assess,
    classify_orientation,
)
from fusion.static_detect import (
    CleanStats,
    StillConfig,
    StillSegment,
    StillTracker,
    clean_imu,
    find_still_segments,
)

log = logging.getLogger(__name__)

IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "RAW_IMU")  # in order of preference
MILLI_G = G0 / 1000.0
DATAFLASH_SUFFIXES = (".bin", ".px4log", ".log")  # .log: DataFlash text


def _usage_error(msg: str) -> Exception:
    return UsageError(msg)


# --------------------------------------------------------------------------- decoding


def imu_from_mavlink(msg: Any) -> tuple[float, tuple[float, float, float],
                                        tuple[float, float, float]] | None:
    """(t s, accel m/s² FRD, gyro rad/s) of one MAVLink IMU message, or None."""
    kind = msg.get_type()
    if kind == "HIGHRES_IMU":
        return (msg.time_usec * 1e-6, (msg.xacc, msg.yacc, msg.zacc),
                (msg.xgyro, msg.ygyro, msg.zgyro))
    if kind in ("SCALED_IMU", "SCALED_IMU2", "RAW_IMU"):
        t = msg.time_usec * 1e-6 if kind == "RAW_IMU" else msg.time_boot_ms * 1e-3
        return (t, (msg.xacc * MILLI_G, msg.yacc * MILLI_G, msg.zacc * MILLI_G),
                (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3))
    return None


def imu_from_dataflash(msg: Any) -> tuple[float, tuple[float, float, float],
                                          tuple[float, float, float]] | None:
    names = getattr(msg, "_fieldnames", ())
    if "TimeUS" in names:
        t = msg.TimeUS * 1e-6
    elif "TimeMS" in names:
        t = msg.TimeMS * 1e-3
    else:
        return None
    return (t, (msg.AccX, msg.AccY, msg.AccZ), (msg.GyrX, msg.GyrY, msg.GyrZ))


@dataclass(slots=True)
class ImuSeries:
    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    message: str  # e.g. "HIGHRES_IMU from system 1"
    others: list[str] = field(default_factory=list)  # IMU streams present but not used


def _progress(total: int, desc: str) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, unit="B", unit_scale=True, desc=desc, disable=None, leave=False,
                file=sys.stderr)


def _collect(rows: list[tuple[float, tuple, tuple]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.fromiter((r[0] for r in rows), float, len(rows))
    a = np.asarray([r[1] for r in rows], dtype=float).reshape(-1, 3)
    g = np.asarray([r[2] for r in rows], dtype=float).reshape(-1, 3)
    return t, a, g


def read_imu_log(path: str | Path, sysid: int | None = None) -> ImuSeries:
    """The vehicle's IMU stream from a tlog or a DataFlash .bin (see the module doc)."""
    from pymavlink import mavutil

    p = Path(path)
    if not p.is_file():
        raise _usage_error(f"{p}: no such file")
    if p.stat().st_size == 0:
        raise _usage_error(f"{p}: empty file")
    dataflash = p.suffix.lower() in DATAFLASH_SUFFIXES
    try:
        conn = mavutil.mavlink_connection(str(p), dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises anything on a file of the wrong kind
        raise _usage_error(f"{p}: cannot open as a {'DataFlash' if dataflash else 'MAVLink'} "
                           f"log: {exc}") from exc
    streams: dict[tuple[int, str], list] = {}
    order: list[int] = []
    bar = _progress(p.stat().st_size, f"reading {p.name}")
    count = 0
    try:
        while True:
            try:
                msg = conn.recv_match(type=["IMU"] if dataflash else list(IMU_TYPES))
            except Exception as exc:
                raise _usage_error(f"{p}: unreadable log ({type(exc).__name__}: {exc})") from exc
            if msg is None:
                break
            count += 1
            if bar is not None and count % 4000 == 0:
                pos = getattr(conn, "offset", None)
                if pos is None and getattr(conn, "f", None) is not None:
                    pos = conn.f.tell()
                if pos is not None:
                    bar.n = min(int(pos), bar.total)
                    bar.refresh()
            if dataflash:
                inst = int(getattr(msg, "I", 0) or 0) if "I" in msg._fieldnames else 0
                key = (inst, "IMU")
                row = imu_from_dataflash(msg)
            else:
                key = (msg.get_srcSystem(), msg.get_type())
                row = imu_from_mavlink(msg)
            if row is None:
                continue
            if key[0] not in order:
                order.append(key[0])
            streams.setdefault(key, []).append(row)
    finally:
        if bar is not None:
            bar.close()
        with contextlib.suppress(Exception):  # closing must not mask the result
            conn.close()
    kinds = "IMU" if dataflash else "HIGHRES_IMU, SCALED_IMU, SCALED_IMU2 or RAW_IMU"
    if not streams:
        raise _usage_error(f"{p}: no {kinds} messages (not a "
                           f"{'DataFlash' if dataflash else 'MAVLink telemetry'} log?)")
    if dataflash:
        chosen_sys = min(order)
        key = (chosen_sys, "IMU")
        label = f"IMU instance {chosen_sys} (DataFlash)"
    else:
        if sysid is not None:
            if sysid not in order:
                raise _usage_error(f"{p}: no IMU messages from system {sysid} "
                                   f"(systems with IMU: {sorted(order)})")
            chosen_sys = sysid
        else:
            chosen_sys = order[0]
        kind = next(k for k in IMU_TYPES if (chosen_sys, k) in streams)
        key = (chosen_sys, kind)
        label = f"{kind} from system {chosen_sys}"
    others = [f"{k} from {'instance' if dataflash else 'system'} {s} ({len(v)})"
              for (s, k), v in sorted(streams.items()) if (s, k) != key]
    t, a, g = _collect(streams[key])
    return ImuSeries(t, a, g, label, others)


# --------------------------------------------------------------------------- options


def gravity_from_args(args: argparse.Namespace) -> tuple[float, str]:
    if args.gravity is not None:
        if args.latitude is not None or args.altitude is not None:
            raise _usage_error("give either --gravity or --latitude/--altitude, not both")
        if not plausible_gravity(args.gravity):
            raise _usage_error(f"--gravity {args.gravity}: expected {GRAVITY_MIN_MPS2:g}–"
                               f"{GRAVITY_MAX_MPS2:g} m/s²")
        return float(args.gravity), "given with --gravity"
    if args.latitude is not None:
        if not plausible_latitude(args.latitude):
            raise _usage_error(f"--latitude {args.latitude}: expected −{LATITUDE_MAX_DEG:g} to "
                               f"{LATITUDE_MAX_DEG:g} degrees")
        alt = 0.0 if args.altitude is None else float(args.altitude)
        if not plausible_altitude(alt):
            raise _usage_error(f"--altitude {args.altitude}: expected {ALTITUDE_MIN_M:g} to "
                               f"{ALTITUDE_MAX_M:g} m")
        g = normal_gravity(args.latitude, alt)
        return g, (f"WGS-84 normal gravity at {args.latitude:g}°, {alt:g} m with free-air "
                   f"correction" + ("; no --altitude: 0 m" if args.altitude is None else ""))
    if args.altitude is not None:
        raise _usage_error("--altitude needs --latitude")
    return G0, ("standard gravity, no --latitude/--gravity given: local g differs by up to "
                "±0.3 %, which becomes a common gain error")


def still_config_from_args(args: argparse.Namespace) -> StillConfig:
    if not (args.min_still > 0.0 and math.isfinite(args.min_still)):
        raise _usage_error(f"--min-still {args.min_still}: expected a positive duration")
    if not (args.still_accel_std > 0.0 and args.still_gyro_std > 0.0):
        raise _usage_error("--still-accel-std and --still-gyro-std must be positive")
    if args.repeat_run < 3:
        raise _usage_error(f"--repeat-run {args.repeat_run}: expected at least 3")
    if not (args.clip_g > CLIP_MIN_G and math.isfinite(args.clip_g)):
        raise _usage_error(f"--clip-g {args.clip_g}: expected more than {CLIP_MIN_G:g} g")
    return StillConfig(
        window_s=min(0.5, args.min_still / 2.0),
        min_duration_s=args.min_still,
        accel_std_max_mps2=args.still_accel_std,
        gyro_std_max_rps=args.still_gyro_std,
        clip_level_mps2=args.clip_g * G0,
        repeat_run=args.repeat_run,
    )


# --------------------------------------------------------------------------- output


def _vec(v: Any, digits: int = 4) -> str:
    return "(" + ", ".join(f"{float(x):+.{digits}f}" for x in v) + ")"


def format_report(rep: CalibrationReport, source: str, imu: str,
                  stats: CleanStats | None, min_still: float) -> str:
    lines = [f"calibration from {source}", f"IMU: {imu}"]
    if stats is not None:
        lines.append(f"samples: {stats.total} ({stats.nonfinite} non-finite skipped, "
                     f"{stats.backwards} out of order skipped)")
    lines.append(f"still segments (≥ {min_still:g} s): {len(rep.segments)}")
    res = rep.fit.residuals_mg if rep.fit is not None else None
    if rep.segments:
        lines.append("   #  orientation  time (s)            n  mean accel (m/s²)"
                     "                residual (mg)")
    for i, (seg, lab) in enumerate(zip(rep.segments, rep.labels, strict=True)):
        r = f"{res[i]:+8.3f}" if res is not None else "       –"
        lines.append(f"  {i + 1:2d}  {lab:<11s}  {seg.t0:8.2f}–{seg.t1:<8.2f} {seg.n:6d}  "
                     f"{_vec(seg.accel_mean)}  {r}")
    lines.append(f"orientations present: {', '.join(rep.present) or 'none'}; "
                 f"missing: {', '.join(rep.missing) or 'none'}")
    lines.append(f"gravity: {rep.gravity:.5f} m/s² ({rep.gravity_source})")
    lines.extend(f"note: {n}" for n in rep.notes)
    if rep.fit is not None and not rep.refused:
        f = rep.fit
        lines.append(f"bias: {_vec(f.bias, 5)} m/s²  ±{_vec(f.bias_std, 5)} (1σ)")
        lines.append(f"gain: {_vec(f.gain, 6)}  ±{_vec(f.gain_std, 6)} (1σ)")
        if f.cross_axis:
            lines.append("cross-axis matrix M (y = M f + b): "
                         + "; ".join(_vec(row, 6) for row in f.matrix)
                         + " — the estimator applies the per-axis gains only")
        lines.append(f"condition number: {f.condition:.3g}, residuals "
                     f"{float(np.sqrt(np.mean(f.residuals_mg ** 2))):.3f} mg RMS")
    lines.append(f"verdict: {rep.verdict} — {rep.reason}")
    return "\n".join(lines)


def _toml_float(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError("non-finite value in the calibration")
    return repr(round(x, 9) + 0.0)


def _toml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)  # a JSON string is a TOML basic string


def _toml_array(vals: Any, fmt: Any = _toml_float) -> str:
    return "[" + ", ".join(fmt(v) for v in vals) + "]"


def calibration_toml(rep: CalibrationReport, source: str) -> str:
    """The ``[calibration]`` table (hand-formatted, deterministic)."""
    f = rep.fit
    if f is None or rep.refused:
        raise ValueError("no calibration to write")
    out = [
        "# Accelerometer calibration written by `heightfuse calibrate` (fusion.calibration).",
        "# Model: y = diag(accel_gain) f + accel_bias_mps2, body FRD (level at rest: (0, 0, -g)).",
        f"# Note: {rep.notes[0]}." if rep.notes else "",
        "# Use it with --config FILE, or merge the table into your config.",
        "",
        "[calibration]",
        f"accel_bias_mps2 = {_toml_array(f.bias)}",
        f"accel_gain = {_toml_array(f.gain)}",
        f"gravity_mps2 = {_toml_float(rep.gravity)}",
        f"source = {_toml_str(source)}",
        "# informational (ignored by the estimator)",
        f"verdict = {_toml_str(rep.verdict)}",
        f"verdict_reason = {_toml_str(rep.reason)}",
        f"gravity_source = {_toml_str(rep.gravity_source)}",
        f"orientations = {_toml_array(rep.labels, _toml_str)}",
        f"residuals_mg = {_toml_array(f.residuals_mg)}",
        f"missing_orientations = {_toml_array(rep.missing, _toml_str)}",
        f"accel_bias_std_mps2 = {_toml_array(f.bias_std)}",
        f"accel_gain_std = {_toml_array(f.gain_std)}",
        f"condition_number = {_toml_float(f.condition)}",
    ]
    if f.cross_axis:
        out.append("cross_axis_matrix = [" + ", ".join(_toml_array(r) for r in f.matrix) + "]")
    return "\n".join(line for line in out if line is not None) + "\n"


AUTOPILOT_NOTE = ("ArduPilot and PX4 apply their own accelerometer calibration to these "
                  "streams: this fit is what remains in the data the estimator reads")


def _finish(rep: CalibrationReport, args: argparse.Namespace, source: str, imu: str,
            stats: CleanStats | None, min_still: float) -> int:
    rep.notes.append(AUTOPILOT_NOTE)
    print(format_report(rep, source, imu, stats, min_still))
    if rep.refused:
        raise _usage_error(f"refused: {rep.reason}")
    if args.out:
        out = Path(args.out)
        try:
            out.write_text(calibration_toml(rep, source), encoding="utf-8")
        except OSError as exc:
            raise _usage_error(f"cannot write {out}: {exc}") from exc
        print(f"wrote {out}")
    return 0


def _options(args: argparse.Namespace, g: float, g_source: str) -> CalibrationOptions:
    return CalibrationOptions(gravity=g, gravity_source=g_source, cross_axis=args.cross_axis,
                              repeat_run=args.repeat_run)


# --------------------------------------------------------------------------- from a log


def run_log(args: argparse.Namespace) -> int:
    g, g_source = gravity_from_args(args)
    still = still_config_from_args(args)
    series = read_imu_log(args.log, args.sysid)
    t, a, gy, stats = clean_imu(series.t, series.accel, series.gyro)
    if stats.nonfinite or stats.backwards:
        log.warning("skipped %d non-finite and %d out-of-order IMU samples",
                    stats.nonfinite, stats.backwards)
    for other in series.others:
        log.info("not used: %s", other)
    if len(t) < 3:
        raise _usage_error(f"{args.log}: only {len(t)} usable IMU samples")
    det = find_still_segments(t, a, gy, still)
    if det.clipped_total:
        log.warning("%d samples at the clip level (%.1f m/s²) in the log", det.clipped_total,
                    still.clip_level_mps2)
    rep = assess(det.segments, _options(args, g, g_source), det.longest_still_s,
                 still.min_duration_s)
    return _finish(rep, args, Path(args.log).name, series.message, stats,
                   still.min_duration_s)


# --------------------------------------------------------------------------- live, guided


@dataclass(slots=True)
class LiveSession:
    """State of the guided collection: which faces we have, what to ask next."""

    min_orientations: int = 6
    tilted_wanted: int = 0
    faces: dict[str, StillSegment] = field(default_factory=dict)
    tilted: list[StillSegment] = field(default_factory=list)

    @property
    def missing(self) -> list[str]:
        return [o for o in ORIENTATIONS if o not in self.faces]

    @property
    def done(self) -> bool:
        return len(self.faces) >= self.min_orientations and len(self.tilted) >= self.tilted_wanted

    def next_prompt(self) -> str:
        if len(self.faces) < self.min_orientations and self.missing:
            o = self.missing[0]
            return f"place the vehicle {PROMPTS[o]} [{o}] and hold it still"
        return "tilt the vehicle to another pose (e.g. resting on two edges) and hold it still"

    def segments(self) -> list[StillSegment]:
        faces = [self.faces[o] for o in ORIENTATIONS if o in self.faces]
        return sorted(faces + self.tilted, key=lambda s: s.t0)

    def offer(self, seg: StillSegment) -> str:
        """Take a finished still segment; returns what to tell the user."""
        label = classify_orientation(seg.accel_mean)
        if label == TILTED:
            self.tilted.append(seg)
            return f"got a tilted pose ({len(self.tilted)})"
        if label in self.faces:
            return f"already have {label}"
        self.faces[label] = seg
        return f"got {label} ({len(self.faces)}/{len(ORIENTATIONS)})"


def _request_streams(conn: Any, target: tuple[int, int], names: tuple[str, ...],
                     rate_hz: float) -> None:
    for name in names:
        conn.mav.command_long_send(target[0], target[1], MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   msg_id(name), 1e6 / rate_hz, 0, 0, 0, 0, 0)


def run_live(args: argparse.Namespace) -> int:
    from pymavlink import mavutil

    g, g_source = gravity_from_args(args)
    still = still_config_from_args(args)
    if not 1 <= args.min_orientations <= 6:
        raise _usage_error(f"--min-orientations {args.min_orientations}: expected 1–6")
    if args.tilted < 0:
        raise _usage_error(f"--tilted {args.tilted}: expected 0 or more")
    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise _usage_error(f"--timeout {args.timeout}: expected a positive duration")
    try:
        conn = mavutil.mavlink_connection(args.connect, source_system=args.source_system,
                                          source_component=190, dialect="ardupilotmega")
    except Exception as exc:
        raise _usage_error(f"cannot connect to {args.connect}: {exc}") from exc
    start = time.monotonic()
    deadline = start + args.timeout
    session = LiveSession(args.min_orientations, args.tilted)
    tracker = StillTracker(still)
    stats = CleanStats()
    target: tuple[int, int] | None = None
    stream: str | None = None
    asked_at = -math.inf
    asks = 0
    last_prompt = ""
    last_line = 0.0
    err = sys.stderr

    def say(text: str) -> None:
        if err.isatty():
            err.write("\r\033[K")
        print(text, flush=True)

    try:
        say(f"waiting for a vehicle on {args.connect} (timeout {args.timeout:g} s)")
        while not session.done:
            now = time.monotonic()
            if now >= deadline:
                miss = ", ".join(session.missing) or "none"
                if target is None:
                    raise _usage_error(f"timed out after {args.timeout:g} s: no vehicle heard "
                                       f"on {args.connect}")
                if stream is None:
                    raise _usage_error(f"timed out after {args.timeout:g} s: no IMU messages "
                                       f"from system {target[0]}")
                if len(session.faces) < session.min_orientations:
                    raise _usage_error(f"timed out after {args.timeout:g} s: missing "
                                       f"orientations {miss}")
                raise _usage_error(f"timed out after {args.timeout:g} s: missing "
                                   f"{session.tilted_wanted - len(session.tilted)} tilted "
                                   f"pose(s)")
            msg = conn.recv_match(type=["HEARTBEAT", *IMU_TYPES], blocking=True,
                                  timeout=min(0.2, max(deadline - now, 0.01)))
            if (target is not None and stream != "HIGHRES_IMU" and now - asked_at > 2.0
                    and (stream is None or asks < 2)):
                # ask for HIGHRES_IMU (even when an older stream already flows); unanswered
                # for 2 s: ask again, and for RAW_IMU / SCALED_IMU; nothing at all: keep asking
                names = (("HIGHRES_IMU",) if asks == 0
                         else ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU"))
                _request_streams(conn, target, names, 200.0)
                asked_at = now
                asks += 1
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if target is None and (args.sysid is None or src[0] == args.sysid) \
                        and msg.type != mavutil.mavlink.MAV_TYPE_GCS \
                        and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                    target = src
                    say(f"vehicle: system {src[0]}, component {src[1]}")
                continue
            if args.sysid is not None and src[0] != args.sysid:
                continue
            if target is None:
                target = src
            if src[0] != target[0]:
                continue
            if stream is None or (kind == "HIGHRES_IMU" and stream != kind):
                if stream is not None:
                    tracker = StillTracker(still)  # switch to the preferred stream
                stream = kind
                say(f"IMU: {kind} from system {src[0]}")
                last_prompt = ""
            if kind != stream:
                continue
            row = imu_from_mavlink(msg)
            if row is None:
                continue
            stats.total += 1
            t, acc, gyr = row
            if not all(math.isfinite(v) for v in (t, *acc, *gyr)):
                stats.nonfinite += 1
                continue
            if t <= tracker.last_t:
                stats.backwards += 1
                continue
            seg = tracker.add(t, acc, gyr)
            if seg is not None:
                if seg.saturated(args.repeat_run):
                    raise _usage_error(
                        f"refused: saturation: the pose at t={seg.t0:.1f} s has "
                        f"{seg.clipped} samples at the clip level ({still.clip_level_mps2:.1f} "
                        f"m/s²) or {seg.max_repeat} identical samples at its extreme")
                say(session.offer(seg) + ("; missing: " + (", ".join(session.missing) or
                                                           "none")))
                last_prompt = ""
            prompt = session.next_prompt()
            if prompt != last_prompt and not session.done:
                say(prompt)
                last_prompt = prompt
            if now - last_line > (0.25 if err.isatty() else 1.0):
                last_line = now
                mean = tracker.current_mean()
                if tracker.waiting_for_motion:
                    state = "collected: move to the next pose"
                elif mean is not None and tracker.still_for > 0.0:
                    state = (f"still ({classify_orientation(mean)}) "
                             f"{tracker.still_for:4.1f}/{still.min_duration_s:g} s")
                else:
                    state = "moving"
                line = (f"{state} | have {len(session.faces)}/{session.min_orientations}"
                        f" | missing: {', '.join(session.missing) or 'none'}")
                err.write(("\r\033[K" + line) if err.isatty() else line + "\n")
                err.flush()
    finally:
        if err.isatty():
            err.write("\n")
        with contextlib.suppress(Exception):  # closing must not mask the result
            conn.close()
    rep = assess(session.segments(), _options(args, g, g_source), None, still.min_duration_s)
    imu = f"{stream} from system {target[0] if target else '?'} (live)"
    return _finish(rep, args, args.connect, imu, stats, still.min_duration_s)


# --------------------------------------------------------------------------- CLI


def run(args: argparse.Namespace) -> int:
    if (args.log is None) == (args.connect is None):
        raise _usage_error("give a LOG file or --connect URL (one of them)")
    return run_live(args) if args.connect else run_log(args)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "calibrate",
        help="accelerometer bias and gain from static orientations",
        description="Fit accelerometer bias and per-axis gain from still poses (six faces, "
        "plus tilted ones for a check) in a log or live, guided, over MAVLink.",
    )
    p.add_argument("log", nargs="?", metavar="LOG", help="tlog or DataFlash .bin")
    p.add_argument("--connect", metavar="URL", help="live: pymavlink connection string")
    p.add_argument("--out", metavar="FILE.toml", help="write the [calibration] table here")
    p.add_argument("--latitude", type=float, metavar="DEG", help="for local gravity")
    p.add_argument("--altitude", type=float, metavar="M", help="ellipsoidal height, m")
    p.add_argument("--gravity", type=float, metavar="G", help="local gravity, m/s²")
    p.add_argument("--min-still", type=float, default=2.0, metavar="S",
                   help="shortest still segment used (s, default 2)")
    p.add_argument("--cross-axis", action="store_true",
                   help="also fit cross-axis terms (needs ≥ 9 directions)")
    p.add_argument("--sysid", type=int, help="the vehicle's system id (default: the first)")
    p.add_argument("--clip-g", type=float, default=16.0, metavar="G",
                   help="accelerometer clip level in g (default 16)")
    p.add_argument("--repeat-run", type=int, default=25, metavar="N",
                   help="identical samples at the extreme that mean clipping (default 25;"
                   " raise it for noise-free simulated data)")
    p.add_argument("--still-accel-std", type=float, default=0.1, metavar="MPS2",
                   help="still: accel std per axis below this (default 0.1 m/s²)")
    p.add_argument("--still-gyro-std", type=float, default=0.02, metavar="RPS",
                   help="still: gyro std per axis below this (default 0.02 rad/s)")
    p.add_argument("--min-orientations", type=int, default=6, metavar="N",
                   help="live: faces to collect before fitting (default 6)")
    p.add_argument("--tilted", type=int, default=0, metavar="N",
                   help="live: extra tilted poses to collect (a check of the fit)")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="live: give up after this long (default 600 s)")
    p.add_argument("--source-system", type=int, default=255, metavar="ID",
                   help="live: our MAVLink system id (default 255)")
    p.set_defaults(func=run)
    return p
