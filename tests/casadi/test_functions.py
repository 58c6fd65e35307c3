"""fuelsim.casadi: the circuit and its runs as CasADi objects, with compiled, exact derivatives.

The runs equal the datasets' /signals bit for bit; their Jacobians equal the solver's forward
sensitivities (themselves held to IDAS and central differences in tests/solver), gradients equal
the forward sweep transposed, and every derivative CasADi asks for takes the compiled route.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import needs_compiler

import fuelsim.casadi as fc
from fuelsim import api
from fuelsim.casadi.circuit import run_plan
from fuelsim.casadi.graph import compiled_run
from fuelsim.errors import FaultError, ParameterError
from fuelsim.faults.catalogue import get_fault
from fuelsim.io.reader import Dataset
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs, simulate_run
from fuelsim.pipeline.scenario import load_scenario
from fuelsim.solver.backends import get_solver
from fuelsim.solver.differentiable import DifferentiableRun
from fuelsim.solver.sensitivities import column_errors

EIGHT = ["pump_eta_vol", "injector_area", "chamber_pressure", "pump_displacement", "prv_leak_area",
         "fmu_area_max", "bypass_area_max", "boost_pressure"]  # fmt: skip
THREE = EIGHT[:3]
N, NY = 6001, 13

SCENARIO = """
runs = 3
[[faults]]
component = "fmu"
kind = "orifice"
magnitude = 0.6
profile = "abrupt"
onset = 12.3
[[faults]]
component = "pump"
kind = "wear"
magnitude = 0.9
profile = "incipient"
onset = 8.0
duration = 4.0
"""


def calls(function: ca.Function) -> list[str]:
    """The names of the functions `function` calls, in order (one level down)."""
    return [f.name() for f in _callees(function)]


def _callees(function: ca.Function) -> list[ca.Function]:
    if not function.is_a("MXFunction"):
        return []
    ids = (function.instruction_id(k) for k in range(function.n_instructions()))
    return [function.instruction_MX(k).which_function() for k, op in enumerate(ids) if op == ca.OP_CALL]


def reached(function: ca.Function, depth: int = 6) -> set[str]:
    """Every function `function` calls, directly or through others (to `depth` levels)."""
    found, level = set(), [function]
    for _ in range(depth):
        level = [g for f in level for g in _callees(f)]
        found |= {g.name() for g in level}
    return found


def columns(jacobian, k: int) -> np.ndarray:
    """A Jacobian of vec(y) (y: samples x signals) as (samples, signals, k), the solver's layout."""
    jacobian = np.asarray(jacobian).reshape(NY, N, k)
    return jacobian.transpose(1, 0, 2)


@pytest.fixture(scope="module")
def leaky():
    """Run 3 of seed 7 of pump_leakage (noisy motor, exact signals) as a function of EIGHT."""
    return fc.run_function(EIGHT, fault="pump_leakage", seed=7, run=3)


@pytest.fixture(scope="module")
def leaky_plan():
    return plan_run(3, 7, get_fault("pump_leakage"), 0, {}, NoiseMode.independent)


def test_run_function_is_the_dataset_bit_for_bit(tmp_path):
    for fault in ("healthy", "pump_leakage", "sensor_drop_p_fmu"):
        request = api.DatasetRequest(fault=get_fault(fault), runs=2, seed=31, healthy_runs=0)
        path = api.generate_dataset(request, tmp_path / f"{fault}.h5", execution=api.Execution(jobs=1))
        with Dataset(path) as ds:
            stored = np.array(ds.run_signals(1))
        run = fc.run_function(THREE, fault=fault, seed=31, run=1)
        assert np.array_equal(np.array(run(run.theta0)), stored), fault
    assert not np.any(stored[:, REFERENCE.index("output", "p_FMU")])  # the dropped sensor reads 0


def test_a_scenario_run_with_an_onset_is_the_dataset_bit_for_bit(tmp_path):
    source = tmp_path / "onsets.toml"
    source.write_text(SCENARIO, encoding="utf-8")
    scenario = load_scenario(source)
    request = api.DatasetRequest(
        fault=get_fault("healthy"), runs=2, seed=8, healthy_runs=0, scenario=scenario, scenario_text=scenario.text
    )
    path = api.generate_dataset(request, tmp_path / "onsets.h5", execution=api.Execution(jobs=1))
    with Dataset(path) as ds:
        stored = np.array(ds.run_signals(1))
    with pytest.raises(ParameterError, match="use varying=True"):
        fc.run_function(["injector_area"], scenario=source, seed=8, run=1)
    run = fc.run_function(["injector_area", "chamber_pressure"], scenario=source, seed=8, run=1, varying=True)
    varied = {n for i, n in enumerate(run.parameter_names) if np.ptp(run.schedule[:, i]) > 0}
    assert varied == {"fmu_area_max", "pump_displacement"}
    assert np.array_equal(np.array(run(run.theta0, run.schedule)), stored)
    with pytest.raises(ParameterError, match="fmu_area_max changes during the run"):
        fc.run_function(["fmu_area_max"], scenario=source, seed=8, run=1, varying=True)

    # its Jacobian along the constant parameters is the solver's varying sensitivities, through the
    # tangent sweeps with each sample's own parameters
    theta, P = ca.MX.sym("theta", 2), ca.MX.sym("P", *run.schedule.shape)
    jacobian = ca.Function("J", [theta, P], [ca.jacobian(run(theta, P), theta)])
    ours = columns(jacobian(run.theta0, run.schedule), 2)
    directions = np.zeros((N, REFERENCE.p.numel(), 2))
    for c, name in enumerate(run.names):
        directions[:, REFERENCE.parameter_names.index(name), c] = 1.0
    plan = run_plan("healthy", source, 8, 1, 0, None, "independent", None)
    reference = get_solver().varying_sensitivities(run_inputs(plan), run.schedule, directions)
    assert np.array_equal(ours, reference.jacobian)
    gradient = ca.Function("g", [theta, P], [ca.gradient(ca.sum1(ca.sum2(run(theta, P))), theta)])
    forward = reference.jacobian.sum(axis=(0, 1))
    np.testing.assert_allclose(np.array(gradient(run.theta0, run.schedule)).ravel(), forward, rtol=1e-9)


def test_jacobian_and_forward_are_the_solvers_sensitivities(leaky, leaky_plan):
    p = np.array(leaky_plan.parameters.model_vector())
    seeds = np.zeros((p.size, len(EIGHT)))
    for c, name in enumerate(EIGHT):
        seeds[REFERENCE.parameter_names.index(name), c] = 1.0
    reference = get_solver().sensitivities(p, run_inputs(leaky_plan), seeds)
    theta = ca.MX.sym("theta", len(EIGHT))
    y = leaky(theta)
    both = ca.Function("both", [theta], [y, ca.jacobian(y, theta)])
    values, jacobian = both(leaky.theta0)
    assert np.array_equal(np.array(values), reference.trajectory.signals)
    assert np.array_equal(columns(jacobian, 8), reference.jacobian)
    # forward(3) of the function itself: the first three columns
    forward = np.array(leaky.forward(3)(leaky.theta0, values, np.eye(len(EIGHT))[:, :3]))  # N x 3 ny
    np.testing.assert_array_equal(forward.reshape(N, 3, NY).transpose(0, 2, 1), reference.jacobian[:, :, :3])


def test_derivatives_match_central_differences(leaky):
    # and IDAS's sensitivities: the Jacobian is Solver.sensitivities' bit for bit (above), which
    # tests/solver/test_sensitivities.py holds to IDAS's within 1e-6 on these 8 parameters
    theta = ca.MX.sym("theta", len(EIGHT))
    y = leaky(theta)
    jacobian = columns(ca.Function("J", [theta], [ca.jacobian(y, theta)])(leaky.theta0), 8)
    base = np.array(leaky(leaky.theta0))
    difference = np.zeros_like(jacobian)
    for c, value in enumerate(leaky.theta0):
        step = np.zeros(len(EIGHT))
        step[c] = 1e-5 * value
        plus, minus = (np.array(leaky(leaky.theta0 + s)) for s in (step, -step))
        difference[:, :, c] = (plus - minus) / (2 * step[c])
    assert (column_errors(jacobian, difference, base) < 1e-6).all()


def test_reverse_is_the_forward_sweep_transposed(leaky):
    theta = ca.MX.sym("theta", len(EIGHT))
    y = leaky(theta)
    weights = np.random.default_rng(3).standard_normal((N, NY))
    cost = ca.sum1(ca.sum2(y * weights))
    gradient = ca.Function("g", [theta], [ca.gradient(cost, theta)])
    jacobian = columns(ca.Function("J", [theta], [ca.jacobian(y, theta)])(leaky.theta0), 8)
    forward = np.einsum("nsc,ns->c", jacobian, weights)
    reverse = np.array(gradient(leaky.theta0)).ravel()
    assert np.abs(reverse - forward).max() <= 1e-9 * np.abs(forward).max()


def test_the_gradient_wrt_every_parameter_is_one_adjoint_sweep(leaky):
    every = list(REFERENCE.parameter_names)
    run = fc.run_function(every, fault="pump_leakage", seed=7, run=3)
    theta = ca.MX.sym("theta", len(every))
    signal = REFERENCE.index("output", "p_Pump")
    cost = ca.sumsqr(run(theta)[:, signal] / 1e6)
    gradient = ca.Function("g", [theta], [ca.gradient(cost, theta)])
    # reverse mode through the compiled adjoint, not sweeps of 47 tangent columns
    assert "adj1_fuelsim_run_6001" in reached(gradient) and "fuelsim_tangent16_6001" not in reached(gradient)
    g = np.array(gradient(run.theta0)).ravel()
    # its entries for EIGHT are the 8-parameter function's gradient, by the forward sweep's Jacobian
    eight = ca.MX.sym("eight", len(EIGHT))
    y = leaky(eight)
    forward = ca.Function("J", [eight], [y, ca.jacobian(y, eight)])
    values, jacobian = (np.array(a) for a in forward(leaky.theta0))
    reference = 2 * (values[:, signal] / 1e6) @ (columns(jacobian, 8)[:, signal, :] / 1e6)
    ours = g[[every.index(n) for n in EIGHT]]
    assert np.abs(ours - reference).max() <= 1e-9 * np.abs(reference).max()


def test_every_derivative_takes_the_compiled_route():
    theta = ca.MX.sym("theta", 3)
    run = fc.run_function(THREE, fault="pump_leakage", seed=7, run=3)
    y = run(theta)
    jacobian = ca.Function("J", [theta], [ca.jacobian(y, theta)])
    assert calls(jacobian) == ["fuelsim_run_theta", "jac_fuelsim_run_theta"]  # one run, one Jacobian
    assert "fuelsim_tangent3_6001" in reached(jacobian)  # ... a single sweep of three columns
    forward = reached(run.forward(3))
    assert "fuelsim_tangent3_6001" in forward and not any(n.startswith(("fwd1_", "map")) for n in forward)
    gradient = ca.Function("g", [theta], [ca.gradient(ca.sumsqr(y), theta)])
    assert "fuelsim_tangent3_6001" in reached(gradient)  # 3 columns cost less than the run again and an adjoint
    # the raw run's own derivatives, beside it in the library under CasADi's names
    external = compiled_run(N, False).external
    assert external.forward(1).class_name() == "External" and external.reverse(1).class_name() == "External"


def test_a_block_is_the_run_from_its_state(leaky, leaky_plan):
    block = fc.block_function(THREE, 10.0, 1.0, fault="pump_leakage", seed=7, run=3)
    y, x_end = block(block.x0_nominal, block.theta0)
    whole = np.array(fc.run_function(THREE, fault="pump_leakage", seed=7, run=3)(leaky.theta0[:3]))
    assert np.array_equal(np.array(y), whole[2000:2201])
    assert float(x_end) == block.x_end_nominal[0]
    assert block.time_s[0] == 10.0 and block.time_s[-1] == pytest.approx(11.0)
    x0, theta = ca.MX.sym("x0"), ca.MX.sym("theta", 3)
    yb, xb = block(x0, theta)
    wrt = ca.vertcat(x0, theta)
    both = ca.Function(
        "J",
        [x0, theta],
        [ca.jacobian(yb, wrt), ca.jacobian(xb, wrt), ca.gradient(xb + ca.sumsqr(yb[:, 0]) / 1e12, wrt)],
    )
    jy, jx, g = (np.array(a) for a in both(block.x0_nominal, block.theta0))
    point = np.r_[block.x0_nominal, block.theta0]
    for c in range(4):
        step = np.zeros(4)
        step[c] = 1e-5 * point[c]
        (y_plus, x_plus), (y_minus, x_minus) = (block((point + s)[:1], (point + s)[1:]) for s in (step, -step))
        dy = (np.array(y_plus) - np.array(y_minus)) / (2 * step[c])
        column = jy[:, c].reshape(NY, -1).T
        assert np.abs(column - dy).max() <= 1e-5 * np.abs(dy).max()
        assert jx[0, c] == pytest.approx((float(x_plus) - float(x_minus)) / (2 * step[c]), rel=1e-4)
    y_nominal = np.array(y)[:, 0]
    np.testing.assert_allclose(g.ravel(), jx.ravel() + 2 * y_nominal @ jy[: len(y_nominal), :] / 1e12, rtol=1e-9)


def test_a_mission_run_is_chained_as_fuelsim_run_chains_it():
    mission = {"throttle": "random", "speed": "random", "duration_s": 45.0}
    run = fc.run_function(["injector_area"], seed=4, run=2, mission=mission)
    plan = run_plan("healthy", None, 4, 2, 0, None, "independent", mission)
    assert np.array_equal(np.array(run(run.theta0)), simulate_run(plan, get_solver()))
    assert len(run.time_s) == 9001 and list(run.inputs.columns) == list(fc.INPUT_COLUMNS)
    theta = ca.MX.sym("theta")
    jacobian = np.array(ca.Function("J", [theta], [ca.jacobian(run(theta), theta)])(run.theta0)).reshape(NY, -1).T
    # the first block is a 30 s run: the solver's sensitivities of it, exactly
    trajectory = run_inputs(plan)
    first = type(trajectory)(
        *(getattr(trajectory, f)[:N] for f in ("speed_rad_s", "speed_slope_rad_s2", "throttle", "throttle_slope_1_s"))
    )
    seeds = np.zeros((REFERENCE.p.numel(), 1))
    seeds[REFERENCE.parameter_names.index("injector_area"), 0] = 1.0
    p = np.array(plan.parameters.model_vector())
    assert np.array_equal(jacobian[:N], get_solver().sensitivities(p, first, seeds).jacobian[:, :, 0])
    # the second continues from the first's last state: against central differences (which the
    # random mission's valve transitions hold to about 1e-5)
    step = 1e-5 * run.theta0[0]
    difference = (np.array(run(run.theta0 + step)) - np.array(run(run.theta0 - step))) / (2 * step)
    signals = np.array(run(run.theta0))
    assert column_errors(jacobian[:, :, None], difference[:, :, None], signals)[0] < 1e-5


def test_residual_function_is_identifys_cost(tmp_path):
    path = tmp_path / "noisy.h5"
    request = api.DatasetRequest(fault=get_fault("pump_leakage"), runs=2, seed=11, healthy_runs=0,
                                 sensors=api.sensor_model("default"))  # fmt: skip
    api.generate_dataset(request, path, execution=api.Execution(jobs=1))
    fit = api.identify_run(path, 1, THREE)
    residuals = fc.residual_function(path, 1, THREE, start=fit.estimates)
    r = np.array(residuals([fit.estimates[n] for n in THREE])).ravel()
    assert r.size == len(residuals.rows) * len(residuals.signals) and len(residuals.signals) == 11
    assert r @ r == pytest.approx(fit.fit.chi_squared, rel=1e-4)  # the weights' speed term at its own point
    csv = api.export_dataset(path, tmp_path / "noisy.csv", "csv")
    from_csv = fc.residual_function(csv, 1, THREE, sensor_noise="default", start=fit.estimates)
    assert np.array(from_csv([fit.estimates[n] for n in THREE])).ravel() @ r > 0


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda: fc.run_function(["pump_eta"]), ParameterError, "unknown parameter 'pump_eta'"),
        (lambda: fc.run_function([]), ParameterError, "at least one model parameter"),
        (lambda: fc.run_function(["noise_power"]), ParameterError, "noise_power shapes the inputs"),
        (lambda: fc.run_function(["pump_eta_vol", "pump_eta_vol"]), ParameterError, "names pump_eta_vol twice"),
        (lambda: fc.run_function(["pump_eta_vol"], fault="leak"), FaultError, "leak"),
        (lambda: fc.run_function(["pump_eta_vol"], seed=-1), ParameterError, r"seed=-1 is out of range"),
        (lambda: fc.run_function(["pump_eta_vol"], noise="loud"), ParameterError, "loud"),
        (lambda: fc.block_function(["pump_eta_vol"], 29.0, 2.0), ParameterError, "duration_s=2.0 s"),
        (lambda: fc.block_function(["pump_eta_vol"], 1.0021, 1.0), ParameterError, "start_s=1.0021 s is not a"),
    ],
)  # fmt: skip
def test_bad_requests_are_refused_by_name(call, error, message):
    with pytest.raises(error, match=message):
        call()


def test_bad_values_are_refused_by_name(leaky):
    run = fc.run_function(THREE, fault="pump_leakage", seed=7, run=3)
    with pytest.raises(ParameterError, match=r"theta has 2 entries, expected 3 \(pump_eta_vol, injector_area"):
        run([0.8, 2.5e-5])
    with pytest.raises(ParameterError, match=r"theta\[1\] = nan is not finite"):
        run([0.8, np.nan, 1.2e6])
    with pytest.raises(ParameterError, match=r"pump_eta_vol=1.5 is out of range \[0.5, 1\]"):
        run([1.5, 2.5e-5, 1.2e6])
    with pytest.raises(ParameterError, match=r"input theta has shape \(4, 1\), expected \(3, 1\)"):
        run(ca.MX.sym("theta", 4))
    frame = fc.inputs()
    with pytest.raises(ParameterError, match="missing column"):
        fc.run_function(THREE, inputs=frame.drop(columns="throttle"))
    frame.iloc[100, 2] = 1.7
    with pytest.raises(ParameterError, match=r"throttle=1.7 is out of range \[0, 1\]"):
        fc.run_function(THREE, inputs=frame)


@needs_compiler
def test_the_virtual_machine_gives_the_compiled_numbers(leaky_plan):
    # without a C compiler fuelsim.casadi runs the same functions in CasADi's VM
    p = np.array(leaky_plan.parameters.model_vector())
    u = ca.DM(run_inputs(leaky_plan).at_samples()[2000:2201].T)
    x0, z_guess = np.asarray(REFERENCE.initial_state(p)).ravel(), np.zeros(REFERENCE.z.numel())
    runs = compiled_run(201, False), DifferentiableRun(REFERENCE, 201, compile=False)
    (y_c, v_c), (y_v, v_v) = (run.external(p, x0, z_guess, u) for run in runs)
    assert np.array_equal(np.array(y_c), np.array(y_v)) and np.array_equal(np.array(v_c), np.array(v_v))
    dp = np.zeros((p.size, 2))
    dp[REFERENCE.parameter_names.index("pump_eta_vol"), 0] = 1.0
    dx0 = np.array([[0.0, 1.0]])
    jy_c, jy_v = (ca.evalf(run.jacobian_columns(ca.DM(p), v_c, u, ca.DM(dp), ca.DM(dx0))[0]) for run in runs)
    np.testing.assert_allclose(np.array(jy_v), np.array(jy_c), rtol=1e-12, atol=1e-300)


def test_a_run_that_does_not_converge_fails_inside_casadi(leaky_plan):
    # what IPOPT sees at a bad point: an evaluation that fails (it backtracks), never numbers
    p = np.array(leaky_plan.parameters.model_vector())
    p[REFERENCE.parameter_names.index("pump_eta_vol")] = np.nan
    u = ca.DM(run_inputs(leaky_plan).at_samples()[:201].T)
    x0, z_guess = [5.0], np.zeros(REFERENCE.z.numel())
    for run in (compiled_run(201, False), DifferentiableRun(REFERENCE, 201, compile=False)):
        with pytest.raises(RuntimeError, match="Evaluation failed|did not converge"):
            run.external(p, x0, z_guess, u)
    run = fc.run_function(THREE, fault="pump_leakage", seed=7, run=3)
    theta = ca.MX.sym("theta", 3)
    through_graph = ca.Function("f", [theta], [ca.sumsqr(run(theta))])
    with pytest.raises(RuntimeError, match="Evaluation failed"):
        through_graph([np.nan, 2.5e-5, 1.2e6])  # no check of ours on this path: the run's own
