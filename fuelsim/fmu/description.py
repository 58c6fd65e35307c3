"""The FMU's variables and its modelDescription.xml, written from the model declaration (docs/model.md#fmu).

Every name, unit, description and order comes from the frozen `Model` and the parameter registry;
nothing here restates them. Value references are the variables' positions in `variables()`: time,
the inputs, the logged signals and `outputs_valid` (outputs), the state, its derivative, the
algebraic unknowns and the Newton residual (locals), then every model parameter in the order of p.
The parameters drawn per run and those any fault changes (the catalogue's presets and the fault
kinds) are tunable, so that a master can switch a fault on mid-run; the rest are fixed once the FMU
is initialised. One XML serves both interfaces, Co-Simulation and Model Exchange (the tank volume
the continuous state). With the optional physics parts (docs/model.md#optional-physics) their
states, signals and parameters join, and the fuel temperature, a parameter of the model, is an
input of the FMU at its place in p (`PARAMETER_INPUTS`): set at any time, held over a step.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fuelsim import __version__
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import FAULTS, Fault
from fuelsim.faults.kinds import KINDS
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import DURATION_S, REFERENCE_THROTTLE, SAMPLE_TIME_S
from fuelsim.model.parameters import BY_NAME, DEFAULTS, PHYSICS_PARTS
from fuelsim.model.randomisation import NORMALS_PER_RUN, REFERENCE_DRAWS
from fuelsim.solver.step import RESIDUAL_LIMIT

MODEL_IDENTIFIER = "fuelsim_circuit"
GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
RESIDUAL_NAME = "newton_residual"
VALID_NAME = "outputs_valid"
# The motor speed input's range: the registry's motor_speed_max range with this much either side for
# the motor noise on top (15 standard deviations at the registry's largest noise power).
SPEED_MARGIN_RAD_S = 500.0

# Model parameters that the FMU takes as inputs (causality input, at their place among the parameters):
# the fuel temperature of the temperature part, which a mission varies during a run.
PARAMETER_INPUTS = ("fuel_temperature",)
# What the speed input is with the drive on: the PI loop's command (docs/model.md#electric-drive).
SPEED_COMMAND = "speed command of the drive's PI speed loop, noise included (docs/model.md#electric-drive)"

# SI base-unit exponents and factor of every unit the FMU uses (FMI 2.0 UnitDefinitions: value in SI
# = factor x value). A unit missing here is an error of `unit_definitions`, so a new one is noticed.
_BASE_UNITS: Mapping[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "s": ({"s": 1}, 1.0),
    "m": ({"m": 1}, 1.0),
    "m^2": ({"m": 2}, 1.0),
    "m^3": ({"m": 3}, 1.0),
    "m/s^2": ({"m": 1, "s": -2}, 1.0),
    "m^2/s": ({"m": 2, "s": -1}, 1.0),
    "m^3/s": ({"m": 3, "s": -1}, 1.0),
    "m^3/rev": ({"m": 3, "rad": -1}, 1.0 / (2.0 * math.pi)),
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "rad/s^2": ({"rad": 1, "s": -2}, 1.0),
    "kg/m^3": ({"kg": 1, "m": -3}, 1.0),
    "g/s": ({"kg": 1, "s": -1}, 1e-3),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "bar": ({"kg": 1, "m": -1, "s": -2}, 1e5),
    # the optional physics parts' (docs/model.md#optional-physics)
    "K": ({"K": 1}, 1.0),
    "1/K": ({"K": -1}, 1.0),
    "A": ({"A": 1}, 1.0),
    "A/s": ({"A": 1, "s": -1}, 1.0),
    "A/rad": ({"A": 1, "rad": -1}, 1.0),
    "A*s/rad": ({"A": 1, "s": 1, "rad": -1}, 1.0),
    "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0),
    "ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0),
    "N*m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "N*m/A": ({"kg": 1, "m": 2, "s": -2, "A": -1}, 1.0),
    "N*m*s/rad": ({"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0),
    "kg*m^2": ({"kg": 1, "m": 2}, 1.0),
    "kg/(m^3*K)": ({"kg": 1, "m": -3, "K": -1}, 1.0),
}


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the FMU (all are Real); its value reference is its position."""

    name: str
    causality: str  # independent, input, output, local, parameter
    variability: str  # continuous, fixed, tunable
    unit: str | None
    description: str
    start: float | None = None
    lower: float | None = None
    upper: float | None = None
    derivative_of: str | None = None  # a state derivative: the name of its state

    @property
    def initial(self) -> str | None:
        return {"output": "calculated", "local": "calculated", "parameter": "exact"}.get(self.causality)


def parameter_inputs(model: Model) -> tuple[str, ...]:
    """The model parameters the FMU of `model` takes as inputs (`PARAMETER_INPUTS` that are in p)."""
    return tuple(n for n in model.parameter_names if n in PARAMETER_INPUTS)


def knowns(model: Model) -> tuple[str, ...]:
    """What an output depends on at a sample: the inputs, the parameters taken as inputs, the states."""
    return (*model.names("input"), *parameter_inputs(model), *model.names("state"))


def physics_parts(model: Model) -> tuple[str, ...]:
    """The optional physics parts on in `model` (docs/model.md#optional-physics): those whose parameters are in p."""
    return tuple(part for part in PHYSICS_PARTS if any(BY_NAME[n].part == part for n in model.parameter_names))


def _with_parts(model: Model) -> str:
    parts = physics_parts(model)
    return f" with the physics {', '.join(parts)} (docs/model.md#optional-physics)" if parts else ""


def _states(model: Model) -> str:
    names = model.names("state")
    return "the tank volume as the state" if names == ("tank_volume",) else f"the states {', '.join(names)}"


def _derivative_unit(unit: str) -> str:
    return "rad/s^2" if unit == "rad/s" else f"{unit}/s"


def _section(text: str, section: str) -> str:
    return f"{text} (docs/model.md section {section})" if section else text


def tunable_parameters(model: Model) -> tuple[str, ...]:
    """The model parameters a master may change during a simulation: the per-run draws and every
    parameter a catalogue fault or a fault kind changes, in the order of p."""
    names = {d.parameter for d in REFERENCE_DRAWS}
    for fault in FAULTS:
        names |= set(fault.parameters) | {d.parameter for d in fault.draws}
    for kind in KINDS:
        if kind.target == "parameter":
            names |= set(kind.parameters)
    return tuple(n for n in model.parameter_names if n in names)


def start_values(model: Model, fault: Fault) -> dict[str, float]:
    """The parameters' start values for an FMU of `fault`: the registry's defaults with the fault's
    values, and the centre of a fault's draw (pump leakage: eta_vol 0.80). ParameterError for a fault
    that does not act through the model's parameters (the motor noise, a dropped sensor)."""
    if fault.dropped_signal is not None:
        raise ParameterError(
            f"fault {fault.name} drops the logged {fault.dropped_signal} after the simulation; an FMU carries "
            "the circuit's parameter faults only (zero that output in the master instead)"
        )
    outside = [name for name in fault.parameters if name not in model.parameter_names]
    if outside:
        raise ParameterError(
            f"fault {fault.name} changes {', '.join(outside)}, which shapes the motor speed input; an FMU takes "
            "motor_speed as an input, so the master makes that fault"
        )
    values = {name: DEFAULTS[name] for name in model.parameter_names}
    values.update(fault.parameters)
    values.update({d.parameter: d.value(np.zeros(NORMALS_PER_RUN)) for d in fault.draws})
    return values


def input_ranges(model: Model) -> dict[str, tuple[float, float]]:
    """Each input's (min, max): the throttle profile's [0, 1], and the speed's registry range widened
    by `SPEED_MARGIN_RAD_S` for the noise (docs/model.md#fmu)."""
    top = BY_NAME["motor_speed_max"]
    ranges = {"motor_speed": (top.lower - SPEED_MARGIN_RAD_S, top.upper + SPEED_MARGIN_RAD_S), "throttle": (0.0, 1.0)}
    return {name: ranges[name] for name in model.names("input")}


def reference_rest(model: Model) -> tuple[list[float], list[float]]:
    """(u, p) of the reference at rest: the inputs at t = 0 (speed 0, throttle 0.2) and the registry's
    defaults. The FMU starts its continuation here (docs/model.md#initial-condition, #fmu)."""
    u = {"motor_speed": 0.0, "throttle": REFERENCE_THROTTLE.values[0]}
    return [u[name] for name in model.names("input")], [DEFAULTS[name] for name in model.parameter_names]


def variables(model: Model, fault: Fault) -> tuple[Variable, ...]:
    """The FMU's variables in value-reference order (see the module's docstring)."""
    starts, tunable = start_values(model, fault), set(tunable_parameters(model))
    input_start = dict(zip(model.names("input"), reference_rest(model)[0], strict=True))
    input_range, taken = input_ranges(model), parameter_inputs(model)
    drive = "shaft_speed" in model.names("state")
    out = [Variable("time", "independent", "continuous", "s", "simulation time")]
    for d in model.declared["input"]:
        lower, upper = input_range[d.name]
        description = SPEED_COMMAND if drive and d.name == "motor_speed" else _section(d.description, d.section)
        out.append(Variable(d.name, "input", "continuous", d.unit, description, input_start[d.name], lower, upper))
    for d in model.declared["output"]:
        out.append(Variable(d.name, "output", "continuous", d.unit, _section(d.description, d.section)))
    out.append(
        Variable(
            VALID_NAME,
            "output",
            "continuous",
            "1",
            "1 while the outputs are the solved sample at the current time; 0 after an error, when they hold "
            "the last good sample (or, after a failed initialisation, the reference at rest) (docs/model.md "
            "docs/model.md#fmu)",
        )
    )
    for d in model.declared["state"]:  # the states, then their derivatives (the wrapper's layout)
        out.append(Variable(d.name, "local", "continuous", d.unit, _section(d.description, d.section)))
    for d in model.declared["state"]:
        description = f"time derivative of {d.name}, {'the' if model.x.numel() == 1 else 'a'} Model Exchange state"
        unit = _derivative_unit(d.unit)
        out.append(Variable(f"der({d.name})", "local", "continuous", unit, description, derivative_of=d.name))
    for d in model.declared["algebraic"]:
        out.append(Variable(d.name, "local", "continuous", d.unit, _section(d.description, d.section)))
    out.append(
        Variable(
            RESIDUAL_NAME,
            "local",
            "continuous",
            None,
            f"max |g| of the sample's network equations (g/s or bar); a sample is accepted at most "
            f"{RESIDUAL_LIMIT:g} (docs/model.md#numerical-method)",
        )
    )
    for name in model.parameter_names:
        p = BY_NAME[name]
        variability = "tunable" if name in tunable else "fixed"
        description = _section(p.description, p.section)
        if name in taken:  # an input of the FMU, at its place in p (held over each step)
            description += "; an input of the FMU, held over each step"
            out.append(Variable(name, "input", "continuous", p.unit, description, starts[name], p.lower, p.upper))
            continue
        out.append(Variable(name, "parameter", variability, p.unit, description, starts[name], p.lower, p.upper))
    return tuple(out)


def dependencies(model: Model) -> tuple[list[tuple[int, ...]], list[tuple[int, ...]]]:
    """Per logged signal and per state derivative, the knowns it depends on at a sample, directly or
    through the network solved for z, as positions in k = [u; the parameters taken as inputs; x]
    (`knowns`): the structural nonzeros of dy/dk - dy/dz (dg/dz)^-1 dg/dk (and the same for f)."""
    x, z, u, p = model.x, model.z, model.u, model.p
    taken = [p[model.parameter_names.index(n)] for n in parameter_inputs(model)]
    k = ca.vertcat(u, *taken, x)
    y = model.signals(x, z, u, p)
    solve_z = ca.solve(ca.jacobian(model.alg, z), ca.jacobian(model.alg, k))

    def pattern(expression: ca.SX) -> list[tuple[int, ...]]:
        total = ca.jacobian(expression, k) - ca.mtimes(ca.jacobian(expression, z), solve_z)
        nonzero = np.array(ca.DM(total.sparsity(), 1)) != 0
        return [tuple(int(j) for j in np.flatnonzero(row)) for row in nonzero]

    return pattern(y), pattern(model.ode)


def unit_definitions(units: list[str]) -> ET.Element:
    """<UnitDefinitions> for `units`, each with its SI base units."""
    element = ET.Element("UnitDefinitions")
    for name in units:
        if name not in _BASE_UNITS:
            raise KeyError(f"unit {name!r} has no SI definition in fuelsim.fmu.description")
        exponents, factor = _BASE_UNITS[name]
        unit = ET.SubElement(element, "Unit", name=name)
        base = {key: str(value) for key, value in exponents.items()}
        if factor != 1.0:
            base["factor"] = repr(factor)
        ET.SubElement(unit, "BaseUnit", base)
    return element


def model_description(model: Model, fault: Fault, guid: str = GUID_PLACEHOLDER, sources: tuple[str, ...] = ()) -> str:
    """modelDescription.xml of the FMU (FMI 2.0, Model Exchange and Co-Simulation); `sources` names
    the C files listed for importers that compile the FMU themselves."""
    variables_ = variables(model, fault)
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": model.name,
            "guid": guid,
            "description": f"fuelsim aircraft fuel pump circuit{_with_parts(model)}, parameters of fault "
            f"{fault.name} ({fault.change}); Co-Simulation: the fixed-grid trapezoid of "
            "docs/model.md#numerical-method in 5 ms sub-steps; Model Exchange: "
            f"{_states(model)}, the network solved at every call",
            "generationTool": f"fuelsim {__version__}",
            "variableNamingConvention": "flat",
            "numberOfEventIndicators": "0",
        },
    )
    shared = {
        "modelIdentifier": MODEL_IDENTIFIER,
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "false",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    }
    me = ET.SubElement(root, "ModelExchange", {**shared, "completedIntegratorStepNotNeeded": "true"})
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {
            **shared,
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "true",
            "maxOutputDerivativeOrder": "0",
            "canRunAsynchronuously": "false",
        },
    )
    for interface in (me, cs):
        if sources:
            files = ET.SubElement(interface, "SourceFiles")
            for name in sources:
                ET.SubElement(files, "File", name=name)
    used = sorted({v.unit for v in variables_ if v.unit is not None})
    root.append(unit_definitions(used))
    categories = ET.SubElement(root, "LogCategories")
    for name, text in (
        ("logStatusError", "calls that return fmi2Error, and why"),
        ("logStatusWarning", "calls that return fmi2Warning, and why"),
        ("logNonlinearSystems", "samples that needed the fallback rootfinder or a continuation (debug logging on)"),
    ):
        ET.SubElement(categories, "Category", name=name, description=text)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(DURATION_S), stepSize=repr(SAMPLE_TIME_S))
    index = {v.name: i + 1 for i, v in enumerate(variables_)}  # ScalarVariable indices count from 1
    listed = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(variables_):
        attributes = {"name": v.name, "valueReference": str(vr), "description": v.description}
        attributes |= {"causality": v.causality, "variability": v.variability}
        if v.initial is not None:
            attributes["initial"] = v.initial
        element = ET.SubElement(listed, "ScalarVariable", attributes)
        real = {}
        if v.unit is not None:
            real["unit"] = v.unit
        if v.derivative_of is not None:
            real["derivative"] = str(index[v.derivative_of])
        for key, value in (("min", v.lower), ("max", v.upper), ("start", v.start)):
            if value is not None:
                real[key] = repr(float(value))
        ET.SubElement(element, "Real", real)
    structure = ET.SubElement(root, "ModelStructure")
    known = [index[name] for name in knowns(model)]  # positions in [u; parameters taken as inputs; x]
    signal_depends, derivative_depends = dependencies(model)

    def unknown(parent: ET.Element, name: str, depends: tuple[int, ...] | None) -> None:
        attributes = {"index": str(index[name])}
        if depends is not None:  # no attribute: it depends on every known
            attributes["dependencies"] = " ".join(str(i) for i in sorted(known[j] for j in depends))
        ET.SubElement(parent, "Unknown", attributes)

    outputs = ET.SubElement(structure, "Outputs")
    for name, depends in zip(model.signal_names, signal_depends, strict=True):
        unknown(outputs, name, depends)
    unknown(outputs, VALID_NAME, None)  # whether the network solves depends on everything
    derivatives = ET.SubElement(structure, "Derivatives")
    for v in variables_:
        if v.derivative_of is not None:
            unknown(derivatives, v.name, derivative_depends[model.index("state", v.derivative_of)])
    initial = ET.SubElement(structure, "InitialUnknowns")
    calculated = [v.name for v in variables_ if v.causality == "output"]
    calculated += [v.name for v in variables_ if v.derivative_of is not None]
    calculated += [v.derivative_of for v in variables_ if v.derivative_of is not None]
    for name in sorted(calculated, key=index.__getitem__):
        unknown(initial, name, None)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
