"""The circuit's DAE and a run's inputs, as CasADi and pandas objects (docs/model.md#casadi-functions)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pandas as pd

from fuelsim.checks import check_choice, check_int
from fuelsim.errors import ParameterError, SolverError
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.circuit import REFERENCE, Physics, build_circuit
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import SAMPLE_TIME_S, InputTrajectory, NoiseMode, time_grid_s
from fuelsim.model.parameters import BY_NAME, ParameterSet, lookup
from fuelsim.pipeline.runs import Mission, RunPlan, check_fixed, plan_run, run_inputs
from fuelsim.solver.base import consistent_pressures
from fuelsim.solver.step import RESIDUAL_LIMIT

INPUT_COLUMNS = ("motor_speed_rad_s", "motor_speed_slope_rad_s2", "throttle", "throttle_slope_1_s")
_INPUT_FIELDS = ("speed_rad_s", "speed_slope_rad_s2", "throttle", "throttle_slope_1_s")
MAX_SEED = 2**63 - 1


# -- the DAE -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CircuitDae:
    """The circuit's semi-explicit DAE x' = ode(x, z, u, p), 0 = alg(x, z, u, p), with its logged
    signals y(x, z, u, p), in CasADi SX symbols (docs/model.md#dae).

    `names[role]` and `units[role]` name every entry of x, z, u, p, alg and y in vector order; `p0`
    is the parameter vector of the fault (the registry's defaults with the fault's changes and
    `fixed`, no per-run draws). `as_dict()` is the DAE for `casadi.integrator`, the inputs u its
    controls (piecewise constant on the output grid)."""

    x: ca.SX
    z: ca.SX
    u: ca.SX
    p: ca.SX
    ode: ca.SX
    alg: ca.SX
    y: ca.SX
    names: Mapping[str, tuple[str, ...]]
    units: Mapping[str, tuple[str, ...]]
    p0: np.ndarray
    model: Model
    solve: ca.Function  # the solver's consistent solve (z_guess, [x; u; p]) -> z

    def as_dict(self) -> dict[str, ca.SX]:
        """The DAE as `casadi.integrator` takes it: x, z, u, p, ode, alg."""
        return {"x": self.x, "z": self.z, "u": self.u, "p": self.p, "ode": self.ode, "alg": self.alg}

    def consistent(self, x, u, p=None, z_guess=None) -> np.ndarray:
        """The unknowns z with alg(x, z, u, p) = 0 (the solver's own Newton solve, started from
        `z_guess`, default 0: every pressure at the boost node); SolverError where it fails."""
        p = self.p0 if p is None else checked_vector("p", p, self.p.numel())
        x, u = checked_vector("x", x, self.x.numel()), checked_vector("u", u, self.u.numel())
        guess = np.zeros(self.z.numel()) if z_guess is None else checked_vector("z_guess", z_guess, self.z.numel())
        z = np.asarray(self.solve(guess, np.concatenate([x, u, p]))).ravel()
        residual = np.abs(np.asarray(self.model.dae(x, z, u, p)[1]).ravel()).max(initial=0.0)
        if not (np.isfinite(z).all() and residual <= RESIDUAL_LIMIT):
            raise SolverError(f"no consistent unknowns at x={x}, u={u} (residual {residual:.3g} in g/s or bar)")
        return z

    def initial(self, p=None, u0=None) -> tuple[np.ndarray, np.ndarray]:
        """(x0, z0): the initial state of parameters `p` (default `p0`) and the unknowns consistent
        with it at the inputs `u0` (default: the reference's at t = 0, the pump at rest and the
        throttle at 0.2), as every run starts (docs/model.md#initial-condition)."""
        p = self.p0 if p is None else checked_vector("p", p, self.p.numel())
        u0 = reference_inputs_at_start() if u0 is None else checked_vector("u0", u0, self.u.numel())
        x0 = np.asarray(self.model.initial_state(p)).ravel()
        return x0, self.consistent(x0, u0, p)


def reference_inputs_at_start() -> np.ndarray:
    """The model inputs (motor speed [rad/s], throttle [-]) of the reference's runs at t = 0."""
    frame = inputs()
    return np.array([frame["motor_speed_rad_s"].iloc[0], frame["throttle"].iloc[0]])


def checked_vector(name: str, value, size: int) -> np.ndarray:
    """`value` as a finite float vector of `size` entries; ParameterError naming it otherwise."""
    try:
        array = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: not a vector of numbers") from None
    if array.size != size:
        raise ParameterError(f"{name} has {array.size} entries, expected {size}")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ParameterError(f"{name}[{bad[0]}] = {array[bad[0]]} is not finite")
    return array


def checked_physics(physics) -> Physics:
    """The optional physics parts asked for (docs/model.md#optional-physics): part names, or one
    comma-separated string of them; () is the reference model. ParameterError for others."""
    if isinstance(physics, Physics):
        return physics
    if isinstance(physics, str):
        physics = [part.strip() for part in physics.split(",") if part.strip()]
    try:
        parts = tuple(physics)
    except TypeError:
        raise ParameterError(f"physics must name parts (temperature, cavitation, drive), got {physics!r}") from None
    return Physics.of(parts)


def model_of(physics) -> Model:
    """The circuit with the `physics` parts on (`checked_physics`); the reference without."""
    return build_circuit(physics=checked_physics(physics))


def dae(
    fault: str | int = "healthy", fixed: Mapping[str, float] | None = None, physics: Sequence[str] = ()
) -> CircuitDae:
    """The circuit's DAE and its signals as CasADi symbols and expressions (`CircuitDae`), with the
    optional `physics` parts on (e.g. `("temperature", "drive")`; docs/model.md#optional-physics):
    their states, parameters and logged signals join the reference's."""
    the_fault = get_fault(fault)
    values = {**the_fault.parameters, **check_fixed(fixed or {})}
    model = model_of(physics)
    role_names = {"x": "state", "z": "algebraic", "u": "input", "alg": "equation", "y": "output"}
    names = {key: model.names(role) for key, role in role_names.items()} | {"p": model.parameter_names}
    units = {key: model.units(role) for key, role in role_names.items()}
    units["p"] = tuple(BY_NAME[n].unit for n in model.parameter_names)
    (y,) = model.signals.call([model.x, model.z, model.u, model.p])
    p0 = np.array(ParameterSet(values).vector(model.parameter_names))
    solve = consistent_pressures(model, "robust")
    return CircuitDae(model.x, model.z, model.u, model.p, model.ode, model.alg, y, names, units, p0, model, solve)


# -- a run's inputs --------------------------------------------------------------------------------


def checked_mission(mission) -> Mission | None:
    if mission is None or isinstance(mission, Mission):
        return mission
    if isinstance(mission, Mapping):
        return Mission.from_json(json.dumps(dict(mission)))
    raise ParameterError(f"mission must be a fuelsim.pipeline.runs.Mission or a mapping, got {type(mission).__name__}")


def run_plan(fault, scenario, seed, run, healthy_runs, fixed, noise, mission, physics=()) -> RunPlan:
    """The plan of run `run` of a dataset with `seed`: of `fault`, or of a scenario file's faults;
    with the `physics` parts on (a scenario's own [physics] table where it has one)."""
    parts = checked_physics(physics)
    seed, run = check_int("seed", seed, 0, MAX_SEED), check_int("run", run, 0, 10**9)
    healthy_runs = check_int("healthy_runs", healthy_runs, 0, 10**9)
    noise = NoiseMode(check_choice("noise", noise, [m.value for m in NoiseMode]))
    fixed, mission = check_fixed(fixed or {}), checked_mission(mission)
    if scenario is None:
        return plan_run(run, seed, get_fault(fault), healthy_runs, fixed, noise, mission=mission, physics=parts)
    from fuelsim.pipeline.labelled import plan_labelled_run
    from fuelsim.pipeline.scenario import load_scenario

    if fault not in ("healthy", 0):
        raise ParameterError(f"give a fault or a scenario, not both (fault {fault!r}, scenario {scenario})")
    the_scenario = load_scenario(scenario)
    if parts.parts and parts != the_scenario.physics:
        raise ParameterError(
            f"physics {', '.join(parts.parts)}: the scenario {scenario} has the physics "
            f"{', '.join(the_scenario.physics_parts) or 'none'} (its [physics] table); leave physics out"
        )
    if mission is None and not the_scenario.reference_mission:
        mission = the_scenario.mission()
    return plan_labelled_run(the_scenario, run, seed, healthy_runs, fixed, noise, mission=mission).plan


def inputs(
    fault: str | int = "healthy",
    seed: int = 0,
    run: int = 0,
    mission: Mission | Mapping | None = None,
    scenario: str | os.PathLike | None = None,
    healthy_runs: int = 0,
    noise: str = "independent",
    fixed: Mapping[str, float] | None = None,
    physics: Sequence[str] = (),
) -> pd.DataFrame:
    """Run `run` of a dataset of `fault` (or `scenario`) with `seed` (the first `healthy_runs`
    runs healthy), as `fuelsim run` simulates it: per sample (index t [s]) the inputs just after it
    and their slopes over the interval to the next, in the columns `INPUT_COLUMNS`. `mission`: a
    `Mission` or a mapping {"throttle": "reference" | "random" | {"times_s": [...], "values": [...]},
    "speed": "reference" | "random", "duration_s": ..., "temperature": ...} (a temperature needs the
    `physics` part "temperature")."""
    plan = run_plan(fault, scenario, seed, run, healthy_runs, fixed, noise, mission, physics)
    return input_frame(run_inputs(plan))


def input_frame(trajectory: InputTrajectory) -> pd.DataFrame:
    """An input trajectory as the DataFrame of `inputs()`."""
    columns = {c: getattr(trajectory, f) for c, f in zip(INPUT_COLUMNS, _INPUT_FIELDS, strict=True)}
    return pd.DataFrame(columns, index=pd.Index(time_grid_s(len(trajectory.throttle)), name="t [s]"))


def checked_inputs(frame) -> InputTrajectory:
    """The `InputTrajectory` of an `inputs()` frame (or an `InputTrajectory` itself), checked."""
    if isinstance(frame, InputTrajectory):
        arrays = [np.asarray(getattr(frame, f), dtype=float) for f in _INPUT_FIELDS]
    elif isinstance(frame, pd.DataFrame):
        missing = [c for c in INPUT_COLUMNS if c not in frame.columns]
        if missing:
            raise ParameterError(f"inputs: missing column(s) {', '.join(missing)}; expected {', '.join(INPUT_COLUMNS)}")
        arrays = [frame[c].to_numpy(dtype=float) for c in INPUT_COLUMNS]
    else:
        raise ParameterError(f"inputs must be a DataFrame of fuelsim.casadi.inputs(), got {type(frame).__name__}")
    n = len(arrays[0])
    if n < 2 or (n - 1) * SAMPLE_TIME_S > 3600.0 + 1e-9:
        raise ParameterError(f"inputs: {n} samples; a run has 2 to {int(3600 / SAMPLE_TIME_S) + 1} (5 ms apart)")
    for name, values in zip(INPUT_COLUMNS, arrays, strict=True):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ParameterError(f"inputs: {name} is not finite at t = {bad[0] * SAMPLE_TIME_S:g} s")
    throttle = arrays[2]
    if ((throttle < 0) | (throttle > 1)).any():
        bad = throttle[(throttle < 0) | (throttle > 1)][0]
        raise ParameterError(f"inputs: throttle={bad:g} is out of range [0, 1]")
    if (arrays[0] < 0).any() or (arrays[0] > BY_NAME["motor_speed_max"].upper * 1.5).any():
        raise ParameterError(
            f"inputs: motor_speed_rad_s is out of range [0, {BY_NAME['motor_speed_max'].upper * 1.5:g}]"
        )
    return InputTrajectory(*arrays)


def checked_names(params: Sequence[str], model: Model = REFERENCE) -> tuple[str, ...]:
    """`params` checked: parameters of `model`'s p, each once (the inputs' own are not, nor a
    physics part's that is off)."""
    if isinstance(params, str):
        params = [params]
    names = tuple(params)
    if not names:
        raise ParameterError("params must name at least one model parameter (fuelsim params lists them)")
    for name in names:
        if not isinstance(name, str):
            raise ParameterError(f"params: {name!r} is not a parameter name")
        entry = lookup(name)
        if entry.role == "physics" and name not in model.parameter_names:
            raise ParameterError(
                f"{name} is a parameter of the {entry.part} part of the physics; turn it on (physics=)"
            )
        if entry.role not in ("model", "physics"):
            raise ParameterError(f"{name} shapes the inputs, not the circuit; it has no derivative here")
    repeated = [n for n in names if names.count(n) > 1]
    if repeated:
        raise ParameterError(f"params names {repeated[0]} twice")
    return names
