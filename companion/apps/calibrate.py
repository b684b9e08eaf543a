"""``heightfuse calibrate``: accelerometer bias and gain from static orientations (an app).

From a log::

    heightfuse calibrate LOG [--out FILE.toml] [--latitude DEG --altitude M | --gravity G]
                             [--min-still S] [--cross-axis] [--sysid N] [--clip-g G]

LOG is a MAVLink telemetry log (a tlog: HIGHRES_IMU preferred, else SCALED_IMU, SCALED_IMU2,
SCALED_IMU3 or RAW_IMU, whose accelerations are in milli-g and rates in mrad/s) or an
ArduPilot DataFlash log (the IMU message, m/s² and rad/s), told apart by their bytes and read
with the readers and decoders replay uses (:mod:`companion.io`, :mod:`companion.decode`).

Live and guided::

    heightfuse calibrate --connect udpin:0.0.0.0:14550 [--min-orientations 6] [--tilted N]
                         [--timeout S] [--out FILE.toml]

talks to the vehicle over the companion's own link (:class:`companion.link.Link`: the
first autopilot HEARTBEAT, its IMU asked for with the ArduPilot fallbacks), asks for each
of the six faces in turn, waits until the vehicle is still, shows progress on stderr and
fits once all are collected. The math is :mod:`fusion.calibration` and
:mod:`fusion.static_detect`; this module only reads data, prints and writes the TOML table
that :func:`companion.config.load_config` reads back (``[calibration]``).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion import decode
from companion.apps.progress import ByteProgress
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
from companion.config import LinkConfig, check_link
from companion.errors import UsageError
from companion.io.connect import make_backend
from companion.io.dataflash_parser import DataFlashError, DataFlashLog
from companion.io.logs import DATAFLASH, detect_kind
from companion.io.tlog import TlogReader
from companion.link import Link
from companion.mavlink import IMU_TYPES, Message
from companion.output.calibration import calibration_toml, format_report
from companion.output.files import check_distinct, check_writable
from companion.pipeline.authority import Identity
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

LIVE_IMU_RATE_HZ = 200.0  # asked of a live vehicle
CALIBRATE_COMPID = 190  # our component while calibrating (MAV_COMP_ID_MISSIONPLANNER)
IMU_RANK = {name: i for i, name in enumerate(IMU_TYPES)}  # order of preference


def _usage_error(msg: str) -> Exception:
    return UsageError(msg)


# --------------------------------------------------------------------------- from a log


@dataclass(slots=True)
class ImuSeries:
    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    message: str  # e.g. "HIGHRES_IMU from system 1"
    others: list[str] = field(default_factory=list)  # IMU streams present but not used


def _imu_streams(path: Path) -> tuple[str, dict[tuple[int, str], list[decode.ImuTuple]]]:
    """Every IMU stream of a log by (system or instance, message type), in the order first
    heard: the readers and decoders replay uses."""
    streams: dict[tuple[int, str], list[decode.ImuTuple]] = {}
    kind = detect_kind(path)
    if kind == DATAFLASH:
        try:
            with DataFlashLog(path, types=("IMU",)) as lg:
                blocks = list(lg.blocks({"IMU": None})) if lg.types().get("IMU") else []
        except DataFlashError as exc:
            raise _usage_error(str(exc)) from None
        for block in blocks:
            cols = block["IMU"]
            t = decode.df_time_s(cols)
            if t is None:
                continue
            inst = np.asarray(cols["I"]) if "I" in cols else np.zeros(t.size, np.int64)
            rows = np.column_stack((t, *decode.df_imu(cols)))
            for i, row in zip(inst.tolist(), rows.tolist(), strict=True):
                if math.isfinite(row[0]):
                    streams.setdefault((int(i), "IMU"), []).append(tuple(row))
        return kind, streams
    with ByteProgress(path) as bar:
        for m in TlogReader(path, IMU_TYPES, progress=bar.tick):
            name = m.get_type()
            row = decode.IMU_DECODERS[name](m)
            if row is not None:
                streams.setdefault((m.get_srcSystem(), name), []).append(row)
    return kind, streams


def read_imu_log(path: str | Path, sysid: int | None = None) -> ImuSeries:
    """The vehicle's IMU stream from a tlog or a DataFlash log (see the module doc): the
    first system heard (or ``sysid``), its best IMU message."""
    p = Path(path)
    kind, streams = _imu_streams(p)
    dataflash = kind == DATAFLASH
    if not streams:
        kinds = "IMU" if dataflash else ", ".join(IMU_TYPES[:-1]) + " or " + IMU_TYPES[-1]
        raise _usage_error(f"{p}: no {kinds} messages (not a "
                           f"{'DataFlash' if dataflash else 'MAVLink telemetry'} log?)")
    order = list(dict.fromkeys(s for s, _ in streams))
    if dataflash:
        chosen = min(order)
        key = (chosen, "IMU")
        label = f"IMU instance {chosen} (DataFlash)"
    else:
        if sysid is not None and sysid not in order:
            raise _usage_error(f"{p}: no IMU messages from system {sysid} "
                               f"(systems with IMU: {sorted(order)})")
        chosen = sysid if sysid is not None else order[0]
        key = min((k for k in streams if k[0] == chosen), key=lambda k: IMU_RANK[k[1]])
        label = f"{key[1]} from system {chosen}"
    others = [f"{k} from {'instance' if dataflash else 'system'} {s} ({len(v)})"
              for (s, k), v in sorted(streams.items()) if (s, k) != key]
    rows = np.asarray(streams[key], dtype=float).reshape(-1, 7)
    return ImuSeries(rows[:, 0].copy(), rows[:, 1:4].copy(), rows[:, 4:7].copy(), label, others)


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


class _Console:
    """Prompts on stdout, a progress line on stderr (rewritten in place on a terminal)."""

    def __init__(self) -> None:
        self.err = sys.stderr
        self._last_line = 0.0

    def say(self, text: str) -> None:
        if self.err.isatty():
            self.err.write("\r\033[K")
        print(text, flush=True)

    def progress(self, now: float, line: str) -> None:
        if now - self._last_line <= (0.25 if self.err.isatty() else 1.0):
            return
        self._last_line = now
        self.err.write(("\r\033[K" + line) if self.err.isatty() else line + "\n")
        self.err.flush()

    def done(self) -> None:
        if self.err.isatty():
            self.err.write("\n")


class LiveCollector:
    """The IMU samples of a live vehicle into still segments, with prompts and progress:
    the best IMU message the vehicle sends is used (a better one replaces it)."""

    def __init__(self, session: LiveSession, still: StillConfig, repeat_run: int,
                 console: _Console) -> None:
        self.session = session
        self.still = still
        self.repeat_run = repeat_run
        self.console = console
        self.tracker = StillTracker(still)
        self.stats = CleanStats()
        self.stream: str | None = None
        self._last_prompt = ""

    def imu(self, msg: Message, now: float) -> None:
        """One IMU message from the vehicle."""
        kind = msg.get_type()
        if self.stream is None or IMU_RANK[kind] < IMU_RANK[self.stream]:
            if self.stream is not None:
                self.tracker = StillTracker(self.still)  # switch to the preferred stream
            self.stream = kind
            self.console.say(f"IMU: {kind} from system {msg.get_srcSystem()}")
            self._last_prompt = ""
        if kind != self.stream:
            return
        row = decode.IMU_DECODERS[kind](msg)
        if row is None:
            return
        self.stats.total += 1
        t, acc, gyr = row[0], row[1:4], row[4:7]
        if not all(math.isfinite(v) for v in row):
            self.stats.nonfinite += 1
            return
        if t <= self.tracker.last_t:
            self.stats.backwards += 1
            return
        seg = self.tracker.add(t, acc, gyr)
        session = self.session
        if seg is not None:
            if seg.saturated(self.repeat_run):
                raise _usage_error(
                    f"refused: saturation: the pose at t={seg.t0:.1f} s has "
                    f"{seg.clipped} samples at the clip level "
                    f"({self.still.clip_level_mps2:.1f} m/s²) or {seg.max_repeat} identical "
                    f"samples at its extreme")
            self.console.say(session.offer(seg) + ("; missing: " + (
                ", ".join(session.missing) or "none")))
            self._last_prompt = ""
        prompt = session.next_prompt()
        if prompt != self._last_prompt and not session.done:
            self.console.say(prompt)
            self._last_prompt = prompt
        self.console.progress(now, self._status())

    def _status(self) -> str:
        tracker, session = self.tracker, self.session
        mean = tracker.current_mean()
        if tracker.waiting_for_motion:
            state = "collected: move to the next pose"
        elif mean is not None and tracker.still_for > 0.0:
            state = (f"still ({classify_orientation(mean)}) "
                     f"{tracker.still_for:4.1f}/{self.still.min_duration_s:g} s")
        else:
            state = "moving"
        return (f"{state} | have {len(session.faces)}/{session.min_orientations}"
                f" | missing: {', '.join(session.missing) or 'none'}")


def _timed_out(args: argparse.Namespace, link: Link, collector: LiveCollector) -> Exception:
    session = collector.session
    miss = ", ".join(session.missing) or "none"
    head = f"timed out after {args.timeout:g} s"
    if link.vehicle is None:
        return _usage_error(f"{head}: no vehicle heard on {args.connect}")
    if collector.stream is None:
        return _usage_error(f"{head}: no IMU messages from system {link.vehicle[0]}")
    if len(session.faces) < session.min_orientations:
        return _usage_error(f"{head}: missing orientations {miss}")
    return _usage_error(f"{head}: missing {session.tilted_wanted - len(session.tilted)} "
                        f"tilted pose(s)")


def run_live(args: argparse.Namespace) -> int:
    """Guided calibration on a live vehicle, over the companion's own link: the vehicle is
    the first autopilot heard (or ``--sysid``), its IMU asked for at 200 Hz."""
    g, g_source = gravity_from_args(args)
    still = still_config_from_args(args)
    if not 1 <= args.min_orientations <= 6:
        raise _usage_error(f"--min-orientations {args.min_orientations}: expected 1–6")
    if args.tilted < 0:
        raise _usage_error(f"--tilted {args.tilted}: expected 0 or more")
    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise _usage_error(f"--timeout {args.timeout}: expected a positive duration")
    lc = LinkConfig(connect=args.connect, source_system=args.source_system,
                    source_component=CALIBRATE_COMPID, vehicle_sysid=args.sysid,
                    imu_rate_hz=LIVE_IMU_RATE_HZ)
    check_link(lc)  # --source-system, --sysid: ids MAVLink can carry
    backend = make_backend("pymavlink", args.connect, args.source_system, CALIBRATE_COMPID)
    try:
        backend.open()
    except (OSError, ValueError) as exc:
        raise _usage_error(f"cannot connect to {args.connect}: {exc}") from exc
    link = Link(backend, lc, identity=Identity(args.sysid, use_reference=False,
                                               vehicle_from_heartbeat=True))
    deadline = time.monotonic() + args.timeout
    console = _Console()
    collector = LiveCollector(LiveSession(args.min_orientations, args.tilted), still,
                              args.repeat_run, console)
    try:
        console.say(f"waiting for a vehicle on {args.connect} (timeout {args.timeout:g} s)")
        while not collector.session.done:
            now = time.monotonic()
            if now >= deadline:
                raise _timed_out(args, link, collector)
            for rx in backend.recv(min(0.2, max(deadline - now, 0.01))):
                if link.handle(rx) == "vehicle" and rx.msg.get_type() in IMU_RANK:
                    collector.imu(rx.msg, time.monotonic())
                    if collector.session.done:
                        break
            link.poll()
            for kind, _ in link.pop_events():
                if kind == "vehicle" and link.vehicle is not None:
                    console.say(f"vehicle: system {link.vehicle[0]}, "
                                f"component {link.vehicle[1]}")
    finally:
        console.done()
        backend.close()
    rep = assess(collector.session.segments(), _options(args, g, g_source), None,
                 still.min_duration_s)
    target = link.vehicle[0] if link.vehicle else "?"
    imu = f"{collector.stream} from system {target} (live)"
    return _finish(rep, args, args.connect, imu, collector.stats, still.min_duration_s)


# --------------------------------------------------------------------------- CLI


def run(args: argparse.Namespace) -> int:
    if (args.log is None) == (args.connect is None):
        raise _usage_error("give a LOG file or --connect URL (one of them)")
    if args.out:  # before the work: not the log itself, and writable
        check_distinct([("--out", args.out)], [args.log] if args.log else [])
        check_writable(args.out, "--out")
    return run_live(args) if args.connect else run_log(args)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
               ) -> argparse.ArgumentParser:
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
