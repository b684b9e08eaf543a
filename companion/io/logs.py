"""What kind of log a file is (by its bytes, not its name), and the logs in a folder."""

from __future__ import annotations

from pathlib import Path

from companion.errors import UsageError
from companion.io.files import read_head
from companion.io.tlog import looks_like_tlog

TLOG = "tlog"
DATAFLASH = "dataflash"
ULOG = "ulog"
KINDS = (TLOG, DATAFLASH, ULOG)
LOG_SUFFIXES = {".tlog", ".bin", ".BIN", ".ulg"}
DATAFLASH_MAGIC = b"\xa3\x95"  # the first bytes of every DataFlash message header
ULOG_MAGIC = b"ULog\x01\x12\x35"  # a ULog file's header (PX4's ULog file format)
PROBE_BYTES = 65536


def detect_kind(path: Path) -> str:
    """:data:`TLOG`, :data:`DATAFLASH` or :data:`ULOG`; UsageError (one line) for a missing,
    empty, non-regular (a FIFO, a device, a directory) or wrong-kind file."""
    if path.is_dir():
        raise UsageError(f"{path}: is a directory")
    head, size = read_head(path, PROBE_BYTES, UsageError)
    if size == 0:
        raise UsageError(f"{path}: empty file")
    if head[:2] == DATAFLASH_MAGIC:
        return DATAFLASH
    if head[:7] == ULOG_MAGIC:
        return ULOG
    if looks_like_tlog(head):
        return TLOG
    raise UsageError(f"{path}: neither a MAVLink tlog, an ArduPilot DataFlash log nor a "
                     "PX4 ULog (no tlog record, no DataFlash or ULog header)")


def find_logs(directory: Path) -> list[Path]:
    """Logs in a directory (recursively): *.tlog, DataFlash *.bin and ULog *.ulg."""
    return [p for p in sorted(directory.rglob("*")) if p.is_file() and p.suffix in LOG_SUFFIXES]
