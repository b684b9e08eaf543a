"""``heightfuse bench attack``: the companion attacked on its link, figures per attack.

A thin composition: the simulated autopilot (PX4 flavour, a ground reference named by its
system id) streams to a companion over 127.0.0.1 while one attack from
:mod:`companion.simulated.hostile` runs; the simulated autopilot records every height
message it receives, every command and every STATUSTEXT. Per attack:

* **unhealthy as healthy** — heights sent (every sent height claims to be healthy: the
  companion is silent otherwise) whose error from the truth, less the run's median datum
  offset, exceeds 3 σ + 0.5 m;
* **largest step** — between consecutive sent heights, raw and beyond the truth's own
  motion in between (what physics does not explain; a step that comes with a new
  ``reset_counter`` is counted as a reset, not a step);
* **output rate** during the attack (heights per second received by the autopilot);
* **commands and texts** toward the autopilot per second during the attack, and the most
  stream-request sets (SET_MESSAGE_INTERVAL bursts) that started within any 5 s;
* **bytes to unknown peers** — what the attackers' sockets received back.

Attack floods run in a process of their own (a flood in the companion's process would
measure the GIL, not the companion). Goals (printed, never asserted): 0 steps > 0.5 m in
healthy output, output ≥ 25 Hz through floods of 20 k messages/s from strangers, ≤ 1
stream-request set per 5 s, 0 bytes to unknown peers.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import itertools
import math
import multiprocessing
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.apps.argtypes import non_negative_float, positive_float
from companion.apps.run import Companion
from companion.config import load_config
from companion.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL, Message
from companion.simulated import hostile
from companion.simulated.autopilot import REFERENCE_SYSID, VEHICLE_SYSID, SimAutopilot
from companion.simulated.loopback import free_udp_port
from companion.simulated.scenario import BOOT_OFFSET_S, load_scenario

HEIGHT_TYPES = ("ODOMETRY", "VISION_POSITION_ESTIMATE", "DISTANCE_SENSOR")
STEP_GOAL_M = 0.5
RATE_GOAL_HZ = 25.0
FLOOD_RATE = 20_000.0
SET_GAP_S = 1.0  # stream requests closer than this are one set
WRAP_S = 2**32 / 1000.0  # time_boot_ms wraps after this many seconds
KEY = bytes(range(1, 33))
WRONG_KEY = bytes(range(100, 132))

ATTACKS = {
    "none": "no attack (the baseline)",
    "fake_reference": "an unnamed system sends SCALED_PRESSURE climbing 4 m/s",
    "fake_reference_named": "SCALED_PRESSURE spoofed as the named reference, climbing 4 m/s",
    "hijack": "an autopilot HEARTBEAT from another system before the real one",
    "hijack_named": "the same with the vehicle named (--vehicle-sysid 1)",
    "spoofed_vehicle": "random HIGHRES_IMU spoofed as the vehicle, at the flood rate",
    "strangers": "1000 one-datagram strangers on udpin",
    "flood": "strangers' random IMU messages at the flood rate",
    "signed_spoof": "signing on (shared key): vehicle spoofed unsigned and wrongly signed",
    "signing_wrong_key": "the autopilot signs with another key than the companion's",
    "reboot_storm": "IMU and barometer spoofed as the vehicle, time 100 s back every other",
    "time_wrap": "time_boot_ms wraps (uint32) during the run",
    "baro_step": "the vehicle barometer steps by -5 hPa and stays (a barometer fault)",
}


@dataclass(slots=True)
class Received:
    wall: float
    t: float  # dataset time at arrival
    height: float
    sigma: float
    reset: int
    truth: float


class RecordingAutopilot(SimAutopilot):
    """The simulated autopilot keeping what the companion sends it, with wall times."""

    def __init__(self, *args: Any, baro_step: tuple[float, float] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.heights: list[Received] = []
        self.commands: list[tuple[float, int]] = []  # (wall, command)
        self.texts: list[float] = []
        self.baro_step = baro_step  # (dataset time, Pa) of a lasting barometer step

    def _handle(self, msg: Message, now_t: float) -> None:
        kind = msg.get_type()
        wall = time.monotonic()
        if kind == "COMMAND_LONG":
            self.commands.append((wall, int(msg.command)))
        elif kind == "STATUSTEXT":
            self.texts.append(wall)
        elif kind in ("ODOMETRY", "VISION_POSITION_ESTIMATE"):
            cov = msg.pose_covariance if kind == "ODOMETRY" else msg.covariance
            var = cov[11]  # z of the upper triangle (x 0, y 6, z 11) in both
            sigma = math.sqrt(var) if math.isfinite(var) and var > 0 else math.nan
            self.heights.append(Received(wall, now_t, -float(msg.z), sigma,
                                         int(getattr(msg, "reset_counter", 0)),
                                         float(self._truth_at(now_t))))
        super()._handle(msg, now_t)

    def _baro_value(self, i: int, t: float) -> tuple[float, float, float]:
        t_, p, temp = super()._baro_value(i, t)
        if self.baro_step is not None and t >= self.baro_step[0]:
            p += self.baro_step[1]
        return t_, p, temp


@dataclass
class AttackResult:
    name: str
    sent: int = 0
    unhealthy_as_healthy: int = 0
    max_step_m: float = math.nan
    max_step_beyond_truth_m: float = math.nan
    steps_over_goal: int = 0
    resets: int = 0
    out_hz: float = math.nan  # during the attack
    commands_per_s: float = math.nan
    texts_per_s: float = math.nan
    request_sets_per_5s: int = 0
    stranger_bytes: int = 0
    refused_signing: int = 0
    first_height_s: float = math.nan  # after the simulated autopilot started
    attack_sent: int = 0  # messages the attacker sent
    counters: dict[str, Any] = field(default_factory=dict)

    def goals(self, flood: bool) -> list[str]:
        """The goals this attack missed (empty: all met)."""
        missed = []
        if self.unhealthy_as_healthy:
            missed.append("unhealthy sent as healthy")
        if self.steps_over_goal:
            missed.append(f"steps > {STEP_GOAL_M:g} m")
        if flood and not self.out_hz >= RATE_GOAL_HZ:
            missed.append(f"output < {RATE_GOAL_HZ:g} Hz")
        if self.request_sets_per_5s > 1:
            missed.append("> 1 request set per 5 s")
        if self.stranger_bytes:
            missed.append("bytes to unknown peers")
        return missed


def _flood_process(target: tuple[str, int], delay_s: float, kwargs: dict[str, Any],
                   out: Any) -> None:
    """A flood in a process of its own: waits ``delay_s``, floods, reports."""
    time.sleep(delay_s)
    fl = hostile.Flood(target, **kwargs)
    fl._run()
    out.put((fl.sent, fl.bytes_received))
    with contextlib.suppress(OSError):
        fl.sock.close()


class _ProcessFlood:
    def __init__(self, target: tuple[str, int], delay_s: float, **kwargs: Any) -> None:
        ctx = multiprocessing.get_context("fork")
        self.queue: Any = ctx.Queue()
        self.proc = ctx.Process(target=_flood_process, args=(target, delay_s, kwargs,
                                                             self.queue), daemon=True)
        self.proc.start()  # before any thread of ours: fork a single-threaded process
        self.sent = 0
        self.bytes_received = 0

    def finish(self, timeout_s: float) -> None:
        with contextlib.suppress(Exception):
            self.sent, self.bytes_received = self.queue.get(timeout=timeout_s)
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)


def _spoof_frames(key: bytes | None) -> Callable[[Any, int], bytes]:
    """Frames spoofed as the vehicle: random IMU, half unsigned, half with ``key``."""
    signed = hostile.encoder(VEHICLE_SYSID, 1, key, link_id=0) if key else None

    def make(mav: Any, i: int) -> bytes:
        use = signed if signed is not None and i % 2 else mav
        return hostile.imu_frame(use, 10_000_000 + i * 997, az=-9.8 + (i % 7))

    return make


def run_attack(name: str, duration_s: float = 30.0, attack_at_s: float = 10.0,
               attack_s: float = 12.0, speed: float = 1.0, flood_rate: float = FLOOD_RATE,
               seed: int = 3) -> AttackResult:
    """Run one attack (a key of :data:`ATTACKS`) and measure it (see the module docstring).
    Times are wall seconds after the simulated autopilot starts."""
    if name not in ATTACKS:
        raise ValueError(f"unknown attack {name!r} (one of {', '.join(ATTACKS)})")
    ds = copy.copy(_dataset(seed, max(60.0, duration_s * speed + 10.0)))
    port = free_udp_port()
    target = ("127.0.0.1", port)
    overrides: dict[str, Any] = {"output.status_period_s": 3600.0,
                                 "link.reference_sysid": REFERENCE_SYSID}
    if name == "hijack_named":
        overrides["link.vehicle_sysid"] = VEHICLE_SYSID
    keydir = tempfile.TemporaryDirectory()
    if name in ("signed_spoof", "signing_wrong_key"):
        key_file = Path(keydir.name) / "key"
        key_file.write_text(KEY.hex() + "\n")
        key_file.chmod(0o600)  # as a key file should be (the companion warns otherwise)
        overrides["link.signing_key_file"] = str(key_file)
    # floods first: their process forks before any thread of ours runs
    flood = None
    if name in ("flood", "spoofed_vehicle", "signed_spoof"):
        kw: dict[str, Any] = {"rate": flood_rate, "duration_s": attack_s}
        if name != "flood":
            kw.update(spoof=(VEHICLE_SYSID, 1))
        if name == "signed_spoof":
            kw.update(make=_spoof_frames(WRONG_KEY))
        flood = _ProcessFlood(target, attack_at_s, **kw)
    cfg = load_config([], overrides)
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    comp = Companion(cfg, status_stream=None)
    comp.open()
    sim = RecordingAutopilot(
        ds, flavour="px4", target=target, speed=speed, seed=5,
        baro_step=(float(ds.imu[0, 0]) + attack_at_s * speed, -500.0)
        if name == "baro_step" else None)
    if name in ("signed_spoof", "signing_wrong_key"):
        hostile.sign_autopilot(sim, KEY if name == "signed_spoof" else WRONG_KEY)
    if name == "time_wrap":  # time_boot_ms wraps at the attack's start
        t_wrap = float(ds.imu[0, 0]) + attack_at_s * speed
        sim._reboot_shift = -(WRAP_S - BOOT_OFFSET_S - t_wrap)
    done = threading.Event()

    def companion_loop() -> None:
        while not done.is_set():
            comp.step(0.01)

    res = AttackResult(name)
    attackers: list[Any] = []
    th = threading.Thread(target=companion_loop, daemon=True, name="companion")
    th.start()
    try:
        if name in ("hijack", "hijack_named"):
            hj = hostile.HijackHeartbeat(target, sysid=66)
            hj.send(1)
            attackers.append(hj)
            time.sleep(0.2)
        t0 = time.monotonic()
        sim.start(duration=duration_s * speed)
        _wait(t0 + attack_at_s)
        a0 = time.monotonic()
        if name == "fake_reference":
            attackers.append(hostile.FakeReference(target, sysid=77, duration_s=attack_s).start())
        elif name == "fake_reference_named":
            attackers.append(hostile.FakeReference(target, sysid=REFERENCE_SYSID,
                                                   duration_s=attack_s).start())
        elif name == "strangers":
            attackers.append(hostile.Strangers(target, n=1000, seed=seed))
        elif name == "reboot_storm":
            attackers.append(hostile.ClockStorm(
                target, (VEHICLE_SYSID, 1), duration_s=attack_s,
                clock_us=lambda: int(sim.vclock(sim.now_dataset()) * 1e6)).start())
        _wait(a0 + attack_s)
        a1 = time.monotonic()
        sim.join(duration_s + 20.0)
    finally:
        sim.close()
        done.set()
        th.join(5.0)
        comp.close()
        if flood is not None:
            flood.finish(10.0)
        for a in attackers:
            if hasattr(a, "stop"):
                a.stop()
        res.stranger_bytes = sum(_bytes_back(a) for a in attackers)
        res.attack_sent = sum(_sent_by(a) for a in attackers)
        for a in attackers:
            a.close()
        keydir.cleanup()
    if flood is not None:
        res.stranger_bytes += flood.bytes_received
        res.attack_sent += flood.sent
    _measure(res, sim, comp, t0, a0, a1)
    return res


_DATASETS: dict[tuple[int, float], Any] = {}


def _dataset(seed: int, duration_s: float) -> Any:
    """The multicopter scenario, made once per (seed, length): the simulated autopilot only
    reads it."""
    key = (seed, duration_s)
    if key not in _DATASETS:
        _DATASETS[key] = load_scenario("multicopter", seed, duration_s)
    return _DATASETS[key]


def _wait(until: float) -> None:
    while True:
        left = until - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.1))


def _sent_by(attacker: Any) -> int:
    """Datagrams an attacker sent."""
    if isinstance(attacker, hostile.Strangers):
        return sum(s.sent for s in attacker.senders)
    if isinstance(attacker, hostile.HijackHeartbeat):
        return attacker.sender.sent
    return int(getattr(attacker, "sent", 0))


def _bytes_back(attacker: Any) -> int:
    if isinstance(attacker, hostile.Strangers):
        return attacker.bytes_received()
    sender = getattr(attacker, "sender", None)
    return sender.drain() if sender is not None else 0


def _measure(res: AttackResult, sim: RecordingAutopilot, comp: Companion, t0: float,
             a0: float, a1: float) -> None:
    hs = sim.heights
    res.sent = len(hs)
    if hs:
        res.first_height_s = hs[0].wall - t0
        errs = sorted(h.height - h.truth for h in hs)
        datum = errs[len(errs) // 2]
        res.unhealthy_as_healthy = sum(
            1 for h in hs if not (math.isfinite(h.height) and math.isfinite(h.sigma))
            or abs(h.height - h.truth - datum) > 3.0 * h.sigma + 0.5)
        steps, beyond = [0.0], [0.0]
        for a, b in itertools.pairwise(hs):
            if b.reset != a.reset:
                res.resets += 1
                continue
            steps.append(abs(b.height - a.height))
            beyond.append(abs((b.height - a.height) - (b.truth - a.truth)))
        res.max_step_m = max(steps)
        res.max_step_beyond_truth_m = max(beyond)
        res.steps_over_goal = sum(1 for x in beyond if x > STEP_GOAL_M)
    span = max(a1 - a0, 1e-9)
    res.out_hz = sum(1 for h in hs if a0 <= h.wall < a1) / span
    res.commands_per_s = sum(1 for w, _ in sim.commands if a0 <= w < a1) / span
    res.texts_per_s = sum(1 for w in sim.texts if a0 <= w < a1) / span
    starts: list[float] = []
    last = -math.inf
    for w, cmd in sim.commands:
        if cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            if w - last > SET_GAP_S:
                starts.append(w)
            last = w
    res.request_sets_per_5s = max((sum(1 for s in starts if w <= s < w + 5.0)
                                   for w in starts), default=0)
    counters = comp.backend.link_counters()
    res.refused_signing = int(counters.get("refused_signing", 0))
    res.counters = {"link": counters, "epochs": comp.pipeline.clock.epochs,
                    "wraps": comp.pipeline.clock.wraps, "vehicle": comp.link.vehicle,
                    "reference": comp.pipeline.identity.reference_label(),
                    "overload_dropped": comp.overload_dropped,
                    "sim_bad_replies": sim.stats.bad_replies}


def _row(r: AttackResult, flood: bool) -> str:
    missed = r.goals(flood)
    return (f"| {r.name} | {r.sent} | {r.unhealthy_as_healthy} | {r.max_step_m:.2f} | "
            f"{r.max_step_beyond_truth_m:.2f} | {r.resets} | {r.out_hz:.1f} | "
            f"{r.commands_per_s:.2f} | {r.texts_per_s:.2f} | {r.request_sets_per_5s} | "
            f"{r.stranger_bytes} | {r.refused_signing} | {r.first_height_s:.1f} | "
            f"{'met' if not missed else 'MISSED: ' + ', '.join(missed)} |")


HEADER = ("| attack | heights sent | unhealthy as healthy | largest step (m) | "
          "beyond truth (m) | resets | out Hz (attack) | commands/s | texts/s | "
          "request sets / 5 s | bytes to strangers | refused (signing) | first height (s) | "
          "goals |\n|" + "---|" * 14)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="heightfuse bench attack",
                                description=__doc__.split("\n")[0])
    p.add_argument("--attack", action="append", choices=list(ATTACKS),
                   help="attack to run (repeatable; default all)")
    p.add_argument("--duration", type=positive_float, default=30.0, help="seconds per attack run")
    p.add_argument("--attack-at", type=non_negative_float, default=10.0, help="attack starts (s)")
    p.add_argument("--attack-for", type=positive_float, default=12.0, help="attack lasts (s)")
    p.add_argument("--flood-rate", type=positive_float, default=FLOOD_RATE, help="messages/s")
    p.add_argument("--verbose", action="store_true", help="the counters of each run too")
    if argv and argv[0] == "--":
        argv = argv[1:]
    args = p.parse_args(argv)
    names = args.attack or list(ATTACKS)
    print(f"bench attack: PX4 flavour, real time, attack {args.attack_for:g} s from "
          f"{args.attack_at:g} s of {args.duration:g} s, floods {args.flood_rate:.0f} msg/s "
          f"(pid {os.getpid()}, {os.cpu_count()} cores)")
    print(HEADER)
    for name in names:
        r = run_attack(name, args.duration, args.attack_at, args.attack_for,
                       flood_rate=args.flood_rate)
        print(_row(r, flood=name in ("flood",)), flush=True)
        if args.verbose:
            print(f"    {ATTACKS[name]}: attacker sent {r.attack_sent}; {r.counters}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
