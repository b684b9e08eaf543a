"""The simulated flights: a scenario by name, the faults to inject, and the truth to compare.

A scenario is a :mod:`fusion.sim` dataset (``multicopter``, the paper's experiments, or a
saved ``.npz``); a :class:`Fault` is something to go wrong at a time of the dataset (the
kinds and what the simulated autopilot does for each: :data:`FAULT_HELP`);
:func:`write_truth_csv` writes the true height on the simulated autopilot's own boot clock
(the clock of its messages, reboots included), the truth of a recorded fixture.
"""

from __future__ import annotations

import csv
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fusion.sim import scenarios
from fusion.sim.dataset import Dataset

BOOT_OFFSET_S = 5.0  # the autopilot has been up this long when the dataset starts
REBOOT_SILENCE_S = 1.5  # a reboot keeps the autopilot silent this long
FAULT_HELP = {
    "link_drop": "silence both ways for the duration",
    "reboot": "the autopilot restarts: its clock, its stream rates and TIMESYNC start over",
    "reference_silence": "the ground reference barometer says nothing",
    "imu_drop": "only every value-th IMU sample is sent (default 4)",
    "malformed": "corrupted frames and garbage datagrams",
    "baro_spike": "value Pa added to the barometer (default 300)",
    "stranger": "another autopilot streams nonsense",
    "hiccup": "the autopilot stalls for the duration in wall seconds, its clock with it (a "
              "simulator's lockstep on a loaded host): nothing is sent or read, then it "
              "goes on where it stopped (time_usec contiguous)",
    "burst": "the autopilot's messages are held for the duration, then delivered at once "
             "(time_usec contiguous, arrival late)",
    "imu_gap": "no IMU message for the duration (time_usec jumps by it)",
    "timesync_delay": "TIMESYNC both ways is held value seconds (default 2) for the duration",
}
FAULT_KINDS = tuple(FAULT_HELP)


@dataclass(slots=True, frozen=True)
class Fault:
    """One fault on the dataset's time axis: ``kind`` from ``start`` for ``duration`` s."""

    kind: str
    start: float
    duration: float = 0.0
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {self.kind!r} (one of {', '.join(FAULT_KINDS)})")

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + max(self.duration, 0.0)

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``kind@start[+duration][=value]``, e.g. ``link_drop@30+5``, ``imu_drop@20+10=4``."""
        kind, _, rest = text.partition("@")
        value = 0.0
        if "=" in rest:
            rest, _, v = rest.partition("=")
            value = float(v)
        start, _, dur = rest.partition("+")
        try:
            return cls(kind.strip(), float(start), float(dur) if dur else 0.0, value)
        except ValueError as exc:
            raise ValueError(f"bad fault {text!r}: {exc}") from exc


# --------------------------------------------------------------------------------------------
# the simulator


def load_scenario(name: str, seed: int | None = None, duration: float | None = None
                  ) -> Dataset:
    """A dataset from :data:`fusion.sim.scenarios.SCENARIOS` (or a saved ``.npz``)."""
    if name.endswith(".npz"):
        return Dataset.from_npz(name)
    table = scenarios.SCENARIOS
    if name not in table:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(sorted(table))}")
    make = table[name]
    kwargs: dict[str, Any] = {}
    if seed is not None:
        kwargs["seed"] = seed
    params = inspect.signature(make).parameters
    if duration is not None and "duration_s" in params:
        kwargs["duration_s"] = duration
    return make(**kwargs)


def write_truth_csv(dataset: Dataset, path: str | Path, rate_hz: float = 50.0,
                    faults: list[Fault] | None = None) -> None:
    """``time_s`` (the autopilot's boot clock, as in its messages), ``height_m`` (up, from
    the start height) and ``epoch`` (0; +1 after each simulated reboot, whose clock
    restarts at 0.3 s after :data:`REBOOT_SILENCE_S` of silence)."""
    tr = dataset.truth
    t = np.arange(tr[0, 0], tr[-1, 0], 1.0 / rate_hz)
    h = np.interp(t, tr[:, 0], tr[:, 1])
    reboots = sorted(f.start for f in faults or [] if f.kind == "reboot")
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "height_m", "epoch"])
        for ti, hi in zip(t, h, strict=True):
            epoch, shift = 0, 0.0
            silent = False
            for r in reboots:
                if ti >= r + REBOOT_SILENCE_S:
                    epoch += 1
                    shift = r + REBOOT_SILENCE_S + BOOT_OFFSET_S - 0.3
                elif ti >= r:
                    silent = True
            if silent:
                continue  # the autopilot is rebooting: no clock to put it on
            w.writerow([f"{ti + BOOT_OFFSET_S - shift:.3f}", f"{hi:.4f}", epoch])


