"""The CAN transport: a reference (ground) barometer's DroneCAN static pressure, over python-can.

``--reference can:INTERFACE:CHANNEL[:NODEID]`` opens a python-can bus (socketcan, slcan,
virtual, …) and listens for the DroneCAN broadcasts

* ``uavcan.equipment.air_data.StaticPressure`` (data type id 1028): float32 pressure, Pa,
  float16 variance, Pa² — 6 bytes, a single CAN frame with the tail byte;
* ``uavcan.equipment.air_data.StaticTemperature`` (1029): float16 temperature, K, and its
  variance — 4 bytes, a single frame.

Decoding uses the ``dronecan`` package's own DSDL definitions and transfer machinery
(:class:`dronecan.transport.TransferManager` reassembles frames by transfer key and checks
start/end/toggle; :meth:`dronecan.transport.Transfer.from_frames` checks the transfer id and,
for multi-frame transfers, the CRC-16 seeded with the data type signature, then unpacks the
DSDL payload). This module adds what a reference barometer needs on top:

* a node-id filter (``:NODEID``; without it, the first node heard publishing pressure is
  locked on, so a second barometer on the same bus can never be mixed in);
* arrival times on the companion's clock (``time.monotonic()``), corrected for how long the
  frame waited in the driver's queue when the interface timestamps frames;
* counters for every frame: decoded, garbage (malformed: bad id, bad tail byte, toggle or
  CRC errors, wrong payload length, non-finite or implausible values), filtered (other
  node), other (other traffic), dropped (transfers lost, seen as gaps in the 5-bit transfer
  id) and dropouts (the node went silent for longer than ``stale_after_s``).

The reading goes to the companion's reference path exactly like a MAVLink reference
barometer: :class:`CanReferenceBackend` is a receive-only
:class:`~companion.io.transport.Backend` whose messages are the readings dressed as a
reference system's SCALED_PRESSURE (:func:`scaled_pressure_message`), so ``heightfuse run
--reference can:…`` reads the bus through the same code as a second MAVLink link: the
pipeline maps the arrival time onto the vehicle clock
(:class:`companion.pipeline.authority.VehicleClock`) and hands the estimator a reference
sample; the estimator handles latency and staleness
(``reference.timeout_s``). Library users without the companion call
:meth:`CanReference.poll` and pass the readings to
:meth:`companion.api.HeightFuse.reference`.

A simulated DroneCAN node for tests and the demo is
:class:`companion.simulated.can_node.SimulatedStaticPressureNode`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple
from urllib.parse import parse_qsl

import can
import dronecan
from dronecan import transport

from companion.bounds import plausible_pressure, plausible_temperature_k
from companion.io.transport import Backend, Received
from companion.mavlink import CDEG_TO_DEG, HPA_TO_PA, Message, message

log = logging.getLogger(__name__)

STATIC_PRESSURE = dronecan.uavcan.equipment.air_data.StaticPressure
STATIC_TEMPERATURE = dronecan.uavcan.equipment.air_data.StaticTemperature
NODE_STATUS = dronecan.uavcan.protocol.NodeStatus
DTID_STATIC_PRESSURE: int = STATIC_PRESSURE.default_dtid  # 1028
DTID_STATIC_TEMPERATURE: int = STATIC_TEMPERATURE.default_dtid  # 1029
_WANTED = {DTID_STATIC_PRESSURE: STATIC_PRESSURE, DTID_STATIC_TEMPERATURE: STATIC_TEMPERATURE}
# payload bytes of a single-frame transfer (tail-array optimisation: exactly the DSDL bits)
_PAYLOAD_BYTES = {dtid: (t.get_max_bitlen() + 7) // 8 for dtid, t in _WANTED.items()}

KELVIN_0C = 273.15
TID_MOD = 32  # the tail byte's 5-bit transfer id


class CanUrlError(ValueError):
    """A ``can:`` reference URL that cannot be used (message says why)."""


@dataclass(frozen=True, slots=True)
class CanUrl:
    """``can:INTERFACE:CHANNEL[:NODEID][?key=value&...]``.

    The query string passes extra keyword arguments to :class:`can.Bus` (numbers are
    converted), e.g. ``can:slcan:/dev/ttyACM0:42?bitrate=1000000``.
    """

    interface: str
    channel: str
    node_id: int | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        s = f"can:{self.interface}:{self.channel}"
        if self.node_id is not None:
            s += f":{self.node_id}"
        if self.options:
            s += "?" + "&".join(f"{k}={v}" for k, v in self.options.items())
        return s


def is_can_url(url: str | None) -> bool:
    """True for ``can:…`` reference URLs (as opposed to MAVLink connection strings)."""
    return bool(url) and str(url).lower().startswith("can:")


def _option_value(text: str) -> Any:
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def parse_can_url(url: str) -> CanUrl:
    """Parse ``can:INTERFACE:CHANNEL[:NODEID][?opts]``.

    The channel may itself contain colons: in ``socket://host:port`` the number is the
    port; ``socket://host:port:NODEID`` adds a node id. Otherwise a numeric last ``:`` field
    after the channel is the node id and must be 1…127.
    """
    if not is_can_url(url):
        raise CanUrlError(f"not a CAN reference URL (want can:INTERFACE:CHANNEL[:NODEID]): {url!r}")
    body, _, query = url[4:].partition("?")
    interface, sep, rest = body.partition(":")
    if not interface or not sep or not rest:
        raise CanUrlError(f"want can:INTERFACE:CHANNEL[:NODEID], got {url!r}")
    node_id: int | None = None
    head, sep, last = rest.rpartition(":")
    is_port = "://" in head and ":" not in head.split("://", 1)[1]
    if sep and head and last.isdigit() and not is_port:
        value = int(last)
        if not 1 <= value <= 127:
            raise CanUrlError(f"DroneCAN node id must be 1..127, got {value} in {url!r}")
        node_id, rest = value, head
    options = {k: _option_value(v) for k, v in parse_qsl(query, keep_blank_values=False)}
    return CanUrl(interface=interface.lower(), channel=rest, node_id=node_id, options=options)


class ReferenceReading(NamedTuple):
    """One static-pressure broadcast as it arrived.

    t: arrival, ``time.monotonic()`` seconds (companion clock); temperature_c: the same
    node's latest StaticTemperature if recent enough, else None.
    """

    t: float
    pressure_pa: float
    temperature_c: float | None
    node_id: int


@dataclass(slots=True)
class CanCounters:
    """What happened to the CAN frames seen. ``frames`` counts every frame; garbage,
    filtered, other and duplicates count frames; decoded, pressure and temperature count
    accepted transfers; dropped and dropouts are inferred losses."""

    frames: int = 0
    decoded: int = 0  # transfers of StaticPressure / StaticTemperature accepted
    pressure: int = 0
    temperature: int = 0
    garbage: int = 0  # malformed frames or transfers, implausible values
    filtered: int = 0  # wanted types from another node
    other: int = 0  # other DroneCAN traffic (NodeStatus, …)
    duplicates: int = 0  # same transfer id again (redundant interfaces)
    dropped: int = 0  # transfers lost: gaps in the transfer id (a lower bound)
    dropouts: int = 0  # times the node went silent longer than stale_after_s
    bus_errors: int = 0  # errors raised by the CAN interface

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _arrival(msg: can.Message, mono_now: float, wall_now: float) -> float:
    """Arrival on the monotonic clock: ``now`` minus the time the frame sat in the queue
    when the interface stamped it (socketcan, virtual: wall-clock stamps); the wait is
    clamped to [0, 0.5] s so a foreign or missing stamp can never move it much."""
    ts = getattr(msg, "timestamp", 0.0) or 0.0
    wait = wall_now - ts
    if ts <= 0.0 or not math.isfinite(wait) or wait < 0.0 or wait > 0.5:
        return mono_now
    return mono_now - wait


class CanReference:
    """Reference barometer on a CAN bus.

    ``poll(timeout_s)`` returns the pressure readings that arrived since the last call, as
    :class:`ReferenceReading` tuples ``(arrival_monotonic_s, pressure_pa, temperature_c,
    node_id)``. ``bus`` lets a caller pass an already open python-can bus (it is then not
    closed by :meth:`close`).
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        node_id: int | None = None,
        *,
        stale_after_s: float = 1.0,
        temperature_max_age_s: float = 5.0,
        bus: can.BusABC | None = None,
        bus_options: dict[str, Any] | None = None,
        max_frames_per_poll: int = 2000,
    ) -> None:
        if node_id is not None and not 1 <= node_id <= 127:
            raise CanUrlError(f"DroneCAN node id must be 1..127, got {node_id}")
        self.interface = interface
        self.channel = channel
        self.node_id = node_id  # configured filter (None: lock on the first node heard)
        self.locked_node: int | None = node_id
        self.stale_after_s = float(stale_after_s)
        self.temperature_max_age_s = float(temperature_max_age_s)
        self.max_frames_per_poll = int(max_frames_per_poll)
        self.counters = CanCounters()
        self.last_arrival: float | None = None  # of the last accepted pressure
        self.last_pressure_pa: float | None = None
        self.stale = False
        self.nodes_heard: set[int] = set()  # nodes publishing pressure/temperature
        self._bus_options = dict(bus_options or {})
        self._bus = bus
        self._own_bus = bus is None
        self._transfers = transport.TransferManager()
        self._last_tid: dict[tuple[int, int], tuple[int, float]] = {}
        self._temperature: dict[int, tuple[float, float]] = {}  # node -> (arrival, °C)
        self._last_cleanup = 0.0
        self._warned_nodes: set[int] = set()

    @classmethod
    def from_url(cls, url: str | CanUrl, **kwargs: Any) -> CanReference:
        u = url if isinstance(url, CanUrl) else parse_can_url(url)
        return cls(u.interface, u.channel, u.node_id, bus_options=u.options, **kwargs)

    @property
    def url(self) -> str:
        return str(CanUrl(self.interface, self.channel, self.node_id, self._bus_options))

    # --- lifecycle -------------------------------------------------------------------------
    def open(self) -> None:
        """Open the CAN interface (raises :class:`can.CanError` / OSError when it cannot)."""
        if self._bus is None:
            self._bus = can.Bus(interface=self.interface, channel=self.channel,
                                **self._bus_options)
            self._own_bus = True
            log.info("CAN reference on %s", self.url)

    def close(self) -> None:
        """Close the bus if we opened it; safe to call twice."""
        bus, self._bus = self._bus, None
        if bus is not None and self._own_bus:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as exc:  # pragma: no cover - driver specific
                log.debug("CAN shutdown: %s", exc)

    def __enter__(self) -> CanReference:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading ---------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> list[ReferenceReading]:
        """All readings available now, waiting at most ``timeout_s`` for the first frame."""
        if self._bus is None:
            raise RuntimeError("CanReference.poll() before open()")
        out: list[ReferenceReading] = []
        wait = max(0.0, float(timeout_s))
        for _ in range(self.max_frames_per_poll):
            try:
                msg = self._bus.recv(timeout=wait)
            except (can.CanError, OSError, ValueError) as exc:
                self.counters.bus_errors += 1
                log.warning("CAN reference: receive failed: %s", exc)
                break
            if msg is None:
                break
            wait = 0.0
            reading = self.feed(msg, _arrival(msg, time.monotonic(), time.time()))
            if reading is not None:
                out.append(reading)
        self.check_stale(time.monotonic())
        return out

    def age(self, now: float | None = None) -> float:
        """Seconds since the last accepted pressure (inf before the first)."""
        if self.last_arrival is None:
            return math.inf
        return (time.monotonic() if now is None else now) - self.last_arrival

    def check_stale(self, now: float) -> bool:
        """Update and return the stale flag; a new stale episode counts one dropout."""
        if self.last_arrival is not None and not self.stale and \
                now - self.last_arrival > self.stale_after_s:
            self.stale = True
            self.counters.dropouts += 1
            log.warning("CAN reference: node %s silent for %.1f s", self.locked_node,
                        now - self.last_arrival)
        if now - self._last_cleanup > 1.0:
            self._cleanup(now)
        return self.stale

    def _cleanup(self, now: float) -> None:
        """Drop incomplete multi-frame transfers older than 1 s (counted as garbage).

        (dronecan's own ``remove_inactive_transfers`` deletes while iterating the dict.)"""
        self._last_cleanup = now
        stamps = self._transfers.active_transfer_timestamps
        for key in [k for k, t in stamps.items() if now - t > 1.0]:
            self.counters.garbage += len(self._transfers.active_transfers.pop(key, ()))
            stamps.pop(key, None)

    def feed(self, msg: can.Message, arrival: float) -> ReferenceReading | None:
        """Process one CAN frame that arrived at ``arrival`` (monotonic seconds)."""
        c = self.counters
        c.frames += 1
        data = bytes(msg.data or b"")
        if (msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id or not data
                or (len(data) > 8 and not msg.is_fd)):
            c.garbage += 1
            return None
        can_id = msg.arbitration_id
        service = bool(can_id & 0x80)
        source = can_id & 0x7F
        dtid = (can_id >> 8) & 0xFFFF
        if service or source == 0 or dtid not in _WANTED:
            c.other += 1  # services, anonymous frames, other message types
            return None
        self.nodes_heard.add(source)
        if self.locked_node is None:
            self.locked_node = source
            log.info("CAN reference: locked on node %d", source)
        if source != self.locked_node:
            c.filtered += 1
            if source not in self._warned_nodes:
                self._warned_nodes.add(source)
                log.warning("CAN reference: ignoring node %d (using node %d)", source,
                            self.locked_node)
            return None
        frame = transport.Frame(can_id, data, ts_monotonic=arrival, canfd=bool(msg.is_fd))
        key = frame.transfer_key
        active = self._transfers.active_transfers
        if frame.start_of_transfer:
            c.garbage += len(active.get(key, ()))  # an unfinished transfer, restarted
        elif key not in active:
            c.garbage += 1  # continuation of nothing
            return None
        frames = self._transfers.receive_frame(frame)
        if frames is None:
            return None  # a multi-frame transfer in progress
        return self._transfer(frames, dtid, source, arrival)

    def _transfer(self, frames: list[transport.Frame], dtid: int, source: int,
                  arrival: float) -> ReferenceReading | None:
        c = self.counters
        tid = frames[0].bytes[-1] & 0x1F
        if len(frames) == 1:
            n = len(frames[0].bytes) - 1
            want = _PAYLOAD_BYTES[dtid]
            if n < want or (n > want and not frames[0].canfd):
                c.garbage += 1
                return None
        xfer = transport.Transfer()
        try:
            xfer.from_frames(frames)
        except (transport.TransferError, ValueError, IndexError, KeyError) as exc:
            c.garbage += len(frames)
            log.debug("CAN reference: bad transfer from node %d: %s", source, exc)
            return None
        payload = xfer.payload
        if dtid == DTID_STATIC_TEMPERATURE:
            value = float(payload.static_temperature)
            ok = plausible_temperature_k(value)
        else:
            value = float(payload.static_pressure)
            ok = plausible_pressure(value)
        if not ok:
            c.garbage += len(frames)
            return None
        if not self._sequence(source, dtid, tid, arrival):
            c.duplicates += len(frames)
            return None
        c.decoded += 1
        if dtid == DTID_STATIC_TEMPERATURE:
            c.temperature += 1
            self._temperature[source] = (arrival, value - KELVIN_0C)
            return None
        c.pressure += 1
        if self.stale:
            log.info("CAN reference: node %d back after %.1f s", source,
                     arrival - (self.last_arrival or arrival))
        self.stale = False
        self.last_arrival = arrival
        self.last_pressure_pa = value
        temp = self._temperature.get(source)
        temperature_c = None
        if temp is not None and arrival - temp[0] <= self.temperature_max_age_s:
            temperature_c = temp[1]
        return ReferenceReading(arrival, value, temperature_c, source)

    def _sequence(self, source: int, dtid: int, tid: int, arrival: float) -> bool:
        """Track the transfer id per (node, type): count gaps as dropped transfers; False
        for a repeat of the previous transfer.

        A gap is only trusted while the stream is fresh (the 5-bit id wraps every 32
        transfers) and when it is below half the modulus."""
        key = (source, dtid)
        prev = self._last_tid.get(key)
        self._last_tid[key] = (tid, arrival)
        if prev is None:
            return True
        last, t_last = prev
        step = (tid - last) % TID_MOD
        if step == 0 and arrival - t_last < self.stale_after_s:
            return False
        if 1 < step < TID_MOD // 2 and arrival - t_last < self.stale_after_s:
            self.counters.dropped += step - 1
        return True


def scaled_pressure_message(reading: ReferenceReading, sysid: int = 0) -> Message:
    """A CAN reading as the SCALED_PRESSURE of a reference system (component = the node id),
    so it takes the very path a MAVLink reference barometer takes: decoded by
    :func:`companion.decode.baro_scaled_pressure`, its arrival mapped onto the vehicle clock.

    Units as MAVLink's: press_abs hPa, temperature c°C, but kept as floats (no int16
    rounding of the temperature) and NaN when the node sends no StaticTemperature (the
    estimator ignores a non-finite reference temperature). time_boot_ms is the arrival on
    the companion clock: a DroneCAN StaticPressure carries no time of its own, and the
    pipeline never uses a reference's own time anyway.
    """
    temperature = (reading.temperature_c / CDEG_TO_DEG if reading.temperature_c is not None
                   else math.nan)
    msg: Message = message("SCALED_PRESSURE", sysid, reading.node_id,
                           time_boot_ms=int(reading.t * 1000.0),
                           press_abs=reading.pressure_pa / HPA_TO_PA, temperature=temperature)
    return msg


class CanReferenceBackend(Backend):
    """The CAN reference as a receive-only :class:`~companion.io.transport.Backend`: the
    live companion's ``--reference`` link reads it like a second MAVLink link carrying a
    reference barometer's SCALED_PRESSURE (:func:`scaled_pressure_message`).

    ``CanReferenceBackend(url, sysid, compid)`` has the signature of the MAVLink backends
    (the ids are those the messages appear to come from; the companion renames them)."""

    name = "can"

    def __init__(self, url: str, source_system: int = 0, source_component: int = 0,
                 **kwargs: Any) -> None:
        self.reference = CanReference.from_url(url, **kwargs)
        self._sysid = int(source_system)
        self.received = 0

    def open(self) -> None:
        self.reference.open()

    def close(self) -> None:
        self.reference.close()

    def recv(self, timeout_s: float) -> list[Received]:
        if self.reference._bus is None:
            raise OSError("CAN reference not open")
        out = [Received(r.t, scaled_pressure_message(r, self._sysid))
               for r in self.reference.poll(timeout_s)]
        self.received += len(out)
        return out

    def send(self, name: str, **fields: Any) -> None:
        raise OSError(f"the CAN reference link carries no MAVLink ({name} not sent)")

    def set_source(self, sysid: int, compid: int) -> None:
        self._sysid = int(sysid)

    @property
    def counters(self) -> CanCounters:
        return self.reference.counters
