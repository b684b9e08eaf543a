"""The attack benchmark's figures from what the simulated autopilot recorded: steps beyond
the truth's motion, resets apart, unhealthy heights, request sets, rates in the window."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from companion.apps.bench_attack import AttackResult, Received, _measure
from companion.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL


class FakeSim:
    def __init__(self, heights: list[Received], commands: list[tuple[float, int]],
                 texts: list[float]) -> None:
        self.heights, self.commands, self.texts = heights, commands, texts
        self.stats = SimpleNamespace(bad_replies=0)


def fake_companion() -> Any:
    clock = SimpleNamespace(epochs=0, wraps=0)
    return SimpleNamespace(
        backend=SimpleNamespace(link_counters=lambda: {"refused_signing": 3}),
        pipeline=SimpleNamespace(clock=clock, identity=SimpleNamespace(
            reference_label=lambda: "sys 2 comp 1")),
        link=SimpleNamespace(vehicle=(1, 1)), overload_dropped=0)


def climb(n: int, step: float = 0.1, sigma: float = 0.1) -> list[Received]:
    """n heights at 10 Hz of a vehicle climbing 1 m/s, with a datum offset of 2 m."""
    return [Received(0.1 * i, 0.1 * i, 2.0 + step * i, sigma, 0, step * i) for i in range(n)]


def test_a_clean_climb_has_no_step_beyond_the_truth() -> None:
    r = AttackResult("x")
    _measure(r, FakeSim(climb(100), [], []), fake_companion(), 0.0, 2.0, 7.0)
    assert r.sent == 100 and r.unhealthy_as_healthy == 0
    assert math.isclose(r.max_step_m, 0.1) and r.max_step_beyond_truth_m < 1e-9
    assert math.isclose(r.out_hz, 10.0) and r.refused_signing == 3


def test_a_step_is_counted_unless_it_comes_with_a_reset() -> None:
    hs = climb(100)
    for h in hs[50:]:
        h.height += 3.0  # a 3 m jump the truth does not make
    r = AttackResult("x")
    _measure(r, FakeSim(hs, [], []), fake_companion(), 0.0, 0.0, 10.0)
    assert r.steps_over_goal == 1 and math.isclose(r.max_step_beyond_truth_m, 3.0)
    assert r.unhealthy_as_healthy == 50  # 3 m off with sigma 0.1, after the median datum
    for h in hs[50:]:
        h.reset = 1
    r = AttackResult("x")
    _measure(r, FakeSim(hs, [], []), fake_companion(), 0.0, 0.0, 10.0)
    assert r.steps_over_goal == 0 and r.resets == 1


def test_request_sets_and_commands_per_second() -> None:
    cmd = MAV_CMD_SET_MESSAGE_INTERVAL
    burst = [(t + 0.01 * k, cmd) for t in (1.0, 3.0, 12.0) for k in range(5)]
    r = AttackResult("x")
    _measure(r, FakeSim(climb(10), burst, [1.0, 2.0]), fake_companion(), 0.0, 0.0, 10.0)
    assert r.request_sets_per_5s == 2  # the sets at 1 s and 3 s
    assert math.isclose(r.commands_per_s, 1.0) and math.isclose(r.texts_per_s, 0.2)
