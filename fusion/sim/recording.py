"""What a logger or a radio link does to a simulated recording: logging gaps, a late start
(the recording begins while the vehicle is already moving) and lost reference packets.

Each function returns a new :class:`~fusion.sim.dataset.Dataset` with rows removed from
every stream (and the matching truth, oracle inputs and per-sample extras); the truth of
what happened in between stays in the trajectory's meta. Simulating first and cutting after
keeps every draw of the simulator unchanged by the cut (the same noise, the same weather).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from fusion.sim.dataset import Dataset

# per-sample extras and the stream whose times they follow
IMU_EXTRAS = ("truth_accel_up", "accel_bias", "thrust_ratio")
BARO_EXTRAS = ("truth_height_baro", "baro_noise_m", "baro_quant_m", "baro_thermal_m",
               "baro_prop_wash_m", "baro_ground_effect_m", "baro_weather_m")
REFERENCE_EXTRAS = ("reference_measure_t",)


def _keep_rows(ds: Dataset, imu: np.ndarray, att: np.ndarray, baro: np.ndarray,
               ref: np.ndarray | None, gnss: np.ndarray | None) -> Dataset:
    out = copy.copy(ds)
    out.meta = copy.deepcopy(ds.meta)
    out.imu = ds.imu[imu]
    out.truth = ds.truth[imu]
    out.truth_attitude = ds.truth_attitude[imu]
    out.oracle_accel_up = ds.oracle_accel_up[imu]
    out.attitude = ds.attitude[att]
    out.baro = ds.baro[baro]
    out.oracle_baro_height = ds.oracle_baro_height[baro]
    out.reference = ds.reference[ref] if ds.reference is not None and ref is not None \
        else ds.reference
    out.gnss = ds.gnss[gnss] if ds.gnss is not None and gnss is not None else ds.gnss
    extras = {}
    for k, v in ds.extras.items():
        if k in IMU_EXTRAS:
            extras[k] = v[imu]
        elif k in BARO_EXTRAS:
            extras[k] = v[baro]
        elif k in REFERENCE_EXTRAS and ref is not None:
            extras[k] = v[ref]
        else:
            extras[k] = v
    out.extras = extras
    return out


def _outside(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return (t < t0) | (t >= t1)


def drop_interval(ds: Dataset, t0: float, t1: float) -> Dataset:
    """A logging gap: no row of any stream with ``t0 <= t < t1`` (the vehicle moves on).
    Recorded in ``meta["gaps"]`` as [t0, t1]; rest intervals are clipped to the rows."""
    ref = _outside(ds.reference[:, 0], t0, t1) if ds.reference is not None else None
    gnss = _outside(ds.gnss[:, 0], t0, t1) if ds.gnss is not None else None
    out = _keep_rows(ds, _outside(ds.imu[:, 0], t0, t1), _outside(ds.attitude[:, 0], t0, t1),
                     _outside(ds.baro[:, 0], t0, t1), ref, gnss)
    out.meta.setdefault("gaps", []).append([float(t0), float(t1)])
    rests = []
    for a, b in out.meta.get("rest_intervals", []):
        for lo, hi in ((a, min(b, t0)), (max(a, t1), b)):
            if hi - lo > 0.0:
                rests.append([lo, hi])
    out.meta["rest_intervals"] = rests
    return out


def start_at(ds: Dataset, t_start: float) -> Dataset:
    """The recording (and the estimator) starts at ``t_start``: earlier rows are removed,
    the arming rows begin with the state at ``t_start``, rest intervals are clipped. Times
    are not shifted (the vehicle clock keeps running)."""
    ref = ds.reference[:, 0] >= t_start if ds.reference is not None else None
    gnss = ds.gnss[:, 0] >= t_start if ds.gnss is not None else None
    out = _keep_rows(ds, ds.imu[:, 0] >= t_start, ds.attitude[:, 0] >= t_start,
                     ds.baro[:, 0] >= t_start, ref, gnss)
    arm = ds.armed
    j = int(np.searchsorted(arm[:, 0], t_start, side="right")) - 1
    state = arm[max(j, 0), 1]
    out.armed = np.vstack([[t_start, state], arm[arm[:, 0] > t_start]])
    out.meta["start_s"] = float(t_start)
    out.meta["rest_intervals"] = [[max(a, t_start), b] for a, b in
                                  out.meta.get("rest_intervals", []) if b > t_start]
    return out


def lose_reference(ds: Dataset, rng: np.random.Generator, loss_prob: float,
                   bursts: Sequence[tuple[float, float]] = ()) -> Dataset:
    """Lost reference packets: each independently with ``loss_prob``, and every packet that
    arrives inside one of the ``bursts`` (t0, t1) (a link outage)."""
    if ds.reference is None:
        return ds
    t = ds.reference[:, 0]
    keep = rng.random(t.size) >= loss_prob
    for a, b in bursts:
        keep &= _outside(t, a, b)
    out = _keep_rows(ds, np.ones(len(ds.imu), bool), np.ones(len(ds.attitude), bool),
                     np.ones(len(ds.baro), bool), keep, None)
    out.meta["reference_loss_prob"] = float(loss_prob)
    out.meta["reference_outages"] = [list(map(float, b)) for b in bursts]
    return out
