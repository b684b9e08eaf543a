"""Accelerometer calibration from static orientations (the paper's procedure), numpy only.

Model (the paper's eq. 2 without noise, :mod:`fusion.imu_model`): at rest the accelerometer
reads ``y = (I + Δ) g₀ + b`` where g₀ is the specific force of gravity in the body frame,
|g₀| = g (local gravity), b the bias and I + Δ = diag(k) the per-axis gain. The direction of
g₀ in each still pose is unknown, so the poses are solved jointly: with u = T (y − b) and
T = diag(1/k) (or, with cross-axis terms, an upper-triangular T whose inverse M gives
y = M f + b), each still segment i gives one residual

    r_i = |T (y_i − b)| − g                                   (the classic ellipsoid fit)

minimised over the 6 (or 9) parameters by Levenberg–Marquardt. References: Skog & Händel,
"Calibration of a MEMS inertial measurement unit", IMEKO XVII (2006); Frosio, Pedersini,
Borghese, "Autocalibration of MEMS accelerometers", IEEE TIM 58(6) (2009).

*Gain and g are not separable from static data*: scaling every gain by c and g by c gives the
same residuals. The fit therefore fixes g to the local value (WGS-84 normal gravity with the
free-air correction, :func:`fusion.atmosphere.normal_gravity`, or a given g; standard
gravity otherwise) — an error δg in it becomes a common gain error δg/g.

Quality: the geometry is judged by the condition number of the column-scaled Jacobian
(bias columns in m/s², gain columns multiplied by 1/g so both are in m/s²): the six faces
(±x, ±y, ±z down) give 1. Per-orientation residuals are reported in mg (1 mg = 9.80665e-3
m/s²). Refusals (never a wrong answer): no still segment, saturation, fewer distinct
directions than unknowns, a condition number above the limit, no convergence, implausible
values or residuals too large for static poses.

FRD body frame: at rest and level the accelerometer reads (0, 0, −g) — the "+z down" pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fusion.atmosphere import G0
from fusion.imu_model import AccelCalibration
from fusion.static_detect import StillSegment

MG = G0 / 1000.0  # one milli-g in m/s²

ORIENTATIONS = ("+z down", "-x down", "+x down", "+y down", "-y down", "-z down")
PROMPTS = {
    "+z down": "level and upright (its normal attitude, z axis down)",
    "-z down": "upside down (z axis up)",
    "+x down": "nose down (x axis down)",
    "-x down": "nose up (x axis up)",
    "+y down": "on its right side (y axis down)",
    "-y down": "on its left side (y axis up)",
}
TILTED = "tilted"

AMBIGUITY_NOTE = (
    "from static data alone a common gain and g cannot be told apart: g is fixed to the "
    "local value {g:.5f} m/s², and an error δg in it becomes a common gain error δg/g"
)


class CalibrationRefusedError(Exception):
    """The data cannot give a trustworthy calibration (the message says why)."""


# --------------------------------------------------------------------------- orientation


def down_direction(accel_mean: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Unit vector of "down" in the body frame: at rest the specific force points up."""
    y = np.asarray(accel_mean, dtype=float)
    n = float(np.linalg.norm(y))
    if not n > 0.0:
        raise ValueError("zero specific force: not a static pose")
    return -y / n


def classify_orientation(accel_mean: tuple[float, float, float] | np.ndarray,
                         tolerance_deg: float = 20.0) -> str:
    """Which body axis points down ("+z down" = level) or ``"tilted"`` when none is within
    ``tolerance_deg`` of the vertical."""
    d = down_direction(accel_mean)
    k = int(np.argmax(np.abs(d)))
    if abs(d[k]) < math.cos(math.radians(tolerance_deg)):
        return TILTED
    return f"{'+' if d[k] > 0 else '-'}{'xyz'[k]} down"


def coverage(labels: list[str]) -> tuple[list[str], list[str]]:
    """(present, missing) among the six faces, in the order of :data:`ORIENTATIONS`."""
    present = [o for o in ORIENTATIONS if o in labels]
    missing = [o for o in ORIENTATIONS if o not in labels]
    return present, missing


def distinct_directions(means: np.ndarray, merge_deg: float = 15.0) -> int:
    """Number of clusters of down-directions more than ``merge_deg`` apart (greedy)."""
    reps: list[np.ndarray] = []
    cos_lim = math.cos(math.radians(merge_deg))
    for y in means:
        d = down_direction(y)
        if not any(float(d @ r) >= cos_lim for r in reps):
            reps.append(d)
    return len(reps)


# --------------------------------------------------------------------------- the fit


@dataclass(slots=True)
class FitResult:
    bias: np.ndarray  # (3,) m/s²
    gain: np.ndarray  # (3,) diagonal of M (1 + Δ)
    matrix: np.ndarray  # (3, 3) M: y = M f + b (diagonal unless cross_axis)
    residuals: np.ndarray  # (N,) m/s², |T (y_i − b)| − g
    condition: float  # of the column-scaled Jacobian at the solution
    iterations: int
    converged: bool
    dof: int
    bias_std: np.ndarray  # (3,) 1σ, m/s²
    gain_std: np.ndarray  # (3,) 1σ
    cross_axis: bool = False

    @property
    def residuals_mg(self) -> np.ndarray:
        return self.residuals / MG


def _unpack(p: np.ndarray, cross_axis: bool) -> tuple[np.ndarray, np.ndarray]:
    b = p[:3]
    T = np.diag(p[3:6])
    if cross_axis:
        T[0, 1], T[0, 2], T[1, 2] = p[6], p[7], p[8]
    return b, T


_UPPER = ((0, 1), (0, 2), (1, 2))


def _residuals_jacobian(p: np.ndarray, Y: np.ndarray, g: float,
                        cross_axis: bool) -> tuple[np.ndarray, np.ndarray]:
    b, T = _unpack(p, cross_axis)
    D = Y - b  # (N, 3)
    U = D @ T.T  # u_i = T d_i
    n = np.linalg.norm(U, axis=1)
    r = n - g
    J = np.zeros((len(Y), len(p)))
    J[:, :3] = -(U @ T) / n[:, None]  # ∂|u|/∂b = −uᵀT/|u|
    for j in range(3):  # ∂|u|/∂T_jj = u_j d_j / |u|
        J[:, 3 + j] = U[:, j] * D[:, j] / n
    if cross_axis:
        for c, (j, l) in enumerate(_UPPER):
            J[:, 6 + c] = U[:, j] * D[:, l] / n
    return r, J


def _scaled_condition(J: np.ndarray, scale_mps2: float) -> float:
    """Condition number with the T columns scaled by 1/|y − b| (both kinds in m/s²)."""
    scale = np.ones(J.shape[1])
    scale[3:] = 1.0 / scale_mps2
    s = np.linalg.svd(J * scale, compute_uv=False)
    if len(s) < J.shape[1] or s[-1] <= 0.0:
        return math.inf
    return float(s[0] / s[-1])


def fit_ellipsoid(means: np.ndarray, gravity: float = G0, cross_axis: bool = False,
                  noise_mps2: np.ndarray | None = None, max_iter: int = 100) -> FitResult:
    """Levenberg–Marquardt fit of bias and gain (and cross-axis terms) to the still means.

    ``means``: (N, 3) mean accelerometer readings of N still segments; ``noise_mps2``:
    optional (N,) standard error of each mean, used as a floor for the parameter σ.
    """
    Y = np.asarray(means, dtype=float).reshape(-1, 3)
    npar = 9 if cross_axis else 6
    if len(Y) < npar:
        raise CalibrationRefusedError(f"{len(Y)} still segments for {npar} unknowns")
    p = np.zeros(npar)
    p[3:6] = gravity / float(np.mean(np.linalg.norm(Y, axis=1)))
    r, J = _residuals_jacobian(p, Y, gravity, cross_axis)
    cost = float(r @ r)
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        A = J.T @ J
        gvec = J.T @ r
        try:
            step = np.linalg.solve(A + lam * np.diag(np.maximum(np.diag(A), 1e-12)), -gvec)
        except np.linalg.LinAlgError:
            break
        p_new = p + step
        r_new, J_new = _residuals_jacobian(p_new, Y, gravity, cross_axis)
        cost_new = float(r_new @ r_new)
        if np.isfinite(cost_new) and cost_new <= cost:
            p, r, J, cost = p_new, r_new, J_new, cost_new
            lam = max(lam / 3.0, 1e-12)
            small = np.abs(step[:3]).max() < 1e-9 and np.abs(step[3:]).max() < 1e-10
            if small or cost < 1e-24:
                converged = True
                break
        else:
            lam *= 4.0
            if lam > 1e12:
                break
    b, T = _unpack(p, cross_axis)
    try:
        M = np.linalg.inv(T)
    except np.linalg.LinAlgError:
        M = np.full((3, 3), np.nan)
    dof = len(Y) - npar
    cond = _scaled_condition(J, float(np.mean(np.linalg.norm(Y - b, axis=1))))
    s2 = cost / dof if dof > 0 else 0.0
    if noise_mps2 is not None and len(noise_mps2):
        s2 = max(s2, float(np.mean(np.square(noise_mps2))))
    bias_std = np.full(3, np.nan)
    gain_std = np.full(3, np.nan)
    if math.isfinite(cond):
        cov = s2 * np.linalg.pinv(J.T @ J)
        bias_std = np.sqrt(np.maximum(np.diag(cov)[:3], 0.0))
        # k = 1/t: σ_k = σ_t / t²
        t_diag = np.diag(T)
        gain_std = np.sqrt(np.maximum(np.diag(cov)[3:6], 0.0)) / t_diag**2
    return FitResult(bias=b.copy(), gain=np.diag(M).copy(), matrix=M, residuals=r,
                     condition=cond, iterations=it, converged=converged, dof=dof,
                     bias_std=bias_std, gain_std=gain_std, cross_axis=cross_axis)


# --------------------------------------------------------------------------- assessment


@dataclass(slots=True, frozen=True)
class CalibrationOptions:
    gravity: float = G0
    gravity_source: str = "standard gravity; give latitude and altitude, or g, for local"
    cross_axis: bool = False
    orientation_tolerance_deg: float = 20.0  # within this of a face: that face
    direction_merge_deg: float = 15.0  # closer than this: the same direction
    cond_good: float = 10.0
    cond_max: float = 100.0
    # a pose inconsistent by E mg shows as residuals of about E/4 (the fit spreads it) and
    # moves the bias by about E/10: "good" keeps the bias error below ~1 mg
    good_rms_mg: float = 1.0  # good: RMS residual below this ...
    good_max_mg: float = 2.5  # ... and no residual above this
    refuse_max_mg: float = 20.0  # any residual above this: not static poses, refused
    max_bias_mps2: float = 3.0
    max_gain_error: float = 0.1  # |k − 1| above this: implausible
    repeat_run: int = 25  # StillConfig.repeat_run: exact repeats that mean clipping


@dataclass(slots=True)
class CalibrationReport:
    verdict: str  # "good" | "marginal" | "refused"
    reason: str
    segments: list[StillSegment]
    labels: list[str]
    present: list[str]
    missing: list[str]
    gravity: float
    gravity_source: str
    fit: FitResult | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def refused(self) -> bool:
        return self.verdict == "refused"

    def calibration(self, source: str = "calibrate") -> AccelCalibration:
        """The result as the estimator's :class:`AccelCalibration` (per-axis terms)."""
        if self.fit is None or self.refused:
            raise CalibrationRefusedError(self.reason)
        b, k = self.fit.bias, self.fit.gain
        return AccelCalibration(bias=(float(b[0]), float(b[1]), float(b[2])),
                                gain=(float(k[0]), float(k[1]), float(k[2])),
                                gravity=self.gravity, source=source)


def _fmt_list(items: list[str]) -> str:
    return ", ".join(items) if items else "none"


def assess(segments: list[StillSegment], options: CalibrationOptions | None = None,
           longest_still_s: float | None = None,
           min_duration_s: float | None = None) -> CalibrationReport:
    """Fit the still segments and judge the result. Refusals come back as
    ``verdict == "refused"`` with a one-line ``reason`` (no exception)."""
    opt = options or CalibrationOptions()
    g = opt.gravity
    labels = [classify_orientation(s.accel_mean, opt.orientation_tolerance_deg)
              for s in segments]
    present, missing = coverage(labels)
    notes = [AMBIGUITY_NOTE.format(g=g)]
    rep = CalibrationReport("refused", "", list(segments), labels, present, missing, g,
                            opt.gravity_source, None, notes)
    npar = 9 if opt.cross_axis else 6
    if not segments:
        parts = []
        if longest_still_s:
            parts.append(f"longest still run {longest_still_s:.1f} s")
        if min_duration_s:
            parts.append(f"need {min_duration_s:g} s")
        detail = f" ({', '.join(parts)})" if parts else ""
        rep.reason = f"no still segments: the vehicle was moving{detail}"
        return rep
    sat = [i for i, s in enumerate(segments) if s.saturated(opt.repeat_run)]
    if sat:
        s = segments[sat[0]]
        if s.clipped:
            why, hint = f"{s.clipped} samples at the clip level", "check the sensor range"
        else:
            why = f"{s.max_repeat} identical samples at the extreme"
            hint = ("check the sensor range (a noise-free simulator repeats too: raise the "
                    "repeat limit)")
        rep.reason = (f"saturation: {len(sat)} of {len(segments)} still segments are clipped "
                      f"({why} in the segment at t={s.t0:.1f} s); {hint}")
        return rep
    Y = np.asarray([s.accel_mean for s in segments])
    ndir = distinct_directions(Y, opt.direction_merge_deg)
    if ndir < npar:
        what = "bias, gain and cross-axis terms" if opt.cross_axis else "bias and gain"
        rep.reason = (f"too few orientations: {ndir} distinct direction{'s' if ndir != 1 else ''},"
                      f" need at least {npar}"
                      f" for {what} (missing: {_fmt_list(missing)})")
        return rep
    se = np.asarray([math.sqrt(float(np.mean(np.square(s.accel_std))) / max(s.n, 1))
                     for s in segments])
    try:
        fit = fit_ellipsoid(Y, g, opt.cross_axis, noise_mps2=se)
    except CalibrationRefusedError as exc:
        rep.reason = str(exc)
        return rep
    rep.fit = fit
    geometry = (f"poorly conditioned geometry (condition number {fit.condition:.3g} > "
                f"{opt.cond_max:g}); missing: {_fmt_list(missing)}"
                + ("; cross-axis terms need tilted poses" if opt.cross_axis else ""))
    if not math.isfinite(fit.condition):
        rep.reason = geometry
        return rep
    if not np.all(np.isfinite(fit.matrix)) or np.abs(fit.gain - 1.0).max() > opt.max_gain_error:
        rep.reason = (f"implausible gains {np.round(fit.gain, 4).tolist()} (wrong units or "
                      f"not static poses?)")
        return rep
    if np.abs(fit.bias).max() > opt.max_bias_mps2:
        rep.reason = f"implausible bias {np.round(fit.bias, 4).tolist()} m/s²"
        return rep
    if fit.condition > opt.cond_max:
        rep.reason = geometry
        return rep
    if not fit.converged:
        rep.reason = f"the fit did not converge in {fit.iterations} iterations"
        return rep
    res_mg = np.abs(fit.residuals_mg)
    worst = float(res_mg.max())
    rms = float(np.sqrt(np.mean(res_mg**2)))
    if worst > opt.refuse_max_mg:
        i = int(np.argmax(res_mg))
        rep.reason = (f"residual of {worst:.1f} mg in the {labels[i]} segment at "
                      f"t={segments[i].t0:.1f} s: not a consistent set of static poses")
        return rep
    problems: list[str] = []
    if fit.dof == 0:
        problems.append("exactly determined: residuals are zero by construction and check "
                        "nothing (add a tilted pose)")
    if fit.condition > opt.cond_good:
        problems.append(f"weak geometry (condition number {fit.condition:.3g})")
    if rms > opt.good_rms_mg or worst > opt.good_max_mg:
        problems.append(f"residuals {rms:.2f} mg RMS, {worst:.2f} mg max")
    if missing:
        notes.append(f"missing orientations: {_fmt_list(missing)}")
    if problems:
        rep.verdict, rep.reason = "marginal", "; ".join(problems)
    else:
        rep.verdict = "good"
        rep.reason = (f"{len(segments)} poses in {ndir} directions, residuals {rms:.2f} mg RMS "
                      f"({worst:.2f} max), condition number {fit.condition:.3g}")
    return rep


# --------------------------------------------------------------------------- simulation


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def _qrot(q: np.ndarray) -> np.ndarray:
    """Body→NED rotation matrix of the unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _qeuler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    d = float(q0 @ q1)
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        out: np.ndarray = q / np.linalg.norm(q)
        return out
    th = math.acos(d)
    return (math.sin((1 - s) * th) * q0 + math.sin(s * th) * q1) / math.sin(th)


D2R = math.pi / 180.0
# (roll, pitch, yaw) in degrees: the six faces, then tilted poses for redundancy
SIX_FACES = {
    "+z down": (0.0, 0.0, 0.0),
    "-x down": (0.0, 90.0, 30.0),
    "+x down": (0.0, -90.0, 60.0),
    "+y down": (90.0, 0.0, 90.0),
    "-y down": (-90.0, 0.0, 120.0),
    "-z down": (180.0, 0.0, 150.0),
}
TILTED_POSES = ((30.0, 25.0, 10.0), (-40.0, -35.0, 200.0), (135.0, 30.0, 300.0))


@dataclass(slots=True)
class SimulatedSession:
    t: np.ndarray  # (N,) s
    accel: np.ndarray  # (N, 3) m/s², FRD, with bias, gain and noise
    gyro: np.ndarray  # (N, 3) rad/s
    poses: list[tuple[float, float, float]]  # (roll, pitch, yaw) deg per still pose
    still_spans: list[tuple[float, float]]  # true still intervals (s)
    bias: tuple[float, float, float]
    gain: tuple[float, float, float]
    gravity: float


def simulate_static_session(
    poses: list[tuple[float, float, float]] | None = None,
    still_s: float = 4.0,
    move_s: float = 2.0,
    rate_hz: float = 200.0,
    bias: tuple[float, float, float] = (0.12, -0.08, 0.20),
    gain: tuple[float, float, float] = (1.002, 0.997, 1.004),
    accel_noise_mps2: float = 0.02,
    gyro_noise_rps: float = 0.002,
    gravity: float = G0,
    handling_accel_mps2: float = 0.8,
    seed: int = 0,
    t0: float = 0.0,
) -> SimulatedSession:
    """A bench session: still in each pose for ``still_s``, rotated to the next over
    ``move_s`` (smooth slerp, with a hand-carried translational acceleration bump), read by
    an accelerometer with the given bias, per-axis gain and white noise. Default poses: the
    six faces then three tilted ones. Deterministic for a given ``seed``."""
    rng = np.random.default_rng(seed)
    if poses is None:
        poses = [*SIX_FACES.values(), *TILTED_POSES]
    dt = 1.0 / rate_hz
    n_still = round(still_s * rate_hz)
    n_move = round(move_s * rate_hz)
    quats = [_qeuler(r * D2R, p * D2R, y * D2R) for r, p, y in poses]
    q_list: list[np.ndarray] = []
    a_ned: list[np.ndarray] = []
    spans: list[tuple[float, float]] = []
    for i, q in enumerate(quats):
        start = len(q_list)
        q_list.extend([q] * n_still)
        a_ned.extend([np.zeros(3)] * n_still)
        spans.append((t0 + start * dt, t0 + (start + n_still - 1) * dt))
        if i + 1 < len(quats):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            for k in range(1, n_move + 1):
                s = k / (n_move + 1)
                smooth = 0.5 - 0.5 * math.cos(math.pi * s)
                q_list.append(_slerp(q, quats[i + 1], smooth))
                a_ned.append(handling_accel_mps2 * math.sin(2 * math.pi * s) * direction)
    Q = np.asarray(q_list)
    n = len(Q)
    g_ned = np.array([0.0, 0.0, gravity])
    f = np.empty((n, 3))
    omega = np.zeros((n, 3))
    for k in range(n):
        R = _qrot(Q[k])
        f[k] = R.T @ (a_ned[k] - g_ned)
        if k + 1 < n:
            dq = _qmul(Q[k] * np.array([1, -1, -1, -1]), Q[k + 1])
            if dq[0] < 0:
                dq = -dq
            omega[k] = 2.0 * dq[1:] / dt
    k_arr = np.asarray(gain)
    b_arr = np.asarray(bias)
    accel = f * k_arr + b_arr + rng.normal(scale=accel_noise_mps2, size=(n, 3))
    gyro = omega + rng.normal(scale=gyro_noise_rps, size=(n, 3))
    t = t0 + np.arange(n) * dt
    return SimulatedSession(t=t, accel=accel, gyro=gyro, poses=list(poses), still_spans=spans,
                            bias=(bias[0], bias[1], bias[2]), gain=(gain[0], gain[1], gain[2]),
                            gravity=gravity)
