"""The one factory that opens a transport for a connection string (``make_backend``)."""

from __future__ import annotations

from companion.errors import ConfigError
from companion.io.pymavlink_transport import PymavlinkBackend
from companion.io.transport import Backend
from companion.mavlink import MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

BACKENDS = ("pymavlink", "mavsdk")


def make_backend(name: str, url: str, sysid: int = 1,
                 compid: int = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY) -> Backend:
    """The transport for ``url``, sending as ``(sysid, compid)``: ``can:INTERFACE:CHANNEL
    [:NODEID]`` is a DroneCAN reference barometer (receive only, the ``can`` extra);
    otherwise the backend named, "pymavlink" or "mavsdk" (the ``mavsdk`` extra)."""
    if url.lower().startswith("can:"):
        try:  # an optional extra
            from companion.io.can_reference import CanReferenceBackend
        except ImportError as exc:
            raise ConfigError(f"a CAN reference needs the 'can' extra: {exc}") from exc
        return CanReferenceBackend(url, sysid, compid)
    if name == "pymavlink":
        return PymavlinkBackend(url, sysid, compid)
    if name == "mavsdk":
        try:  # an optional extra
            from companion.io.mavsdk_transport import MavsdkBackend
        except ImportError as exc:
            raise ConfigError(f"the mavsdk backend is not available: {exc}") from exc
        return MavsdkBackend(url, source_system=sysid, source_component=compid)
    raise ConfigError(f"unknown backend {name!r} (one of {', '.join(BACKENDS)})")
