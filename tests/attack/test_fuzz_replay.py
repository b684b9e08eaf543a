"""Fuzzing replay: logs mutated the ways storage and links damage them — bit flips,
truncation, splices (of the same log or another), zero runs, duplicated records, garbage —
replayed in-process. Every case ends in a CSV that keeps the contract or in a one-line
UsageError; any other exception is a failure, and so is a numpy RuntimeWarning (pyproject's
``filterwarnings``: arithmetic on a NaN or an overflow the readers let through, a
signalling NaN widened), and a case running past 60 s aborts the run
with every thread's traceback (no hang goes unnoticed).

Seeded and bounded: ``HF_FUZZ_SEED`` (default below) and ``HF_FUZZ_CASES`` (the slow test's
number of mutated logs, default 1200; the fast lane runs 120). The corpus is cut-down logs
(a few seconds of flight each) so that a case costs milliseconds: the recorded fixtures, logs
the tests write (DataFlash, with and without BARO; ULog), and the shared real logs and
reproducers when present.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import random
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES, SHARED
from logwriters import ardupilot_dataflash, px4_ulog

from companion.apps.replay import replay_file
from companion.errors import UsageError
from companion.output.track import CSV_COLUMNS

SEED = int(os.environ.get("HF_FUZZ_SEED", "20261217"))
CASES = int(os.environ.get("HF_FUZZ_CASES", "1200"))
FAST_CASES = 120
HANG_S = 60.0


def _head(path: Path, n: int) -> bytes | None:
    if not path.exists():
        return None
    with path.open("rb") as fh:
        return fh.read(n)


def corpus() -> list[tuple[str, bytes]]:
    """(suffix-bearing name, bytes) of the logs to mutate."""
    items: list[tuple[str, bytes | None]] = [
        ("px4_ref.tlog", _head(FIXTURES / "px4_ref.tlog", 160_000)),
        ("ardupilot_ref.tlog", _head(FIXTURES / "ardupilot_ref.tlog", 200_000)),
        ("faults.tlog", _head(FIXTURES / "faults.tlog", 200_000)),
        ("flight.bin", ardupilot_dataflash(6.0, imu_hz=50.0, baro_hz=10.0)),
        ("ctun.bin", ardupilot_dataflash(6.0, imu_hz=50.0, baro_hz=10.0, baro="CTUN",
                                         ekf="NKF1")),
        ("flight.ulg", px4_ulog(4.0, imu_hz=100.0)),
        ("real.bin", _head(SHARED / "real_logs" / "arducopter-log171.bin", 400_000)),
        ("events.ulg", _head(SHARED / "real_logs" / "ulog" / "sample_px4_events.ulg",
                             400_000)),
        ("small.ulg", _head(SHARED / "real_logs" / "ulog" / "sample_log_small.ulg",
                            300_000)),
        ("r6b.tlog", _head(SHARED / "repro" /
                           "R6b_tlog_one_bitflip_in_receive_timestamp_48m_step.tlog", 200_000)),
    ]
    return [(n, b) for n, b in items if b]


# --------------------------------------------------------------------------- mutations

Mutation = Callable[[random.Random, bytes, list[bytes]], bytes]


def bit_flips(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    out = bytearray(data)
    for _ in range(rng.choice((1, 1, 2, 4, 16, 64))):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out)


def truncate(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    return data[:rng.randrange(1, len(data))]


def cut_middle(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    i = rng.randrange(len(data))
    return data[:i] + data[i + rng.randrange(1, 20_000):]


def splice(rng: random.Random, data: bytes, others: list[bytes]) -> bytes:
    src = rng.choice([data, *others])
    n = rng.randrange(1, 8192)
    i = rng.randrange(max(1, len(src) - n))
    chunk = src[i:i + n]
    j = rng.randrange(len(data))
    if rng.random() < 0.5:
        return data[:j] + chunk + data[j:]  # inserted
    return data[:j] + chunk + data[j + len(chunk):]  # overwritten


def zero_run(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    n = rng.choice((1, 16, 512, 8192, 65536))
    j = rng.randrange(len(data))
    if rng.random() < 0.3:
        return data + bytes(rng.choice((4096, 1 << 20)))  # a preallocated tail
    if rng.random() < 0.5:
        return data[:j] + bytes(n) + data[j:]
    return data[:j] + bytes(min(n, len(data) - j)) + data[j + n:]


def duplicate(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    n = rng.randrange(8, 400)  # about a record
    i = rng.randrange(max(1, len(data) - n))
    return data[:i + n] + data[i:i + n] * rng.choice((1, 2, 50)) + data[i + n:]


def garbage(rng: random.Random, data: bytes, _: list[bytes]) -> bytes:
    j = rng.randrange(len(data))
    junk = rng.randbytes(rng.randrange(1, 5000))
    return data[:j] + junk + data[j:]


MUTATIONS: list[Mutation] = [bit_flips, truncate, cut_middle, splice, zero_run, duplicate,
                             garbage]


def mutate(rng: random.Random, data: bytes, others: list[bytes]) -> tuple[bytes, str]:
    names = []
    for _ in range(rng.choice((1, 1, 2, 3))):
        m = rng.choice(MUTATIONS)
        data = m(rng, data, others) or data[:1]
        names.append(m.__name__)
    return data, "+".join(names)


# --------------------------------------------------------------------------- the run

def check_csv(path: Path, rows: int) -> None:
    """The CSV contract on a replay that succeeded."""
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    assert tuple(header) == CSV_COLUMNS
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    assert data.shape == (rows, len(CSV_COLUMNS))
    assert np.isfinite(data).all()
    assert (np.diff(data[:, 0]) > 0).all()
    assert (data[:, -3:] == np.round(data[:, -3:])).all()  # health, held, resets


def fuzz(tmp_path: Path, cases: int, seed: int) -> dict[str, object]:
    items = corpus()
    rng = random.Random(seed)
    outcomes: Counter[str] = Counter()
    failures: list[str] = []
    slowest = (0.0, "")
    out = tmp_path / "o.csv"
    t_start = time.perf_counter()
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)  # damaged logs make the pipeline talkative
    try:
        for k in range(cases):
            name, data = items[k % len(items)]
            others = [b for n, b in items if n != name]
            bad, how = mutate(rng, data, others)
            path = tmp_path / f"case{name[name.index('.'):]}"
            path.write_bytes(bad)
            label = f"case {k} ({name}, {how}, {len(bad)} B)"
            faulthandler.dump_traceback_later(HANG_S, exit=True)
            t0 = time.perf_counter()
            try:
                res = replay_file(path, out)
                check_csv(out, res.rows)
                outcomes["replayed"] += 1
            except UsageError as exc:
                assert "\n" not in str(exc), f"{label}: a multi-line error"
                outcomes["refused"] += 1
            except Exception:
                outcomes["crashed"] += 1
                (tmp_path / f"crash_{k}{path.suffix}").write_bytes(bad)
                failures.append(f"{label}:\n{traceback.format_exc()}")
            finally:
                faulthandler.cancel_dump_traceback_later()
            dt = time.perf_counter() - t0
            if dt > slowest[0]:
                slowest = (dt, label)
    finally:
        logging.disable(previous)
    summary = {"cases": cases, "seed": seed, "corpus": len(items), **outcomes,
               "seconds": round(time.perf_counter() - t_start, 1),
               "slowest_s": round(slowest[0], 2), "slowest": slowest[1]}
    print(f"fuzz: {summary}")
    assert not failures, f"{len(failures)} crashes, first:\n{failures[0]}"
    return summary


def test_fuzz_replay_fast_lane(tmp_path: Path) -> None:
    s = fuzz(tmp_path, FAST_CASES, SEED + 1)
    assert s["replayed"] and s["refused"]  # both outcomes occur: the mutations bite


@pytest.mark.slow
def test_fuzz_replay(tmp_path: Path) -> None:
    s = fuzz(tmp_path, CASES, SEED)
    assert s["replayed"] and s["refused"]
