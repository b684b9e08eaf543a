"""The replay CSV: the contract's columns, and no value hidden — a non-finite value the
estimator produced is written as the previous row's and said in ``held``; such a height
is never marked converged."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.output.track import CSV_COLUMNS, HELD_BITS, csv_columns, held_values, write_csv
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
    assert tuple(header) == CSV_COLUMNS and header[-2:] == ["health", "held"]
    assert (data[:, -1] == 0).all() and (data[:, -2] == CONVERGED).all()
    assert np.allclose(data[:, 1], cols["height_m"], atol=1e-4)


def test_a_non_finite_height_is_held_and_said(tmp_path: Path) -> None:
    cols = _cols()
    cols["height_m"][3] = math.nan
    cols["height_std_m"][4] = math.inf
    cols["baro_height_m"][0] = math.nan  # nothing before it: written as 0
    write_csv(tmp_path / "b.csv", cols)
    _, data = _read(tmp_path / "b.csv")
    assert np.isfinite(data).all()
    held = data[:, -1].astype(int)
    assert held[3] == HELD_BITS["height_m"] and held[4] == HELD_BITS["height_std_m"]
    assert held[0] == HELD_BITS["baro_height_m"] and data[0, 4] == 0.0
    assert (held[[1, 2, 5]] == 0).all()
    assert data[3, 1] == data[2, 1]  # the previous row's value ...
    health = data[:, -2].astype(int)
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
    held = csv_columns(cols)[-1]
    assert (held == sum(HELD_BITS.values())).all()
