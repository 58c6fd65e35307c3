"""Fault isolation by fitting: hypotheses from the catalogue, the motor-noise score, rankings, and
`fuelsim diagnose` (issue 12)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.faults.catalogue import get_fault
from fuelsim.inference import screen as screens
from fuelsim.inference.catalogue_fit import (
    HEALTHY_HYPOTHESIS,
    counted_entries,
    fit_catalogue,
    linearisation_of,
    theta_priors,
)
from fuelsim.inference.diagnose import HYPOTHESES, diagnose, hypothesis, motor_noise_log_likelihood
from fuelsim.inference.measurements import from_signals
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

runner = CliRunner()


@pytest.fixture(scope="module")
def solver():
    return get_solver(options_for("trapezoid"))


def _noisy(solver, fault: str, seed: int = 21, index: int = 0):
    sensors = default_sensor_model(solver.model.signal_names)
    plan = plan_run(index, seed, get_fault(fault), 0, {}, NoiseMode("independent"), sensors)
    return from_signals(simulate_run(plan, solver), sensors, run=index)


def test_hypotheses_are_the_catalogue_with_its_draws_as_priors():
    by_name = {h.fault.name: h for h in HYPOTHESES}
    assert len(by_name) == 10
    healthy, leakage = by_name["healthy"], by_name["pump_leakage"]
    assert healthy.free == leakage.free == ("pump_eta_vol", "injector_area", "chamber_pressure")
    assert healthy.priors[0] == pytest.approx((0.90, 0.02, False))
    assert leakage.priors[0] == pytest.approx((0.80, 0.02, False))
    assert healthy.priors[1] == pytest.approx((25e-6, 0.75e-6, False))  # 25 mm^2, 3 % relative
    assert healthy.priors[2] == pytest.approx((12e5, 1.2e5, False))  # 12 bar, 10 % relative
    assert by_name["pump_displacement"].fixed == (("pump_displacement", 35e-6),)
    assert by_name["white_noise"].noise_power == 0.25 and healthy.noise_power == 0.05
    assert by_name["white_noise"].fit_key == healthy.fit_key  # the noise is not fitted: one shared fit
    assert by_name["sensor_drop_p_fmu"].dropped_signal == "p_FMU"
    free = hypothesis(get_fault("fmu_orifice"), magnitude_log_std=0.5)
    assert free.free[-1] == "fmu_area_max" and free.priors[-1] == (50e-6, 0.5, True) and free.fixed == ()


def test_the_motor_noise_score_tells_the_white_noise_fault_from_healthy(solver):
    healthy, noisy = _noisy(solver, "healthy"), _noisy(solver, "white_noise")
    for measurement, power in ((healthy, 0.05), (noisy, 0.25)):
        scores = {p: motor_noise_log_likelihood(measurement, p) for p in (0.03, 0.05, 0.1, 0.25, 0.4)}
        assert max(scores, key=scores.get) == power
    # the margin is large: 249 blocks of 10 means
    assert motor_noise_log_likelihood(healthy, 0.05) - motor_noise_log_likelihood(healthy, 0.25) > 500


@pytest.mark.parametrize(
    "fault", ["healthy", "pump_leakage", "pump_displacement", "bypass_orifice", "sensor_drop_flow_engine1"]
)
def test_the_true_fault_ranks_first(solver, fault):
    diagnosis = diagnose(_noisy(solver, fault), solver)
    assert diagnosis.best == fault, [(r.fault, r.probability) for r in diagnosis.ranking[:3]]
    assert diagnosis.ranking[0].probability > 0.9
    assert sum(r.probability for r in diagnosis.ranking) == pytest.approx(1.0)
    assert diagnosis.ranking[0].residual_rms == pytest.approx(1.0, abs=0.05)  # a fit at the sensors' noise
    probabilities = [r.probability for r in diagnosis.ranking]
    assert probabilities == sorted(probabilities, reverse=True)


def test_healthy_and_pump_leakage_are_told_apart_by_where_the_efficiency_falls(solver):
    diagnosis = diagnose(_noisy(solver, "pump_leakage", seed=5), solver)
    ranked = {r.fault: r for r in diagnosis.ranking}
    # the same free parameters and the same fit quality; only the efficiency's prior differs
    assert ranked["healthy"].residual_rms == pytest.approx(ranked["pump_leakage"].residual_rms, rel=1e-3)
    assert ranked["pump_leakage"].fitted["pump_eta_vol"] < 0.85
    assert ranked["pump_leakage"].probability > 0.99


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """A noisy dataset of 1 healthy and 2 prv_leakage runs."""
    from fuelsim import api

    request = api.DatasetRequest(
        fault=get_fault("prv_leakage"), runs=3, seed=2, healthy_runs=1, sensors=api.sensor_model("default")
    )
    return api.generate_dataset(request, tmp_path_factory.mktemp("diagnose") / "prv.h5")


def test_cli_diagnose_one_run(mixed):
    result = runner.invoke(app, ["diagnose", str(mixed), "--run", "1", "--json"])
    assert result.exit_code == 0, result.output
    ranking = json.loads(result.stdout)["ranking"]
    assert ranking[0]["fault"] == "prv_leakage" and len(ranking) == 10
    assert set(ranking[0]) >= {"fault", "probability", "fitted", "residual_rms"}
    assert set(ranking[0]["fitted"]) == {"pump_eta_vol", "injector_area", "chamber_pressure"}
    text = runner.invoke(app, ["diagnose", str(mixed), "--run", "1"])
    assert text.exit_code == 0 and "most probable fault prv_leakage" in text.stdout


def test_cli_diagnose_many_runs_in_parallel_with_a_confusion_table(mixed):
    result = runner.invoke(app, ["diagnose", str(mixed), "--run-range", "0:3", "--jobs", "2", "--json"])
    assert result.exit_code == 0, result.output
    survey = json.loads(result.stdout)
    assert [r["run"] for r in survey["runs"]] == [0, 1, 2]
    assert [r["true_fault"] for r in survey["runs"]] == ["healthy", "prv_leakage", "prv_leakage"]
    assert survey["confusion"] == {
        "healthy": {"healthy": 1, "prv_leakage": 0},
        "prv_leakage": {"healthy": 0, "prv_leakage": 2},
    }
    assert survey["accuracy"] == 1.0
    serial = runner.invoke(app, ["diagnose", str(mixed), "--run-range", "0:1", "--jobs", "1", "--json"])
    one = json.loads(serial.stdout)["runs"][0]
    assert one["ranking"] == survey["runs"][0]["ranking"]  # the same numbers on any worker


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "give either --run K or --run-range A:B"),
        (["--run", "1", "--run-range", "0:2"], "give either --run K or --run-range A:B"),
        (["--run-range", "2:1"], "selects no run"),
        (["--run-range", "0:9"], "out of range"),
        (["--run-range", "0:2", "--jobs", "0"], r"--jobs=0 is out of range"),
        (["--run", "3"], r"run 3 is out of range"),
        (["--run", "0", "--kinds", "--solver", "idas"], r"--kinds needs .* \(trapezoid\); solver idas has none"),
    ],
)
def test_cli_diagnose_bad_input(mixed, args, message):
    import re

    result = runner.invoke(app, ["diagnose", str(mixed), *args])
    assert result.exit_code == 2, result.output
    assert re.search(message, result.stderr), result.stderr


def test_dropped_signals_are_left_out_of_every_fit(solver):
    measurement = _noisy(solver, "sensor_drop_p_fmu")
    assert measurement.dropped_signals() == ("p_FMU",)
    assert "p_FMU" not in measurement.fitted_signals()
    assert np.all(measurement.signals[:, 1] == 0)


def test_a_far_catalogue_screen_stops_once_two_settled_steps_leave_it_out_of_reach(solver):
    """Far from the healthy fit the catalogue screen iterates with a run per step; a fault whose screen
    two steps in a row leaves out of a fit's reach, the second one settled, stops there with the
    screen those steps give. (Its prior centre's screen of pump_displacement falls 5e11, 3e8, 4e6,
    the third within reach: `test_the_true_fault_ranks_first` is the case that must go on.)"""
    measurement = _noisy(solver, "fmu_orifice")
    columns = [measurement.signal_names.index(n) for n in measurement.fitted_signals()]
    counted = counted_entries(measurement, columns, ())
    healthy, _ = fit_catalogue(measurement, solver, HEALTHY_HYPOTHESIS, counted=counted)
    lin = linearisation_of(healthy, measurement, solver, counted)
    leak = next(h for h in HYPOTHESES if h.fault.name == "pump_displacement")
    runs = []
    simulate = lin.problem.simulate
    lin.problem.simulate = lambda p: runs.append(p) or simulate(p)

    def screened(steps, hopeless=None):
        runs.clear()
        args = (lin, measurement, solver, dict(leak.fixed), theta_priors(leak), dict(healthy.estimates), steps)
        return screens.screen_catalogue(*args, hopeless), len(runs)

    full, full_runs = screened(5)
    stopped, stopped_runs = screened(5, hopeless=lambda g: True)
    assert 2 <= stopped_runs < full_runs  # the iteration goes on without the test, and stops with it
    assert (stopped, stopped_runs) == screened(stopped_runs)
    assert screened(5, hopeless=lambda g: False) == (full, full_runs)
