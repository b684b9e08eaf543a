"""What kind of log a file is (by its bytes, not its name), and the logs in a folder."""

from __future__ import annotations

from pathlib import Path

from companion.errors import UsageError
from companion.io.tlog import looks_like_tlog

TLOG = "tlog"
DATAFLASH = "dataflash"
LOG_SUFFIXES = {".tlog", ".bin", ".BIN"}
DATAFLASH_MAGIC = b"\xa3\x95"  # the first bytes of every DataFlash message header


def detect_kind(path: Path) -> str:
    """:data:`TLOG` or :data:`DATAFLASH`; UsageError for a missing, empty or wrong-kind file."""
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory")
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if size == 0:
        raise UsageError(f"{path}: empty file")
    if head[:2] == DATAFLASH_MAGIC:
        return DATAFLASH
    if looks_like_tlog(path):
        return TLOG
    raise UsageError(f"{path}: neither a MAVLink tlog nor an ArduPilot DataFlash log")


def find_logs(directory: Path) -> list[Path]:
    """Logs in a directory (recursively): *.tlog and DataFlash *.bin."""
    return [p for p in sorted(directory.rglob("*")) if p.is_file() and p.suffix in LOG_SUFFIXES]
