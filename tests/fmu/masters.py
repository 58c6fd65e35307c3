"""FMI masters for the FMU's tests and bench/fmu_masters.py: FMPy driving Co-Simulation and Model
Exchange, libcosim (libcosimpy) driving Co-Simulation, and the operating points, input histories and
checks they share (docs/model.md#fmu). The tests import the `fmu` fixture (`fmu_fixture`)
from here: a conftest.py in this folder would shadow the root conftest module that tests import."""

from __future__ import annotations

import math
from ctypes import c_double, c_uint
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)
from fmpy.simulation import Input
from fmpy.sundials import CVodeSolver

from fuelsim.faults.kinds import KINDS
from fuelsim.fmu.build import build_fmu
from fuelsim.fmu.description import input_ranges
from fuelsim.model.circuit import MASS_FLOW_SCALE_KG_S, REFERENCE, SIGNAL_NAMES
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S, InputTrajectory, time_grid_s
from fuelsim.model.parameters import DEFAULTS
from fuelsim.model.randomisation import NORMALS_PER_RUN, REFERENCE_DRAWS, draw_values

COMMON = (
    "GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance SetupExperiment EnterInitializationMode "
    "ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean GetString SetReal SetInteger SetBoolean "
    "SetString GetFMUstate SetFMUstate FreeFMUstate SerializedFMUstateSize SerializeFMUstate DeSerializeFMUstate "
    "GetDirectionalDerivative"
)
CS_ONLY = (
    "SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep GetStatus GetRealStatus GetIntegerStatus "
    "GetBooleanStatus GetStringStatus"
)
ME_ONLY = (
    "EnterEventMode NewDiscreteStates EnterContinuousTimeMode CompletedIntegratorStep SetTime SetContinuousStates "
    "GetDerivatives GetEventIndicators GetContinuousStates GetNominalsOfContinuousStates"
)
# The functions of FMI 2.0 Model Exchange and Co-Simulation: what the library exports, and nothing else.
FMI2_FUNCTIONS = {f"fmi2{name}" for name in f"{COMMON} {CS_ONLY} {ME_ONLY}".split()}

SPEED_RANGE = input_ranges(REFERENCE)["motor_speed"]
LOCALS = (*REFERENCE.names("state"), *REFERENCE.names("algebraic"))
RAMP_RATE_RAD_S2 = 500.0  # the reference's start-up ramp
RAMP_START_S = 5.0
HOLD_S = 10.0
HOLD_SAMPLES = int(round(HOLD_S / SAMPLE_TIME_S))
# the parameter faults of section 8.4 an FMU carries (the motor noise and speed droop act on the input)
PARAMETER_KINDS = tuple(
    k for k in KINDS if k.target == "parameter" and all(n in REFERENCE.parameter_names for n in k.parameters)
)


def open_fmu(path) -> SimpleNamespace:
    """An FMU file, extracted beside it, with its model description and value references."""
    md = read_model_description(path)
    unzipped = extract(path, unzipdir=path.parent / "unzipped")
    return SimpleNamespace(
        path=path, unzipped=unzipped, md=md, vr={v.name: v.valueReference for v in md.modelVariables}
    )


_BUILT: dict[str, SimpleNamespace] = {}


@pytest.fixture(scope="session", name="fmu")
def fmu_fixture(tmp_path_factory):
    """`fmu`: the healthy FMU with its sources, built once per session (each module that imports the
    fixture has a definition of its own, so the one built is kept here), and extracted."""
    if "healthy" not in _BUILT:
        built = build_fmu(tmp_path_factory.mktemp("fmu") / "circuit.fmu", with_sources=True)
        _BUILT["healthy"] = open_fmu(built.path)
        _BUILT["healthy"].built = built
    return _BUILT["healthy"]


def relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - b) / np.maximum(np.abs(b), 1e-300)))


class Slave:
    """One Co-Simulation instance through FMPy, with its log messages kept (status, text)."""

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
        self.locals = [fmu.vr[n] for n in LOCALS]

    def start(self, parameters=None, u0=(0.0, 0.2), t0=0.0):
        self.slave.setupExperiment(startTime=t0)
        if parameters:
            self.set(parameters)
        self.slave.enterInitializationMode()
        self.slave.setReal(self.inputs, list(u0))
        self.slave.exitInitializationMode()
        return self

    def set(self, values):
        self.slave.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def raw(self, names):
        """(status, values) of fmi2GetReal on `names`, without FMPy's exception on an error."""
        refs = [self.vr[n] for n in names]
        values = (c_double * len(refs))()
        status = self.slave.dll.fmi2GetReal(self.slave.component, (c_uint * len(refs))(*refs), len(refs), values)
        return status, np.array(values)

    def raw_outputs(self):
        return self.raw(SIGNAL_NAMES)

    def free(self):
        self.slave.freeInstance()

    def errors(self):
        return [text for status, text in self.messages if status == 3]


def model_parameters(plan) -> dict[str, float]:
    return {k: v for k, v in plan.parameters.items() if k in REFERENCE.parameter_names}


def master(s: Slave, inputs, start=0, stop=None, events=None, save_at=None):
    """Drive the FMU on the 5 ms grid with the run's per-interval inputs (value just after each
    sample and slope over the interval, as the back-end takes them); the outputs of each sample,
    read after the inputs and `events` (sample -> parameter values) are set there. With `save_at`,
    the FMU state just after the step that ends at that sample (its sample still to be solved)."""
    stop = len(inputs.speed_rad_s) if stop is None else stop
    u = np.column_stack([inputs.speed_rad_s, inputs.throttle])
    slopes = np.column_stack([inputs.speed_slope_rad_s2, inputs.throttle_slope_1_s])
    y, saved = np.full((stop - start, len(s.outputs)), np.nan), None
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


def run_fmu(fmu, plan, inputs, **options):
    s = Slave(fmu).start(model_parameters(plan))
    try:
        return master(s, inputs, **options)
    finally:
        s.free()


# -- operating points and input histories --------------------------------------------------------


@dataclass(frozen=True)
class OperatingPoint:
    """Inputs and model parameters inside the ranges: the per-run draws and one parameter fault kind."""

    speed_rad_s: float
    throttle: float
    parameters: dict[str, float]
    kind: str
    magnitude: float

    @property
    def p(self) -> np.ndarray:
        return np.array([self.parameters[n] for n in REFERENCE.parameter_names])


def random_point(rng: np.random.Generator) -> OperatingPoint:
    """Speed over the FMU's input range, throttle over [0, 1], the per-run draws of section 8.1 and a
    fault kind of section 8.4 at a magnitude drawn over its range."""
    values = {n: DEFAULTS[n] for n in REFERENCE.parameter_names}
    values.update(draw_values(REFERENCE_DRAWS, rng.standard_normal(NORMALS_PER_RUN)))
    kind = PARAMETER_KINDS[int(rng.integers(len(PARAMETER_KINDS)))]
    magnitude = float(rng.uniform(kind.lower, kind.upper))
    for name in kind.parameters:
        values[name] = float(kind.law.apply(values[name], magnitude))
    return OperatingPoint(float(rng.uniform(*SPEED_RANGE)), float(rng.uniform(0.0, 1.0)), values, kind.key, magnitude)


def ramp_inputs(speed_rad_s: float, throttle: float, n_samples: int = N_SAMPLES) -> tuple[InputTrajectory, int]:
    """A run from the reference at rest (speed 0, throttle 0.2) to the point by a ramp from 5 s at the
    reference's 500 rad/s^2 (the throttle along), then held; and the sample where it arrives."""
    reach = RAMP_START_S + max(abs(speed_rad_s) / RAMP_RATE_RAD_S2, SAMPLE_TIME_S)
    arrive = int(math.ceil(reach / SAMPLE_TIME_S - 1e-9))
    t = time_grid_s(n_samples)
    times = [0.0, RAMP_START_S, arrive * SAMPLE_TIME_S]
    speed, theta = np.interp(t, times, [0.0, 0.0, speed_rad_s]), np.interp(t, times, [0.2, 0.2, throttle])

    def secants(values):
        return np.append(np.diff(values) / SAMPLE_TIME_S, 0.0)

    return InputTrajectory(speed, secants(speed), theta, secants(theta)), arrive


def hot_start(fmu, solver, point: OperatingPoint) -> tuple[bool, float, str]:
    """(initialised, relative difference, message): the FMU started at `point` and held for 10 s,
    against a fuelsim run that reached the point by a ramp. The tank's memory is allowed for: the FMU
    starts with the run's tank volume at its arrival (the initial level set to it)."""
    inputs, arrive = ramp_inputs(point.speed_rad_s, point.throttle)
    run = solver.simulate(point.p, inputs)
    parameters = dict(point.parameters)
    parameters["tank_level_initial"] = float(run.state[arrive, 0]) / parameters["tank_area"]
    s = Slave(fmu)
    try:
        s.start(parameters, (point.speed_rad_s, point.throttle), t0=arrive * SAMPLE_TIME_S)
        for k in range(HOLD_SAMPLES):
            s.slave.doStep((arrive + k) * SAMPLE_TIME_S, SAMPLE_TIME_S)
        y = np.array(s.slave.getReal(s.outputs))
    except Exception as exc:  # an FMPy exception on an fmi2Error: the log says why
        return False, math.inf, f"{exc}: {s.errors()}"
    finally:
        s.free()
    return True, relative(y, run.signals[arrive + HOLD_SAMPLES]), ""


_FLOWS = {}


def mass_balance(x, z, u, p) -> np.ndarray:
    """Per sample (rows), the larger mass imbalance of node P (pump = bypass + PRV + the chain) and of
    the chain's end (check valve = the chain) over the pump flow, from the branch flows at the
    sample's state and unknowns. The chain's orifices pass the one chain flow by construction
    (docs/model.md#equations)."""
    n = len(x)
    if n not in _FLOWS:
        _FLOWS[n] = REFERENCE.mass_flows.map(n)
    names = [b.name for b in REFERENCE.branches]
    m = np.asarray(_FLOWS[n](np.atleast_2d(x).T, np.atleast_2d(z).T, np.atleast_2d(u).T, np.atleast_2d(p).T))
    flow = dict(zip(names, m, strict=True))
    chain = np.asarray(z)[:, REFERENCE.index("algebraic", "chain_mass_flow")] * MASS_FLOW_SCALE_KG_S
    nodes = np.vstack([flow["pump"] - flow["bypass"] - flow["prv"] - chain, flow["check_valve"] - chain])
    return np.max(np.abs(nodes), axis=0) / np.abs(flow["pump"])


@dataclass(frozen=True)
class StepSequence:
    """A hot start at a point, then jumps of the speed and the throttle (any size within range, at
    communication points) each held for `hold` communication steps of `step_s`."""

    point: OperatingPoint
    jumps: tuple[tuple[float, float], ...]
    hold: int
    step_s: float


def random_sequence(rng: np.random.Generator, jumps: int = 4) -> StepSequence:
    point = random_point(rng)
    step_s = float(rng.choice([SAMPLE_TIME_S, 0.02, 0.1]))
    targets = tuple((float(rng.uniform(*SPEED_RANGE)), float(rng.uniform(0.0, 1.0))) for _ in range(jumps))
    return StepSequence(point, targets, max(1, int(round(0.25 / step_s))), step_s)


def fmpy_sequence(fmu, sequence: StepSequence) -> tuple[str, np.ndarray, np.ndarray]:
    """Run a step sequence through FMPy: (error or "", the samples' locals and inputs per communication
    point, their mass balance)."""
    s = Slave(fmu)
    rows, t, message = [], 0.0, ""
    point = sequence.point
    try:
        s.start(point.parameters, (point.speed_rad_s, point.throttle))
        for target in ((point.speed_rad_s, point.throttle), *sequence.jumps):
            s.slave.setReal(s.inputs, list(target))
            for _ in range(sequence.hold):
                rows.append([*s.slave.getReal(s.locals), *target])
                s.slave.doStep(t, sequence.step_s)
                t += sequence.step_s
        rows.append([*s.slave.getReal(s.locals), *target])
    except Exception as exc:  # an FMPy exception on an fmi2Error: the log says why
        message = f"{exc}: {s.errors()}"
    finally:
        s.free()
    if not rows:
        return message, np.zeros((0, len(LOCALS) + 2)), np.zeros(0)
    samples = np.array(rows)
    nx = len(REFERENCE.names("state"))
    x, z, u = samples[:, :nx], samples[:, nx : len(LOCALS)], samples[:, len(LOCALS) :]
    return message, samples, mass_balance(x, z, u, np.repeat(point.p[None, :], len(samples), axis=0))


# -- libcosim (DNV's co-simulation library through libcosimpy) --------------------------------------

NANOSECONDS = 1_000_000_000


def libcosim_available() -> str:
    """ "" when libcosimpy loads (its native library included), else why not."""
    try:
        from libcosimpy.CosimExecution import CosimExecution

        CosimExecution.from_step_size(step_size=int(SAMPLE_TIME_S * NANOSECONDS))
    except Exception as exc:  # ImportError, or an OSError from its native library
        return f"libcosimpy cannot load here ({type(exc).__name__}: {exc}); it is an optional dev extra"
    return ""


def libcosim_run(path, start: dict[str, float], changes: dict[int, dict[str, float]], n_steps: int, names):
    """Run the FMU at `path` in libcosim with 5 ms steps: `start` as the initial values, `changes`
    (step index -> values) set before that step, `names` observed after every step. (values per
    step, whether every step succeeded)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.FATAL)  # the FMI Library's own "Start attribute" log for time (section 12)
    execution = CosimExecution.from_step_size(step_size=int(SAMPLE_TIME_S * NANOSECONDS))
    slave = CosimLocalSlave(fmu_path=str(path), instance_name="pump")
    index = execution.add_local_slave(local_slave=slave)
    vr = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    manipulator, observer = CosimManipulator.create_override(), CosimObserver.create_last_value()
    execution.add_manipulator(manipulator=manipulator)
    execution.add_observer(observer=observer)
    for name, value in start.items():
        execution.real_initial_value(index, vr[name], float(value))
    refs, rows, ok = [vr[n] for n in names], [], True
    for k in range(n_steps):
        if k in changes:
            manipulator.slave_real_values(index, [vr[n] for n in changes[k]], [float(v) for v in changes[k].values()])
        ok = execution.step() and ok
        rows.append(observer.last_real_values(index, refs))
    return np.array(rows), ok


def fmpy_like_libcosim(fmu, start: dict[str, float], changes: dict[int, dict[str, float]], n_steps: int, names):
    """The same history through FMPy, called as libcosim calls the FMU: the initial values in
    initialisation mode, the changes before a step, the values read after it (inputs held)."""
    s = Slave(fmu)
    refs, rows = [fmu.vr[n] for n in names], []
    try:
        s.slave.setupExperiment(startTime=0.0)
        s.slave.enterInitializationMode()
        s.set(start)
        s.slave.exitInitializationMode()
        for k in range(n_steps):
            if k in changes:
                s.set(changes[k])
            s.slave.doStep(k * SAMPLE_TIME_S, SAMPLE_TIME_S)
            rows.append(s.slave.getReal(refs))
    finally:
        s.free()
    return np.array(rows)


# -- Model Exchange ----------------------------------------------------------------------------------


def model_exchange_run(
    fmu, parameters: dict[str, float], inputs: InputTrajectory, rtol: float = 1e-8, outputs=SIGNAL_NAMES, extra=None
):
    """The Model Exchange FMU integrated by FMPy's CVode, the inputs interpolated at every right-hand
    side call (FMPy's simulate_fmu sets them at communication points only, so CVode's steps beyond a
    point see them held), sampled on the 5 ms grid; `extra`: further inputs (name -> per sample)."""
    md, vr, extra = fmu.md, fmu.vr, extra or {}
    n = len(inputs.speed_rad_s)
    signals = np.zeros(
        n, dtype=[("time", float), ("motor_speed", float), ("throttle", float)] + [(k, float) for k in extra]
    )
    signals["time"], signals["motor_speed"], signals["throttle"] = time_grid_s(n), inputs.speed_rad_s, inputs.throttle
    for name, values in extra.items():
        signals[name] = values
    model = FMU2Model(
        guid=md.guid, unzipDirectory=fmu.unzipped, modelIdentifier=md.modelExchange.modelIdentifier, instanceName="me"
    )
    model.instantiate()
    try:
        model.setupExperiment(startTime=0.0)
        model.enterInitializationMode()
        model.setReal([vr[k] for k in parameters], list(parameters.values()))
        given = Input(model, md, signals)
        given.apply(0.0)
        model.exitInitializationMode()
        model.newDiscreteStates()
        model.enterContinuousTimeMode()

        def set_time(t):
            model.setTime(t)
            given.apply(t)

        solver = CVodeSolver(
            nx=md.numberOfContinuousStates,
            nz=md.numberOfEventIndicators,
            get_x=model.getContinuousStates,
            set_x=model.setContinuousStates,
            get_dx=model.getDerivatives,
            get_z=model.getEventIndicators,
            get_nominals=model.getNominalsOfContinuousStates,
            set_time=set_time,
            input=given,
            startTime=0.0,
            maxStep=0.1,
            relativeTolerance=rtol,
            maxNumSteps=100000,
        )
        outputs = [vr[name] for name in outputs]
        y = [model.getReal(outputs)]
        for k in range(1, n):
            _, _, reached = solver.step((k - 1) * SAMPLE_TIME_S, k * SAMPLE_TIME_S)
            set_time(reached)
            model.completedIntegratorStep()
            y.append(model.getReal(outputs))
        model.terminate()
    finally:
        model.freeInstance()
    return np.array(y)
