"""Embed heightfuse in an existing MAVSDK program (PyPI ``mavsdk`` 4.x, the ctypes binding).

The program owns its ``Mavsdk`` instance; heightfuse (``companion.api``) gets the messages
its MavlinkDirect subscription delivers and gives back the height, which the program sends
through the Mocap plugin (ODOMETRY in frame LOCAL_FRD / child BODY_FRD with an explicit
estimator type — Mocap's defaults MOCAP / MOCAP_NED are ignored by PX4 and dropped by
ArduPilot) or, where Mocap cannot carry the message, through MavlinkDirect.

    # against heightfuse's simulated autopilot (no hardware): 20 s, height sent back
    python examples/embed_mavsdk.py --sim --duration 20 --send

    # against a real autopilot
    python examples/embed_mavsdk.py --connect udpin://0.0.0.0:14540 --send

Threads: MavlinkDirect calls the subscription on MAVSDK's callback thread. The callback
only queues the message with its arrival time; the estimator runs on the main thread (it
is not thread-safe, and MAVSDK must not be called from inside its own callbacks).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mocap import Mocap

from companion.api import HeightFuse
from companion.io.mavsdk_json import fields_to_json
from companion.io.mavsdk_transport import (
    mocap_odometry,
    mocap_vision_position_estimate,
    route_mavsdk_logs,
)

# HIGHRES_IMU, RAW_IMU (ArduPilot boards without HIGHRES_IMU), ATTITUDE, SCALED_PRESSURE,
# LOCAL_POSITION_NED: ask for more than needed, use what arrives
STREAMS_HZ = {105: 250.0, 27: 250.0, 30: 100.0, 29: 50.0, 32: 20.0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="udpin://127.0.0.1:14540")
    p.add_argument("--sim", action="store_true", help="start the simulated autopilot")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--send", action="store_true", help="send the height to the autopilot")
    p.add_argument("--rate", type=float, default=30.0, help="output rate, Hz")
    args = p.parse_args(argv)

    route_mavsdk_logs()  # MAVSDK's own log lines into Python logging, not stdout
    sim = None
    connect = args.connect
    if args.sim:
        from companion.simulated.autopilot import SimAutopilot
        from companion.simulated.loopback import free_udp_port
        from companion.simulated.scenario import load_scenario

        port = free_udp_port()
        connect = f"udpin://127.0.0.1:{port}"
        sim = SimAutopilot(load_scenario("multicopter", 1, max(60.0, args.duration + 5)),
                           flavour=args.flavour, target=("127.0.0.1", port))
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    cfg.component_id = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    drone = Mavsdk(cfg)
    drone.add_any_connection(connect)
    if sim is not None:
        sim.start()

    inbox: queue.SimpleQueue[tuple[float, Any]] = queue.SimpleQueue()

    def on_message(msg: Any, _user: Any) -> None:  # MAVSDK's thread: queue, nothing else
        inbox.put((time.monotonic(), msg))

    system = drone.first_autopilot(10.0)
    if system is None:
        print("no autopilot heard", file=sys.stderr)
        drone.destroy()
        return 1
    direct = MavlinkDirect(system)
    direct.subscribe_message("", on_message)
    mocap = Mocap(system)
    listened = {system.get_system_id()}
    others: list[Any] = []  # keep plugins of other systems (the reference barometer) alive
    sysid = system.get_system_id()
    for msg_id, hz in STREAMS_HZ.items():
        direct.send_message(MavlinkMessage("COMMAND_LONG", 0, 0, sysid, 1, json.dumps(dict(
            target_system=sysid, target_component=1, command=511, confirmation=0,
            param1=msg_id, param2=1e6 / hz, param3=0, param4=0, param5=0, param6=0,
            param7=0))))

    hf = HeightFuse()
    sent = 0
    next_out = next_print = next_look = time.monotonic()
    t_end = time.monotonic() + args.duration
    try:
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_look:  # a reference barometer is another system: listen to it
                for s in drone.get_systems():
                    if s.get_system_id() not in listened:
                        listened.add(s.get_system_id())
                        d = MavlinkDirect(s)
                        d.subscribe_message("", on_message)
                        others.append(d)
                next_look = now + 0.5
            try:
                t_rx, msg = inbox.get(timeout=0.02)
            except queue.Empty:
                continue
            if msg.message_name == "TIMESYNC":  # the host program answers on its clock
                ts = json.loads(msg.fields_json)
                if ts.get("tc1") == 0:
                    direct.send_message(MavlinkMessage("TIMESYNC", 0, 0, 0, 0, json.dumps(
                        {"tc1": time.monotonic_ns(), "ts1": ts["ts1"]})))
            est = hf.feed_mavsdk(msg, t_rx)  # <- heightfuse
            if est is None:
                continue
            if args.send and now >= next_out:
                out = hf.output()  # None while it must stay silent
                if out is not None:
                    if out.name == "ODOMETRY" and (odo := mocap_odometry(out.fields)):
                        mocap.set_odometry(odo)
                    elif out.name == "VISION_POSITION_ESTIMATE" and (
                            vpe := mocap_vision_position_estimate(out.fields)):
                        mocap.set_vision_position_estimate(vpe)
                    else:  # e.g. PX4's LOCAL_NED frame, DISTANCE_SENSOR: MavlinkDirect
                        direct.send_message(MavlinkMessage(
                            out.name, 0, 0, 0, 0, fields_to_json(out.name, out.fields)))
                    sent += 1
                next_out = now + 1.0 / args.rate
            if now >= next_print:
                why = hf.why_silent(now)
                print(f"height {est.height_m:+7.3f} m  sigma {est.height_std_m:.3f} m  "
                      f"{'ok' if why is None else why}", flush=True)
                next_print = now + 1.0
    finally:
        drone.destroy()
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
