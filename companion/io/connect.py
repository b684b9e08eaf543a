"""The one factory that opens a transport for a connection string (``make_backend``)."""

from __future__ import annotations

from companion.errors import ConfigError
from companion.io.pymavlink_transport import PymavlinkBackend
from companion.io.signing import SigningState
from companion.io.transport import Backend
from companion.io.udp_transport import DatagramBackend, is_udp_url
from companion.mavlink import MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

BACKENDS = ("pymavlink", "mavsdk")


def is_can_url(url: str | None) -> bool:
    """``can:INTERFACE:CHANNEL[:NODEID]``: a DroneCAN reference barometer, not MAVLink."""
    return bool(url) and str(url).strip().lower().startswith("can:")


def make_backend(name: str, url: str, sysid: int = 1,
                 compid: int = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, *,
                 decoder: str = "fast", signing: SigningState | None = None) -> Backend:
    """The transport for ``url``, sending as ``(sysid, compid)``: ``can:INTERFACE:CHANNEL
    [:NODEID]`` is a DroneCAN reference barometer (receive only, the ``can`` extra);
    otherwise the backend named, "pymavlink" or "mavsdk" (the ``mavsdk`` extra). With
    "pymavlink", a UDP URL is the datagram transport (pinned peers, ``decoder`` "fast" — the
    project's parser — or "pymavlink"), any other URL pymavlink's connection. ``signing``:
    sign what is sent and refuse what is not signed with the key (not with MAVSDK)."""
    if is_can_url(url):
        try:  # an optional extra
            from companion.io.can_reference import CanReferenceBackend
        except ImportError as exc:
            raise ConfigError(f"a CAN reference needs the 'can' extra: {exc}") from exc
        return CanReferenceBackend(url, sysid, compid)
    if name == "pymavlink":
        if is_udp_url(url):
            return DatagramBackend(url, sysid, compid, decoder=decoder, signing=signing)
        return PymavlinkBackend(url, sysid, compid, signing=signing)
    if signing is not None:
        raise ConfigError("MAVLink signing needs the pymavlink backend")
    if name == "mavsdk":
        try:  # an optional extra
            from companion.io.mavsdk_transport import MavsdkBackend
        except ImportError as exc:
            raise ConfigError(f"the mavsdk backend is not available: {exc}") from exc
        return MavsdkBackend(url, source_system=sysid, source_component=compid)
    raise ConfigError(f"unknown backend {name!r} (one of {', '.join(BACKENDS)})")
