"""``heightfuse bench live``: the live companion's CPU share and its latency.

The simulated autopilot (PX4 flavour: HIGHRES_IMU at the dataset's 200 Hz, ATTITUDE
100 Hz, SCALED_PRESSURE 50 Hz, LOCAL_POSITION_NED 20 Hz, TIMESYNC 20 Hz, reference 10 Hz)
runs in a *separate process* streaming in real time to 127.0.0.1; the companion runs in
this process, so ``time.process_time()`` counts the companion alone. Figures, measured
once the companion is sending:

* CPU share = Δ process CPU time / Δ wall time (100 % = one core);
* latency = from the arrival of the IMU message (the time stamped by the backend before
  the frame is parsed) to the return of the send of the estimate propagated to it, p50/p99;
* first height = from the simulated autopilot's start to the companion's first send;
* TIMESYNC: how long after its arrival each of the autopilot's requests was read and
  answered (PX4 uses only round trips under 10 ms).

Both UDP frame decoders are measured in the same call, one after the other against the
same simulated traffic: the project's own (``fast``, :mod:`companion.io.frames`) and
pymavlink's parser (``pymavlink``), each behind the same datagram transport. Run it on a
quiet machine: another process taking the cores shows up in the wall-clock figures.

Goals: ≤ 2 % of one core, p99 ≤ 2 ms, first height ≤ 2 s. Printed, never asserted.

**Pauses** (:func:`measure_pauses`, in-process, real time): the simulated autopilot and
the companion through three kinds of pause of 0.2–0.8 s (drawn from ``--seed``), each
autopilot, what its timing rules (the acceptance checker) made of our output:

* *input stall* — the host holds the autopilot's messages, then delivers them at once
  (``burst``: time_usec contiguous, arrival late; the companion runs on);
* *stream hiccup* — the autopilot stalls with its clock (``hiccup``, a lockstepped
  simulator on a loaded host);
* *loop stall* — the companion's own loop is blocked (nothing can send meanwhile).

Printed: output gaps > 100 ms (on the autopilot's clock), EV samples dropped as closer
than the EKF's minimum interval (8 ms PX4, 20 ms ArduPilot), mapping jumps > 10 ms, the
EKF's fallbacks and resets, steps, and the first height's latency (from the first
message the autopilot sent to the first height it kept). Goals: 0, 0, 0, ≤ 2 s.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.apps.argtypes import non_negative_int, positive_float
from companion.apps.run import Companion
from companion.config import load_config
from companion.io.transport import Received
from companion.mavlink import dialect as mav2
from companion.simulated.autopilot import REFERENCE_SYSID, SimAutopilot
from companion.simulated.loopback import free_udp_port
from companion.simulated.scenario import Fault, load_scenario

GOAL_CPU = 2.0
GOAL_P99_MS = 2.0
GOAL_FIRST_S = 2.0
GOAL_TIMESYNC_MS = 5.0  # an answer read this late leaves PX4 little of its 10 ms round trip
PAUSE_KINDS = ("input stall", "stream hiccup", "loop stall")
PAUSES = 3  # pauses per session, one every PAUSE_EVERY_S from PAUSE_FIRST_S
PAUSE_FIRST_S = 8.0
PAUSE_EVERY_S = 4.0
PAUSE_RANGE_S = (0.2, 0.8)
DECODERS = ("fast", "pymavlink")
PACED_FRAMES = 2000  # measure_offline: frames fed with a sleep before each ...
PACE_S = 0.0025  # ... of this long (the live loop's wake-ups are ~4.7 ms apart read as
#                   they come); and in batches of one output period with a sleep between
BATCH_PACE_S = 1 / 30


def measure(duration_s: float = 30.0, backend: str = "pymavlink", rate_hz: float = 30.0,
            warmup_s: float = 8.0, decoder: str = "fast", batch_receive: bool = True
            ) -> dict[str, float]:
    port = free_udp_port()
    cfg = load_config([], {"output.rate_hz": rate_hz, "output.status_period_s": 3600.0,
                           "link.decoder": decoder, "link.batch_receive": batch_receive})
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    comp = Companion(cfg, backend_name=backend, status_stream=None)
    comp.record_latency = True
    comp.open()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    sim = subprocess.Popen(
        [sys.executable, "-m", "companion.simulated", "serve", "--flavour", "px4",
         "--target", f"127.0.0.1:{port}", "--duration", str(warmup_s + duration_s + 2.0),
         "--seed", "1"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    gc.collect()
    gc.freeze()  # as Companion.run does
    try:
        t_start = time.monotonic()
        t_end_warm = t_start + warmup_s + 5.0
        while not comp.sending and time.monotonic() < t_end_warm:
            comp.step(0.01)
        if not comp.sending:
            raise RuntimeError(f"the companion never started sending ({comp.reason})")
        first_s = time.monotonic() - t_start  # (the simulator's start-up included)
        while time.monotonic() - t_start < warmup_s:
            comp.step(0.01)
        comp.latencies.clear()
        comp.link.timesync.answer_delays.clear()
        n_imu0 = comp.link.rates.rate("HIGHRES_IMU", time.monotonic())
        cpu0, wall0, sent0 = time.process_time(), time.monotonic(), comp.sent
        os0 = os.times()
        turns, holds0 = 0, comp.holds
        while time.monotonic() - wall0 < duration_s:
            comp.step(0.01)
            turns += 1
        cpu1, wall1 = time.process_time(), time.monotonic()
        os1 = os.times()
        imu_hz = comp.link.rates.rate("HIGHRES_IMU", wall1)
    finally:
        comp.close()
        sim.terminate()
        try:
            sim.wait(5.0)
        except subprocess.TimeoutExpired:
            sim.kill()
    lat = np.array(comp.latencies) * 1e3
    ts = np.array(comp.link.timesync.answer_delays) * 1e3
    return {
        "duration_s": wall1 - wall0,
        "imu_hz": float(imu_hz or n_imu0),
        "out_hz": (comp.sent - sent0) / (wall1 - wall0),
        "cpu_percent": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "user_percent": 100.0 * (os1.user - os0.user) / (wall1 - wall0),
        "system_percent": 100.0 * (os1.system - os0.system) / (wall1 - wall0),
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "latency_max_ms": float(lat.max()) if lat.size else float("nan"),
        "samples": float(lat.size),
        "first_height_s": first_s,
        "timesync_p99_ms": float(np.percentile(ts, 99)) if ts.size else float("nan"),
        "timesync_max_ms": float(ts.max()) if ts.size else float("nan"),
        "timesync_late": float((ts > GOAL_TIMESYNC_MS).sum()),
        "timesync_answers": float(ts.size),
        "turns_per_s": turns / (wall1 - wall0),
        "held_share": (comp.holds - holds0) / max(turns, 1),
        "batched": float(comp._may_hold),
    }


def measure_offline(seconds: float = 30.0, backend: str = "pymavlink",
                    paced_frames: int = PACED_FRAMES, pace_s: float = PACE_S) -> dict[str, float]:
    """The companion's own cost per frame, without sockets or scheduling: the simulator's
    frames for ``seconds`` of PX4 traffic (at the rates the companion asks for) are parsed
    with pymavlink and fed through :meth:`Companion._on_rx` on a simulated clock.

    The last ``3 × paced_frames`` are fed, in time order, three ways: back to back
    (``companion_steady_us``, the steady state), in batches of one output period with a
    sleep of :data:`BATCH_PACE_S` before each (``companion_batched_us``, as the batched
    receive meets them), and with a sleep of ``pace_s`` before each frame
    (``companion_paced_us``, as a loop woken per datagram meets them, ~4.7 ms apart): after
    a sleep caches and branch predictors have gone cold. Only the feeding is timed. The
    ratios to the steady state are what the host charges for sleeping, which no change to
    the per-frame code removes."""
    frames: list[tuple[float, bytes]] = []
    ds = load_scenario("multicopter", 1, max(60.0, seconds + 5.0))
    sim = SimAutopilot(ds, "px4", speed=1e6, sink=lambda t, b: frames.append((t, b)))
    sim._rates.update({"HIGHRES_IMU": 250.0, "ATTITUDE": 100.0, "SCALED_PRESSURE": 50.0,
                       "LOCAL_POSITION_NED": 20.0})
    sim.run(duration=seconds)
    sim.close()
    parser = mav2.MAVLink(None)
    parser.robust_parsing = True
    t0 = time.perf_counter()
    msgs = [(t, parser.parse_buffer(b) or []) for t, b in frames]
    parse_s = time.perf_counter() - t0
    cfg = load_config([], {"output.status_period_s": 3600.0})
    cfg.link.connect = "udpin:127.0.0.1:0"
    now = [0.0]
    comp = Companion(cfg, backend_name=backend, status_stream=None, clock=lambda: now[0])
    sent: list[str] = []
    comp.backend.send = lambda name, **f: sent.append(name)  # type: ignore[method-assign]
    n_paced = min(max(paced_frames, 0), len(msgs) // 6)
    n_warm = len(msgs) - 3 * n_paced
    clock = time.perf_counter

    def feed(part: list[tuple[float, list[Any]]]) -> float:
        t1 = clock()
        for t, ms in part:
            now[0] = t
            for m in ms:
                comp._on_rx(Received(t, m))
        return clock() - t1

    feed_s = feed(msgs[:n_warm])
    steady_s = feed(msgs[n_warm:n_warm + n_paced])
    batched = msgs[n_warm + n_paced:n_warm + 2 * n_paced]
    batch_s, i = 0.0, 0
    while i < len(batched):
        time.sleep(BATCH_PACE_S)
        j = i
        while j < len(batched) and batched[j][0] < batched[i][0] + BATCH_PACE_S:
            j += 1
        batch_s += feed(batched[i:j])
        i = j
    paced_s = 0.0
    for frame in msgs[n_warm + 2 * n_paced:]:
        time.sleep(pace_s)
        paced_s += feed([frame])
    n = len(frames)
    n_warm = max(n_warm, 1)

    def per_frame(seconds_fed: float) -> float:
        return 1e6 * seconds_fed / n_paced if n_paced else math.nan

    return {"frames": float(n), "frames_per_s": n / seconds,
            "parse_us": 1e6 * parse_s / n, "companion_us": 1e6 * feed_s / n_warm,
            "companion_steady_us": per_frame(steady_s),
            "companion_paced_us": per_frame(paced_s),
            "companion_batched_us": per_frame(batch_s),
            "paced_frames": float(n_paced),
            "cpu_percent": 100.0 * (parse_s / n + feed_s / n_warm) * n / seconds,
            "sent": float(sent.count("ODOMETRY"))}


def report(label: str, r: dict[str, float]) -> list[str]:
    cpu_ok = "meets" if r["cpu_percent"] <= GOAL_CPU else "MISSES"
    lat_ok = "meets" if r["latency_p99_ms"] <= GOAL_P99_MS else "MISSES"
    first_ok = "meets" if r["first_height_s"] <= GOAL_FIRST_S else "MISSES"
    return [
        f"live companion, {label}: {r['duration_s']:.0f} s at {r['imu_hz']:.0f} Hz "
        f"HIGHRES_IMU, output {r['out_hz']:.1f} Hz",
        f"  CPU: {r['cpu_percent']:.1f} % of one core (user {r['user_percent']:.1f} %, "
        f"kernel {r['system_percent']:.1f} %; {cpu_ok} the goal ≤ {GOAL_CPU:g} %)",
        f"  latency IMU arrival → estimate sent: p50 {r['latency_p50_ms']:.2f} ms, "
        f"p99 {r['latency_p99_ms']:.2f} ms, max {r['latency_max_ms']:.2f} ms over "
        f"{r['samples']:.0f} messages ({lat_ok} the goal p99 ≤ {GOAL_P99_MS:g} ms)",
        f"  first height {r['first_height_s']:.1f} s after start, the simulator's start-up "
        f"included ({first_ok} the goal ≤ {GOAL_FIRST_S:g} s)",
        f"  TIMESYNC requests answered {r['timesync_answers']:.0f}: read after arrival p99 "
        f"{r['timesync_p99_ms']:.2f} ms, max {r['timesync_max_ms']:.2f} ms, "
        f"{r['timesync_late']:.0f} later than {GOAL_TIMESYNC_MS:g} ms (PX4 uses round trips "
        f"under 10 ms)",
        f"  wake-ups {r['turns_per_s']:.0f}/s ({100 * r['held_share']:.0f} % after a hold: "
        + ("batched receive on kernel-stamped arrivals)" if r["batched"] else
           "read as they come)"),
    ]


def measure_pauses(flavour: str, kind: str, seed: int = 1,
                   duration_s: float = 8.0 + PAUSES * PAUSE_EVERY_S + 2.0
                   ) -> dict[str, float]:
    """One real-time session of ``kind`` (:data:`PAUSE_KINDS`) on ``flavour``: the
    acceptance checker's timing figures (see the module docstring)."""
    rng = random.Random(seed)
    lengths = [rng.uniform(*PAUSE_RANGE_S) for _ in range(PAUSES)]
    starts = [PAUSE_FIRST_S + i * PAUSE_EVERY_S for i in range(PAUSES)]
    faults: list[Fault] = []
    stalls: list[tuple[float, float]] = []  # (wall s after start, s) of the loop blocked
    if kind == "input stall":
        faults = [Fault("burst", t, d) for t, d in zip(starts, lengths, strict=True)]
    elif kind == "stream hiccup":
        faults = [Fault("hiccup", t, d) for t, d in zip(starts, lengths, strict=True)]
    elif kind == "loop stall":
        stalls = list(zip(starts, lengths, strict=True))
    else:
        raise ValueError(f"kind must be one of {PAUSE_KINDS}")
    port = free_udp_port()
    cfg = load_config([], {"output.status_period_s": 3600.0,
                           "link.reference_sysid": REFERENCE_SYSID})
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    comp = Companion(cfg, status_stream=None)
    comp.open()
    ds = load_scenario("multicopter", seed, max(60.0, duration_s + 1.0))
    sim = SimAutopilot(ds, flavour=flavour, target=("127.0.0.1", port), speed=1.0,
                       faults=faults, seed=seed)
    done = threading.Event()
    t0 = time.monotonic()

    def loop() -> None:
        pending = sorted(stalls)
        while not done.is_set():
            if pending and time.monotonic() - t0 >= pending[0][0]:
                time.sleep(pending.pop(0)[1])  # the loop blocked
            comp.step(0.01)

    th = threading.Thread(target=loop, daemon=True, name="bench-companion")
    th.start()
    try:
        sim.start(duration=duration_s)
        sim.join(duration_s + 30.0)
    finally:
        sim.close()
        done.set()
        th.join(5.0)
        comp.close()
    c = sim.checker
    tm = c.finish()
    first = (c.accepted[0].recv_wall - sim._wall_start) if c.accepted else float("nan")
    return {**tm.as_dict(), "first_height_s": first, "bridged": float(comp.gate.stats.bridged),
            "refused": float(sum(c.violations.values())),
            "pauses_s": float(sum(lengths)), "longest_s": max(lengths)}


def print_pauses(seed: int = 1) -> None:
    print(f"pauses of {PAUSE_RANGE_S[0]:g}–{PAUSE_RANGE_S[1]:g} s ({PAUSES} per session, "
          f"seed {seed}), real time; goals: 0 gaps > 100 ms, 0 EV samples too close, "
          f"0 mapping jumps > 10 ms, first height ≤ {GOAL_FIRST_S:g} s")
    print(f"  {'autopilot':9} {'pause':13} {'gaps>100ms':>10} {'too close':>9} "
          f"{'map jumps':>9} {'fallbacks':>9} {'resets':>6} {'steps':>5} {'bridged':>7} "
          f"{'refused':>7} {'first s':>7}")
    for flavour in ("px4", "ardupilot"):
        for kind in PAUSE_KINDS:
            r = measure_pauses(flavour, kind, seed)
            print(f"  {flavour:9} {kind:13} {r['gaps_100ms']:10.0f} {r['too_fast']:9.0f} "
                  f"{r['mapping_jumps']:9.0f} {r['fallbacks']:9.0f} {r['resets']:6.0f} "
                  f"{r['steps']:5.0f} {r['bridged']:7.0f} {r['refused']:7.0f} "
                  f"{r['first_height_s']:7.2f}", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="heightfuse bench live", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=positive_float, default=30.0,
                   help="measured seconds (default 30)")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--rate", type=positive_float, default=30.0, help="output rate, Hz (default 30)")
    p.add_argument("--decoder", choices=(*DECODERS, "both"), default="both",
                   help="UDP frame decoder(s) measured (default both, in the same call)")
    p.add_argument("--no-read-as-they-come", dest="read_as_they_come", action="store_false",
                   help="skip the run of the fast decoder without the batched receive")
    p.add_argument("--offline-only", action="store_true",
                   help="only the per-frame cost without sockets")
    p.add_argument("--pauses", action="store_true",
                   help="also the pauses: input stalls, stream hiccups and loop stalls of "
                        "0.2-0.8 s against each autopilot's timing rules (~4 minutes)")
    p.add_argument("--pauses-only", action="store_true", help="only the pauses")
    p.add_argument("--seed", type=non_negative_int, default=1, help="the pauses' draw (default 1)")
    if argv and argv[0] == "--":  # `heightfuse bench live -- --duration 20`
        argv = argv[1:]
    args = p.parse_args(argv)
    if args.pauses_only:
        print_pauses(args.seed)
        return 0
    o = measure_offline(args.duration)
    print(f"offline, {o['frames_per_s']:.0f} frames/s of PX4 traffic: pymavlink parse "
          f"{o['parse_us']:.1f} µs/frame + companion {o['companion_us']:.1f} µs/frame = "
          f"{o['cpu_percent']:.1f} % of one core (the floor, without sockets and wake-ups)")
    if o["paced_frames"]:
        st = o["companion_steady_us"]
        print(f"  steady state, {o['paced_frames']:.0f} frames each way: back to back "
              f"{st:.1f} µs/frame; in batches of one output period with a "
              f"{1e3 * BATCH_PACE_S:.0f} ms sleep before each (the batched receive) "
              f"{o['companion_batched_us']:.1f} µs/frame ({o['companion_batched_us'] / st:.1f}×); "
              f"with a {1e3 * PACE_S:.1f} ms sleep before each frame (read as they come, "
              f"caches cold) {o['companion_paced_us']:.1f} µs/frame "
              f"({o['companion_paced_us'] / st:.1f}×)")
    if args.offline_only:
        return 0
    decoders = DECODERS if args.decoder == "both" else (args.decoder,)
    runs = [(d, True) for d in decoders]
    if args.read_as_they_come and "fast" in decoders:
        runs.insert(1, ("fast", False))
    results = {}
    for decoder, batched in runs:  # one after the other, against the same simulated traffic
        r = measure(args.duration, args.backend, args.rate, decoder=decoder,
                    batch_receive=batched)
        results[(decoder, batched)] = r
        label = f"{args.backend} backend, {decoder} decoder" + ("" if batched else
                                                                 ", read as they come")
        for line in report(label, r):
            print(line, flush=True)
    if ("fast", False) in results:
        fa, ac = results[("fast", True)], results[("fast", False)]
        print(f"batched vs read as they come: CPU {fa['cpu_percent']:.1f} % vs "
              f"{ac['cpu_percent']:.1f} %, wake-ups {fa['turns_per_s']:.0f} vs "
              f"{ac['turns_per_s']:.0f}/s, p99 {fa['latency_p99_ms']:.2f} vs "
              f"{ac['latency_p99_ms']:.2f} ms")
    if ("fast", True) in results and ("pymavlink", True) in results:
        fa, pm = results[("fast", True)], results[("pymavlink", True)]
        print(f"fast decoder vs pymavlink: CPU {fa['cpu_percent']:.1f} % vs "
              f"{pm['cpu_percent']:.1f} %, p50 {fa['latency_p50_ms']:.2f} vs "
              f"{pm['latency_p50_ms']:.2f} ms, p99 {fa['latency_p99_ms']:.2f} vs "
              f"{pm['latency_p99_ms']:.2f} ms")
    if args.pauses:
        print_pauses(args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
