"""``heightfuse run``: the live companion, a thin composition of link, pipeline and gate.

``heightfuse run --connect URL [--reference URL] [--output odometry|vision|distance]
[--rate HZ] [--config FILE] [--backend pymavlink|mavsdk] [--duration S]``

One loop, one thread: receive (:func:`companion.io.connect.make_backend`) →
:class:`companion.link.Link` (who is who, streams, TIMESYNC, reboots, unexpected systems)
→ :class:`companion.pipeline.Pipeline` (the same code replay runs: decoding, stream
selection, the vehicle clock, the estimator) → at ``--rate``, right after an IMU sample has
been used (the estimate is then propagated to the newest IMU sample), the output gate
(:class:`companion.output.gate.OutputGate`: the silence rule, the datum, per-autopilot
encoding) lets the estimate out and it is sent.

Never mislead the autopilot:

* nothing is sent while the gate says why not (not converged, time-outs, no clock map, a
  step held) or the link is down; each change between sending and silence is said in
  STATUSTEXT (so are initialisation, reference lost/regained, barometer faults, height
  resets, low rates, reboots);
* an input pause is bridged, not a silence: at the output rate the gate's prediction goes
  out (σ growing) until its bounds, and sending resumes on the first sample after it — no
  hold-off; only a real loss silences it;
* the schedule never sends two messages back to back after a late turn (the next one is
  at least half a period later), and the gate keeps each autopilot's minimum interval
  between stamps;
* no NaN: the encoder refuses non-finite values; x, y are always finite;
* never stale: every message carries a new IMU sample's estimate, stamped with that
  sample's time on the clock of our TIMESYNC replies and never later than its arrival;
* never step: the gate takes the datum from the autopilot's own height before the first
  message and after a reboot; never while sending.
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from types import FrameType
from typing import Any, TextIO

from companion.apps.argtypes import positive_float
from companion.config import AppConfig, LinkConfig, load_config
from companion.errors import ConfigError, UsageError
from companion.io.connect import BACKENDS, is_can_url, make_backend
from companion.io.signing import signing_state
from companion.io.transport import Arrival, Backend
from companion.io.udp_transport import DECODERS, is_udp_url, parse_udp_url
from companion.link import Link
from companion.link.reference import ReferenceLink
from companion.link.streams import RateMeter
from companion.mavlink import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_NOTICE,
    MAV_SEVERITY_WARNING,
)
from companion.output.encode import OUTPUTS, EncodeError
from companion.output.gate import OutputGate, gate_summary
from companion.pipeline import Pipeline
from companion.pipeline.authority import Identity, RoleLimits
from fusion.samples import Health

log = logging.getLogger(__name__)

BRIDGE_LATE_FRACTION = 0.5  # no new IMU sample this far past a due send: predict instead
POLL_PERIOD_S = 0.02  # link housekeeping (heartbeat, requests, time-outs) at 50 Hz
HEALTH_CHECK_PERIOD_S = 0.05  # while sending, health is re-checked this often without IMU
TURN_BUDGET_S = 0.015  # messages handled per turn for this long at most (a flood is dropped)
HOLD_LEAD_S = 0.001  # batched receive: wake this long before a send is due ...
MAX_HOLD_S = HEALTH_CHECK_PERIOD_S  # ... sleeping this long at most ...
HOLD_MAX_BATCH = 256  # ... and not after a turn this full (a flood: read as it comes)


class Companion:
    """The live companion. ``open()``, then ``run()`` (or ``step()`` in your own loop),
    then ``close()``."""

    def __init__(
        self,
        cfg: AppConfig,
        backend_name: str = "pymavlink",
        status_stream: TextIO | None = sys.stderr,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.backend_name = backend_name
        self.clock = clock
        self.status_stream = status_stream
        lc = cfg.link
        self.backend = make_backend(backend_name, lc.connect, lc.source_system or 1,
                                    lc.source_component, decoder=lc.decoder,
                                    signing=signing_state(lc.signing_key_file,
                                                          lc.signing_link_id,
                                                          lc.signing_timestamp_file))
        self.ref_backend: Backend | None = None
        if lc.reference:
            check_separate_links(lc.connect, lc.reference)
            self.ref_backend = make_backend(
                backend_name, lc.reference, lc.source_system or 1, lc.source_component,
                decoder=lc.decoder,
                signing=None if is_can_url(lc.reference) else signing_state(
                    lc.signing_key_file, (lc.signing_link_id + 1) % 256,
                    lc.signing_timestamp_file))
        self.pipeline = Pipeline(cfg.estimator, identity=Identity(
            lc.vehicle_sysid, lc.reference_sysid, cfg.estimator.reference.enabled,
            vehicle_from_heartbeat=True, limits=RoleLimits(vehicle_timeout_s=lc.link_timeout_s)))
        self.link = Link(self.backend, lc, clock=clock, identity=self.pipeline.identity,
                         vehicle_clock=self.pipeline.clock)
        self.ref_link = (ReferenceLink(self.ref_backend, lc, self.pipeline.identity, clock)
                         if self.ref_backend is not None else None)
        self.gate = OutputGate(self.pipeline, cfg.output)
        self.out_rates = RateMeter()
        self.sent = 0
        self.refused = 0  # estimates the encoder refused (never sent)
        self.clamped = 0
        self.overload_dropped = 0  # messages dropped: more arrived than one turn may handle
        self.latencies: list[float] = []  # IMU arrival → sent, s (kept when record_latency)
        self.holds = 0  # turns that slept before reading (batched receive)
        self._full_turn = False
        self.record_latency = False
        self.sending = False
        self.reason = "starting"
        self._stop = False
        self._next_out = -math.inf
        self._last_status = -math.inf
        self._baro_fault = False
        self._last_check = -math.inf
        self._last_poll = -math.inf
        self._initialised = False
        self._ref_state: str | None = None
        self._last_ref_rx = -math.inf
        self.statustexts: list[str] = []  # everything said (for tests and the demo)
        self.last_sent: dict[str, Any] | None = None

    # -- setup -------------------------------------------------------------------------------
    @property
    def _may_hold(self) -> bool:
        backends = (self.backend, self.ref_backend) if self.ref_backend else (self.backend,)
        return (self.cfg.link.batch_receive and self.clock is time.monotonic
                and all(b.stamps_arrivals for b in backends))

    def open(self) -> None:
        self.backend.open()
        if self.ref_backend is not None:
            self.ref_backend.open()

    def close(self) -> None:
        counters = self.backend.link_counters()
        if counters:
            log.info("link: %s", ", ".join(f"{k} {v}" for k, v in counters.items()))
        log.info("output: %s", gate_summary(self.gate.stats))
        self.backend.close()
        if self.ref_backend is not None:
            self.ref_backend.close()

    def local_port(self) -> int | None:
        """The UDP port we listen on (``udpin:...:0`` picks a free one)."""
        return self.backend.local_port()

    def stop(self) -> None:
        self._stop = True

    @property
    def autopilot(self) -> str | None:
        return self.gate.autopilot

    @property
    def output(self) -> str | None:
        return self.gate.output_type

    # -- the loop ----------------------------------------------------------------------------
    def run(self, duration: float | None = None, stop: Callable[[], bool] | None = None) -> int:
        """Until ``duration`` s have passed, ``stop()`` says so, or :meth:`stop` is called."""
        t_end = self.clock() + duration if duration is not None else math.inf
        gc.collect()
        gc.freeze()  # start-up objects (numpy, pymavlink's dialect) out of the GC's way
        while not self._stop and self.clock() < t_end:
            if stop is not None and stop():
                break
            self.step(0.01)
        self.say("stopping", MAV_SEVERITY_NOTICE)
        self.link.texts.send_due(self.clock(), self.link.connected, everything=True)
        return 0

    def hold_s(self, now: float) -> float:
        """How long the loop may sleep before it reads, without waking per datagram.

        Only where every link stamps arrivals as they come (the kernel's stamps, see
        :mod:`companion.io.arrival_stamps`): what waits in the socket keeps its arrival
        time. The loop then wakes :data:`HOLD_LEAD_S` before the next send is due, reads
        everything that came meanwhile in one batch, and waits per datagram from there to
        the first IMU sample that may go out — so what is sent is as fresh as before,
        with ~2 wake-ups per output period instead of one per datagram.

        The autopilot's TIMESYNC requests must be answered at once (PX4 uses round trips
        under 10 ms only): the loop is awake from shortly before the next one is due until
        it comes, or is late enough to be given up
        (:meth:`companion.link.timesync.RequestCadence.awake_from`), and does not hold at
        all while requests come at no steady rate.

        Never before the IMU flows (the first height), after a turn of
        :data:`HOLD_MAX_BATCH` messages (a flood is read as it comes), on an injected
        clock, or with ``[link] batch_receive = false``. 0: do not hold."""
        if (not self._may_hold or self._full_turn or self.gate.last_imu_rx is None
                or not math.isfinite(self._next_out)):
            return 0.0
        wake = self._next_out - HOLD_LEAD_S
        request = self.link.timesync.request_awake_from(now)
        if request is not None:
            wake = min(wake, request)
        return max(0.0, min(wake - now, MAX_HOLD_S))

    def step(self, timeout_s: float = 0.01) -> None:
        """One turn: receive what is there (waiting up to ``timeout_s``; after a sleep of
        :meth:`hold_s` when the links allow it), feed it, send."""
        hold = self.hold_s(self.clock())
        if hold > 0.0:
            self.holds += 1
            time.sleep(hold)
            timeout_s = 0.0
        try:
            batch = self.backend.recv(timeout_s)
        except OSError as exc:
            log.warning("receive failed: %s", exc)
            time.sleep(min(timeout_s, 0.05))
            batch = []
        self._full_turn = len(batch) >= HOLD_MAX_BATCH
        deadline = self.clock() + TURN_BUDGET_S
        for i, rx in enumerate(batch):
            if i & 63 == 63 and self.clock() > deadline:
                self.overload_dropped += len(batch) - i  # bounded work per turn
                break
            self._on_rx(rx)
        if self.ref_backend is not None:
            try:
                for rx in self.ref_backend.recv(0.0):
                    self._on_reference_link(rx)
            except OSError as exc:
                log.debug("reference receive failed: %s", exc)
        now = self.clock()
        if now - self._last_poll >= POLL_PERIOD_S or self.link.events:
            self._last_poll = now
            self.link.poll(now)
            for kind, text in self.link.pop_events():
                self._on_link_event(kind, text)
            for _, text in self.pipeline.identity.pop_events():
                self.say(text, MAV_SEVERITY_WARNING)
            if self.ref_link is not None:
                self.ref_link.poll(now)
                for _, text in self.ref_link.pop_events():
                    self.say(text, MAV_SEVERITY_WARNING)
        self._maybe_send(now)
        if self.sending and now - self._last_check >= HEALTH_CHECK_PERIOD_S:
            # nothing arrives (link lost, IMU gone): notice it without waiting for data
            self._last_check = now
            reason = self.why_silent(now)
            if reason is not None:
                self._set_silent(reason)
        if now - self._last_status >= self.cfg.output.status_period_s:
            self._last_status = now
            self._status_line(now)

    def _on_rx(self, rx: Arrival) -> None:
        role = self.link.handle(rx)
        if role is None:
            return
        if role == "reference":
            self._last_ref_rx = rx.t
        if self.pipeline.feed(rx.t, rx.msg):
            self.gate.imu_used(rx.t)
            if rx.t >= self._next_out:  # it arrived when a send was due: it may go
                self._maybe_send(self.clock(), fresh=True)

    def _on_reference_link(self, rx: Arrival) -> None:
        ref = self.ref_link
        if ref is not None and ref.handle(rx):
            self._last_ref_rx = rx.t
            self.pipeline.feed_reference_link(rx.t, rx.msg,
                                              ref.describe() if ref.can else None)

    def _on_link_event(self, kind: str, text: str) -> None:
        if kind == "reboot":  # the output gate takes the datum again
            self.say(text, MAV_SEVERITY_WARNING)
        elif kind in ("lost",):
            self._set_silent("autopilot link lost")
        elif kind in ("regained", "rates", "ack"):
            self.say(text, MAV_SEVERITY_WARNING if kind != "regained" else MAV_SEVERITY_NOTICE)
        elif kind == "vehicle":
            self.say(f"{text}; output {self.output}", MAV_SEVERITY_INFO)

    # -- health and output -------------------------------------------------------------------
    def health(self, now: float) -> Health:
        return self.pipeline.health_at_receive(now)

    def why_silent(self, now: float) -> str | None:
        """None when it is safe to send, else the reason: the link, then the output gate."""
        if not self.link.connected or self.link.vehicle is None:
            return "no autopilot link"
        refused = self.pipeline.identity.vehicle_refused
        if refused is not None:
            return f"vehicle refused: {refused}"
        return self.gate.why_silent(now)

    def _set_silent(self, reason: str) -> None:
        if self.sending:
            self.say(f"height off: {reason}", MAV_SEVERITY_CRITICAL)
        self.sending = False
        self.reason = reason

    def _track_health(self, now: float) -> None:
        h = self.health(now)
        if h & Health.INITIALISED and not self._initialised:
            self._initialised = True
            self.say("estimator initialised", MAV_SEVERITY_INFO)
        ref = ("active" if h & Health.REFERENCE_ACTIVE
               else "lost" if h & Health.REFERENCE_LOST else None)
        if ref != self._ref_state:
            if ref == "active":
                self.say("reference baro " + ("regained" if self._ref_state else "in use"))
            elif ref == "lost":
                self.say("reference baro lost", MAV_SEVERITY_WARNING)
            self._ref_state = ref
        fault = bool(h & Health.BARO_FAULT)
        if fault != self._baro_fault:
            self._baro_fault = fault
            if fault:
                self.say("baro fault: held, height on IMU", MAV_SEVERITY_WARNING)
            else:
                self.say("baro fault cleared", MAV_SEVERITY_NOTICE)

    def _maybe_send(self, now: float, fresh: bool = False) -> None:
        """At the output rate: right after a new IMU sample (``fresh``: called as it has
        been used), or — when none came within :data:`BRIDGE_LATE_FRACTION` of a period
        past the due time — the newest estimate, predicted when it is old (an input pause
        bridged). A sample that arrived before the due time is not sent when it is read
        after it (another message woke the loop, or a batch was read — :meth:`hold_s`): the
        next sample (one IMU period later) goes out instead, so what is sent is never a
        period old on arrival."""
        if now < self._next_out:
            return
        period = 1.0 / self.cfg.output.rate_hz if self.cfg.output.rate_hz > 0 else 0.0
        if not fresh and (self.gate.last_imu_rx is None
                          or now < self._next_out + BRIDGE_LATE_FRACTION * period):
            return
        self._track_health(now)
        # never two back to back after a late turn: the next one at least half a period on
        self._next_out = max(self._next_out + period, now + 0.5 * period) if period else now
        reason = self.why_silent(now)
        if reason is not None:
            if self.sending or reason != self.reason:
                self._set_silent(reason)
            return
        self._send_estimate(now)

    def _send_estimate(self, now: float) -> None:
        datum = self.gate.take_datum()
        if datum is not None:
            self.say(f"datum from autopilot: {datum:.2f} m")
        try:
            out = self.gate.next(now)
        except EncodeError as exc:
            self.refused += 1
            self._set_silent(str(exc))
            return
        for text in self.gate.events:
            self.say(text, MAV_SEVERITY_WARNING)
        self.gate.events.clear()
        if isinstance(out, str):
            if out.startswith("too soon"):
                self._next_out = now  # the next sample may go: the stamps were too close
                return
            if self.sending or out != self.reason:
                self._set_silent(out)
            return
        enc = out.encoded
        if enc.clamped:
            self.clamped += 1
            if self.clamped == 1:
                self.say("range clamped: height outside the rangefinder limits",
                         MAV_SEVERITY_WARNING)
        try:
            self.backend.send(enc.name, **enc.fields)
        except (OSError, ValueError) as exc:
            log.warning("send %s failed: %s", enc.name, exc)
            return
        sent_at = self.clock()
        if self.record_latency and self.gate.last_imu_rx is not None:
            self.latencies.append(sent_at - self.gate.last_imu_rx)
        e = out.estimate
        self.sent += 1
        self.out_rates.tick("out", sent_at)
        self.last_sent = {"name": enc.name, "height": e.height_m, "sigma": e.height_std_m,
                          "time_usec": out.time_usec, "bridged": out.bridged,
                          "reset_counter": self.gate.reset_counter}
        if not self.sending:
            self.sending = True
            self.reason = ""
            self.say(f"height on: {e.height_m:.2f} m sigma {e.height_std_m:.2f}")

    # -- reporting ---------------------------------------------------------------------------
    def say(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT to the autopilot (queued, paced) and the log."""
        log.info("%s", text)
        self.statustexts.append(text)
        self.link.texts.queue(text, severity)

    def status(self, now: float | None = None) -> dict[str, Any]:
        now = self.clock() if now is None else now
        est = self.pipeline.est
        r = self.link.rates
        return {
            "imu_hz": self.link.imu_rate(now),
            "att_hz": r.rate("ATTITUDE", now),
            "baro_hz": r.rate("SCALED_PRESSURE", now),
            "ref_hz": (self.ref_link.rate(now) if self.ref_link is not None
                       else r.rate("REFERENCE", now)),
            "reference": self.pipeline.identity.reference_label(),
            "out_hz": self.out_rates.rate("out", now),
            "height_m": est.height if math.isfinite(est.t) else math.nan,
            "sigma_m": est.height_std if math.isfinite(est.t) else math.nan,
            "ref_age_s": now - self._last_ref_rx,
            "sending": self.sending,
            "reason": "" if self.sending else (self.why_silent(now) or self.reason),
            "sent": self.sent,
            "autopilot": self.autopilot,
            "output": self.output,
            "refused_signing": int(self.backend.link_counters().get("refused_signing", 0)),
            "gate": asdict(self.gate.stats),
        }

    def status_text(self, now: float | None = None) -> str:
        s = self.status(now)
        ref = f"{s['ref_age_s']:.1f} s" if math.isfinite(s["ref_age_s"]) else "none"
        state = "SENDING" if s["sending"] else f"silent ({s['reason']})"
        h, sig = s["height_m"], s["sigma_m"]
        height = (f"h {h:+.2f} m sigma {sig:.2f}" if math.isfinite(h) and math.isfinite(sig)
                  else "h - (no estimate yet)")
        who = f" ({s['reference']})" if s["reference"] else ""
        refused = (f" | refused (signing) {s['refused_signing']}" if s["refused_signing"]
                   else "")
        return (f"in: imu {s['imu_hz']:.0f} Hz att {s['att_hz']:.0f} baro {s['baro_hz']:.0f} "
                f"ref {s['ref_hz']:.0f}{who} | out {s['out_hz']:.1f} Hz {s['output'] or '-'} | "
                f"{height} | ref age {ref} | {state}{refused}")

    def _status_line(self, now: float) -> None:
        if self.status_stream is not None:
            print(self.status_text(now), file=self.status_stream, flush=True)


# --------------------------------------------------------------------------------------------
def check_separate_links(connect: str, reference: str) -> None:
    """ConfigError when ``--reference`` would listen where ``--connect`` does: the same
    connection string, or two UDP listeners on one port whose addresses overlap (the
    kernel would hand each datagram to one of the two sockets, so the autopilot's traffic
    would go missing from the main link)."""
    if not (is_udp_url(connect) and is_udp_url(reference)):
        if connect.strip() == reference.strip():  # one serial port, one TCP peer
            raise ConfigError(f"link.reference {reference!r} is link.connect too: give the "
                              "reference its own connection")
        return
    m1, h1, p1 = parse_udp_url(connect)  # port 0: each socket gets a free one of its own
    m2, h2, p2 = parse_udp_url(reference)
    wild = ("0.0.0.0", "::")  # parse_udp_url gives an empty host as 0.0.0.0
    if m1 == m2 == "udpin" and p1 == p2 != 0 and (h1 == h2 or h1 in wild or h2 in wild):
        raise ConfigError(f"link.reference {reference!r} listens on the port of link.connect "
                          f"{connect!r}: give the reference its own port")


# CLI
# --------------------------------------------------------------------------------------------
def config_from_args(args: argparse.Namespace) -> AppConfig:
    overrides: dict[str, Any] = {
        "link.connect": args.connect,
        "link.reference": args.reference,
        "output.message": args.output,
        "output.rate_hz": args.rate,
        "link.signing_key_file": getattr(args, "signing_key", None),
        "link.reference_sysid": getattr(args, "reference_sysid", None),
        "link.vehicle_sysid": getattr(args, "vehicle_sysid", None),
        "link.decoder": getattr(args, "decoder", None),
    }
    cfg = load_config(args.config or [], overrides)
    if cfg.output.message not in (*OUTPUTS, "auto"):
        raise UsageError(f"output.message must be auto, {', '.join(OUTPUTS)}")
    if cfg.link.decoder not in DECODERS:
        raise UsageError(f"link.decoder must be one of {', '.join(DECODERS)}")
    return cfg


def cmd_run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    try:
        comp = Companion(cfg, backend_name=args.backend)
        comp.open()
    except (OSError, ValueError) as exc:
        hint = ("" if getattr(args, "connect", None) else
                f" (the URL is [link] connect of the configuration; give --connect URL, "
                f"e.g. {LinkConfig().connect} for PX4 SITL)")
        raise UsageError(f"{exc}{hint}") from exc

    def _stop(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: shutting down", signum)
        comp.stop()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"heightfuse run: listening on {cfg.link.connect} ({args.backend}); output "
          f"{cfg.output.message} at {cfg.output.rate_hz:g} Hz", file=sys.stderr)
    try:
        comp.run(duration=args.duration)
    finally:
        comp.close()
        for s, h in old.items():
            signal.signal(s, h)
    print(f"heightfuse run: sent {comp.sent} height messages", file=sys.stderr)
    return 0


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
               ) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "run",
        help="the live companion: height back to the autopilot",
        description="Read IMU, attitude and barometer from a PX4/ArduPilot autopilot over "
        "MAVLink, fuse a drift-free height and send it back.",
    )
    p.add_argument("--connect", default=None, metavar="URL",
                   help="pymavlink connection string (default udpin:0.0.0.0:14540; "
                        "/dev/ttyAMA0,921600; udpout:HOST:PORT; tcp:HOST:PORT)")
    p.add_argument("--reference", default=None, metavar="URL",
                   help="a separate link to the reference barometer: a MAVLink URL, or "
                        "can:INTERFACE:CHANNEL[:NODEID] for DroneCAN StaticPressure "
                        "(default: none, unless --reference-sysid names one on the main "
                        "link)")
    p.add_argument("--reference-sysid", type=int, default=None, metavar="ID",
                   help="the system on the main link whose SCALED_PRESSURE is the ground "
                        "reference (never picked automatically)")
    p.add_argument("--vehicle-sysid", type=int, default=None, metavar="ID",
                   help="the autopilot's system id (default: the first autopilot heard)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase): "
                        "sign what is sent, refuse unsigned or wrongly signed frames")
    p.add_argument("--decoder", choices=DECODERS, default=None,
                   help="UDP frame decoder (default fast, the project's own)")
    p.add_argument("--output", choices=OUTPUTS, default=None,
                   help="message to send (default per autopilot: odometry)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="output rate (default 30)")
    p.add_argument("--config", action="append", default=None, metavar="FILE",
                   help="TOML config (repeatable; later files win)")
    p.add_argument("--backend", choices=BACKENDS, default="pymavlink")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S seconds (default: run until SIGINT/SIGTERM)")
    p.set_defaults(func=cmd_run)
    return p
