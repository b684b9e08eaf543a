"""The one conftest: the paths the tests read, the skips when the shared recordings are
absent, and the backend parameter of the live tests.

The shared recordings (ArduCopter/PX4 SITL and a real flight) live in a folder ``shared``
beside the checkout and are not ours to commit: a test that needs one skips when it is
absent. Import the names below with ``from conftest import ...``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]  # the checkout
FIXTURES = ROOT / "sitl_fixtures"  # our simulated autopilot's recordings, with truth
CONFIG = ROOT / "config"
EXAMPLES = ROOT / "examples"
SHARED = ROOT / ".." / "shared"
SITL_LOGS = SHARED / "sitl_logs"
REAL_LOG = SHARED / "real_logs" / "arducopter-log171.bin"

BACKENDS = ["pymavlink"]
try:  # the live tests run on the MAVSDK backend too when it imports
    import companion.io.mavsdk_transport  # noqa: F401

    BACKENDS.append("mavsdk")
except ImportError:
    pass


def need(path: Path) -> Path:
    """``path``, or skip the test when it is absent (a shared recording)."""
    if not path.exists():
        pytest.skip(f"{path} absent")
    return path


def needs(path: Path) -> pytest.MarkDecorator:
    """Skip marker for a test that reads ``path``."""
    return pytest.mark.skipif(not path.exists(), reason=f"{path.name} absent")


def shared_sitl_tlogs() -> list[Path]:
    """Every shared SITL tlog (ArduCopter, then PX4); empty when they are absent."""
    if not SITL_LOGS.is_dir():
        return []
    return sorted(SITL_LOGS.glob("*.tlog")) + sorted((SITL_LOGS / "px4").glob("*.tlog"))


def fixture_tlogs() -> list[Path]:
    """The recorded fixtures in ``sitl_fixtures/``."""
    return sorted(FIXTURES.glob("*.tlog")) if FIXTURES.is_dir() else []


@pytest.fixture(params=BACKENDS, scope="module")
def backend_name(request: pytest.FixtureRequest) -> str:
    return str(request.param)
