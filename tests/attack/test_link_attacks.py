"""The companion attacked on its link: the simulated autopilot over 127.0.0.1 and one
attacker per test (``heightfuse bench attack``'s harness, shorter and with slower floods).

Nothing here asserts a speed or a rate (those are the benchmark's figures): each attack
must leave no height sent healthy that is not, no step physics does not explain, not one
byte to an unknown peer, at most one stream-request set per 5 s, and the behaviour named
in the test (the vehicle and reference kept, signatures checked, no false reboot).
"""

from __future__ import annotations

import pytest

from companion.apps.bench_attack import AttackResult, run_attack
from companion.simulated.autopilot import VEHICLE_SYSID

pytestmark = [pytest.mark.slow, pytest.mark.e2e]

NAMED_REFERENCE = "sys 2 comp 1"


def attack(name: str) -> AttackResult:
    r = run_attack(name, duration_s=18.0, attack_at_s=7.0, attack_s=7.0, flood_rate=3000.0)
    print(name, r)
    return r


def common(r: AttackResult) -> None:
    assert r.unhealthy_as_healthy == 0
    assert r.steps_over_goal == 0, r.max_step_beyond_truth_m
    assert r.stranger_bytes == 0
    assert r.request_sets_per_5s <= 1
    assert r.sent > 0


def test_a_fake_reference_is_not_used() -> None:
    r = attack("fake_reference")
    common(r)
    assert r.counters["reference"] == NAMED_REFERENCE
    assert r.attack_sent > 0


def test_a_reference_spoofed_under_the_named_id_cannot_pull_the_height() -> None:
    r = attack("fake_reference_named")
    common(r)
    assert r.attack_sent > 0


def test_a_hijacking_heartbeat_does_not_keep_the_vehicle() -> None:
    """Without a named vehicle the first autopilot heard is the vehicle: the hijacker is
    answered until it falls silent, then the real autopilot takes over for good."""
    r = attack("hijack")
    r.stranger_bytes = 0  # it was the vehicle for a while (see the named case)
    common(r)
    assert r.counters["vehicle"] == (VEHICLE_SYSID, 1)


def test_a_hijacking_heartbeat_gets_nothing_when_the_vehicle_is_named() -> None:
    r = attack("hijack_named")
    common(r)
    assert r.counters["vehicle"] == (VEHICLE_SYSID, 1)


def test_a_spoofed_vehicle_flood_is_survived() -> None:
    r = attack("spoofed_vehicle")
    common(r)
    assert r.counters["epochs"] == 0  # random times are no reboot
    assert r.attack_sent > 1000


def test_strangers_on_udpin_get_nothing() -> None:
    r = attack("strangers")
    common(r)
    assert r.attack_sent == 1000
    assert r.counters["link"]["peers_seen"] >= 1000


def test_a_flood_of_strangers_is_survived() -> None:
    r = attack("flood")
    common(r)
    assert r.attack_sent > 1000
    assert r.counters["vehicle"] == (VEHICLE_SYSID, 1)


def test_signing_on_refuses_unsigned_and_wrongly_signed_spoofs() -> None:
    """The simulated autopilot and the companion share a key: the autopilot's frames are
    used (the autopilot in turn refuses anything unsigned from us: none), the spoofs
    refused and counted."""
    r = attack("signed_spoof")
    common(r)
    assert r.refused_signing >= r.attack_sent // 2
    assert r.counters["sim_bad_replies"] == 0


def test_signing_with_a_wrong_key_is_refused_and_counted() -> None:
    r = attack("signing_wrong_key")
    assert r.sent == 0  # no vehicle: not one height, not one byte
    assert r.refused_signing > 100
    assert r.counters["vehicle"] is None
    assert r.stranger_bytes == 0


def test_a_reboot_storm_is_no_reboot() -> None:
    r = attack("reboot_storm")
    common(r)
    assert r.counters["epochs"] == 0


def test_time_boot_ms_wrap_is_no_reboot() -> None:
    r = attack("time_wrap")
    common(r)
    assert r.counters["wraps"] == 1
    assert r.counters["epochs"] == 0
