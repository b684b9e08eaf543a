"""A small library API: the height estimator inside an application that already talks to
the autopilot (a MAVSDK or pymavlink program — "plugin" use).

You keep your connection, your threads and your own messages; hand every message you
receive to :meth:`HeightFuse.feed` with its arrival time, and read the height back::

    from companion.api import HeightFuse

    hf = HeightFuse()                        # or HeightFuse(load_config("my.toml"))
    ...
    msg = conn.recv_msg()                    # pymavlink
    est = hf.feed(msg, time.monotonic())     # an Estimate when a new IMU sample was used
    if est is not None and hf.healthy:
        print(est.height_m, est.height_std_m)
        out = hf.output()                    # fields for the autopilot (or None: silent)
        if out is not None:
            conn.mav.send(getattr(conn.mav, out.name.lower() + "_encode")(**out.fields))

With MAVSDK's MavlinkDirect plugin, feed what its subscription delivers — the
``MavlinkMessage`` itself (:meth:`HeightFuse.feed_mavsdk`) or its JSON
(:meth:`HeightFuse.feed_json`); from inside the callback, push it on a queue and feed from
your own thread (the estimator is not thread-safe; see ``examples/embed_mavsdk.py``).
Plain dicts work too (``{"message_name": "HIGHRES_IMU", ...}`` or pymavlink's
``to_dict()``, with the system/component id given).

What it runs is the companion's own pipeline (:class:`companion.pipeline.Pipeline`: source
selection, clocks, the estimator), so the height is the one ``heightfuse run`` and
``heightfuse replay`` would compute from the same messages, and :meth:`HeightFuse.output`
goes through the same output gate as ``heightfuse run`` before anything may go to an
autopilot (:class:`companion.output.gate.OutputGate`: converged, no time-outs, finite,
x/y finite, the datum taken from the autopilot's LOCAL_POSITION_NED, covariance encoded
per autopilot).

The conversions between MavlinkDirect's JSON and pymavlink message objects are
:mod:`companion.io.mavsdk_json` (the MAVSDK transport uses them, and so can a MAVSDK
program: ``fields_to_json`` checks an outgoing message before MavlinkDirect sends it).

Clocks. ``t`` is the arrival on a monotonic clock of yours (``time.monotonic()`` when
omitted). :meth:`output` stamps the message with the estimate's time on that clock, in µs:
that is only right for PX4 if your program's TIMESYNC replies use the same clock (MAVSDK's
C++ core uses ``steady_clock``, which on Linux is CLOCK_MONOTONIC, the clock of
``time.monotonic()``; ``heightfuse run`` answers with ``time.monotonic_ns()``). Otherwise
pass ``time_usec`` yourself.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from companion.config import AppConfig, check_app
from companion.io.mavsdk_json import (
    MavlinkDirectMessage,
    integer,
    message_from_fields,
    message_from_json,
)
from companion.mavlink import Message
from companion.output.encode import Encoded, EncodeError
from companion.output.gate import OutputGate
from companion.pipeline import Pipeline
from companion.pipeline.authority import Identity
from fusion.config import EstimatorConfig
from fusion.estimator import Estimator
from fusion.samples import Estimate, Health

log = logging.getLogger(__name__)


def _mavlink_id(value: object) -> int:
    """A system or component id given with a dict or JSON: an integer 0–255, else
    ValueError."""
    i = integer(value)
    if not 0 <= i <= 255:
        raise ValueError(f"id {value!r} is not a MAVLink id (an integer 0–255)")
    return i


class HeightFuse:
    """The estimator behind a message-in, estimate-out interface (see the module docstring).

    ``config``: an :class:`companion.config.AppConfig` (its ``estimator``, ``link`` ids and
    ``output`` settings are used), an :class:`fusion.config.EstimatorConfig`, or None.
    The ground reference on the link is the system named by ``reference_sysid`` (or the
    config's ``[link] reference_sysid``), never whoever sends SCALED_PRESSURE, as in
    ``heightfuse run``; ``auto_reference=True`` takes the first other system's barometer,
    as a replay of a log does.
    ``autopilot`` ("px4" / "ardupilot") and ``output`` ("odometry" / "vision" /
    "distance") override what the HEARTBEAT and the config say. ``record=True`` keeps the
    history for :meth:`smooth`.
    """

    def __init__(
        self,
        config: AppConfig | EstimatorConfig | None = None,
        *,
        autopilot: str | None = None,
        output: str | None = None,
        vehicle_sysid: int | None = None,
        reference_sysid: int | None = None,
        use_reference: bool | None = None,
        auto_reference: bool = False,
        record: bool = False,
    ) -> None:
        if isinstance(config, AppConfig):
            app = config
        else:
            app = AppConfig()
            if isinstance(config, EstimatorConfig):
                app.estimator = config
            elif config is not None:
                raise TypeError("config must be an AppConfig, an EstimatorConfig or None")
        check_app(app)  # ids and output limits MAVLink can carry (a ValueError here)
        self.config = app
        ident = Identity(
            vehicle_sysid if vehicle_sysid is not None else app.link.vehicle_sysid,
            reference_sysid if reference_sysid is not None else app.link.reference_sysid,
            app.estimator.reference.enabled if use_reference is None else use_reference,
            auto_reference=auto_reference)
        self.pipeline = Pipeline(app.estimator, identity=ident, record=record)
        self.gate = OutputGate(self.pipeline, app.output, autopilot=autopilot, output=output)
        self.messages = 0  # fed
        self.undecodable = 0  # dicts / JSON that could not be turned into a message

    # -- input ---------------------------------------------------------------------------------
    @property
    def estimator(self) -> Estimator:
        """The :class:`fusion.estimator.Estimator` (read-only use, please)."""
        return self.pipeline.est

    def feed(self, msg: Message | MavlinkDirectMessage | dict[str, Any],
             t: float | None = None, *, sysid: int | None = None,
             compid: int | None = None) -> Estimate | None:
        """One received message; returns the new estimate when it carried a new IMU sample
        that the estimator used, else None.

        ``msg``: a pymavlink message (or anything with ``get_type()``,
        ``get_srcSystem()``, ``get_srcComponent()`` and the fields as attributes), a
        MAVSDK ``MavlinkMessage``, or a dict of fields (``message_name`` or
        ``mavpackettype`` naming the message; ``sysid``/``compid`` as given, else
        ``system_id``/``component_id`` keys, else 1/1). ``t``: arrival time on your
        monotonic clock (default ``time.monotonic()``).
        """
        t = time.monotonic() if t is None else float(t)
        if isinstance(msg, dict):
            decoded = self._from_dict(msg, sysid, compid)
            if decoded is None:
                return None
            msg = decoded
        elif isinstance(msg, MavlinkDirectMessage):
            return self.feed_mavsdk(msg, t)
        self.messages += 1
        if not self.pipeline.feed(t, msg):
            return None
        self.gate.imu_used(t)
        return self.pipeline.est.estimate()

    def feed_json(self, name: str, fields_json: str, sysid: int, compid: int,
                  t: float | None = None) -> Estimate | None:
        """A message as MAVSDK's MavlinkDirect delivers it: name, JSON fields, ids."""
        try:
            if not isinstance(name, str):
                raise ValueError(f"message name {name!r} is not a string")
            msg = message_from_json(name.upper(), _mavlink_id(sysid), _mavlink_id(compid),
                                    fields_json)
        except ValueError as exc:
            self.undecodable += 1
            log.debug("undecodable %s: %s", name, exc)
            return None
        return self.feed(msg, t)

    def feed_mavsdk(self, message: MavlinkDirectMessage, t: float | None = None
                    ) -> Estimate | None:
        """A ``mavsdk.plugins.mavlink_direct.MavlinkMessage`` (as its subscription gives)."""
        return self.feed_json(message.message_name, message.fields_json, message.system_id,
                              message.component_id, t)

    def reference(self, t: float, pressure_pa: float,
                  temperature_c: float | None = None) -> bool:
        """A reference (ground) barometer reading from elsewhere (your own link, a CAN bus —
        see :class:`companion.io.can_reference.CanReference`): ``t`` its arrival on your
        clock, mapped onto the vehicle clock like the pipeline's MAVLink reference. False
        when it could not be used yet (no vehicle clock yet, invalid value)."""
        return self.pipeline.reference_at_receive(float(t), float(pressure_pa), temperature_c)

    def _from_dict(self, data: dict[str, Any], sysid: int | None,
                   compid: int | None) -> Message | None:
        name = data.get("message_name") or data.get("mavpackettype")
        if not isinstance(name, str):
            self.undecodable += 1
            return None
        fields = {k: v for k, v in data.items() if k not in ("system_id", "component_id")}
        try:
            s = _mavlink_id(sysid if sysid is not None else data.get("system_id", 1))
            c = _mavlink_id(compid if compid is not None else data.get("component_id", 1))
            return message_from_fields(name.upper(), s, c, fields)
        except ValueError as exc:
            self.undecodable += 1
            log.debug("undecodable %s: %s", name, exc)
            return None

    # -- output --------------------------------------------------------------------------------
    @property
    def estimate(self) -> Estimate | None:
        """The newest estimate (None before the filter started)."""
        est = self.pipeline.est
        return est.estimate() if math.isfinite(est.t) else None

    def health(self, now: float | None = None) -> Health:
        """Health flags as of ``now`` on your clock (time-outs included)."""
        return self.pipeline.health_at_receive(time.monotonic() if now is None else now)

    @property
    def healthy(self) -> bool:
        """Safe to send to an autopilot now (converged, no time-outs)."""
        return self.health().healthy

    @property
    def autopilot(self) -> str | None:
        """"px4" / "ardupilot": as configured, else from the vehicle's HEARTBEAT."""
        return self.gate.autopilot

    @property
    def output_type(self) -> str | None:
        return self.gate.output_type

    def why_silent(self, now: float | None = None) -> str | None:
        """None when an estimate may be sent now, else the reason (the output gate's, as in
        ``heightfuse run``)."""
        return self.gate.why_silent(time.monotonic() if now is None else now)

    def output(self, time_usec: int | None = None, now: float | None = None) -> Encoded | None:
        """The message for the autopilot (``Encoded.name`` and ``.fields`` in pymavlink's
        names and units), or None while it must stay silent (:meth:`why_silent`), too soon
        after the previous one for the autopilot, or held by the step guard — the output
        gate of ``heightfuse run``, so a reset also increments ``reset_counter``.

        ``time_usec``: the time the estimate is valid for on the clock of your TIMESYNC
        replies; default: the newest IMU sample's time on the clock of ``t`` in
        :meth:`feed`, in µs, never later than that sample's arrival."""
        now = time.monotonic() if now is None else now
        try:  # the one output gate of `heightfuse run`: timing rules, step guard, resets
            out = self.gate.next(now, time_usec)
        except EncodeError as exc:
            log.debug("not encodable: %s", exc)
            return None
        if isinstance(out, str):
            log.debug("silent: %s", out)
            return None
        return out.encoded

    def summary(self) -> dict[str, Any]:
        """Selection, counters and the estimator's statistics (plain data)."""
        s = self.pipeline.summary()
        s["api"] = {"messages": self.messages, "undecodable": self.undecodable}
        return s

    def smooth(self) -> dict[str, Any]:
        """The RTS-smoothed history (needs ``record=True``)."""
        return self.pipeline.est.smooth()
