"""Build the FMU: the trapezoid's step generated to C, the fmi2 wrapper, the XML, one zip (docs/model.md#fmu).

The C is three files, compiled as one translation unit: the wrapper (`c/fuelsim_fmu.c`, shipped with
fuelsim), the configuration written from the model declaration (sizes, value references, every
parameter's start value, range and whether it is tunable, the reference at rest, the GUID) and the
CasADi-generated model functions of `fuelsim.solver.step.step_functions` with the step length as an
input, the very step the back-end runs on its 5 ms grid, with the two functions of the back-end's
continuation (`fuelsim.solver.restarts.continuation_functions`). The GUID is a hash of the three
files and of the XML (both
with the GUID left out), so any change of the model, the wrapper or the variables gives a new one;
the library is built once per GUID and compiler and then taken from the compile cache.
`c/third_party/fmi2` holds the FMI 2.0.1 headers (2-Clause BSD, Modelica Association Project "FMI"), as FMPy
0.3.32 ships them; an importer compiling the sources brings its own.
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from fuelsim.errors import CompileError, ParameterError
from fuelsim.faults.catalogue import Fault, get_fault
from fuelsim.files import atomic_output, check_output_file
from fuelsim.fmu.description import (
    GUID_PLACEHOLDER,
    MODEL_IDENTIFIER,
    RESIDUAL_NAME,
    VALID_NAME,
    Variable,
    model_description,
    reference_rest,
    variables,
)
from fuelsim.model.circuit import Physics, build_circuit
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import SAMPLE_TIME_S
from fuelsim.solver.base import NEWTON_ABSTOL
from fuelsim.solver.compiler import cached_library, find_compiler
from fuelsim.solver.restarts import CONTINUATION_FIRST_STEP, CONTINUATION_MIN_STEP, continuation_functions
from fuelsim.solver.step import NEWTON_LEVELS, RESIDUAL_LIMIT, step_functions

C_FOLDER = Path(__file__).parent / "c"
WRAPPER_NAME = f"{MODEL_IDENTIFIER}.c"
CONFIG_NAME = f"{MODEL_IDENTIFIER}_config.h"
MODEL_NAME = f"{MODEL_IDENTIFIER}_model.c"
BINARY_FOLDER = "binaries/linux64"
# Portable C99 without -ffast-math (the NaN checks of the wrapper must hold); only the fmi2* functions
# are exported (the wrapper hides the generated ones too, for builds with other flags).
FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden")
LIBRARIES = ("-lm", "-Wl,--no-undefined")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the same bytes for the same FMU


@dataclass(frozen=True)
class BuiltFmu:
    """What `build_fmu` wrote."""

    path: Path
    guid: str
    fault: Fault
    with_sources: bool
    compile_seconds: float  # 0 when the library came from the cache
    cache_hit: bool
    library_bytes: int
    physics: tuple[str, ...] = ()  # the optional physics parts on (docs/model.md#optional-physics)


def model_functions(model: Model) -> list[ca.Function]:
    """The functions the wrapper calls, under the names it calls them by (its header comment)."""
    fns = step_functions(model, "robust", variable_step=True, drift=True)
    consistent, gnorm = continuation_functions(model)
    named = []
    for name, function in (
        ("fs_parametric", fns.parametric),
        ("fs_initial_state", model.initial_state),
        ("fs_first", fns.first),
        ("fs_sample", fns.sample),
        ("fs_interval", fns.interval),
        ("fs_consistent", consistent),
        ("fs_gnorm", gnorm),
    ):
        symbols = function.mx_in()
        named.append(ca.Function(name, symbols, function.call(symbols)))
    return named


def model_source(model: Model) -> str:
    """The model functions as one C file (CasADi code generation)."""
    generator = ca.CodeGenerator(MODEL_NAME, {"with_header": False})
    for function in model_functions(model):
        generator.add(function)
    with tempfile.TemporaryDirectory(prefix="fuelsim-fmu-") as folder:
        generator.generate(folder + os.sep)
        return (Path(folder) / MODEL_NAME).read_text(encoding="utf-8")


def _c_number(value: float) -> str:
    if value == float("inf"):
        return "HUGE_VAL"
    if value == float("-inf"):
        return "(-HUGE_VAL)"
    return repr(float(value))


def _c_array(kind: str, name: str, values: list[str]) -> str:
    return f"static const {kind} {name}[{len(values)}] = {{{', '.join(values)}}};\n"


def config_header(model: Model, listed: tuple[Variable, ...], guid: str) -> str:
    """The wrapper's configuration: sizes, value-reference layout, variable names and parameter tables."""
    fns = step_functions(model, "robust", variable_step=True, drift=True)
    first, by_name = {}, {v.name: vr for vr, v in enumerate(listed)}
    for vr, v in enumerate(listed):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_()]*", v.name):
            raise ValueError(f"variable name {v.name!r} is not a C identifier (or der() of one)")
        first.setdefault(v.causality, vr)
    inputs = listed[first["input"] : first["input"] + model.u.numel()]  # the model's inputs u
    parameters = listed[first["parameter"] :]  # p, with any parameter taken as an input at its place
    states = model.names("state")
    # the locals in the wrapper's order: the states, their derivatives, the unknowns, the residual
    layout = [*states, *(f"der({n})" for n in states), *model.names("algebraic"), RESIDUAL_NAME]
    if [v.name for v in listed if v.causality == "local"] != layout or by_name[VALID_NAME] != first["local"] - 1:
        raise ValueError("the FMU's locals must be the states, their derivatives, the unknowns and the residual")
    u_rest, p_rest = reference_rest(model)
    sizes = {
        "NX": model.x.numel(),
        "NZ": model.z.numel(),
        "NU": model.u.numel(),
        "NY": len(model.signal_names),
        "NP": model.p.numel(),
        "NE": fns.parametric.size1_out(0),
        "NS": fns.interval.size1_in(0),
        "N_VARIABLES": len(listed),
        "VR_TIME": first["independent"],
        "VR_INPUT": first["input"],
        "VR_OUTPUT": first["output"],
        "VR_VALID": by_name[VALID_NAME],
        "VR_STATE": by_name[states[0]],
        "VR_DERIVATIVE": by_name[f"der({states[0]})"],
        "VR_ALGEBRAIC": by_name[model.names("algebraic")[0]],
        "VR_RESIDUAL": by_name[RESIDUAL_NAME],
        "VR_PARAMETER": first["parameter"],
        "NEWTON_LEVELS": NEWTON_LEVELS,
    }
    if [v.name for v in parameters] != list(model.parameter_names):
        raise ValueError("the FMU's parameters must be p in order")
    lines = [
        f"/* Generated by fuelsim.fmu.build from the model declaration: {model.name}. */\n",
        f'#define FS_GUID "{guid}"\n',
        f'#define FS_MODEL_IDENTIFIER "{MODEL_IDENTIFIER}"\n',
        *(f"#define FS_{key} {value}\n" for key, value in sizes.items()),
        f"#define FS_SUB_STEP {SAMPLE_TIME_S!r}\n",
        f"#define FS_RESIDUAL_LIMIT {RESIDUAL_LIMIT!r}\n",
        f"#define FS_NEWTON_ABSTOL {NEWTON_ABSTOL!r}\n",
        f"#define FS_CONTINUATION_FIRST_STEP {CONTINUATION_FIRST_STEP!r}\n",
        f"#define FS_CONTINUATION_MIN_STEP {CONTINUATION_MIN_STEP!r}\n",
        _c_array("char* const", "fs_names", [f'"{v.name}"' for v in listed]),
        _c_array("double", "fs_input_start", [_c_number(v.start) for v in inputs]),
        _c_array("double", "fs_input_min", [_c_number(-float("inf") if v.lower is None else v.lower) for v in inputs]),
        _c_array("double", "fs_input_max", [_c_number(float("inf") if v.upper is None else v.upper) for v in inputs]),
        _c_array("double", "fs_parameter_start", [_c_number(v.start) for v in parameters]),
        _c_array("double", "fs_parameter_min", [_c_number(v.lower) for v in parameters]),
        _c_array("double", "fs_parameter_max", [_c_number(v.upper) for v in parameters]),
        _c_array("int", "fs_parameter_tunable", [_settable(v) for v in parameters]),
        _c_array("double", "fs_reference_u", [_c_number(v) for v in u_rest]),
        _c_array("double", "fs_reference_p", [_c_number(v) for v in p_rest]),
        _c_array("double", "fs_state_nominal", [_c_number(v) for v in state_nominals(model, p_rest)]),
    ]
    return "".join(lines)


def _settable(v: Variable) -> str:
    """When the wrapper takes a value of an entry of p: 0 fixed, 1 tunable, 2 an input (at any time)."""
    return "2" if v.causality == "input" else "1" if v.variability == "tunable" else "0"


def state_nominals(model: Model, p: list[float]) -> list[float]:
    """The states' nominal magnitudes for a Model Exchange integrator: the reference's initial state."""
    return [abs(float(v)) or 1.0 for v in np.asarray(model.initial_state(p)).ravel()]


def guid_of(*texts: str) -> str:
    """A GUID in the usual {8-4-4-4-12} form from the sha256 of `texts`."""
    digest = hashlib.sha256()
    for text in texts:
        digest.update(text.encode("utf-8"))
        digest.update(b"\0")
    h = digest.hexdigest()
    return f"{{{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}}}"


def _check_platform() -> str:
    if not sys.platform.startswith("linux") or platform.machine() not in ("x86_64", "AMD64"):
        raise CompileError(
            f"fuelsim fmu builds the linux64 binary on x86_64 Linux only (this is {sys.platform} "
            f"{platform.machine()}); build the FMU there with --with-sources and compile it here with fmpy compile"
        )
    compiler = find_compiler()
    if compiler is None:
        raise CompileError("fuelsim fmu needs a C compiler: install gcc or set CC")
    return compiler


LIBRARY_NAME = f"fmu_{MODEL_IDENTIFIER}"
LIBRARY_FLAGS = (*FLAGS, f"-I{C_FOLDER / 'third_party' / 'fmi2'}")


def fmu_sources(model: Model, fault: Fault, model_c: str | None = None) -> tuple[str, dict[str, str]]:
    """(GUID, {file name: C text}) of the FMU of `model` with its parameters at `fault`'s values
    (`model_c`: `model_source(model)`, when the caller has it already)."""
    listed = variables(model, fault)
    wrapper = (C_FOLDER / "fuelsim_fmu.c").read_text(encoding="utf-8")
    model_c = model_source(model) if model_c is None else model_c
    guid = guid_of(wrapper, model_c, config_header(model, listed, GUID_PLACEHOLDER), model_description(model, fault))
    return guid, {WRAPPER_NAME: wrapper, CONFIG_NAME: config_header(model, listed, guid), MODEL_NAME: model_c}


def cached_libraries(model: Model) -> list[Path]:
    """The compiled FMU binaries `fuelsim fmu` loads from the compile cache, one per catalogue fault
    (`--fault` sets start values in the configuration it compiles); none without a compiler."""
    from fuelsim.faults.catalogue import FAULTS
    from fuelsim.solver.compiler import library_path

    if find_compiler() is None:
        return []
    model_c, paths = model_source(model), []
    for fault in FAULTS:
        try:
            _, sources = fmu_sources(model, fault, model_c)
        except ParameterError:  # a fault the FMU cannot carry (motor noise, a dropped sensor)
            continue
        paths.append(library_path(LIBRARY_NAME, [*sources.values(), *LIBRARIES], LIBRARY_FLAGS))
    return [p for p in paths if p is not None]


def build_fmu(
    out: str | os.PathLike,
    fault: str | int = "healthy",
    with_sources: bool = False,
    overwrite: bool = False,
    physics: tuple[str, ...] = (),
) -> BuiltFmu:
    """Write the FMU of the circuit (Co-Simulation and Model Exchange), its parameters at `fault`'s values, to `out`,
    with the optional `physics` parts on (docs/model.md#optional-physics; () is the reference circuit).

    OutputError (before any work) for an `out` that exists without `overwrite` or cannot be written;
    FaultError for an unknown fault, ParameterError for one the FMU cannot carry; CompileError
    without a compiler or on another platform than x86_64 Linux.
    """
    if Path(out).suffix.lower() != ".fmu":  # importers (FMPy, OpenModelica, Simulink) look for .fmu
        raise ParameterError(f"--out {out}: an FMU file name ends in .fmu")
    target = check_output_file(out, overwrite)
    the_fault = get_fault(fault)
    model = build_circuit(physics=Physics.of(physics))
    compiler = _check_platform()
    guid, sources = fmu_sources(model, the_fault)

    def write_sources(folder: Path) -> Path:
        for name, text in sources.items():
            (folder / name).write_text(text, encoding="utf-8")
        return folder / WRAPPER_NAME

    library, hit, seconds = cached_library(
        LIBRARY_NAME, [*sources.values(), *LIBRARIES], write_sources, compiler, LIBRARY_FLAGS, LIBRARIES
    )
    xml = model_description(model, the_fault, guid, (WRAPPER_NAME,) if with_sources else ())
    entries = {"modelDescription.xml": xml.encode("utf-8"), f"{BINARY_FOLDER}/{MODEL_IDENTIFIER}.so": library}
    if with_sources:
        entries |= {f"sources/{name}": text.encode("utf-8") for name, text in sources.items()}
    with atomic_output(target, overwrite) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, content in entries.items():
            info = zipfile.ZipInfo(name, ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            archive.writestr(info, content.read_bytes() if isinstance(content, Path) else content)
    parts = Physics.of(physics).parts
    return BuiltFmu(target, guid, the_fault, with_sources, seconds, hit, library.stat().st_size, parts)
