"""Configuration: the shipped default.toml is the code's defaults; bad files give clear
errors; later files and CLI overrides win."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import CONFIG

from companion.config import AppConfig, load_config
from companion.configdoc import render
from companion.errors import ConfigError


def test_default_toml_is_rendered_from_the_code() -> None:
    assert (CONFIG / "default.toml").read_text(encoding="utf-8") == render()


def test_default_toml_loads_to_the_defaults() -> None:
    cfg = load_config(CONFIG / "default.toml")
    ref = AppConfig()
    assert cfg.estimator == ref.estimator
    assert cfg.link == ref.link
    assert cfg.output == ref.output


@pytest.mark.parametrize("name", ["px4.toml", "ardupilot.toml", "calibration.example.toml"])
def test_shipped_configs_load(name: str) -> None:
    path = CONFIG / name
    if not path.exists():
        pytest.skip(f"{name} not shipped")
    load_config(path)


def test_later_files_and_overrides_win(tmp_path: Path) -> None:
    a = tmp_path / "a.toml"
    b = tmp_path / "b.toml"
    a.write_text("[baro]\nnoise_m = 0.3\ngate_sigma = 4.0\n")
    b.write_text("[baro]\nnoise_m = 0.2\n")
    cfg = load_config([a, b], overrides={"baro.gate_sigma": 6.0, "output.rate_hz": None})
    assert cfg.estimator.baro.noise_m == 0.2
    assert cfg.estimator.baro.gate_sigma == 6.0
    assert cfg.output.rate_hz == AppConfig().output.rate_hz


def test_calibration_table(tmp_path: Path) -> None:
    p = tmp_path / "cal.toml"
    p.write_text(
        "[calibration]\naccel_bias_mps2 = [0.1, -0.2, 0.3]\naccel_gain = [1.001, 0.999, 1.0]\n"
        "gravity_mps2 = 9.81\nsource = 'bench'\nverdict = 'good'\n"
    )
    cal = load_config(p).estimator.calibration
    assert cal is not None
    assert cal.bias == (0.1, -0.2, 0.3)
    assert cal.gain == (1.001, 0.999, 1.0)
    assert cal.gravity == 9.81


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[baro]\nnoise = 1.0\n", "unknown option baro.noise"),
        ("[nosuch]\nx = 1\n", r"unknown table \[nosuch\]"),
        ("[baro]\nnoise_m = 'big'\n", "expected a number"),
        ("[zero_velocity]\nenabled = 1\n", "expected true or false"),
        ("[baro\n", "not valid TOML"),
        ("[calibration]\naccel_gain = [2.0, 1.0, 1.0]\n", "implausible accelerometer gain"),
    ],
)
def test_bad_config_is_a_clear_error(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent/heightfuse.toml")
