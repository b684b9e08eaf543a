"""The command line's numbers: what must be positive is refused where argparse reads it,
with the usual one-line usage error (exit 2) — never a run of no length, a division by
zero or a traceback later."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from companion.apps.argtypes import (
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
    positive_int_list,
)
from companion.apps.cli import main


def test_the_types_take_what_is_valid() -> None:
    assert positive_float("0.5") == 0.5 and positive_float("1e3") == 1000.0
    assert non_negative_float("0") == 0.0
    assert positive_int("3") == 3 and non_negative_int("0") == 0
    assert positive_int_list("1, 2,4") == [1, 2, 4] and positive_int_list("") == []


@pytest.mark.parametrize(("fn", "text"), [
    (positive_float, "0"), (positive_float, "-1"), (positive_float, "nan"),
    (positive_float, "inf"), (positive_float, "x"), (non_negative_float, "-0.1"),
    (non_negative_float, "nan"), (positive_int, "0"), (positive_int, "-3"),
    (positive_int, "1.5"), (positive_int, "x"), (non_negative_int, "-1"),
    (positive_int_list, "1,0"),
    (positive_int_list, "1,x"),
])
def test_the_types_refuse_the_rest(fn: object, text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="expected"):
        fn(text)  # type: ignore[operator]


@pytest.mark.parametrize(("argv", "says"), [
    (["replay", "sitl_fixtures", "--out", "{tmp}/o", "--jobs", "0"], "argument --jobs"),
    (["run", "--duration", "nan"], "argument --duration"),
    (["run", "--duration", "-1"], "argument --duration"),
    (["bench", "live", "--duration", "-1"], "argument --duration"),
    (["bench", "replay", "--synthetic-minutes", "-1"], "argument --synthetic-minutes"),
    (["bench", "replay", "--repeat", "0"], "argument --repeat"),
    (["bench", "replay", "--jobs", "1,x"], "argument --jobs"),
    (["bench", "accuracy", "--population", "0"], "argument --population"),
    (["demo", "--duration", "inf"], "argument --duration"),
    (["demo", "--seed", "-1"], "argument --seed"),
    (["bench", "live", "--pauses-only", "--seed", "-1"], "argument --seed"),
])
def test_bad_numbers_are_usage_errors(argv: list[str], says: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Before, these ran (for no time, the scenarios instead of a population of 0, jobs of
    0 or −3, a synthetic log of −1 minutes), divided by zero (``bench live``) or ended in a
    traceback (``--repeat 0``, ``--jobs 1,x``, ``demo --duration inf``, a seed of −1)."""
    with pytest.raises(SystemExit) as exc:  # outputs, were it to run, under tmp_path
        main([a.format(tmp=tmp_path) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert says in err[-1] and "expected" in err[-1]
