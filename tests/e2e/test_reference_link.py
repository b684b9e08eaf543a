"""A reference barometer on a link of its own works out of the box: found, asked for its
pressure, shown by its real identity and rate, and a silent or refusing one is named."""

from __future__ import annotations

import pytest
from sessions import run_session

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_a_board_that_streams_only_when_asked() -> None:
    """An ArduPilot board on the ground streams nothing until its rate is set: the
    companion asks with SET_MESSAGE_INTERVAL and uses what comes."""
    s = run_session("pymavlink", "px4", duration=16.0, separate_reference=True,
                    sim_kwargs={"reference_mode": "on_request"},
                    overrides={"output.rate_hz": 20.0})
    assert ("SCALED_PRESSURE", 10.0) in s.sim.stats.reference_requests
    assert s.comp.pipeline.est.stats.reference_used > 20
    ref = s.comp.ref_link
    assert ref.system == (2, 1) and ref.autopilot == 3
    line = s.comp.status_text()
    assert "(sys 2 comp 1 (own link))" in line and "250" not in line
    assert s.comp.pipeline.summary()["reference"] == "SCALED_PRESSURE sys 2 comp 1 (own link)"
    assert s.sim.checker.violations == {}
    assert not [t for t in s.comp.statustexts if t.startswith("ref:")]  # no warning


def test_a_board_that_refuses_is_named_with_the_parameter_to_set() -> None:
    s = run_session("pymavlink", "px4", duration=14.0, separate_reference=True,
                    sim_kwargs={"reference_mode": "refuse"},
                    overrides={"output.rate_hz": 20.0})
    assert s.comp.pipeline.est.stats.reference_used == 0
    said = " | ".join(s.sim.stats.statustext)
    assert "MAVn_RAW_SENS" in said
    assert s.sim.stats.statustext_bad_chunks == 0
    assert s.comp.ref_link.refused
