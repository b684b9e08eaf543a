"""The vehicle's two clocks apart: no reboot storm from alternating times, wraps of
time_boot_ms, consistent reboots only, and a vehicle whose clock cannot be trusted."""

from __future__ import annotations

import itertools
import random

import pytest

from companion.pipeline.authority import Epoch, VehicleClock
from companion.pipeline.clock import WRAP_MS_S, Unwrap

IMU_HZ, BARO_HZ = 200, 50


class Vehicle:
    """A vehicle streaming IMU (time_usec), barometer (time_boot_ms) and HEARTBEAT into a
    VehicleClock; boot clock = receive time − ``offset`` (latency 2 ms)."""

    def __init__(self, vc: VehicleClock, boot0: float = 100.0, recv0: float = 5000.0) -> None:
        self.vc = vc
        self.boot = boot0
        self.recv = recv0
        self.used: list[float] = []
        self.baro: list[float | None] = []
        self.epochs: list[Epoch] = []
        vc.listeners.append(self.epochs.append)
        self._k = 0

    def run(self, seconds: float, extra=None, heartbeat: bool = True) -> None:
        for _ in range(int(seconds * IMU_HZ)):
            self._k += 1
            self.boot += 1.0 / IMU_HZ
            self.recv += 1.0 / IMU_HZ
            r = self.recv + 0.002
            t = self.vc.imu(self.boot, r)
            if t is not None:
                self.used.append(t)
            if self._k % (IMU_HZ // BARO_HZ) == 0:
                ms = int(self.boot * 1000) % 2**32
                self.baro.append(self.vc.follow(ms / 1000.0, r))
            if heartbeat and self._k % IMU_HZ == 0:
                self.vc.heartbeat(r)
            if extra is not None:
                extra(self, r)

    def reboot(self, silence_s: float = 1.5, boot_after: float = 0.3) -> None:
        self.recv += silence_s
        self.boot = boot_after


def monotonic(xs: list[float]) -> bool:
    return all(b > a for a, b in itertools.pairwise(xs))


def test_a_real_reboot_is_one_epoch_and_both_clocks_follow() -> None:
    v = Vehicle(VehicleClock())
    v.run(10.0)
    v.reboot()
    v.run(10.0)
    assert [e.reboot for e in v.epochs] == [True]
    assert monotonic(v.used)
    assert v.baro[-1] is not None and abs(v.baro[-1] - v.used[-1]) < 0.03
    assert sum(b is None for b in v.baro[-400:]) < 10


def test_alternating_clocks_make_no_reboot_storm() -> None:
    """Spoofed IMU and barometer as the vehicle, alternating between the vehicle's clock
    and one 100 s behind, at 400 Hz: not one epoch, the real samples all used."""
    def storm(v: Vehicle, r: float) -> None:
        for j in range(2):
            back = 100.0 * (v._k % 2)
            v.vc.imu(v.boot - back + 1e-4 * j, r)
            v.vc.follow((int((v.boot - back) * 1000) % 2**32) / 1000.0, r)

    v = Vehicle(VehicleClock())
    v.run(5.0)
    n0 = len(v.used)
    v.run(20.0, extra=storm)
    assert v.epochs == []
    assert len(v.used) - n0 >= 20 * IMU_HZ - 5
    assert v.vc.stats.held > 1000
    assert v.vc.contradiction is None  # the real stream is intact: served, spoofs dropped


def test_random_future_flood_is_dropped_without_epochs() -> None:
    rng = random.Random(4)

    def flood(v: Vehicle, r: float) -> None:
        for _ in range(100):  # 20 k/s
            v.vc.imu(rng.uniform(0.0, 1e6), r)

    v = Vehicle(VehicleClock())
    v.run(3.0)
    v.run(5.0, extra=flood)
    assert v.epochs == [] and monotonic(v.used)
    assert len(v.used) >= 8 * IMU_HZ - 10


def test_a_vehicle_whose_clock_jumps_at_random_is_refused_then_accepted_again() -> None:
    vc = VehicleClock()
    v = Vehicle(vc)
    v.run(5.0)
    rng = random.Random(1)
    recv = v.recv
    for k in range(3000):  # 15 s of IMU with random times, heartbeats going on
        recv += 0.005
        vc.imu(rng.uniform(0, 1e5), recv)
        if k % 200 == 0:
            vc.heartbeat(recv)
    assert vc.contradiction is not None and "jumps" in vc.contradiction
    v.recv = recv
    v.run(15.0)  # its clock is consistent again (a new epoch once the old one is gone)
    assert vc.contradiction is None


def test_time_boot_ms_wrap_is_no_reboot() -> None:
    """49.7 days of uptime: the barometer's time_boot_ms wraps, the IMU's time_usec goes
    on; an IMU on time_boot_ms (SCALED_IMU) wraps too."""
    v = Vehicle(VehicleClock(), boot0=WRAP_MS_S - 5.0)
    v.run(10.0)
    assert v.epochs == [] and v.vc.wraps == 1
    assert sum(b is None for b in v.baro) == 0
    vc = VehicleClock()
    out = []
    for k in range(2000):
        ms = (int((WRAP_MS_S - 4.0 + k * 0.005) * 1000)) % 2**32
        out.append(vc.imu(ms / 1000.0, 10.0 + k * 0.005, boot_ms=True))
    assert vc.epochs == 0 and vc.wraps == 1
    got = [x for x in out if x is not None]
    assert len(got) >= 1995 and monotonic(got)


def test_unwrap_ignores_a_late_sample_from_before_the_wrap() -> None:
    u = Unwrap()
    assert u(WRAP_MS_S - 0.01, 1.0) == WRAP_MS_S - 0.01
    assert u(0.01, 1.02) == WRAP_MS_S + 0.01
    assert u(WRAP_MS_S - 0.005, 1.03) == pytest.approx(WRAP_MS_S - 0.005)  # late, pre-wrap
    assert u(0.03, 1.04) == WRAP_MS_S + 0.03 and u.wraps == 1


def test_reboots_are_rate_limited() -> None:
    v = Vehicle(VehicleClock())
    v.run(10.0)
    v.reboot()
    v.run(3.0)
    v.reboot(silence_s=1.6)
    v.run(10.0)
    assert len(v.epochs) == 2
    assert v.epochs[1].t - v.epochs[0].t >= 5.0 - 0.1
    assert monotonic(v.used)


def test_a_clock_that_jumps_for_good_is_followed() -> None:
    """time_usec switching to another clock for good (no sample of the old one for 2 s):
    a new epoch, though the barometer's clock and the HEARTBEAT went on."""
    v = Vehicle(VehicleClock())
    v.run(10.0)
    vc = v.vc
    out = []
    for k in range(1000):
        v.recv += 0.005
        r = v.recv + 0.002
        out.append(vc.imu(1.8e9 + k * 0.005, r))
        if k % 4 == 0:
            vc.follow(((int((v.boot + k * 0.005) * 1000)) % 2**32) / 1000.0, r)
        if k % 200 == 0:
            vc.heartbeat(r)
    assert vc.epochs == 1
    assert sum(x is not None for x in out) > 500


def test_a_log_with_two_reboots_has_two_epochs() -> None:
    """A log (no receive clock) whose boot time goes back twice, a minute apart: two
    epochs, the continuous time monotonic (the boot time of the second reboot is below the
    first's, so the gap between epochs is judged on the continuous time)."""
    vc = VehicleClock()
    out: list[float] = []
    for boot0 in (100.0, 3.0, 2.0):
        for k in range(12_000):  # 60 s at 200 Hz
            t = vc.imu(boot0 + k * 0.005, None)
            if t is not None:
                out.append(t)
    assert vc.epochs == 2
    assert monotonic(out) and len(out) > 3 * 12_000 - 40  # the confirming samples held
