"""Replay speed: ``heightfuse bench replay [LOG ...] [--synthetic-minutes N]``.

For each log it prints

* pymavlink parse-only: ``mavutil.mavlink_connection(path)`` and a ``recv_match()`` loop
  over every message (the yardstick of issue 3);
* our fast reader alone (the message types replay uses, CRC-checked) and the ratio;
* the whole replay (parse, select, fuse, write the CSV): seconds, messages/s, × real time,
  and the ratio to pymavlink's parse-only pass (goal ≥ 1, moonshot ≥ 4).

Without LOG it writes a synthetic tlog (the fusion simulator's multicopter flight encoded
with pymavlink — :func:`write_synthetic_tlog`, also used by the tests) and measures that.
"""

from __future__ import annotations

import argparse
import logging
import math
import struct
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from companion.apps.replay import replay_file
from companion.io.tlog import TlogReader
from companion.mavlink import message
from companion.pipeline import Pipeline

# ------------------------------------------------------------------ synthetic tlogs

G0 = 9.80665
EPOCH_S = 1_797_000_000.0  # receive clock start (Unix seconds, 2026)


@dataclass
class SynthResult:
    """What :func:`write_synthetic_tlog` wrote."""

    path: Path
    counts: dict[str, int]  # messages written per type (before byte-level damage)
    truth_t: np.ndarray  # vehicle time (s)
    truth_h: np.ndarray  # height up (m), relative to the start
    events: dict[str, float] = field(default_factory=dict)  # fault name -> vehicle time


def _mavlink(version: int, sysid: int, compid: int, signing_key: bytes | None = None) -> Any:
    if version == 1:
        from pymavlink.dialects.v10 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
    return mav, dialect


def write_synthetic_tlog(
    path: str | Path,
    *,
    seed: int = 0,
    duration_s: float = 60.0,
    imu: str | Iterable[str] = "HIGHRES_IMU",
    attitude: str = "ATTITUDE",
    baro: str | Iterable[str] = "SCALED_PRESSURE",
    baro_repeats: bool = False,
    reference: bool = True,
    vehicle_sysid: int = 1,
    reference_sysid: int = 2,
    autopilot: int = 12,
    mavlink_version: int = 2,
    signing_key: bytes | None = None,
    speed: float = 1.0,
    latency_s: float = 0.003,
    jitter_s: float = 0.002,
    faults: Iterable[str] = (),
    other_traffic: bool = True,
    dataset: Any = None,
    crop_s: float | None = None,
) -> SynthResult:
    """Encode a simulated flight (``fusion.sim.scenarios.multicopter_flight``) as a tlog.

    Vehicle messages arrive at ``EPOCH_S + t / speed + latency + jitter`` (``speed`` 0.95:
    a simulator slower than real time); the reference barometer (another system) carries
    its own unrelated ``time_boot_ms`` and arrives on the receive clock only. ``imu`` /
    ``baro`` may name several streams (all written). ``faults``: any of ``nan`` (NaN, inf),
    ``dup_time``, ``backwards``, ``baro_spike``, ``baro_stuck``, ``baro_dropout``,
    ``imu_gap``, ``reference_silent``, ``reboot``, ``primary_imu_stops`` (the first of
    ``imu`` stops, the others go on) — times in :attr:`SynthResult.events`.
    ``crop_s``: keep only the first seconds of the flight (simulated flights last ≥ 60 s).
    """
    from fusion.sim.scenarios import multicopter_flight

    ds = dataset if dataset is not None else multicopter_flight(
        seed, duration_s=max(duration_s, 60.0))
    crop = crop_s if crop_s is not None else math.inf

    def cut(a: Any) -> Any:
        return None if a is None else a[a[:, 0] < crop]

    imu_a, att_a, baro_a, ref_a, truth_a = (cut(ds.imu), cut(ds.attitude), cut(ds.baro),
                                            cut(ds.reference), cut(ds.truth))
    faults = set(faults)
    unknown = faults - {"nan", "dup_time", "backwards", "baro_spike", "baro_stuck",
                        "baro_dropout", "imu_gap", "reference_silent", "reboot",
                        "primary_imu_stops"}
    if unknown:
        raise ValueError(f"unknown faults {sorted(unknown)}")
    imus = [imu] if isinstance(imu, str) else list(imu)
    baros = [baro] if isinstance(baro, str) else list(baro)
    dur = float(imu_a[-1, 0])
    ev = {
        "nan": 0.30 * dur, "dup_time": 0.35 * dur, "backwards": 0.40 * dur,
        "baro_spike": 0.45 * dur, "baro_stuck": 0.50 * dur, "baro_dropout": 0.60 * dur,
        "imu_gap": 0.70 * dur, "reference_silent": 0.75 * dur, "reboot": 0.85 * dur,
        "primary_imu_stops": 0.55 * dur,
    }
    events = {k: v for k, v in ev.items() if k in faults}
    rng = np.random.default_rng(seed + 1000)
    mav, dialect = _mavlink(mavlink_version, vehicle_sysid, 1, signing_key)

    def make(name: str, **fields: Any) -> Any:
        return message(name, module=dialect, **fields)

    rmav, _ = _mavlink(mavlink_version, reference_sysid, 1, signing_key)
    gmav, _ = _mavlink(mavlink_version, 255, 190, signing_key)
    out: list[tuple[float, int, bytes]] = []  # (recv time, order, frame)
    counts: dict[str, int] = {}
    reboot_t = events.get("reboot", math.inf)
    reboot_shift = reboot_t - 2.0  # after the reboot the boot clock restarts at ~2 s

    def vt(t: float) -> float:
        """Vehicle boot time of simulation time t (restarts at the reboot)."""
        return t - reboot_shift if t >= reboot_t else t

    def recv(t: float) -> float:
        extra = 3.0 if t >= reboot_t else 0.0  # the reboot takes 3 s of receive time
        return EPOCH_S + t / speed + extra + latency_s + abs(rng.normal(0.0, jitter_s))

    last_r: dict[tuple[str, int], float] = {}

    def emit(m: Any, r: float, who: Any = mav) -> None:
        name = m.get_type()
        key = (name, who.srcSystem)
        r = max(r, last_r.get(key, -math.inf))  # a link keeps each stream in order
        last_r[key] = r
        out.append((r, len(out), m.pack(who)))
        counts[name] = counts.get(name, 0) + 1

    # IMU
    g = imu_a
    for i in range(len(g)):
        t, ax, ay, az, gx, gy, gz = (float(x) for x in g[i])
        if "imu_gap" in events and events["imu_gap"] <= t < events["imu_gap"] + 1.0:
            continue
        tv = vt(t)
        if "nan" in events and abs(t - events["nan"]) < 0.02:
            ax = float("nan")
        if "nan" in events and abs(t - events["nan"] - 0.5) < 0.02:
            gz = float("inf")
        if "dup_time" in events and 0 <= t - events["dup_time"] < 0.05 and i > 0:
            tv = vt(float(g[i - 1, 0]))
        if "backwards" in events and 0 <= t - events["backwards"] < 0.02:
            tv = tv - 0.5
        r = recv(t)
        for k, name in enumerate(imus):
            if k == 0 and t >= events.get("primary_imu_stops", math.inf):
                continue
            if name == "HIGHRES_IMU":
                m = make(name, time_usec=round(tv * 1e6), xacc=ax, yacc=ay,
                          zacc=az, xgyro=gx, ygyro=gy, zgyro=gz, xmag=0.2, zmag=0.4,
                          fields_updated=0x3F)
            elif name == "RAW_IMU":
                m = make(name, time_usec=round(tv * 1e6),
                          **_imu_ints(ax, ay, az, gx, gy, gz))
            else:
                m = make(name, time_boot_ms=round(tv * 1e3),
                          **_imu_ints(ax, ay, az, gx, gy, gz))
            emit(m, r)
    # attitude
    for t, roll, pitch, yaw in att_a:
        t = float(t)
        r = recv(t)
        if attitude == "ATTITUDE":
            m = make("ATTITUDE", time_boot_ms=round(vt(t) * 1e3),
                      roll=float(roll), pitch=float(pitch), yaw=float(yaw))
        else:
            from fusion.frames import quaternion_from_euler

            q = quaternion_from_euler(float(roll), float(pitch), float(yaw))
            m = make("ATTITUDE_QUATERNION", time_boot_ms=round(vt(t) * 1e3),
                      q1=q[0], q2=q[1], q3=q[2], q4=q[3])
        emit(m, r)
    # barometer
    stuck_val = None
    for j, (t, p, temp) in enumerate(baro_a):
        t, p, temp = float(t), float(p), float(temp)
        if "baro_dropout" in events and events["baro_dropout"] <= t < events["baro_dropout"] + 3:
            continue
        if "baro_spike" in events and abs(t - events["baro_spike"]) < 0.03:
            p += 2000.0
        if "nan" in events and abs(t - events["nan"]) < 0.06:
            p = float("nan")
        if "baro_stuck" in events and events["baro_stuck"] <= t < events["baro_stuck"] + 4:
            if stuck_val is None:
                stuck_val = (p, temp)
            p, temp = stuck_val
        reps = ((0.0,), (0.0, 0.05))[baro_repeats]
        for k, name in enumerate(baros):
            for d in reps:
                m = make(name, time_boot_ms=round((vt(t) + d) * 1e3),
                          press_abs=p / 100.0 + 0.01 * k, temperature=round(temp * 100))
                emit(m, recv(t + d))
        del j
    # reference barometer: its own clock, arrival only
    if reference and ref_a is not None:
        for t, p, temp in ref_a:
            t = float(t)
            if "reference_silent" in events and t >= events["reference_silent"]:
                break
            m = make("SCALED_PRESSURE",
                      time_boot_ms=round((t + 5000.0) * 1e3) & 0xFFFFFFFF,
                      press_abs=p / 100.0, temperature=round(temp * 100))
            emit(m, recv(t) - latency_s, rmav)
    # heartbeats (armed flag), local position, script traffic
    arm = ds.armed
    t = 0.0
    while t < dur:
        armed = int(arm[np.searchsorted(arm[:, 0], t, side="right") - 1, 1])
        m = make("HEARTBEAT", type=2, autopilot=autopilot,
                  base_mode=81 | (128 if armed else 0), system_status=4, mavlink_version=3)
        emit(m, recv(t))
        if other_traffic:
            emit(make("HEARTBEAT", type=6, autopilot=8, system_status=4,
                       mavlink_version=3), recv(t), gmav)
            emit(make("SYS_STATUS", load=500, voltage_battery=12000,
                       current_battery=-1, battery_remaining=-1), recv(t))
        t += 1.0
    if other_traffic:
        tr = truth_a
        for i in range(0, len(tr), 4):
            tt, h, vz = (float(x) for x in tr[i])
            emit(make("LOCAL_POSITION_NED", time_boot_ms=round(vt(tt) * 1e3),
                       z=-h, vz=-vz), recv(tt))
    out.sort()
    p = Path(path)
    with p.open("wb") as fh:
        pack = struct.Struct(">Q").pack
        fh.write(b"".join(pack(int(r * 1e6)) + frame for r, _, frame in out))
    truth_t = truth_a[:, 0].copy()
    after = truth_t >= reboot_t
    truth_t[after] += 3.0  # the continuous clock goes on by the receive-time gap
    return SynthResult(p, counts, truth_t, truth_a[:, 1].copy(), events)


def _imu_ints(ax: float, ay: float, az: float, gx: float, gy: float, gz: float
              ) -> dict[str, int]:
    """milli-g and mrad/s integers, as ArduPilot's SCALED_IMU / RAW_IMU carry them."""
    a = _mg(ax, ay, az)
    w = _mrad(gx, gy, gz)
    return {"xacc": a[0], "yacc": a[1], "zacc": a[2], "xgyro": w[0], "ygyro": w[1],
            "zgyro": w[2]}


def _mg(ax: float, ay: float, az: float) -> tuple[int, int, int]:
    def c(a: float) -> int:
        if not math.isfinite(a):
            return 0
        return max(-32768, min(32767, round(a / (G0 * 1e-3))))

    return c(ax), c(ay), c(az)


def _mrad(gx: float, gy: float, gz: float) -> tuple[int, int, int]:
    def c(v: float) -> int:
        return max(-32768, min(32767, round(v * 1e3))) if math.isfinite(v) else 0

    return c(gx), c(gy), c(gz)


# ------------------------------------------------------------------ benchmark

def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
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
