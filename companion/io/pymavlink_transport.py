"""The pymavlink transport: one ``pymavlink.mavutil.mavlink_connection``, parsed in batches.

Connection strings are pymavlink's: ``tcp:host:port``, ``tcpin:...``, or a serial device
``/dev/ttyAMA0,921600`` (device, baud). UDP links go to :mod:`companion.io.udp_transport`
(pinned peers, the project's own decoder); this backend still opens them when asked
directly (pymavlink's ``udpin`` then answers every sender: not for a live vehicle).

MAVLink 2 is forced (``MAVLINK20=1`` before the dialect is chosen): ODOMETRY and the
extension fields of the messages we send exist only in MAVLink 2. Frames that fail to parse
come back from pymavlink as ``BAD_DATA``; they are counted in :attr:`bad_frames` and dropped
here, never passed on. Received bytes go straight to the connection's parser
(``conn.mav.parse_buffer``); mavutil's ``recv_msg`` bookkeeping (per-message copies, target
tracking) is not needed here and costs more than the parse itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import time
from typing import Any

from pymavlink import mavutil

from companion.io.signing import SigningState
from companion.io.transport import Backend, Received
from companion.mavlink import DIALECT_NAME, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

log = logging.getLogger(__name__)

MAX_BATCH = 2000  # messages drained per recv() call at most (bounded work per loop turn)
READ_SIZE = 4096  # bytes asked of a stream transport per read (a datagram is read whole)


def parse_url(url: str) -> tuple[str, int | None]:
    """(device, baud) for pymavlink: ``"/dev/ttyS0,921600"`` → ("/dev/ttyS0", 921600)."""
    if not url or not url.strip():
        raise ValueError("empty connection string")
    url = url.strip()
    prefixes = ("udp:", "udpin:", "udpout:", "udpbcast:", "tcp:", "tcpin:", "serial:")
    if url.startswith(prefixes):
        return url, None
    if "," in url:
        dev, _, baud = url.rpartition(",")
        try:
            return dev, int(baud)
        except ValueError as exc:
            raise ValueError(f"bad baud rate in {url!r}") from exc
    return url, None


class PymavlinkBackend(Backend):
    """A :class:`~companion.io.transport.Backend` over a pymavlink connection."""

    name = "pymavlink"

    def __init__(self, url: str, source_system: int = 1,
                 source_component: int = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, *,
                 signing: SigningState | None = None) -> None:
        self.url = url
        self.signing = signing
        self._device, self._baud = parse_url(url)
        self._src = (int(source_system), int(source_component))
        self._conn: Any = None
        self.bad_frames = 0
        self.send_errors = 0
        self.received = 0
        self.sent = 0

    # -- Backend ---------------------------------------------------------------------------
    def open(self) -> None:
        if self._conn is not None:
            return
        os.environ["MAVLINK20"] = "1"  # read by pymavlink when it picks the wire protocol
        mavutil.set_dialect(DIALECT_NAME)
        kwargs: dict[str, Any] = {
            "source_system": self._src[0],
            "source_component": self._src[1],
            "dialect": DIALECT_NAME,
            "autoreconnect": True,
        }
        if self._baud is not None:
            kwargs["baud"] = self._baud
        try:
            self._conn = mavutil.mavlink_connection(self._device, **kwargs)
        except ValueError as exc:  # pymavlink parses HOST:PORT with int()
            raise OSError(
                f"cannot open {self.url}: not a connection string pymavlink understands "
                "(udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyX,BAUD)"
            ) from exc
        except OSError as exc:
            raise OSError(f"cannot open {self.url}: {exc}") from exc
        except ImportError as exc:  # pymavlink imports pyserial only for serial ports
            raise OSError(f"cannot open {self.url}: {exc.name or exc} is not installed "
                          "(serial ports need pyserial: pip install pyserial)") from exc
        self._conn.mav.robust_parsing = True
        if self.signing is not None:
            self.signing.attach(self._conn.mav)
        log.debug("opened %s", self.url)

    def close(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()
        if self.signing is not None:
            self.signing.save()

    def link_counters(self) -> dict[str, int]:
        c = {"bad_frames": self.bad_frames}
        conn = self._conn
        if conn is not None and self.signing is not None:
            s = conn.mav.signing
            c["refused_signing"] = int(s.badsig_count + s.reject_count)
        return c

    def fileno(self) -> int | None:
        """The descriptor to wait on, when the connection has one."""
        conn = self._conn
        if conn is None:
            return None
        fd = getattr(conn, "fd", None)
        if fd is None and getattr(conn, "port", None) is not None:
            try:
                fd = conn.port.fileno()
            except (OSError, AttributeError, ValueError):
                fd = None
        return fd

    def local_port(self) -> int | None:
        """The local UDP/TCP port (``udpin:127.0.0.1:0`` binds a free one)."""
        port = getattr(self._conn, "port", None)
        try:
            return int(port.getsockname()[1]) if port is not None else None
        except (OSError, AttributeError, TypeError, IndexError):
            return None

    def _wait(self, timeout_s: float) -> None:
        fd = self.fileno()
        if timeout_s <= 0:
            return
        if fd is None:
            time.sleep(min(timeout_s, 0.002))
            return
        try:
            select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))

    def recv(self, timeout_s: float) -> list[Received]:
        conn = self._conn
        if conn is None:
            raise OSError("connection not open")
        out: list[Received] = []
        self._wait(timeout_s)  # returns at once when something is waiting
        while len(out) < MAX_BATCH and self._read_into(out):
            pass
        if self.signing is not None:
            self.signing.poll()
        return out

    def _read_into(self, out: list[Received]) -> bool:
        """Read what the transport has (one datagram, or the bytes waiting) and parse it
        with the connection's MAVLink parser: False when there was nothing. (mavutil's
        recv_msg is skipped: its per-message bookkeeping costs more than the parse.)"""
        conn = self._conn
        if conn is None:
            return False
        t = time.monotonic()  # arrival: taken before the bytes are read and parsed
        try:
            data = conn.recv(READ_SIZE)
        except OSError as exc:
            log.debug("receive error on %s: %s", self.url, exc)
            return False
        if not data:
            return False
        try:
            msgs = conn.mav.parse_buffer(data)
        except Exception as exc:  # pymavlink's MAVError, struct.error, ...: a bad frame
            self.bad_frames += 1
            log.debug("malformed frame: %s", exc)
            return True
        for msg in msgs or ():
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
            else:
                self.received += 1
                out.append(Received(t, msg))
        return True

    def send(self, name: str, **fields: Any) -> None:
        conn = self._conn
        if conn is None:
            raise OSError("connection not open")
        encoder = getattr(conn.mav, name.lower() + "_encode", None)
        if encoder is None:
            raise ValueError(f"unknown MAVLink message {name!r}")
        msg = encoder(**fields)
        try:
            conn.mav.send(msg)
            self.sent += 1
        except OSError as exc:
            self.send_errors += 1
            log.debug("send %s failed on %s: %s", name, self.url, exc)

    def set_source(self, sysid: int, compid: int) -> None:
        self._src = (int(sysid), int(compid))
        if self._conn is not None:
            self._conn.mav.srcSystem = self._src[0]
            self._conn.mav.srcComponent = self._src[1]
