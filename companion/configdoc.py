"""Render ``config/default.toml`` from the configuration dataclasses and their comments, so
the documented defaults cannot drift from the code (a test compares the file with this).

    python -m companion.configdoc > config/default.toml
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re

from companion import config as cc
from fusion import config as fc


def comments(cls: type) -> dict[str, str]:
    """Trailing comments of the dataclass fields, by name."""
    src = inspect.getsource(cls)
    out = {}
    for line in src.splitlines():
        m = re.match(r"\s+(\w+):[^=]+=[^#]*#\s*(.*)$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def fmt(v: object) -> str | None:
    """A default as TOML (None: unset)."""
    if v is None:
        return None
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v + '"'
    return repr(v)


TABLES_ = [
    ("filter", fc.FilterConfig),
    ("baro", fc.BaroConfig),
    ("reference", fc.ReferenceConfig),
    ("gnss", fc.GnssConfig),
    ("zero_velocity", fc.ZeroVelocityConfig),
    ("site", fc.SiteConfig),
    ("link", cc.LinkConfig),
    ("output", cc.OutputConfig),
    ("replay", cc.ReplayConfig),
]
TABLES = TABLES_


def render() -> str:
    """The text of config/default.toml."""
    lines = [
        "# heightfuse default configuration: every option with its default.",
        "# Copy what you change into your own file and pass it with --config FILE;",
        "# command-line flags override the file. Units are SI (m, s, Pa, m/s², rad).",
        "# Options whose default is 'unset' are commented out.",
        "",
    ]
    for name, cls in TABLES:
        doc = (
            (cls.__doc__ or "").strip().splitlines()[0]
            if cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "(")
            else ""
        )
        lines.append(f"[{name}]" + (f"  # {doc}" if doc else ""))
        com = comments(cls)
        obj = cls()
        for f in dataclasses.fields(obj):
            v = fmt(getattr(obj, f.name))
            c = com.get(f.name, "")
            if v is None:
                lines.append(f"# {f.name} =  # unset" + (f"; {c}" if c else ""))
            else:
                lines.append(f"{f.name} = {v}" + (f"  # {c}" if c else ""))
        lines.append("")
    lines += [
        "# [calibration]  # written by `heightfuse calibrate --out FILE.toml`",
        "# accel_bias_mps2 = [0.0, 0.0, 0.0]",
        "# accel_gain = [1.0, 1.0, 1.0]",
        "# gravity_mps2 = 9.80665",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(render(), end="")
