"""A simulated DroneCAN ground barometer: StaticPressure, StaticTemperature and NodeStatus
published on a python-can bus (by default python-can's in-process ``virtual`` interface, so
no hardware is needed), for the CAN reference's tests and the demo.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Callable
from typing import Any

import can
from dronecan import transport

from companion.io.can_reference import (
    DTID_STATIC_PRESSURE,
    KELVIN_0C,
    NODE_STATUS,
    STATIC_PRESSURE,
    STATIC_TEMPERATURE,
    TID_MOD,
)

log = logging.getLogger(__name__)


class SimulatedStaticPressureNode:
    """A DroneCAN node publishing StaticPressure (1028), StaticTemperature (1029) and
    NodeStatus (341) on a python-can bus — by default python-can's in-process virtual bus,
    so no hardware is needed.

    Drive it by hand (:meth:`publish`, :meth:`publish_garbage`; deterministic, for tests) or
    as a thread at ``rate_hz`` (:meth:`start` / :meth:`stop`: a node that stops).
    ``pressure_pa`` is a constant or a function of the node's elapsed time (seconds).
    """

    def __init__(
        self,
        channel: str,
        node_id: int = 42,
        *,
        interface: str = "virtual",
        pressure_pa: float | Callable[[float], float] = 101_325.0,
        temperature_c: float | None = 15.0,
        rate_hz: float = 20.0,
        temperature_every: int = 5,
        noise_pa: float = 0.0,
        seed: int = 0,
        node_status: bool = True,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id must be 1..127, got {node_id}")
        self.channel = channel
        self.interface = interface
        self.node_id = node_id
        self.pressure_pa = pressure_pa
        self.temperature_c = temperature_c
        self.rate_hz = float(rate_hz)
        self.temperature_every = max(1, int(temperature_every))
        self.noise_pa = float(noise_pa)
        self.node_status = node_status
        self.sent = 0  # StaticPressure transfers published
        self.garbage_sent = 0
        self._rng = random.Random(seed)
        self._tid: dict[int, int] = {}
        self._bus: can.BusABC | None = None
        self._t0 = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()

    def open(self) -> None:
        if self._bus is None:
            self._bus = can.Bus(interface=self.interface, channel=self.channel)
            self._t0 = time.monotonic()

    def close(self) -> None:
        self.stop()
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def __enter__(self) -> SimulatedStaticPressureNode:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send_transfer(self, payload: Any) -> None:
        dtid = transport.get_dronecan_data_type(payload).default_dtid
        tid = self._tid.get(dtid, 0)
        self._tid[dtid] = (tid + 1) % TID_MOD
        xfer = transport.Transfer(transfer_id=tid, source_node_id=self.node_id, payload=payload)
        self._send_frames(xfer.to_frames())

    def _send_frames(self, frames: list[transport.Frame]) -> None:
        if self._bus is None:
            raise RuntimeError("SimulatedStaticPressureNode used before open()")
        for f in frames:
            self._bus.send(can.Message(arbitration_id=f.message_id, data=bytes(f.bytes),
                                       is_extended_id=True))

    def pressure_now(self) -> float:
        p = self.pressure_pa
        value = p(time.monotonic() - self._t0) if callable(p) else float(p)
        if self.noise_pa:
            value += self._rng.gauss(0.0, self.noise_pa)
        return value

    def publish(self, pressure_pa: float | None = None) -> float:
        """Publish one StaticPressure (and every ``temperature_every``-th time a
        StaticTemperature first, and a NodeStatus); returns the pressure sent."""
        with self._lock:
            value = self.pressure_now() if pressure_pa is None else float(pressure_pa)
            n = self.sent
            if self.temperature_c is not None and n % self.temperature_every == 0:
                self._send_transfer(STATIC_TEMPERATURE(
                    static_temperature=self.temperature_c + KELVIN_0C,
                    static_temperature_variance=0.25))
            if self.node_status and n % max(1, round(self.rate_hz)) == 0:
                self._send_transfer(NODE_STATUS(
                    uptime_sec=int(time.monotonic() - self._t0), health=0, mode=0))
            self._send_transfer(STATIC_PRESSURE(static_pressure=value,
                                                static_pressure_variance=4.0))
            self.sent += 1
            return value

    def publish_garbage(self, count: int = 20) -> int:
        """Send ``count`` malformed frames aimed at a receiver of 1028/1029 from this node:
        wrong payload length, missing start-of-transfer, bad toggle, bad CRC, NaN or
        absurd pressure, standard-id and remote frames, and a start with no end."""
        prio = transport.Transfer.DEFAULT_TRANSFER_PRIORITY
        can_id = (prio << 24) | (DTID_STATIC_PRESSURE << 8) | self.node_id
        makers: list[Callable[[], list[can.Message]]] = [
            # too short for a StaticPressure
            lambda: [can.Message(arbitration_id=can_id, data=b"\x01\x02\xc0")],
            # 7 payload bytes: one more than StaticPressure can have
            lambda: [can.Message(arbitration_id=can_id, data=bytes(7) + b"\xc1")],
            # tail byte without start-of-transfer (continuation of nothing)
            lambda: [can.Message(arbitration_id=can_id, data=bytes(6) + b"\x42")],
            # multi-frame with the toggle wrong on the 2nd frame
            lambda: [can.Message(arbitration_id=can_id, data=bytes(7) + b"\x83"),
                     can.Message(arbitration_id=can_id, data=bytes(2) + b"\x43")],
            # multi-frame with a wrong CRC
            lambda: [can.Message(arbitration_id=can_id, data=b"\xde\xad" + bytes(5) + b"\x84"),
                     can.Message(arbitration_id=can_id, data=bytes(3) + b"\x64")],
            # NaN pressure, properly framed
            lambda: [can.Message(arbitration_id=can_id,
                                 data=b"\x00\x00\xc0\x7f\x00\x00" + b"\xc5")],
            # absurd pressure (1e9 Pa)
            lambda: [can.Message(arbitration_id=can_id,
                                 data=b"\x28\x6b\x6e\x4e\x00\x00" + b"\xc6")],
            # an 11-bit frame and a remote frame: not DroneCAN at all
            lambda: [can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False)],
            lambda: [can.Message(arbitration_id=can_id, is_remote_frame=True, dlc=7)],
            # random bytes on the pressure id
            lambda: [can.Message(arbitration_id=can_id,
                                 data=bytes(self._rng.getrandbits(8)
                                            for _ in range(self._rng.randint(1, 8))))],
            # a start-of-transfer that never ends
            lambda: [can.Message(arbitration_id=can_id, data=bytes(7) + b"\x87")],
        ]
        sent = 0
        with self._lock:
            if self._bus is None:
                raise RuntimeError("SimulatedStaticPressureNode used before open()")
            while sent < count:
                for m in makers[self._rng.randrange(len(makers))]():
                    if sent >= count:
                        break
                    self._bus.send(m)
                    sent += 1
            self.garbage_sent += sent
        return sent

    # --- as a thread -----------------------------------------------------------------------
    def start(self, garbage_every: int = 0) -> None:
        """Publish at ``rate_hz`` on a thread (and ``garbage_every``-th period some
        garbage) until :meth:`stop`."""
        self.open()
        if self._thread is not None:
            return
        self._stop.clear()

        def run() -> None:
            period = 1.0 / self.rate_hz
            next_t = time.monotonic()
            n = 0
            while not self._stop.is_set():
                try:
                    self.publish()
                    if garbage_every and n % garbage_every == garbage_every - 1:
                        self.publish_garbage(3)
                except (can.CanError, OSError, RuntimeError) as exc:
                    log.warning("simulated DroneCAN node: %s", exc)
                    return
                n += 1
                next_t += period
                self._stop.wait(max(0.0, next_t - time.monotonic()))

        self._thread = threading.Thread(target=run, name=f"dronecan-node-{self.node_id}",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop publishing (the node falls silent; the bus stays open)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
