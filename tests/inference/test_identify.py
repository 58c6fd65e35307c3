"""Identification: the inputs rebuilt from the log, the bounded fit, and `fuelsim identify` (issue 12)."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.errors import ParameterError, SolverError
from fuelsim.faults.catalogue import get_fault
from fuelsim.inference.identify import identify
from fuelsim.inference.least_squares import Coordinate, Prior, levenberg_marquardt
from fuelsim.inference.measurements import from_signals, load_measurement
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.parameters import BY_NAME
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, run_inputs, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

THREE = ["pump_eta_vol", "injector_area", "chamber_pressure"]
runner = CliRunner()


@pytest.fixture(scope="module")
def solver():
    return get_solver(options_for("trapezoid"))


def _logged(solver, fault="pump_leakage", seed=3, index=0, sensors=None):
    plan = plan_run(index, seed, get_fault(fault), 0, {}, NoiseMode("independent"), sensors)
    truth = {n: plan.parameters[n] for n in THREE}
    return plan, from_signals(simulate_run(plan, solver), sensors, truth=truth)


def test_inputs_rebuilt_from_an_exact_log_are_the_runs_own(solver):
    plan, measurement = _logged(solver)
    true, rebuilt = run_inputs(plan), measurement.inputs
    np.testing.assert_array_equal(rebuilt.speed_rad_s, true.speed_rad_s)
    np.testing.assert_array_equal(rebuilt.speed_slope_rad_s2, true.speed_slope_rad_s2)
    np.testing.assert_allclose(rebuilt.throttle, true.throttle, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rebuilt.throttle_slope_1_s, true.throttle_slope_1_s, rtol=0, atol=1e-12)


def test_a_noisy_speed_log_is_averaged_per_noise_block_and_exact_before_the_noise(solver):
    plan, measurement = _logged(solver, sensors=default_sensor_model(solver.model.signal_names))
    true, rebuilt = run_inputs(plan), measurement.inputs
    t = np.arange(6001) * 0.005
    before = t < 5.01 - 1e-9
    np.testing.assert_array_equal(rebuilt.speed_rad_s[before], true.speed_rad_s[before])
    error = (rebuilt.speed_rad_s - true.speed_rad_s)[~before][:-1]
    raw = (measurement.signals[:, 11] - true.speed_rad_s)[~before][:-1]
    # the speed sensor's std 0.5 rad/s (with 0.1 rad/s resolution); averaging pairs divides by sqrt(2)
    assert 0.45 < raw.std() < 0.55
    assert 0.32 < error.std() < 0.39
    np.testing.assert_allclose(error[0::2], error[1::2], rtol=0, atol=1e-9)  # one sensor mean per block


def test_noise_free_fit_recovers_the_truth_within_1e6_in_at_most_10_iterations(solver):
    _, measurement = _logged(solver)
    result = identify(measurement, solver, THREE)
    assert result.converged and result.iterations <= 10
    for name in THREE:
        truth = measurement.true_parameters[name]
        assert abs(result.estimates[name] - truth) <= 1e-6 * truth, name
    assert max(result.residual_rms.values()) < 1e-6 * 5e6  # far below any sensor


def test_noisy_fit_is_within_the_issue_bounds_and_its_standard_errors_are_honest(solver):
    _, measurement = _logged(solver, seed=4, sensors=default_sensor_model(solver.model.signal_names))
    result = identify(measurement, solver, THREE)
    truth = measurement.true_parameters
    assert result.converged
    assert abs(result.estimates["pump_eta_vol"] - truth["pump_eta_vol"]) < 0.005
    for name in ("injector_area", "chamber_pressure"):
        assert abs(result.estimates[name] / truth[name] - 1) < 0.02
    z = [(result.estimates[n] - truth[n]) / result.std_errors[n] for n in THREE]
    assert max(abs(v) for v in z) < 3.5, z  # standard errors that fit the scatter (they were 5x off)
    assert np.allclose(np.diag(result.correlation), 1) and np.all(np.abs(result.correlation) <= 1 + 1e-12)
    # the per-signal residual RMS is the sensors' noise: p_Pump ~ 2000 Pa + 0.1 % of 5e6 Pa
    assert 5000 < result.residual_rms["p_Pump"] < 9000


def test_the_fit_stays_inside_the_registry_ranges(solver):
    """Start at the upper end of efficiency with the data of a much lower one: a bounded fit."""
    _, measurement = _logged(solver)
    result = identify(measurement, solver, ["pump_eta_vol"], start={"pump_eta_vol": 1.0})
    assert BY_NAME["pump_eta_vol"].lower <= result.estimates["pump_eta_vol"] <= 1.0
    assert result.converged


def test_a_fit_to_a_window_and_a_subset_of_signals(solver):
    _, measurement = _logged(solver)
    result = identify(measurement, solver, ["pump_eta_vol"], signals=["Flow_Pump"], window_s=(10.0, 20.0),
                      fixed={n: measurement.true_parameters[n] for n in THREE[1:]})  # fmt: skip
    assert list(result.residual_rms) == ["Flow_Pump"]
    assert abs(result.estimates["pump_eta_vol"] - measurement.true_parameters["pump_eta_vol"]) < 1e-7


def test_levenberg_marquardt_on_a_known_problem_rejects_failed_trials_and_reports_bounds():
    """y = a exp(-b t) with a bounded: the optimum of a lies beyond its upper bound."""
    t = np.linspace(0, 1, 50)
    a_param = dataclasses.replace(BY_NAME["pump_eta_vol"], lower=0.5, upper=1.0)
    b_param = dataclasses.replace(BY_NAME["air_fraction"], lower=0.0, upper=10.0)
    coordinates = [Coordinate(a_param), Coordinate(b_param)]
    data = 1.2 * np.exp(-3.0 * t)
    calls = []

    def residuals(values, jacobian):
        a, b = values
        calls.append(tuple(values))
        if len(calls) == 2:
            raise SolverError("no run there")  # the first trial fails
        model = a * np.exp(-b * t)
        jac = np.column_stack([model, -t * model * 10.0])  # d/d log a, d/d (b / 10)
        return model - data, jac if jacobian else None

    result = levenberg_marquardt(residuals, coordinates, [0.6, 5.0])
    assert result.converged
    assert result.values[0] == pytest.approx(1.0)
    assert result.at_bound == (True, False)
    assert len(calls) > 3  # the failed trial was rejected and the fit went on
    covariance = result.covariance_theta()  # no symmetric error on a bound; the rest from its own block
    assert np.isnan(covariance[0]).all() and np.isnan(covariance[:, 0]).all()
    assert np.isfinite(covariance[1, 1]) and covariance[1, 1] > 0
    prior = levenberg_marquardt(residuals, coordinates, [0.6, 2.0], priors=[None, Prior(0.2, 1e-4)])
    assert prior.values[1] == pytest.approx(2.0, abs=1e-2)  # pinned by a tight prior on b / 10


def test_levenberg_marquardt_goes_on_where_the_bounds_cut_a_gauss_newton_step_in_a_narrow_valley():
    """Two nearly parallel columns and an optimum outside the box: the Gauss-Newton step the bounds cut
    is no longer along its direction and its predicted gain is below 0 (without `projected` it stops there,
    0.15 above the box's optimum: the incipient clogging fits of issue 22 stalled so, chi^2 / n of 129
    where their optimum's was 1), while damped steps still descend."""
    unit = dataclasses.replace(BY_NAME["air_fraction"], lower=0.0, upper=1.0)
    coordinates = [Coordinate(unit), Coordinate(unit)]
    t = np.linspace(0, 1, 40)
    a = np.column_stack([np.ones_like(t), 1 + 0.05 * t])
    data = a @ np.array([-0.3, 1.4])

    def residuals(values, jacobian):
        return a @ np.asarray(values) - data, a if jacobian else None

    result = levenberg_marquardt(residuals, coordinates, [0.25, 0.5], chi2_tolerance=0.1, projected=True)
    best = np.array([0.11, 1.0])  # the box's optimum (the first value's from the second's bound)
    best[0] = np.clip(np.linalg.lstsq(a[:, :1], data - a[:, 1] * best[1], rcond=None)[0][0], 0.0, 1.0)
    optimum = float(((a @ best - data) ** 2).sum())
    assert result.converged
    assert result.chi_squared <= optimum + 0.1, (result.values, result.message)


def test_csv_in_the_reference_layout_gives_the_same_fit(tmp_path, solver):
    from conftest import small_dataset

    from fuelsim import api

    path = small_dataset(tmp_path / "d.h5", runs=2, healthy_runs=0)
    csv = api.export_dataset(path, tmp_path / "d.csv", "csv")
    from_h5, from_csv = load_measurement(path, 1), load_measurement(csv, 1)
    np.testing.assert_allclose(from_csv.signals, from_h5.signals, rtol=6e-6, atol=1e-12)
    known = {n: from_h5.true_parameters[n] for n in THREE[1:]}
    a = identify(from_h5, solver, ["pump_eta_vol"], fixed=known)
    b = identify(from_csv, solver, ["pump_eta_vol"], fixed=known)
    assert b.estimates["pump_eta_vol"] == pytest.approx(a.estimates["pump_eta_vol"], abs=1e-5)
    assert from_h5.true_parameters["pump_eta_vol"] == pytest.approx(a.estimates["pump_eta_vol"], abs=1e-9)
    with pytest.raises(ParameterError, match=r"run 2 is out of range: .* holds 2 complete runs"):
        load_measurement(csv, 2)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from conftest import small_dataset

    return small_dataset(tmp_path_factory.mktemp("identify") / "leaky.h5", runs=2, healthy_runs=0)


def test_cli_identify_json(dataset):
    result = runner.invoke(app, ["identify", str(dataset), "--run", "1", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert set(out) >= {"estimates", "correlation", "residual_rms", "iterations", "converged"}
    assert out["converged"] is True and out["iterations"] <= 10
    assert set(out["estimates"]) == set(THREE)
    assert all(math.isfinite(v["std_error"]) for v in out["estimates"].values())
    assert len(out["correlation"]["matrix"]) == 3
    assert "RPM_Motor" not in out["residual_rms"]


def test_cli_identify_exits_1_when_the_fit_does_not_converge(dataset):
    result = runner.invoke(app, ["identify", str(dataset), "--run", "1", "--max-iterations", "1"])
    assert result.exit_code == 1
    assert "did not converge" in result.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["--params", "pump_eta"], "unknown parameter 'pump_eta'"),
        (["--params", "noise_power"], "noise_power shapes the inputs"),
        (["--params", "pump_eta_vol,pump_eta_vol"], "named twice"),
        (["--params", ","], "--params must name at least one"),
        (["--signals", "RPM_Motor"], "RPM_Motor is an input"),
        (["--signals", "p_pump"], "unknown signal 'p_pump'"),
        (["--t-from", "20", "--t-to", "10"], "--t-to=10 s must be later than --t-from=20 s"),
        (["--t-to", "31"], r"--t-to=31 s is out of range \[0, 30\] s"),
        (["--start", "pump_eta_vol=2"], r"pump_eta_vol=2 is out of range \[0.5, 1\]"),
        (["--params", "pump_eta_vol", "--start", "injector_area=2e-5"], "not one of the fitted parameters"),
        (["--set", "pump_eta_vol=0.8"], "both fitted and fixed"),
        (["--set", "pump_eta_vol=8"], r"pump_eta_vol=8 is out of range"),
        (["--run", "7"], r"run 7 is out of range \[0, 1\]"),
        (["--solver", "idaz"], "solver 'idaz' is not one of"),
        (["--sensor-noise", "defualt"], "not 'default', 'off' or an existing TOML file"),
    ],
)
def test_cli_identify_bad_input_is_one_line_exit_2(dataset, args, message):
    import re

    result = runner.invoke(app, ["identify", str(dataset), *args])
    assert result.exit_code == 2, result.output
    assert re.search(message, result.stderr), result.stderr
    assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()) == 1


def test_a_dropped_signal_is_not_fitted(solver):
    _, measurement = _logged(solver, fault="sensor_drop_p_fmu")
    assert "p_FMU" not in measurement.fitted_signals()
    with pytest.raises(ParameterError, match="p_FMU is logged as exactly 0 throughout"):
        identify(measurement, solver, ["pump_eta_vol"], signals=["p_FMU"])


def test_cli_identify_refuses_a_file_that_is_no_dataset(tmp_path):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    result = runner.invoke(app, ["identify", str(tmp_path / "x.csv")])
    assert result.exit_code == 2 and "not the reference CSV layout" in result.stderr
    result = runner.invoke(app, ["identify", str(tmp_path / "nope.h5")])
    assert result.exit_code == 2 and "no such file" in result.stderr


def test_a_csv_of_a_noisy_file_is_read_as_measured_by_the_default_sensors(tmp_path, solver):
    """A CSV records no sensor model: read as the default sensors' log (the speed input rebuilt as
    noisy), `identify` on it equals the HDF5 route within 0.1 standard errors; read as exact it was
    biased by 6-9 of them (issue 21)."""
    from fuelsim import api
    from fuelsim.inference.measurements import EXACT

    sensors = default_sensor_model(solver.model.signal_names)
    request = api.DatasetRequest(fault=get_fault("pump_leakage"), runs=1, seed=5, healthy_runs=0, sensors=sensors)
    path = api.generate_dataset(request, tmp_path / "noisy.h5", execution=api.Execution(jobs=1))
    csv = api.export_dataset(path, tmp_path / "noisy.csv", "csv")
    a = identify(load_measurement(path, 0), solver, list(THREE))
    b = identify(load_measurement(csv, 0), solver, list(THREE))
    for name in THREE:
        assert abs(b.estimates[name] - a.estimates[name]) < 0.1 * a.std_errors[name], name
        assert b.std_errors[name] == pytest.approx(a.std_errors[name], rel=0.05)
    exact = identify(load_measurement(csv, 0, EXACT), solver, list(THREE))
    assert abs(exact.estimates["pump_eta_vol"] - a.estimates["pump_eta_vol"]) > 0.5 * a.std_errors["pump_eta_vol"]


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("command", ["identify", "diagnose"])
def test_a_csv_run_with_a_non_finite_value_is_one_line(dataset, tmp_path, bad, command):
    # issue 19: nan or inf in a run of a reference CSV was a LinAlgError traceback
    from fuelsim import api

    csv = api.export_dataset(dataset, tmp_path / "d.csv", "csv", runs="1")
    lines = csv.read_text().splitlines()
    row = lines[2001].split(",")
    row[1] = bad  # p_Pump at t = 10 s
    lines[2001] = ",".join(row)
    csv.write_text("\n".join(lines) + "\n")
    extra = ["--params", "pump_eta_vol"] if command == "identify" else []
    result = runner.invoke(app, [command, str(csv), "--run", "0", *extra])
    assert result.exit_code == 2, result.output
    out = result.stderr.strip().splitlines()
    assert len(out) == 1 and re.search(rf"run 0 has a non-finite value \({bad}\) in p_Pump at t = 10 s", out[0]), out


def test_a_header_only_csv_says_it_holds_no_run(tmp_path):
    # it said "holds 5 complete run(s)" for --run 5
    from fuelsim.model.circuit import REFERENCE

    path = tmp_path / "hdronly.csv"
    path.write_text(",".join(["t", *REFERENCE.signal_names, "UID1", "UID2"]) + "\n")
    for run in (0, 5):
        with pytest.raises(ParameterError, match=rf"run {run} is out of range: .* holds 0 complete runs"):
            load_measurement(path, run)
