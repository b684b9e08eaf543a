"""Recording a fixture: the simulated autopilot and the live companion, the traffic kept.

``python -m companion.apps.record --out sitl_fixtures/NAME [--scenario S] [--flavour F]
[--speed X] [--seed N] [--fault KIND@START[+DUR][=VALUE]] [--no-reference] [--rate HZ]
[--config FILE]`` streams the whole scenario over 127.0.0.1 to a companion (what
``heightfuse run`` runs), keeps every frame both ways as ``NAME.tlog`` on the simulated
clock, and writes the truth as ``NAME_truth.csv`` (see ``sitl_fixtures/README.md``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from companion.apps.argtypes import positive_float
from companion.apps.run import Companion
from companion.config import load_config
from companion.simulated.autopilot import SimAutopilot
from companion.simulated.cli import add_scenario_args
from companion.simulated.scenario import Fault, load_scenario, write_truth_csv

MIN_FLIGHT_S = 60.0


def record(args: argparse.Namespace) -> int:
    """Stream a scenario over 127.0.0.1 with the companion answering; keep the tlog."""
    # the whole scenario is recorded: take-off to landing and rest
    ds = load_scenario(args.scenario, args.seed,
                       None if args.duration is None else max(MIN_FLIGHT_S, args.duration))
    if not args.reference:
        ds.reference = None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    faults = [Fault.parse(f) for f in args.fault or []]
    cfg = load_config(args.config or [], {"output.rate_hz": args.rate})
    cfg.link.connect = "udpin:127.0.0.1:0"
    comp = Companion(cfg, backend_name="pymavlink")
    comp.open()
    port = comp.local_port()
    assert port is not None
    sim = SimAutopilot(ds, flavour=args.flavour, target=("127.0.0.1", port), speed=args.speed,
                       reference=args.reference, faults=faults, tlog=out.with_suffix(".tlog"),
                       seed=args.seed or 1)
    sim.start()
    try:
        comp.run(stop=lambda: not sim.running)
    finally:
        comp.close()
        sim.close()
    write_truth_csv(ds, out.parent / f"{out.name}_truth.csv", faults=faults)
    tlog = out.with_suffix(".tlog")
    print(f"{tlog}: {tlog.stat().st_size / 1e6:.2f} MB, sent {sum(sim.stats.sent.values())} "
          f"frames, heights accepted {len(sim.checker.accepted)}, refused "
          f"{sim.checker.violations}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.apps.record",
                                description=__doc__.splitlines()[0])
    add_scenario_args(p)
    p.add_argument("--out", required=True, help="sitl_fixtures/<name>")
    p.add_argument("--rate", type=positive_float, default=None)
    p.add_argument("--config", action="append", default=None)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return record(args)


if __name__ == "__main__":
    raise SystemExit(main())
