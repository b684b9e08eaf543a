"""No step sent as healthy, on the simulated autopilot over 127.0.0.1: a lasting
vehicle-barometer step the IMU did not see is held as a barometer fault (said in
STATUSTEXT), and the height the autopilot keeps never jumps by it."""

from __future__ import annotations

import pytest
from sessions import run_session

from companion.simulated.scenario import Fault

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_lasting_baro_step_is_held_not_sent(flavour: str):
    s = run_session("pymavlink", flavour, duration=18.0, overrides={"output.rate_hz": 30.0},
                    faults=[Fault("baro_spike", 8.0, 30.0, -500.0)])  # −5 hPa: +42 m
    c = s.sim.checker
    tm = c.finish()
    assert c.violations == {}
    assert [r for r in c.accepted if r.t_vehicle > 12.0], "silenced by the fault"
    assert tm.steps == 0 and tm.max_step_m < 0.5, tm
    assert s.comp.gate.stats.step_trips == 0  # the estimator held it: the guard had no work
    errs = [abs(r.height_m - r.truth_m) for r in c.accepted if r.t_vehicle > 8.0]
    assert max(errs) < 2.0  # the 42 m the barometer claims never reached the autopilot
    assert any(t.startswith("baro fault") for t in s.comp.statustexts)
