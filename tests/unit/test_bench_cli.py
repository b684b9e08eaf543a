"""`heightfuse bench` prints measured tables and writes them into a Markdown file."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.apps.bench import write_section
from companion.apps.bench_live import measure_offline
from companion.apps.cli import main


def test_bench_accuracy_writes_its_tables(tmp_path: Path, capsys) -> None:
    out = tmp_path / "BENCH.md"
    out.write_text("# Benchmarks\n\n<!-- accuracy:begin -->\nold\n<!-- accuracy:end -->\n")
    rc = main(["bench", "accuracy", "--scenario", "paper_exp1", "--seeds", "1",
               "--duration", "60", "--write", str(out), "--quiet-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| paper_exp1 | default |" in printed
    assert "IMU call median" in printed
    text = out.read_text()
    assert "old" not in text
    assert text.count("<!-- accuracy:begin -->") == 1
    assert "| paper_exp1 | PaperFilter |" in text
    assert "<!-- cost:begin -->" in text


def test_write_section_appends_and_replaces(tmp_path: Path) -> None:
    p = tmp_path / "b.md"
    write_section(p, "x", "one")
    write_section(p, "x", "two")
    text = p.read_text()
    assert "two" in text and "one" not in text


@pytest.mark.slow
def test_bench_calibration_prints_recovery(capsys) -> None:
    assert main(["bench", "calibration", "--seeds", "2"]) == 0
    out = capsys.readouterr().out
    assert "| 6 faces + 3 tilted |" in out and "good 2" in out


@pytest.mark.slow
def test_bench_live_measures_both_decoders_in_one_call(capsys) -> None:
    assert main(["bench", "live", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "fast decoder:" in out and "pymavlink decoder:" in out
    assert "fast decoder vs pymavlink: CPU" in out
    assert "(read as they come, caches cold)" in out
    assert "read as they come:" in out and "batched vs read as they come: CPU" in out
    assert "batched receive on kernel-stamped arrivals" in out  # (Linux: the kernel stamps)


def test_bench_live_offline_measures_back_to_back_and_paced_frames() -> None:
    """The per-frame cost both ways on the same frames: figures, never asserted as
    timings (only that they were measured: finite, positive, over the frames asked)."""
    o = measure_offline(2.0, paced_frames=100, pace_s=0.0)
    assert o["paced_frames"] == 100
    assert o["companion_us"] > 0 and o["companion_paced_us"] > 0
    assert o["companion_batched_us"] > 0 and o["companion_steady_us"] > 0
    assert o["sent"] > 0
    assert measure_offline(2.0, paced_frames=0)["paced_frames"] == 0


def test_run_on_a_port_from_the_configuration_says_how_to_give_another(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "board.toml"
    cfg.write_text('[link]\nconnect = "/dev/heightfuse-no-such-port,921600"\n')
    assert main(["run", "--config", str(cfg), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-port" in err[0] and "--connect" in err[0]
