"""The randomised population of the accuracy benchmark.

A member is fully determined by ``(family, seed)``: :func:`draw` gives its parameters
(:class:`MemberParams`), :func:`build` the simulated :class:`~fusion.sim.dataset.Dataset`
(through :func:`fusion.sim.simulate.simulate` and :mod:`fusion.sim.recording`), and
:func:`member` both. :func:`population` lists the members of an N-member draw: the families
in turn, seeds 0, 1, 2, … within each.

Families are the motions:

* ``table`` — the paper's experiment 1, randomised: a hand-held sensor lifted off a
  1.10 m table, rapid moves, tilts, down to the floor and up high, back on the table;
* ``staircase`` — the paper's experiment 2, randomised: 1–3 flights of stairs (with
  walking sway and landings), squats on top, back down;
* ``multicopter`` — a flight: disarmed rest, arming, take-off, the simulator's flight
  blocks in a random order, landing, disarming.

Each family's members go round its special cases (``seed % len(CASES[family])``), so every
case is in any draw of a few dozen members per family:

* ``plain`` — nothing special;
* ``slow_climb`` — constant-velocity vertical motion (invisible to an accelerometer):
  a slow lift of the sensor, a lift or escalator ride on the staircase, a slow climb and
  descent of the multicopter;
* ``carried_disarmed`` — the multicopter is carried (walking, up or down a slope) while
  disarmed before the flight;
* ``fast_climb`` — a 5–12 m/s climb by 20–60 m and a fast descent;
* ``gap`` — a logging gap of 1–600 s (log-uniform) during which the vehicle moves;
* ``low_rate`` — telemetry at 1–20 Hz: IMU, attitude and barometer at that rate;
* ``moving_start`` — the recording (and the estimator) starts while the vehicle moves.

Every member also draws its sensors (:data:`RANGES` lists the ranges): vehicle barometer
white noise, rate and resolution; a reference barometer or none, its noise relative to the
vehicle's, rate, latency, random packet loss and outages; accelerometer bias, gain error,
noise and bias instability; AHRS inclination error; vibration, prop wash, ground effect and
thermal drift (multicopter); air temperature off the standard atmosphere and die
temperatures above the air (the barometers report their die temperature); weather drift
and a front; GNSS altitude or none; a static calibration before the run or none.

    python -m fusion.sim.population --member staircase:4     # parameters of one member
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from fusion.atmosphere import isa_pressure, normal_gravity
from fusion.sim import recording
from fusion.sim.dataset import Dataset
from fusion.sim.scenarios import (
    FLIGHT_BLOCKS,
    TABLE_HEIGHT_M,
    climb_to,
    landing_time,
    stair_flight,
    walking_sway,
)
from fusion.sim.sensors import MULTICOPTER, PAPER, GnssModel, SensorGrade, VibrationModel
from fusion.sim.simulate import Site, Weather, simulate
from fusion.sim.trajectory import MotionBuilder, Trajectory

FAMILIES = ("table", "staircase", "multicopter")
SPECIAL_CASES = ("slow_climb", "carried_disarmed", "fast_climb", "gap", "low_rate",
                 "moving_start")
_HANDHELD_CASES = ("plain", "slow_climb", "gap", "low_rate", "moving_start")
CASES: dict[str, tuple[str, ...]] = {
    "table": _HANDHELD_CASES,
    "staircase": _HANDHELD_CASES,
    "multicopter": ("plain", "slow_climb", "carried_disarmed", "fast_climb", "gap",
                    "low_rate", "moving_start"),
}

RANGES: dict[str, tuple[float, float]] = {
    "baro_noise_m": (0.05, 1.2),  # log-uniform
    "baro_rate_hz": (7.0, 50.0),
    "baro_resolution_m": (0.01, 0.25),  # log-uniform
    "reference_noise_ratio": (0.3, 1.5),  # × the vehicle barometer's noise
    "reference_rate_hz": (1.0, 20.0),
    "reference_latency_s": (0.02, 1.0),  # lower end 0.02–0.6, upper end +0–0.4
    "reference_loss_prob": (0.0, 0.3),
    "reference_outage_s": (1.0, 60.0),  # 0–3 outages, log-uniform lengths
    "accel_bias_mps2": (0.0, 0.3),  # per axis, random sign
    "accel_gain_error": (0.0, 0.01),  # per axis, random sign
    "accel_noise_mps2": (0.005, 0.05),  # log-uniform, per sample
    "accel_bias_instability": (1e-5, 1e-3),  # m/s²/√s, log-uniform
    "ahrs_tilt_error_max_deg": (0.2, 2.0),
    "vibration_rms_mps2": (0.0, 1.0),  # vertical, at hover (multicopter)
    "air_temperature_offset_k": (-15.0, 15.0),  # from ISA at the site's altitude
    "die_offset_k": (5.0, 25.0),  # both barometers' die above the air
    "weather_pa_per_h": (-250.0, 250.0),
    "front_pa": (-300.0, 300.0),  # in half of the members
    "site_altitude_m": (0.0, 2500.0),
    "imu_rate_hz": (25.0, 200.0),  # log-uniform (hand-held 100–200)
    "low_rate_hz": (1.0, 20.0),  # log-uniform, the low_rate case
    "gap_s": (1.0, 600.0),  # log-uniform, the gap case
    "slow_climb_mps": (0.05, 2.0),  # by family: lift 0.05–0.3, ride 0.1–2, copter 0.1–1
    "fast_climb_mps": (5.0, 12.0),
    "carry_height_m": (-6.0, 6.0),
}
"""Parameter ranges of the draw (uniform unless marked log-uniform)."""


@dataclass(frozen=True)
class MemberParams:
    """Everything drawn for one member (besides the motion details, drawn from the same
    seed when the motion is built). Reproduce a member with ``member(family, seed)``."""

    family: str
    seed: int
    case: str
    # vehicle barometer
    baro_noise_m: float
    baro_rate_hz: float
    baro_resolution_m: float
    baro_die_offset_c: float
    # reference barometer
    reference: bool
    reference_noise_m: float
    reference_rate_hz: float
    reference_resolution_m: float
    reference_latency_s: tuple[float, float]
    reference_loss_prob: float
    reference_outages: tuple[tuple[float, float], ...]  # (start as a share of the record, s)
    reference_die_offset_c: float
    # IMU and AHRS
    imu_rate_hz: float
    accel_noise_mps2: float
    accel_bias_instability: float
    ahrs_tilt_error_max_deg: float
    calibrated: bool
    # airframe (multicopter; zero for a hand-held sensor)
    vibration_rms_mps2: float
    rotor_hz: float
    n_motors: int
    prop_wash_m: float
    ground_effect_m: float
    thermal_drift_m: float  # magnitude at full heating; the simulator draws its sign
    arm_heating_c: float
    heating_tau_s: float
    # site, air and weather
    latitude_deg: float
    altitude_m: float
    air_temperature_c: float
    weather_pa_per_h: float
    front_pa: float
    front_at: float  # share of the record
    front_tau_s: float
    # GNSS
    gnss: GnssModel | None
    # the special case's own numbers (empty for plain)
    special: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.family}:{self.seed}"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["name"] = self.name
        return d

    def summary(self) -> str:
        """One line with the parameters that matter most when reading a result."""
        ref = (f"ref σ {self.reference_noise_m:.2f} m @{self.reference_rate_hz:.0f} Hz "
               f"lat {self.reference_latency_s[1]:.2f} s loss {self.reference_loss_prob:.0%}"
               f"{' +outages' if self.reference_outages else ''}"
               if self.reference else "no ref")
        sp = " ".join(f"{k}={v:.3g}" for k, v in self.special.items())
        return (f"{self.case}{' ' + sp if sp else ''}; baro σ {self.baro_noise_m:.2f} m "
                f"@{self.baro_rate_hz:.0f} Hz res {self.baro_resolution_m:.2f}; {ref}; "
                f"IMU {self.imu_rate_hz:.0f} Hz σ {self.accel_noise_mps2:.3f}"
                f"{' cal' if self.calibrated else ''}; vib {self.vibration_rms_mps2:.2f}; "
                f"air {self.air_temperature_c:.1f} °C; weather {self.weather_pa_per_h:+.0f} Pa/h"
                f"{f' front {self.front_pa:+.0f} Pa' if self.front_pa else ''}"
                f"{'; GNSS' if self.gnss is not None else ''}")


@dataclass
class Member:
    params: MemberParams
    dataset: Dataset


# ------------------------------------------------------------------------------ draw
def _rng(family: str, seed: int, stream: int) -> np.random.Generator:
    ss = np.random.SeedSequence([FAMILIES.index(family), int(seed), stream])
    return np.random.Generator(np.random.PCG64(ss))


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _u(rng: np.random.Generator, key: str) -> float:
    lo, hi = RANGES[key]
    return float(rng.uniform(lo, hi))


def _special(rng: np.random.Generator, family: str, case: str) -> dict[str, float]:
    if case == "slow_climb":
        lo, hi = {"table": (0.05, 0.3), "staircase": (0.1, 2.0),
                  "multicopter": (0.1, 1.0)}[family]
        return {"speed_mps": float(rng.uniform(lo, hi))}
    if case == "carried_disarmed":
        return {"carry_dh_m": _u(rng, "carry_height_m"), "carry_s": float(rng.uniform(10, 40))}
    if case == "fast_climb":
        return {"speed_mps": _u(rng, "fast_climb_mps"), "climb_m": float(rng.uniform(20, 60))}
    if case == "gap":
        return {"gap_s": _loguniform(rng, *RANGES["gap_s"])}
    if case == "low_rate":
        return {"rate_hz": _loguniform(rng, *RANGES["low_rate_hz"])}
    if case == "moving_start":
        return {"start_after_s": float(rng.uniform(0.5, 4.0))}
    return {}


def draw(family: str, seed: int) -> MemberParams:
    """The parameters of member ``(family, seed)`` (deterministic)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (one of {', '.join(FAMILIES)})")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    cases = CASES[family]
    case = cases[seed % len(cases)]
    rng = _rng(family, seed, 0)
    copter = family == "multicopter"
    baro_noise = _loguniform(rng, *RANGES["baro_noise_m"])
    baro_rate = _u(rng, "baro_rate_hz")
    res = _loguniform(rng, *RANGES["baro_resolution_m"])
    air_offset = _u(rng, "air_temperature_offset_k")
    altitude = _u(rng, "site_altitude_m")
    air_c = 15.0 - 0.0065 * altitude + air_offset
    has_ref = bool(rng.random() < 0.6)
    ref_noise = baro_noise * _u(rng, "reference_noise_ratio")
    lat_lo = float(rng.uniform(0.02, 0.6))
    n_out = int(rng.integers(0, 4)) if rng.random() < 0.5 else 0
    outages = tuple((float(rng.uniform(0.1, 0.9)), _loguniform(rng, *RANGES["reference_outage_s"]))
                    for _ in range(n_out))
    if copter:
        imu_rate = _loguniform(rng, *RANGES["imu_rate_hz"])
    else:
        imu_rate = float(rng.uniform(100.0, 200.0))
    special = _special(rng, family, case)
    if case == "low_rate":
        imu_rate = special["rate_hz"]
        baro_rate = min(baro_rate, imu_rate)
    gnss = None
    if rng.random() < (0.5 if copter else 0.15):
        corr = float(rng.uniform(0.3, 2.0))
        gnss = GnssModel(rate_hz=float(rng.uniform(1.0, 10.0)), correlated_m=corr,
                         tau_s=float(rng.uniform(30.0, 300.0)),
                         white_m=float(rng.uniform(0.1, 0.8)),
                         vacc_factor=float(rng.uniform(0.7, 2.0)))
    front = float(rng.uniform(*RANGES["front_pa"])) if rng.random() < 0.5 else 0.0
    return MemberParams(
        family=family, seed=int(seed), case=case,
        baro_noise_m=baro_noise, baro_rate_hz=baro_rate, baro_resolution_m=res,
        baro_die_offset_c=_u(rng, "die_offset_k"),
        reference=has_ref, reference_noise_m=ref_noise,
        reference_rate_hz=_u(rng, "reference_rate_hz"),
        reference_resolution_m=_loguniform(rng, 0.005, 0.1),
        reference_latency_s=(lat_lo, lat_lo + float(rng.uniform(0.0, 0.4))),
        reference_loss_prob=_u(rng, "reference_loss_prob"),
        reference_outages=outages,
        reference_die_offset_c=_u(rng, "die_offset_k"),
        imu_rate_hz=imu_rate,
        accel_noise_mps2=_loguniform(rng, *RANGES["accel_noise_mps2"]),
        accel_bias_instability=_loguniform(rng, *RANGES["accel_bias_instability"]),
        ahrs_tilt_error_max_deg=_u(rng, "ahrs_tilt_error_max_deg"),
        calibrated=bool(rng.random() < (0.3 if copter else 0.6)),
        vibration_rms_mps2=_u(rng, "vibration_rms_mps2") if copter else 0.0,
        rotor_hz=float(rng.uniform(50.0, 150.0)) if copter else 0.0,
        n_motors=int(rng.choice([4, 6, 8])) if copter else 0,
        prop_wash_m=float(rng.uniform(0.0, 0.4)) if copter else 0.0,
        ground_effect_m=float(rng.uniform(0.0, 0.8)) if copter else 0.0,
        thermal_drift_m=float(rng.uniform(0.0, 1.5)) if copter else 0.0,
        arm_heating_c=float(rng.uniform(5.0, 20.0)) if copter else 0.0,
        heating_tau_s=float(rng.uniform(60.0, 600.0)),
        latitude_deg=float(rng.uniform(-60.0, 60.0)), altitude_m=altitude,
        air_temperature_c=air_c,
        weather_pa_per_h=_u(rng, "weather_pa_per_h"),
        front_pa=front, front_at=float(rng.uniform(0.2, 0.8)),
        front_tau_s=float(rng.uniform(60.0, 600.0)),
        gnss=gnss, special=special,
    )


def population(n: int) -> list[tuple[str, int]]:
    """The first ``n`` members: the families in turn, seeds counting up within each."""
    return [(FAMILIES[k % len(FAMILIES)], k // len(FAMILIES)) for k in range(n)]


def parse_member(text: str) -> tuple[str, int]:
    """``"family:seed"`` → (family, seed), with a clear error."""
    fam, sep, seed = text.partition(":")
    if not sep or fam not in FAMILIES or not seed.isdigit():
        raise ValueError(f"member must be FAMILY:SEED with FAMILY in {FAMILIES}, got {text!r}")
    return fam, int(seed)


# ------------------------------------------------------------------------------ motions
_DEG = math.pi / 180.0


@dataclass
class _Script:
    """A motion and what the recording does to it."""

    traj: Trajectory
    arm: list[tuple[float, int]] | None = None
    gap: tuple[float, float] | None = None
    start_s: float | None = None
    info: dict = field(default_factory=dict)


def _gap(b: MotionBuilder, rng: np.random.Generator, gap_s: float, dh: float,
         move_max_s: float, peak_speed_mps: float) -> tuple[float, float]:
    """The vehicle moves by ``dh`` early in the gap, then holds until the data resume.
    The move takes at least what ``peak_speed_mps`` allows (a rest-to-rest move of
    duration T peaks at 35/16·dh/T): a short gap does not make the vehicle jump — the
    move goes on after the data resume instead."""
    t0 = b.t
    move_s = max(min(gap_s, move_max_s), _SEPTIC_PEAK * abs(dh) / peak_speed_mps)
    if abs(dh) > 1e-6:
        b.move(move_s, up=b.value("up") + dh)
    else:
        b.hold(move_s)
    if gap_s > move_s:
        b.hold(gap_s - move_s)
    return t0, t0 + gap_s


_SEPTIC_PEAK = 35.0 / 16.0  # peak speed × duration / distance of a septic rest-to-rest move
GAP_PEAK_SPEED_MPS = {"table": 1.0, "staircase": 0.6, "multicopter": 4.0}
"""The fastest vertical move in a logging gap: hands, a walker on stairs, a multicopter's
usual descent and climb limits."""


def _up_and_down(b: MotionBuilder, rng: np.random.Generator, speed: float,
                 duration_s: tuple[float, float], ramp_max: float,
                 hold_s: tuple[float, float]) -> None:
    """A steady climb at ``speed``, a pause, the same steady descent."""
    dur = float(rng.uniform(*duration_s))
    ramp = min(ramp_max, dur / 4.0)
    b.cruise(dur, ramp, up=speed)
    b.hold(float(rng.uniform(*hold_s)))
    b.cruise(dur, ramp, up=-speed)


def _table(p: MemberParams, rng: np.random.Generator) -> _Script:
    b = MotionBuilder()
    out: dict = {}
    b.rest(float(rng.uniform(8.0, 20.0)))
    b.move(float(rng.uniform(0.8, 2.0)), up=float(rng.uniform(0.2, 0.5)),
           north=float(rng.uniform(-0.2, 0.2)), pitch=float(rng.uniform(-5, 5)) * _DEG)
    start = b.t + p.special.get("start_after_s", 0.0)
    centre, amp = b.value("up"), float(rng.uniform(0.2, 0.7))
    for i in range(int(rng.integers(4, 11))):
        b.move(float(rng.uniform(0.7, 1.5)), up=centre + (amp if i % 2 == 0 else -amp))
    b.move(1.0, up=centre)
    b.hold(float(rng.uniform(0.5, 2.0)))
    if p.case == "slow_climb":
        _up_and_down(b, rng, p.special["speed_mps"], (4.0, 12.0), 1.0, (0.5, 2.0))
    for axis in ("roll", "pitch"):
        b.move(float(rng.uniform(1.0, 2.0)),
               **{axis: float(rng.choice([-1, 1]) * rng.uniform(5, 20)) * _DEG})
        b.hold(float(rng.uniform(1.0, 3.0)))
        b.move(float(rng.uniform(1.0, 2.0)), **{axis: 0.0})
    gap = None
    if p.case == "gap":
        gap = _gap(b, rng, p.special["gap_s"], float(rng.uniform(-0.8, 0.8)), 4.0,
                   GAP_PEAK_SPEED_MPS["table"])
    b.move(float(rng.uniform(2.0, 4.0)), up=-float(rng.uniform(0.7, 0.95)) * TABLE_HEIGHT_M,
           north=float(rng.uniform(0.2, 0.6)))
    b.move(float(rng.uniform(3.0, 5.0)), up=float(rng.uniform(0.5, 1.0)),
           pitch=float(rng.uniform(-10, 10)) * _DEG)
    b.hold(float(rng.uniform(0.5, 2.0)))
    b.move(float(rng.uniform(1.0, 2.0)), pitch=0.0)
    b.move(float(rng.uniform(2.0, 4.0)), up=0.0, north=0.0, east=0.0)
    b.rest(float(rng.uniform(8.0, 20.0)))
    return _Script(b.build(ground_height=-TABLE_HEIGHT_M), gap=gap,
                   start_s=start if p.case == "moving_start" else None, info=out)


def _walk_stairs(b: MotionBuilder, rng: np.random.Generator, target: float, rise: float,
                 per_flight: int, rate: float, lean: float) -> None:
    """Walk the stairs from the current height to ``target``: flights of up to
    ``per_flight`` steps, a 180° turn on each landing."""
    steps = round((target - b.value("up")) / rise)
    sign = 1.0 if steps >= 0 else -1.0
    steps = abs(steps)
    while steps > 0:
        n = min(steps, per_flight)
        heading = b.value("yaw")
        stair_flight(b, n, sign * rise, 0.28, heading, lean, rate)
        steps -= n
        if steps > 0:
            b.move(2.0, east=b.value("east") + 0.6 * math.cos(heading),
                   yaw=b.value("yaw") + math.pi / 2)
            b.move(1.2, yaw=b.value("yaw") + math.pi / 2)
    b.move(1.2, north=b.value("north") + float(rng.uniform(-0.5, 0.5)))


def _staircase(p: MemberParams, rng: np.random.Generator) -> _Script:
    rise = float(rng.uniform(0.15, 0.19))
    per_flight = int(rng.integers(8, 15))
    n_flights = int(rng.integers(1, 4))
    rate = float(rng.uniform(1.2, 2.0))
    lean = -float(rng.uniform(4.0, 12.0)) * _DEG
    bounce = float(rng.uniform(0.005, 0.02))
    top = rise * per_flight * n_flights
    b = MotionBuilder()
    b.rest(float(rng.uniform(8.0, 15.0)))
    walk0 = b.t
    start = walk0 + p.special.get("start_after_s", 0.0)
    if p.case == "slow_climb":  # a lift or an escalator: standing still, rising steadily
        b.move(2.0, north=1.0)
        walking_sway(b, walk0, b.t, rate, bounce)
        v = p.special["speed_mps"]
        ramp = float(rng.uniform(0.8, 2.5))
        dur = max(2.0 * ramp + 1.0, top / v + ramp)
        b.cruise(dur, ramp, up=top / (dur - ramp))
        b.hold(1.0)
        walk1 = b.t
        b.move(2.0, north=b.value("north") + 1.0)
        walking_sway(b, walk1, b.t, rate, bounce)
    else:
        _walk_stairs(b, rng, top, rise, per_flight, rate, lean)
        walking_sway(b, walk0, b.t, rate, bounce)
    b.rest(float(rng.uniform(8.0, 15.0)))
    h_top = b.value("up")
    for _ in range(int(rng.integers(0, 6))):
        b.move(1.1, up=h_top - 0.4, pitch=-15 * _DEG)
        b.hold(0.3)
        b.move(1.1, up=h_top, pitch=0.0)
        b.hold(0.6)
    b.rest(float(rng.uniform(5.0, 12.0)))
    gap = None
    if p.case == "gap":  # in the gap the walker goes to another floor, or stays
        floors = int(rng.integers(-1, 2))
        gap = _gap(b, rng, p.special["gap_s"], floors * rise * per_flight, 10.0,
                   GAP_PEAK_SPEED_MPS["staircase"])
    walk2 = b.t
    b.move(1.5, yaw=b.value("yaw") + math.pi)
    _walk_stairs(b, rng, 0.0, rise, per_flight, rate, 0.5 * lean)
    walking_sway(b, walk2, b.t, rate, bounce)
    b.rest(float(rng.uniform(8.0, 15.0)))
    return _Script(b.build(), gap=gap, start_s=start if p.case == "moving_start" else None,
                   info={"stair_rise_m": rise, "top_m": top})


def _blocks(b: MotionBuilder, order: list[int], k: int, until: float,
            rest_end: float) -> tuple[MotionBuilder, int]:
    """Append flight blocks (in ``order``, from index ``k``) while the landing still fits
    before ``until``."""
    for _ in range(100):
        trial = b.copy()
        FLIGHT_BLOCKS[order[k % len(order)]](trial)
        k += 1
        low = min((h for t, h in trial.knots["up"] if t > b.t), default=math.inf)
        if low + trial.offsets["up"] < 1.0:
            continue  # a block that would go into the ground is left out
        if trial.t + landing_time(trial.value("up"), rest_end) > until:
            break
        b = trial
    return b, k


def _multicopter(p: MemberParams, rng: np.random.Generator) -> _Script:
    flight_s = float(rng.uniform(90.0, 480.0))
    rest_end = float(rng.uniform(8.0, 15.0))
    carry = p.special.get("carry_dh_m", 0.0)
    # heights relative to the launch point; a carried vehicle starts ``carry`` below it
    b = MotionBuilder(up=-carry)
    b.rest(float(rng.uniform(8.0, 20.0)))
    if p.case == "carried_disarmed":
        t0 = b.t
        b.move(p.special["carry_s"], up=0.0, north=float(rng.uniform(-20, 20)),
               east=float(rng.uniform(-20, 20)))
        walking_sway(b, t0, b.t, float(rng.uniform(1.4, 2.0)), 0.02)
        b.rest(float(rng.uniform(3.0, 10.0)))
    t_arm = b.t
    b.rest(3.0)
    b.move(4.0, up=float(rng.uniform(1.5, 3.0)))
    b.hold(4.0)
    start = None
    if p.case == "moving_start":  # started (restarted) during a steady climb
        v = float(rng.uniform(0.5, 2.0))
        start = b.t + 1.5 + p.special["start_after_s"]
        b.cruise(8.0, 1.5, up=v)
        b.hold(2.0)
    elif p.case == "slow_climb":
        _up_and_down(b, rng, p.special["speed_mps"], (10.0, 40.0), 2.0, (2.0, 5.0))
        b.hold(2.0)
    elif p.case == "fast_climb":
        h0 = b.value("up")
        climb_to(b, h0 + p.special["climb_m"], p.special["speed_mps"])
        b.hold(float(rng.uniform(2.0, 5.0)))
        climb_to(b, float(rng.uniform(2.0, 10.0)), float(rng.uniform(3.0, 6.0)))
        b.hold(2.0)
    order = [int(i) for i in rng.permutation(len(FLIGHT_BLOCKS))]
    b, k = _blocks(b, order, 0, b.t + 0.5 * flight_s, rest_end)
    gap = None
    if p.case == "gap":
        gap = _gap(b, rng, p.special["gap_s"], float(rng.uniform(2.0, 20.0)) - b.value("up"),
                   20.0, GAP_PEAK_SPEED_MPS["multicopter"])
    b, k = _blocks(b, order, k, b.t + 0.5 * flight_s, rest_end)
    if b.value("up") > 1.0:
        b.move(max(3.0, 2.1875 * (b.value("up") - 1.0) / 1.5), up=1.0)
    b.move(3.0, up=0.0)
    b.rest(2.0)
    t_disarm = b.t
    b.rest(rest_end)
    g_site = normal_gravity(p.latitude_deg, p.altitude_m)
    traj = b.build(thrust_tilt=True, gravity=g_site, ground_height=0.0)
    return _Script(traj, arm=[(0.0, 0), (t_arm, 1), (t_disarm, 0)], gap=gap, start_s=start,
                   info={"arm_time_s": t_arm, "disarm_time_s": t_disarm,
                         "start_height_m": -carry, "block_order": order})


_MOTIONS = {"table": _table, "staircase": _staircase, "multicopter": _multicopter}


# ------------------------------------------------------------------------------ build
def _scaled3(s: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (s * v[0], s * v[1], s * v[2])


def grade(p: MemberParams) -> SensorGrade:
    """The member's sensors as a :class:`SensorGrade`."""
    base = MULTICOPTER if p.family == "multicopter" else PAPER
    vib = VibrationModel()
    if p.family == "multicopter":
        s = p.vibration_rms_mps2 / 0.45  # the MULTICOPTER model's vertical RMS at hover
        bv = base.vibration
        vib = replace(bv, rotor_hover_hz=p.rotor_hz, n_motors=p.n_motors,
                      rotor_amp_mps2=_scaled3(s, bv.rotor_amp_mps2),
                      blade_amp_mps2=_scaled3(s, bv.blade_amp_mps2),
                      broadband_mps2=_scaled3(s, bv.broadband_mps2),
                      gyro_broadband_rps=s * base.vibration.gyro_broadband_rps)
    thermal = p.thermal_drift_m
    return replace(
        base, name=f"population-{p.family}",
        imu_rate_hz=p.imu_rate_hz, attitude_rate_hz=p.imu_rate_hz,
        accel_noise_std_mps2=p.accel_noise_mps2,
        accel_bias_range_mps2=RANGES["accel_bias_mps2"],
        accel_gain_error_range=RANGES["accel_gain_error"],
        accel_bias_instability_mps2_sqrt_s=p.accel_bias_instability,
        vibration=vib,
        ahrs_tilt_error_max_deg=p.ahrs_tilt_error_max_deg,
        baro_rate_hz=p.baro_rate_hz, baro_noise_std_m=p.baro_noise_m,
        baro_resolution_m=p.baro_resolution_m,
        baro_die_offset_c=p.baro_die_offset_c, baro_arm_heating_c=p.arm_heating_c,
        baro_heating_tau_s=p.heating_tau_s,
        thermal_drift_range_m=(thermal, thermal),
        prop_wash_m=p.prop_wash_m, ground_effect_m=p.ground_effect_m,
        reference_rate_hz=p.reference_rate_hz, reference_noise_std_m=p.reference_noise_m,
        reference_resolution_m=p.reference_resolution_m,
        reference_latency_s=p.reference_latency_s,
        reference_die_offset_c=p.reference_die_offset_c,
        gnss=p.gnss,
    )


def build_script(p: MemberParams) -> _Script:
    """Member ``p``'s motion and what its recording does to it (deterministic)."""
    return _MOTIONS[p.family](p, _rng(p.family, p.seed, 1))


def build(p: MemberParams) -> Dataset:
    """Simulate member ``p``: its motion, its sensors, then what the recording loses."""
    script = build_script(p)
    dur = script.traj.duration
    site = Site(latitude_deg=p.latitude_deg, altitude_m=p.altitude_m,
                air_temperature_c=p.air_temperature_c,
                p_start_pa=isa_pressure(p.altitude_m))
    weather = Weather(drift_pa_per_h=p.weather_pa_per_h, front_pa=p.front_pa,
                      front_t_s=p.front_at * dur, front_tau_s=p.front_tau_s)
    sim_seed = int(np.random.SeedSequence([FAMILIES.index(p.family), p.seed, 2])
                   .generate_state(1)[0])
    meta = {"member": p.name, "case": p.case, "family": p.family, **script.info}
    ds = simulate(f"population-{p.family}", script.traj, grade(p), seed=sim_seed, site=site,
                  weather=weather, arm_transitions=script.arm,
                  reference_height_m=0.0 if p.reference else None, extra_meta=meta)
    if script.gap is not None:
        ds = recording.drop_interval(ds, *script.gap)
    if script.start_s is not None:
        ds = recording.start_at(ds, script.start_s)
    if p.reference:
        t0 = ds.t[0]
        span = ds.t[-1] - t0
        bursts = [(t0 + a * span, t0 + a * span + d) for a, d in p.reference_outages]
        ds = recording.lose_reference(ds, _rng(p.family, p.seed, 3), p.reference_loss_prob,
                                      bursts)
    return ds


def member(family: str, seed: int) -> Member:
    """Member ``(family, seed)``: its parameters and its simulated data."""
    p = draw(family, seed)
    return Member(p, build(p))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fusion.sim.population",
                                 description="parameters of population members")
    ap.add_argument("--member", action="append", metavar="FAMILY:SEED",
                    help="show this member (repeatable)")
    ap.add_argument("--members", type=int, default=0, help="list the first N members")
    args = ap.parse_args(argv)
    names = [parse_member(m) for m in args.member or []] + population(args.members)
    for fam, seed in names:
        p = draw(fam, seed)
        print(f"{p.name}: {p.summary()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
