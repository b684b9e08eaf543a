"""The transport interface: a Backend moves messages, Received is one message as it arrived.

A backend moves MAVLink messages; it knows nothing of heights. The live companion drives any
backend through this interface, so the same behaviour and the same end-to-end tests apply
to the pymavlink and the MAVSDK backends, and a CAN reference barometer reads like a
reference on a MAVLink link of its own.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from companion.mavlink import Message


class Arrival(Protocol):
    """One message as it arrived: ``t`` its arrival (``time.monotonic()`` s), ``msg`` the
    message. :class:`Received` is one; a record of the live decoder
    (:mod:`companion.io.frames`) is its own arrival, with no object made around it."""

    @property
    def t(self) -> float: ...

    @property
    def msg(self) -> Message: ...


@dataclass(slots=True)
class Received:
    """One message as it arrived.

    t: arrival time, ``time.monotonic()`` seconds (the companion's clock).
    msg: an object with ``get_type()``, ``get_srcSystem()``, ``get_srcComponent()`` and the
    MAVLink fields as attributes, in pymavlink's units (pymavlink's own message objects, or
    an equivalent built by the backend).
    """

    t: float
    msg: Message


class Backend(ABC):
    """A MAVLink connection: receive decoded messages, send messages by name."""

    name: str = "abstract"

    @property
    def stamps_arrivals(self) -> bool:
        """True when each message's arrival time is taken as it arrives, not as it is read
        (the kernel's receive stamp): then the loop may read in batches without moving
        them. False by default: arrivals are stamped when :meth:`recv` reads them."""
        return False

    @abstractmethod
    def open(self) -> None:
        """Open the connection (no waiting for a peer)."""

    @abstractmethod
    def close(self) -> None:
        """Close it; safe to call twice."""

    @abstractmethod
    def recv(self, timeout_s: float) -> Sequence[Arrival]:
        """All messages available now (within the backend's work budget per call), waiting
        at most ``timeout_s`` for the first."""

    @abstractmethod
    def send(self, name: str, **fields: Any) -> None:
        """Send MAVLink message ``name`` (e.g. "HEARTBEAT") with its fields, in pymavlink's
        units and field names, from our own system/component id."""

    @abstractmethod
    def set_source(self, sysid: int, compid: int) -> None:
        """Our own system and component id for what we send from now on."""

    def pin(self, role: str, sysid: int, compid: int) -> None:
        """Answer the peer that ``(sysid, compid)`` sends from, as ``role`` ("vehicle",
        "reference"): a transport that hears many peers (``udpin``) sends to pinned peers
        only. Called on every message that confirms the role; no-op by default."""
        return None

    def link_counters(self) -> dict[str, int]:
        """What the transport counted (frames refused, peers, budget), for the status."""
        return {}

    def local_port(self) -> int | None:
        """The local port we listen on, for transports that have one (``udpin:...:0`` binds
        a free one); None otherwise."""
        return None

    def __enter__(self) -> Backend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

