"""The output gate: may this height go to the autopilot now, and as which message.

One gate for ``heightfuse run`` and the library API (:class:`companion.api.HeightFuse`):

* **The silence rule** (:meth:`OutputGate.why_silent`): nothing is sent before the
  autopilot's type is known, before the filter is initialised and converged, while the
  barometer timed out or has been rejected too long, for a non-finite estimate, or without
  a clock map to stamp it with.
* **Bridging an input pause**: when no IMU sample arrived within ``filter.imu_timeout_s``
  (a host stall, an autopilot stream hiccup) the estimate is *predicted* to now
  (:meth:`fusion.estimator.Estimator.estimate_at`: the last speed, σ growing with an
  unknown acceleration) and sent on time, for up to ``output.bridge_max_s`` and while the
  predicted σ stays under ``output.bridge_max_std_m``; the health is then the one of the
  newest sample (the pause's own time-outs are what is being bridged). Beyond either bound
  it is a real loss: silent. The first sample after the pause is sent at once. Shorter
  delays are predicted the same way: a send that finds no new sample since the last
  message, or only one older than :data:`PREDICT_AFTER_S`, sends the estimate predicted
  to the send time.
* **Each autopilot's timing rules** (:data:`MIN_INTERVAL_S`): stamps strictly increasing
  and at least EKF2's 8 ms / EKF3's 20 ms apart with a margin (a stamp that would be too
  close is moved later by less than the interval, never past now; if it cannot be, the
  message waits; an estimate older than the previous message — the backlog after a
  pause bridged with predictions — is never sent).
* **No step sent as healthy**: a change of height between two consecutive outputs beyond
  ``output.max_speed_mps`` × Δt + 3σ trips the step guard (counted; not sent). When the
  estimate had to jump (the estimator's ``height_resets``; or a step the guard held),
  the message that carries the new height has its ``reset_counter`` incremented — the
  autopilots' reset protocol (EKF2 resets its height to a sample with a changed counter,
  EKF3 records a reset time) — and :attr:`OutputGate.events` says so. **On ArduPilot the
  reset is glided instead** (``output.reset_glide_mps``, default 0.5 m/s): EKF3 resets its
  height to an external-nav sample with a new counter only when external nav is its
  horizontal position source too (``EK3_SRC1_POSXY = 6``; AP_NavEKF3_PosVelFusion.cpp), not
  with external nav as the height source alone (``EK3_SRC1_POSZ = 6``, the set-up this
  project documents), where the counter is ignored and the jump is fused as a step. So
  the output continues from the last height sent and moves to the new estimate at that
  rate, the gap still to close added to its σ (``hypot(σ, offset)``: the sample is honest
  about being off the estimate); ``reset_glide_mps = 0`` sends the step with the counter,
  as for PX4.
* **The datum**: before the first message, and again after every new epoch of the vehicle
  clock (a reboot restarts the autopilot's own height), our zero is the autopilot's own
  LOCAL_POSITION_NED height when it is fresh (``output.datum_from_autopilot``), so the
  autopilot sees no step. What is aligned is the filter's height at that instant, refined
  by every sample since (:meth:`fusion.estimator.Estimator.set_datum`): a first send in
  the filter's start transient does not leave that transient's error in the heights after.
* **Per-autopilot encoding** (:mod:`companion.output.encode`): the message configured or
  the autopilot's default, stamped with the estimate's time on the receive clock — the clock
  of our TIMESYNC replies — and never later than its IMU sample's arrival; x, y echoed from
  the autopilot's LOCAL_POSITION_NED (``output.echo_local_xy``), its attitude from ATTITUDE.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

from companion.config import OutputConfig
from companion.mavlink import ARDUPILOT, AUTOPILOTS, PX4
from companion.output.encode import (
    HEIGHT_LIMIT_M,
    OUTPUTS,
    Encoded,
    VehicleContext,
    default_output,
    encode,
)
from companion.pipeline import Pipeline
from companion.pipeline.authority import Epoch
from fusion.samples import Estimate, Health

log = logging.getLogger(__name__)

DATUM_MAX_AGE_S = 1.0  # LOCAL_POSITION_NED older than this (vehicle time) is not a datum
# the least time between two stamps: EKF2 drops an EV sample less than 8 ms after the
# previous one, EKF3 an external-nav sample less than 20 ms after (extNavIntervalMin_ms);
# with margins for the autopilots' own rounding and clock rate
MIN_INTERVAL_S = {PX4: 0.008 + 0.004, ARDUPILOT: 0.020 + 0.005}
PREDICT_AFTER_S = 0.05  # the newest sample older than this at a send: predicted to now
STEP_SIGMAS = 3.0  # the step guard's allowance in σ
COUNTER_MOD = 256  # reset_counter is a uint8


def glided(offset_m: float, closed_m: float) -> float:
    """What is left of a glide's ``offset_m`` after closing it by ``closed_m`` (≥ 0)."""
    if abs(offset_m) <= closed_m:
        return 0.0
    return offset_m - math.copysign(closed_m, offset_m)


@dataclass(slots=True)
class GateStats:
    """What the gate did (counts since start)."""

    sent: int = 0
    bridged: int = 0  # predicted to the send time (no new sample, or an input pause)
    stamp_moved: int = 0  # a stamp moved later to keep the minimum interval
    too_soon: int = 0  # held: the stamp could not be kept apart from the previous one
    behind: int = 0  # held: older than the previous message (after predictions)
    step_trips: int = 0  # held by the step guard
    resets: int = 0  # resets announced with reset_counter
    glides: int = 0  # resets glided (ArduPilot, output.reset_glide_mps)
    max_step_m: float = 0.0  # the largest |Δh| between consecutive healthy outputs


def gate_summary(stats: GateStats) -> str:
    """What the gate did, for a person (the log at the end of a run): the messages sent
    and, where any, those bridged, moved, held and the resets."""
    parts = [f"sent {stats.sent}"]
    for name, n in (("bridged", stats.bridged), ("stamps moved", stats.stamp_moved),
                    ("held too soon", stats.too_soon), ("held behind", stats.behind),
                    ("held by the step guard", stats.step_trips),
                    ("resets with reset_counter", stats.resets), ("resets glided", stats.glides)):
        if n:
            parts.append(f"{name} {n}")
    parts.append(f"largest step {stats.max_step_m:.2f} m")
    return ", ".join(parts)


@dataclass(slots=True)
class Outgoing:
    """One message the gate let out, and what it carries."""

    encoded: Encoded
    estimate: Estimate
    time_usec: int
    bridged: bool
    reset: bool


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
        self.reset_counter = 0
        self.stats = GateStats()
        self.events: list[str] = []  # what to tell the autopilot (STATUSTEXT), oldest first
        self._last: tuple[float, float, float] | None = None  # stamp (s), height, σ sent
        self._last_src_t: float | None = None  # the newest sample behind the last message
        self._health_memo: tuple[tuple[float, float], Health] | None = None
        self._resets_seen: int | None = None  # the estimator's height_resets announced
        self._reset_pending = False  # the next message must carry a new reset_counter
        self.glide_m = 0.0  # sent − estimated height still to close (a glided reset)
        self._glide_t = 0.0  # the stamp the glide was last advanced to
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
        self._last = None  # ... and its EKF with it: no previous output, no counter to keep
        self._last_src_t = None
        self._reset_pending = False
        self.glide_m = 0.0

    @property
    def min_interval_s(self) -> float:
        """The least time between two stamps for this autopilot (:data:`MIN_INTERVAL_S`)."""
        return MIN_INTERVAL_S.get(self.autopilot or PX4, max(MIN_INTERVAL_S.values()))

    def pause_s(self, now: float) -> float:
        """How long no IMU sample has arrived (receive clock); inf before the first."""
        return math.inf if self.last_imu_rx is None else now - self.last_imu_rx

    def bridging(self, now: float) -> bool:
        """An input pause is being bridged with predictions at ``now``: no IMU sample for
        ``filter.imu_timeout_s`` of the receive clock, or of the vehicle clock (``now``
        mapped onto it; a backlog delivered at once is still a pause until it is read)."""
        if self.pause_s(now) > self.imu_timeout_s:
            return True
        return bool(self._health_at_receive(now) & Health.IMU_TIMEOUT)

    def _health_at_receive(self, now: float) -> Health:
        """The pipeline's health at ``now``, computed once per (now, newest sample): one
        send asks several times."""
        key = (now, self.pipeline.est.t)
        if self._health_memo is None or self._health_memo[0] != key:
            self._health_memo = (key, self.pipeline.health_at_receive(now))
        return self._health_memo[1]

    def predicting(self, now: float) -> bool:
        """The estimate for ``now`` must be predicted: bridging, or no new IMU sample since
        the last message, or the newest one more than :data:`PREDICT_AFTER_S` old."""
        if self.bridging(now):
            return True
        if self._last_src_t is not None and self.pipeline.est.t <= self._last_src_t:
            return True
        return self.horizon(now) > PREDICT_AFTER_S

    def horizon(self, now: float) -> float:
        """How far (vehicle s) the newest estimate must be predicted to be valid at ``now``:
        ``now`` mapped onto the vehicle clock, else the receive-clock pause."""
        pipe = self.pipeline
        v = pipe.clock.to_vehicle(now)
        ahead = v - pipe.est.t if v is not None else self.pause_s(now)
        return max(ahead, 0.0) if math.isfinite(ahead) else 0.0

    def predicted(self, now: float) -> Estimate:
        """The estimate for ``now`` (receive clock): the newest one, or predicted through
        an input pause (:meth:`horizon`)."""
        est = self.pipeline.est
        if not self.predicting(now):
            return est.estimate()
        return est.estimate_at(est.t + self.horizon(now))

    # ------------------------------------------------------------------ the silence rule
    def why_silent(self, now: float) -> str | None:
        """None when the estimate may go to the autopilot at ``now`` (receive clock), else
        why not (see the module docstring)."""
        if self.output_type is None:
            return "autopilot type unknown (no HEARTBEAT yet)"
        pause = self.pause_s(now)
        if not math.isfinite(pause):
            return "no IMU data"
        bridging = self.bridging(now)
        pipe = self.pipeline
        if bridging:
            pause = max(pause, self.horizon(now))
            if pause > self.config.bridge_max_s:
                return f"no IMU data for {pause:.1f} s"
        # bridging: the health of the newest sample (the pause's time-outs are bridged)
        h = pipe.est.health & ~Health.IMU_TIMEOUT if bridging else self._health_at_receive(now)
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
        if bridging:
            sigma = self.predicted(now).height_std_m
            if not sigma <= self.config.bridge_max_std_m:
                return f"no IMU for {pause:.1f} s (sigma {sigma:.2f} m)"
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
                and abs(est.t - peer[0]) <= DATUM_MAX_AGE_S:
            if not abs(peer[1]) <= HEIGHT_LIMIT_M:  # our zero kept: no height sent from there
                log.warning("autopilot height %r m is no datum: our own zero kept", peer[1])
                return None
            est.set_datum(peer[1])
            log.info("datum from autopilot: %.2f m", peer[1])
            return peer[1]
        return None

    def natural_stamp(self, now: float) -> float | None:
        """The time (receive clock, s) the estimate for ``now`` is valid for: the newest
        IMU sample's time mapped through the clock, never after its arrival; through a
        pause, the predicted time mapped so (never after now)."""
        t_rx = self.pipeline.clock.to_receive(self.pipeline.est.t)
        if t_rx is None or self.last_imu_rx is None:
            return None
        stamp = min(t_rx, self.last_imu_rx)
        if self.predicting(now):
            ahead = self.pipeline.clock.to_receive(self.pipeline.est.t + self.horizon(now))
            stamp = min(ahead if ahead is not None else stamp + self.pause_s(now), now)
        return stamp

    def next(self, now: float, time_usec: int | None = None) -> Outgoing | str:
        """The message to send at ``now`` (receive clock), or why none is sent (the
        silence rule, then the timing rules and the step guard; see the module
        docstring). Call it at the output rate. ``time_usec``: the time the estimate is
        valid for on the clock of the TIMESYNC replies, when the caller keeps that clock
        (the library API); default: the newest IMU sample's arrival."""
        reason = self.why_silent(now)
        if reason is not None:
            return reason
        self.take_datum()
        stamp = self.natural_stamp(now) if time_usec is None else time_usec * 1e-6
        if stamp is None:
            return "no clock map yet"
        gap = self.min_interval_s
        if self._last is not None and stamp < self._last[0] + gap:
            if stamp <= self._last[0]:  # older than what was sent (a prediction): wait
                self.stats.behind += 1
                return "too soon: older than the message before"
            moved = self._last[0] + gap  # mislabelled by less than the interval
            if moved > now:  # it cannot be apart yet without a stamp in the future
                self.stats.too_soon += 1
                return "too soon after the previous message"
            self.stats.stamp_moved += 1
            stamp = moved
        bridged = self.predicting(now)
        e = self.predicted(now)
        est = self.pipeline.est
        if self._resets_seen is None:
            self._resets_seen = est.height_resets
        elif est.height_resets != self._resets_seen:
            self._resets_seen = est.height_resets
            self._reset_pending = True  # announced with the next message that goes out
            self.events.append(f"height reset {est.last_reset_m:+.2f} m")
        reset = self._reset_pending
        glide, glide_t, glide_rate = self.glide_m, self._glide_t, self.config.reset_glide_mps
        last = self._last
        glide_start = (reset and last is not None and self.autopilot == ARDUPILOT
                       and glide_rate > 0.0)
        if glide_start and last is not None:
            glide, glide_t = last[1] - e.height_m, last[0]  # from the height sent
            reset = False
        if glide:
            glide = glided(glide, glide_rate * max(stamp - glide_t, 0.0))
            e = replace(e, height_m=e.height_m + glide,
                        height_std_m=math.hypot(e.height_std_m, glide))
        if self._last is not None and not reset:
            dt = stamp - self._last[0]
            step = abs(e.height_m - self._last[1])
            allowed = self.config.max_speed_mps * dt \
                + STEP_SIGMAS * max(e.height_std_m, self._last[2])
            if step > allowed:
                self.stats.step_trips += 1
                if not self._reset_pending:
                    self.events.append(f"height step {step:.1f} m held")
                self._reset_pending = True
                return f"step guard: {step:.2f} m in {dt:.2f} s"
            self.stats.max_step_m = max(self.stats.max_step_m, step)
        enc = self.encode(int(stamp * 1e6), e)  # raises EncodeError: nothing is recorded
        if glide_start:  # glided: nothing for the counter to say
            self._reset_pending = False
            self.stats.glides += 1
            log.info("height reset glided at %.2f m/s from %+.2f m", glide_rate, -glide)
        self.glide_m, self._glide_t = glide, stamp
        if reset:
            self.reset_counter = (self.reset_counter + 1) % COUNTER_MOD
            self.stats.resets += 1
            self._reset_pending = False
            log.info("reset_counter %d: height %.2f m", self.reset_counter, e.height_m)
        if "reset_counter" in enc.fields:
            enc.fields["reset_counter"] = self.reset_counter
        self._last = (stamp, e.height_m, e.height_std_m)
        self._last_src_t = est.t
        self.stats.sent += 1
        self.stats.bridged += bridged
        return Outgoing(enc, e, int(stamp * 1e6), bridged, reset)

    def encode(self, time_usec: int | None = None, estimate: Estimate | None = None
               ) -> Encoded:
        """The message for the newest estimate (the datum taken first): ``time_usec`` the
        time it is valid for on the clock of the TIMESYNC replies, by default the newest
        IMU sample's time on the receive clock. Call it only when :meth:`why_silent` said
        None; raises :class:`~companion.output.encode.EncodeError` for an estimate that
        cannot be encoded safely."""
        self.take_datum()
        pipe = self.pipeline
        e = pipe.est.estimate() if estimate is None else estimate
        if time_usec is None:
            t_rx = pipe.clock.to_receive(e.t)
            assert t_rx is not None and self.last_imu_rx is not None
            # never after its arrival (a prediction: after the newest sample's, by as much)
            ahead = max(e.t - pipe.est.t, 0.0)
            time_usec = int(min(t_rx, self.last_imu_rx + ahead) * 1e6)
        ap, out = self.autopilot, self.output_type
        assert ap is not None and out is not None
        oc = self.config
        xy = pipe.vehicle_xy if (pipe.vehicle_xy and oc.echo_local_xy) else (0.0, 0.0)
        ctx = VehicleContext(x=xy[0], y=xy[1], attitude=pipe.vehicle_attitude)
        enc = encode(e, ap, out, int(time_usec), ctx, quality=oc.quality,
                     distance_min_cm=oc.distance_min_cm, distance_max_cm=oc.distance_max_cm)
        if "reset_counter" in enc.fields:
            enc.fields["reset_counter"] = self.reset_counter
        return enc
