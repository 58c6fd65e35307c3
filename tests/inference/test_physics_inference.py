"""identify and diagnose on runs logged with physics parts on (issue 22, docs/model.md#fit-data,
#diagnose-kinds, #optional-physics): the model of the log's parts is fitted, the drive's speed command
is rebuilt from the logged current, the parts' parameters fit like the others and their kinds are
hypotheses of `diagnose --kinds`."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from fuelsim import api
from fuelsim.cli import app
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import HEALTHY
from fuelsim.faults.kinds import FaultSpec, get_kind
from fuelsim.faults.profiles import Profile, ProfileKind
from fuelsim.inference.diagnose import KIND_TERMS, diagnose, kinds_of
from fuelsim.inference.identify import identify
from fuelsim.inference.measurements import from_signals
from fuelsim.model.circuit import Physics
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import Mission, plan_run, run_inputs, simulate_run
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver, physics_model

runner = CliRunner()
DRIVE = ("drive",)
NUISANCES = ["pump_eta_vol", "injector_area", "chamber_pressure"]


@pytest.fixture(scope="module")
def drive_solver():
    return get_solver(DEFAULT_OPTIONS, physics_model(DRIVE))


def logged(solver, parts, spec=None, sensors=True, index=1, seed=11, fixed=None, mission=None):
    """A run of the circuit with `parts`, motor noise on, the default sensors (or exact), `spec` its fault."""
    model = physics_model(parts)
    noise = default_sensor_model(model.signal_names) if sensors else None
    plan = plan_run(index, seed, HEALTHY, 0, fixed or {}, NoiseMode.independent, noise,
                    extra=() if spec is None else (spec,), mission=mission, physics=Physics.of(parts))  # fmt: skip
    signals = simulate_run(plan, solver)
    truth = dict(plan.parameters)
    return from_signals(signals, noise, "run", index, truth, plan.speed_command_rad_s(), parts), plan


def test_the_kinds_of_a_part_are_hypotheses_where_the_log_has_that_part():
    assert kinds_of(()) == KIND_TERMS
    keys = {parts: {t.kind.key for t in kinds_of(parts)} for parts in ((), DRIVE, ("cavitation",))}
    motor = {"motor.winding_resistance", "motor.demagnetisation", "motor.bearing_friction"}
    cavitation = {"reservoir.low_boost_pressure", "inlet_filter.clogging"}
    assert motor <= keys[DRIVE] and not motor & keys[()] and not motor & keys[("cavitation",)]
    assert cavitation <= keys[("cavitation",)] and not cavitation & keys[()] and not cavitation & keys[DRIVE]
    assert keys[DRIVE] - motor == keys[()]  # the motor's speed kinds stay out (the inputs are rebuilt)


def test_the_drives_command_is_rebuilt_exactly_from_an_exact_log(drive_solver):
    m, plan = logged(drive_solver, DRIVE, sensors=False)
    truth = run_inputs(plan)
    assert "RPM_Motor" not in m.fitted_signals() and "I_Motor" in m.fitted_signals()
    # the loop's command with its motor noise (std about 2 rad/s), from the logged current and rotor
    # speed: to the solver's Newton tolerance (a sensor's noise is 0.5 rad/s)
    np.testing.assert_allclose(m.inputs.speed_rad_s, truth.speed_rad_s, rtol=0, atol=1e-3)
    again = drive_solver.simulate(np.array(plan.parameters.vector(drive_solver.model.parameter_names)), m.inputs)
    scale = np.max(np.abs(m.signals), axis=0)
    assert np.max(np.abs(again.signals - m.signals) / scale) < 1e-5


def test_identify_recovers_drive_parameters_within_their_standard_errors(drive_solver):
    m, plan = logged(drive_solver, DRIVE)
    names = [*NUISANCES, "motor_torque_constant", "motor_resistance"]
    fit = identify(m, drive_solver, names)
    assert fit.converged
    for name in ("motor_torque_constant", "motor_resistance"):
        z = (fit.estimates[name] - plan.parameters[name]) / fit.std_errors[name]
        assert abs(z) < 2.5, (name, z)
        assert fit.std_errors[name] < 1e-3 * plan.parameters[name]  # the current and voltage do pin them down


def test_a_physics_parameter_needs_its_part_in_the_log(tmp_path):
    solver = get_solver(DEFAULT_OPTIONS)
    plan = plan_run(0, 3, HEALTHY, 0, {}, NoiseMode.off)
    m = from_signals(simulate_run(plan, solver))
    with pytest.raises(ParameterError, match="motor_resistance belongs to the drive part"):
        identify(m, solver, ["motor_resistance"])


@pytest.mark.parametrize("mission", [None, Mission(temperature="random")], ids=["constant", "mission"])
def test_the_logged_fuel_temperature_is_the_fits_temperature(mission):
    parts = ("temperature",)
    solver = get_solver(DEFAULT_OPTIONS, physics_model(parts))
    m, plan = logged(solver, parts, fixed={"fuel_temperature": 253.15}, mission=mission)
    assert "T_Fuel" not in m.fitted_signals()
    if mission is None:
        assert m.rebuilt_parameters == {"fuel_temperature": pytest.approx(253.15, abs=1e-9)}
    else:  # per sample, the run's own schedule
        np.testing.assert_array_equal(m.varying_parameters["fuel_temperature"], plan.schedule()[:, 47])
        assert np.ptp(m.varying_parameters["fuel_temperature"]) > 10.0
    fit = identify(m, solver, NUISANCES)
    z = (fit.estimates["pump_eta_vol"] - plan.parameters["pump_eta_vol"]) / fit.std_errors["pump_eta_vol"]
    assert fit.converged and abs(z) < 3, z


@pytest.mark.parametrize(
    ("key", "magnitude"),
    [("motor.demagnetisation", 0.15), ("motor.winding_resistance", 0.25), ("motor.bearing_friction", 0.025)],
)
def test_diagnose_kinds_names_a_motor_kind_with_its_onset(drive_solver, key, magnitude):
    spec = FaultSpec(get_kind(*key.split(".")), magnitude, Profile(ProfileKind.abrupt, 10.0))
    m, _ = logged(drive_solver, DRIVE, spec)
    best = diagnose(m, drive_solver, kinds=True).ranking[0]
    # the kind and its onset (a friction step, which the rotor's inertia smooths, may be fitted as a
    # ramp of a few tenths of a second: its profile is not asserted)
    assert best.fault == key, best.label
    assert abs(best.fitted["onset_s"] - 10.0) <= 0.2
    assert best.fitted["magnitude"] == pytest.approx(magnitude, rel=0.1)


@pytest.mark.parametrize("index, seed", [(0, 11), (20, 9101), (7, 9002)])
def test_a_healthy_drive_run_is_healthy_with_the_kinds(drive_solver, index, seed):
    """Runs 20 of seed 9101 and 7 of seed 9002 were named a pump wear or leak from the rotor's
    start-up (5.0-5.3 s), while the slow error's windows ran across the motor noise's start."""
    m, _ = logged(drive_solver, DRIVE, index=index, seed=seed)
    assert diagnose(m, drive_solver, kinds=True).ranking[0].fault == "healthy"


def test_diagnose_kinds_names_a_low_boost_that_starves_the_pump():
    parts = ("cavitation",)
    solver = get_solver(DEFAULT_OPTIONS, physics_model(parts))
    spec = FaultSpec(get_kind("reservoir", "low_boost_pressure"), 1.3e5, Profile(ProfileKind.abrupt, 10.0))
    m, _ = logged(solver, parts, spec)
    best = diagnose(m, solver, kinds=True).ranking[0]
    # named, with its onset; a spurious second fault (an inlet strainer's clogging) may join it, the
    # two both lowering the pump's inlet pressure (docs/model.md#physics-gaps)
    low = next(f for f in best.faults if f["kind"] == "reservoir.low_boost_pressure")
    assert low["profile"] == "abrupt" and abs(low["onset_s"] - 10.0) <= 0.2, best.label


def test_diagnose_kinds_names_an_incipient_clogging_of_the_inlet_strainer_alone():
    """A strainer clogging over 7 s to where the pump starves: the filling's S-curve makes its effect
    a bypass flow loss between the screen's secants and its ramp visible only near its end; it was
    named with a spurious pump wear at that end (the fit started beyond the range's point where the
    solver runs, and stalled where the bounds cut its Gauss-Newton step)."""
    parts = ("cavitation",)
    solver = get_solver(DEFAULT_OPTIONS, physics_model(parts))
    spec = FaultSpec(get_kind("inlet_filter", "clogging"), 1.28e5, Profile(ProfileKind.incipient, 8.0, duration_s=7.0))
    m, _ = logged(solver, parts, spec)
    best = diagnose(m, solver, kinds=True).ranking[0]
    assert best.label == "inlet_filter.clogging (incipient)", best.label
    assert abs(best.fitted["onset_s"] - 8.0) <= 0.3 and abs(best.fitted["duration_s"] - 7.0) <= 0.3
    assert best.fitted["magnitude"] == pytest.approx(1.28e5, rel=0.01)


def test_the_api_fits_a_dataset_with_the_model_of_its_parts(tmp_path):
    text = 'runs = 2\nhealthy_runs = 1\nseed = 5\nsensor_noise = "default"\n[physics]\ndrive = true\n'
    text += '[[faults]]\ncomponent = "motor"\nkind = "demagnetisation"\nmagnitude = 0.15\nonset = 10.0\n'
    path = tmp_path / "drive.toml"
    path.write_text(text)
    scenario = api.load_scenario(path)
    request = api.DatasetRequest(fault=HEALTHY, runs=2, seed=5, healthy_runs=1, scenario=scenario, scenario_text=text)
    data = api.generate_dataset(request, tmp_path / "drive.h5", execution=api.Execution(jobs=1))
    fit = api.identify_run(data, 0, [*NUISANCES, "motor_torque_constant"])
    assert fit.converged and "I_Motor" in fit.residual_rms and "V_Motor" in fit.residual_rms
    assert fit.estimates["motor_torque_constant"] == pytest.approx(0.8, rel=1e-4)
    printed = runner.invoke(app, ["identify", str(data), "--run", "0", "--params", "pump_eta_vol,motor_resistance"])
    assert printed.exit_code == 0, printed.output
    assert "motor_resistance" in printed.output and "ohm" in printed.output
    assert any(line.split()[:1] == ["I_Motor"] and line.split()[-1] == "A" for line in printed.output.splitlines())
    diagnosis = api.diagnose_run(data, 1, kinds=True)
    assert diagnosis.best == "motor.demagnetisation"
    assert abs(diagnosis.ranking[0].fitted["onset_s"] - 10.0) <= 0.2
