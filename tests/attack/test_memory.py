"""Peak memory of a replay on logs up to 1 GB stays under 200 MB (resident set of the
replay process, measured by the kernel): DataFlash logs of any content (the reader
releases the pages it has passed), tlogs and ULogs with a zero-filled gigabyte (runs of
zeros longer than any record are skipped in one search). Slow: each case writes a 1 GB
file (sparse where it is zeros) and replays it in a process of its own."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import FIXTURES, ROOT
from logwriters import ardupilot_dataflash, px4_ulog

pytestmark = pytest.mark.slow

GB = 1 << 30
LIMIT_MB = 200.0
CHILD = """
import resource, sys
from companion.apps.cli import main
code = main(["-q", "replay", sys.argv[1], "--out", sys.argv[2], "--no-progress"])
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
sys.exit(code)
"""


def _big(path: Path, head: bytes, fill: str, size: int = GB) -> Path:
    with path.open("wb") as fh:
        fh.write(head[:len(head) // 2])
        if fill == "zeros":
            fh.seek(size - len(head), os.SEEK_CUR)  # a hole: zeros without the disk
        else:
            chunk = 16 << 20
            left = size - len(head)
            while left > 0:
                fh.write(os.urandom(min(chunk, left)))
                left -= chunk
        fh.write(head[len(head) // 2:])
    return path


def _peak_mb(log: Path, out: Path) -> tuple[int, float, str]:
    r = subprocess.run([sys.executable, "-c", CHILD, str(log), str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    lines = r.stdout.strip().splitlines()
    return r.returncode, float(lines[-1]) if lines else float("nan"), r.stderr[-2000:]


@pytest.mark.parametrize(("name", "fill"), [("flight.bin", "zeros"), ("flight.bin", "garbage"),
                                            ("px4_ref.tlog", "zeros"),
                                            ("flight.ulg", "zeros")])
def test_peak_memory_of_a_gigabyte_log(tmp_path: Path, name: str, fill: str) -> None:
    if name.endswith(".bin"):
        head = ardupilot_dataflash(60.0)
    elif name.endswith(".ulg"):
        pytest.importorskip("pyulog")
        head = px4_ulog(30.0)
    else:
        head = (FIXTURES / name).read_bytes()
    log = _big(tmp_path / name, head, fill)
    try:
        code, peak, err = _peak_mb(log, tmp_path / "o.csv")
    finally:
        log.unlink()
    print(f"{name} + 1 GB of {fill}: peak {peak:.0f} MB, exit {code}")
    assert code == 0, err
    assert peak <= LIMIT_MB, f"{peak:.0f} MB"
