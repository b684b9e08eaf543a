"""Synthetic tlogs: a simulated flight encoded offline as a ground station would log it.

:func:`write_synthetic_tlog` encodes a :mod:`fusion.sim` flight with pymavlink (MAVLink 1 or
2, signed or not) through the simulated autopilot's own message encoder
(:mod:`companion.simulated.messages`), on a receive clock with latency and jitter, with any
of a set of faults — the test and benchmark input where the live simulator
(:mod:`companion.simulated.autopilot`) would be too slow or not controlled enough.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v10 import ardupilotmega as mavlink_v1
from pymavlink.dialects.v20 import ardupilotmega as mavlink_v2

from companion.mavlink import (
    HPA_TO_PA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    message,
)
from companion.simulated import messages as msgs
from fusion.sim.dataset import Dataset
from fusion.sim.scenarios import multicopter_flight

HEARTBEAT_BASE_MODE = 81  # custom mode, stabilise, manual input (an ArduCopter in STABILIZE)
EPOCH_S = 1_797_000_000.0  # receive clock start (Unix seconds, 2026)


@dataclass
class SynthResult:
    """What :func:`write_synthetic_tlog` wrote."""

    path: Path
    counts: dict[str, int]  # messages written per type (before byte-level damage)
    truth_t: np.ndarray  # vehicle time (s)
    truth_h: np.ndarray  # height up (m), relative to the start
    events: dict[str, float] = field(default_factory=dict)  # fault name -> vehicle time


def mavlink_encoder(version: int, sysid: int, compid: int, signing_key: bytes | None = None
                    ) -> tuple[Any, Any]:
    """A pymavlink encoder sending as (sysid, compid) in MAVLink ``version`` 1 or 2 (signed
    with ``signing_key``), and its dialect module."""
    dialect = mavlink_v1 if version == 1 else mavlink_v2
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
    autopilot: int = MAV_AUTOPILOT_PX4,
    mavlink_version: int = 2,
    signing_key: bytes | None = None,
    speed: float = 1.0,
    latency_s: float = 0.003,
    jitter_s: float = 0.002,
    faults: Iterable[str] = (),
    other_traffic: bool = True,
    dataset: Dataset | None = None,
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
    ds = dataset if dataset is not None else multicopter_flight(
        seed, duration_s=max(duration_s, 60.0))
    crop = crop_s if crop_s is not None else math.inf

    def cut(a: np.ndarray) -> np.ndarray:
        return a[a[:, 0] < crop]

    imu_a, att_a, baro_a, truth_a = cut(ds.imu), cut(ds.attitude), cut(ds.baro), cut(ds.truth)
    ref_a = cut(ds.reference) if ds.reference is not None else None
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
    mav, dialect = mavlink_encoder(mavlink_version, vehicle_sysid, 1, signing_key)

    def make(name: str, **fields: Any) -> Any:
        return message(name, module=dialect, **fields)

    rmav, _ = mavlink_encoder(mavlink_version, reference_sysid, 1, signing_key)
    gmav, _ = mavlink_encoder(mavlink_version, 255, 190, signing_key)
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
            emit(make(name, **msgs.imu_fields(name, round(tv * 1e6), ax, ay, az, gx, gy, gz)),
                 r)
    # attitude
    for t, roll, pitch, yaw in att_a:
        t = float(t)
        r = recv(t)
        emit(make(attitude, **msgs.attitude_fields(attitude, round(vt(t) * 1e3), float(roll),
                                                   float(pitch), float(yaw))), r)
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
                m = make(name, **msgs.pressure_fields(round((vt(t) + d) * 1e3),
                                                      p + HPA_TO_PA * 0.01 * k, temp))
                emit(m, recv(t + d))
        del j
    # reference barometer: its own clock, arrival only
    if reference and ref_a is not None:
        for t, p, temp in ref_a:
            t = float(t)
            if "reference_silent" in events and t >= events["reference_silent"]:
                break
            m = make("SCALED_PRESSURE", **msgs.pressure_fields(round((t + 5000.0) * 1e3),
                                                                float(p), float(temp)))
            emit(m, recv(t) - latency_s, rmav)
    # heartbeats (armed flag), local position, script traffic
    arm = ds.armed
    t = 0.0
    while t < dur:
        armed = int(arm[np.searchsorted(arm[:, 0], t, side="right") - 1, 1])
        emit(make("HEARTBEAT", **msgs.heartbeat_fields(autopilot, bool(armed), MAV_STATE_ACTIVE,
                                                       base_mode=HEARTBEAT_BASE_MODE)),
             recv(t))
        if other_traffic:
            emit(make("HEARTBEAT", **msgs.heartbeat_fields(
                MAV_AUTOPILOT_INVALID, False, MAV_STATE_ACTIVE, MAV_TYPE_GCS, base_mode=0)),
                recv(t), gmav)
            emit(make("SYS_STATUS", load=500, voltage_battery=12000,
                       current_battery=-1, battery_remaining=-1), recv(t))
        t += 1.0
    if other_traffic:
        tr = truth_a
        for i in range(0, len(tr), 4):
            tt, h, vz = (float(x) for x in tr[i])
            emit(make("LOCAL_POSITION_NED", **msgs.local_position_fields(
                round(vt(tt) * 1e3), 0.0, 0.0, h, vz)), recv(tt))
    out.sort()
    p = Path(path)
    with p.open("wb") as fh:
        fh.write(b"".join(msgs.tlog_record(r, frame) for r, _, frame in out))
    truth_t = truth_a[:, 0].copy()
    after = truth_t >= reboot_t
    truth_t[after] += 3.0  # the continuous clock goes on by the receive-time gap
    return SynthResult(p, counts, truth_t, truth_a[:, 1].copy(), events)
