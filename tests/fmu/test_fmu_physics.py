"""The FMU with the optional physics parts (`fuelsim fmu --physics`, docs/model.md#fmu and
#optional-physics): the fuel temperature an input, the drive's states and its motor current and
voltage outputs, the parts' parameters; a master fed a run's inputs gets fuelsim's run of the same
parts bit for bit, as the reference FMU does (tests/fmu/test_fmu.py)."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from masters import Slave, master, model_exchange_run, open_fmu, relative
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.faults.catalogue import get_fault
from fuelsim.fmu.build import build_fmu
from fuelsim.fmu.description import tunable_parameters
from fuelsim.model.circuit import REFERENCE, Physics
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.parameters import BY_NAME
from fuelsim.pipeline.runs import Mission, plan_run, run_inputs, simulate_run
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver, physics_model

EVERY = ("temperature", "cavitation", "drive")
MODEL = physics_model(EVERY)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    """The FMU with every part on, built once."""
    built = build_fmu(tmp_path_factory.mktemp("physics") / "physics.fmu", physics=EVERY)
    opened = open_fmu(built.path)
    opened.built = built
    return opened


def slave(fmu, plan, **values) -> Slave:
    """An instance started at the run's parameters (and `values`), reading every signal of the parts."""
    s = Slave(fmu)
    s.outputs = [fmu.vr[n] for n in MODEL.signal_names]
    return s.start({**{k: v for k, v in plan.parameters.items() if k in MODEL.parameter_names}, **values})


def test_the_model_description_lists_the_parts_variables_with_their_units(fmu):
    assert validate_fmu(str(fmu.path)) == []
    md = fmu.md
    assert fmu.built.physics == EVERY and "with the physics temperature, cavitation, drive" in md.description
    by_name = {v.name: v for v in md.modelVariables}
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    assert inputs == ["motor_speed", "throttle", "fuel_temperature"]
    temperature = by_name["fuel_temperature"]
    assert (temperature.unit, temperature.variability, temperature.start) == ("K", "continuous", "288.15")
    assert (temperature.min, temperature.max) == (
        repr(BY_NAME["fuel_temperature"].lower),
        repr(BY_NAME["fuel_temperature"].upper),
    )
    assert "speed command of the drive's PI speed loop" in by_name["motor_speed"].description
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [v.name for v in outputs] == [*REFERENCE.signal_names, "T_Fuel", "I_Motor", "V_Motor", "outputs_valid"]
    assert [v.unit for v in outputs[-4:]] == ["K", "A", "V", "1"]
    states = ["tank_volume", "shaft_speed", "speed_loop_integral"]
    locals_ = [v.name for v in md.modelVariables if v.causality == "local"]
    assert locals_ == [*states, *(f"der({n})" for n in states), *MODEL.names("algebraic"), "newton_residual"]
    assert md.numberOfContinuousStates == 3 and [d.variable.name for d in md.derivatives] == [
        f"der({n})" for n in states
    ]
    assert [by_name[f"der({n})"].unit for n in states] == ["m^3/s", "rad/s^2", "A/s"]
    parameters = [v.name for v in md.modelVariables if v.causality == "parameter"]
    assert parameters == [n for n in MODEL.parameter_names if n != "fuel_temperature"]
    assert {"motor_torque_constant", "motor_resistance", "npsh_required_nominal", "inlet_filter_drop_nominal"} <= set(
        parameters
    )
    tunable = {v.name for v in md.modelVariables if v.causality == "parameter" and v.variability == "tunable"}
    assert tunable == set(tunable_parameters(MODEL)) - {"fuel_temperature"}
    assert {
        "motor_resistance",
        "motor_torque_constant",
        "bearing_viscous_friction",
        "inlet_filter_drop_nominal",
    } <= tunable
    # every unit with its SI base units
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (units["K"].K, units["A"].A) == (1, 1)
    assert (units["V"].kg, units["V"].m, units["V"].s, units["V"].A) == (1, 2, -3, -1)
    assert (units["N*m/A"].kg, units["N*m/A"].m, units["N*m/A"].s, units["N*m/A"].A) == (1, 2, -2, -1)
    depends = {u.variable.name: sorted(d.name for d in u.dependencies or ()) for u in md.outputs}
    assert depends["T_Fuel"] == ["fuel_temperature"]
    assert depends["RPM_Motor"] == ["shaft_speed"]  # the rotor's speed, a state: not the command
    assert depends["I_Motor"] == ["motor_speed", "shaft_speed", "speed_loop_integral"]  # the PI loop's current
    assert "fuel_temperature" in depends["Flow_Pump"]


def test_a_master_fed_the_runs_inputs_gives_fuelsims_run_of_the_parts_bit_for_bit(fmu):
    # a noisy pump leak with every part on at a constant -20 degC fuel
    plan = plan_run(3, 2, get_fault("pump_leakage"), 0, {"fuel_temperature": 253.15}, NoiseMode.independent,
                    physics=Physics.of(EVERY))  # fmt: skip
    expected = simulate_run(plan, get_solver(DEFAULT_OPTIONS, MODEL))
    s = slave(fmu, plan)
    try:
        y = master(s, run_inputs(plan))
    finally:
        s.free()
    assert np.array_equal(y, expected)
    assert np.ptp(y[3000:, MODEL.index("output", "I_Motor")]) > 0 and y[-1, MODEL.index("output", "T_Fuel")] == 253.15


def test_the_fuel_temperature_input_follows_a_mission_bit_for_bit(fmu):
    # fuel from a random mission (a parameter schedule in fuelsim), set as the FMU's input every sample
    plan = plan_run(1, 2, get_fault("healthy"), 0, {}, NoiseMode.independent, mission=Mission(temperature="random"),
                    physics=Physics.of(EVERY))  # fmt: skip
    schedule, column = plan.schedule(), MODEL.parameter_names.index("fuel_temperature")
    assert np.ptp(schedule[:, column]) > 1.0
    expected = simulate_run(plan, get_solver(DEFAULT_OPTIONS, MODEL))
    s = slave(fmu, plan, fuel_temperature=schedule[0, column])
    try:
        events = {k: {"fuel_temperature": schedule[k, column]} for k in range(len(schedule))}
        y = master(s, run_inputs(plan), events=events)
        assert s.errors() == []
    finally:
        s.free()
    assert np.array_equal(y, expected)


def test_the_temperature_input_is_checked_and_held_over_a_step(fmu):
    plan = plan_run(0, 0, get_fault("healthy"), 0, {}, NoiseMode.off, physics=Physics.of(EVERY))
    s = slave(fmu, plan)
    try:
        s.slave.doStep(0.0, 0.005)
        with pytest.raises(FMICallException, match="status 3"):
            s.set({"fuel_temperature": 400.0})  # out of its range
        assert "input fuel_temperature = 400 is not finite or out of its range" in s.errors()[-1]
        s.set({"fuel_temperature": 233.15})  # an input: at any time, unlike a fixed parameter
        s.slave.setRealInputDerivatives([fmu.vr["fuel_temperature"]], [1], [2.0])  # FMPy raises on an error only
        assert "the derivative of fuel_temperature is ignored" in s.messages[-1][1]
        s.slave.doStep(0.005, 0.005)
        assert s.slave.getReal([fmu.vr["T_Fuel"]]) == [233.15]
        with pytest.raises(FMICallException, match="status 3"):
            s.set({"walther_a": 9.0})  # a fixed parameter of the part, after initialisation
    finally:
        s.free()


def test_model_exchange_integrates_the_drive_and_takes_the_temperature_in_continuous_time(fmu):
    """FMPy's CVode with the three states and the fuel temperature interpolated at every right-hand
    side (set in continuous-time mode), against fuelsim's trapezoid run: within 1e-4 of each signal's
    largest value during the start-up, the trapezoid's own error on the drive's dynamics, as against
    IDAS (docs/model.md#electric-drive), and within 1e-6 from 10 s on."""
    mission = Mission(temperature="random")
    plan = plan_run(1, 2, get_fault("healthy"), 0, {}, NoiseMode.off, mission=mission, physics=Physics.of(EVERY))
    schedule, column = plan.schedule(), MODEL.parameter_names.index("fuel_temperature")
    parameters = {k: v for k, v in plan.parameters.items() if k in MODEL.parameter_names and k != "fuel_temperature"}
    y = model_exchange_run(fmu, parameters, run_inputs(plan), rtol=1e-9, outputs=MODEL.signal_names,
                           extra={"fuel_temperature": schedule[:, column]})  # fmt: skip
    expected = simulate_run(plan, get_solver(DEFAULT_OPTIONS, MODEL))
    scale = np.abs(expected).max(axis=0)
    assert (np.abs(y - expected).max(axis=0) <= 1e-4 * scale).all()  # 2.8e-5 measured, in the start-up
    assert (np.abs(y[2000:] - expected[2000:]).max(axis=0) <= 1e-6 * scale).all()  # from 10 s on: 3.4e-7
    assert relative(y[-1], expected[-1]) < 1e-6  # the plateau at 30 s, sample by sample: 1.8e-8


def test_the_command_takes_the_parts_by_name(fmu, tmp_path):
    out = tmp_path / "parts.fmu"
    result = CliRunner().invoke(app, ["fmu", "--out", str(out), "--physics", "temperature, cavitation,drive"])
    assert result.exit_code == 0, result.output
    assert "physics temperature, cavitation, drive" in result.output and fmu.built.guid in result.output
    with zipfile.ZipFile(out) as archive:
        assert "modelDescription.xml" in archive.namelist()
    bad = CliRunner().invoke(app, ["fmu", "--out", str(tmp_path / "bad.fmu"), "--physics", "sonar"])
    assert bad.exit_code == 2 and "unknown physics part 'sonar'" in bad.output and bad.output.count("\n") == 1


def test_the_drive_alone_with_a_faults_start_values(tmp_path):
    # without the temperature part the FMU has no parameter input; the drive's three states still
    model = physics_model(("drive",))
    built = build_fmu(tmp_path / "drive.fmu", fault="pump_leakage", physics=("drive",))
    fmu = open_fmu(built.path)
    assert [v.name for v in fmu.md.modelVariables if v.causality == "input"] == ["motor_speed", "throttle"]
    assert fmu.md.numberOfContinuousStates == 3 and "fuel_temperature" not in fmu.vr
    assert {v.name: v.start for v in fmu.md.modelVariables}["pump_eta_vol"] == "0.8"  # the fault's centre
    plan = plan_run(3, 2, get_fault("pump_leakage"), 0, {}, NoiseMode.independent, physics=Physics.of(("drive",)))
    s = Slave(fmu)
    s.outputs = [fmu.vr[n] for n in model.signal_names]
    s.start({k: v for k, v in plan.parameters.items() if k in model.parameter_names})
    try:
        y = master(s, run_inputs(plan))
    finally:
        s.free()
    assert np.array_equal(y, simulate_run(plan, get_solver(DEFAULT_OPTIONS, model)))
