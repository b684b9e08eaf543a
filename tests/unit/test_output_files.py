"""companion.output.files.check_distinct: an output is never an input or another output."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from companion.errors import UsageError
from companion.output.files import check_distinct


def test_distinct_outputs_pass(tmp_path: Path) -> None:
    log = tmp_path / "f.tlog"
    log.write_bytes(b"x")
    check_distinct([("--out", tmp_path / "o.csv"), ("--plot", tmp_path / "o.png"),
                    ("--smooth", None)], [log])
    check_distinct([("--out", tmp_path / "new" / "o.csv")], [log])  # not there yet


def test_an_input_or_a_repeated_output_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "f.tlog"
    log.write_bytes(b"x")
    with pytest.raises(UsageError, match="is the input"):
        check_distinct([("--out", tmp_path / "sub" / ".." / "f.tlog")], [log])
    with pytest.raises(UsageError, match="is --out too"):
        check_distinct([("--out", tmp_path / "o.csv"), ("--plot", tmp_path / "o.csv")])


@pytest.mark.skipif(not Path(os.devnull).exists(), reason="needs a null device")
def test_a_device_may_take_every_output(tmp_path: Path) -> None:
    """/dev/null as the CSV and the plot: nothing there to lose."""
    check_distinct([("--out", os.devnull), ("--plot", os.devnull)], [tmp_path / "f.tlog"])
