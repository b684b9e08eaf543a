"""Configuration: the shipped default.toml is the code's defaults; bad files give clear
errors; later files and CLI overrides win."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import CONFIG

from companion.api import HeightFuse
from companion.apps.cli import main
from companion.apps.run import check_separate_links
from companion.config import AppConfig, LinkConfig, load_config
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
        # what MAVLink fields cannot carry: refused at start, not at the first send
        ("[link]\nsource_component = 300\n", r"link.source_component = 300: must be within 1"),
        ("[link]\nsource_system = 0\n", r"link.source_system = 0: must be within 1"),
        ("[link]\nvehicle_sysid = 999\n", "link.vehicle_sysid"),
        ("[link]\nreference_sysid = -1\n", "link.reference_sysid"),
        ("[link]\nsigning_link_id = 255\n", "link.signing_link_id"),
        ("[output]\nquality = 101\n", "output.quality"),
        ("[output]\ndistance_max_cm = 70000\n", "output.distance_max_cm"),
        ("[output]\ndistance_min_cm = 500\ndistance_max_cm = 500\n", "output.distance_max_cm"),
        ("[output]\nrate_hz = 0\n", "output.rate_hz = 0.0: must be positive"),
        ("[output]\nrate_hz = inf\n", "output.rate_hz"),
    ],
)
def test_bad_config_is_a_clear_error(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_ids_from_the_command_line_are_checked_too() -> None:
    """Flags reach the configuration as overrides, so they meet the same checks."""
    with pytest.raises(ConfigError, match=r"link\.vehicle_sysid = 256"):
        load_config([], {"link.vehicle_sysid": 256})
    assert load_config([], {"link.vehicle_sysid": 255}).link.vehicle_sysid == 255


def test_ids_built_in_code_are_checked_where_they_are_used(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``heightfuse calibrate`` builds its link from flags, the API takes an AppConfig made
    in code: both meet the same checks (a one-line error, a ValueError)."""
    argv = ["calibrate", "--connect", "udpin:127.0.0.1:0", "--source-system", "300"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["heightfuse calibrate: error: link.source_system = 300: must be within "
                   "1 … 255"]
    with pytest.raises(ValueError, match=r"link\.source_component"):
        HeightFuse(AppConfig(link=LinkConfig(source_component=0)))
    argv = ["replay", str(tmp_path / "nosuch.tlog"), "--out", str(tmp_path / "x.csv"),
            "--vehicle-sysid", "999"]
    assert main(argv) == 2  # before the log is even looked at
    assert "link.vehicle_sysid = 999" in capsys.readouterr().err


@pytest.mark.parametrize("what", ["binary", "huge", "directory", "device", "fifo"])
def test_what_is_no_config_file_is_refused_at_once(tmp_path: Path, what: str) -> None:
    """A log named as the config was a UnicodeDecodeError traceback, ``--config /dev/zero``
    read for ever: each is a one-line ConfigError now, before or instead of the read."""
    p = tmp_path / "c.toml"
    match = {"binary": "not UTF-8 text at byte 1", "huge": "larger than 1 MB",
             "directory": "not a regular file", "device": "not a regular file",
             "fifo": "not a regular file"}[what]
    if what == "binary":
        p.write_bytes(b"a\xfe\xff = 1\n")
    elif what == "huge":
        p.write_text("# padding\n" * 200_000)
    elif what == "directory":
        p.mkdir()
    elif what == "device":
        if not Path("/dev/zero").exists():
            pytest.skip("needs /dev/zero")
        p = Path("/dev/zero")
    else:
        if not hasattr(os, "mkfifo"):
            pytest.skip("needs FIFOs")
        os.mkfifo(p)  # nobody writes it: a read would block
    with pytest.raises(ConfigError, match=match):
        load_config(p)


@pytest.mark.parametrize(("connect", "reference", "refused"), [
    ("udpin:127.0.0.1:14560", "udpin:127.0.0.1:14560", True),
    ("udpin:0.0.0.0:14560", "udpin:127.0.0.1:14560", True),
    ("udp:127.0.0.1:14560", "udpin::14560", True),
    ("udpin:127.0.0.1:14560", "udpin:127.0.0.1:14561", False),
    ("udpin:127.0.0.1:14560", "udpout:127.0.0.1:14560", False),  # sends there, binds none
    ("udpin:127.0.0.2:14560", "udpin:127.0.0.1:14560", False),
    ("/dev/ttyACM0", "/dev/ttyACM0", True),
    ("udpin:127.0.0.1:14560", "can:virtual:0", False),
    ("udpin:127.0.0.1:0", "udpin:127.0.0.1:0", False),  # each its own free port
])
def test_a_reference_that_listens_where_the_autopilot_does_is_refused(
        connect: str, reference: str, refused: bool,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Two sockets on one UDP port (the kernel hands each datagram to one of them) or one
    connection string twice: the main link would lose the autopilot's traffic. Before,
    ``run`` started with both and stayed silent."""
    if refused:
        with pytest.raises(ConfigError, match=r"link\.reference"):
            check_separate_links(connect, reference)
    else:
        check_separate_links(connect, reference)
    if refused and connect.startswith("udp"):
        assert main(["run", "--connect", connect, "--reference", reference]) == 2
        assert "link.reference" in capsys.readouterr().err


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent/heightfuse.toml")
