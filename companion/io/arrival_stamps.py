"""Arrival times taken by the kernel: a datagram read late keeps the time it arrived.

Linux stamps each datagram as it is queued on the socket when ``SO_TIMESTAMPNS`` is set,
and hands the stamp back with the datagram (``recvmsg``, a ``SCM_TIMESTAMPNS`` control
message: a ``struct timespec`` on ``CLOCK_REALTIME``). The live loop then need not wake
for every datagram to know when it came: it reads a batch shortly before a send is due and
every message keeps its own arrival time (see :mod:`companion.apps.run`).

The kernel switches its stamping on a moment after the option is set (deferred work):
a datagram that came before it is stamped as it is read, which is what the loop did
without the option. The loop holds only once the IMU flows, long after.

The stamps are put on the loop's clock (``time.monotonic``) by the offset between the two
clocks read once per batch. A stamp is trusted only when it lies within
:data:`MAX_STAMP_AGE_S` before the moment it was read and not after it — a wall clock
stepped by NTP, or a control message not of the layout expected, fall back to the read
time (counted by the caller). Python does not export the constants; these are the values
of Linux's generic ABI (x86, ARM, AArch64, RISC-V — the companion boards); elsewhere the
option is not set and arrivals are stamped as they are read, as before.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import sys

SOL_SOCKET = socket.SOL_SOCKET
SO_TIMESTAMPNS = 35  # asm-generic/socket.h (= SCM_TIMESTAMPNS)
ANCILLARY_BYTES = socket.CMSG_SPACE(16)  # room for one 64-bit struct timespec
MAX_STAMP_AGE_S = 1.0  # a stamp older than this when read is not believed
CLOCK_SLACK_S = 0.001  # the two clocks are read a moment apart: a stamp this far after
#                         the read is the read's own time
_TIMESPEC = {16: struct.Struct("@qq"), 8: struct.Struct("@ii")}  # 64-bit, 32-bit time_t
_GENERIC_ABI = ("x86_64", "i386", "i686", "aarch64", "arm", "riscv")


def enable(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram on ``sock``; True when it will."""
    if sys.platform != "linux" or not hasattr(sock, "recvmsg"):
        return False
    machine = os.uname().machine.lower()
    if not machine.startswith(_GENERIC_ABI):
        return False
    with contextlib.suppress(OSError):
        sock.setsockopt(SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return bool(sock.getsockopt(SOL_SOCKET, SO_TIMESTAMPNS))
    return False


def stamp_of(ancdata: list[tuple[int, int, bytes]]) -> float | None:
    """The kernel's arrival stamp (``CLOCK_REALTIME`` seconds) in ``recvmsg``'s control
    messages, or None when there is none of the expected layout."""
    for level, kind, data in ancdata:
        if level == SOL_SOCKET and kind == SO_TIMESTAMPNS:
            layout = _TIMESPEC.get(len(data))
            if layout is None:
                return None
            sec, nsec = (int(v) for v in layout.unpack(data))
            if not 0 <= nsec < 1_000_000_000:
                return None
            return sec + nsec * 1e-9
    return None


def local_arrival(stamp: float | None, offset: float, read_t: float) -> float | None:
    """``stamp`` on the loop's clock (``offset`` = wall clock − loop clock), or None when it
    is not believable: after the read (beyond :data:`CLOCK_SLACK_S`), or more than
    :data:`MAX_STAMP_AGE_S` before it. Never later than ``read_t``."""
    if stamp is None:
        return None
    t = stamp - offset
    if not read_t - MAX_STAMP_AGE_S <= t <= read_t + CLOCK_SLACK_S:
        return None
    return min(t, read_t)


__all__ = ["ANCILLARY_BYTES", "MAX_STAMP_AGE_S", "enable", "local_arrival", "stamp_of"]
