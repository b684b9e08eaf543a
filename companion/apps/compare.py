"""``heightfuse bench compare``: recorded flights replayed against their truth and the EKF.

``heightfuse bench compare [--shared DIR] [--smooth]`` replays every shared SITL log (the
recordings beside the checkout, not part of it: ``sitl_logs/`` and ``sitl_logs/px4/``),
the recorded fixtures and the real DataFlash log, and prints one table row per log (the
tables BENCHMARKS.md carries).

Method (that of the recordings' own notes): the truth is SIM_STATE.alt − ground altitude
(ArduPilot) or HIL_STATE_QUATERNION.alt (PX4), both on the tlog receive clock; the peer is
the autopilot's EKF, −LOCAL_POSITION_NED.z; the raw barometer is each new SCALED_PRESSURE
turned into a height (hypsometric, at the air temperature the estimator used, or the
configured ``[site] air_temperature_c``). The EKF origin is set when LOCAL_POSITION_NED
starts. Every series is referred to its own mean over the 5 s after that (the vehicle
still on the ground), and the RMS error against the truth
(linearly interpolated at the series' receive times) is taken from 5 s after the origin to
the end. Our height is placed on the receive clock by the receive time of the IMU message
that produced each row.

For the real log (no truth): RMS differences of our height, the EKF (−EKF1.PD or
−XKF1.PD) and GPS altitude from one another, referred the same way (origin: the first EKF
sample), on the DataFlash boot clock. The same for the PX4 ULogs (``real_logs/ulog/``),
with EKF2's height (vehicle_local_position) and the barometer's own height beside ours.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion import decode
from companion.apps.replay import load_app_config, replay_file
from companion.errors import UsageError
from companion.io.dataflash import DataflashInput
from companion.io.dataflash_parser import DataFlashLog
from companion.io.logs import DATAFLASH, TLOG, ULOG, detect_kind
from companion.io.tlog import TlogReader
from fusion.atmosphere import hypsometric_height

GROUND_S = 5.0
COPTER_ACRO = 1  # ArduCopter's MODE number of ACRO


@dataclass(slots=True)
class Series:
    t: np.ndarray
    h: np.ndarray

    def referred(self, t0: float, t1: float) -> Series:
        m = (self.t >= t0) & (self.t < t1) & np.isfinite(self.h)
        if not m.any():
            return Series(self.t, self.h - np.nan)
        return Series(self.t, self.h - float(np.mean(self.h[m])))


def rms_against(x: Series, truth: Series, t_from: float, t_to: float = math.inf) -> float:
    """RMS of x − truth (interpolated at x's times) over [t_from, t_to]."""
    m = (x.t >= t_from) & (x.t <= t_to) & np.isfinite(x.h)
    m &= (x.t >= truth.t[0]) & (x.t <= truth.t[-1])
    if not m.any():
        return math.nan
    ref = np.interp(x.t[m], truth.t, truth.h)
    return float(np.sqrt(np.mean((x.h[m] - ref) ** 2)))


def _sitl_series(path: Path, air_temperature_c: float | None = None) -> dict[str, Any]:
    """Truth, peer and raw barometer series of a SITL tlog (receive clock). The raw
    barometer is hypsometric at ``air_temperature_c``, or at its own median temperature."""
    ground = 0.0
    js = path.with_suffix(".json")
    if js.exists():
        try:
            ground = float(json.loads(js.read_text()).get("ground_sim_alt_amsl_m", 0.0))
        except (ValueError, TypeError, AttributeError):
            ground = 0.0
    truth_t: list[float] = []
    truth_h: list[float] = []
    peer_t: list[float] = []
    peer_h: list[float] = []
    baro: list[tuple[float, float, float]] = []
    last = None
    types = {"SIM_STATE", "HIL_STATE_QUATERNION", "LOCAL_POSITION_NED", "SCALED_PRESSURE"}
    for m in TlogReader(path, types):
        if m.get_srcSystem() != 1:
            continue
        name = m.get_type()
        r = m._timestamp
        if name == "SIM_STATE":
            truth_t.append(r)
            truth_h.append(m.alt - ground)
        elif name == "HIL_STATE_QUATERNION":
            truth_t.append(r)
            truth_h.append(m.alt * 1e-3)
        elif name == "LOCAL_POSITION_NED":
            peer_t.append(r)
            peer_h.append(decode.local_position_up(m)[1])
        else:
            _, p, temp = decode.baro_scaled_pressure(m)
            if (p, temp) != last:
                baro.append((r, p, temp))
            last = (p, temp)
    out: dict[str, Any] = {
        "truth": Series(np.array(truth_t), np.array(truth_h)),
        "peer": Series(np.array(peer_t), np.array(peer_h)),
        "origin": peer_t[0] if peer_t else (truth_t[0] if truth_t else math.nan),
    }
    if baro:
        b = np.array(baro)
        p0 = b[0, 1]
        temp = (float(air_temperature_c) if air_temperature_c is not None
                else float(np.median(b[:, 2])))
        hb = np.array([hypsometric_height(p, p0, temp) for p in b[:, 1]])
        out["baro"] = Series(b[:, 0], hb)
    return out


def compare_sitl(path: Path, smooth: bool = False, use_reference: bool = True,
                 config_files: list[str] | None = None) -> dict[str, Any]:
    res = replay_file(path, None, smooth=smooth, use_reference=use_reference, keep_track=True,
                      config_files=config_files)
    cols = res.cols
    assert cols is not None
    air = load_app_config(config_files).estimator.site.air_temperature_c
    if air is None and math.isfinite(res.final.get("temperature_c", math.nan)):
        air = res.final["temperature_c"]  # the raw barometer at the estimator's temperature
    ref = _sitl_series(path, air)
    if not len(ref["truth"].t):
        raise UsageError(f"{path}: no truth in this tlog (SIM_STATE from ArduPilot SITL or "
                         "HIL_STATE_QUATERNION from PX4 SIH); a flight log without truth is "
                         "compared by 'heightfuse replay --plot'")
    t0 = ref["origin"]
    truth = ref["truth"].referred(t0, t0 + GROUND_S)
    ours = Series(cols["recv_s"], cols["height_m"]).referred(t0, t0 + GROUND_S)
    row = {
        "log": path.name,
        "ours": rms_against(ours, truth, t0 + GROUND_S),
        "peer": rms_against(ref["peer"].referred(t0, t0 + GROUND_S), truth, t0 + GROUND_S),
        "baro": (rms_against(ref["baro"].referred(t0, t0 + GROUND_S), truth, t0 + GROUND_S)
                 if "baro" in ref else math.nan),
        "duration_s": res.summary.get("duration_s", 0.0),
        "imu": res.summary.get("imu"),
        "wall_s": res.wall_s,
    }
    return row


def read_reference_heights(path: str | Path) -> dict[str, Any]:
    """A DataFlash log's own heights for comparison: the autopilot EKF's (XKF1, NKF1 or
    EKF1, see :mod:`companion.io.dataflash`), GPS altitude (3-D fix only), and the boot
    time of the first ACRO switch (MODE)."""
    ekf_t: list[float] = []
    ekf_h: list[float] = []
    gps_t: list[float] = []
    gps_h: list[float] = []
    with DataflashInput(path, ekf=True, gnss=True) as src:
        for ev in src.events():
            if ev[0] == "ekf_height":
                ekf_t.append(ev[1])
                ekf_h.append(ev[2])
            elif ev[0] == "gnss":
                gps_t.append(ev[1])
                gps_h.append(ev[2])
    return {
        "ekf": Series(np.array(ekf_t), np.array(ekf_h)),
        "gps": Series(np.array(gps_t), np.array(gps_h)),
        "stress_from": acro_from(path),
    }


def acro_from(path: str | Path) -> float:
    """Boot time (s) of a DataFlash log's first switch to ACRO (inf: none)."""
    with DataFlashLog(path, types=("MODE",)) as lg:
        if not lg.types().get("MODE"):
            return math.inf
        cols = lg.columns("MODE")
    mode = cols.get("ModeNum", cols.get("Mode"))
    t = decode.df_time_s(cols)
    if mode is None or t is None:
        return math.inf
    hits = np.flatnonzero(np.asarray(mode) == COPTER_ACRO)
    return float(t[hits[0]]) if hits.size else math.inf


def compare_dataflash(path: Path, smooth: bool = False,
                      config_files: list[str] | None = None) -> dict[str, Any]:
    res = replay_file(path, None, smooth=smooth, keep_track=True, config_files=config_files)
    cols = res.cols
    assert cols is not None
    refs = read_reference_heights(path)
    ekf, gps = refs["ekf"], refs["gps"]
    t0 = float(ekf.t[0]) if len(ekf.t) else float(cols["time_s"][0])
    ours = Series(cols["time_s"], cols["height_m"]).referred(t0, t0 + GROUND_S)
    ekf_r = ekf.referred(t0, t0 + GROUND_S)
    # GPS gets its fix later: refer it over its own first 5 s to the EKF there
    gps_r = _gps_referred(gps, ekf_r, t0) if len(gps.t) else gps
    end = refs.get("stress_from", math.inf)
    return {
        "log": path.name,
        "ours_vs_ekf": rms_against(ours, ekf_r, t0 + GROUND_S, end),
        "ours_vs_gps": rms_against(ours, gps_r, t0 + GROUND_S, end) if len(gps.t) else math.nan,
        "ekf_vs_gps": rms_against(ekf_r, gps_r, t0 + GROUND_S, end) if len(gps.t) else math.nan,
        "ours_vs_ekf_all": rms_against(ours, ekf_r, t0 + GROUND_S),
        "until_s": end - t0 if math.isfinite(end) else math.nan,
        "duration_s": res.summary.get("duration_s", 0.0),
        "imu": res.summary.get("imu"),
        "wall_s": res.wall_s,
    }


def compare_ulog(path: Path, smooth: bool = False,
                 config_files: list[str] | None = None) -> dict[str, Any]:
    """A PX4 ULog: our height beside EKF2's (vehicle_local_position) and GNSS altitude,
    and the barometer's own height. Heights referred to their means over the first 5 s
    after EKF2's first sample (GNSS, which starts later, to EKF2 over its own first 5 s;
    ``*_vs_gps`` also without any offset: the RMS of the difference about its mean), on the
    vehicle clock. ``max_vs_baro`` / ``max_vs_ekf``: the largest difference from the
    barometer's height and from EKF2's over the whole log."""
    res = replay_file(path, None, smooth=smooth, keep_track=True, config_files=config_files)
    cols = res.cols
    assert cols is not None
    ekf = Series(*(np.asarray(x, dtype=float) for x in res.lines.get("ekf", ([], []))))
    gps = Series(*(np.asarray(x, dtype=float) for x in res.lines.get("gnss", ([], []))))
    t_ours = np.asarray(cols["time_s"])
    t0 = float(ekf.t[0]) if len(ekf.t) else float(t_ours[0])
    ours = Series(t_ours, cols["height_m"]).referred(t0, t0 + GROUND_S)
    baro = Series(t_ours, cols["baro_height_m"]).referred(t0, t0 + GROUND_S)
    ekf_r = ekf.referred(t0, t0 + GROUND_S) if len(ekf.t) else ekf
    gps_r = _gps_referred(gps, ekf_r, t0) if len(gps.t) else gps
    start = t0 + GROUND_S if float(t_ours[-1]) > t0 + 2 * GROUND_S else t0
    have_gps, have_ekf = len(gps.t) > 1, len(ekf.t) > 1
    return {
        "log": path.name,
        "ours_vs_gps": rms_against(ours, gps_r, start) if have_gps else math.nan,
        "ekf_vs_gps": rms_against(ekf_r, gps_r, start) if have_gps and have_ekf else math.nan,
        "ours_vs_gps_centred": std_against(ours, gps, start) if have_gps else math.nan,
        "ekf_vs_gps_centred": (std_against(ekf_r, gps, start) if have_gps and have_ekf
                               else math.nan),
        "ours_vs_ekf": rms_against(ours, ekf_r, start) if have_ekf else math.nan,
        "max_vs_ekf": max_against(ours, ekf_r, t0) if have_ekf else math.nan,
        "max_vs_baro": max_against(ours, baro, t0),
        "duration_s": res.summary.get("duration_s", 0.0),
        "imu": res.summary.get("imu"),
        "wall_s": res.wall_s,
    }


def _gps_referred(gps: Series, ekf: Series, t0: float) -> Series:
    """GNSS altitude referred over its own first 5 s to the (referred) EKF there."""
    g0 = max(t0, float(gps.t[0]))
    out = gps.referred(g0, g0 + GROUND_S)
    m = (ekf.t >= g0) & (ekf.t < g0 + GROUND_S)
    if m.any():
        out = Series(out.t, out.h + float(np.mean(ekf.h[m])))
    return out


def std_against(x: Series, truth: Series, t_from: float, t_to: float = math.inf) -> float:
    """RMS of x − truth about its mean (no offset between the two counts) over
    [t_from, t_to]."""
    m = (x.t >= t_from) & (x.t <= t_to) & np.isfinite(x.h)
    m &= (x.t >= truth.t[0]) & (x.t <= truth.t[-1])
    if not m.any():
        return math.nan
    d = x.h[m] - np.interp(x.t[m], truth.t, truth.h)
    return float(np.std(d))


def max_against(x: Series, ref: Series, t_from: float, t_to: float = math.inf) -> float:
    """The largest |x − ref| (ref interpolated at x's times) over [t_from, t_to]."""
    m = (x.t >= t_from) & (x.t <= t_to) & np.isfinite(x.h)
    ok = np.isfinite(ref.h)
    if not ok.any():
        return math.nan
    rt, rh = ref.t[ok], ref.h[ok]
    m &= (x.t >= rt[0]) & (x.t <= rt[-1])
    if not m.any():
        return math.nan
    return float(np.max(np.abs(x.h[m] - np.interp(x.t[m], rt, rh))))


def compare_fixture(path: Path, config_files: list[str] | None = None) -> dict[str, Any]:
    """A recorded fixture (``sitl_fixtures/<name>.tlog`` + ``<name>_truth.csv``): RMS of
    our height and of the autopilot's (LOCAL_POSITION_NED) against the truth, on the
    vehicle clock, from 5 s after our start, up to a reboot (the truth's first epoch);
    heights referred to their means over the first 5 s."""
    truth_csv = path.with_name(path.stem + "_truth.csv")
    with truth_csv.open() as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(truth_csv, delimiter=",", skiprows=1, ndmin=2)
    if "epoch" in header:
        e = header.index("epoch")
        data = data[data[:, e] == data[0, e]]
    truth = Series(data[:, header.index("time_s")], data[:, header.index("height_m")])
    res = replay_file(path, None, keep_track=True, config_files=config_files)
    cols = res.cols
    assert cols is not None
    t0 = float(cols["time_s"][0])
    ours = Series(cols["time_s"], cols["height_m"]).referred(t0, t0 + GROUND_S)
    tr = truth.referred(t0, t0 + GROUND_S)
    pt, ph = [], []
    for m in TlogReader(path, {"LOCAL_POSITION_NED"}):
        if m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            t, h, _ = decode.local_position_up(m)
            pt.append(t)
            ph.append(h)
    peer = Series(np.array(pt), np.array(ph)).referred(t0, t0 + GROUND_S) if pt else None
    s = res.summary
    return {
        "log": path.name, "ours": rms_against(ours, tr, t0 + GROUND_S, float(truth.t[-1])),
        "peer": (rms_against(peer, tr, t0 + GROUND_S, float(truth.t[-1]))
                 if peer is not None else math.nan),
        "imu": s.get("imu"), "baro": s.get("baro"),
        "reference": s.get("reference") or "-", "coverage": s.get("reference_coverage", 0.0),
        "rows": res.rows, "crc_errors": res.read_stats.get("crc_errors", 0),
        "epochs": s.get("counters", {}).get("epochs", 0), "wall_s": res.wall_s,
    }


ROOT = Path(__file__).resolve().parents[2]  # the checkout


def default_shared() -> Path:
    return ROOT / ".." / "shared"


def _print_sitl(logs: list[Path], smooth: bool, config: list[str] | None) -> None:
    print("| log | ours causal (m) |" + (" ours smoothed (m) |" if smooth else "")
          + " autopilot EKF (m) | raw baro (m) | IMU used | flight s | replay s |")
    print("|---|---|" + ("---|" if smooth else "") + "---|---|---|---|---|")
    for p in logs:
        row = compare_sitl(p, config_files=config)
        sm = (f" {compare_sitl(p, smooth=True, config_files=config)['ours']:.3f} |"
              if smooth else "")
        print(f"| {p.parent.name + '/' if p.parent.name == 'px4' else ''}{row['log']} | "
              f"{row['ours']:.3f} |{sm} {row['peer']:.3f} | {row['baro']:.3f} | {row['imu']} | "
              f"{row['duration_s']:.0f} | {row['wall_s']:.2f} |")


Column = tuple[str, str, str]  # (header, row key, format spec)

FIXTURE_COLUMNS: tuple[Column, ...] = (
    ("fixture", "log", ""), ("ours (m)", "ours", ".3f"),
    ("simulated autopilot (m)", "peer", ".3f"), ("IMU", "imu", ""), ("baro", "baro", ""),
    ("reference", "reference", ""), ("rows", "rows", ""), ("CRC errors", "crc_errors", ""),
    ("reboots", "epochs", ""), ("replay s", "wall_s", ".2f"),
)
ULOG_COLUMNS: tuple[Column, ...] = (
    ("PX4 ULog", "log", ""), ("ours vs GPS (m)", "ours_vs_gps", ".3f"),
    ("EKF2 vs GPS (m)", "ekf_vs_gps", ".3f"),
    ("ours vs GPS, centred (m)", "ours_vs_gps_centred", ".3f"),
    ("EKF2 vs GPS, centred (m)", "ekf_vs_gps_centred", ".3f"),
    ("ours vs EKF2 (m)", "ours_vs_ekf", ".3f"), ("max from EKF2 (m)", "max_vs_ekf", ".3f"),
    ("max from baro (m)", "max_vs_baro", ".3f"), ("flight s", "duration_s", ".0f"),
    ("replay s", "wall_s", ".2f"),
)
DATAFLASH_COLUMNS: tuple[Column, ...] = (
    ("real log", "log", ""), ("ours vs EKF (m)", "ours_vs_ekf", ".3f"),
    ("ours vs GPS (m)", "ours_vs_gps", ".3f"), ("EKF vs GPS (m)", "ekf_vs_gps", ".3f"),
    ("ours vs EKF incl. ACRO (m)", "ours_vs_ekf_all", ".3f"), ("compared s", "until_s", ".0f"),
    ("replay s", "wall_s", ".2f"),
)


def _print_table(columns: tuple[Column, ...], rows: Iterable[dict[str, Any]]) -> None:
    """A markdown table, one row per result as it comes."""
    print("| " + " | ".join(c[0] for c in columns) + " |")
    print("|" + "---|" * len(columns))
    for r in rows:
        print("| " + " | ".join(format(r[key], spec) for _, key, spec in columns) + " |")


def _tables(args: argparse.Namespace) -> list[tuple[str, list[Path]]]:
    """What to compare: the named logs by their kind, or every shared recording."""
    if args.logs:
        kinds = {p: detect_kind(p) for p in args.logs}
        for p in args.logs:  # a tlog with its truth beside it: a recorded fixture
            if kinds[p] == TLOG and p.with_name(p.stem + "_truth.csv").exists():
                kinds[p] = "fixture"
        return [(k, [p for p in args.logs if kinds[p] == k])
                for k in (TLOG, "fixture", ULOG, DATAFLASH)]
    sitl = (sorted((args.shared / "sitl_logs").glob("*.tlog"))
            + sorted((args.shared / "sitl_logs" / "px4").glob("*.tlog")))
    if not sitl:
        print(f"no SITL logs under {args.shared}", file=sys.stderr)
    fixtures = [f for f in sorted((ROOT / "sitl_fixtures").glob("*.tlog"))
                if f.with_name(f.stem + "_truth.csv").exists()]
    real = args.shared / "real_logs" / "arducopter-log171.bin"
    return [(TLOG, sitl), ("fixture", fixtures),
            (ULOG, sorted((args.shared / "real_logs" / "ulog").glob("*.ulg"))),
            (DATAFLASH, [real] if real.exists() else [])]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="heightfuse bench compare", description=__doc__)
    ap.add_argument("--shared", type=Path, default=default_shared(),
                    help="the shared recordings (default: the folder 'shared' beside the checkout)")
    ap.add_argument("--smooth", action="store_true", help="compare the smoothed track too")
    ap.add_argument("--config", action="append", metavar="FILE",
                    help="TOML config for the replays (e.g. a [site] air temperature)")
    ap.add_argument("logs", nargs="*", type=Path,
                    help="only these logs: SITL tlogs with truth, PX4 ULogs, DataFlash logs")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        first = True
        for kind, logs in _tables(args):
            if not logs:
                continue
            if not first:
                print()
            first = False
            if kind == TLOG:
                _print_sitl(logs, args.smooth, args.config)
            elif kind == ULOG:
                _print_table(ULOG_COLUMNS, (compare_ulog(p, config_files=args.config)
                                            for p in logs))
            elif kind == DATAFLASH:
                _print_table(DATAFLASH_COLUMNS, (compare_dataflash(p, config_files=args.config)
                                                 for p in logs))
            else:
                _print_table(FIXTURE_COLUMNS, (compare_fixture(p, config_files=args.config)
                                               for p in logs))
    except UsageError as e:
        print(f"heightfuse bench compare: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
