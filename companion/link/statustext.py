"""STATUSTEXT to the autopilot: what the companion says, queued and paced.

Texts are sent one per :data:`MIN_GAP_S` while the link is up (an autopilot shows and logs
every one; a burst would scroll the ground station), all at once when the companion stops.
Each text is prefixed ``hf:`` and cut to the field's 50 bytes.
"""

from __future__ import annotations

import logging
import math

from companion.io.transport import Backend
from companion.mavlink import MAV_SEVERITY_INFO

log = logging.getLogger(__name__)

MIN_GAP_S = 0.2
PREFIX = "hf: "
TEXT_LEN = 50  # STATUSTEXT.text is char[50]


def encode_text(text: str) -> bytes:
    """The ``text`` field: prefixed, ASCII, at most :data:`TEXT_LEN` bytes."""
    return (PREFIX + text).encode("ascii", "replace")[:TEXT_LEN]


class StatusTexts:
    """The paced STATUSTEXT queue of one link."""

    __slots__ = ("_backend", "_last_sent", "_queue")

    def __init__(self, backend: Backend) -> None:
        self._backend = backend
        self._queue: list[tuple[int, str]] = []
        self._last_sent = -math.inf

    def __len__(self) -> int:
        return len(self._queue)

    def send_now(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        """One STATUSTEXT, unpaced."""
        self._backend.send("STATUSTEXT", severity=severity, text=encode_text(text))

    def queue(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        self._queue.append((severity, text))

    def send_due(self, now: float, link_up: bool, everything: bool = False) -> None:
        """Send the next text when it is due (and the link is up); ``everything``: all of
        them now, link or not (the companion is stopping)."""
        if not self._queue:
            return
        if not everything and (now - self._last_sent < MIN_GAP_S or not link_up):
            return
        batch = self._queue if everything else self._queue[:1]
        for severity, text in batch:
            try:
                self.send_now(text, severity)
            except (OSError, ValueError) as exc:
                log.debug("STATUSTEXT failed: %s", exc)
        self._queue = [] if everything else self._queue[1:]
        self._last_sent = now
