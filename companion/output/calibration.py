"""A calibration's outputs: the report printed, and the ``[calibration]`` TOML table that
:func:`companion.config.load_config` reads back (hand-formatted, deterministic)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from fusion.calibration import CalibrationReport
from fusion.static_detect import CleanStats


def _vec(v: Iterable[float], digits: int = 4) -> str:
    return "(" + ", ".join(f"{float(x):+.{digits}f}" for x in v) + ")"


def format_report(rep: CalibrationReport, source: str, imu: str,
                  stats: CleanStats | None, min_still: float) -> str:
    lines = [f"calibration from {source}", f"IMU: {imu}"]
    if stats is not None:
        lines.append(f"samples: {stats.total} ({stats.nonfinite} non-finite skipped, "
                     f"{stats.backwards} out of order skipped)")
    lines.append(f"still segments (≥ {min_still:g} s): {len(rep.segments)}")
    res = rep.fit.residuals_mg if rep.fit is not None else None
    if rep.segments:
        lines.append("   #  orientation  time (s)            n  mean accel (m/s²)"
                     "                residual (mg)")
    for i, (seg, lab) in enumerate(zip(rep.segments, rep.labels, strict=True)):
        r = f"{res[i]:+8.3f}" if res is not None else "       –"
        lines.append(f"  {i + 1:2d}  {lab:<11s}  {seg.t0:8.2f}–{seg.t1:<8.2f} {seg.n:6d}  "
                     f"{_vec(seg.accel_mean)}  {r}")
    lines.append(f"orientations present: {', '.join(rep.present) or 'none'}; "
                 f"missing: {', '.join(rep.missing) or 'none'}")
    lines.append(f"gravity: {rep.gravity:.5f} m/s² ({rep.gravity_source})")
    lines.extend(f"note: {n}" for n in rep.notes)
    if rep.fit is not None and not rep.refused:
        f = rep.fit
        lines.append(f"bias: {_vec(f.bias, 5)} m/s²  ±{_vec(f.bias_std, 5)} (1σ)")
        lines.append(f"gain: {_vec(f.gain, 6)}  ±{_vec(f.gain_std, 6)} (1σ)")
        if f.cross_axis:
            lines.append("cross-axis matrix M (y = M f + b): "
                         + "; ".join(_vec(row, 6) for row in f.matrix)
                         + " — the estimator applies the per-axis gains only")
        lines.append(f"condition number: {f.condition:.3g}, residuals "
                     f"{float(np.sqrt(np.mean(f.residuals_mg ** 2))):.3f} mg RMS")
    lines.append(f"verdict: {rep.verdict} — {rep.reason}")
    return "\n".join(lines)


def _toml_float(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError("non-finite value in the calibration")
    return repr(round(x, 9) + 0.0)


def _toml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)  # a JSON string is a TOML basic string


def _toml_array(vals: Iterable[Any], fmt: Callable[[Any], str] = _toml_float) -> str:
    return "[" + ", ".join(fmt(v) for v in vals) + "]"


def calibration_toml(rep: CalibrationReport, source: str) -> str:
    """The ``[calibration]`` table (hand-formatted, deterministic)."""
    f = rep.fit
    if f is None or rep.refused:
        raise ValueError("no calibration to write")
    out = [
        "# Accelerometer calibration written by `heightfuse calibrate` (fusion.calibration).",
        "# Model: y = diag(accel_gain) f + accel_bias_mps2, body FRD (level at rest: (0, 0, -g)).",
        f"# Note: {rep.notes[0]}." if rep.notes else "",
        "# Use it with --config FILE, or merge the table into your config.",
        "",
        "[calibration]",
        f"accel_bias_mps2 = {_toml_array(f.bias)}",
        f"accel_gain = {_toml_array(f.gain)}",
        f"gravity_mps2 = {_toml_float(rep.gravity)}",
        f"source = {_toml_str(source)}",
        "# informational (ignored by the estimator)",
        f"verdict = {_toml_str(rep.verdict)}",
        f"verdict_reason = {_toml_str(rep.reason)}",
        f"gravity_source = {_toml_str(rep.gravity_source)}",
        f"orientations = {_toml_array(rep.labels, _toml_str)}",
        f"residuals_mg = {_toml_array(f.residuals_mg)}",
        f"missing_orientations = {_toml_array(rep.missing, _toml_str)}",
        f"accel_bias_std_mps2 = {_toml_array(f.bias_std)}",
        f"accel_gain_std = {_toml_array(f.gain_std)}",
        f"condition_number = {_toml_float(f.condition)}",
    ]
    if f.cross_axis:
        out.append("cross_axis_matrix = [" + ", ".join(_toml_array(r) for r in f.matrix) + "]")
    return "\n".join(line for line in out if line is not None) + "\n"
