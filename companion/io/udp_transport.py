"""The UDP transport: datagrams decoded by the project's own frame parser, peers pinned.

``udpin:HOST:PORT`` (``udp:`` too) listens: the autopilot sends to us, and we answer only
the peers the link pinned (:meth:`DatagramBackend.pin`: the address the vehicle's
HEARTBEATs come from, and the reference's) — never whoever sent a datagram. pymavlink's
``udpin`` adds every sender to the set it sends to; here 1000 strangers sending one
datagram each receive 0 bytes. A pinned peer moves only when it has been silent for
:data:`PIN_HOLD_S` and the system speaks from another address. ``udpout:HOST:PORT`` sends
to the address configured (and answers nobody else).

Receiving: every datagram ready is read in one :meth:`~DatagramBackend.recv` (within a
budget of :data:`MAX_DATAGRAMS` datagrams and :data:`MAX_TURN_S` seconds per call; what
is left waits for the next turn, and the turns that hit the budget are counted), stamped
with its own arrival time — the kernel's, where it stamps datagrams
(:mod:`companion.io.arrival_stamps`; then a datagram read late keeps the time it came,
and :attr:`stamps_arrivals` lets the loop read in batches), else the time it is read —
and decoded with :func:`companion.io.frames.iter_frames` — the
parser of the tlog reader; a datagram of one MAVLink 2 frame, the usual case, by its fast
path :func:`~companion.io.frames.one_frame` — into records that are their own
:class:`~companion.io.transport.Arrival`: nothing else is allocated per message. Only the
types the companion reads are decoded (:data:`LIVE_TYPES`); the others are checked and
counted. With a signing key (:mod:`companion.io.signing`) every frame must carry a valid
signature. ``decoder="pymavlink"`` parses the same datagrams with pymavlink's parser
instead (a yardstick for the benchmark; pymavlink then checks signatures itself).

Sending: pymavlink encodes (and signs) each message; the frame goes to every pinned peer.
The peer table is bounded (:data:`MAX_PEERS`, least recently heard forgotten first), as is
the table of which address each system was last heard from.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from companion.errors import ConfigError
from companion.io import arrival_stamps
from companion.io.frames import (
    NOT_ONE_FRAME,
    ReadStats,
    crc_extra_bytes,
    iter_frames,
    one_frame,
    spec_for,
)
from companion.io.signing import SigningState
from companion.io.transport import Arrival, Backend, Received
from companion.mavlink import (
    BARO_TYPES,
    MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
    READ_TYPES,
    dialect,
    msg_id,
)

log = logging.getLogger(__name__)

# what the live companion reads: the pipeline's messages and the link's own
LIVE_TYPES = (*READ_TYPES, "TIMESYNC", "COMMAND_ACK")
DECODERS = ("fast", "pymavlink")
MAX_DATAGRAMS = 4000  # datagrams read per recv() at most ...
MAX_TURN_S = 0.005  # ... and seconds spent in it
MAX_PEERS = 64  # addresses remembered (beyond the pinned ones)
MAX_SYSTEMS = 8192  # (sysid, compid) -> address remembered (> what one turn can add)
PIN_HOLD_S = 3.0  # a pinned peer silent this long may be replaced
RECV_SIZE = 65535
RCVBUF_BYTES = 1 << 20
DOUBT_S = 1.0  # after a kernel stamp not believed, arrivals are not called kernel-stamped
# the messages that tell which address a system speaks from (a reference script may send
# no HEARTBEAT)
_PEER_IDS = frozenset(msg_id(n) for n in ("HEARTBEAT", *BARO_TYPES))


def parse_udp_url(url: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` / ``udp:HOST:PORT`` / ``udpout:HOST:PORT`` → (mode, host, port)."""
    scheme, sep, rest = url.strip().partition(":")
    host, sep2, port = rest.rpartition(":")
    if scheme not in ("udp", "udpin", "udpout") or not sep or not sep2:
        raise ConfigError(f"not a UDP connection string (udpin:HOST:PORT, udpout:HOST:PORT): "
                          f"{url!r}")
    try:
        p = int(port)
    except ValueError as exc:
        raise ConfigError(f"bad port in {url!r}") from exc
    if not 0 <= p <= 65535 or (scheme == "udpout" and p == 0):
        raise ConfigError(f"bad port in {url!r}")
    return ("udpout" if scheme == "udpout" else "udpin"), host or "0.0.0.0", p


def is_udp_url(url: str) -> bool:
    return url.strip().lower().startswith(("udp:", "udpin:", "udpout:"))


class _Writer:
    """pymavlink's ``MAVLink.file``: each frame written goes to the destinations."""

    __slots__ = ("backend",)

    def __init__(self, backend: DatagramBackend) -> None:
        self.backend = backend

    def write(self, buf: bytes) -> None:
        self.backend._sendto_all(bytes(buf))


class DatagramBackend(Backend):
    """A :class:`~companion.io.transport.Backend` over a UDP socket (see the module
    docstring). ``signing``: the signing state (None: no key)."""

    name = "udp"

    def __init__(self, url: str, source_system: int = 1,
                 source_component: int = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, *,
                 decoder: str = "fast", signing: SigningState | None = None,
                 clock: Any = time.monotonic) -> None:
        if decoder not in DECODERS:
            raise ConfigError(f"unknown decoder {decoder!r} (one of {', '.join(DECODERS)})")
        self.url = url
        self.mode, self.host, self.port = parse_udp_url(url)
        self.decoder = decoder
        self.signing = signing
        self._clock = clock
        self._sock: socket.socket | None = None
        os.environ["MAVLINK20"] = "1"  # read by pymavlink when it picks the wire protocol
        self._mav = dialect.MAVLink(_Writer(self), srcSystem=int(source_system),
                                    srcComponent=int(source_component))
        self._mav.robust_parsing = True
        self._parser = dialect.MAVLink(None)  # the pymavlink decoder
        self._parser.robust_parsing = True
        if signing is not None:
            signing.attach(self._mav)
            self._parser.signing.secret_key = signing.key
        self._policy = signing.verifier if signing is not None else None
        self._wanted = {spec_for(n).msgid: spec_for(n) for n in LIVE_TYPES}
        self._extras = crc_extra_bytes()
        self.stats = ReadStats()
        self._target: tuple[str, int] | None = None  # udpout: the configured peer
        self._peers: OrderedDict[Any, float] = OrderedDict()  # address -> last heard
        self._systems: OrderedDict[tuple[int, int], Any] = OrderedDict()  # ids -> address
        self._pinned: dict[str, Any] = {}  # role -> address
        self._pinned_last: dict[Any, float] = {}  # pinned address -> last heard
        self.datagrams = 0
        self.bytes_in = 0
        self.peers_seen = 0
        self.peers_forgotten = 0
        self.budget_hits = 0
        self.sent = 0
        self.unsent = 0  # frames with nobody to send them to (no peer pinned yet)
        self.send_errors = 0
        self.pin_conflicts = 0  # a pinned system heard from another address (kept)
        self.received = 0
        self.late_stamps = 0  # kernel stamps not believed (the read time used instead)
        self._kernel_stamps = False
        self._late_until = -float("inf")  # a stamp was not believed: read as they come

    @property
    def stamps_arrivals(self) -> bool:
        """True when arrival times are the kernel's: reading late does not move them —
        and none has had to be replaced by its read time for :data:`DOUBT_S` (a wall
        clock stepped under us: then reading late would move them)."""
        return self._kernel_stamps and self._clock() >= self._late_until

    # -- Backend ---------------------------------------------------------------------------
    def open(self) -> None:
        if self._sock is not None:
            return
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            with contextlib.suppress(OSError):  # room for bursts (the kernel may cap it)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            if self.mode == "udpin":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.host, self.port))
            else:
                self._target = (socket.gethostbyname(self.host), self.port)
                sock.bind(("0.0.0.0", 0))
            sock.setblocking(False)
        except OSError as exc:
            raise OSError(f"cannot open {self.url}: {exc.strerror or exc}") from exc
        # the kernel's stamps are put on time.monotonic: not for an injected clock
        self._kernel_stamps = self._clock is time.monotonic and arrival_stamps.enable(sock)
        self._sock = sock
        log.debug("opened %s", self.url)

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()
        if self.signing is not None:
            self.signing.save()

    def local_port(self) -> int | None:
        sock = self._sock
        if sock is None:
            return None
        try:
            return int(sock.getsockname()[1])
        except OSError:
            return None

    def fileno(self) -> int | None:
        return self._sock.fileno() if self._sock is not None else None

    def recv(self, timeout_s: float) -> Sequence[Arrival]:
        sock = self._sock
        if sock is None:
            raise OSError("connection not open")
        if timeout_s > 0:
            try:
                select.select([sock], [], [], timeout_s)
            except (OSError, ValueError):
                time.sleep(min(timeout_s, 0.01))
        out: list[Any] = []
        clock = self._clock
        kernel = self._kernel_stamps
        recvfrom = sock.recvfrom
        recvmsg = sock.recvmsg if kernel else None
        stamp_of, local_arrival = arrival_stamps.stamp_of, arrival_stamps.local_arrival
        offset = time.time() - clock() if kernel else 0.0  # wall clock − loop clock
        t_end = clock() + MAX_TURN_S
        n = 0
        while True:
            t = clock()  # arrival: taken before the datagram is read and decoded ...
            try:
                if recvmsg is not None:
                    data, anc, _, addr = recvmsg(RECV_SIZE, arrival_stamps.ANCILLARY_BYTES)
                else:
                    data, addr = recvfrom(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED after a send to a closed port
                log.debug("receive error on %s: %s", self.url, exc)
                break
            if kernel:  # ... or the kernel's, when it is believable
                tk = local_arrival(stamp_of(anc), offset, t)
                if tk is None:
                    self.late_stamps += 1
                    self._late_until = t + DOUBT_S
                else:
                    t = tk
            n += 1
            self._heard(addr, t, len(data))
            self.decode(data, t, addr, out)
            if n >= MAX_DATAGRAMS or (n & 63 == 0 and clock() > t_end):
                self.budget_hits += 1
                break
        self.datagrams += n
        self.received += len(out)
        if self.signing is not None:
            self.signing.poll()
        return out

    def decode(self, data: bytes, t: float, addr: Any, out: list[Any]) -> None:
        """Append the messages of one datagram that arrived at ``t`` from ``addr``."""
        if self.decoder != "fast":
            self._parse_pymavlink(data, t, addr, out)
            return
        rec = one_frame(data, self.stats, self._wanted, self._extras, t, self._policy)
        if rec is not NOT_ONE_FRAME:  # the common datagram: one frame
            if rec is not None:
                out.append(rec)
                if rec._MSGID in _PEER_IDS:
                    self._system_at(rec[rec._NF], rec[rec._NF + 1], addr)
            return
        start = len(out)
        out.extend(iter_frames(data, self.stats, self._wanted, {}, self._extras, ts_len=0,
                               arrival=t, policy=self._policy))
        for i in range(start, len(out)):
            rec = out[i]
            if rec._MSGID in _PEER_IDS:
                self._system_at(rec[rec._NF], rec[rec._NF + 1], addr)

    def _parse_pymavlink(self, data: bytes, t: float, addr: Any, out: list[Any]) -> None:
        try:
            msgs = self._parser.parse_buffer(data) or ()
        except Exception as exc:  # pymavlink's MAVError, struct.error, ...: a bad frame
            self.stats.crc_errors += 1
            log.debug("malformed frame: %s", exc)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self.stats.refused += 1
                else:
                    self.stats.crc_errors += 1
                continue
            if msg.get_msgId() in _PEER_IDS:
                self._system_at(msg.get_srcSystem(), msg.get_srcComponent(), addr)
            out.append(Received(t, msg))

    def _heard(self, addr: Any, t: float, nbytes: int) -> None:
        self.bytes_in += nbytes
        if addr in self._pinned_last:
            self._pinned_last[addr] = t
        peers = self._peers
        if addr in peers:
            peers[addr] = t
            peers.move_to_end(addr)
            return
        peers[addr] = t
        self.peers_seen += 1
        if len(peers) > MAX_PEERS:
            peers.popitem(last=False)
            self.peers_forgotten += 1

    def _system_at(self, sysid: int, compid: int, addr: Any) -> None:
        systems = self._systems
        key = (sysid, compid)
        if systems.get(key) != addr:
            systems[key] = addr
            systems.move_to_end(key)
            if len(systems) > MAX_SYSTEMS:
                systems.popitem(last=False)

    def pin(self, role: str, sysid: int, compid: int) -> None:
        if self.mode != "udpin":
            return
        addr = self._systems.get((sysid, compid))
        if addr is None:
            return
        cur = self._pinned.get(role)
        if cur == addr:
            return
        if cur is not None:
            last = self._pinned_last.get(cur, -float("inf"))
            if self._clock() - last < PIN_HOLD_S:
                self.pin_conflicts += 1
                return
        self._pinned[role] = addr
        last_heard = {a: self._pinned_last.get(a, -float("inf")) for a in self._pinned.values()}
        last_heard[addr] = self._clock()
        self._pinned_last = last_heard
        log.info("%s: system %d component %d at %s:%d (answering it only)", role, sysid,
                 compid, addr[0], addr[1])

    def pinned(self) -> dict[str, Any]:
        """role -> address of the peers we send to (udpin)."""
        return dict(self._pinned)

    def send(self, name: str, **fields: Any) -> None:
        if self._sock is None:
            raise OSError("connection not open")
        encoder = getattr(self._mav, name.lower() + "_encode", None)
        if encoder is None:
            raise ValueError(f"unknown MAVLink message {name!r}")
        self._mav.send(encoder(**fields))

    def _sendto_all(self, frame: bytes) -> None:
        sock = self._sock
        if sock is None:
            return
        if self.mode == "udpout":
            dests: Sequence[Any] = (self._target,) if self._target is not None else ()
        else:
            dests = tuple(dict.fromkeys(self._pinned.values()))
        if not dests:
            self.unsent += 1
            return
        for addr in dests:
            try:
                sock.sendto(frame, addr)
                self.sent += 1
            except OSError as exc:
                self.send_errors += 1
                log.debug("send failed on %s to %s: %s", self.url, addr, exc)

    def set_source(self, sysid: int, compid: int) -> None:
        self._mav.srcSystem = int(sysid)
        self._mav.srcComponent = int(compid)

    def link_counters(self) -> dict[str, int]:
        st = self.stats
        c = {"datagrams": self.datagrams, "peers_seen": self.peers_seen,
             "peers_forgotten": self.peers_forgotten, "budget_hits": self.budget_hits,
             "bad_frames": st.crc_errors + st.resyncs, "unsent": self.unsent,
             "pin_conflicts": self.pin_conflicts, "refused_signing": st.refused,
             "late_stamps": self.late_stamps}
        if self.signing is not None and self.decoder == "fast":
            c.update({f"signing_{k}": v for k, v in
                      self.signing.verifier.stats.as_dict().items()})
        elif self.decoder == "pymavlink":
            s = self._parser.signing
            c["refused_signing"] = int(s.badsig_count + s.reject_count) or st.refused
        return c

    @property
    def bad_frames(self) -> int:
        return self.stats.crc_errors + self.stats.resyncs


__all__ = ["DECODERS", "LIVE_TYPES", "DatagramBackend", "is_udp_url",
           "parse_udp_url"]
