"""Embed heightfuse in an existing pymavlink program (the library API, ``companion.api``).

Your program keeps its connection and its loop; it hands every message it receives to
``HeightFuse.feed`` and, if it wants, sends the height back to the autopilot.

    # against heightfuse's simulated autopilot (no hardware): 20 s, height sent back
    python examples/embed_pymavlink.py --sim --duration 20 --send

    # against a real autopilot streaming to this machine
    python examples/embed_pymavlink.py --connect udpin:0.0.0.0:14540 --send

What belongs to the host program and not to heightfuse (shown below): HEARTBEAT, asking for
the streams (SET_MESSAGE_INTERVAL), answering TIMESYNC on the clock the height is stamped
with (``time.monotonic``: see the companion.api docstring).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from companion.api import HeightFuse

# HIGHRES_IMU, RAW_IMU (ArduPilot boards without HIGHRES_IMU), ATTITUDE, SCALED_PRESSURE,
# LOCAL_POSITION_NED: ask for more than needed, use what arrives
STREAMS_HZ = {105: 250.0, 27: 250.0, 30: 100.0, 29: 50.0, 32: 20.0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="udpin:127.0.0.1:14540")
    p.add_argument("--sim", action="store_true", help="start the simulated autopilot")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--send", action="store_true", help="send the height to the autopilot")
    p.add_argument("--rate", type=float, default=30.0, help="output rate, Hz")
    args = p.parse_args(argv)

    connect = "udpin:127.0.0.1:0" if args.sim else args.connect
    conn = mavutil.mavlink_connection(connect, source_system=1, source_component=197,
                                      dialect="ardupilotmega")
    sim = None
    if args.sim:
        from companion.simulated.autopilot import SimAutopilot
        from companion.simulated.scenario import load_scenario

        port = conn.port.getsockname()[1]
        sim = SimAutopilot(load_scenario("multicopter", 1, max(60.0, args.duration + 5)),
                           flavour=args.flavour, target=("127.0.0.1", port))
        sim.start()

    hf = HeightFuse()
    asked = False
    next_hb = next_out = next_print = time.monotonic()
    t_end = time.monotonic() + args.duration
    sent = 0
    try:
        while time.monotonic() < t_end:
            msg = conn.recv_match(blocking=True, timeout=0.02)
            now = time.monotonic()
            if now >= next_hb:  # the host program's own duties
                conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # ONBOARD_CONTROLLER, INVALID, ACTIVE
                next_hb = now + 1.0
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() == "HEARTBEAT" and not asked and msg.autopilot in (3, 12):
                for msg_id, hz in STREAMS_HZ.items():
                    conn.mav.command_long_send(msg.get_srcSystem(), msg.get_srcComponent(),
                                               511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
                asked = True
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                conn.mav.timesync_send(time.monotonic_ns(), msg.ts1)

            est = hf.feed(msg, now)  # <- heightfuse: every message, with its arrival
            if est is None:
                continue
            if args.send and now >= next_out:
                out = hf.output()  # None while it must stay silent
                if out is not None:
                    conn.mav.send(getattr(conn.mav, out.name.lower() + "_encode")(**out.fields))
                    sent += 1
                next_out = now + 1.0 / args.rate
            if now >= next_print:
                why = hf.why_silent(now)
                print(f"height {est.height_m:+7.3f} m  sigma {est.height_std_m:.3f} m  "
                      f"{'ok' if why is None else why}", flush=True)
                next_print = now + 1.0
    finally:
        conn.close()
        if sim is not None:
            sim.close()
    print(f"sent {sent} height messages; estimator {hf.summary()['estimator']}")
    if sim is not None:
        c = sim.checker
        print(f"simulated autopilot: accepted {len(c.accepted)} heights, refused "
              f"{sum(c.violations.values())} {c.violations}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
