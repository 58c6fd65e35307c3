"""The runs as `casadi.Function`s for scripts of one's own: a whole run, a block of one, and the
weighted residuals of a logged run (docs/model.md#casadi-functions)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np
import pandas as pd

from fuelsim.casadi.circuit import checked_inputs, checked_names, checked_vector, input_frame, run_plan
from fuelsim.casadi.graph import Graph, RunData, embedded, with_custom_jacobian
from fuelsim.errors import ParameterError, SolverError
from fuelsim.faults.timeline import SignalTransform
from fuelsim.model.circuit import REFERENCE, build_circuit
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import SAMPLE_TIME_S, InputTrajectory, time_grid_s
from fuelsim.model.parameters import lookup
from fuelsim.pipeline.runs import Mission, check_fixed, run_inputs


def _check_theta(names: Sequence[str], value) -> np.ndarray:
    """Numeric theta checked: one finite value per name within its registry range."""
    theta = checked_vector("theta", value, len(names)) if np.size(value) == len(names) else None
    if theta is None:
        raise ParameterError(f"theta has {np.size(value)} entries, expected {len(names)} ({', '.join(names)})")
    for name, x in zip(names, theta, strict=True):
        lookup(name).check(x)
    return theta


def _check_schedule(names: Sequence[str], value, n_samples: int, model: Model) -> np.ndarray:
    """A numeric schedule (n_samples x n_p) checked: finite, each column within its registry range."""
    n_p = model.p.numel()
    schedule = np.asarray(value, dtype=float)
    if schedule.shape != (n_samples, n_p):
        raise ParameterError(
            f"the schedule has shape {schedule.shape}, expected ({n_samples}, {n_p}): samples x parameters"
        )
    for i, name in enumerate(model.parameter_names):
        if name in names:
            continue
        column = schedule[:, i]
        for extreme in (np.min(column), np.max(column)):
            lookup(name).check(extreme)
    return schedule


class CheckedFunction(ca.Function):
    """A `casadi.Function` whose calls with numbers are checked first (`checked`: ParameterError
    naming a bad value) and whose failing evaluations become SolverError; a symbolic call is checked
    for its shapes and builds a CasADi graph as any Function's does."""

    def checked(self, args: list) -> list:
        """The numeric arguments, checked (each subclass knows its inputs)."""
        return args

    def __call__(self, *args, **kwargs):
        if args and not any(isinstance(a, ca.MX | ca.SX) for a in args):
            args = self.checked(list(args))
            try:
                return super().__call__(*args, **kwargs)
            except RuntimeError as exc:
                values = ", ".join(
                    f"{n}={np.asarray(a).ravel().tolist()}"
                    for n, a in zip(self.name_in(), args, strict=False)
                    if np.size(a) < 50
                )
                raise SolverError(f"the run at {values} did not converge ({_casadi_reason(exc)})") from None
        for i, a in enumerate(args[: self.n_in()]):
            if isinstance(a, ca.MX | ca.SX) and a.shape != self.size_in(i) and a.numel() != self.numel_in(i):
                raise ParameterError(f"input {self.name_in(i)} has shape {a.shape}, expected {self.size_in(i)}")
        return super().__call__(*args, **kwargs)


class RunFunction(CheckedFunction):
    """A run as a `casadi.Function` theta -> y (varying: (theta, P) -> y), built by `run_function`.

    theta: the named parameters `names` in SI units; y: n_samples x 13 in the /signals layout
    (`signal_names`, `signal_units`; with `physics` parts on, their signals after the 13), exact
    (no measurement noise) with the run's sensor faults applied. P (varying): the parameters at
    every sample, n_samples x n_p in `parameter_names` order (`schedule` is the run's own), whose
    columns `names` theta replaces. A call with numbers checks them against the registry first
    (ParameterError) and reports a run that does not converge as SolverError; symbolic calls build
    CasADi graphs as any Function does."""

    def __init__(self, function: ca.Function, data: RunData, samples: int, physics: tuple[str, ...] = ()):
        super().__init__(function)
        self.names = data.names
        self.theta0 = data.theta0
        self.p = data.p.copy()
        self.schedule = None if data.schedule is None else data.schedule.copy()
        self.inputs = input_frame(_from_samples(data.u))
        self.model, self.physics = data.model, physics
        self.parameter_names = data.model.parameter_names
        self.signal_names, self.signal_units = data.model.signal_names, data.model.signal_units
        self.time_s = time_grid_s(samples)

    def checked(self, args: list) -> list:
        """theta (and a varying run's schedule P) checked: finite, named, each within its range."""
        args = [_check_theta(self.names, args[0]), *args[1:]]
        if self.schedule is not None:
            if len(args) < 2:
                raise ParameterError("a varying run function takes theta and the schedule P (its .schedule)")
            args[1] = _check_schedule(self.names, args[1], len(self.time_s), self.model)
        return args


def _casadi_reason(exc: RuntimeError) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1][-200:] if lines else "CasADi failed"


def _from_samples(u: np.ndarray) -> InputTrajectory:
    """The input trajectory back from its rows `at_samples` (values after each sample and jumps)."""
    after = u[:, :2]
    slopes = np.zeros_like(after)
    slopes[:-1] = (after[1:] + u[1:, 2:] - after[:-1]) / SAMPLE_TIME_S  # the value just before = after + jump
    return InputTrajectory(after[:, 0], slopes[:, 0], after[:, 1], slopes[:, 1])


def run_function(
    params: Sequence[str],
    fault: str | int = "healthy",
    seed: int = 0,
    run: int = 0,
    fixed: Mapping[str, float] | None = None,
    inputs: pd.DataFrame | InputTrajectory | None = None,
    varying: bool = False,
    scenario: str | os.PathLike | None = None,
    healthy_runs: int = 0,
    noise: str = "independent",
    mission: Mission | Mapping | None = None,
    physics: Sequence[str] = (),
) -> RunFunction:
    """Run `run` of a dataset of `fault` (or `scenario`) with `seed`, as a compiled, differentiable
    `casadi.Function` of the parameters `params` (a `RunFunction`).

    At `theta0` (the run's own values) it gives that run's /signals bit for bit (a dataset written
    without measurement noise; the first `healthy_runs` runs of a dataset are healthy, as with
    `fuelsim run --healthy-runs`). It runs as compiled C at the cost of a simulation; its Jacobian
    and forward derivatives are one compiled tangent sweep over the run's samples, its reverse
    derivatives one compiled adjoint sweep, so `ca.jacobian`, `ca.gradient`, `casadi.Opti` and
    `nlpsol` work on it with exact first derivatives (second derivatives are not available: use
    IPOPT's `hessian_approximation = "limited-memory"`, or Gauss-Newton). `inputs` (a frame of
    `inputs()`) replaces the run's inputs; runs of other lengths than 30 s are chained from 30 s
    blocks as `fuelsim run` chains them. `varying` adds the per-sample parameters P as a second input
    (a fault with an onset, a fuel-temperature mission: the run's own schedule is `.schedule`).
    `physics`: the optional parts on (docs/model.md#optional-physics), e.g. `("temperature", "drive")`,
    whose parameters `params` may name and whose signals y logs after the 13 (a scenario's own
    [physics] table sets them for its runs)."""
    plan = run_plan(fault, scenario, seed, run, healthy_runs, fixed, noise, mission, physics)
    model = build_circuit(physics=plan.physics)
    names = checked_names(params, model)
    trajectory = run_inputs(plan) if inputs is None else checked_inputs(inputs)
    p = np.array(plan.parameters.vector(model.parameter_names))
    schedule = None
    if varying:
        schedule = plan.schedule()
        n = len(trajectory.throttle)
        schedule = np.tile(p, (n, 1)) if schedule is None or len(schedule) != n else schedule
        varied = [n for i, n in enumerate(model.parameter_names) if np.ptp(schedule[:, i]) > 0 and n in names]
        if varied:
            raise ParameterError(
                f"{varied[0]} changes during the run (a fault's schedule); fit it through P, not theta"
            )
        p = schedule[0].copy()
    elif plan.schedule() is not None and inputs is None:
        raise ParameterError(f"run {run}'s parameters change during the run (a fault with an onset); use varying=True")
    transforms = plan.timeline.signal_transforms(int(plan.seed))
    data = RunData(names, p, trajectory.at_samples(), transforms, schedule, model)
    return _run_function(data, plan.physics.parts)


def _run_function(data: RunData, physics: tuple[str, ...] = ()) -> RunFunction:
    n_p = data.model.p.numel()
    graph = Graph(data)
    theta = ca.MX.sym("theta", len(data.names))
    if data.schedule is None:
        p = embedded(theta, data.index, data.p)
        symbols = [theta]
    else:
        P = ca.MX.sym("P", data.n_samples, n_p)
        rows = [
            ca.repmat(theta[data.index.index(i)], 1, data.n_samples) if i in data.index else P[:, i].T
            for i in range(n_p)
        ]
        p = ca.vertcat(*rows)
        symbols = [theta, P]
    x0 = data.model.initial_state(p[:, 0])
    inner = with_custom_jacobian("fuelsim_run_theta", graph, symbols, p, x0)
    y, _ = inner.call(symbols)
    names = [s.name() for s in symbols]
    # inlined into the graphs it is called in, so that their derivatives reach the run's node, whose
    # nominal samples v they need, instead of a copy of the run inside this wrapper's derivative
    outer = ca.Function("fuelsim_run", symbols, [y], names, ["y"], {"always_inline": True})
    return RunFunction(outer, data, data.n_samples, physics)


class BlockFunction(CheckedFunction):
    """A stretch of a run as a `casadi.Function` (x0, theta) -> (y, x_end), built by `block_function`:
    from the tank state x0 (nx, m^3) at its first sample, n_samples samples of the signals y
    (n_samples x 13) and the state x_end at its last sample, for multiple shooting (continuity:
    x_end of one block = x0 of the next). `x0_nominal` and `x_end_nominal` are the run's own
    states there, `start_s` the time of the first sample."""

    def __init__(self, function: ca.Function, data: RunData, start_s: float, x0: np.ndarray, x_end: np.ndarray):
        super().__init__(function)
        self.names, self.theta0, self.start_s = data.names, data.theta0, start_s
        self.x0_nominal, self.x_end_nominal, self.model = x0, x_end, data.model
        self.signal_names, self.signal_units = data.model.signal_names, data.model.signal_units
        self.time_s = start_s + time_grid_s(data.n_samples)

    def checked(self, args: list) -> list:
        """x0 (a positive tank volume) and theta checked: finite, named, each within its range."""
        if len(args) < 2:
            raise ParameterError("a block function takes x0 and theta")
        x0 = checked_vector("x0", args[0], self.model.x.numel())
        for i, name in enumerate(self.model.names("state")):
            if name == "tank_volume" and not x0[i] > 0:
                raise ParameterError(f"x0 {name}={x0[i]:g} must be positive")
        return [x0, _check_theta(self.names, args[1]), *args[2:]]


def block_function(
    params: Sequence[str],
    start_s: float,
    duration_s: float,
    fault: str | int = "healthy",
    seed: int = 0,
    run: int = 0,
    fixed: Mapping[str, float] | None = None,
    inputs: pd.DataFrame | InputTrajectory | None = None,
    scenario: str | os.PathLike | None = None,
    healthy_runs: int = 0,
    noise: str = "independent",
    physics: Sequence[str] = (),
) -> BlockFunction:
    """The samples from `start_s` to `start_s + duration_s` (5 ms apart, both ends included) of run
    `run` of `fault` (as `run_function`), as a compiled, differentiable (x0, theta) -> (y, x_end)
    (`BlockFunction`). Blocks of one length share one compiled library. Runs whose parameters stay
    constant (a fault from the start); the blocks of a varying run are not offered. With `physics`
    parts on, x0 is the model's state (the drive's rotor speed and loop integral after the volume)."""
    plan = run_plan(fault, scenario, seed, run, healthy_runs, fixed, noise, None, physics)
    model = build_circuit(physics=plan.physics)
    names = checked_names(params, model)
    if plan.schedule() is not None:
        raise ParameterError(
            f"run {run}'s parameters change during the run; blocks cover runs with constant parameters"
        )
    trajectory = run_inputs(plan) if inputs is None else checked_inputs(inputs)
    u, n_run = trajectory.at_samples(), len(trajectory.throttle)
    first = _sample_index("start_s", start_s, 0, n_run - 2)
    count = _sample_index("duration_s", duration_s, 1, n_run - 1 - first) + 1
    p = np.array(plan.parameters.vector(model.parameter_names))
    nominal = _nominal_samples(p, trajectory, model)
    transforms = tuple(_cut(t, first, count) for t in plan.timeline.signal_transforms(int(plan.seed)))
    data = RunData(names, p, u[first : first + count], transforms, None, model)
    nx = model.x.numel()
    graph = Graph(data, own_length=True, z_guess=nominal[first, nx:])
    x0, theta = ca.MX.sym("x0", nx), ca.MX.sym("theta", len(names))
    pe = embedded(theta, data.index, p)
    inner = with_custom_jacobian("fuelsim_block_theta", graph, [x0, theta], pe, x0)
    y, samples = inner.call([x0, theta])
    outer = ca.Function(
        "fuelsim_block", [x0, theta], [y, samples[-1, :nx].T], ["x0", "theta"], ["y", "x_end"], {"always_inline": True}
    )
    return BlockFunction(outer, data, first * SAMPLE_TIME_S, nominal[first, :nx], nominal[first + count - 1, :nx])


def _sample_index(name: str, value: float, lowest: int, highest: int) -> int:
    """`value` seconds as a whole number of 5 ms samples within [lowest, highest]."""
    steps = round(float(value) / SAMPLE_TIME_S) if np.isfinite(value) else -1
    if abs(steps * SAMPLE_TIME_S - value) > 1e-9 or not lowest <= steps <= highest:
        span = f"[{lowest * SAMPLE_TIME_S:g}, {highest * SAMPLE_TIME_S:g}] s"
        raise ParameterError(f"{name}={value!r} s is not a multiple of 5 ms in {span}")
    return steps


def _cut(t: SignalTransform, first: int, count: int) -> SignalTransform:
    """A sensor transform restricted to samples first .. first+count-1 (rows renumbered)."""
    window = slice(first, first + count)
    rows = None
    if t.rows is not None:
        rows = t.rows[window] - first
        if (rows < 0).any():
            raise ParameterError("the block starts after a stuck sensor's first stuck sample; start it earlier")

    def cut(a):
        return a if a is None or np.ndim(a) == 0 else np.asarray(a)[window]

    return SignalTransform(t.column, t.touched[window], cut(t.factor), cut(t.offset), rows)


def _nominal_samples(p: np.ndarray, trajectory: InputTrajectory, model: Model) -> np.ndarray:
    """The run's samples [x; z] (n x nv) at p, simulated by the default back-end."""
    from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver

    result = get_solver(DEFAULT_OPTIONS, model).simulate(p, trajectory)
    return np.hstack([result.state, result.algebraic])


class ResidualFunction(CheckedFunction):
    """The weighted residuals of a logged run as a `casadi.Function` theta -> r, built by
    `residual_function`: r = (model - measured) / std over the fitted `signals` and `rows`
    (samples), sample-major, exactly the residuals `fuelsim identify` minimises; sum(r^2) is chi^2.
    `start` are the start values the weights' speed-error term was computed at, `std` the weights
    (rows x signals), `measured` the data, `inputs` the run's inputs rebuilt from its log (a frame
    of `inputs()`, for `block_function`)."""

    def __init__(self, function: ca.Function, names, start, std, measured, signals, rows, inputs):
        super().__init__(function)
        self.names, self.start, self.std, self.measured = names, start, std, measured
        self.signals, self.rows, self.inputs = signals, rows, input_frame(inputs)

    def checked(self, args: list) -> list:
        """theta checked: finite, named, each within its range."""
        return [_check_theta(self.names, args[0]), *args[1:]]


def residual_function(
    data: str | os.PathLike,
    run: int,
    params: Sequence[str],
    sensor_noise: str | None = None,
    fixed: Mapping[str, float] | None = None,
    signals: Sequence[str] | None = None,
    t_from_s: float = 0.0,
    t_to_s: float = 30.0,
    start: Mapping[str, float] | None = None,
) -> ResidualFunction:
    """Run `run` of `data` (a fuelsim HDF5 dataset or a reference-layout CSV) as the weighted
    residual vector of a fit of `params` (a `ResidualFunction` theta -> r), with the measurement
    and weights of `fuelsim identify`: the inputs rebuilt from the logged speed and throttle, the
    other parameters at `fixed` or nominal, `sensor_noise` ("default", "off" or a TOML file)
    overriding the file's sensor model. So a Gauss-Newton, IPOPT or `nlpsol` fit of any parameters
    of any logged run is a few lines."""
    from fuelsim import api
    from fuelsim.inference.identify import WeightedRun, start_values
    from fuelsim.solver.backends import get_solver

    names = checked_names(params)
    fixed = check_fixed(fixed or {})
    clash = sorted(set(fixed) & set(names))
    if clash:
        raise ParameterError(f"{clash[0]} is both fitted and fixed")
    measurement = api.measurement(data, run, sensor_noise)
    problem = WeightedRun(measurement, get_solver(), names, fixed, signals, (t_from_s, t_to_s))
    begin = np.array(start_values(names, start or {}))
    problem.account_for_speed_errors(begin)
    p = problem.parameter_vector(begin)
    run_data = RunData(names, p, measurement.inputs.at_samples())
    graph = Graph(run_data)
    theta = ca.MX.sym("theta", len(names))
    pe = embedded(theta, run_data.index, p)
    inner = with_custom_jacobian("fuelsim_run_theta", graph, [theta], pe, REFERENCE.initial_state(pe))
    y, _ = inner.call([theta])
    selected = y[list(map(int, problem.rows)), problem.columns]
    weighted = (selected - ca.DM(problem.measured)) / ca.DM(problem.std)
    outer = ca.Function("fuelsim_residuals", [theta], [ca.vec(weighted.T)], ["theta"], ["r"], {"always_inline": True})
    return ResidualFunction(
        outer, names, begin, problem.std, problem.measured, problem.signals, problem.rows, measurement.inputs
    )
