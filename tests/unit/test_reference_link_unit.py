"""The reference's own link: found, asked for SCALED_PRESSURE, and a silent or refusing
reference named with the parameter to set."""

from __future__ import annotations

import itertools

from test_link import FakeBackend, make

from companion.config import LinkConfig
from companion.io.transport import Received
from companion.link.reference import (
    HINTS,
    MAX_ASKS,
    REASK_S,
    SILENT_AFTER_S,
    TEXT_MAX,
    WARN_AFTER_S,
    ReferenceLink,
)
from companion.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL, msg_id
from companion.pipeline.authority import Identity


class Clock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def hb(sysid: int, autopilot: int, mav_type: int = 2) -> object:
    return make(sysid, 1, "HEARTBEAT", type=mav_type, autopilot=autopilot, base_mode=0,
                custom_mode=0, system_status=3, mavlink_version=3)


def pressure(sysid: int) -> object:
    return make(sysid, 1, "SCALED_PRESSURE", time_boot_ms=1, press_abs=990.0, press_diff=0.0,
                temperature=2000)


def setup() -> tuple[FakeBackend, Clock, ReferenceLink]:
    be, clk = FakeBackend(), Clock()
    return be, clk, ReferenceLink(be, LinkConfig(), Identity(vehicle_from_heartbeat=True), clk)


def test_an_ardupilot_board_is_asked_and_named_when_silent() -> None:
    be, clk, ref = setup()
    ref.handle(Received(clk.t, hb(42, 3)))  # an ArduPilot board on the ground
    cmd = be.of("COMMAND_LONG")[-1]
    assert cmd["command"] == MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmd["param1"] == msg_id("SCALED_PRESSURE") and cmd["param2"] == 1e5  # 10 Hz
    assert (cmd["target_system"], cmd["target_component"]) == (42, 1)
    clk.t += WARN_AFTER_S + 0.1
    ref.poll()
    events = ref.pop_events()
    assert len(events) == 1 and "MAVn_RAW_SENS" in events[0][1]
    assert len(be.of("COMMAND_LONG")) == 2  # asked again
    assert be.of("HEARTBEAT")  # we speak on that link too
    assert ref.handle(Received(clk.t, pressure(42)))
    assert not ref.handle(Received(clk.t, pressure(43)))  # one reference per link
    assert ref.describe() == "sys 42 comp 1"


def test_a_px4_board_that_refuses_gets_its_hint() -> None:
    _be, clk, ref = setup()
    ref.handle(Received(clk.t, hb(7, 12)))
    ack = make(7, 1, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL, result=4,
               progress=0, result_param2=0, target_system=1, target_component=197)
    ref.handle(Received(clk.t, ack))
    assert ref.refused
    (_kind, text), = ref.pop_events()
    assert "PX4" in text and len(text) <= TEXT_MAX


def test_a_script_without_heartbeat_is_found_by_its_pressure_and_silence_reported() -> None:
    _be, clk, ref = setup()
    assert ref.handle(Received(clk.t, pressure(99)))
    assert ref.system == (99, 1)
    for _ in range(20):
        clk.t += 0.1
        ref.handle(Received(clk.t, pressure(99)))
    assert ref.rate(clk.t) > 5.0
    clk.t += 6.0
    ref.poll()
    assert [t for _, t in ref.pop_events()] == ["ref silent 5 s"]
    ref.handle(Received(clk.t, pressure(99)))
    assert [t for _, t in ref.pop_events()] == ["ref: pressure back"]


def test_every_warning_fits_one_statustext() -> None:
    """What the companion says about the reference fits one STATUSTEXT (after "hf: ")."""
    for autopilot in (3, 12, 0, 8):
        _be, clk, ref = setup()
        ref.handle(Received(clk.t, hb(7, autopilot)))
        clk.t += WARN_AFTER_S + 0.1
        ref.poll()
        _be2, clk2, ref2 = setup()
        ref2.handle(Received(clk2.t, hb(7, autopilot)))
        ref2.handle(Received(clk2.t, make(7, 1, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL,
                                          result=3, progress=0, result_param2=0,
                                          target_system=1, target_component=197)))
        texts = [t for _, t in ref.pop_events() + ref2.pop_events()]
        assert len(texts) == 2
        assert all(len(t) <= TEXT_MAX for t in texts), texts


def test_a_refusal_is_said_once_and_not_asked_again() -> None:
    be, clk, ref = setup()
    ref.handle(Received(clk.t, hb(42, 3)))
    ref.handle(Received(clk.t, make(42, 1, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL,
                                    result=4, progress=0, result_param2=0, target_system=1,
                                    target_component=197)))
    for _ in range(40):
        clk.t += 0.5
        ref.poll()
    texts = [t for _, t in ref.pop_events()]
    assert texts == ["ref refused: " + HINTS[3][0]]  # no second "none in 5 s" for the same
    assert len(be.of("COMMAND_LONG")) == 1


def test_a_refusal_while_it_streams_is_not_a_warning() -> None:
    _be, clk, ref = setup()
    ref.handle(Received(clk.t, hb(42, 3)))
    assert ref.handle(Received(clk.t, pressure(42)))
    ref.handle(Received(clk.t, make(42, 1, "COMMAND_ACK", command=MAV_CMD_SET_MESSAGE_INTERVAL,
                                    result=3, progress=0, result_param2=0, target_system=1,
                                    target_component=197)))
    assert ref.pop_events() == []


def test_requests_are_paced_and_renewed_after_a_silence() -> None:
    """At most one request per REASK_S, MAX_ASKS while nothing comes; a reference that fell
    silent (a board that rebooted forgets the interval) is asked again."""
    be, clk, ref = setup()
    ref.handle(Received(clk.t, hb(42, 3)))
    asked = [clk.t]
    for _ in range(400):
        clk.t += 0.1
        n = len(be.of("COMMAND_LONG"))
        ref.poll()
        if len(be.of("COMMAND_LONG")) > n:
            asked.append(clk.t)
    assert len(asked) == MAX_ASKS
    assert min(b - a for a, b in itertools.pairwise(asked)) >= REASK_S - 1e-9
    assert ref.handle(Received(clk.t, pressure(42)))
    clk.t += SILENT_AFTER_S + 0.1
    n = len(be.of("COMMAND_LONG"))
    ref.poll()
    assert len(be.of("COMMAND_LONG")) == n + 1
    assert [t for _, t in ref.pop_events()][-1].startswith("ref silent")


def test_other_systems_on_the_reference_link_are_counted_not_used() -> None:
    _be, clk, ref = setup()
    assert ref.handle(Received(clk.t, pressure(99)))
    ref.handle(Received(clk.t, hb(5, 12)))  # another board after the reference was found
    assert not ref.handle(Received(clk.t, pressure(5)))
    assert ref.system == (99, 1) and ref.autopilot is None and ref.ignored == 1
