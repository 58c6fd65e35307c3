"""Fixed-grid trapezoidal back-end on the 5 ms output grid, generated to C as one function.

Same walk as IDAS (docs/model.md#numerical-method), with the step and the run function of
`fuelsim.solver.step`. Each step also returns the residual of the consistent solve at its start
(the sample), and `simulate` checks it at every sample, with |lambda| dt of the reduced dynamics on
every 50th, so a model change that breaks either is reported instead of silently integrated. This
module holds the back-end: the compiled run with its checks; runs of any length as chained blocks
and the restart of a varying run after an abrupt change are `fuelsim.solver.restarts`, the
sensitivities `fuelsim.solver.sensitivities`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import casadi as ca
import numpy as np

from fuelsim.errors import CompileError, NewtonError, ParameterError, SolverError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S, InputTrajectory
from fuelsim.solver import loops
from fuelsim.solver.base import (
    NEWTON_ABSTOL,
    Capabilities,
    Options,
    Sensitivities,
    Solver,
    Trajectory,
    check_schedule,
    check_seeds,
    initial_guess,
    register,
    split_samples,
)
from fuelsim.solver.compiler import compile_cached, compile_function, library_path, load_library
from fuelsim.solver.differentiable import RUN_LIBRARY, run_library
from fuelsim.solver.restarts import Continuation, chained_run, continued_run
from fuelsim.solver.sensitivities import TANGENT_LIBRARY, Tangents, tangent_library
from fuelsim.solver.step import (
    DRIFT_RUN_NAME,
    NEWTON_LEVELS,
    RESIDUAL_LIMIT,
    RUN_NAME,
    VARYING_RUN_NAME,
    evaluate,
    parametric_map,
    run_key_material,
    stiffness_function,
    trapezoid_run_function,
)

log = logging.getLogger(__name__)

# The varying run's libraries: the run, its parametric map and its stiffness check, in that order,
# and the run whose guess follows moving parameters (`TrapezoidSolver._varying_run` picks it).
VARYING_LIBRARIES = (VARYING_RUN_NAME, "parametric_map", "stiffness_varying_map", DRIFT_RUN_NAME)
# Accept a run only if the state's own dynamics stay slow against the step: |lambda| dt below this bound.
STIFFNESS_LIMIT = 0.05
STIFFNESS_EVERY = 50  # |lambda| dt is checked on every 50th sample (it varies slowly)


@dataclass(frozen=True)
class TrapezoidOptions(Options):
    """The fixed-grid trapezoid has no options: its step is the 5 ms output grid, its Newton tolerance fixed."""

    backend: ClassVar[str] = "trapezoid"


@register
class TrapezoidSolver(Solver):
    """Runs the (compiled, when a C compiler is present) trapezoidal run function.

    `compile=False` keeps every function in CasADi's virtual machine (the same numbers, bit for bit).
    """

    name = "trapezoid"
    version = 2  # 2: one Newton solve per interval, parametric terms hoisted (docs/model.md#numerical-method)
    capabilities = Capabilities(
        compiled=True, differentiable=True, time_varying_parameters=True, varying_sensitivities=True
    )
    options_class = TrapezoidOptions

    def __init__(
        self,
        model: Model,
        options: TrapezoidOptions | None = None,
        compile: bool = True,
        functions: dict[str, ca.Function] | None = None,
    ):
        super().__init__(model, options or TrapezoidOptions())
        self._libraries: dict[str, str] = {}
        self._compile = compile
        self._tangents = Tangents(model, N_SAMPLES, compile)
        self._varying: dict[str, ca.Function] | None = None
        self._continuation = Continuation(model)
        if functions is None:
            n_checked = len(range(0, N_SAMPLES, STIFFNESS_EVERY))
            if compile:
                compiled = {
                    "run": compile_cached(RUN_NAME, run_key_material(model), lambda: trapezoid_run_function(model)),
                    "stiffness": compile_function(stiffness_function(model, n_checked)),
                }
                functions = {key: c.function for key, c in compiled.items()}
                self._libraries = {key: str(c.library) for key, c in compiled.items() if c.library is not None}
            else:
                functions = {"run": trapezoid_run_function(model), "stiffness": stiffness_function(model, n_checked)}
        self.run, self.stiffness = functions["run"], functions["stiffness"]

    def libraries(self) -> dict[str, str]:
        return dict(self._libraries) if set(self._libraries) == {"run", "stiffness"} else {}

    @classmethod
    def cached_libraries(cls, model: Model, options: TrapezoidOptions, names: Iterable[str] = ()) -> list[Path]:
        """The run and its stiffness check, the varying run's three libraries (faults with an onset,
        `diagnose --kinds`) and, of `names`, the tangent sweeps' and fuelsim.casadi's run libraries
        (one per width and run length: their names say which)."""
        n_checked = len(range(0, N_SAMPLES, STIFFNESS_EVERY))
        stiffness = stiffness_function(model, n_checked)
        material = run_key_material(model)
        paths = [
            library_path(RUN_NAME, material),
            library_path(stiffness.name(), [stiffness.serialize()]),
            *(library_path(name, [*material, name]) for name in VARYING_LIBRARIES),
        ]
        for name in names:
            if tangent := TANGENT_LIBRARY.fullmatch(name):
                width, n = int(tangent["width"]), int(tangent["n_samples"])
                paths.append(loops.library_path(*tangent_library(model, width, n, bool(tangent["varying"]))))
            elif run := RUN_LIBRARY.fullmatch(name):
                paths.append(loops.library_path(*run_library(model, int(run["n_samples"]), bool(run["varying"]))))
        return [p for p in paths if p is not None]

    @classmethod
    def restore(cls, model: Model, options: TrapezoidOptions, libraries: dict[str, str]) -> TrapezoidSolver | None:
        """Load the run and stiffness functions compiled by another process (same machine and cache)."""
        names = {"run": RUN_NAME, "stiffness": "stiffness_map"}
        if set(libraries) != set(names):
            return None
        try:  # verified first: a library damaged since it was compiled is rebuilt, never loaded
            functions = {k: load_library(names[k], Path(libraries[k])) for k in names}
        except CompileError:
            return None
        solver = cls(model, options, functions=functions)
        solver._libraries = dict(libraries)
        return solver

    @classmethod
    def attributes(cls, options: TrapezoidOptions) -> dict[str, object]:
        return {
            **super().attributes(options),
            "solver_step_s": SAMPLE_TIME_S,
            "newton_abstol": NEWTON_ABSTOL,
            "newton_abstol_units": "g/s (mass balances), bar (orifice drops)",
        }

    @classmethod
    def describe(cls, attrs: dict) -> str:
        step, tol = attrs.get("solver_step_s"), attrs.get("newton_abstol")
        return f"{super().describe(attrs)}, fixed step {step} s, Newton abstol {tol}"

    def _run(
        self, run: ca.Function, p: np.ndarray, u: np.ndarray, *extra: np.ndarray, varying=None, xz0=None, t0_s=0.0
    ):
        """Evaluate a run function and check it (every sample converged and finite, stiffness). With
        `varying` = (schedule, its parametric terms) the varying run, from the parameters of the
        schedule's first row (p), checked with each sample's own. `xz0`: the first sample's state
        and a guess of its unknowns (default: the consistent start of a run, `initial_guess`); `t0_s`
        the time of the first sample (a later block of a long run), for the messages."""
        if varying is None:
            xz0 = initial_guess(self.model, p) if xz0 is None else xz0
            samples, signals, diagnostics, *more = evaluate(run, xz0, u, p, *extra)
        else:
            (samples, signals, diagnostics), more = continued_run(run, self._continuation, u, *varying, xz0=xz0), []
        residual, steps = diagnostics[:, 0], diagnostics[:, 1]
        fallbacks = np.flatnonzero(steps > NEWTON_LEVELS)
        if fallbacks.size and log.isEnabledFor(logging.INFO):
            log.info(
                "trapezoid: %d samples needed the rootfinder after %d Newton steps (damped where plain Newton "
                "cycled), first at t = %.3f s",
                fallbacks.size,
                NEWTON_LEVELS,
                fallbacks[0] * SAMPLE_TIME_S,
            )
        # norm_inf skips NaN (it is built on fmax), so a non-finite sample counts as unconverged too.
        converged = (residual <= RESIDUAL_LIMIT) & np.isfinite(samples).all(axis=1) & np.isfinite(signals).all(axis=1)
        bad = np.flatnonzero(~converged)
        if bad.size:
            t = t0_s + bad[0] * SAMPLE_TIME_S
            raise NewtonError(
                f"trapezoid: Newton did not converge at t = {t:.3f} s (residual {residual[bad[0]]:.3g} in g/s "
                "or bar); use --solver idas"
            )
        return self._checked_trajectory(p if varying is None else varying[0], u, samples, signals, t0_s), more

    def _checked_trajectory(self, p: np.ndarray, u: np.ndarray, samples: np.ndarray, signals: np.ndarray, t0_s=0.0):
        """The trajectory of checked samples; p is the parameter vector, or the schedule's rows."""
        states, unknowns = split_samples(self.model, samples)
        every = slice(0, None, STIFFNESS_EVERY)
        nu = self.model.u.numel()
        if p.ndim == 1:
            (stiffness,) = evaluate(self.stiffness, states[every], unknowns[every], u[every, :nu], p)
        else:
            stiffness_map = self._varying_functions()["stiffness"]
            (stiffness,) = evaluate(stiffness_map, states[every], unknowns[every], u[every, :nu], p[every])
        stiff = np.flatnonzero(~(stiffness.ravel() <= STIFFNESS_LIMIT))
        if stiff.size:
            t = t0_s + stiff[0] * STIFFNESS_EVERY * SAMPLE_TIME_S
            raise SolverError(
                f"trapezoid: dynamics too fast for the 5 ms grid at t = {t:.3f} s "
                f"(|lambda| dt = {stiffness.ravel()[stiff[0]]:.3g}); use --solver idas"
            )
        return Trajectory(state=states, algebraic=unknowns, signals=signals)

    def simulate(self, p: np.ndarray, inputs: InputTrajectory, schedule: np.ndarray | None = None) -> Trajectory:
        u = inputs.at_samples()
        if schedule is not None:
            schedule = check_schedule(self.model, schedule, len(u))
        if len(u) != N_SAMPLES:
            return self._chained(np.asarray(p, dtype=float), u, schedule)
        return self._block(np.asarray(p, dtype=float), u, schedule)

    def _block(self, p: np.ndarray, u: np.ndarray, schedule: np.ndarray | None, xz0=None, t0_s=0.0) -> Trajectory:
        """One compiled run of N_SAMPLES samples (the run functions' fixed length). A constant-parameter
        run whose Newton fails (an abrupt input change: a motor-speed fault that comes and goes) is
        redone as a varying run with constant rows, which continues through the failing sample
        (`continued_run`); a run that converges is the plain run, bit for bit."""
        if schedule is None:
            try:
                return self._run(self.run, p, u, xz0=xz0, t0_s=t0_s)[0]
            except NewtonError as exc:
                log.info("trapezoid: %s; continuing through it", exc)
                schedule = np.repeat(p[None, :], len(u), axis=0)
        functions = self._varying_functions()
        (terms,) = evaluate(functions["parametric"], schedule)
        return self._run(self._varying_run(schedule), schedule[0], u, varying=(schedule, terms), xz0=xz0, t0_s=t0_s)[0]

    def _chained(self, p: np.ndarray, u: np.ndarray, schedule: np.ndarray | None) -> Trajectory:
        """A run of any length as consecutive compiled blocks of N_SAMPLES samples (`chained_run`)."""
        return chained_run(self._block, p, u, schedule, N_SAMPLES)

    def _varying_functions(self, drift: bool = False) -> dict[str, ca.Function]:
        """The run with per-sample parameters, its parametric map and stiffness check, built (compiled
        and cached, like the run) on first use: most runs never need them; with `drift` also the run
        whose guess follows moving parameters ("drift", built on its first use)."""
        model, n_checked = self.model, len(range(0, N_SAMPLES, STIFFNESS_EVERY))
        builds = {
            "run": lambda: trapezoid_run_function(model, varying=True),
            "parametric": lambda: parametric_map(model),
            "stiffness": lambda: stiffness_function(model, n_checked, varying=True),
            "drift": lambda: trapezoid_run_function(model, varying=True, drift=True),
        }
        names = dict(zip(builds, VARYING_LIBRARIES, strict=True))
        self._varying = self._varying or {}
        for key in [k for k in builds if k not in self._varying and (drift or k != "drift")]:
            if self._compile:
                material = [*run_key_material(model), names[key]]
                self._varying[key] = compile_cached(names[key], material, builds[key]).function
            else:
                self._varying[key] = builds[key]()
        return self._varying

    def _varying_run(self, schedule: np.ndarray) -> ca.Function:
        """The varying run for `schedule`: the drifting one where two consecutive samples' parameters
        both change (a ramp, a temperature mission: about one Newton step a sample where the plain
        guess takes two), else the plain one, which gives the same samples bit for bit there."""
        moving = (schedule[1:] != schedule[:-1]).any(axis=1)
        moving[0] = True  # the first interval counts as moved (its state starts with no terms)
        drifts = bool((moving[1:] & moving[:-1]).any())
        return self._varying_functions(drift=drifts)["drift" if drifts else "run"]

    def sensitivities(self, p: np.ndarray, inputs: InputTrajectory, seeds: np.ndarray) -> Sensitivities:
        """The run and its signals' derivatives along the columns of `seeds` (any number): the plain
        compiled run with its checks, then a tangent sweep over its samples
        (fuelsim.solver.sensitivities). 30 s runs."""
        p, seeds = np.asarray(p, dtype=float), check_seeds(self.model, seeds)
        u = self._full_run(inputs)
        trajectory, _ = self._run(self.run, p, u)
        samples = np.hstack([trajectory.state, trajectory.algebraic])
        return Sensitivities(trajectory, self._tangents.constant(samples, u, p, seeds))

    def varying_sensitivities(self, inputs: InputTrajectory, schedule: np.ndarray, directions: np.ndarray):
        """A varying run (parameters per sample, `schedule` n_samples x n_p) and its signals'
        derivatives along per-sample parameter directions (`directions` n_samples x n_p x k:
        d schedule / d theta, e.g. a fault's magnitude or onset; docs/model.md#sensitivities). 30 s runs."""
        u = self._full_run(inputs)
        schedule = check_schedule(self.model, schedule, N_SAMPLES)
        directions = np.asarray(directions, dtype=float)
        n_p = self.model.p.numel()
        if directions.ndim != 3 or directions.shape[:2] != (N_SAMPLES, n_p) or directions.shape[2] < 1:
            raise ParameterError(
                f"varying sensitivities need directions ({N_SAMPLES}, {n_p}, k), got {directions.shape}"
            )
        functions = self._varying_functions()
        (terms,) = evaluate(functions["parametric"], schedule)
        run = self._varying_run(schedule)
        samples, signals, diagnostics = evaluate(run, initial_guess(self.model, schedule[0]), u, terms)
        residual = diagnostics[:, 0]
        bad = np.flatnonzero(~((residual <= RESIDUAL_LIMIT) & np.isfinite(samples).all(axis=1)))
        if bad.size:
            raise SolverError(
                f"trapezoid: Newton did not converge at t = {bad[0] * SAMPLE_TIME_S:.3f} s in the sensitivity run "
                f"(residual {residual[bad[0]]:.3g})"
            )
        trajectory = self._checked_trajectory(schedule, u, samples, signals)
        return Sensitivities(trajectory, self._tangents.varying(samples, u, schedule, terms, directions))

    def _full_run(self, inputs: InputTrajectory) -> np.ndarray:
        """The inputs' rows `at_samples` of a run of the compiled length; ParameterError otherwise."""
        u = inputs.at_samples()
        if len(u) != N_SAMPLES:
            raise ParameterError(f"sensitivities are of {N_SAMPLES}-sample (30 s) runs, got {len(u)} samples")
        return u

    def prepare_sensitivities(self, k: int, varying: bool = False) -> None:
        if varying:
            self._varying_functions()
        self._tangents.prepare(k, varying)
