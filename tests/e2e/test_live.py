"""The live companion against the simulated autopilot over 127.0.0.1 (time-compressed).

Each session streams the multicopter scenario (rest, arm, take-off to 2 m, climb to 10 m)
as PX4 or ArduPilot with a reference barometer and checks what came back through the
simulator's mirror of the autopilots' acceptance rules.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from sessions import dataset, run_session

from companion.mavlink import MAV_TYPE_ONBOARD_CONTROLLER
from companion.simulated.acceptance import AcceptanceChecker
from companion.simulated.autopilot import SimAutopilot
from companion.simulated.scenario import Fault

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

RATE_HZ = 20.0
CONVERGED_MIN_S = 1.5  # fusion.config.FilterConfig.converged_min_time_s


def height_bound(sigma: float) -> float:
    """Accepted |error| of one message: 4σ, at least 0.8 m (prop wash and ground effect of
    the simulated multicopter are biases the filter cannot see)."""
    return max(0.8, 4.0 * sigma)


def check_heights(sim: SimAutopilot) -> None:
    acc = sim.checker.accepted
    assert acc, "no height message accepted"
    err = np.array([r.height_m - r.truth_m for r in acc])
    sig = np.array([r.sigma_m for r in acc])
    assert np.all(np.isfinite(err))
    bad = np.abs(err) > np.maximum(0.8, 4.0 * np.where(sig > 0, sig, 0.0))
    assert not bad.any(), f"{bad.sum()} heights out of bounds, worst {np.abs(err).max():.2f} m"
    assert math.sqrt(float(np.mean(err**2))) < 0.5


def out_rate(sim: SimAutopilot, t_from: float, t_to: float) -> float:
    """Messages per wall second among those received in the dataset window."""
    recs = [r for r in sim.checker.accepted if t_from <= r.t_vehicle <= t_to]
    if len(recs) < 2:
        return 0.0
    span = recs[-1].recv_wall - recs[0].recv_wall
    return (len(recs) - 1) / span


@pytest.fixture(scope="module")
def px4(backend_name):
    return run_session(backend_name, "px4", duration=20.0,
                       overrides={"output.rate_hz": RATE_HZ})


@pytest.fixture(scope="module")
def ardupilot(backend_name):
    return run_session(backend_name, "ardupilot", duration=18.0,
                       overrides={"output.rate_hz": RATE_HZ})


def test_heartbeat_identity(px4, backend_name):
    hb = px4.sim.stats.heartbeats
    assert hb, "no HEARTBEAT from the companion"
    sysid, compid, mav_type, autopilot = hb[-1]
    assert (sysid, compid) == (1, 197)  # the autopilot's sysid, MAV_COMP_ID_VIO
    assert mav_type == MAV_TYPE_ONBOARD_CONTROLLER and autopilot == 8
    # ours at 1 Hz of wall time; MAVSDK adds its own heartbeat with the same identity
    upper = 1.6 if backend_name == "pymavlink" else 2.6
    assert 0.5 < len(hb) / (20.0 / 1.8) < upper


def test_stream_requests(px4):
    req = dict(px4.sim.stats.requests)
    assert req["HIGHRES_IMU"] == pytest.approx(250.0)
    assert req["ATTITUDE"] == pytest.approx(100.0)
    assert req["SCALED_PRESSURE"] == pytest.approx(50.0)
    assert "LOCAL_POSITION_NED" in req


def test_timesync_answered(px4):
    assert px4.sim.stats.timesync_replies > 50


def test_px4_heights_frames_covariance_and_bounds(px4):
    c = px4.sim.checker
    assert c.violations == {}
    assert not c.poisoned
    assert set(c.counts) == {"ODOMETRY"}
    assert px4.comp.pipeline.est.stats.reference_used > 20  # the ground barometer, sysid 2
    check_heights(px4.sim)


def test_px4_heights_on_the_ground_stay_at_the_datum(px4):
    """Our zero is aligned with PX4's own height at the first send, in the filter's start
    transient, so the first height sent is PX4's. While the vehicle still sits on the
    ground, once the filter has settled, what is sent stays there: a datum fixed at the
    first send's estimate kept the transient's error (0.05–0.2 m here) in every height
    after it, and the autopilot saw its vehicle sink while it sat."""
    recs = px4.sim.checker.accepted
    assert any("datum from autopilot" in t for t in px4.sim.stats.statustext)
    first = recs[0]
    moved = next(r.t_vehicle for r in recs if abs(r.truth_m - first.truth_m) > 1e-3)
    ground = [r.height_m - first.height_m for r in recs
              if first.t_vehicle + 3.0 < r.t_vehicle < moved]
    assert len(ground) > 20
    assert abs(float(np.mean(ground))) < 0.03, f"{np.mean(ground):+.3f} m from the datum"


def test_px4_clock_time_usec_on_the_timesync_clock(px4):
    """After PX4's TIMESYNC has converged every time_usec maps into [now − 0.5 s, now]."""
    recs = px4.sim.checker.accepted
    mapped = [r for r in recs if r.mapped]
    assert len(mapped) > 0.8 * len(recs)
    assert px4.sim.checker.violations == {}


def test_output_rate(px4):
    rate = out_rate(px4.sim, 8.0, 20.0)
    assert RATE_HZ * 0.85 < rate < RATE_HZ * 1.1


def test_silent_until_converged(px4):
    first = px4.sim.checker.accepted[0]
    assert first.t_vehicle >= float(dataset().imu[0, 0]) + CONVERGED_MIN_S
    texts = px4.sim.stats.statustext
    assert any("initialised" in t for t in texts)
    assert any("height on" in t for t in texts)


def test_ardupilot_fallback_frames_and_heights(ardupilot):
    req = dict(ardupilot.sim.stats.requests)
    assert "RAW_IMU" in req and "HIGHRES_IMU" not in req  # refused: no HIGHRES on this board
    c = ardupilot.sim.checker
    assert c.violations == {}
    assert set(c.counts) == {"ODOMETRY"}
    assert ardupilot.comp.pipeline.est.stats.reference_used > 20
    check_heights(ardupilot.sim)
    assert ardupilot.comp.pipeline.counters.baro_repeats > 10  # the 20 Hz repeats skipped


def test_link_drop_reboot_and_faults():
    """Malformed frames, a stranger autopilot, a reboot (on the ground, armed), a link drop
    and reference silence in one flight: silence while it cannot know, recovery after each."""
    faults = [Fault("malformed", 5.0, 4.0), Fault("stranger", 5.0, 25.0),
              Fault("reboot", 9.0), Fault("link_drop", 17.0, 2.5),
              Fault("reference_silence", 21.0, 7.0)]
    s = run_session("pymavlink", "px4", duration=30.0, faults=faults,
                    overrides={"output.rate_hz": RATE_HZ, "reference.timeout_s": 2.0})
    c = s.sim.checker
    assert c.violations == {}
    acc = c.accepted
    assert not [r for r in acc if 9.0 <= r.t_vehicle < 10.5], "sent during the reboot"
    assert [r for r in acc if 11.0 < r.t_vehicle < 17.0], "no recovery after the reboot"
    assert not [r for r in acc if 17.05 <= r.t_vehicle < 19.5], "sent during the link drop"
    assert [r for r in acc if r.t_vehicle >= 21.0], "no recovery after the link drop"
    check_heights(s.sim)
    texts = " | ".join(s.comp.statustexts)
    assert "height off" in texts
    assert "rebooted" in texts
    assert "reference baro lost" in texts
    assert s.comp.link.reboots == 1
    assert s.comp.pipeline.counters.other_system_imu == 0  # the stranger never got in
    assert s.comp.link.ignored > 0
    assert s.comp.backend.bad_frames > 0  # the malformed frames were seen and dropped
    names = [n for n, _ in s.sim.stats.requests]
    assert names.count("HIGHRES_IMU") >= 2  # asked again after the reboot


def test_reference_on_its_own_link():
    """``--reference URL``: the ground barometer on a separate connection."""
    s = run_session("pymavlink", "px4", duration=14.0, separate_reference=True,
                    overrides={"output.rate_hz": RATE_HZ})
    assert s.comp.pipeline.est.stats.reference_used > 20
    assert s.comp.pipeline.sel.reference is not None
    assert s.sim.checker.violations == {}
    check_heights(s.sim)


def test_checker_flags_the_wrong_clock():
    """The PX4 clock case, negative: time_usec on the autopilot's clock instead of ours."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from companion.output.encode import VehicleContext, encode
    from fusion.samples import Estimate, Health

    e = Estimate(1000.0, 2.0, 0.0, 0.2, 0.1, 0.0, 0.0, Health.CONVERGED)
    m = mav2.MAVLink(None, 1, 197)
    checker = AcceptanceChecker("px4")
    offset = 500.0  # vehicle − companion, s

    def to_vehicle(usec: int) -> float:
        return usec * 1e-6 + offset

    def truth(t: float) -> float:
        return 2.0

    def send(time_usec: int) -> None:
        enc = encode(e, "px4", "odometry", time_usec, VehicleContext())
        msg = m.decode(bytearray(m.odometry_encode(**enc.fields).pack(m)))
        checker.check(msg, 1000.0, to_vehicle, truth, 1.0, 0.0)

    send(int((1000.0 - offset - 0.01) * 1e6))  # our clock: fine
    assert len(checker.accepted) == 1 and not checker.violations
    send(int(1000.0 * 1e6))  # the vehicle's clock: "in the future" by 500 s
    assert checker.poisoned
    send(int((1000.0 - offset - 0.01) * 1e6))  # EKF2 now refuses even good samples
    assert len(checker.accepted) == 1
    assert sum(checker.violations.values()) == 2


def test_cli_run_and_sigterm(tmp_path: Path):
    """``python -m companion run`` against the simulator; SIGTERM ends it cleanly."""
    from companion.simulated.loopback import free_udp_port

    port = free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--connect", f"udpin:127.0.0.1:{port}",
         "--rate", "10", "--duration", "60"],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    sim = SimAutopilot(dataset(), "px4", ("127.0.0.1", port), speed=1.8, seed=2)
    try:
        time.sleep(1.0)  # interpreter start-up
        sim.start(duration=14.0)
        sim.join(30.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    finally:
        sim.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "in: imu" in err  # the status line
    assert "sent" in err
    assert sim.checker.accepted and sim.checker.violations == {}
