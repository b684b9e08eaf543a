"""Scenarios with truth: the paper's two experiments, a multicopter flight, and rest.

Every scenario takes ``seed`` (noise draws; the motion itself is fixed), ``errors`` (which
error sources to apply, :class:`ErrorSources`, default all) and ``grade`` (the sensors,
:data:`~fusion.sim.sensors.PAPER` or :data:`~fusion.sim.sensors.MULTICOPTER`), and returns a
:class:`~fusion.sim.dataset.Dataset`. Heights are up-positive and relative to the start
height; the ground reference barometer sits at ``reference_height_m`` (default 0 = the start
level; None: no reference).

References: Tanigawa et al., WPNC 2008, section V (experiment 1: table, rapid moves, floor,
2 m, +190 Pa/h; experiment 2: staircase 3.42 m with a landing, squats, −93 Pa/h).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from fusion.atmosphere import normal_gravity
from fusion.sim.dataset import Dataset
from fusion.sim.sensors import MULTICOPTER, PAPER, SensorGrade
from fusion.sim.simulate import ErrorSources, Site, Weather, simulate
from fusion.sim.trajectory import MotionBuilder

__all__ = [
    "SCENARIOS",
    "ErrorSources",
    "multicopter_flight",
    "paper_exp1",
    "paper_exp2",
    "static",
]

PAPER_SITE = Site(latitude_deg=52.22, altitude_m=40.0, air_temperature_c=25.0)
"""Indoors at Xsens (Enschede): g ≈ 9.8126 m/s², 25 °C air."""

FLIGHT_SITE = Site(latitude_deg=35.0, altitude_m=1500.0, air_temperature_c=20.0)
"""A high-altitude field: g ≈ 9.7926 m/s² (0.014 below 9.80665), 20 °C air."""

TABLE_HEIGHT_M = 1.10
STAIR_RISE_M = 3.42
STAIR_STEPS = 20
STEP_RATE_HZ = 1.5

_DEG = math.pi / 180.0


def paper_exp1(seed: int = 0, errors: ErrorSources | None = None, grade: SensorGrade = PAPER,
               *, reference_height_m: float | None = 0.0) -> Dataset:
    """Experiment 1: the sensor lifted off a 1.10 m table.

    Heights are relative to the start **on the table top**; the floor is at −1.10 m.
    12 s rest on the table; picked up to +0.3 m; 8 s of rapid moves of ±0.5 m about +0.3 m
    (1 s per 1 m move, peak 7.5 m/s²); ±10° roll and pitch tilts; down to −1.0 m (0.1 m above
    the floor); up to +0.9 m (2.0 m above the floor) with a 10° tilt; back on the table and
    12 s rest. About 61 s; weather +190 Pa/h.
    """
    b = MotionBuilder()
    b.rest(12.0)
    b.move(1.2, up=0.3, north=0.15, pitch=-3 * _DEG)
    b.mark("rapid_start")
    for target in (0.8, -0.2, 0.8, -0.2, 0.8, -0.2, 0.8, 0.3):
        b.move(1.0, up=target)
    b.mark("rapid_end")
    b.hold(1.5)
    b.move(1.5, roll=10 * _DEG, pitch=0.0)
    b.hold(2.0)
    b.move(2.0, roll=0.0, pitch=-10 * _DEG)
    b.hold(2.0)
    b.move(1.5, pitch=0.0)
    b.move(3.0, up=-1.0, north=0.5)
    b.mark("floor")
    b.move(1.5, roll=-10 * _DEG)
    b.move(1.5, roll=0.0)
    b.move(4.0, up=0.9, north=0.3)
    b.mark("high")
    b.hold(1.0)
    b.move(1.5, pitch=10 * _DEG)
    b.move(1.5, pitch=0.0)
    b.move(3.0, up=0.0, north=0.0)
    b.rest(12.0)
    traj = b.build(ground_height=-TABLE_HEIGHT_M)
    meta = {"table_height_m": TABLE_HEIGHT_M, "floor_height_m": -TABLE_HEIGHT_M,
            "marks": b.marks}
    return simulate("paper_exp1", traj, grade, errors, seed, PAPER_SITE,
                    Weather(drift_pa_per_h=190.0), None, reference_height_m, meta)


def stair_flight(b: MotionBuilder, n_steps: int, rise: float, run: float, heading: float,
                 lean: float, step_rate_hz: float = STEP_RATE_HZ) -> None:
    """``n_steps`` steps of ``rise`` up (negative: down) and ``run`` along ``heading``
    (north/east), one septic step per 1/``step_rate_hz`` s; lean forward on the first step,
    upright on the last."""
    t_step = 1.0 / step_rate_hz
    for i in range(n_steps):
        tgt = {
            "up": b.value("up") + rise,
            "north": b.value("north") + run * math.cos(heading),
            "east": b.value("east") + run * math.sin(heading),
        }
        if i == 0:
            tgt["pitch"] = lean
        if i == n_steps - 1:
            tgt["pitch"] = 0.0
        b.move(t_step, **tgt)


def walking_sway(b: MotionBuilder, t0: float, t1: float, step_rate_hz: float = STEP_RATE_HZ,
                 bounce_m: float = 0.01) -> None:
    """Body bounce (±``bounce_m`` at the step rate), roll sway (±2° at half the step rate)
    and pitch bob (±1° at the step rate), faded in and out over 0.5 s."""
    b.sine("up", bounce_m, step_rate_hz, t0, t1, ramp=0.5)
    b.sine("roll", 2 * _DEG, step_rate_hz / 2, t0, t1, ramp=0.5)
    b.sine("pitch", 1 * _DEG, step_rate_hz, t0, t1, ramp=0.5, phase=0.5)


def paper_exp2(seed: int = 0, errors: ErrorSources | None = None, grade: SensorGrade = PAPER,
               *, reference_height_m: float | None = 0.0) -> Dataset:
    """Experiment 2: chest-worn sensor up a staircase and down again.

    Heights are the chest's, relative to the start. 12 s rest; two flights of 10 steps
    (0.171 m rise, 0.28 m run, 1.5 steps/s) with a landing halfway where the walker turns
    180°: 3.42 m total rise; 12 s rest on top; five squats (0.4 m down and up, leaning
    forward 15°); 12 s rest; down the same way; 12 s rest. Walking adds body bounce and
    sway. About 100 s; weather −93 Pa/h.
    """
    rise = STAIR_RISE_M / STAIR_STEPS
    run = 0.28
    lean = -8 * _DEG
    b = MotionBuilder()
    b.rest(12.0)
    walk0 = b.t
    stair_flight(b, 10, rise, run, 0.0, lean)
    b.move(2.0, east=1.2, yaw=math.pi / 2)  # the landing: turn left twice
    b.move(1.2, yaw=math.pi)
    stair_flight(b, 10, rise, run, math.pi, lean)
    b.move(1.2, north=b.value("north") - 0.5)
    walking_sway(b, walk0, b.t)
    b.mark("top")
    b.rest(12.0)
    top = b.value("up")
    for _ in range(5):
        b.move(1.1, up=top - 0.4, pitch=-15 * _DEG)
        b.hold(0.3)
        b.move(1.1, up=top, pitch=0.0)
        b.hold(0.6)
    b.rest(12.0)
    walk1 = b.t
    b.move(1.5, yaw=2 * math.pi)  # turn round, back down
    stair_flight(b, 10, -rise, run, 0.0, 0.5 * lean)
    b.move(2.0, east=0.0, yaw=2.5 * math.pi)
    b.move(1.2, yaw=3 * math.pi)
    stair_flight(b, 10, -rise, run, math.pi, 0.5 * lean)
    b.move(1.2, north=0.0)
    walking_sway(b, walk1, b.t)
    b.rest(12.0)
    traj = b.build()
    top_rests = [r for r in traj.rest_intervals if r[0] >= b.marks["top"] - 1e-9][:2]
    meta = {"staircase_top_m": STAIR_RISE_M, "stair_steps": STAIR_STEPS,
            "top_rest_intervals": [list(r) for r in top_rests], "marks": b.marks}
    return simulate("paper_exp2", traj, grade, errors, seed, PAPER_SITE,
                    Weather(drift_pa_per_h=-93.0), None, reference_height_m, meta)


# ------------------------------------------------------------------ multicopter


def _osc(b: MotionBuilder) -> None:
    """Fast oscillation: ±1 m about the current height, 1.8 s per 2 m move (peak
    4.6 m/s², 2.4 m/s)."""
    h = b.value("up")
    for target in (h + 1, h - 1, h + 1, h - 1, h + 1, h - 1, h + 1, h):
        b.move(1.8 if abs(target - b.value("up")) > 1.5 else 1.3, up=target)


def climb_to(b: MotionBuilder, h: float, speed: float = 2.0) -> None:
    """Vertical move at a peak speed ``speed`` (septic peak = 2.1875·Δ/T)."""
    b.move(max(2.0, 2.1875 * abs(h - b.value("up")) / speed), up=h)


def _steps(b: MotionBuilder, dh: float, n: int = 3) -> None:
    for _ in range(n):
        b.move(2.0, up=b.value("up") + dh)
        b.hold(4.0)


FLIGHT_BLOCKS: tuple[Callable[[MotionBuilder], object], ...] = (
    lambda b: (climb_to(b, 10.0), b.hold(4.0)),
    lambda b: (_osc(b), b.hold(2.0)),
    lambda b: (b.move(10.0, north=b.value("north") + 40.0), b.hold(3.0),
               b.move(4.0, yaw=b.value("yaw") + math.pi / 2)),
    lambda b: _steps(b, 2.0),
    lambda b: (climb_to(b, 30.0), b.hold(10.0)),
    lambda b: (b.move(10.0, east=b.value("east") + 30.0), b.hold(2.0),
               b.move(12.0, north=0.0), b.hold(2.0),
               b.move(10.0, east=0.0, yaw=b.value("yaw") - math.pi / 2), b.hold(3.0)),
    lambda b: (climb_to(b, 15.0, 1.5), b.hold(5.0)),
    lambda b: (_osc(b), b.hold(2.0)),
    lambda b: (climb_to(b, 4.0, 1.5), b.hold(5.0),
               b.move(8.0, north=20.0, east=20.0), b.hold(2.0)),
    lambda b: (b.move(15.0, up=20.0, north=0.0, east=0.0), b.hold(5.0)),
    lambda b: _steps(b, -2.0),
)


def landing_time(h: float, rest_end: float) -> float:
    descend = max(3.0, 2.1875 * (h - 1.0) / 1.5) if h > 1.0 else 0.0
    return descend + 3.0 + 2.0 + rest_end


def multicopter_flight(seed: int = 0, errors: ErrorSources | None = None,
                       grade: SensorGrade = MULTICOPTER, *, duration_s: float = 1200.0,
                       reference_height_m: float | None = 0.0,
                       front_pa: float = -200.0) -> Dataset:
    """A multicopter flight of ``duration_s`` (≥ 60 s; 1200 s is the full 20-minute one).

    Disarmed rest on the ground (12 % of the duration, 8–20 s); arm; 3 s idle on the ground;
    take-off to 2 m through the ground-effect zone and hover; then a fixed cycle of blocks —
    climb to 10 m, fast ±1 m oscillation, a 40 m dash (≈17° tilt) and a yaw turn, 2 m steps,
    climb to 30 m, a box, down to 15 m, oscillation, down to 4 m and a diagonal, up to 20 m,
    steps down — as many as fit; a hover to use up the slack; descent; a 3 s final approach
    from 1 m (ground effect); 2 s idle; disarm; rest to the end (10 % of the duration,
    8–15 s). Roll/pitch follow the horizontal
    acceleration (thrust tilt). Weather: +60 Pa/h and a front of ``front_pa`` centred at 55 %
    of the flight (tanh, τ = 120 s: about 1 Pa/s at its steepest; a short flight sees
    only part of it).
    """
    if duration_s < 60.0:
        raise ValueError("multicopter_flight needs duration_s >= 60")
    site = FLIGHT_SITE
    g_site = normal_gravity(site.latitude_deg, site.altitude_m)
    rest_start = float(np.clip(0.12 * duration_s, 8.0, 20.0))
    rest_end = float(np.clip(0.10 * duration_s, 8.0, 15.0))
    b = MotionBuilder()
    b.rest(rest_start)
    t_arm = b.t
    b.rest(3.0)
    b.move(4.0, up=2.0)
    b.hold(4.0)
    for i in range(1000):
        trial = b.copy()
        FLIGHT_BLOCKS[i % len(FLIGHT_BLOCKS)](trial)
        if trial.t + landing_time(trial.value("up"), rest_end) > duration_s:
            break
        b = trial
    b.hold(max(0.0, duration_s - b.t - landing_time(b.value("up"), rest_end)))
    if b.value("up") > 1.0:
        b.move(max(3.0, 2.1875 * (b.value("up") - 1.0) / 1.5), up=1.0)
    b.move(3.0, up=0.0)
    b.rest(2.0)
    t_disarm = b.t
    b.rest(duration_s - b.t)
    traj = b.build(duration=duration_s, thrust_tilt=True, gravity=g_site, ground_height=0.0)
    weather = Weather(drift_pa_per_h=60.0, front_pa=front_pa, front_t_s=0.55 * duration_s,
                      front_tau_s=120.0)
    # rest intervals: disarmed on the ground, and armed idling on the ground (stationary,
    # but with vibration) just after arming and just before disarming
    meta = {"arm_time_s": t_arm, "disarm_time_s": t_disarm,
            "disarmed_rest_intervals": [[0.0, t_arm], [t_disarm, float(duration_s)]]}
    return simulate("multicopter", traj, grade, errors, seed, site, weather,
                    [(0.0, 0), (t_arm, 1), (t_disarm, 0)], reference_height_m, meta)


def static(seed: int = 0, duration_s: float = 600.0, errors: ErrorSources | None = None,
           grade: SensorGrade = PAPER, *, armed: bool = False,
           reference_height_m: float | None = 0.0, weather_pa_per_h: float = 0.0) -> Dataset:
    """At rest, level, for ``duration_s`` (noise-growth tests). ``armed``: motors idling on
    the ground for the whole record (vibration, prop wash at idle)."""
    b = MotionBuilder()
    b.rest(duration_s)
    traj = b.build()
    site = PAPER_SITE if grade.name == "paper" else FLIGHT_SITE
    arm = [(0.0, 1)] if armed else [(0.0, 0)]
    return simulate("static", traj, grade, errors, seed, site,
                    Weather(drift_pa_per_h=weather_pa_per_h), arm, reference_height_m)


SCENARIOS: dict[str, Callable[..., Dataset]] = {
    "paper_exp1": paper_exp1,
    "paper_exp2": paper_exp2,
    "multicopter": multicopter_flight,
}
"""name → scenario(seed, errors=None, grade=..., **kw)."""
