"""The FMU of `fuelsim fmu` (docs/model.md section 12): a valid FMI 2.0 Co-Simulation FMU that exports
only the fmi2 functions, rebuilds from its sources, gives the trapezoid back-end's samples, and
answers what it cannot do with fmi2Error and a message."""

from __future__ import annotations

import re
import shutil
import subprocess
import threading
import zipfile
from ctypes import c_double, c_uint
from types import SimpleNamespace

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.build import build_platform_binary
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)
from fmpy.validation import validate_fmu
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.faults.catalogue import get_fault
from fuelsim.faults.profiles import Profile
from fuelsim.fmu.build import build_fmu
from fuelsim.fmu.description import model_description, tunable_parameters
from fuelsim.model.circuit import REFERENCE, SIGNAL_NAMES
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S, NoiseMode, time_grid_s
from fuelsim.pipeline.runs import plan_run, run_inputs, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.trapezoid import TrapezoidOptions

# The functions of FMI 2.0 Co-Simulation: what the library exports, and nothing else.
FMI2_CS_FUNCTIONS = {
    f"fmi2{name}"
    for name in (
        "GetTypesPlatform",
        "GetVersion",
        "SetDebugLogging",
        "Instantiate",
        "FreeInstance",
        "SetupExperiment",
        "EnterInitializationMode",
        "ExitInitializationMode",
        "Terminate",
        "Reset",
        "GetReal",
        "GetInteger",
        "GetBoolean",
        "GetString",
        "SetReal",
        "SetInteger",
        "SetBoolean",
        "SetString",
        "GetFMUstate",
        "SetFMUstate",
        "FreeFMUstate",
        "SerializedFMUstateSize",
        "SerializeFMUstate",
        "DeSerializeFMUstate",
        "GetDirectionalDerivative",
        "SetRealInputDerivatives",
        "GetRealOutputDerivatives",
        "DoStep",
        "CancelStep",
        "GetStatus",
        "GetRealStatus",
        "GetIntegerStatus",
        "GetBooleanStatus",
        "GetStringStatus",
    )
}
FAULT_TIME_S = 18.0
FAULT_SAMPLE = int(round(FAULT_TIME_S / SAMPLE_TIME_S))


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    """The healthy FMU with its sources, built once, and extracted."""
    folder = tmp_path_factory.mktemp("fmu")
    built = build_fmu(folder / "circuit.fmu", with_sources=True)
    unzipped = extract(built.path, unzipdir=folder / "unzipped")
    md = read_model_description(built.path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return SimpleNamespace(built=built, path=built.path, unzipped=unzipped, md=md, vr=vr)


class Slave:
    """One instance of the FMU, with its log messages kept (status, text)."""

    def __init__(self, fmu, unzipped=None, name="instance", guid=None):
        self.messages: list[tuple[int, str]] = []
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, instance, status, category, text: self.messages.append((status, text.decode()))
        )
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks = callbacks  # kept alive as long as the instance
        self.vr = fmu.vr
        self.slave = FMU2Slave(
            guid=guid or fmu.md.guid,
            unzipDirectory=unzipped or fmu.unzipped,
            modelIdentifier=fmu.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.slave.instantiate(callbacks=callbacks)
        self.outputs = [fmu.vr[n] for n in SIGNAL_NAMES]
        self.inputs = [fmu.vr["motor_speed"], fmu.vr["throttle"]]

    def start(self, parameters=None, u0=(0.0, 0.2)):
        self.slave.setupExperiment(startTime=0.0)
        if parameters:
            self.set(parameters)
        self.slave.enterInitializationMode()
        self.slave.setReal(self.inputs, list(u0))
        self.slave.exitInitializationMode()
        return self

    def set(self, values):
        self.slave.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def raw_outputs(self):
        """(status, values) of fmi2GetReal on the outputs, without FMPy's exception on an error."""
        refs, values = (c_uint * len(self.outputs))(*self.outputs), (c_double * len(self.outputs))()
        status = self.slave.dll.fmi2GetReal(self.slave.component, refs, len(self.outputs), values)
        return status, np.array(values)

    def free(self):
        self.slave.freeInstance()

    def errors(self):
        return [text for status, text in self.messages if status == 3]


def model_parameters(plan) -> dict[str, float]:
    return {k: v for k, v in plan.parameters.items() if k in REFERENCE.parameter_names}


def master(s: Slave, inputs, start=0, stop=N_SAMPLES, events=None, save_at=None):
    """Drive the FMU on the 5 ms grid with the run's per-interval inputs (value just after each
    sample and slope over the interval, as the back-end takes them); the outputs of each sample,
    read after the inputs and `events` (sample -> parameter values) are set there. With `save_at`,
    the FMU state just after the step that ends at that sample (its sample still to be solved)."""
    u = np.column_stack([inputs.speed_rad_s, inputs.throttle])
    slopes = np.column_stack([inputs.speed_slope_rad_s2, inputs.throttle_slope_1_s])
    y, saved = np.full((stop - start, len(SIGNAL_NAMES)), np.nan), None
    for k in range(start, stop):
        s.slave.setReal(s.inputs, list(u[k]))
        s.slave.setRealInputDerivatives(s.inputs, [1, 1], list(slopes[k]))
        if events and k in events:
            s.set(events[k])
        y[k - start] = s.slave.getReal(s.outputs)
        if k + 1 < stop:
            s.slave.doStep(k * SAMPLE_TIME_S, SAMPLE_TIME_S)
            if save_at == k + 1:
                saved = s.slave.getFMUstate()
    return (y, saved) if save_at is not None else y


def relative(a, b):
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))


@pytest.fixture(scope="module")
def runs():
    """fuelsim's own runs to compare with: healthy without noise, and a noisy pump leak (noise jumps)."""
    solver = get_solver(TrapezoidOptions())
    cases = {
        "healthy": plan_run(0, 0, get_fault("healthy"), 0, {}, NoiseMode.off),
        "noisy": plan_run(3, 2, get_fault("pump_leakage"), 0, {}, NoiseMode.independent),
    }
    return {name: (plan, run_inputs(plan), simulate_run(plan, solver)) for name, plan in cases.items()}


def run_fmu(fmu, plan, inputs, **options):
    s = Slave(fmu).start(model_parameters(plan))
    try:
        return master(s, inputs, **options)
    finally:
        s.free()


# -- the file ------------------------------------------------------------------------------------


def test_fmpy_finds_no_problem_and_the_library_exports_only_the_fmi2_functions(fmu):
    assert validate_fmu(str(fmu.path)) == []
    library = fmu.unzipped / "binaries" / "linux64" / "fuelsim_circuit.so"
    listed = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True, check=True)
    assert {line.split()[-1] for line in listed.stdout.splitlines()} == FMI2_CS_FUNCTIONS


def test_the_library_needs_no_newer_glibc_than_the_documented_2_29(fmu):
    library = fmu.unzipped / "binaries" / "linux64" / "fuelsim_circuit.so"
    table = subprocess.run(["objdump", "-T", str(library)], capture_output=True, text=True, check=True).stdout
    versions = {tuple(int(n) for n in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", table)}
    assert versions and max(versions) <= (2, 29)  # README and docs/model.md section 12 say 2.29


def test_the_model_description_comes_from_the_declaration(fmu):
    md, cs = fmu.md, fmu.md.coSimulation
    assert md.guid == fmu.built.guid and md.fmiVersion == "2.0"
    assert cs.canHandleVariableCommunicationStepSize and cs.canInterpolateInputs
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["motor_speed", "throttle"]
    assert by_name["motor_speed"].unit == "rad/s" and by_name["throttle"].unit == "1"
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [v.name for v in outputs] == list(SIGNAL_NAMES)
    assert [v.unit for v in outputs] == list(REFERENCE.signal_units)
    locals_ = [v.name for v in md.modelVariables if v.causality == "local"]
    assert locals_ == [*REFERENCE.names("state"), *REFERENCE.names("algebraic"), "newton_residual"]
    parameters = [v for v in md.modelVariables if v.causality == "parameter"]
    assert [v.name for v in parameters] == list(REFERENCE.parameter_names)
    assert all(v.unit and v.min is not None and v.max is not None and v.description for v in parameters)
    tunable = {v.name for v in parameters if v.variability == "tunable"}
    assert tunable == set(tunable_parameters(REFERENCE))
    assert {"pump_eta_vol", "injector_area", "chamber_pressure", "fmu_area_max", "boost_pressure"} <= tunable
    assert {"tank_area", "tank_level_initial", "liquid_density"}.isdisjoint(tunable)
    depends = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert depends["RPM_Motor"] == ["motor_speed"] and depends["Signal_Throttle"] == ["throttle"]
    assert depends["p_Pump"] == ["motor_speed", "throttle"]
    assert [u.variable.name for u in md.initialUnknowns] == list(SIGNAL_NAMES)
    with zipfile.ZipFile(fmu.path) as archive:
        assert "sources/fuelsim_circuit.c" in archive.namelist()


def test_a_fault_sets_its_start_values_and_faults_outside_the_parameters_are_refused():
    xml = model_description(REFERENCE, get_fault("fmu_orifice"))
    assert 'name="fmu_area_max"' in xml and 'start="5e-05"' in xml
    leak = model_description(REFERENCE, get_fault("pump_leakage"))
    assert 'start="0.8"' in leak.split('name="pump_eta_vol"')[1].split("</ScalarVariable>")[0]
    runner = CliRunner()
    for fault in ("white_noise", "sensor_drop_p_fmu"):
        result = runner.invoke(app, ["fmu", "--out", "never.fmu", "--fault", fault])
        assert result.exit_code == 2 and result.output.count("\n") == 1 and "error:" in result.output


def test_the_command_writes_the_fmu_and_refuses_to_overwrite_it(fmu, tmp_path):
    out = tmp_path / "healthy.fmu"
    result = CliRunner().invoke(app, ["fmu", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and fmu.built.guid in result.output  # the same model: the same GUID
    with zipfile.ZipFile(out) as archive:
        assert not any(name.startswith("sources/") for name in archive.namelist())
    before = out.read_bytes()
    again = CliRunner().invoke(app, ["fmu", "--out", str(out)])
    assert again.exit_code == 2 and "exists; pass --overwrite" in again.output and again.output.count("\n") == 1
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["healthy.fmu"]
    wrong = CliRunner().invoke(app, ["fmu", "--out", str(tmp_path / "healthy.zip")])
    assert wrong.exit_code == 2 and "ends in .fmu" in wrong.output and not (tmp_path / "healthy.zip").exists()


def test_fmpy_compile_rebuilds_the_binary_from_the_sources(fmu, tmp_path, runs):
    folder = tmp_path / "rebuilt"
    shutil.copytree(fmu.unzipped, folder)
    library = folder / "binaries" / "linux64" / "fuelsim_circuit.so"
    library.unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "build")
    listed = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True, check=True)
    assert {line.split()[-1] for line in listed.stdout.splitlines()} == FMI2_CS_FUNCTIONS
    plan, inputs, reference = runs["noisy"]
    s = Slave(fmu, unzipped=folder).start(model_parameters(plan))
    try:
        assert relative(master(s, inputs, stop=2001), reference[:2001]) <= 1e-12
    finally:
        s.free()


# -- the numbers ---------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["healthy", "noisy"])
def test_a_master_fed_the_runs_inputs_gives_the_trapezoid_back_ends_samples(fmu, runs, case):
    plan, inputs, reference = runs[case]
    assert relative(run_fmu(fmu, plan, inputs), reference) <= 1e-12


def test_fmpy_simulate_fmu_agrees_with_fuelsim_run_no_noise_on_the_plateaus(fmu, runs):
    plan, inputs, reference = runs["healthy"]
    signals = np.zeros(N_SAMPLES, dtype=[("time", float), ("motor_speed", float), ("throttle", float)])
    signals["time"], signals["motor_speed"], signals["throttle"] = time_grid_s(), inputs.speed_rad_s, inputs.throttle
    result = simulate_fmu(
        str(fmu.unzipped),  # an extracted FMU: FMPy leaves no folder behind, even when it raises
        start_values=model_parameters(plan),
        input=signals,
        output=list(SIGNAL_NAMES),
        stop_time=25.0,
        output_interval=SAMPLE_TIME_S,
    )
    for t in (10.0, 16.0, 25.0):
        row = int(np.flatnonzero(np.isclose(result["time"], t))[0])
        y = np.array([result[name][row] for name in SIGNAL_NAMES])
        assert relative(y, reference[int(round(t / SAMPLE_TIME_S))]) <= 1e-6, t


def test_two_instances_in_two_threads_give_the_single_runs(fmu, runs):
    results = {}

    def work(case):
        plan, inputs, _ = runs[case]
        results[case] = run_fmu(fmu, plan, inputs)

    threads = [threading.Thread(target=work, args=(case,)) for case in ("healthy", "noisy")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for case in ("healthy", "noisy"):
        assert np.array_equal(results[case], run_fmu(fmu, *runs[case][:2]))


def test_a_saved_and_a_serialised_state_reproduce_the_rest_of_the_run(fmu, runs):
    plan, inputs, reference = runs["noisy"]
    k = 2400  # saved just after the step to 12 s: the sample there is still to be solved
    s = Slave(fmu).start(model_parameters(plan))
    try:
        first, state = master(s, inputs, stop=k + 1, save_at=k)
        rest = master(s, inputs, start=k)
        serialised = s.slave.serializeFMUstate(state)
        s.slave.setFMUstate(state)
        again = master(s, inputs, start=k)
        s.slave.freeFMUstate(state)
    finally:
        s.free()
    assert np.array_equal(again, rest) and np.array_equal(np.vstack([first[:-1], rest]), reference)
    fresh = Slave(fmu, name="restored")
    try:
        restored = fresh.slave.deSerializeFMUstate(serialised)
        fresh.slave.setFMUstate(restored)
        assert np.array_equal(master(fresh, inputs, start=k), rest)
        fresh.slave.freeFMUstate(restored)
    finally:
        fresh.free()


def test_the_fmu_orifice_fault_switched_on_at_18_s(fmu, runs):
    plan, inputs, healthy = runs["healthy"]
    faulty_value = get_fault("fmu_orifice").parameters["fmu_area_max"]
    y = run_fmu(fmu, plan, inputs, events={FAULT_SAMPLE: {"fmu_area_max": faulty_value}})
    assert np.array_equal(y[:FAULT_SAMPLE], healthy[:FAULT_SAMPLE])
    solver = get_solver(TrapezoidOptions())
    onset = plan_run(0, 0, get_fault("fmu_orifice"), 0, {}, NoiseMode.off, profile=Profile(onset_s=FAULT_TIME_S))
    assert relative(y, simulate_run(onset, solver)) <= 1e-12  # fuelsim's fault with onset 18 s
    from_start = simulate_run(plan_run(0, 0, get_fault("fmu_orifice"), 0, {}, NoiseMode.off), solver)
    assert relative(y[5000], from_start[5000]) <= 1e-4  # the plateau at 25 s
    assert relative(y[FAULT_SAMPLE - 1], from_start[FAULT_SAMPLE - 1]) > 1e-2  # and it was healthy before


# -- what it refuses -----------------------------------------------------------------------------


def test_a_fixed_parameter_after_initialisation_and_out_of_range_values_are_fmi2_errors(fmu):
    s = Slave(fmu)
    try:
        with pytest.raises(FMICallException, match="status 3"):
            s.set({"fmu_area_max": 1.0})  # its range is [1e-07, 0.001] m^2, even before initialisation
        s.start()
        for values in ({"tank_area": 2.0}, {"fmu_area_max": -1.0}, {"throttle": 1.5}, {"motor_speed": float("nan")}):
            with pytest.raises(FMICallException, match="status 3"):
                s.set(values)
        with pytest.raises(FMICallException, match="status 3"):
            s.set({"throttle": 0.5, "tank_area": 2.0})  # all or nothing: the throttle stays
        assert s.slave.getReal([fmu.vr["throttle"], fmu.vr["tank_area"]]) == [0.2, 1.0]
        s.set({"fmu_area_max": 5e-5, "throttle": 0.3})  # a tunable parameter and an input in range
        status, y = s.raw_outputs()
        assert status == 0 and np.isfinite(y).all()
    finally:
        s.free()
    errors = s.errors()
    assert len(errors) == 6
    assert "parameter fmu_area_max = 1 is not finite or out of its range [1e-07, 0.001]" in errors[0]
    assert (
        errors[1] == errors[5] == ("parameter tank_area is fixed: set it before fmi2ExitInitializationMode (t = 0 s)")
    )
    assert "fmu_area_max = -1 is not" in errors[2] and "input throttle = 1.5 is not" in errors[3]
    assert "input motor_speed = nan is not finite" in errors[4]


def test_a_sample_newton_cannot_solve_is_an_fmi2_error_and_never_a_nan(fmu):
    s = Slave(fmu).start(u0=(628.32, 0.3))
    try:
        for k in range(10):
            s.slave.getReal(s.outputs)
            s.slave.doStep(k * SAMPLE_TIME_S, SAMPLE_TIME_S)
        status, good = s.raw_outputs()
        saved = s.slave.getFMUstate()
        s.set({"motor_speed": 1e7})  # finite, and far beyond any speed the network is solved at
        status, y = s.raw_outputs()
        assert status == 3 and np.array_equal(y, good)  # the last good sample: no NaN
        with pytest.raises(FMICallException, match="status 3"):
            s.slave.doStep(10 * SAMPLE_TIME_S, SAMPLE_TIME_S)
        s.slave.setFMUstate(saved)  # the way back
        s.slave.doStep(10 * SAMPLE_TIME_S, SAMPLE_TIME_S)
        assert np.isfinite(s.slave.getReal(s.outputs)).all()
        s.slave.freeFMUstate(saved)
    finally:
        s.free()
    assert "Newton did not converge at t = 0.05 s" in s.errors()[0]


def test_another_guid_is_refused(fmu):
    with pytest.raises(Exception, match="Failed to instantiate"):
        Slave(fmu, guid="{00000000-0000-0000-0000-000000000000}")


def test_longer_communication_steps_take_5_ms_sub_steps_along_the_input_lines(fmu, runs):
    plan, inputs, reference = runs["healthy"]
    every = 20  # 0.1 s steps: twenty sub-steps each, the inputs a straight line between the master's points
    u = np.column_stack([inputs.speed_rad_s, inputs.throttle])[::every]
    s = Slave(fmu).start(model_parameters(plan))
    y = []
    try:
        for j in range(len(u)):
            s.slave.setReal(s.inputs, list(u[j]))
            if j + 1 < len(u):
                s.slave.setRealInputDerivatives(s.inputs, [1, 1], list((u[j + 1] - u[j]) / (every * SAMPLE_TIME_S)))
            y.append(s.slave.getReal(s.outputs))
            if j + 1 < len(u):
                s.slave.doStep(j * every * SAMPLE_TIME_S, every * SAMPLE_TIME_S)
    finally:
        s.free()
    assert relative(np.array(y), reference[::every]) <= 1e-9  # 6e-11: the tank volume over the ramp's kink
