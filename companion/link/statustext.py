"""STATUSTEXT to the autopilot: what the companion says, in chunks that fit, queued and paced.

STATUSTEXT.text is char[50]. A text (prefixed ``hf:``) that fits goes out as one message
with ``id`` 0; a longer one is split into 50-byte chunks that share a non-zero ``id`` and
count up ``chunk_seq`` from 0, the MAVLink 2 way: the last chunk is shorter than 50 bytes
(its NUL ends the text; an empty chunk follows a text that is a multiple of 50 long), so a
ground station that reassembles shows the whole text and one that does not shows the
pieces in order. Never more than :data:`MAX_CHUNKS` chunks: a longer text is cut there.

Texts are sent one per :data:`MIN_GAP_S` while the link is up (an autopilot shows and logs
every one; a burst would scroll the ground station), all at once when the companion stops.
The queue is bounded (:data:`QUEUE_MAX`): when it is full the oldest text is dropped, and
the next text sent says how many were (``hf: 3 texts dropped``).
"""

from __future__ import annotations

import logging
import math
from collections import deque

from companion.io.transport import Backend
from companion.mavlink import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING

log = logging.getLogger(__name__)

MIN_GAP_S = 0.2
PREFIX = "hf: "
TEXT_LEN = 50  # STATUSTEXT.text is char[50]
MAX_CHUNKS = 4
QUEUE_MAX = 16


def encode_text(text: str) -> list[bytes]:
    """The ``text`` field of each chunk: prefixed, ASCII, each at most :data:`TEXT_LEN`
    bytes; one element when it fits."""
    raw = (PREFIX + text).encode("ascii", "replace")
    if len(raw) <= TEXT_LEN:
        return [raw]
    raw = raw[: MAX_CHUNKS * TEXT_LEN - 1]  # the last chunk keeps room for its end
    chunks = [raw[i : i + TEXT_LEN] for i in range(0, len(raw), TEXT_LEN)]
    if len(chunks[-1]) == TEXT_LEN:
        chunks.append(b"")  # a NUL must end the text
    return chunks


class StatusTexts:
    """The paced, bounded STATUSTEXT queue of one link."""

    __slots__ = ("_backend", "_last_sent", "_next_id", "_queue", "dropped", "sent",
                 "unreported")

    def __init__(self, backend: Backend) -> None:
        self._backend = backend
        self._queue: deque[tuple[int, str]] = deque()
        self._last_sent = -math.inf
        self._next_id = 1
        self.dropped = 0  # texts dropped because the queue was full
        self.unreported = 0  # ... not yet said
        self.sent = 0  # STATUSTEXT messages sent (chunks count one each)

    def __len__(self) -> int:
        return len(self._queue)

    def send_now(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        """One text now, unpaced (in chunks when it does not fit)."""
        chunks = encode_text(text)
        if len(chunks) == 1:
            self._send(severity, chunks[0], 0, 0)
            return
        tid = self._next_id
        self._next_id = self._next_id % 65535 + 1
        for seq, chunk in enumerate(chunks):
            self._send(severity, chunk, tid, seq)

    def _send(self, severity: int, text: bytes, tid: int, seq: int) -> None:
        self._backend.send("STATUSTEXT", severity=severity, text=text, id=tid, chunk_seq=seq)
        self.sent += 1

    def queue(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        """Queue a text; the oldest is dropped (and counted) when the queue is full."""
        q = self._queue
        if q and q[-1] == (severity, text):
            return  # the same text again: said once
        if len(q) >= QUEUE_MAX:
            q.popleft()
            self.dropped += 1
            self.unreported += 1
        q.append((severity, text))

    def send_due(self, now: float, link_up: bool, everything: bool = False) -> None:
        """Send the next text when it is due (and the link is up); ``everything``: all of
        them now, link or not (the companion is stopping)."""
        if not self._queue:
            return
        if not everything and (now - self._last_sent < MIN_GAP_S or not link_up):
            return
        n = len(self._queue) if everything else 1
        try:
            if self.unreported:
                self.send_now(f"{self.unreported} texts dropped", MAV_SEVERITY_WARNING)
                self.unreported = 0
            for _ in range(n):
                severity, text = self._queue.popleft()
                self.send_now(text, severity)
        except (OSError, ValueError) as exc:
            log.debug("STATUSTEXT failed: %s", exc)
        self._last_sent = now
