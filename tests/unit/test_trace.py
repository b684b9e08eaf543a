"""A population member taken apart over time (fusion/sim/trace.py) and its command line
(`heightfuse bench accuracy --member F:S --trace S --plot DIR`)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from companion.apps.cli import main
from fusion.benchmark import run_member
from fusion.filters.height import STATE_NAMES
from fusion.sim.trace import state_table, trace_member

MEMBER = ("staircase", 33)  # a short low-rate member with a reference: about 0.1 s
HAS_MPL = importlib.util.find_spec("matplotlib") is not None


@pytest.fixture(scope="module")
def trace():
    return trace_member(*MEMBER, step_s=2.0)


def test_the_traced_run_is_the_benchmarks_own(trace) -> None:
    """Reading the state changes nothing: the traced errors give the benchmark's RMS."""
    r = run_member(MEMBER)
    assert trace.name == r.name
    assert trace.rms("default") == pytest.approx(r.rms_default, rel=1e-12, abs=0.0)
    assert trace.rms("paper") == pytest.approx(r.rms_paper, rel=1e-12, abs=0.0)
    assert trace.rms("oracle") == pytest.approx(r.rms_oracle, rel=1e-12, abs=0.0)
    assert trace.rms("no reference") == pytest.approx(r.rms_noref, rel=1e-12, abs=0.0)


def test_state_rows_follow_the_step_and_carry_the_truth(trace) -> None:
    rows = trace.states
    assert len(rows) >= 5
    times = np.array([r.t for r in rows])
    assert np.all(np.diff(times) >= 2.0 - 1e-9)
    for r in rows:
        assert len(r.mean) == len(r.std) == len(STATE_NAMES)
        assert all(math.isfinite(v) for v in r.mean)
        assert all(v >= 0.0 for v in r.std)
        assert r.true_height == pytest.approx(float(np.interp(r.t, trace.t, trace.truth)))
    assert rows[-1].zupt_updates >= rows[0].zupt_updates
    # the truth is referred to the datum window, as the errors are
    m = (trace.t >= trace.window[0]) & (trace.t <= trace.window[1])
    assert abs(float(trace.truth[m].mean())) < 1e-9


def test_the_state_table_has_a_row_per_state_row(trace) -> None:
    lines = state_table(trace).splitlines()
    assert len(lines) == len(trace.states) + 1
    assert all(name in lines[0] for name in STATE_NAMES)
    assert len(state_table(trace, ("h", "w")).splitlines()[1].split("±")) == 3


def test_a_step_that_is_not_positive_is_refused() -> None:
    with pytest.raises(ValueError, match="step_s"):
        trace_member(*MEMBER, step_s=0.0)


def test_bench_accuracy_member_prints_the_figures_and_the_trace(capsys) -> None:
    assert main(["bench", "accuracy", "--member", "staircase:33", "--trace", "5"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("staircase:33 (low_rate)")
    assert "RMS default" in out
    assert "h true" in out and "rest" in out


@pytest.mark.skipif(not HAS_MPL, reason="matplotlib (the plots extra) not installed")
def test_bench_accuracy_member_plot_writes_a_png(tmp_path: Path) -> None:
    assert main(["bench", "accuracy", "--member", "staircase:33", "--plot", str(tmp_path)]) == 0
    png = tmp_path / "staircase_33.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(not HAS_MPL, reason="matplotlib (the plots extra) not installed")
def test_bench_accuracy_member_plot_into_a_place_that_cannot_be_written(tmp_path: Path,
                                                                        capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["bench", "accuracy", "--member", "staircase:33",
                 "--plot", str(blocker / "dir")]) == 2
    captured = capsys.readouterr()
    assert "--plot" in captured.err and "RMS default" not in captured.out  # before it ran


@pytest.mark.parametrize("argv, match", [
    (["--trace", "1"], "apply to --member"),
    (["--plot", "x"], "apply to --member"),
    (["--member", "table:1", "--trace", "0"], "--trace"),
    (["--member", "table:1", "--trace", "inf"], "--trace"),
    (["--member", "table:1", "--trace", "nan"], "--trace"),
    (["--member", "nosuch:1"], "nosuch"),
])
def test_bench_accuracy_member_refuses_what_does_not_apply(argv, match, capsys) -> None:
    assert main(["bench", "accuracy", *argv]) == 2
    assert match in capsys.readouterr().err
