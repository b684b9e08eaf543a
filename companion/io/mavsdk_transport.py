"""The MAVSDK transport: PyPI ``mavsdk`` 4.x, a ctypes binding over its bundled C library
(``libcmavsdk``; no ``mavsdk_server`` process).

Connection URLs are MAVSDK's: ``udpin://0.0.0.0:14540`` (listen), ``udpout://host:port``,
``tcpin://0.0.0.0:5760``, ``tcpout://host:port``, ``serial:///dev/ttyACM0:921600``.
pymavlink-style strings (``udpin:0.0.0.0:14540``, ``tcp:host:port``, ``/dev/ttyS0,921600``)
are translated (:func:`mavsdk_url`), so the companion's default ``--connect`` works too.

How the messages travel (all verified against a pymavlink peer, see the unit tests):

* **In**: MAVSDK makes one ``System`` per system id it hears (with or without a HEARTBEAT);
  each gets a ``MavlinkDirect`` plugin subscribed to every message. libmav hands each
  message over as JSON with the MAVLink field names; :func:`message_from_json` turns it
  into a real pymavlink message object of the ``ardupilotmega`` dialect (``get_type()``,
  ``get_srcSystem()``, raw MAVLink units: exactly what the pymavlink backend delivers), so
  the shared pipeline consumes it unchanged. libmav writes NaN as JSON ``null``.
* **Threads**: the binding calls our subscription on MAVSDK's callback thread. The callback
  does nothing but stamp ``time.monotonic()`` and put the raw (name, ids, JSON) on a
  :class:`queue.SimpleQueue` (bounded by :data:`MAX_QUEUE`; overflow is counted, never
  blocks MAVSDK); :meth:`MavsdkBackend.recv` parses on the caller's thread. Plugins are
  created, and MAVSDK called, only from the caller's thread, never from a callback.
* **Out**: ODOMETRY and VISION_POSITION_ESTIMATE through the ``Mocap`` plugin. Its
  ``Odometry`` can carry only frame MOCAP_NED (14) or LOCAL_FRD (20), child frame is always
  BODY_FRD (12), and ``time_usec = 0`` makes MAVSDK stamp the message with *wall-clock*
  µs since 1970 (which would break PX4's TIMESYNC clock rule). So Mocap is used when it
  reproduces the fields exactly (frame LOCAL_FRD/MOCAP_NED, child BODY_FRD, a non-zero
  time, an estimator type it knows, 21-element covariances); any other ODOMETRY (PX4's
  LOCAL_NED frame) goes out through MavlinkDirect with the same fields, so the autopilot
  receives what the pymavlink backend would send. Everything else (HEARTBEAT,
  TIMESYNC, COMMAND_LONG, DISTANCE_SENSOR, STATUSTEXT, …) goes through MavlinkDirect: the
  fields are checked and typed against pymavlink's definition first, because libmav
  silently zeroes a field it cannot set (an unknown name, a float for an integer) and
  sends the message anyway.
* **Identity**: MavlinkDirect and Mocap ignore a message's own system/component id; MAVSDK
  sends everything from its configuration (component type COMPANION_COMPUTER: its own
  HEARTBEAT is MAV_TYPE_ONBOARD_CONTROLLER at 1 Hz). ``set_source`` changes it at run time
  through ``mavsdk_set_configuration``, which the C library exports but the Python binding
  does not wrap (declared here with ctypes). MAVSDK also emits a few messages of its own
  (HEARTBEAT with system_status UNINIT, PING, REQUEST_MESSAGE for AUTOPILOT_VERSION) that
  the pymavlink backend does not.
"""

from __future__ import annotations

import ctypes
import logging
import math
import queue
import socket
import threading
import time
from dataclasses import dataclass
from functools import cache
from typing import Any

from companion.io.mavsdk_json import fields_to_json, message_from_json
from companion.io.transport import Backend, Received
from companion.mavlink import (
    MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_MOCAP_NED,
    READ_TYPES,
    served_autopilot,
)

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger("mavsdk")

# What the companion reads (the pipeline's types and the link's): subscribing to these only
# spares MAVSDK and us the JSON of everything else an autopilot streams.
WANTED: tuple[str, ...] = (*READ_TYPES, "TIMESYNC", "COMMAND_ACK", "STATUSTEXT")
MAX_QUEUE = 20_000  # messages waiting for recv() at most (≈ 40 s of our streams)
MAX_BATCH = 2000  # messages returned per recv() call at most
ATTACH_PERIOD_S = 0.1  # how often recv() looks for newly heard systems



class MavsdkUnavailableError(ImportError):
    """The ``mavsdk`` package (4.x, the ctypes binding) is not installed."""


try:  # an optional dependency: without it this module does not import
    import mavsdk
    from mavsdk.cmavsdk_loader import _cmavsdk_lib
    from mavsdk.logging import LogLevel, log_subscribe
    from mavsdk.plugins import mocap as mc
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.mocap import Mocap
except ImportError as exc:  # pragma: no cover - optional dependency
    raise MavsdkUnavailableError(
        "the MAVSDK backend needs the mavsdk package (4.x): pip install 'heightfuse[mavsdk]'"
    ) from exc

# --- URLs -------------------------------------------------------------------------------------
def mavsdk_url(url: str) -> str:
    """A MAVSDK connection URL; pymavlink-style strings are translated.

    ``udpin:H:P`` / ``udp:H:P`` → ``udpin://H:P``; ``udpout:H:P`` → ``udpout://H:P``;
    ``tcp:H:P`` → ``tcpout://H:P``; ``tcpin:H:P`` → ``tcpin://H:P``;
    ``/dev/ttyX,BAUD`` (or ``serial:/dev/ttyX,BAUD``) → ``serial:///dev/ttyX:BAUD``.
    """
    if not url or not url.strip():
        raise ValueError("empty connection string")
    url = url.strip()
    if "://" in url:
        scheme = url.split("://", 1)[0]
        if scheme not in ("udpin", "udpout", "tcpin", "tcpout", "serial", "serial_flowcontrol",
                          "raw"):
            raise ValueError(f"unsupported MAVSDK connection scheme {scheme!r} in {url!r}")
        return url
    for prefix, scheme in (("udpin:", "udpin"), ("udp:", "udpin"), ("udpout:", "udpout"),
                           ("tcpin:", "tcpin"), ("tcp:", "tcpout")):
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port = rest.rpartition(":")
            if not sep or not host or not port.isdigit():
                raise ValueError(f"want {prefix}HOST:PORT, got {url!r}")
            return f"{scheme}://{host}:{port}"
    if url.startswith("udpbcast:"):
        raise ValueError("udpbcast is not supported by MAVSDK; use udpout://")
    dev = url[len("serial:"):] if url.startswith("serial:") else url
    baud = "57600"
    if "," in dev:
        dev, _, baud = dev.rpartition(",")
        if not baud.isdigit():
            raise ValueError(f"bad baud rate in {url!r}")
    if not dev.startswith("/") and not dev.upper().startswith("COM"):
        raise ValueError(f"not a connection string MAVSDK understands: {url!r}")
    return f"serial://{dev}:{baud}"


# --- Mocap ----------------------------------------------------------------------------------
def mocap_odometry(f: dict[str, Any]) -> Any:
    """ODOMETRY fields (pymavlink names) → ``mavsdk.plugins.mocap.Odometry``, or None when
    Mocap cannot reproduce them exactly: frame other than LOCAL_FRD (20) / MOCAP_NED (14),
    child frame other than BODY_FRD (12, the only one Mocap sends), time_usec 0 (Mocap would
    stamp wall-clock time), an estimator type Mocap does not know, covariances not of 21."""
    frames = {MAV_FRAME_LOCAL_FRD: mc.Odometry.MavFrame.LOCAL_FRD,
              MAV_FRAME_MOCAP_NED: mc.Odometry.MavFrame.MOCAP_NED}
    t = int(f.get("time_usec", 0))
    frame = frames.get(int(f.get("frame_id", -1)))
    estimators = {int(e) for e in mc.Odometry.MavEstimatorType}
    est = int(f.get("estimator_type", 0))
    pose = list(f.get("pose_covariance", ()))
    vel = list(f.get("velocity_covariance", ()))
    if (frame is None or t <= 0 or int(f.get("child_frame_id", -1)) != MAV_FRAME_BODY_FRD
            or est not in estimators or len(pose) != 21 or len(vel) != 21):
        return None
    q = [*list(f.get("q", (math.nan,) * 4)), 0.0, 0.0, 0.0, 0.0]
    nan = math.nan
    return mc.Odometry(
        time_usec=t,
        frame_id=frame,
        position_body=mc.PositionBody(float(f["x"]), float(f["y"]), float(f["z"])),
        q=mc.Quaternion(*(float(v) for v in q[:4])),
        speed_body=mc.SpeedBody(float(f.get("vx", nan)), float(f.get("vy", nan)),
                                float(f.get("vz", nan))),
        angular_velocity_body=mc.AngularVelocityBody(
            float(f.get("rollspeed", nan)), float(f.get("pitchspeed", nan)),
            float(f.get("yawspeed", nan))),
        pose_covariance=mc.Covariance([float(v) for v in pose]),
        velocity_covariance=mc.Covariance([float(v) for v in vel]),
        reset_counter=int(f.get("reset_counter", 0)),
        estimator_type=mc.Odometry.MavEstimatorType(est),
        quality_percent=int(f.get("quality", 0)),
    )


def mocap_vision_position_estimate(f: dict[str, Any]) -> Any:
    """VISION_POSITION_ESTIMATE fields → ``mavsdk.plugins.mocap.VisionPositionEstimate``,
    or None when usec is 0 (Mocap would stamp wall-clock time) or the covariance is not 21
    values."""
    t = int(f.get("usec", 0))
    cov = list(f.get("covariance", ()))
    if t <= 0 or len(cov) != 21:
        return None
    return mc.VisionPositionEstimate(
        time_usec=t,
        position_body=mc.PositionBody(float(f["x"]), float(f["y"]), float(f["z"])),
        angle_body=mc.AngleBody(float(f["roll"]), float(f["pitch"]), float(f["yaw"])),
        pose_covariance=mc.Covariance([float(v) for v in cov]),
        reset_counter=int(f.get("reset_counter", 0)),
    )


# --- log routing ------------------------------------------------------------------------------
_LOG_ROUTED = False
_LOG_LOCK = threading.Lock()


def route_mavsdk_logs() -> None:
    """Send libmavsdk's own log lines (printed to stdout by default) to the "mavsdk"
    Python logger: info and debug at DEBUG, warnings at WARNING, errors at ERROR."""
    global _LOG_ROUTED
    with _LOG_LOCK:
        if _LOG_ROUTED:
            return
        levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.DEBUG,
                  LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}

        def handler(level: Any, message: str, file: str | None, line: int) -> bool:
            mavsdk_log.log(levels.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
            return True  # suppress MAVSDK's own printing

        log_subscribe(handler)
        _LOG_ROUTED = True


# --- the backend ------------------------------------------------------------------------------
@dataclass(slots=True)
class _Attached:
    system: Any
    direct: Any
    handles: list[Any]
    mocap: Any = None


class MavsdkBackend(Backend):
    """A :class:`~companion.io.transport.Backend` over MAVSDK's MavlinkDirect and Mocap."""

    name = "mavsdk"

    def __init__(self, url: str, source_system: int = 1,
                 source_component: int = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                 messages: tuple[str, ...] | None = WANTED) -> None:
        self.url = mavsdk_url(url)
        self.messages = messages  # subscribed message names; None: every message
        self._src = (int(source_system), int(source_component))
        self._mavsdk: Any = None
        self._config: Any = None
        self._queue: queue.SimpleQueue[tuple[float, str, int, int, str]] = queue.SimpleQueue()
        self._systems: dict[int, _Attached] = {}
        self._system_count = 0
        self._last_attach = -math.inf
        self._autopilot_sysid: int | None = None
        self._lock = threading.Lock()  # guards open/close against each other
        # counters
        self.received = 0
        self.sent = 0
        self.sent_mocap = 0  # of sent: through the Mocap plugin
        self.bad_frames = 0  # messages MAVSDK delivered that we could not turn into objects
        self.overflow = 0  # messages dropped because recv() was not called for too long
        self.unsent = 0  # sends before any system was heard (nowhere to send to)
        self.send_errors = 0

    # -- lifecycle -----------------------------------------------------------------------------
    def local_port(self) -> int | None:
        """The port we listen on for ``udpin://`` / ``tcpin://`` (after :meth:`open`, port 0
        is a free port picked at open), else None."""
        scheme, _, rest = self.url.partition("://")
        if scheme not in ("udpin", "tcpin"):
            return None
        port = rest.rpartition(":")[2]
        return int(port) if port.isdigit() else None

    def _pick_port(self) -> None:
        """MAVSDK cannot bind port 0 and tell us the port: pick a free one first (it is
        released just before MAVSDK binds it; on loopback nothing else takes it)."""
        scheme, _, rest = self.url.partition("://")
        host, _, port = rest.rpartition(":")
        if scheme not in ("udpin", "tcpin") or port != "0":
            return
        kind = socket.SOCK_DGRAM if scheme == "udpin" else socket.SOCK_STREAM
        with socket.socket(socket.AF_INET, kind) as sock:
            sock.bind((host or "0.0.0.0", 0))
            free = sock.getsockname()[1]
        self.url = f"{scheme}://{host}:{free}"

    def open(self) -> None:
        with self._lock:
            if self._mavsdk is not None:
                return
            self._pick_port()
            route_mavsdk_logs()
            cfg = mavsdk.Configuration.create_with_component_type(
                mavsdk.ComponentType.COMPANION_COMPUTER)
            cfg.system_id, cfg.component_id = self._src
            m = mavsdk.Mavsdk(cfg)
            result = m.add_any_connection(self.url)
            if result != mavsdk.ConnectionResult.SUCCESS:
                m.destroy()
                raise OSError(f"cannot open {self.url}: {result.name}")
            self._config, self._mavsdk = cfg, m
            log.debug("MAVSDK %s on %s as %d/%d", m.version(), self.url, *self._src)

    def close(self) -> None:
        with self._lock:
            m, self._mavsdk = self._mavsdk, None
            systems, self._systems = self._systems, {}
            self._system_count = 0
        for att in systems.values():
            for handle in att.handles:
                try:
                    att.direct.unsubscribe_message(handle)
                except (RuntimeError, OSError) as exc:  # pragma: no cover - torn down
                    log.debug("unsubscribe: %s", exc)
        if m is not None:
            m.destroy()  # also destroys systems and plugins; waits for running callbacks
        self._autopilot_sysid = None
        while True:  # nothing stale for a later open()
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break

    # -- receiving -----------------------------------------------------------------------------
    def _on_message(self, msg: Any, _user: Any) -> None:
        """MAVSDK's callback thread: stamp and queue, nothing else."""
        t = time.monotonic()
        if self._queue.qsize() >= MAX_QUEUE:
            self.overflow += 1
            return
        self._queue.put((t, msg.message_name, msg.system_id, msg.component_id,
                         msg.fields_json))

    def _attach_new_systems(self, now: float) -> None:
        """Subscribe to every system MAVSDK has heard (cheap unless the count changed)."""
        m = self._mavsdk
        if m is None or now - self._last_attach < ATTACH_PERIOD_S:
            return
        self._last_attach = now
        count = m.system_count()
        if count == self._system_count:
            return
        for system in m.get_systems():
            sysid = system.get_system_id()
            if sysid in self._systems or sysid == 0:
                system.destroy()  # get_systems() hands out a new handle each time
                continue
            direct = MavlinkDirect(system)
            names = ("",) if self.messages is None else self.messages
            handles = [direct.subscribe_message(n, self._on_message) for n in names]
            self._systems[sysid] = _Attached(system, direct, handles)
            log.debug("MAVSDK: listening to system %d", sysid)
        self._system_count = count

    def recv(self, timeout_s: float) -> list[Received]:
        if self._mavsdk is None:
            raise OSError("connection not open")
        deadline = time.monotonic() + max(0.0, timeout_s)
        self._attach_new_systems(time.monotonic())
        out: list[Received] = []
        item = None
        while item is None:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return out
                # wait in slices while no system is attached yet (nothing can arrive)
                wait = remaining if self._systems else min(remaining, ATTACH_PERIOD_S)
                try:
                    item = self._queue.get(timeout=wait)
                except queue.Empty:
                    self._attach_new_systems(time.monotonic())
        wall = time.time()
        while True:
            t, name, sysid, compid, fields_json = item
            try:
                msg = message_from_json(name, sysid, compid, fields_json, wall)
            except ValueError as exc:  # message_from_json raises only that
                self.bad_frames += 1
                log.debug("MAVSDK: dropped %s from %d/%d: %s", name, sysid, compid, exc)
            else:
                self.received += 1
                if name == "HEARTBEAT" and self._autopilot_sysid is None \
                        and served_autopilot(getattr(msg, "autopilot", None)) is not None:
                    self._autopilot_sysid = sysid
                out.append(Received(t, msg))
            if len(out) >= MAX_BATCH:
                break  # the rest stays queued, in order, for the next call
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        return out

    # -- sending -------------------------------------------------------------------------------
    def _target(self, fields: dict[str, Any]) -> _Attached | None:
        """The plugin set to send through: the addressed system, else the autopilot, else
        any system heard."""
        self._attach_new_systems(time.monotonic())
        for sysid in (fields.get("target_system"), self._autopilot_sysid):
            if sysid and sysid in self._systems:
                return self._systems[sysid]
        return next(iter(self._systems.values()), None)

    def send(self, name: str, **fields: Any) -> None:
        if self._mavsdk is None:
            raise OSError("connection not open")
        name = name.upper()
        body = fields_to_json(name, fields)  # validates (ValueError) even if unsendable
        att = self._target(fields)
        if att is None:
            self.unsent += 1
            log.debug("MAVSDK: no system heard yet, %s not sent", name)
            return
        try:
            if not self._via_mocap(att, name, fields):
                target_sys = int(fields.get("target_system", 0) or 0)
                target_comp = int(fields.get("target_component", 0) or 0)
                att.direct.send_message(MavlinkMessage(name, self._src[0], self._src[1],
                                                       target_sys, target_comp, body))
            self.sent += 1
        except (mavsdk.MavsdkError, RuntimeError, OSError) as exc:
            self.send_errors += 1
            log.debug("MAVSDK: send %s failed: %s", name, exc)

    def _mocap(self, att: _Attached) -> Any:
        if att.mocap is None:
            att.mocap = Mocap(att.system)
        return att.mocap

    def _via_mocap(self, att: _Attached, name: str, f: dict[str, Any]) -> bool:
        """ODOMETRY / VISION_POSITION_ESTIMATE through the Mocap plugin, when Mocap
        reproduces the fields exactly (else False: MavlinkDirect sends them)."""
        if name == "ODOMETRY":
            odo = mocap_odometry(f)
            if odo is None:
                return False
            self._mocap(att).set_odometry(odo)
        elif name == "VISION_POSITION_ESTIMATE":
            vpe = mocap_vision_position_estimate(f)
            if vpe is None:
                return False
            self._mocap(att).set_vision_position_estimate(vpe)
        else:
            return False
        self.sent_mocap += 1
        return True

    # -- identity ------------------------------------------------------------------------------
    def set_source(self, sysid: int, compid: int) -> None:
        new = (int(sysid), int(compid))
        if new == self._src:
            return
        self._src = new
        m, cfg = self._mavsdk, self._config
        if m is None or cfg is None:
            return  # applied at open()
        cfg.system_id, cfg.component_id = new
        fn = _set_configuration()
        if fn is None:
            log.warning("MAVSDK: cannot change our system id at run time (library lacks "
                        "mavsdk_set_configuration)")
            return
        fn(m._handle, cfg._handle)
        log.debug("MAVSDK: now sending as %d/%d", *new)


@cache
def _set_configuration() -> Any:
    """``void mavsdk_set_configuration(mavsdk_t, mavsdk_configuration_t)`` from libcmavsdk
    (exported by the C library, not wrapped by the Python binding)."""
    fn = getattr(_cmavsdk_lib, "mavsdk_set_configuration", None)
    if fn is None:  # pragma: no cover - other library builds
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = None
    return fn

