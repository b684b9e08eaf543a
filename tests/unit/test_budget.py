"""The population benchmark's budget (fusion.sim.budget): each piece tells the filter what
it says and nothing else, the told rest detector fuses inside the true rests only, and the
budget's "default" column is the benchmark's own ratio."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.apps import cli
from fusion import benchmark as bm
from fusion import evaluation as ev
from fusion.config import EstimatorConfig, ZeroVelocityConfig
from fusion.estimator import Estimator
from fusion.filters.height import V_, Innovation, Row
from fusion.imu_model import AccelCalibration
from fusion.sim import budget
from fusion.sim import population as pop
from fusion.sources.zero_velocity.control import ZuptDecision


@pytest.fixture(scope="module")
def table0() -> pop.Member:
    return pop.member("table", 0)


def _fresh(m: pop.Member) -> EstimatorConfig:
    return bm.member_config(m.dataset, None)


# ------------------------------------------------------------------ the told rest
def _run_detector(det: budget.ToldRest, t: np.ndarray) -> list[float]:
    due = []
    for ti in t:
        if det.sample(float(ti), 0.0, 0.0, lambda: (0.0, 0.0)):
            due.append(float(ti))
    return due


def test_told_rest_is_due_only_inside_the_true_rests() -> None:
    cfg = ZeroVelocityConfig()
    det = budget.ToldRest(cfg, [(1.0, 3.0), (5.0, 5.08), (6.0, 7.0)])
    t = np.arange(0.0, 8.0, 0.005)
    due = np.array(_run_detector(det, t))
    m = budget.REST_MARGIN_S
    inside = ((due >= 1.0 + m) & (due <= 3.0 - m)) | ((due >= 6.0 + m) & (due <= 7.0 - m))
    assert due.size > 0 and inside.all()
    # an interval shorter than both margins gives none
    assert not ((due > 4.9) & (due < 5.2)).any()
    # one every interval_s inside an interval
    first = due[due < 3.0]
    assert np.diff(first).min() >= cfg.interval_s - 1e-9
    span = 2.0 - 2 * m
    assert span / (cfg.interval_s + 0.005) <= first.size <= span / cfg.interval_s + 1


def test_told_rest_reports_rest_and_fuses_every_update() -> None:
    det = budget.ToldRest(ZeroVelocityConfig(), [(1.0, 3.0)])
    _run_detector(det, np.arange(0.0, 2.0, 0.005))
    assert det.at_rest(2.0)
    big = Innovation(5.0, 1e-6, 1e-6, Row((V_,), (1.0,)), np.zeros(1))  # a 5000-σ speed
    assert det.decide(2.0, big) == ZuptDecision.FUSE
    _run_detector(det, np.arange(3.5, 3.6, 0.005))
    assert not det.at_rest(3.55)


def test_told_rest_estimator_swaps_only_the_detector() -> None:
    cls = budget.told_rest_estimator([(0.0, 1.0)])
    est = cls(EstimatorConfig())
    assert isinstance(est, Estimator) and isinstance(est.rest, budget.ToldRest)


# ------------------------------------------------------------------ the pieces
def test_each_piece_tells_what_it_says(table0: pop.Member) -> None:
    p, ds = table0.params, table0.dataset
    cfg = _fresh(table0)
    d, e = budget.TOLD["air_temperature"](cfg, p, ds)
    assert d is ds and e is Estimator and cfg.site.air_temperature_c == p.air_temperature_c

    cfg = _fresh(table0)
    budget.TOLD["calibration"](cfg, p, ds)
    assert cfg.calibration is not None
    assert cfg.calibration.bias == pytest.approx(tuple(ds.meta["accel_bias_mps2"]))
    assert cfg.calibration.gravity == ds.meta["gravity_mps2"]
    assert cfg.filter.accel_bias_calibrated_std_mps2 == budget.TOLD_BIAS_STD_MPS2

    cfg = _fresh(table0)
    d, _ = budget.TOLD["attitude"](cfg, p, ds)
    np.testing.assert_array_equal(d.attitude[:, 1:], ds.truth_attitude)
    np.testing.assert_array_equal(d.imu, ds.imu)
    assert cfg.filter.tilt_error_std_rad == budget.TOLD_TILT_STD_RAD

    cfg = _fresh(table0)
    budget.TOLD["noise"](cfg, p, ds)
    assert cfg.baro.noise_m == pytest.approx(math.hypot(p.baro_noise_m,
                                                        p.baro_resolution_m / math.sqrt(12)))
    assert not cfg.baro.learn_noise and not cfg.reference.learn_noise

    cfg = _fresh(table0)
    budget.TOLD["offset_power"](cfg, p, ds)
    # a hand-held table: no thermal drift, no prop wash, no ground effect
    assert cfg.filter.baro_drift_m_per_sqrt_s == budget.MIN_RANDOM_WALK
    assert cfg.filter.weather_m_per_sqrt_s >= budget.MIN_RANDOM_WALK

    cfg = _fresh(table0)
    d, e = budget.TOLD["rests"](cfg, p, ds)
    assert d is ds and issubclass(e, Estimator) and e is not Estimator


def test_told_all_applies_every_piece_but_the_skipped(table0: pop.Member) -> None:
    p, ds = table0.params, table0.dataset
    cfg = _fresh(table0)
    d, e = budget.told_all(cfg, p, ds, skip=("air_temperature",))
    assert cfg.site.air_temperature_c is None
    assert cfg.calibration is not None and not cfg.baro.learn_noise
    np.testing.assert_array_equal(d.attitude[:, 1:], ds.truth_attitude)
    assert e is not Estimator  # the told rests


# ------------------------------------------------------------------ one member, report
def test_member_budget_default_column_is_the_benchmark_ratio(table0: pop.Member) -> None:
    ds, p = table0.dataset, table0.params
    cal = ev.static_calibration(ds, p.seed) if p.calibrated else None
    res = budget.member_budget(ds, p, lambda: bm.member_config(ds, cal), bm.member_window(ds),
                               pieces=["air_temperature", "rests"])
    assert set(res.ratios) == {"default", "air_temperature", "rests", "all"}
    for v in res.ratios.values():
        assert math.isfinite(v) and v > 0.0
    ref = bm.run_member(("table", 0))
    assert res.ratios["default"] == pytest.approx(ref.ratio, rel=1e-9)
    assert res.rms_oracle == pytest.approx(ref.rms_oracle, rel=1e-12)
    assert res.weather_observed == (ds.reference is not None or ds.gnss is not None)


def test_budget_report_rows_and_columns() -> None:
    rs = [budget.BudgetResult("table:0", "table", "plain", 0.1,
                              {"default": 3.0, "noise": 2.0, "all": 1.5}),
          budget.BudgetResult("staircase:0", "staircase", "gap", 0.1,
                              {"default": 5.0, "noise": 4.0, "all": 2.5},
                              weather_observed=False),
          budget.BudgetResult("table:1", "table", "plain", error="ValueError: x")]
    text = budget.budget_report(rs, seconds=2.0)
    assert "| members | n | default | noise | all |" in text
    assert "| table | 1 | 3.00 | 2.00 | 1.50 |" in text
    assert "| case gap | 1 | 5.00 | 4.00 | 2.50 |" in text
    assert "| weather observed (reference or GNSS) | 1 | 3.00 | 2.00 | 1.50 |" in text
    assert "| weather not observed | 1 | 5.00 | 4.00 | 2.50 |" in text
    assert "| all | 2 | 4.00 | 3.00 | 2.00 |" in text
    assert "Failed: table:1 (ValueError: x)" in text


def test_budget_cli(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    out = tmp_path / "B.md"
    assert bm.main(["--budget", "--members", "1", "--processes", "1", "--quiet-progress",
                    "--write", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| all | 1 |" in text
    body = out.read_text(encoding="utf-8")
    assert "<!-- population-budget:begin -->" in body
    assert "python -m fusion.benchmark --budget --members 1" in body


def test_bench_accuracy_population_budget(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    """``heightfuse bench accuracy --population N --budget``: the population's table and its
    budget, both written."""
    out = tmp_path / "B.md"
    assert cli.main(["bench", "accuracy", "--population", "1", "--budget", "--processes", "1",
                     "--quiet-progress", "--write", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Population of 1 members" in text and "Budget of 1 members" in text
    body = out.read_text(encoding="utf-8")
    assert "<!-- population:begin -->" in body and "<!-- population-budget:begin -->" in body


def test_member_config_copies_a_base_and_keeps_the_members_calibration() -> None:
    base = EstimatorConfig()
    base.zero_velocity.enabled = False
    base.calibration = AccelCalibration(source="a file's own")  # replaced by the member's
    ds = pop.member("table", 0).dataset
    cal = ev.static_calibration(ds, 0)
    cfg = bm.member_config(ds, cal, base)
    assert cfg is not base and not cfg.zero_velocity.enabled and cfg.calibration is cal
    assert base.calibration.source == "a file's own"  # the base is not changed
    assert bm.member_config(ds, None, base).calibration is None


def test_bench_accuracy_population_with_a_config_variant(capsys: pytest.CaptureFixture[str],
                                                         tmp_path) -> None:
    """``--config FILE`` measures that configuration on the population, and the section
    says which command made it; without ``--population`` it is a usage error."""
    variant = tmp_path / "v.toml"
    variant.write_text("[zero_velocity]\nenabled = false\n", encoding="utf-8")
    out = tmp_path / "B.md"
    assert cli.main(["bench", "accuracy", "--population", "1", "--processes", "1",
                     "--quiet-progress", "--config", str(variant), "--write", str(out)]) == 0
    body = out.read_text(encoding="utf-8")
    assert f"Command: `heightfuse bench accuracy --population 1 --config {variant}`" in body
    no_zupt = EstimatorConfig()
    no_zupt.zero_velocity.enabled = False
    ref, var = bm.run_member(("table", 0)), bm.run_member(("table", 0), base=no_zupt)
    assert var.rms_default != ref.rms_default  # the variant is what was measured
    assert f"| table | 1 | {var.ratio:.2f} |" in body
    assert cli.main(["bench", "accuracy", "--config", str(variant)]) == 2
    assert "--config applies to --population" in capsys.readouterr().err
