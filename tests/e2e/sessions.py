"""End-to-end sessions: the simulated autopilot and the companion over 127.0.0.1.

The ``backend_name`` fixture (the one conftest) runs every live test on the pymavlink
backend, and on the MAVSDK backend too when it imports.
"""

from __future__ import annotations

import copy
import threading
import time
from dataclasses import dataclass
from typing import Any

from companion.apps.run import Companion
from companion.config import load_config
from companion.simulated.autopilot import REFERENCE_SYSID, SimAutopilot
from companion.simulated.loopback import free_udp_port
from companion.simulated.scenario import load_scenario


@dataclass
class Session:
    sim: Any  # companion.simulated.autopilot.SimAutopilot, finished
    comp: Any  # companion.apps.run.Companion, closed
    wall_s: float


_DATASETS: dict[tuple[int, float], Any] = {}


def dataset(seed: int = 3, duration_s: float = 60.0) -> Any:
    """The multicopter scenario (cached: the sim never modifies it, reference aside)."""
    key = (seed, duration_s)
    if key not in _DATASETS:
        _DATASETS[key] = load_scenario("multicopter", seed, duration_s)
    return _DATASETS[key]


def run_session(
    backend: str = "pymavlink",
    flavour: str = "px4",
    duration: float = 20.0,
    speed: float = 1.8,
    faults: list[Any] | None = None,
    reference: bool = True,
    overrides: dict[str, Any] | None = None,
    timeout_s: float = 40.0,
    separate_reference: bool = False,
    sim_kwargs: dict[str, Any] | None = None,
) -> Session:
    """Stream ``duration`` dataset seconds to a companion on a free port; both stop after."""
    ds = copy.copy(dataset())
    if not reference:
        ds.reference = None
    port = free_udp_port()
    named = {} if separate_reference or not reference else {
        "link.reference_sysid": REFERENCE_SYSID}  # live, a reference is only used when named
    cfg = load_config([], {"output.status_period_s": 3600.0, **named, **(overrides or {})})
    cfg.link.connect = f"udpin:127.0.0.1:{port}"
    ref_target = None
    if separate_reference:
        ref_port = free_udp_port()
        cfg.link.reference = f"udpin:127.0.0.1:{ref_port}"
        ref_target = ("127.0.0.1", ref_port)
    comp = Companion(cfg, backend_name=backend, status_stream=None)
    comp.open()
    sim = SimAutopilot(ds, flavour=flavour, target=("127.0.0.1", port), speed=speed,
                       reference=reference, faults=faults or [], seed=5,
                       reference_target=ref_target, **(sim_kwargs or {}))
    t0 = time.monotonic()
    done = threading.Event()

    def companion_loop() -> None:
        try:
            while not done.is_set():
                comp.step(0.01)
        finally:
            comp.close()

    th = threading.Thread(target=companion_loop, daemon=True)
    th.start()
    sim.start(duration=duration)
    sim.join(timeout_s)
    sim.close()
    done.set()
    th.join(5.0)
    return Session(sim, comp, time.monotonic() - t0)
