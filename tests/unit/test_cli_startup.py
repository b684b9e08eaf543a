"""The command line loads only the application it runs (startup counts in a short replay)."""

from __future__ import annotations

import subprocess
import sys

from companion.apps import cli


def test_requested_names_the_one_application() -> None:
    assert cli.requested(["replay", "x.tlog"]) == ("replay",)
    assert cli.requested(["-v", "-q", "bench", "speed"]) == ("bench",)
    assert cli.requested([]) == cli.COMMANDS  # the help lists them all
    assert cli.requested(["--help"]) == cli.COMMANDS
    assert cli.requested(["rpelay"]) == cli.COMMANDS  # argparse's error lists the choices


def test_replay_does_not_import_the_live_companion_or_the_benchmarks() -> None:
    code = (
        "import sys\n"
        "from companion.apps import cli\n"
        "cli.build_parser(cli.requested(['replay', 'x.tlog']))\n"
        "heavy = [m for m in ('companion.apps.run', 'companion.apps.bench',\n"
        "                     'companion.apps.bench_attack', 'companion.apps.bench_live')\n"
        "         if m in sys.modules]\n"
        "print(','.join(heavy) or 'none')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == "none"


def test_unknown_command_is_a_usage_error_listing_the_commands() -> None:
    out = subprocess.run([sys.executable, "-m", "companion", "rpelay"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2
    assert "replay" in out.stderr and "bench" in out.stderr
