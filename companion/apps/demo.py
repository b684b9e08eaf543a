"""``heightfuse demo``: a simulated autopilot and the companion, talking MAVLink on 127.0.0.1.

The simulated autopilot (:mod:`companion.simulated.autopilot`, streaming the ``multicopter``
scenario of :mod:`fusion.sim` with a ground reference barometer) runs in a thread; the
companion (:class:`companion.apps.run.Companion`, exactly what ``heightfuse run`` runs) runs in
this one against it over UDP loopback. A live view prints the true height, the height the
autopilot received from us, σ and the link state; at the end a summary and, when
matplotlib is installed, a plot (PNG).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from companion.apps.argtypes import non_negative_int, positive_float
from companion.apps.run import Companion
from companion.config import load_config
from companion.errors import UsageError
from companion.simulated.autopilot import REFERENCE_SYSID, SimAutopilot
from companion.simulated.loopback import free_udp_port
from companion.simulated.scenario import Fault, load_scenario

VIEW_PERIOD_S = 0.5
MIN_SCENARIO_S = 60.0


def _view_line(sim: SimAutopilot, comp: Companion, now_wall: float) -> str:
    t = sim.now_dataset()
    truth = float(np.interp(t, sim.ds.truth[:, 0], sim.ds.truth[:, 1]))
    acc = sim.checker.accepted
    got = acc[-1] if acc else None
    s = comp.status(now_wall)
    if got is not None and now_wall - got.recv_wall < 1.0:
        err = got.height_m - got.truth_m
        rx = f"received {got.height_m:+7.2f} m  σ {got.sigma_m:4.2f}  err {err:+5.2f}"
    else:
        rx = f"received    —      ({s['reason'] or 'waiting'})"
    return (f"t {t:6.1f} s | truth {truth:+7.2f} m | {rx} | in imu {s['imu_hz']:3.0f} Hz "
            f"baro {s['baro_hz']:2.0f} ref {s['ref_hz']:2.0f} | out {s['out_hz']:4.1f} Hz")


def plot(sim: SimAutopilot, path: Path) -> Path | None:
    """Truth, what the autopilot received (with ±2σ) and the error, as a PNG."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    ds, acc = sim.ds, sim.checker.accepted
    t_end = sim.t_sim
    m = ds.truth[:, 0] <= t_end
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True,
                                   gridspec_kw={"height_ratios": [3, 1]})
    ax1.plot(ds.truth[m, 0], ds.truth[m, 1], "k-", lw=1.2, label="truth")
    if acc:
        t = np.array([r.t_vehicle for r in acc])
        h = np.array([r.height_m for r in acc])
        s = np.array([r.sigma_m for r in acc])
        e = np.array([r.height_m - r.truth_m for r in acc])
        ax1.plot(t, h, "C0.", ms=2, label="heightfuse → autopilot")
        ax1.fill_between(t, h - 2 * s, h + 2 * s, color="C0", alpha=0.2, label="±2σ")
        ax2.plot(t, e, "C3.", ms=2)
        ax2.fill_between(t, -2 * s, 2 * s, color="C0", alpha=0.2)
    ax1.set_ylabel("height (m)")
    ax1.legend(loc="upper left")
    ax1.set_title(f"heightfuse demo — simulated {sim.flavour}, "
                  f"{'with' if sim.use_reference else 'without'} reference barometer")
    ax2.set_ylabel("error (m)")
    ax2.set_xlabel("vehicle time (s)")
    ax2.axhline(0.0, color="k", lw=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_demo(args: argparse.Namespace) -> int:
    if not 0.1 <= args.speed <= 10.0:
        raise UsageError("--speed must be between 0.1 and 10")
    try:
        faults = [Fault.parse(f) for f in args.fault or []]
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    ds = load_scenario("multicopter", args.seed, max(MIN_SCENARIO_S, args.duration + 5.0))
    if args.no_reference:
        ds.reference = None
    cfg = load_config(args.config or [], {"output.message": args.output,
                                          "output.rate_hz": args.rate})
    port = free_udp_port()
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    if not args.no_reference and cfg.link.reference_sysid is None:
        cfg.link.reference_sysid = REFERENCE_SYSID  # the simulator's ground barometer
    comp = Companion(cfg, backend_name=args.backend, status_stream=None)
    comp.open()
    sim = SimAutopilot(ds, flavour=args.autopilot, target=("127.0.0.1", port), speed=args.speed,
                       reference=not args.no_reference, faults=faults, seed=args.seed)
    tty = sys.stdout.isatty() and not args.plain
    print(f"heightfuse demo: simulated {args.autopilot} on udp 127.0.0.1, companion on port "
          f"{port}, {args.duration:g} s of flight at {args.speed:g}× "
          f"({'with' if sim.use_reference else 'without'} reference barometer)")
    sim.start(duration=args.duration)
    last_view = -math.inf
    try:
        while sim.running:
            comp.step(0.01)
            now = time.monotonic()
            if now - last_view >= VIEW_PERIOD_S:
                last_view = now
                line = _view_line(sim, comp, now)
                if tty:
                    print("\r" + line[:160].ljust(160), end="", flush=True)
                else:
                    print(line, flush=True)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
    finally:
        sim.stop()
        comp.close()
        sim.close()
    if tty:
        print()
    return _summary(sim, comp, args)


def _summary(sim: SimAutopilot, comp: Companion, args: argparse.Namespace) -> int:
    c = sim.checker
    acc = c.accepted
    print(f"\nthe autopilot accepted {len(acc)} height messages "
          f"({', '.join(f'{k} {v}' for k, v in c.counts.items()) or 'none'}); "
          f"refused {sum(c.violations.values())}" +
          (f": {c.violations}" if c.violations else ""))
    if acc:
        e = np.array([r.height_m - r.truth_m for r in acc])
        s = np.array([r.sigma_m for r in acc])
        print(f"height error against the truth: RMS {math.sqrt(float(np.mean(e**2))):.3f} m, "
              f"max {float(np.max(np.abs(e))):.3f} m; mean σ {float(np.mean(s)):.3f} m; "
              f"within 2σ {100.0 * float(np.mean(np.abs(e) <= 2 * s)):.0f} %")
    print("said on STATUSTEXT: " + "; ".join(sim.stats.statustext[:12]))
    if not args.no_plot:
        out = plot(sim, Path(args.plot))
        if out is not None:
            print(f"plot: {out}")
        else:
            print("plot skipped (pip install matplotlib, or heightfuse[plots])")
    return 0 if acc else 1


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
               ) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo",
        help="a simulated autopilot and the companion over UDP loopback",
        description="Stream a simulated multicopter flight as MAVLink on 127.0.0.1, run the "
        "companion against it, watch the height live, plot it at the end.",
    )
    p.add_argument("--duration", type=positive_float, default=60.0, metavar="S",
                   help="seconds of flight (default 60)")
    p.add_argument("--speed", type=float, default=1.0, help="time factor (default 1: real time)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--output", choices=("odometry", "vision", "distance"), default=None)
    p.add_argument("--rate", type=positive_float, default=None, metavar="HZ")
    p.add_argument("--config", action="append", default=None, metavar="FILE")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--seed", type=non_negative_int, default=1)
    p.add_argument("--no-reference", action="store_true", help="no ground reference barometer")
    p.add_argument("--fault", action="append", metavar="KIND@START[+DUR][=VALUE]",
                   help="inject a fault: link_drop, reboot, reference_silence, imu_drop, "
                        "malformed, baro_spike, stranger (e.g. link_drop@30+3)")
    p.add_argument("--plot", default="heightfuse_demo.png", metavar="PNG")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--plain", action="store_true", help="one line per update (no \\r)")
    p.set_defaults(func=cmd_demo)
    return p
