"""fuelsim.casadi with the optional physics parts on (docs/model.md#optional-physics): the DAE names
the parts' states, parameters and signals, the runs are `fuelsim run`'s of the same parts bit for
bit, and their derivatives (compiled tangent and adjoint sweeps of that model) agree with central
differences and with each other, as tests/casadi/test_functions.py holds them for the reference."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import fuelsim.casadi as fc
from fuelsim.casadi.circuit import run_plan
from fuelsim.errors import ParameterError
from fuelsim.model.circuit import REFERENCE
from fuelsim.pipeline.runs import run_inputs, simulate_run
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver, physics_model
from fuelsim.solver.sensitivities import column_errors

EVERY = ("temperature", "cavitation", "drive")
FITTED = ["pump_eta_vol", "fuel_temperature", "motor_torque_constant", "rotor_inertia", "injector_area"]
N = 6001


def columns(jacobian, ny: int, k: int) -> np.ndarray:
    """A Jacobian of vec(y) (y: samples x signals) as (samples, signals, k)."""
    return np.asarray(jacobian).reshape(ny, -1, k).transpose(1, 0, 2)


@pytest.fixture(scope="module")
def every():
    """Run 3 of seed 7 of pump_leakage with every part on, as a function of FITTED."""
    return fc.run_function(FITTED, fault="pump_leakage", seed=7, run=3, physics=EVERY, fixed={"fuel_temperature": 260})


def test_the_dae_has_the_parts_states_parameters_and_signals():
    drive = fc.dae(physics=("drive",))
    assert drive.names["x"] == ("tank_volume", "shaft_speed", "speed_loop_integral")
    assert drive.names["y"] == (*REFERENCE.signal_names, "I_Motor", "V_Motor")
    assert drive.units["y"][-2:] == ("A", "V") and drive.names["u"] == REFERENCE.names("input")
    k_t = drive.names["p"].index("motor_torque_constant")
    assert drive.names["p"][: REFERENCE.p.numel()] == REFERENCE.parameter_names and drive.p0[k_t] == 0.8
    x0, z0 = drive.initial()
    assert list(x0) == [5.0, 0.0, 0.0]  # the rotor and the loop start at rest
    assert np.abs(np.array(drive.model.dae(x0, z0, [0.0, 0.2], drive.p0)[1])).max() < 1e-9
    # with temperature: the fuel's temperature is a parameter, logged as T_Fuel (a comma-separated string works)
    warm = fc.dae(physics="temperature, drive", fixed={"fuel_temperature": 300.0})
    assert warm.names["y"][-3:] == ("T_Fuel", "I_Motor", "V_Motor")
    assert (
        warm.p0[warm.names["p"].index("fuel_temperature")] == 300.0
        and warm.units["p"][warm.names["p"].index("fuel_temperature")] == "K"
    )
    assert fc.dae().names == fc.dae(physics=()).names and fc.dae().model is REFERENCE  # the default: the reference


def test_a_run_with_every_part_is_fuelsim_runs(every):
    plan = run_plan("pump_leakage", None, 7, 3, 0, {"fuel_temperature": 260}, "independent", None, EVERY)
    expected = simulate_run(plan, get_solver(DEFAULT_OPTIONS, physics_model(EVERY)))
    y = np.array(every(every.theta0))
    assert y.shape == (N, 16) and every.signal_names[-3:] == ("T_Fuel", "I_Motor", "V_Motor")
    assert np.array_equal(y, expected)
    assert every.physics == EVERY and every.theta0[1] == 260.0


def central_differences(run, relative: float) -> np.ndarray:
    """d y / d theta by central differences of relative step `relative`, (samples, signals, k)."""
    columns_ = []
    for c, value in enumerate(run.theta0):
        step = np.zeros(len(run.theta0))
        step[c] = relative * value
        plus, minus = (np.array(run(run.theta0 + s)) for s in (step, -step))
        columns_.append((plus - minus) / (2 * step[c]))
    return np.stack(columns_, axis=2)


def jacobian_of(run) -> np.ndarray:
    theta = ca.MX.sym("theta", len(run.theta0))
    jacobian = ca.Function("J", [theta], [ca.jacobian(run(theta), theta)])(run.theta0)
    return columns(jacobian, len(run.signal_names), len(run.theta0))


def test_derivatives_with_every_part_are_the_solvers_sensitivities(every):
    plan = run_plan("pump_leakage", None, 7, 3, 0, {"fuel_temperature": 260}, "independent", None, EVERY)
    model = physics_model(EVERY)
    seeds = np.zeros((model.p.numel(), len(FITTED)))
    for c, name in enumerate(FITTED):
        seeds[model.parameter_names.index(name), c] = 1.0
    p = np.array(plan.parameters.vector(model.parameter_names))
    reference = get_solver(DEFAULT_OPTIONS, model).sensitivities(p, run_inputs(plan), seeds)
    jacobian = jacobian_of(every)
    assert np.array_equal(jacobian, reference.jacobian)
    base = np.array(every(every.theta0))
    assert np.all(jacobian[:, every.signal_names.index("T_Fuel"), 1] == 1.0)  # T_Fuel is the temperature
    # the adjoint: the reverse sweep is the forward one transposed
    theta = ca.MX.sym("theta", len(FITTED))
    weights = np.random.default_rng(5).standard_normal(base.shape) / np.maximum(np.abs(base).max(axis=0), 1e-300)
    gradient = ca.Function("g", [theta], [ca.gradient(ca.sum1(ca.sum2(every(theta) * weights)), theta)])
    forward = np.einsum("nsc,ns->c", jacobian, weights)
    reverse = np.array(gradient(every.theta0)).ravel()
    assert np.abs(reverse - forward).max() <= 1e-9 * np.abs(forward).max()
    # against central differences: with the motor noise the speed command jumps at every sample, and
    # with the drive the rotor's derivative depends on that command through k_t k_p / J; the sweeps of
    # a model with fast states differentiate the step's whole correction c (docs/model.md#sensitivities),
    # so the columns of k_t and J hold too (measured 6e-7 and 1.6e-6; 8e-4 with c held)
    errors = column_errors(jacobian, central_differences(every, 1e-6), base)
    assert (errors < 1e-5).all(), errors


def test_derivatives_with_every_part_match_central_differences():
    # without the motor noise (no input jumps) every column, the drive's too, is the differences'
    quiet = fc.run_function(FITTED, fault="pump_leakage", seed=7, run=3, physics=EVERY,
                            fixed={"fuel_temperature": 260}, noise="off")  # fmt: skip
    base, jacobian = np.array(quiet(quiet.theta0)), jacobian_of(quiet)
    errors = column_errors(jacobian, central_differences(quiet, 1e-6), base)
    assert (errors < 1e-5).all(), dict(zip(FITTED, errors, strict=True))
    # the loop commands the torque, so on the plateau k_t i is the load's: d i / d k_t = -i / k_t
    current, late = quiet.signal_names.index("I_Motor"), slice(3000, None)
    np.testing.assert_allclose(jacobian[late, current, 2], -base[late, current] / quiet.theta0[2], rtol=1e-3)


def test_a_fuel_temperature_mission_is_a_varying_run():
    mission = {"throttle": "reference", "speed": "reference", "duration_s": 30.0, "temperature": "random"}
    run = fc.run_function(["injector_area"], seed=2, run=1, mission=mission, physics=("temperature",), varying=True)
    column = run.parameter_names.index("fuel_temperature")
    assert np.ptp(run.schedule[:, column]) > 1.0  # the fuel's temperature moves during the run
    frame = fc.inputs(seed=2, run=1, mission=mission, physics=("temperature",))
    assert frame[["motor_speed_rad_s", "throttle"]].equals(run.inputs[["motor_speed_rad_s", "throttle"]])
    with pytest.raises(ParameterError, match="needs the temperature part"):
        fc.inputs(seed=2, run=1, mission=mission)
    plan = run_plan("healthy", None, 2, 1, 0, None, "independent", mission, ("temperature",))
    expected = simulate_run(plan, get_solver(DEFAULT_OPTIONS, physics_model(("temperature",))))
    y = np.array(run(run.theta0, run.schedule))
    assert np.array_equal(y, expected) and np.array_equal(y[:, -1], run.schedule[:, column])
    theta, P = ca.MX.sym("theta"), ca.MX.sym("P", *run.schedule.shape)
    jacobian = np.array(ca.Function("J", [theta, P], [ca.jacobian(run(theta, P), theta)])(run.theta0, run.schedule))
    jacobian = jacobian.reshape(y.shape[1], -1).T[:, :, None]
    directions = np.zeros((N, run.schedule.shape[1], 1))
    directions[:, run.parameter_names.index("injector_area"), 0] = 1.0
    model = physics_model(("temperature",))
    reference = get_solver(DEFAULT_OPTIONS, model).varying_sensitivities(run_inputs(plan), run.schedule, directions)
    assert np.array_equal(jacobian, reference.jacobian)  # the solver's varying sensitivities
    step = 1e-6 * run.theta0[0]
    plus, minus = (np.array(run(run.theta0 + s, run.schedule)) for s in (step, -step))
    assert column_errors(jacobian, ((plus - minus) / (2 * step))[:, :, None], y)[0] < 1e-5


def test_a_drive_block_continues_from_its_three_states():
    # the block against its run, both without the motor noise
    block = fc.block_function(["motor_torque_constant"], 12.0, 0.5, seed=3, physics=("drive",), noise="off")
    whole = fc.run_function(["motor_torque_constant"], seed=3, physics=("drive",), noise="off")
    assert block.x0_nominal.shape == (3,) and block.x0_nominal[1] > 500  # the rotor turns at 12 s
    y, x_end = block(block.x0_nominal, block.theta0)
    # the run's samples, to rounding (the block's first sample solved again from the run's own)
    expected = np.array(whole(whole.theta0))[2400:2501]
    assert (np.abs(np.array(y) - expected) <= 1e-12 * np.abs(expected).max(axis=0)).all()
    np.testing.assert_allclose(np.array(x_end).ravel(), block.x_end_nominal, rtol=1e-12)
    x0, theta = ca.MX.sym("x0", 3), ca.MX.sym("theta")
    yb, xb = block(x0, theta)
    jx = np.array(ca.Function("J", [x0, theta], [ca.jacobian(xb, theta)])(block.x0_nominal, block.theta0)).ravel()
    step = 1e-6 * block.theta0[0]
    plus, minus = (np.array(block(block.x0_nominal, block.theta0 + s)[1]).ravel() for s in (step, -step))
    np.testing.assert_allclose(jx, (plus - minus) / (2 * step), rtol=1e-5, atol=1e-9 * np.abs(jx).max())


def test_physics_requests_are_checked_by_name(tmp_path):
    with pytest.raises(ParameterError, match="unknown physics part 'sonar'"):
        fc.dae(physics=("sonar",))
    with pytest.raises(ParameterError, match="motor_torque_constant is a parameter of the drive part"):
        fc.run_function(["motor_torque_constant"])
    scenario = tmp_path / "cold.toml"
    scenario.write_text("runs = 2\n[physics]\ntemperature = true\n", encoding="utf-8")
    with pytest.raises(ParameterError, match="the scenario .* has the physics temperature"):
        fc.run_function(["fuel_temperature"], scenario=scenario, physics=("drive",))
    run = fc.run_function(["fuel_temperature"], scenario=scenario, run=1)  # the scenario's own parts
    assert run.physics == ("temperature",) and run.signal_names[-1] == "T_Fuel"
