"""MAVLink 2 signing: the shared key, our signing timestamp, and the check of incoming frames.

A signed MAVLink 2 frame carries 13 more bytes: the link id, a 48-bit timestamp (10 µs
units since 2015-01-01 UTC) and the first 6 bytes of SHA-256 over the key, the frame from
its magic byte to its CRC, the link id and the timestamp
(https://mavlink.io/en/guide/message_signing.html). With a key configured
(``--signing-key FILE``, ``[link] signing_key_file``):

* every frame we send is signed (pymavlink's ``MAVLink.signing``: ``secret_key``,
  ``link_id``, ``timestamp``, ``sign_outgoing``), from a timestamp that never goes back:
  the larger of the system clock and the last timestamp saved (``KEY.timestamp`` beside
  the key file, or ``[link] signing_timestamp_file``; saved every
  :data:`SAVE_PERIOD_S` and on close) plus :data:`RESTART_MARGIN_S` — a companion board
  without a real-time clock may boot with its clock behind;
* every frame received must carry a valid signature (:class:`Verifier`): unsigned frames,
  wrong signatures, a timestamp not later than the last one of its (link id, system,
  component) stream (a replay) and a new stream more than a minute behind our timestamp
  are refused and counted. A stream's timestamp is remembered only after its signature
  checked out, so a forged frame cannot lock a real stream out; at most
  :data:`MAX_STREAMS` streams are remembered (the oldest is forgotten first).

The key file holds 32 raw bytes, or 64 hexadecimal digits, or a passphrase (one line),
hashed with SHA-256 as MAVProxy's ``signing setup PASSPHRASE`` and Mission Planner do.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import stat
import string
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from companion.errors import ConfigError

log = logging.getLogger(__name__)

KEY_LEN = 32
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC
UNITS_PER_S = 100_000  # the signing timestamp counts 10 µs
NEW_STREAM_TOLERANCE = 60 * UNITS_PER_S  # a new stream may be a minute behind us
MAX_STREAMS = 64
SAVE_PERIOD_S = 30.0
RESTART_MARGIN_S = 60.0  # added to a saved timestamp: what was sent after the last save
SIGNATURE_LEN = 13
_PRINTABLE = set(string.printable.encode())


def parse_key(raw: bytes) -> bytes:
    """The 32-byte key from a key file's content (see the module docstring)."""
    if len(raw) == KEY_LEN and not set(raw) <= _PRINTABLE:
        return raw
    text = raw.strip()
    if not text:
        raise ConfigError("signing key file is empty")
    try:
        if len(text) == 2 * KEY_LEN:
            return bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        pass
    if b"\n" in text:
        raise ConfigError("signing key file: one passphrase line, 64 hex digits or 32 bytes")
    return hashlib.sha256(text).digest()


def load_key(path: str | Path) -> bytes:
    """Read and parse a key file (ConfigError when it cannot be used)."""
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"signing key {p}: not a regular file")
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"signing key {p}: {exc.strerror or exc}") from exc
    if st.st_mode & 0o077:
        log.warning("signing key %s is readable by others (chmod 600 it)", p)
    return parse_key(raw)


def now_timestamp(clock: Callable[[], float] = time.time) -> int:
    """The signing timestamp of the system clock now (10 µs units since 2015)."""
    return max(0, int((clock() - MAVLINK_EPOCH_UNIX_S) * UNITS_PER_S))


@dataclass(slots=True)
class SigningStats:
    """What the signature check did (all frames with a good CRC, when a key is set)."""

    accepted: int = 0
    unsigned: int = 0  # no signature (or MAVLink 1)
    bad_signature: int = 0  # wrong key, or altered
    replayed: int = 0  # timestamp not later than the last of its stream
    stale_stream: int = 0  # a new stream more than a minute behind us
    streams_forgotten: int = 0

    @property
    def refused(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.stale_stream

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["refused"] = self.refused
        return d


class Verifier:
    """The check of incoming frames against the key (a
    :class:`~companion.io.frames.SignaturePolicy`). ``timestamp``: our current signing
    timestamp, raised to every accepted frame's (the signing state shares it)."""

    __slots__ = ("_h0", "_streams", "max_streams", "state", "stats")

    def __init__(self, key: bytes, state: SigningState | None = None,
                 max_streams: int = MAX_STREAMS) -> None:
        if len(key) != KEY_LEN:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self._h0 = hashlib.sha256(key)
        self._streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self.max_streams = max_streams
        self.state = state
        self.stats = SigningStats()

    def signature(self, signed_part: bytes) -> bytes:
        """The 6 signature bytes of ``signed_part`` (frame + link id + timestamp)."""
        h = self._h0.copy()
        h.update(signed_part)
        return h.digest()[:6]

    def accept(self, buf: Any, start: int, end: int, signed: bool, sysid: int,
               compid: int) -> bool:
        """The frame ``buf[start:end]`` (magic byte to its end): True when it is signed
        with our key, in order."""
        st = self.stats
        if not signed:
            st.unsigned += 1
            return False
        sig0 = end - SIGNATURE_LEN
        link_id = buf[sig0]
        ts = int.from_bytes(buf[sig0 + 1 : sig0 + 7], "little")
        key = (link_id, sysid, compid)
        last = self._streams.get(key)
        ours = self.state.timestamp if self.state is not None else 0
        if last is not None:
            if ts <= last:
                st.replayed += 1
                return False
        elif ts + NEW_STREAM_TOLERANCE < ours:
            st.stale_stream += 1
            return False
        if self.signature(bytes(buf[start : end - 6])) != bytes(buf[end - 6 : end]):
            st.bad_signature += 1
            return False
        # only a good signature moves the stream on (a forgery must not lock it out)
        self._streams[key] = ts
        self._streams.move_to_end(key)
        if len(self._streams) > self.max_streams:
            self._streams.popitem(last=False)
            st.streams_forgotten += 1
        if self.state is not None:
            self.state.observe(ts)
        st.accepted += 1
        return True


class SigningState:
    """Our signing timestamp and where it is kept across restarts.

    ``mav``: the pymavlink ``MAVLink`` object that signs what we send (set up by
    :meth:`attach`); its ``signing.timestamp`` is the one counter, advanced by pymavlink on
    every frame sent and raised here to every accepted incoming frame's timestamp.
    """

    def __init__(self, key: bytes, link_id: int = 1, timestamp_file: str | Path | None = None,
                 clock: Callable[[], float] = time.time,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if len(key) != KEY_LEN:
            raise ValueError("a MAVLink signing key is 32 bytes")
        if not 0 <= link_id <= 255:
            raise ConfigError("signing link id must be 0..255")
        self.key = key
        self.link_id = link_id
        self.timestamp_file = Path(timestamp_file) if timestamp_file else None
        self._clock = clock
        self._monotonic = monotonic
        self._mav: Any = None
        self._timestamp = self.initial_timestamp()
        self._last_save = -float("inf")
        self._save_failed = False
        self.verifier = Verifier(key, self)

    def initial_timestamp(self) -> int:
        """max(system clock, saved timestamp + :data:`RESTART_MARGIN_S`)."""
        ts = now_timestamp(self._clock)
        saved = self._read_saved()
        if saved is not None:
            ts = max(ts, saved + int(RESTART_MARGIN_S * UNITS_PER_S))
        return ts

    def _read_saved(self) -> int | None:
        p = self.timestamp_file
        if p is None:
            return None
        try:
            return int(p.read_text().strip())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("signing timestamp file %s unreadable (%s): using the clock", p, exc)
            return None

    @property
    def timestamp(self) -> int:
        if self._mav is not None:
            return int(self._mav.signing.timestamp)
        return self._timestamp

    def observe(self, ts: int) -> None:
        """An accepted frame's timestamp: ours is never behind it."""
        if ts > self.timestamp:
            if self._mav is not None:
                self._mav.signing.timestamp = ts
            self._timestamp = ts

    def attach(self, mav: Any) -> None:
        """Sign everything ``mav`` (a pymavlink ``MAVLink``) sends with our key."""
        s = mav.signing
        s.secret_key = self.key
        s.link_id = self.link_id
        s.timestamp = max(self.timestamp, int(getattr(s, "timestamp", 0) or 0))
        s.sign_outgoing = True
        s.allow_unsigned_callback = None
        self._mav = mav

    def poll(self) -> None:
        """Save the timestamp every :data:`SAVE_PERIOD_S` (cheap to call every turn)."""
        now = self._monotonic()
        if now - self._last_save >= SAVE_PERIOD_S:
            self._last_save = now
            self.save()

    def save(self) -> None:
        """Write the timestamp (atomically); a failure is logged once, never raised."""
        p = self.timestamp_file
        if p is None or self._save_failed:
            return
        tmp = p.with_name(p.name + ".tmp")
        try:
            tmp.write_text(f"{self.timestamp}\n")
            os.replace(tmp, p)
        except OSError as exc:
            self._save_failed = True
            log.warning("cannot save the signing timestamp to %s (%s): after a restart the "
                        "system clock alone decides it", p, exc.strerror or exc)
            with contextlib.suppress(OSError):
                tmp.unlink()


def signing_state(key_file: str | None, link_id: int, timestamp_file: str | None = None
                  ) -> SigningState | None:
    """The signing state of a link from the configuration (None: no key configured)."""
    if not key_file:
        return None
    key = load_key(key_file)
    ts_file = timestamp_file or (str(key_file) + ".timestamp")
    return SigningState(key, link_id, ts_file)
