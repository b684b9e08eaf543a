"""The output gate: may this height go to the autopilot now, and as which message.

One gate for ``heightfuse run`` and the library API (:class:`companion.api.HeightFuse`):

* **The silence rule** (:meth:`OutputGate.why_silent`): nothing is sent before the
  autopilot's type is known, when no IMU sample arrived within ``filter.imu_timeout_s``,
  before the filter is initialised and converged, while the IMU or the barometer timed out
  or the barometer has been rejected too long, for a non-finite estimate, or without a
  clock map to stamp it with.
* **The datum**: before the first message, and again after every new epoch of the vehicle
  clock (a reboot restarts the autopilot's own height), our zero is the autopilot's own
  LOCAL_POSITION_NED height when it is fresh (``output.datum_from_autopilot``), so the
  autopilot sees no step.
* **Per-autopilot encoding** (:mod:`companion.output.encode`): the message configured or
  the autopilot's default, stamped with the estimate's time on the receive clock — the clock
  of our TIMESYNC replies — and never later than its IMU sample's arrival; x, y echoed from
  the autopilot's LOCAL_POSITION_NED (``output.echo_local_xy``), its attitude from ATTITUDE.
"""

from __future__ import annotations

import logging
import math

from companion.config import OutputConfig
from companion.mavlink import AUTOPILOTS
from companion.output.encode import OUTPUTS, Encoded, VehicleContext, default_output, encode
from companion.pipeline import Pipeline
from companion.pipeline.authority import Epoch
from fusion.samples import Health

log = logging.getLogger(__name__)

DATUM_MAX_AGE_S = 1.0  # LOCAL_POSITION_NED older than this (vehicle time) is not a datum


class OutputGate:
    """The gate between one pipeline's estimator and an autopilot (see the module docstring).

    ``autopilot`` ("px4" / "ardupilot") and ``output`` ("odometry" / "vision" / "distance")
    override the configuration; otherwise the vehicle's HEARTBEAT decides. Call
    :meth:`imu_used` with the arrival time of every IMU sample the pipeline used.
    """

    def __init__(self, pipeline: Pipeline, config: OutputConfig, *,
                 autopilot: str | None = None, output: str | None = None) -> None:
        if autopilot is not None and autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {AUTOPILOTS}, not {autopilot!r}")
        if output is not None and output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, not {output!r}")
        self.pipeline = pipeline
        self.config = config
        self._autopilot = autopilot or (config.autopilot if config.autopilot in AUTOPILOTS
                                        else None)
        self._output = output or (config.message if config.message in OUTPUTS else None)
        self.imu_timeout_s = pipeline.config.filter.imu_timeout_s
        self.last_imu_rx: float | None = None  # arrival of the newest IMU sample used
        self.datum_set = False
        pipeline.clock.listeners.append(self._on_epoch)

    # ------------------------------------------------------------------ what and to whom
    @property
    def autopilot(self) -> str | None:
        """"px4" / "ardupilot": as configured, else from the vehicle's HEARTBEAT."""
        return self._autopilot or self.pipeline.identity.autopilot_name

    @property
    def output_type(self) -> str | None:
        """"odometry" / "vision" / "distance": as configured, else the autopilot's default."""
        if self._output is not None:
            return self._output
        ap = self.autopilot
        return default_output(ap) if ap else None

    def imu_used(self, recv_t: float) -> None:
        """The pipeline used an IMU sample that arrived at ``recv_t`` (receive clock)."""
        self.last_imu_rx = recv_t

    def _on_epoch(self, epoch: Epoch) -> None:
        self.datum_set = False  # the autopilot's height restarted: take it again

    # ------------------------------------------------------------------ the silence rule
    def why_silent(self, now: float) -> str | None:
        """None when the estimate may go to the autopilot at ``now`` (receive clock), else
        why not (see the module docstring)."""
        if self.output_type is None:
            return "autopilot type unknown (no HEARTBEAT yet)"
        if self.last_imu_rx is None or now - self.last_imu_rx > self.imu_timeout_s:
            return "no IMU data"
        pipe = self.pipeline
        h = pipe.health_at_receive(now)
        if not h & Health.INITIALISED:
            return "not initialised (no barometer yet)"
        for flag, text in ((Health.IMU_TIMEOUT, "IMU timeout"),
                           (Health.BARO_TIMEOUT, "barometer timeout"),
                           (Health.BARO_REJECTED_TOO_LONG, "barometer rejected too long")):
            if h & flag:
                return text
        est = pipe.est
        if not h & Health.CONVERGED:
            return f"not converged (sigma {est.height_std:.2f} m)"
        if not (math.isfinite(est.height) and math.isfinite(est.height_std)):
            return "estimate not finite"
        if pipe.clock.to_receive(est.t) is None:
            return "no clock map yet"
        return None

    # ------------------------------------------------------------------ the message
    def take_datum(self) -> float | None:
        """Before the first message after start or a reboot: our zero becomes the
        autopilot's own height when it has a fresh one. Returns the datum taken (None when
        none was taken, or it was already done)."""
        if self.datum_set:
            return None
        self.datum_set = True
        est = self.pipeline.est
        peer = self.pipeline.peer
        if self.config.datum_from_autopilot and peer is not None \
                and abs(est.t - peer[0]) <= DATUM_MAX_AGE_S and math.isfinite(peer[1]):
            est.set_datum(peer[1])
            log.info("datum from autopilot: %.2f m", peer[1])
            return peer[1]
        return None

    def encode(self, time_usec: int | None = None) -> Encoded:
        """The message for the newest estimate (the datum taken first): ``time_usec`` the
        time it is valid for on the clock of the TIMESYNC replies, by default the newest
        IMU sample's time on the receive clock. Call it only when :meth:`why_silent` said
        None; raises :class:`~companion.output.encode.EncodeError` for an estimate that
        cannot be encoded safely."""
        self.take_datum()
        pipe = self.pipeline
        e = pipe.est.estimate()
        if time_usec is None:
            t_rx = pipe.clock.to_receive(e.t)
            assert t_rx is not None and self.last_imu_rx is not None
            time_usec = int(min(t_rx, self.last_imu_rx) * 1e6)  # never after its arrival
        ap, out = self.autopilot, self.output_type
        assert ap is not None and out is not None
        oc = self.config
        xy = pipe.vehicle_xy if (pipe.vehicle_xy and oc.echo_local_xy) else (0.0, 0.0)
        ctx = VehicleContext(x=xy[0], y=xy[1], attitude=pipe.vehicle_attitude)
        return encode(e, ap, out, int(time_usec), ctx, quality=oc.quality,
                      distance_min_cm=oc.distance_min_cm, distance_max_cm=oc.distance_max_cm)
