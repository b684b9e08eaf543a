"""Plain sample and estimate types exchanged between the drivers and the estimator.

All times are seconds on the *vehicle's* clock (the autopilot's boot clock). Samples from
another system (the reference barometer) are mapped onto that clock by the driver before
they get here; the estimator handles their latency.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntFlag


@dataclass(slots=True, frozen=True)
class ImuSample:
    """One accelerometer/gyro sample in the body FRD frame.

    accel: specific force, m/s² (at rest, level: (0, 0, -g)); gyro: rad/s.
    """

    t: float
    ax: float
    ay: float
    az: float
    gx: float = 0.0
    gy: float = 0.0
    gz: float = 0.0


@dataclass(slots=True, frozen=True)
class AttitudeSample:
    """Attitude of body FRD relative to NED, as ZYX Euler angles in radians."""

    t: float
    roll: float
    pitch: float
    yaw: float = 0.0


@dataclass(slots=True, frozen=True)
class BaroSample:
    """Static pressure of the vehicle's barometer (Pa) and its temperature (°C, or None)."""

    t: float
    pressure_pa: float
    temperature_c: float | None = None


@dataclass(slots=True, frozen=True)
class ReferenceSample:
    """Static pressure from a stationary ground barometer, time already on the vehicle clock
    (arrival time mapped through the driver's clock model, latency not yet removed)."""

    t: float
    pressure_pa: float
    temperature_c: float | None = None


class Health(IntFlag):
    """Health and mode flags of an estimate (bit set = condition present)."""

    NONE = 0
    INITIALISED = 1 << 0  # datum set, filter running
    CONVERGED = 1 << 1  # sigma small and stable: safe to send
    IMU_TIMEOUT = 1 << 2
    BARO_TIMEOUT = 1 << 3
    BARO_REJECTING = 1 << 4  # recent barometer samples rejected by the gate
    BARO_REJECTED_TOO_LONG = 1 << 5
    REFERENCE_ACTIVE = 1 << 6
    REFERENCE_LOST = 1 << 7  # had a reference, now stale: holding its last value
    AT_REST = 1 << 8  # zero-velocity update active
    GROUND_EFFECT = 1 << 9  # armed near the ground: barometer de-weighted
    BARO_RESET = 1 << 10  # the gate re-acquired the barometer after a lasting step

    @property
    def healthy(self) -> bool:
        bad = Health.IMU_TIMEOUT | Health.BARO_TIMEOUT | Health.BARO_REJECTED_TOO_LONG
        return bool(self & Health.CONVERGED) and not (self & bad)


@dataclass(slots=True)
class Estimate:
    """The fused state at time t (vehicle clock). height_m is up-positive, relative to the
    datum (the height at start-up, or the datum the driver set)."""

    t: float
    height_m: float
    vz_mps: float
    height_std_m: float
    vz_std_mps: float
    accel_bias_mps2: float
    baro_bias_m: float
    health: Health
    baro_height_m: float = float("nan")  # last raw barometric height (diagnostic)
    reference_correction_m: float = 0.0  # weather correction applied to the baro height
    innovation_m: float = 0.0  # last barometer innovation (diagnostic)
    extra: dict[str, float] = field(default_factory=dict)
