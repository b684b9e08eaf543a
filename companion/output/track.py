"""The replayed track: one row per IMU sample the filter used, as arrays and as the CSV.

Collected a chunk of rows at a time (:class:`TrackRecorder`) and written the same way
(:class:`CsvWriter`): a replay that only writes its CSV keeps no more than a chunk in
memory, however long the log.

CSV contract (other tools read it): the header starts ``time_s,height_m,vz_mps,
height_std_m`` followed by ``baro_height_m, reference_correction_m, accel_bias_mps2,
baro_bias_m, innovation_m`` (the last barometer innovation), ``health`` (the
:class:`fusion.samples.Health` flags as an integer) and ``held``. ``time_s`` is the
vehicle's own clock (continuous over reboots), one row per IMU sample the filter used,
ascending; heights up-positive relative to the start; causal (what the live companion
would have sent) unless the track was smoothed. ``resets`` counts the estimator's height
resets so far (:attr:`fusion.estimator.Estimator.height_resets`, what ODOMETRY's
``reset_counter`` tells the autopilot): a step between two rows is a declared reset when
it changes.

No value is hidden: every number in the CSV is finite, and where the estimator's value was
not (NaN, ±inf) the previous row's is written *and said*: ``held`` is a bit mask of the
columns held in that row (:data:`HELD_BITS`, bit ``k`` for column ``k``; 0: every value is
the estimator's; a value non-finite from the first row on is written as 0). A row whose
height or σ is held is no height the live companion would send: its ``health`` has
CONVERGED cleared.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.output.files import write_error
from companion.output.fixed import format_rows
from companion.pipeline import Pipeline
from fusion.samples import Health

CSV_COLUMNS = (
    "time_s", "height_m", "vz_mps", "height_std_m", "baro_height_m",
    "reference_correction_m", "accel_bias_mps2", "baro_bias_m", "innovation_m", "health",
    "held", "resets",
)
VALUE_COLUMNS = CSV_COLUMNS[:9]  # the estimator's numbers (may be held)
HELD_BITS = {name: 1 << i for i, name in enumerate(VALUE_COLUMNS)}
_NOT_SENT = HELD_BITS["height_m"] | HELD_BITS["height_std_m"]
DECIMALS = (6, 4, 4, 4, 4, 4, 5, 4, 4, 0, 0, 0)  # of each CSV column ("%.6f", ..., "%d")
CHUNK_ROWS = 65536  # rows the recorder collects before it hands them on


class TrackRecorder:
    """The pipeline's ``on_imu`` hook: one row per IMU sample once the filter runs.

    Rows are collected a chunk at a time and handed to ``sink`` (the CSV writer) as
    columns; ``keep`` keeps them too (for the plot, the smoother, ``keep_track``). With a
    sink and without ``keep`` a replay's memory is bounded whatever the log's length."""

    def __init__(self, sink: Callable[[dict[str, np.ndarray]], None] | None = None,
                 keep: bool = True, chunk: int = CHUNK_ROWS) -> None:
        self.sink = sink
        self.keep = keep
        self.chunk = chunk
        self.recv_t = math.nan  # set by the driver before each message
        self.rows = 0
        self.before_init = 0  # IMU samples used before the filter initialised (no row)
        self.last: dict[str, float] = {}
        self.max_abs_height = 0.0
        self._rows: list[tuple[float, ...]] = []
        self._chunks: list[dict[str, np.ndarray]] = []

    def __len__(self) -> int:
        return self.rows + len(self._rows)

    def __call__(self, pipe: Pipeline) -> None:
        est = pipe.est
        flt = est.filter
        if flt is None:
            self.before_init += 1
            return
        rows = self._rows
        # one pass over the estimator (:func:`reference_row`, the same from its properties);
        # the variance's square root is taken a chunk at once
        rows.append((*est.track_row(), self.recv_t, est.height_resets))
        if len(rows) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        """Hand the rows collected so far on (call once more at the end)."""
        if not self._rows:
            return
        cols = _arrays(self._rows)
        self._rows = []
        self.rows += len(cols["time_s"])
        self.last = {k: float(v[-1]) for k, v in cols.items()}
        h = cols["height_m"]
        fin = h[np.isfinite(h)]
        if fin.size:
            self.max_abs_height = max(self.max_abs_height, float(np.abs(fin).max()))
        if self.sink is not None:
            self.sink(cols)
        if self.keep:
            self._chunks.append(cols)

    def columns(self) -> dict[str, np.ndarray]:
        """Every row kept, as :func:`track_arrays` columns."""
        self.flush()
        if not self._chunks:
            return _arrays([])
        if len(self._chunks) > 1:
            self._chunks = [{k: np.concatenate([c[k] for c in self._chunks])
                             for k in self._chunks[0]}]
        return dict(self._chunks[0])


def reference_row(pipe: Pipeline, recv_t: float) -> tuple[float, ...]:
    """The row :class:`TrackRecorder` records, read from the estimator's properties one by
    one: the reference its one-pass :meth:`~fusion.estimator.Estimator.track_row` is held
    to (the filter must run)."""
    est = pipe.est
    flt = est.filter
    assert flt is not None
    return (est.t, est.height, est.vz, flt.output_height_var(), est.baro_height,
            est.reference_correction, est.accel_bias, est.baro_bias, int(est.health),
            est.innovation, recv_t, est.height_resets)


_RECORD = ("time_s", "height_m", "vz_mps", "height_var", "baro_height_m",
           "reference_correction_m", "accel_bias_mps2", "baro_bias_m", "health",
           "innovation_m", "recv_s", "resets")


def _arrays(rows: list[tuple[float, ...]]) -> dict[str, np.ndarray]:
    a = np.array(rows, dtype=np.float64).reshape(len(rows), len(_RECORD))
    cols = {name: a[:, i].copy() for i, name in enumerate(_RECORD)}
    cols["height_std_m"] = np.sqrt(np.maximum(cols.pop("height_var"), 0.0))
    cols["health"] = cols["health"].astype(np.int64)
    cols["resets"] = cols["resets"].astype(np.int64)
    return cols


def track_arrays(recorder: TrackRecorder) -> dict[str, Any]:
    """The recorded track as columns (the CSV's, and ``recv_s``, the receive time)."""
    return recorder.columns()


def held_values(a: np.ndarray, before: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(values, held): non-finite entries replaced by the previous finite value
    (``before`` ahead of the first), and where that was done."""
    held = ~np.isfinite(a)
    if not held.any():
        return a, held
    idx = np.where(~held, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[~np.isfinite(out)] = before
    return out, held


def csv_columns(cols: dict[str, Any], before: dict[str, float] | None = None
                ) -> list[np.ndarray]:
    """The CSV's columns in order, held values filled in and said (module docstring);
    ``before``: the last finite value of each column in the rows written before these."""
    data: list[np.ndarray] = []
    held = np.zeros(len(cols["time_s"]), dtype=np.int64)
    for name in VALUE_COLUMNS:
        values, where = held_values(np.asarray(cols[name], dtype=float),
                                    (before or {}).get(name, 0.0))
        held[where] |= HELD_BITS[name]
        data.append(values)
    health = np.asarray(cols["health"], dtype=np.int64)
    not_sent = (held & _NOT_SENT) != 0
    if not_sent.any():
        health = np.where(not_sent, health & ~int(Health.CONVERGED), health)
    resets = np.asarray(cols.get("resets", np.zeros(len(held))), dtype=np.int64)
    return [*data, health, held, resets]


class CsvWriter:
    """The CSV contract written a chunk of rows at a time (:meth:`write`), formatted in
    bulk (:func:`companion.output.fixed.format_rows`). A regular file is written beside
    its place and moved there by :meth:`close` (a failed replay leaves no half CSV); a
    device or a pipe is written directly."""

    def __init__(self, path: str | Path, option: str = "--out") -> None:
        self.path = Path(path)
        self.option = option  # how the user named it, for the errors
        self.rows = 0
        self._fh: Any = None
        self._tmp: Path | None = None
        self._before: dict[str, float] = {}

    def _open(self) -> None:
        p = self.path
        if p.parent and not p.parent.exists():
            p.parent.mkdir(parents=True, exist_ok=True)
        special = p.exists() and not p.is_file()
        if special:
            self._fh = p.open("wb")
        else:
            self._tmp = p.with_name(f".{p.name}.{os.getpid()}.part")
            self._fh = self._tmp.open("wb")
        self._fh.write((",".join(CSV_COLUMNS) + "\n").encode())

    def write(self, cols: dict[str, Any]) -> None:
        """Rows more (UsageError, one line, when they cannot be written)."""
        data = csv_columns(cols, self._before)
        for name, values in zip(VALUE_COLUMNS, data, strict=False):
            if len(values):
                self._before[name] = float(values[-1])
        text = format_rows(data, DECIMALS)
        try:
            if self._fh is None:
                self._open()
            self._fh.write(text)
        except OSError as exc:
            raise write_error(self.option, self.path, exc) from None
        self.rows += len(cols["time_s"])

    def close(self, ok: bool = True) -> None:
        """Finish the file (``ok``), or drop what was written."""
        try:
            if self._fh is None:
                if not ok:
                    return
                self._open()
            fh, self._fh = self._fh, None
            try:
                fh.close()
            finally:
                if self._tmp is not None:
                    if ok:
                        os.replace(self._tmp, self.path)
                    else:
                        with contextlib.suppress(OSError):
                            self._tmp.unlink()
        except OSError as exc:
            if ok:
                raise write_error(self.option, self.path, exc) from None


def write_csv(path: str | Path, cols: dict[str, Any]) -> None:
    """The CSV contract (see the module docstring) of a whole track at once."""
    w = CsvWriter(path)
    try:
        n = len(cols["time_s"])
        for i in range(0, n, CHUNK_ROWS):
            w.write({k: np.asarray(v)[i:i + CHUNK_ROWS] for k, v in cols.items()})
    except BaseException:
        w.close(ok=False)
        raise
    w.close()
