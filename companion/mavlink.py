"""The MAVLink vocabulary: message ids, enums and field units taken from pymavlink's dialect.

Everything here comes from pymavlink's generated ``ardupilotmega`` dialect (a superset of
common.xml that decodes both autopilots' messages), so a number can never be copied wrong.
Besides the names, this module holds the few facts about MAVLink that the rest of the
companion shares: the message families it reads (in order of preference), the autopilots it
serves and their names, the units of the fields, and :func:`message`, the one way to build a
message object in code (the CAN reference, the library API's JSON input, the simulator's
logs and the tests all use it).
"""

from __future__ import annotations

from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as dialect

DIALECT_NAME = "ardupilotmega"


class Message(Protocol):
    """What the companion reads of a received message: its type, who sent it, and the
    MAVLink fields as attributes in MAVLink's units (a pymavlink message object, a tlog
    record of :mod:`companion.io.tlog`, or one built by :func:`message`)."""

    def get_type(self) -> str: ...
    def get_srcSystem(self) -> int: ...  # noqa: N802 - pymavlink's names
    def get_srcComponent(self) -> int: ...  # noqa: N802
    def __getattr__(self, name: str) -> Any: ...  # the fields

# HEARTBEAT
MAV_AUTOPILOT_GENERIC: int = dialect.MAV_AUTOPILOT_GENERIC
MAV_AUTOPILOT_ARDUPILOTMEGA: int = dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_INVALID: int = dialect.MAV_AUTOPILOT_INVALID
MAV_AUTOPILOT_PX4: int = dialect.MAV_AUTOPILOT_PX4
MAV_TYPE_GENERIC: int = dialect.MAV_TYPE_GENERIC
MAV_TYPE_QUADROTOR: int = dialect.MAV_TYPE_QUADROTOR
MAV_TYPE_GCS: int = dialect.MAV_TYPE_GCS
MAV_TYPE_ONBOARD_CONTROLLER: int = dialect.MAV_TYPE_ONBOARD_CONTROLLER
MAV_MODE_FLAG_SAFETY_ARMED: int = dialect.MAV_MODE_FLAG_SAFETY_ARMED
MAV_STATE_STANDBY: int = dialect.MAV_STATE_STANDBY
MAV_STATE_ACTIVE: int = dialect.MAV_STATE_ACTIVE
MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY: int = dialect.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

# commands
MAV_CMD_SET_MESSAGE_INTERVAL: int = dialect.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_RESULT_ACCEPTED: int = dialect.MAV_RESULT_ACCEPTED
MAV_RESULT_FAILED: int = dialect.MAV_RESULT_FAILED

# STATUSTEXT
MAV_SEVERITY_CRITICAL: int = dialect.MAV_SEVERITY_CRITICAL
MAV_SEVERITY_WARNING: int = dialect.MAV_SEVERITY_WARNING
MAV_SEVERITY_NOTICE: int = dialect.MAV_SEVERITY_NOTICE
MAV_SEVERITY_INFO: int = dialect.MAV_SEVERITY_INFO

# ODOMETRY, VISION_POSITION_ESTIMATE, DISTANCE_SENSOR
MAV_FRAME_LOCAL_NED: int = dialect.MAV_FRAME_LOCAL_NED
MAV_FRAME_LOCAL_ENU: int = dialect.MAV_FRAME_LOCAL_ENU
MAV_FRAME_BODY_FRD: int = dialect.MAV_FRAME_BODY_FRD
MAV_FRAME_LOCAL_FRD: int = dialect.MAV_FRAME_LOCAL_FRD
# MOCAP_NED is deprecated in common.xml (pymavlink names it RESERVED_14); MAVSDK's Mocap
# plugin still sends it
MAV_FRAME_MOCAP_NED: int = getattr(dialect, "MAV_FRAME_MOCAP_NED", dialect.MAV_FRAME_RESERVED_14)
MAV_ESTIMATOR_TYPE_VISION: int = dialect.MAV_ESTIMATOR_TYPE_VISION
MAV_ESTIMATOR_TYPE_VIO: int = dialect.MAV_ESTIMATOR_TYPE_VIO
MAV_DISTANCE_SENSOR_UNKNOWN: int = dialect.MAV_DISTANCE_SENSOR_UNKNOWN
MAV_SENSOR_ROTATION_PITCH_270: int = dialect.MAV_SENSOR_ROTATION_PITCH_270

# GPS_RAW_INT
GPS_FIX_TYPE_3D_FIX: int = dialect.GPS_FIX_TYPE_3D_FIX

# HIGHRES_IMU fields_updated: the accelerometer bits
HIGHRES_IMU_UPDATED_ACCEL: int = (
    dialect.HIGHRES_IMU_UPDATED_XACC | dialect.HIGHRES_IMU_UPDATED_YACC
    | dialect.HIGHRES_IMU_UPDATED_ZACC)

# units of the fields (common.xml): milli-g, mrad/s, hPa, centi-degrees Celsius. 1 mg is
# standard gravity / 1000, as both autopilots scale it; local gravity is the estimator's
MG_TO_MPS2 = 9.80665e-3
MRAD_TO_RAD = 1.0e-3
HPA_TO_PA = 100.0
CDEG_TO_DEG = 0.01
MM_TO_M = 1.0e-3

# the message families the companion reads, each in order of preference
IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
BARO_TYPES = ("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")
ATTITUDE_TYPES = ("ATTITUDE", "ATTITUDE_QUATERNION")
GNSS_TYPES = ("GPS_RAW_INT",)  # the receiver's own altitude (GLOBAL_POSITION_INT is the
# autopilot's estimate, its barometer in it: not an independent measurement)
OTHER_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED")
# the IMU messages stamped with time_boot_ms (the others carry time_usec); every other
# message read is stamped with time_boot_ms, except GPS_RAW_INT (time_usec)
IMU_TIME_BOOT_MS = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
READ_TYPES = IMU_TYPES + BARO_TYPES + ATTITUDE_TYPES + GNSS_TYPES + OTHER_TYPES

# the autopilots served, by the names used in configuration and on the command line
PX4 = "px4"
ARDUPILOT = "ardupilot"
AUTOPILOTS = (PX4, ARDUPILOT)
_SERVED = {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
AUTOPILOT_CODES = {name: code for code, name in _SERVED.items()}


def served_autopilot(code: int | None) -> str | None:
    """"px4" or "ardupilot" for a HEARTBEAT's ``autopilot`` field; None for any other."""
    return _SERVED.get(code) if code is not None else None


def autopilot_label(code: int | None) -> str:
    """A HEARTBEAT's ``autopilot`` for a report: "px4", "ardupilot", "generic", "autopilot N"
    or "unknown" (no HEARTBEAT)."""
    if code is None:
        return "unknown"
    if code == MAV_AUTOPILOT_GENERIC:
        return "generic"
    return _SERVED.get(code, f"autopilot {code}")


def is_autopilot(autopilot: int, mav_type: int) -> bool:
    """A HEARTBEAT from a flight controller (not a ground station, a companion or a script)."""
    return autopilot != MAV_AUTOPILOT_INVALID and mav_type not in (
        MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER)


def msg_id(name: str) -> int:
    """The id of message ``name`` (KeyError for a message the dialect does not know)."""
    value = getattr(dialect, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if not isinstance(value, int):
        raise KeyError(f"unknown MAVLink message {name!r}")
    return value


def msg_name(msgid: int) -> str | None:
    """The name of message id ``msgid`` (None: unknown to the dialect)."""
    cls = dialect.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else None


def message_class(name: str, module: Any = dialect) -> Any:
    """pymavlink's class of message ``name`` in ``module`` (KeyError: unknown)."""
    cls = getattr(module, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        raise KeyError(f"unknown MAVLink message {name!r}")
    return cls


def message(name: str, sysid: int = 1, compid: int = 1, *, module: Any = dialect,
            **fields: Any) -> Any:
    """A pymavlink message object as if received from ``(sysid, compid)``.

    The fields given are taken as they are (nothing is packed, so a float temperature or a
    NaN stays); the others get pymavlink's zero values (0, zero arrays, an empty string).
    Fields this dialect version does not know are left out (MAVLink 1 has no extension
    fields): ``module`` may be pymavlink's MAVLink 1 dialect.
    """
    cls = message_class(name, module)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    args = []
    for f in cls.fieldnames:
        if f in fields:
            args.append(fields[f])
        elif types[f] == "char":
            args.append(b"")
        elif lengths.get(f, 0):
            args.append([0] * lengths[f])
        else:
            args.append(0)
    msg = cls(*args)
    msg._header = module.MAVLink_header(cls.id, srcSystem=sysid, srcComponent=compid)
    return msg
