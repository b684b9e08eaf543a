"""What the estimator hands back: :class:`Estimate` and its :class:`Health` flags.

All times are seconds on the *vehicle's* clock (the autopilot's boot clock, made continuous
by the driver). The estimator's inputs are plain floats passed to its per-source methods
(see :mod:`fusion.estimator`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntFlag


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
    BARO_RESET = 1 << 10  # the height was reset (after a gap, or to the barometer when
    #                       the IMU was shown wrong): see Estimator.height_resets
    BARO_FAULT = 1 << 11  # a lasting barometer step the IMU did not see: barometer held
    GNSS_ACTIVE = 1 << 12  # GNSS altitude fused recently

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
    baro_bias_m: float  # the barometer's offset from the height: its drift + the weather
    health: Health
    baro_height_m: float = float("nan")  # last raw barometric height (diagnostic)
    reference_correction_m: float = 0.0  # the weather removed from the baro height
    innovation_m: float = 0.0  # last barometer innovation (diagnostic)
    height_resets: int = 0  # re-initialisations of the height so far
    last_reset_m: float = 0.0  # the height step of the last one
    extra: dict[str, float] = field(default_factory=dict)
