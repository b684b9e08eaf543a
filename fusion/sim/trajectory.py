"""Smooth analytic trajectories and attitude profiles for the simulator.

Every motion is a sum of components with closed-form position, velocity and acceleration:

* :class:`MinJerkPath` — piecewise septic ("minimum-snap") interpolation between knots
  ``(t_i, x_i)``. On ``[t_i, t_{i+1}]`` with ``T = t_{i+1} − t_i``, ``τ = (t − t_i)/T`` and
  ``Δ = x_{i+1} − x_i``::

      x = x_i + Δ·τ⁴(35 − 84τ + 70τ² − 20τ³)
      v = Δ/T  · 140·τ³(1 − τ)³
      a = Δ/T² · 420·τ²(1 − τ)²(1 − 2τ)

  Velocity, acceleration and jerk are zero at every knot, so the path is C³ (continuous
  jerk: no kinks in the acceleration, so the tests' trapezoid integration stays at the
  micrometre level); one segment's peak speed is ``2.1875·Δ/T`` and its peak acceleration
  ``7.51·Δ/T²``.
* :class:`WindowedSine` — ``A·sin(2πf(t − t₀) + φ)·w(t)`` with a C³ window ``w`` that rises
  from 0 to 1 over ``ramp`` seconds with the same septic (body bounce, sway). The product
  rule gives ``v`` and ``a`` in closed form.

A :class:`Trajectory` holds the north, east and up position profiles (NED position with
``down = −up``) and the attitude as ZYX Euler angles. For a multicopter (``thrust_tilt``)
roll and pitch are not free: the thrust vector is along body −z, so body z points along
``−f`` with the specific force ``f = a − g`` (NED, ``g = (0, 0, g)``). In the heading frame
(forward/right/down, yaw ψ)::

    a_fwd = cos ψ·a_N + sin ψ·a_E,   a_right = −sin ψ·a_N + cos ψ·a_E
    n = |(a_fwd, a_right, g + a_up)|
    pitch = atan2(−a_fwd, g + a_up),  roll = asin(a_right / n)

(≈ atan(a_h/g) for small tilts; accelerating forward pitches the nose down). The body
angular rate for the gyro comes from the Euler angle rates (ZYX kinematics)::

    p = φ̇ − ψ̇ sin θ
    q = θ̇ cos φ + ψ̇ sin φ cos θ
    r = −θ̇ sin φ + ψ̇ cos φ cos θ

with the Euler rates taken by a central difference (h = 10⁻⁴ s) of the analytic angles.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from fusion.atmosphere import G0

AXES = ("north", "east", "up", "roll", "pitch", "yaw")


def _shape(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Septic rest-to-rest shape s(τ) and its first two derivatives in τ, τ in [0, 1]."""
    t2 = tau * tau
    u = 1.0 - tau
    s = t2 * t2 * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t2 * tau)
    ds = 140.0 * t2 * tau * u * u * u
    dds = 420.0 * t2 * u * u * (1.0 - 2.0 * tau)
    return s, ds, dds


def _shape_integral(tau: np.ndarray) -> np.ndarray:
    """∫₀^τ s(u) du = 7τ⁵ − 14τ⁶ + 10τ⁷ − 2.5τ⁸ (½ at τ = 1)."""
    t5 = tau**5
    out: np.ndarray = t5 * (7.0 - 14.0 * tau + 10.0 * tau * tau - 2.5 * tau**3)
    return out


def window(t: np.ndarray, t0: float, t1: float,
           ramp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The C³ window w(t) (0 outside [t0, t1], septic ramps of ``ramp`` s, 1 between) and
    its first two time derivatives. The ramps must not overlap (ramp ≤ (t1 − t0)/2)."""
    up = np.clip((t - t0) / ramp, 0.0, 1.0)
    down = np.clip((t1 - t) / ramp, 0.0, 1.0)
    su, dsu, ddsu = _shape(up)
    sd, dsd, ddsd = _shape(down)
    r = ramp
    w = su * sd
    dw = dsu / r * sd - su * dsd / r
    ddw = ddsu / (r * r) * sd - 2.0 * dsu * dsd / (r * r) + su * ddsd / (r * r)
    return w, dw, ddw


def window_integral(t: np.ndarray, t0: float, t1: float, ramp: float) -> np.ndarray:
    """∫_{−∞}^t w: ``r·S(τ_up) + (time on the plateau) + r·(½ − S(τ_down))`` with S the
    integral of the septic shape; ``t1 − t0 − ramp`` after the window."""
    up = np.clip((t - t0) / ramp, 0.0, 1.0)
    down = np.clip((t1 - t) / ramp, 0.0, 1.0)
    mid = np.clip(t - t0 - ramp, 0.0, t1 - t0 - 2.0 * ramp)
    return ramp * _shape_integral(up) + mid + ramp * (0.5 - _shape_integral(down))


class MinJerkPath:
    """Piecewise septic interpolation through knots with zero velocity, acceleration and
    jerk at every knot (C³). Constant before the first and after the last knot."""

    def __init__(self, times: np.ndarray | list[float], values: np.ndarray | list[float]):
        self.times = np.asarray(times, dtype=float)
        self.values = np.asarray(values, dtype=float)
        if self.times.ndim != 1 or self.times.shape != self.values.shape or self.times.size < 1:
            raise ValueError("knot times and values must be 1-D arrays of the same length")
        if np.any(np.diff(self.times) <= 0.0):
            raise ValueError("knot times must be strictly increasing")

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at times ``t`` (vectorised)."""
        t = np.asarray(t, dtype=float)
        if self.times.size == 1:
            z = np.zeros_like(t)
            return z + self.values[0], z, z.copy()
        idx = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 2)
        t0 = self.times[idx]
        dur = self.times[idx + 1] - t0
        delta = self.values[idx + 1] - self.values[idx]
        tau = np.clip((t - t0) / dur, 0.0, 1.0)
        s, ds, dds = _shape(tau)
        return self.values[idx] + delta * s, delta / dur * ds, delta / (dur * dur) * dds


@dataclass(frozen=True)
class WindowedSine:
    """``A·sin(2πf(t − t0) + φ)·w(t)``, w a C³ window: 0 outside [t0, t1], septic ramps of
    ``ramp`` seconds at both ends, 1 in between."""

    amplitude: float
    freq_hz: float
    t0: float
    t1: float
    ramp: float = 0.5
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not self.t1 > self.t0 or not 0.0 < self.ramp <= 0.5 * (self.t1 - self.t0):
            raise ValueError("WindowedSine needs t1 > t0 and 0 < ramp <= (t1 - t0)/2")

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        om = 2.0 * np.pi * self.freq_hz
        arg = om * (t - self.t0) + self.phase
        s, c = np.sin(arg), np.cos(arg)
        w, dw, ddw = window(t, self.t0, self.t1, self.ramp)
        a = self.amplitude
        acc = a * (-om * om * s * w + 2 * om * c * dw + s * ddw)
        return a * s * w, a * (om * c * w + s * dw), acc


@dataclass(frozen=True)
class ConstantVelocity:
    """A cruise: speed ``speed·w(t)`` with the C³ window of :func:`window` — constant on the
    plateau (invisible to an accelerometer), septic ramps in and out. Displacement
    ``speed·(t1 − t0 − ramp)`` once it is over."""

    speed: float
    t0: float
    t1: float
    ramp: float = 1.0

    def __post_init__(self) -> None:
        if not self.t1 > self.t0 or not 0.0 < self.ramp <= 0.5 * (self.t1 - self.t0):
            raise ValueError("ConstantVelocity needs t1 > t0 and 0 < ramp <= (t1 - t0)/2")

    @property
    def displacement(self) -> float:
        return self.speed * (self.t1 - self.t0 - self.ramp)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        w, dw, _ = window(t, self.t0, self.t1, self.ramp)
        x = window_integral(t, self.t0, self.t1, self.ramp)
        return self.speed * x, self.speed * w, self.speed * dw


@dataclass
class Profile:
    """A scalar motion: a sum of :class:`MinJerkPath` and :class:`WindowedSine` parts."""

    parts: list[MinJerkPath | WindowedSine | ConstantVelocity] = field(default_factory=list)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        x = np.zeros_like(t)
        v = np.zeros_like(t)
        a = np.zeros_like(t)
        for part in self.parts:
            px, pv, pa = part.evaluate(t)
            x += px
            v += pv
            a += pa
        return x, v, a


@dataclass
class Kinematics:
    """Translational state at a set of times: NED position/velocity/acceleration (n, 3)."""

    t: np.ndarray
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    acc_ned: np.ndarray

    @property
    def height(self) -> np.ndarray:
        return -self.pos_ned[:, 2]

    @property
    def vz_up(self) -> np.ndarray:
        return -self.vel_ned[:, 2]

    @property
    def az_up(self) -> np.ndarray:
        return -self.acc_ned[:, 2]


@dataclass
class Trajectory:
    """Analytic 6-DoF motion. Heights are up-positive, relative to the start (t = 0)."""

    north: Profile
    east: Profile
    up: Profile
    roll: Profile
    pitch: Profile
    yaw: Profile
    duration: float
    thrust_tilt: bool = False  # roll/pitch from the horizontal acceleration (multicopter)
    gravity: float = G0  # used by thrust_tilt
    rest_intervals: list[tuple[float, float]] = field(default_factory=list)
    ground_height: float = 0.0  # height of the ground (landing surface) relative to start

    def kinematics(self, t: np.ndarray) -> Kinematics:
        t = np.asarray(t, dtype=float)
        n = self.north.evaluate(t)
        e = self.east.evaluate(t)
        u = self.up.evaluate(t)
        pos = np.column_stack([n[0], e[0], -u[0]])
        vel = np.column_stack([n[1], e[1], -u[1]])
        acc = np.column_stack([n[2], e[2], -u[2]])
        return Kinematics(t, pos, vel, acc)

    def euler(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True ZYX Euler angles (roll, pitch, yaw) in rad; yaw is not wrapped."""
        t = np.asarray(t, dtype=float)
        yaw = self.yaw.evaluate(t)[0]
        roll = self.roll.evaluate(t)[0]
        pitch = self.pitch.evaluate(t)[0]
        if self.thrust_tilt:
            tr, tp = thrust_attitude(
                self.north.evaluate(t)[2], self.east.evaluate(t)[2], self.up.evaluate(t)[2],
                yaw, self.gravity,
            )
            roll = roll + tr
            pitch = pitch + tp
        return roll, pitch, yaw

    def body_rates(self, t: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Body angular rate (p, q, r) in rad/s, shape (n, 3), from the Euler rates."""
        t = np.asarray(t, dtype=float)
        rp, pp, yp = self.euler(t + h)
        rm, pm, ym = self.euler(t - h)
        roll, pitch, _ = self.euler(t)
        return body_rates_from_euler_rates(
            roll, pitch, (rp - rm) / (2 * h), (pp - pm) / (2 * h), (yp - ym) / (2 * h)
        )


def thrust_attitude(
    a_n: np.ndarray, a_e: np.ndarray, a_up: np.ndarray, yaw: np.ndarray, gravity: float
) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch of a multicopter whose thrust (body −z) produces acceleration
    (a_N, a_E, a_up) at heading ``yaw`` (module docstring)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    a_fwd = cy * a_n + sy * a_e
    a_right = -sy * a_n + cy * a_e
    vert = gravity + a_up
    norm = np.sqrt(a_fwd * a_fwd + a_right * a_right + vert * vert)
    pitch = np.arctan2(-a_fwd, vert)
    roll = np.arcsin(np.clip(a_right / norm, -1.0, 1.0))
    return roll, pitch


def body_rates_from_euler_rates(
    roll: np.ndarray, pitch: np.ndarray, droll: np.ndarray, dpitch: np.ndarray, dyaw: np.ndarray
) -> np.ndarray:
    """ZYX kinematics: body rate (p, q, r) from Euler angles and their rates."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    p = droll - dyaw * sp
    q = dpitch * cr + dyaw * sr * cp
    r = -dpitch * sr + dyaw * cr * cp
    return np.column_stack([p, q, r])


class MotionBuilder:
    """Build a :class:`Trajectory` as a script of segments.

    Each axis (north, east, up, roll, pitch, yaw) is a :class:`MinJerkPath`; ``move`` adds a
    knot at the current time (holding the axis until now) and one at the end of the move
    (rest-to-rest septic); axes not named in a move hold their value. ``rest`` marks a
    stationary interval (used by the tests and by the benchmark's datum), ``hold`` just lets
    time pass.
    """

    def __init__(self, t0: float = 0.0, **initial: float):
        unknown = set(initial) - set(AXES)
        if unknown:
            raise ValueError(f"unknown axes {sorted(unknown)}")
        self.t = float(t0)
        self.knots: dict[str, list[tuple[float, float]]] = {
            ax: [(self.t, float(initial.get(ax, 0.0)))] for ax in AXES
        }
        self.sines: dict[str, list[WindowedSine]] = {ax: [] for ax in AXES}
        self.cruises: dict[str, list[ConstantVelocity]] = {ax: [] for ax in AXES}
        self.offsets: dict[str, float] = dict.fromkeys(AXES, 0.0)  # cruise displacements
        self.rests: list[tuple[float, float]] = []
        self.marks: dict[str, float] = {}

    def value(self, axis: str) -> float:
        """The axis' value at the end of the script so far (without sines)."""
        return self.knots[axis][-1][1] + self.offsets[axis]

    def copy(self) -> MotionBuilder:
        return copy.deepcopy(self)

    def rest(self, duration: float) -> MotionBuilder:
        self.rests.append((self.t, self.t + duration))
        self.t += duration
        return self

    def hold(self, duration: float) -> MotionBuilder:
        self.t += duration
        return self

    def mark(self, name: str) -> MotionBuilder:
        self.marks[name] = self.t
        return self

    def move(self, duration: float, **targets: float) -> MotionBuilder:
        """Move the named axes to absolute targets over ``duration`` (septic, rest to rest)."""
        if duration <= 0.0:
            raise ValueError("move duration must be positive")
        for ax, target in targets.items():
            kn = self.knots[ax]
            if kn[-1][0] < self.t:
                kn.append((self.t, kn[-1][1]))
            kn.append((self.t + duration, float(target) - self.offsets[ax]))
        self.t += duration
        return self

    def move_by(self, duration: float, **deltas: float) -> MotionBuilder:
        """Like :meth:`move` with targets relative to the current values."""
        return self.move(duration, **{ax: self.value(ax) + d for ax, d in deltas.items()})

    def cruise(self, duration: float, ramp: float = 1.0, **speeds: float) -> MotionBuilder:
        """Move the named axes at constant speeds (units/s) for ``duration``, with C³ ramps
        of ``ramp`` s in and out (:class:`ConstantVelocity`); other axes hold."""
        for ax, speed in speeds.items():
            part = ConstantVelocity(float(speed), self.t, self.t + duration, ramp)
            self.cruises[ax].append(part)
            self.offsets[ax] += part.displacement
        self.t += duration
        return self

    def sine(self, axis: str, amplitude: float, freq_hz: float, t0: float, t1: float,
             ramp: float = 0.5, phase: float = 0.0) -> MotionBuilder:
        self.sines[axis].append(WindowedSine(amplitude, freq_hz, t0, t1, ramp, phase))
        return self

    def build(self, duration: float | None = None, thrust_tilt: bool = False,
              gravity: float = G0, ground_height: float = 0.0) -> Trajectory:
        dur = self.t if duration is None else float(duration)
        profiles = {}
        for ax in AXES:
            kt, kv = zip(*self.knots[ax], strict=True)
            parts: list[MinJerkPath | WindowedSine | ConstantVelocity] = [
                MinJerkPath(list(kt), list(kv))]
            parts.extend(self.sines[ax])
            parts.extend(self.cruises[ax])
            profiles[ax] = Profile(parts)
        return Trajectory(
            **profiles, duration=dur, thrust_tilt=thrust_tilt, gravity=gravity,
            rest_intervals=list(self.rests), ground_height=ground_height,
        )
