"""The one pipeline's selection rules, with pymavlink message objects fed in arrival order
(as the live companion does) through the real estimator."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import fixture_tlogs
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.io.tlog import TlogReader
from companion.mavlink import message
from companion.output.track import TrackRecorder
from companion.pipeline import Pipeline
from companion.pipeline.authority import Identity, RoleLimits

G = 9.80665


class Msg:
    """A pymavlink message with the sender set (as pymavlink's parser leaves it)."""

    def __init__(self, name: str, sysid: int = 1, compid: int = 1, **fields: object) -> None:
        self.m = message(name, **fields)
        link = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.m.pack(link)  # sets the header (srcSystem, srcComponent)

    def __call__(self) -> object:
        return self.m


def flight(pipe: Pipeline, seconds: float = 3.0, *, imu: tuple[str, ...] = ("HIGHRES_IMU",),
           imu_sysid: int = 1, extra: list | None = None, t0: float = 100.0,
           recv0: float = 5000.0, baro_repeat: bool = False, autopilot: int = 12) -> None:
    """A vehicle at rest: IMU 100 Hz, attitude 50 Hz, barometer 10 Hz, heartbeat 1 Hz."""
    n = int(seconds * 100)
    for i in range(n):
        tv = i * 0.01
        recv = recv0 + tv + 0.002
        for name in imu:
            if name == "HIGHRES_IMU":
                m = Msg(name, imu_sysid, time_usec=round((t0 + tv) * 1e6), zacc=-G,
                        fields_updated=0x3F)
            else:
                m = Msg(name, imu_sysid, time_boot_ms=round((t0 + tv) * 1e3), zacc=-1000)
            pipe.feed(recv, m())
        if i % 2 == 0:
            pipe.feed(recv, Msg("ATTITUDE", time_boot_ms=round((t0 + tv) * 1e3))())
        if i % 10 == 0:
            p = 1000.0 + 0.001 * i
            pipe.feed(recv, Msg("SCALED_PRESSURE", time_boot_ms=round((t0 + tv) * 1e3),
                                press_abs=p, temperature=2000)())
            if baro_repeat:
                pipe.feed(recv + 0.05, Msg("SCALED_PRESSURE",
                                           time_boot_ms=round((t0 + tv + 0.05) * 1e3),
                                           press_abs=p, temperature=2000)())
        if i % 100 == 0:
            pipe.feed(recv, Msg("HEARTBEAT", type=2, autopilot=autopilot, base_mode=81)())
        for when, msg in extra or []:
            if when == i:
                pipe.feed(recv, msg)
    pipe.end_of_input()


def test_best_imu_only_one_stream() -> None:
    pipe = Pipeline()
    flight(pipe, imu=("RAW_IMU", "SCALED_IMU2", "SCALED_IMU", "HIGHRES_IMU"))
    s = pipe.summary()
    assert s["imu"] == "HIGHRES_IMU" and s["autopilot"] == "px4"
    used = {x["type"]: x["used"] for x in s["streams"]}
    assert used["RAW_IMU"] == used["SCALED_IMU"] == used["SCALED_IMU2"] == 0
    assert used["HIGHRES_IMU"] > 250
    assert s["counters"]["other_imu_stream"] == 3 * 300


def test_scaled_imu_beats_raw_imu() -> None:
    pipe = Pipeline()
    flight(pipe, imu=("RAW_IMU", "SCALED_IMU3", "SCALED_IMU"))
    assert pipe.summary()["imu"] == "SCALED_IMU"


def test_vehicle_is_the_system_sending_imu() -> None:
    pipe = Pipeline()
    # another system's IMU arrives too: ignored and counted
    other = [(i, Msg("HIGHRES_IMU", 9, time_usec=i * 10_000, zacc=-G)()) for i in range(50)]
    flight(pipe, extra=other)
    assert pipe.sel.vehicle == (1, 1)
    assert pipe.counters.other_system_imu == 50
    pipe = Pipeline(vehicle_sysid=9)
    flight(pipe, extra=other)
    assert pipe.sel.vehicle == (9, 1) and pipe.counters.other_system_imu > 250


def test_baro_repeats_are_skipped_and_counted_from_ardupilot() -> None:
    """ArduPilot streams its 10 Hz barometer at 20 Hz: a repeat is no new reading."""
    pipe = Pipeline()
    flight(pipe, baro_repeat=True, autopilot=3)
    assert pipe.counters.baro_repeats == 30
    assert pipe.est.stats.baro_used + pipe.est.stats.baro_rejected <= 30


def test_baro_repeats_from_px4_are_real_readings() -> None:
    """PX4 sends each reading once: an equal value is a quantised reading, fused."""
    pipe = Pipeline()
    flight(pipe, baro_repeat=True, autopilot=12)
    assert pipe.counters.baro_repeats <= 1  # before the first HEARTBEAT names the autopilot
    assert pipe.est.stats.baro_used > 40


def _ref(i: int, own_ms: int, p: float = 1000.0, sysid: int = 2) -> tuple[int, object]:
    return (i, Msg("SCALED_PRESSURE", sysid, time_boot_ms=own_ms, press_abs=p,
                   temperature=1500)())


def test_reference_time_is_its_arrival_on_the_vehicle_clock() -> None:
    """A reference whose own time_boot_ms is nonsense is still placed by its arrival."""
    # no probation: every reference sample is checked for its time
    pipe = Pipeline(identity=Identity(auto_reference=True,
                                      limits=RoleLimits(reference_probation_s=0.0)))
    got: list[float] = []
    real = pipe.est.reference

    def spy(t: float, p: float, temp: float | None = None) -> bool:
        got.append(t)
        return real(t, p, temp)

    pipe.est.reference = spy  # type: ignore[method-assign]
    refs = [_ref(i, own_ms=999_999_000 - i, p=1000.0 + 0.0001 * i) for i in range(60, 300, 10)]
    flight(pipe, extra=refs)
    assert pipe.sel.reference == ("SCALED_PRESSURE", 2, 1)
    # arrival recv0 + i·0.01 + 0.002 maps to vehicle time t0 + i·0.01 (same min latency)
    assert got == pytest.approx([100.0 + i * 0.01 for i in range(60, 300, 10)], abs=0.003)
    assert pipe.est.stats.reference_used > 0


def test_reference_off_and_reference_sysid() -> None:
    refs = [_ref(i, 0, p=1000.0 + 0.0001 * i) for i in range(60, 300, 10)]
    pipe = Pipeline(use_reference=False)
    flight(pipe, extra=refs)
    assert pipe.sel.reference is None and pipe.counters.reference_ignored == len(refs)
    pipe = Pipeline(reference_sysid=3)
    flight(pipe, extra=refs + [_ref(i, 0, p=990.0 + 0.0001 * i, sysid=3)
                               for i in range(65, 300, 10)])
    assert pipe.sel.reference == ("SCALED_PRESSURE", 3, 1)
    assert pipe.counters.reference_ignored == len(refs)


def test_vehicle_second_barometer_is_not_a_reference() -> None:
    pipe = Pipeline()
    second = [(i, Msg("SCALED_PRESSURE2", 1, time_boot_ms=round((100 + i * 0.01) * 1e3),
                      press_abs=999.0 + 0.001 * i, temperature=2100)())
              for i in range(0, 300, 10)]
    flight(pipe, extra=second)
    assert pipe.sel.baro == ("SCALED_PRESSURE", 1, 1) and pipe.sel.reference is None
    assert pipe.counters.other_baro_stream == 30


def test_a_log_shorter_than_the_selection_window() -> None:
    pipe = Pipeline()
    flight(pipe, seconds=0.3)
    assert pipe.sel.imu == ("HIGHRES_IMU", 1, 1)
    assert pipe.est.stats.imu_used > 20


def test_another_autopilot_is_no_reference() -> None:
    """A second vehicle (IMU data, autopilot HEARTBEAT) sending SCALED_PRESSURE is not a
    ground reference — even when its barometer was heard first."""
    stranger = [_ref(i, 0, p=1001.0 + 0.0001 * i, sysid=7) for i in range(60, 300, 10)]
    stranger += [(i, Msg("HIGHRES_IMU", 7, time_usec=i, zacc=-G)()) for i in range(100, 110)]
    pipe = Pipeline()
    flight(pipe, extra=stranger)
    assert pipe.sel.reference is None and pipe.counters.reference_revoked == 1
    pipe = Pipeline()
    flight(pipe, extra=stranger + [_ref(i, 0, p=1000.0 + 0.0001 * i) for i in range(62, 300, 10)])
    assert pipe.sel.reference == ("SCALED_PRESSURE", 2, 1)


# ------------------------------------------------------------------ the replay's batch entry

def _replayed(path: object, batch: bool) -> tuple[dict, str]:
    """(the recorded track, the summary as JSON) of a tlog fed one message at a time
    through :meth:`Pipeline.feed` (the reference) or in one :meth:`Pipeline.feed_records`."""
    rec = TrackRecorder(keep=True)
    pipe = Pipeline(on_imu=rec)
    reader = TlogReader(path, Pipeline.wanted_types())  # type: ignore[arg-type]
    pipe.plan_hook = reader.set_plan
    if batch:
        pipe.feed_records(reader, rec)
    else:
        for m in reader:
            rec.recv_t = m[-1]
            pipe.feed(m[-1], m)
    pipe.end_of_input()
    return rec.columns(), json.dumps(pipe.summary(), default=str, sort_keys=True)


@pytest.mark.parametrize("name", ["faults.tlog", "ardupilot_ref.tlog", "px4_noref.tlog"])
def test_feed_records_is_feed_per_message(name: str) -> None:
    path = next((p for p in fixture_tlogs() if p.name == name), None)
    if path is None:
        pytest.skip("sitl_fixtures not recorded yet")
    cols_ref, summary_ref = _replayed(path, batch=False)
    cols, summary = _replayed(path, batch=True)
    assert summary == summary_ref
    assert cols.keys() == cols_ref.keys() and len(cols["time_s"]) > 0
    for k in cols:
        np.testing.assert_array_equal(cols[k], cols_ref[k], err_msg=k)
