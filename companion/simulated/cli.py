"""The simulated autopilot's command line: ``python -m companion.simulated serve``.

``serve`` streams a scenario as a simulated PX4 or ArduPilot to a companion started
separately (``--target HOST:PORT``) and prints what its acceptance checker made of the
heights that came back. (``python -m companion.apps.record`` runs it against the companion
to make the fixtures.)
"""

from __future__ import annotations

import argparse
import logging
import math
import sys

import numpy as np

from companion.apps.argtypes import non_negative_int, positive_float
from companion.mavlink import AUTOPILOTS, PX4
from companion.simulated.autopilot import SimAutopilot
from companion.simulated.scenario import Fault, load_scenario


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The options that pick and shape what the simulated autopilot streams."""
    p.add_argument("--scenario", default="multicopter")
    p.add_argument("--flavour", choices=AUTOPILOTS, default=PX4)
    p.add_argument("--speed", type=positive_float, default=1.0)
    p.add_argument("--seed", type=non_negative_int, default=None)
    p.add_argument("--duration", type=positive_float, default=None)
    p.add_argument("--no-reference", dest="reference", action="store_false")
    p.add_argument("--fault", action="append", help="kind@start[+duration][=value]")


def scenario_length(duration: float | None) -> float | None:
    """The scenario's own length for a stream of ``duration`` s (the flight needs ≥ 60 s)."""
    return None if duration is None else max(60.0, duration + 5.0)


def serve(args: argparse.Namespace) -> int:
    ds = load_scenario(args.scenario, args.seed, scenario_length(args.duration))
    host, _, port = args.target.rpartition(":")
    sim = SimAutopilot(ds, flavour=args.flavour, target=(host or "127.0.0.1", int(port)),
                       speed=args.speed, reference=args.reference,
                       faults=[Fault.parse(f) for f in args.fault or []],
                       tlog=args.tlog, highres=args.highres, seed=args.seed or 1)
    try:
        sim.run(duration=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()
    c = sim.checker
    errs = c.errors()
    rms = float(np.sqrt(np.mean(errs**2))) if errs.size else math.nan
    print(f"heights accepted {len(c.accepted)} (RMS error {rms:.3f} m), refused "
          f"{c.violations}; requests {sim.stats.requests}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.simulated",
                                description="A simulated PX4/ArduPilot over MAVLink/UDP.")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="stream a scenario to a companion")
    add_scenario_args(s)
    s.add_argument("--target", default="127.0.0.1:14540")
    s.add_argument("--tlog", default=None)
    s.add_argument("--highres", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return serve(args)
