"""The simulator's output: every stream a flight controller (and a ground barometer) would
produce, plus the truth and the oracle inputs, as numpy arrays.

All times are seconds on the vehicle clock. Body frame FRD, heights up-positive relative to
the start height (the vehicle's height at t = 0).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_ARRAYS = ("imu", "attitude", "baro", "armed", "truth", "truth_attitude",
           "oracle_accel_up", "oracle_baro_height")


@dataclass
class Dataset:
    """One simulated recording.

    Attributes
    ----------
    imu : (N, 7) t, ax, ay, az, gx, gy, gz — body FRD specific force (m/s²) as the sensor
        outputs it (bias, gain, noise, vibration included) and gyro (rad/s).
    attitude : (M, 4) t, roll, pitch, yaw (rad) as the AHRS reports it.
    baro : (K, 3) t, pressure_pa, temperature_c (the onboard sensor's die temperature).
    reference : (L, 3) or None — t, pressure_pa, temperature_c of the ground barometer; t is
        the *arrival* time on the vehicle clock (measurement time + radio latency).
    armed : (A, 2) t, armed (0/1) transitions, first row at t = 0.
    truth : (N, 3) t, height_m (up), vz_mps (up) at the IMU times.
    truth_attitude : (N, 3) roll, pitch, yaw at the IMU times.
    oracle_accel_up : (N,) vertical up acceleration from the same raw accel samples with
        the true bias(t), gain, g and attitude: truth + projected white noise/vibration.
    oracle_baro_height : (K,) true height at the baro times + only the random noise and
        quantisation of the reading.
    extras : further per-sample arrays. At the IMU times: ``truth_accel_up`` (m/s²),
        ``accel_bias`` (N, 3) the true b(t), ``thrust_ratio``. At the baro times: the true
        height ``truth_height_baro`` and each baro height error in metres
        (``baro_noise_m``, ``baro_quant_m``, ``baro_thermal_m``, ``baro_prop_wash_m``,
        ``baro_ground_effect_m``, ``baro_weather_m``). For the reference:
        ``reference_measure_t`` (measurement time before the radio latency).
    meta : grade, seed, true parameters, noise σs, rates, site, weather, rest intervals.
    gnss : (G, 3) or None — t, GNSS altitude above mean sea level (m), its reported
        vertical accuracy (m).
    """

    name: str
    meta: dict
    imu: np.ndarray
    attitude: np.ndarray
    baro: np.ndarray
    reference: np.ndarray | None
    armed: np.ndarray
    truth: np.ndarray
    truth_attitude: np.ndarray
    oracle_accel_up: np.ndarray
    oracle_baro_height: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    gnss: np.ndarray | None = None

    @property
    def duration(self) -> float:
        """Span of the IMU record, seconds."""
        return float(self.imu[-1, 0] - self.imu[0, 0]) if len(self.imu) else 0.0

    @property
    def t(self) -> np.ndarray:
        """IMU (and truth) times."""
        return self.imu[:, 0]

    @property
    def rest_intervals(self) -> list[tuple[float, float]]:
        """Intervals (t0, t1) in which the vehicle is truly stationary."""
        return [(float(r[0]), float(r[1])) for r in self.meta.get("rest_intervals", [])]

    def rest_mask(self, t0: float = -np.inf, t1: float = np.inf) -> np.ndarray:
        """Boolean mask over the IMU samples with ``t0 <= t <= t1`` at which the vehicle is
        truly at rest (inside one of :attr:`rest_intervals`)."""
        t = self.t
        at_rest = np.zeros(t.size, dtype=bool)
        for a, b in self.rest_intervals:
            at_rest |= (t >= a) & (t <= b)
        return at_rest & (t >= t0) & (t <= t1)

    def truth_height_at(self, t: np.ndarray) -> np.ndarray:
        """True height interpolated (linearly, from the IMU-rate truth) at times ``t``."""
        out: np.ndarray = np.interp(t, self.truth[:, 0], self.truth[:, 1])
        return out

    def to_npz(self, path: str | Path) -> None:
        """Save to a compressed ``.npz`` (meta as JSON)."""
        arrays = {k: getattr(self, k) for k in _ARRAYS}
        arrays["reference"] = (self.reference if self.reference is not None
                               else np.zeros((0, 3)))
        arrays["has_reference"] = np.array(self.reference is not None)
        arrays["gnss"] = self.gnss if self.gnss is not None else np.zeros((0, 3))
        arrays["has_gnss"] = np.array(self.gnss is not None)
        for k, v in self.extras.items():
            arrays[f"extra__{k}"] = v
        arrays["meta_json"] = np.array(json.dumps({"name": self.name, "meta": self.meta}))
        np.savez_compressed(Path(path), **arrays)

    @classmethod
    def from_npz(cls, path: str | Path) -> Dataset:
        """Load what :meth:`to_npz` wrote."""
        with np.load(Path(path), allow_pickle=False) as z:
            head = json.loads(str(z["meta_json"]))
            kw = {k: z[k] for k in _ARRAYS}
            ref = z["reference"] if bool(z["has_reference"]) else None
            gnss = z["gnss"] if "has_gnss" in z.files and bool(z["has_gnss"]) else None
            extras = {k[len("extra__"):]: z[k] for k in z.files if k.startswith("extra__")}
        return cls(name=head["name"], meta=head["meta"], reference=ref, extras=extras,
                   gnss=gnss, **kw)
