"""The identity authority: a pinned vehicle that a hijack HEARTBEAT cannot take, a
reference only when named (live), and roles checked against what the messages say."""

from __future__ import annotations

import math
import random

import pytest

from companion.pipeline.authority import REFERENCE_LINK_SYSID, Identity, ReferenceWatch, RoleLimits
from fusion.atmosphere import isa_pressure

PX4, ARDUPILOT, QUAD = 12, 3, 2


def live(**kw: object) -> Identity:
    return Identity(vehicle_from_heartbeat=True, **kw)  # type: ignore[arg-type]


def test_a_hijack_heartbeat_first_does_not_lock_the_real_autopilot_out() -> None:
    ident = live()
    changes: list[tuple[object, object]] = []
    ident.listeners.append(lambda new, old: changes.append((new, old)))
    assert ident.heartbeat(66, 1, PX4, QUAD, 0.0)  # the hijacker speaks first, once
    assert ident.vehicle == (66, 1)
    for k in range(1, 4):  # the real autopilot: logged and counted while 66 may be alive
        assert not ident.heartbeat(1, 1, ARDUPILOT, QUAD, float(k))
    assert ident.other_vehicles[1] == 3
    assert ident.heartbeat(1, 1, ARDUPILOT, QUAD, 4.0)  # 66 silent > 3 s: 1 takes over
    assert ident.vehicle == (1, 1) and ident.autopilot_name == "ardupilot"
    assert changes == [((66, 1), None), ((1, 1), (66, 1))]
    assert [k for k, _ in ident.pop_events()] == ["vehicle"]
    # now 66 is the stranger, and 1 is never replaced while it speaks
    for k in range(5, 20):
        assert ident.heartbeat(1, 1, ARDUPILOT, QUAD, float(k))
        assert not ident.heartbeat(66, 1, PX4, QUAD, k + 0.5)
    assert ident.vehicle == (1, 1)


def test_a_configured_vehicle_is_never_replaced() -> None:
    ident = live(vehicle_sysid=1)
    assert not ident.heartbeat(66, 1, PX4, QUAD, 0.0)
    assert ident.vehicle is None
    assert ident.heartbeat(1, 1, PX4, QUAD, 1.0)
    assert not ident.heartbeat(66, 1, PX4, QUAD, 100.0)  # 1 silent for long: still 1
    assert ident.vehicle == (1, 1)


def test_any_message_of_the_vehicle_keeps_it_alive() -> None:
    ident = live()
    ident.heartbeat(1, 1, PX4, QUAD, 0.0)
    ident.vehicle_heard(3.5)  # its IMU, say
    assert not ident.heartbeat(9, 1, PX4, QUAD, 4.0)
    assert ident.vehicle == (1, 1)


def test_live_the_reference_is_used_only_when_named() -> None:
    ident = live()
    ident.heartbeat(1, 1, PX4, QUAD, 0.0)
    key = ("SCALED_PRESSURE", 2, 1)
    assert not ident.is_reference(key)
    assert ident.candidates == {2: 1}
    named = live(reference_sysid=2)
    named.heartbeat(1, 1, PX4, QUAD, 0.0)
    assert named.is_reference(key) and named.reference == key
    assert not named.is_reference(("SCALED_PRESSURE", 3, 1))


def test_replay_policy_picks_a_candidate_and_says_how_to_select_it(caplog) -> None:
    ident = Identity(auto_reference=True)
    ident.imu(1, 1)
    with caplog.at_level("INFO"):
        assert ident.is_reference(("SCALED_PRESSURE", 2, 1))
    assert "--reference-sysid 2" in caplog.text


def test_reference_link_takes_its_first_system_and_reports_its_real_ids() -> None:
    ident = live()
    key = ident.reference_link(42, 1)
    assert key == ("SCALED_PRESSURE", REFERENCE_LINK_SYSID, 1)
    assert ident.reference_link(43, 1) is None  # another system on that link
    assert ident.reference_label() == "sys 42 comp 1 (own link)"
    assert not ident.is_reference(("SCALED_PRESSURE", 2, 1))  # the main link's: not it


def ground_pressures(seconds: float, rate_hz: float, seed: int, noise_m: float = 1.0,
                     weather_pa_per_h: float = 190.0, squall_pa: float = 0.0
                     ) -> list[tuple[float, float]]:
    """A ground barometer: ~1 m noise, a weather drift and a squall's pressure jump
    (``squall_pa`` over 5 minutes from the middle)."""
    rng = random.Random(seed)
    p0 = isa_pressure(400.0)
    out = []
    n = int(seconds * rate_hz)
    for i in range(n):
        t = i / rate_hz
        p = p0 + weather_pa_per_h * t / 3600.0
        if squall_pa:
            p += squall_pa * min(1.0, max(0.0, (t - seconds / 2) / 300.0))
        p += rng.gauss(0.0, noise_m * 11.6)
        out.append((t, p))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_a_real_ground_barometer_is_never_refused(seed: int) -> None:
    w = ReferenceWatch(RoleLimits())
    data = ground_pressures(1200.0, 10.0, seed, squall_pa=250.0)
    assert all(w.add(t, p) is None for t, p in data)


@pytest.mark.parametrize("climb", [0.5, 1.0, 4.0, -2.0])
def test_a_reference_that_climbs_is_refused_within_seconds(climb: float) -> None:
    w = ReferenceWatch(RoleLimits())
    ground = ground_pressures(60.0, 10.0, 1)
    why = None
    t_ref = None
    for t, p in ground:
        dt = max(0.0, t - 20.0)
        why = w.add(t, p - climb * dt * 11.6)
        if why is not None:
            t_ref = t
            break
    assert why is not None and "climbs" in why
    assert t_ref is not None and t_ref - 20.0 < (15.0 if abs(climb) < 1 else 5.0)


def test_a_slow_lift_is_refused_by_the_change_it_adds_up_to() -> None:
    w = ReferenceWatch(RoleLimits())
    why = None
    for t, p in ground_pressures(300.0, 10.0, 2):
        why = w.add(t, p - 0.2 * max(0.0, t - 60.0) * 11.6)  # 0.2 m/s: a slow lift
        if why is not None:
            break
    assert why is not None


def test_a_contradicting_reference_is_refused_for_good_and_reported() -> None:
    ident = live(reference_sysid=2)
    ident.heartbeat(1, 1, PX4, QUAD, 0.0)
    key = ("SCALED_PRESSURE", 2, 1)
    assert ident.is_reference(key)
    used = [ident.reference_sample(t, p) for t, p in ground_pressures(5.0, 10.0, 3)]
    assert not any(used[:25]) and all(used[35:])  # 3 s of probation, then used
    p_last = 95_000.0
    for k in range(100):
        p_last = isa_pressure(400.0 + 5.0 * k * 0.1)  # 5 m/s up
        if not ident.reference_sample(5.0 + k * 0.1, p_last):
            break
    assert ident.reference is None and 2 in ident.refused
    assert not ident.is_reference(key)
    kinds = [k for k, _ in ident.pop_events()]
    assert kinds == ["reference_refused"]
    assert ident.revoked == 1


def test_watch_ignores_non_finite_input() -> None:
    w = ReferenceWatch(RoleLimits())
    assert w.add(math.nan, 95_000.0) is None and w.add(1.0, math.inf) is None
    assert w.add(2.0, -5.0) is None
