"""The replay CSV: the contract's columns, and no value hidden — a non-finite value the
estimator produced is written as the previous row's and said in ``held``; such a height
is never marked converged."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import fixture_tlogs
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.io.tlog import TlogReader
from companion.output.track import (
    CSV_COLUMNS,
    HELD_BITS,
    TrackRecorder,
    csv_columns,
    held_values,
    reference_row,
    write_csv,
)
from companion.pipeline import Pipeline
from fusion.samples import Health

CONVERGED = int(Health.INITIALISED | Health.CONVERGED)


def _cols(n: int = 6) -> dict[str, np.ndarray]:
    t = np.arange(n) * 0.01 + 1.0
    cols = {name: np.linspace(0.0, 1.0, n) for name in CSV_COLUMNS[:9]}
    cols["time_s"] = t
    cols["health"] = np.full(n, CONVERGED, np.int64)
    return cols


def _read(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as fh:
        header = next(csv.reader(fh))
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_clean_rows_are_written_as_they_are(tmp_path: Path) -> None:
    cols = _cols()
    write_csv(tmp_path / "a.csv", cols)
    header, data = _read(tmp_path / "a.csv")
    assert tuple(header) == CSV_COLUMNS and header[-3:] == ["health", "held", "resets"]
    assert (data[:, 10] == 0).all() and (data[:, 9] == CONVERGED).all()
    assert np.allclose(data[:, 1], cols["height_m"], atol=1e-4)


def test_a_non_finite_height_is_held_and_said(tmp_path: Path) -> None:
    cols = _cols()
    cols["height_m"][3] = math.nan
    cols["height_std_m"][4] = math.inf
    cols["baro_height_m"][0] = math.nan  # nothing before it: written as 0
    write_csv(tmp_path / "b.csv", cols)
    _, data = _read(tmp_path / "b.csv")
    assert np.isfinite(data).all()
    held = data[:, 10].astype(int)
    assert held[3] == HELD_BITS["height_m"] and held[4] == HELD_BITS["height_std_m"]
    assert held[0] == HELD_BITS["baro_height_m"] and data[0, 4] == 0.0
    assert (held[[1, 2, 5]] == 0).all()
    assert data[3, 1] == data[2, 1]  # the previous row's value ...
    health = data[:, 9].astype(int)
    assert not health[3] & Health.CONVERGED and not health[4] & Health.CONVERGED  # ... unsent
    assert health[0] & Health.CONVERGED  # a held diagnostic does not unsend the height


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 1.5, -2.0, math.nan, math.inf, -math.inf]),
                min_size=1, max_size=40))
def test_held_values_property(values: list[float]) -> None:
    a = np.array(values)
    out, held = held_values(a)
    assert np.isfinite(out).all()
    assert (held == ~np.isfinite(a)).all()
    for i in range(len(a)):
        if not held[i]:
            assert out[i] == a[i]
        else:
            prev = [x for x in a[:i] if math.isfinite(x)]
            assert out[i] == (prev[-1] if prev else 0.0)


def test_csv_columns_flags_every_value_column() -> None:
    cols = _cols(2)
    for name in CSV_COLUMNS[:9]:
        cols[name] = np.array([math.nan, math.nan])
    held = csv_columns(cols)[10]
    assert (held == sum(HELD_BITS.values())).all()


# --------------------------------------------------------------------------- bulk formatting

FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e6, 1e6),
    st.integers(-10**9, 10**9).map(lambda k: k / 10000.0 + 0.00005),  # decimal ties
    st.integers(-10**6, 10**6).map(lambda k: k * 0.5e-4),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 2.5e-5, -2.5e-5, 0.5, 1.5, 2**49, 2**53]))


@settings(max_examples=300, deadline=None)
@given(st.lists(FLOATS, min_size=1, max_size=60), st.integers(1, 7))
def test_bulk_formatting_equals_printf(values: list[float], decimals: int) -> None:
    from companion.output.fixed import format_rows, format_rows_reference

    a = np.array(values)
    cols = [a, -a, np.asarray(np.round(np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
                                       ) % 100000, dtype=np.int64)]
    dec = [decimals, max(decimals - 1, 1), 0]
    assert format_rows(cols, dec) == format_rows_reference(cols, dec)


def test_recorder_streams_chunks_into_the_csv(tmp_path: Path) -> None:
    """A track handed on a chunk at a time is the CSV of the whole track at once, held
    values carried across the chunks."""
    from companion.output.track import CsvWriter, _arrays

    n = 1000
    rows = [(1.0 + 0.01 * i, math.nan if 300 <= i < 320 else math.sin(i), 0.1, 0.04, 1.0,
             0.0, 0.01, 0.2, CONVERGED, 0.0, math.nan, i // 400) for i in range(n)]
    whole = _arrays(rows)
    write_csv(tmp_path / "whole.csv", whole)
    w = CsvWriter(tmp_path / "chunks.csv")
    for i in range(0, n, 310):  # a chunk boundary inside the held run
        w.write(_arrays(rows[i:i + 310]))
    w.close()
    assert (tmp_path / "chunks.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert not list(tmp_path.glob(".*.part"))


def test_a_failed_write_leaves_no_half_csv(tmp_path: Path) -> None:
    from companion.output.track import CsvWriter

    w = CsvWriter(tmp_path / "x.csv")
    w.write(_cols(10))
    w.close(ok=False)
    assert list(tmp_path.iterdir()) == []


class _BothRows(TrackRecorder):
    """Records each row twice: the one-pass way and from the properties one by one."""

    def __init__(self) -> None:
        super().__init__(keep=False)
        self.fast: list[tuple[float, ...]] = []
        self.slow: list[tuple[float, ...]] = []

    def __call__(self, pipe: Pipeline) -> None:
        n = len(self._rows)
        super().__call__(pipe)
        if len(self._rows) > n:
            self.fast.append(self._rows[-1])
            self.slow.append(reference_row(pipe, self.recv_t))


@pytest.mark.parametrize("path", fixture_tlogs(), ids=lambda p: p.name)
def test_recorded_rows_are_the_properties_exactly(path: Path) -> None:
    """A whole fixture replay: every row the recorder takes from the estimator's one-pass
    ``track_row`` equals, bit for bit, the row read from its properties."""
    rec = _BothRows()
    pipe = Pipeline(on_imu=rec)
    reader = TlogReader(path, Pipeline.wanted_types())
    pipe.plan_hook = reader.set_plan
    pipe.feed_records(reader, rec)
    pipe.end_of_input()
    assert len(rec.fast) > 1000
    fast, slow = np.array(rec.fast), np.array(rec.slow)
    assert fast.shape == slow.shape == (len(rec.fast), 12)
    assert np.array_equal(fast, slow, equal_nan=True)
    assert [type(r[8]) for r in rec.fast] == [int] * len(rec.fast)  # health, as an int
