"""The replayed track: one row per IMU sample the filter used, as arrays and as the CSV.

CSV contract (other tools read it): the header starts ``time_s,height_m,vz_mps,
height_std_m`` followed by ``baro_height_m, reference_correction_m, accel_bias_mps2,
baro_bias_m, innovation_m`` (the last barometer innovation), ``health`` (the
:class:`fusion.samples.Health` flags as an integer) and ``held``. ``time_s`` is the
vehicle's own clock (continuous over reboots), one row per IMU sample the filter used,
ascending; heights up-positive relative to the start; causal (what the live companion
would have sent) unless the track was smoothed.

No value is hidden: every number in the CSV is finite, and where the estimator's value was
not (NaN, ±inf) the previous row's is written *and said*: ``held`` is a bit mask of the
columns held in that row (:data:`HELD_BITS`, bit ``k`` for column ``k``; 0: every value is
the estimator's; a value non-finite from the first row on is written as 0). A row whose
height or σ is held is no height the live companion would send: its ``health`` has
CONVERGED cleared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.pipeline import Pipeline
from fusion.samples import Health

CSV_COLUMNS = (
    "time_s", "height_m", "vz_mps", "height_std_m", "baro_height_m",
    "reference_correction_m", "accel_bias_mps2", "baro_bias_m", "innovation_m", "health",
    "held",
)
VALUE_COLUMNS = CSV_COLUMNS[:9]  # the estimator's numbers (may be held)
HELD_BITS = {name: 1 << i for i, name in enumerate(VALUE_COLUMNS)}
_NOT_SENT = HELD_BITS["height_m"] | HELD_BITS["height_std_m"]
_ROW_FMT = "%.6f,%.4f,%.4f,%.4f,%.4f,%.4f,%.5f,%.4f,%.4f,%d,%d"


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

    def __call__(self, pipe: Pipeline) -> None:
        est = pipe.est
        flt = est.filter
        tr = self.track
        if flt is None:
            tr.before_init += 1
            return
        tr.t.append(est.t)
        tr.h.append(est.height)
        tr.vz.append(flt.v)
        tr.std.append(flt.height_var())  # variance here: the square root is taken at once
        tr.baro_h.append(est.baro_height)
        tr.ref_corr.append(est.reference_correction)
        tr.accel_bias.append(flt.ba)
        tr.baro_bias.append(flt.bb)
        tr.health.append(int(est.health))
        tr.innovation.append(est.innovation)
        tr.recv.append(self.recv_t)


def track_arrays(track: Track) -> dict[str, Any]:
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


def held_values(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, held): non-finite entries replaced by the previous finite value (0 before
    the first), and where that was done."""
    held = ~np.isfinite(a)
    if not held.any():
        return a, held
    idx = np.where(~held, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[~np.isfinite(out)] = 0.0
    return out, held


def csv_columns(cols: dict[str, Any]) -> list[np.ndarray]:
    """The CSV's columns in order, held values filled in and said (module docstring)."""
    data: list[np.ndarray] = []
    held = np.zeros(len(cols["time_s"]), dtype=np.int64)
    for name in VALUE_COLUMNS:
        values, where = held_values(np.asarray(cols[name], dtype=float))
        held[where] |= HELD_BITS[name]
        data.append(values)
    health = np.asarray(cols["health"], dtype=np.int64)
    not_sent = (held & _NOT_SENT) != 0
    if not_sent.any():
        health = np.where(not_sent, health & ~int(Health.CONVERGED), health)
    return [*data, health, held]


def write_csv(path: str | Path, cols: dict[str, Any]) -> None:
    """The CSV contract (see the module docstring), written in chunks of formatted rows."""
    n = len(cols["time_s"])
    data = csv_columns(cols)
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
