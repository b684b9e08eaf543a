"""The library API (companion.api.HeightFuse): messages in (pymavlink objects, dicts,
MavlinkDirect JSON), estimates, health and encoded output fields out; and one of the
runnable examples against the simulated autopilot."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import EXAMPLES, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.api import HeightFuse
from companion.config import AppConfig
from companion.io.mavsdk_json import DirectMessage, fields_to_json, message_from_json
from companion.mavlink import READ_TYPES
from fusion.samples import Health

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav


def _hdr(m: Any, sysid: int = 1, compid: int = 1) -> Any:
    m._header = mav.MAVLink_header(m.id, srcSystem=sysid, srcComponent=compid)
    return m


def stream(seconds: float, autopilot: int = 12, offset: float = 500.0,
           reference: bool = False) -> Iterator[tuple[float, Any]]:
    """A vehicle at rest 2 m above its EKF origin: HIGHRES_IMU 200 Hz, ATTITUDE 100 Hz,
    SCALED_PRESSURE 50 Hz (deterministic ±0.3 Pa ripple), LOCAL_POSITION_NED 10 Hz,
    HEARTBEAT 1 Hz; arrival = vehicle time + offset + 1 ms. ``reference``: a second system's
    SCALED_PRESSURE at 5 Hz."""
    for k in range(int(seconds * 200)):
        t = k / 200.0
        r = offset + t + 0.001
        if k % 200 == 0:
            yield r, _hdr(mav.MAVLink_heartbeat_message(2, autopilot, 0, 0, 3, 3))
        if k % 20 == 0:
            yield r, _hdr(mav.MAVLink_local_position_ned_message(int(t * 1e3), 0.5, -0.25,
                                                                 -2.0, 0.0, 0.0, 0.0))
        if k % 2 == 0:
            yield r, _hdr(mav.MAVLink_attitude_message(int(t * 1e3), 0.01, -0.02, 0.5, 0.0,
                                                       0.0, 0.0))
        if k % 4 == 0:
            p = 1013.25 + 0.003 * math.sin(0.7 * k)
            yield r, _hdr(mav.MAVLink_scaled_pressure_message(int(t * 1e3), p, 0.0, 2000, 0))
        if reference and k % 40 == 10:
            p_ref = 1000.0 + 1e-5 * k  # a new value each time (repeats are not new samples)
            yield r, _hdr(mav.MAVLink_scaled_pressure_message(int(t * 1e3), p_ref, 0.0, 1500,
                                                              0), sysid=2)
        yield r, _hdr(mav.MAVLink_highres_imu_message(int(t * 1e6), 0.0, 0.0, -9.80665, 0.0,
                                                      0.0, 0.0, 0.2, 0.0, 0.4, 1013.25, 0.0,
                                                      0.0, 20.0, 0x1FFF, 0))


def run(hf: HeightFuse, items: Iterator[tuple[float, Any]], as_: str = "object") -> list[Any]:
    out = []
    for r, msg in items:
        if as_ == "dict":
            d = msg.to_dict()
            e = hf.feed(d, r, sysid=msg.get_srcSystem(), compid=msg.get_srcComponent())
        elif as_ == "json":
            d = msg.to_dict()
            name = d.pop("mavpackettype")
            js = json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v)
                             for k, v in d.items()})
            e = hf.feed_json(name, js, msg.get_srcSystem(), msg.get_srcComponent(), r)
        else:
            e = hf.feed(msg, r)
        if e is not None:
            out.append(e)
    return out


def test_estimates_health_and_px4_output() -> None:
    hf = HeightFuse()
    first = list(stream(0.2))
    assert run(hf, iter(first)) == [] or hf.output(now=first[-1][0]) is None
    assert hf.why_silent(first[-1][0]) is not None  # silent before converging
    ests = run(hf, stream(20.0, offset=500.0))
    assert len(ests) > 3000  # one per IMU sample used
    now = 500.0 + 20.0
    assert hf.autopilot == "px4" and hf.output_type == "odometry"
    assert hf.health(now).healthy and hf.health(now) & Health.CONVERGED
    assert hf.health(now + 5.0) & Health.IMU_TIMEOUT  # no IMU for 5 s: timed out
    assert hf.why_silent(now) is None
    out = hf.output(now=now)
    assert out is not None and out.name == "ODOMETRY"
    # the same output gate as `heightfuse run`: PX4's minimum interval between stamps
    assert hf.output(now=now) is None and hf.gate.stats.too_soon + hf.gate.stats.behind >= 1
    f = out.fields
    assert (f["frame_id"], f["child_frame_id"], f["estimator_type"]) == (1, 12, 2)
    assert (f["x"], f["y"]) == (0.5, -0.25)  # the autopilot's own x, y echoed (finite)
    assert f["z"] == pytest.approx(-2.0, abs=0.05)  # datum taken from LOCAL_POSITION_NED
    sigma = hf.estimate.height_std_m
    assert f["pose_covariance"][11] == pytest.approx(sigma**2, rel=1e-6)
    assert math.isfinite(f["pose_covariance"][0]) and math.isfinite(f["pose_covariance"][6])
    # stamped with the newest IMU sample's arrival-clock time, never after its arrival
    assert f["time_usec"] <= int(hf.gate.last_imu_rx * 1e6)
    assert f["time_usec"] == pytest.approx((500.0 + 19.995 + 0.001) * 1e6, abs=3000)
    # an input pause is bridged with a prediction whose σ grows, within its bounds
    bridged = hf.output(now=now + 0.5)
    assert bridged is not None
    assert bridged.fields["pose_covariance"][11] > f["pose_covariance"][11]
    assert bridged.fields["time_usec"] == pytest.approx((now + 0.5) * 1e6, abs=6000)  # to now
    # a real loss (beyond output.bridge_max_s) stops the output
    assert hf.output(now=now + 2.5) is None
    assert hf.why_silent(now + 2.5) == "no IMU data for 2.5 s"


def test_ardupilot_and_distance_output() -> None:
    hf = HeightFuse()
    run(hf, stream(10.0, autopilot=3))
    now = 510.0
    out = hf.output(now=now)
    assert out is not None and out.name == "ODOMETRY"
    f = out.fields
    assert (f["frame_id"], f["child_frame_id"], f["estimator_type"]) == (20, 12, 3)
    sigma = hf.estimate.height_std_m
    noise = (f["pose_covariance"][0] ** 2 + f["pose_covariance"][6] ** 2
             + f["pose_covariance"][11] ** 2) ** (1 / 3)
    assert noise == pytest.approx(sigma, rel=1e-6)  # what ArduPilot will read
    hf_d = HeightFuse(autopilot="ardupilot", output="distance")
    run(hf_d, stream(10.0, autopilot=3))
    d = hf_d.output(now=now)
    assert d is not None and d.name == "DISTANCE_SENSOR"
    assert d.fields["orientation"] == 25 and d.fields["current_distance"] == pytest.approx(
        200, abs=5)


def test_dict_and_json_input_give_the_same_estimates() -> None:
    results = []
    for as_ in ("object", "dict", "json"):
        hf = HeightFuse()
        ests = run(hf, stream(4.0), as_)
        results.append([(e.t, e.height_m, e.height_std_m) for e in ests])
        assert hf.undecodable == 0
    assert results[0] == results[1] == results[2]
    assert len(results[0]) > 700


def test_mavsdk_message_object() -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    hf = HeightFuse()
    n = 0
    for r, msg in stream(2.0):
        d = msg.to_dict()
        name = d.pop("mavpackettype")
        mm = MavlinkMessage(name, msg.get_srcSystem(), msg.get_srcComponent(), 0, 0,
                            json.dumps({k: (None if isinstance(v, float) and math.isnan(v)
                                            else v) for k, v in d.items()}))
        n += hf.feed(mm, r) is not None  # feed() recognises MavlinkMessage
    assert n > 300 and hf.pipeline.sel.imu == ("HIGHRES_IMU", 1, 1)


def test_reference_from_elsewhere_and_bad_input() -> None:
    hf = HeightFuse()
    assert hf.reference(499.0, 100_000.0) is False  # no vehicle clock yet
    run(hf, stream(3.0))
    used = sum(hf.reference(500.0 + 0.2 * i + 0.01, 100_000.0 - 0.01 * i, 12.0)
               for i in range(3, 15))
    assert used == 12 and hf.estimator.stats.reference_used == 12
    assert hf.feed({"no": "name"}, 503.0) is None
    assert hf.feed({"message_name": "ATTITUDE", "roll": "abc"}, 503.0) is None
    assert hf.feed_json("ATTITUDE", "{not json", 1, 1, 503.0) is None
    assert hf.undecodable == 3
    with pytest.raises(ValueError):
        HeightFuse(autopilot="betaflight")
    with pytest.raises(TypeError):
        HeightFuse(config="defaults")  # type: ignore[arg-type]


def test_reference_on_the_link_is_used_only_when_named() -> None:
    hf = HeightFuse(AppConfig())
    run(hf, stream(6.0, reference=True))
    assert hf.pipeline.sel.reference is None  # system 2 was not named
    assert hf.pipeline.identity.candidates.get(2, 0) > 0
    cfg = AppConfig()
    cfg.link.reference_sysid = 2
    hf = HeightFuse(cfg)
    run(hf, stream(6.0, reference=True))
    assert hf.pipeline.sel.reference == ("SCALED_PRESSURE", 2, 1)
    assert hf.estimator.stats.reference_used > 10  # after its probation
    assert hf.pipeline.counters.reference_held > 0
    assert hf.summary()["api"]["messages"] > 0


# --- MAVLink as JSON (MavlinkDirect) <-> pymavlink objects ----------------------------------
def test_message_from_json_is_a_pymavlink_message() -> None:
    js = ('{"message_id":31,"message_name":"ATTITUDE_QUATERNION","pitchspeed":0.0,"q1":1.0,'
          '"q2":0.0,"q3":0.0,"q4":0.0,"repr_offset_q":[null,null,null,null],"rollspeed":0.0,'
          '"time_boot_ms":54,"yawspeed":null}')
    m = message_from_json("ATTITUDE_QUATERNION", 3, 1, js)
    assert isinstance(m, mav.MAVLink_attitude_quaternion_message)
    assert (m.get_type(), m.get_srcSystem(), m.get_srcComponent()) == ("ATTITUDE_QUATERNION", 3, 1)
    assert m.time_boot_ms == 54 and m.q1 == 1.0 and math.isnan(m.yawspeed)
    assert len(m.repr_offset_q) == 4 and all(math.isnan(v) for v in m.repr_offset_q)
    unknown = message_from_json("SOMETHING_NEW", 1, 1, '{"message_id":60000,"a":1,"b":null}')
    assert isinstance(unknown, DirectMessage) and unknown.a == 1 and math.isnan(unknown.b)
    assert unknown.get_type() == "SOMETHING_NEW" and unknown.get_msgId() == 60000
    with pytest.raises(ValueError):
        message_from_json("ATTITUDE", 1, 1, "{not json")
    with pytest.raises(ValueError):
        message_from_json("ATTITUDE", 1, 1, '{"roll": "abc"}')


HOSTILE_JSON = [
    '{"time_boot_ms": Infinity}',  # an integer field ±inf (Python's json reads it)
    '{"time_boot_ms": -1e400}',
    '{"roll": [1, 2]}',
    '{"roll": {"a": 1}}',
    '{"time_boot_ms": 1.5}',
    '{"roll": ' + "9" * 400 + "}",  # an integer too large for a float
    "[" * 100_000 + "]" * 100_000,  # deeper than the parser recurses
    '"just a string"',
]


@pytest.mark.parametrize("js", HOSTILE_JSON, ids=range(len(HOSTILE_JSON)))
def test_hostile_json_is_a_value_error(js: str) -> None:
    """What a peer or a bug can put in MavlinkDirect's JSON: only ValueError comes out (the
    MAVSDK backend counts it as a bad frame), never OverflowError, TypeError or
    RecursionError."""
    with pytest.raises(ValueError):
        message_from_json("ATTITUDE", 1, 1, js)


@pytest.mark.parametrize("mid", ["Infinity", "[31]", '"x"', "true", "1e30", "-3"])
def test_a_hostile_message_id_is_not_an_id(mid: str) -> None:
    """``message_id`` is informational: what is not a MAVLink id is -1, never a crash."""
    m = message_from_json("SOMETHING_NEW", 1, 1, f'{{"message_id": {mid}, "a": 1}}')
    assert isinstance(m, DirectMessage) and m.get_msgId() == -1 and m.a == 1
    att = message_from_json("ATTITUDE", 1, 1, f'{{"message_id": {mid}, "roll": 0.5}}')
    assert att.roll == 0.5


_FIELD_NAMES = {"message_id"} | {
    f for n in READ_TYPES
    for f in getattr(mav, f"MAVLink_{n.lower()}_message", mav.MAVLink_heartbeat_message).fieldnames}
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner,
                                                                max_size=3),
    max_leaves=8)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from([*READ_TYPES, "HEARTBEAT", "TIMESYNC", "UNKNOWN_ONE"]),
       fields=st.dictionaries(st.sampled_from(sorted(_FIELD_NAMES)), JSON_VALUES, max_size=10))
def test_any_json_fields_give_a_message_or_a_value_error(name: str, fields: dict) -> None:
    """Fields of the messages the companion reads, each given any JSON value: a message or a
    ValueError; and what comes out, fed to the estimator's pipeline, never raises."""
    try:
        m = message_from_json(name, 1, 1, json.dumps(fields))
    except ValueError:
        return
    hf = HeightFuse()
    hf.feed(m, 1.0)


def test_hostile_dicts_and_ids_are_counted() -> None:
    """The dict and JSON inputs of :meth:`HeightFuse.feed`: ids that are no MAVLink ids and
    JSON nested too deep are counted as undecodable, not raised."""
    hf = HeightFuse()
    bad_ids: list[Any] = ["x", math.inf, 300, -1, [1], 1.5, True, None]
    for sid in bad_ids:
        assert hf.feed({"message_name": "ATTITUDE", "system_id": sid}, 1.0) is None
    assert hf.feed({"message_name": "ATTITUDE"}, 1.0, sysid=256) is None
    assert hf.feed_json("ATTITUDE", "[" * 100_000 + "]" * 100_000, 1, 1, 1.0) is None
    assert hf.undecodable == len(bad_ids) + 2
    assert hf.feed({"message_name": "ATTITUDE", "system_id": "7", "roll": 0.1}, 1.0) is None
    assert hf.undecodable == len(bad_ids) + 2  # "7" is an id: decoded (no IMU: no estimate)


def test_fields_checked_before_sending() -> None:
    ok = fields_to_json("STATUSTEXT", {"severity": 6, "text": b"hi\0\0"})
    assert ok == '{"severity": 6, "text": "hi"}'
    assert '"x": null' in fields_to_json("LOCAL_POSITION_NED", dict(
        time_boot_ms=1, x=math.nan, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0))
    with pytest.raises(ValueError, match="unknown MAVLink message"):
        fields_to_json("NOT_A_MESSAGE", {})
    with pytest.raises(ValueError, match="unknown field"):
        fields_to_json("STATUSTEXT", {"severity": 6, "text": "x", "bogus": 1})
    with pytest.raises(ValueError, match="missing field"):
        fields_to_json("STATUSTEXT", {"text": "x"})
    with pytest.raises(ValueError, match="integer"):
        fields_to_json("STATUSTEXT", {"severity": 6.5, "text": "x"})
    with pytest.raises(ValueError, match="at most 4"):
        fields_to_json("ATTITUDE_QUATERNION", dict(time_boot_ms=0, q1=1.0, q2=0.0, q3=0.0,
                                                   q4=0.0, rollspeed=0.0, pitchspeed=0.0,
                                                   yawspeed=0.0, repr_offset_q=[0.0] * 5))


@pytest.mark.slow
@pytest.mark.e2e
@pytest.mark.parametrize("example", ["embed_pymavlink.py", "embed_mavsdk.py"])
def test_example_runs_against_the_simulated_autopilot(example: str) -> None:
    """The examples, briefly, against companion.simulated: heights are printed, sent,
    and accepted by the simulated autopilot's acceptance rules."""
    if example == "embed_mavsdk.py":
        pytest.importorskip("mavsdk")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / example), "--sim", "--duration", "7",
         "--send"], capture_output=True, text=True, timeout=90, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert any(line.startswith("height ") for line in lines)
    last = lines[-1]
    assert last.startswith("simulated autopilot: accepted")
    accepted = int(last.split("accepted ")[1].split()[0])
    refused = int(last.split("refused ")[1].split()[0])
    assert accepted > 10 and refused == 0
