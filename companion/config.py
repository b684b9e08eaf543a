"""TOML configuration (read with :mod:`tomllib`) onto dataclasses with working defaults.

Layout of a config file (every table and key optional; see ``config/default.toml``)::

    [filter] [baro] [reference] [gnss] [zero_velocity] [site] [calibration]   -> fusion.config
    [link] [output] [replay]                                           -> this module

CLI flags override the file: callers pass them as ``overrides`` ("table.key" -> value).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from companion.io.files import open_regular
from fusion.config import EstimatorConfig
from fusion.imu_model import AccelCalibration


@dataclass(slots=True)
class LinkConfig:
    connect: str = "udpin:0.0.0.0:14540"
    reference: str | None = None  # a second connection for the reference barometer
    source_system: int | None = None  # our sysid; None: follow the autopilot's
    source_component: int = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    vehicle_sysid: int | None = None  # None: the first autopilot heard
    reference_sysid: int | None = None  # the main link's reference; None: none (live)
    decoder: str = "fast"  # UDP: fast (the project's parser) | pymavlink
    batch_receive: bool = True  # kernel-stamped links: read in batches before each send
    signing_key_file: str | None = None  # MAVLink 2 signing: sign, and refuse unsigned
    signing_timestamp_file: str | None = None  # None: beside the key (KEY.timestamp)
    signing_link_id: int = 1  # our link id in signatures (the reference link: +1)
    imu_rate_hz: float = 250.0  # asked for; use what arrives
    attitude_rate_hz: float = 100.0
    pressure_rate_hz: float = 50.0
    reference_rate_hz: float = 10.0  # asked of a reference on its own link
    heartbeat_rate_hz: float = 1.0
    answer_timesync: bool = True
    link_timeout_s: float = 3.0


@dataclass(slots=True)
class OutputConfig:
    message: str = "auto"  # auto | odometry | vision | distance
    rate_hz: float = 30.0
    autopilot: str = "auto"  # auto | px4 | ardupilot
    echo_local_xy: bool = True  # x, y from the autopilot's LOCAL_POSITION_NED (else 0, 0)
    datum_from_autopilot: bool = True
    quality: int = 100
    distance_min_cm: int = 1
    distance_max_cm: int = 10000
    status_period_s: float = 5.0
    bridge_max_s: float = 2.0  # an input pause is bridged with predictions this long ...
    bridge_max_std_m: float = 1.5  # ... while their σ stays below this; then silent
    max_speed_mps: float = 30.0  # step guard: |Δh| ≤ this × Δt + 3σ between healthy outputs
    reset_glide_mps: float = 0.5  # ArduPilot: a height reset glided at this rate (0: stepped)


@dataclass(slots=True)
class ReplayConfig:
    smooth: bool = False
    progress: bool = True


@dataclass(slots=True)
class AppConfig:
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    source: str = "defaults"  # where the config came from (for the summary)
    calibration_source: str = "none"


_ESTIMATOR_TABLES = ("filter", "baro", "reference", "gnss", "zero_velocity", "site")
_APP_TABLES = ("link", "output", "replay")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert one TOML value against the dataclass field's annotation."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(value, args[0], key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def _apply(obj: Any, table: dict[str, Any], prefix: str) -> None:
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj)}
    for key, value in table.items():
        if key not in names:
            raise ConfigError(f"unknown option {prefix}.{key}")
        setattr(obj, key, _coerce(value, hints[key], f"{prefix}.{key}"))


def calibration_from_table(table: dict[str, Any]) -> AccelCalibration:
    """The ``[calibration]`` table written by ``heightfuse calibrate --out``."""
    try:
        bias = tuple(float(v) for v in table.get("accel_bias_mps2", (0.0, 0.0, 0.0)))
        gain = tuple(float(v) for v in table.get("accel_gain", (1.0, 1.0, 1.0)))
        gravity = float(table.get("gravity_mps2", 9.80665))
        if len(bias) != 3 or len(gain) != 3:
            raise ConfigError("calibration: accel_bias_mps2 and accel_gain need 3 values")
        return AccelCalibration(bias=(bias[0], bias[1], bias[2]),
                                gain=(gain[0], gain[1], gain[2]), gravity=gravity,
                                source=str(table.get("source", "config")))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"calibration: {exc}") from exc


def merge_tables(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def config_from_tables(data: dict[str, Any], source: str = "defaults") -> AppConfig:
    cfg = AppConfig(source=source)
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"top-level key {name!r} must be a table")
        if name in _ESTIMATOR_TABLES:
            _apply(getattr(cfg.estimator, name), table, name)
        elif name in _APP_TABLES:
            _apply(getattr(cfg, name), table, name)
        elif name == "calibration":
            cfg.estimator.calibration = calibration_from_table(table)
            cfg.calibration_source = f"{source} [calibration]"
        elif name in ("meta", "residuals"):
            continue  # informational tables written by tools
        else:
            raise ConfigError(f"unknown table [{name}]")
    check_app(cfg)
    return cfg


def _in_range(key: str, value: float | None, lo: float, hi: float) -> None:
    if value is not None and not lo <= value <= hi:  # NaN fails too
        raise ConfigError(f"{key} = {value!r}: must be within {lo:g} … {hi:g}")


def check_link(ln: LinkConfig) -> None:
    """The ids the link puts into MAVLink fields must fit them: system and component ids
    1–255 (0 is the broadcast address), the signing link id with room for the reference
    link's (+1). A one-line ConfigError at start, instead of a message that cannot be packed
    at the first send."""
    for key in ("source_system", "vehicle_sysid", "reference_sysid", "source_component"):
        _in_range(f"link.{key}", getattr(ln, key), 1, 255)
    _in_range("link.signing_link_id", ln.signing_link_id, 0, 254)


def check_output(out: OutputConfig) -> None:
    """ODOMETRY's quality 0–100, DISTANCE_SENSOR's limits in its uint16 centimetres, and a
    positive output rate (as :func:`check_link`)."""
    _in_range("output.quality", out.quality, 0, 100)
    _in_range("output.distance_min_cm", out.distance_min_cm, 0, 65534)
    _in_range("output.distance_max_cm", out.distance_max_cm, out.distance_min_cm + 1, 65535)
    if not 0.0 < out.rate_hz < math.inf:
        raise ConfigError(f"output.rate_hz = {out.rate_hz!r}: must be positive")


def check_app(cfg: AppConfig) -> None:
    """Every configuration built from tables passes these (:func:`config_from_tables`)."""
    check_link(cfg.link)
    check_output(cfg.output)


MAX_CONFIG_BYTES = 1 << 20
"""A configuration is a few kilobytes: a larger file is something else named by mistake."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML file. ConfigError (one line) for a file that is missing, not a
    regular file (a FIFO, ``/dev/zero`` or a terminal would block or never end: refused
    before any read), larger than :data:`MAX_CONFIG_BYTES`, not UTF-8 text or not TOML."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"config file not found: {p}")
    fd = open_regular(p, ConfigError)
    try:
        with os.fdopen(fd, "rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from exc
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_CONFIG_BYTES >> 20} MB: not a configuration")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML (not UTF-8 text at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc


def load_config(
    paths: str | Path | list[str | Path] | None = None,
    overrides: dict[str, Any] | None = None,
) -> AppConfig:
    """Defaults, then each file in order (later wins), then ``overrides`` ("table.key")."""
    if paths is None:
        paths = []
    elif isinstance(paths, str | Path):
        paths = [paths]
    data: dict[str, Any] = {}
    for p in paths:
        data = merge_tables(data, read_toml(p))
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        table, _, key = dotted.partition(".")
        data.setdefault(table, {})[key] = value
    source = ", ".join(str(p) for p in paths) or "defaults"
    return config_from_tables(data, source)
