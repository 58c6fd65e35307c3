"""Fixed-grid trapezoidal back-end on the 5 ms output grid, generated to C as one function.

Same walk as IDAS (docs/model.md section 6.4): at each interval start Newton gives the pressures
consistent with the post-jump input (the sample), then one implicit trapezoidal step on (x, z)
advances the tank volume to the interval end. The network is quasi-static and the only state, the
tank volume, moves with a time constant of days (|lambda| dt ~ 1e-8), so a 5 ms step is far inside
its accuracy and stability range. Each step also returns the residual of the consistent solve at its
start (the sample), and `simulate` checks it at every sample, with |lambda| dt of the reduced
dynamics on every 50th, so a model change that breaks either is reported instead of silently
integrated.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import casadi as ca
import numpy as np

from fuelsim.errors import NewtonError, ParameterError, SolverError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S, InputTrajectory
from fuelsim.solver import base, newton
from fuelsim.solver.base import (
    CONSISTENCY_MAX_ITER,
    NEWTON_ABSTOL,
    NEWTON_SOLVES,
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
from fuelsim.solver.compiler import compile_cached, compile_function, library_path, source_of
from fuelsim.solver.newton import newton_chain

log = logging.getLogger(__name__)

# Accept a run only if every Newton solve met its tolerance (with margin) and the state's own
# dynamics stay slow against the step: |lambda| dt below this bound.
RESIDUAL_LIMIT = 1e3 * NEWTON_ABSTOL
STIFFNESS_LIMIT = 0.05
STIFFNESS_EVERY = 50  # |lambda| dt is checked on every 50th sample (it varies slowly)
MAX_RESTARTS = 20  # continuations of one varying run (each a consistent solve and a restart of the run)
NEWTON_LEVELS = 6  # Newton steps tried before the general solve takes over (one suffices in almost every interval)


def _hoisted(model: Model, expressions: list[ca.SX]) -> tuple[list[ca.SX], ca.SX, ca.Function]:
    """`expressions` with every subexpression that depends on p alone replaced by a symbol of e, and
    pre(p) -> e that computes them once per run instead of at every Newton iteration."""
    rewritten, symbols, parametric = ca.extract_parametric(ca.cse(expressions), model.p, {"extract_trivial": True})
    e = ca.vertcat(*symbols)
    return rewritten, e, ca.Function("parametric", [model.p], [ca.vertcat(*parametric)], ["p"], ["e"])


@dataclass(frozen=True)
class StepFunctions:
    """The pieces every use of the trapezoid shares: one run walks the grid with them, and the FMU
    (fuelsim.fmu) drives the same step from its own loop (docs/model.md sections 6.4 and 12).

    parametric(p) -> e                    the parameter-only subexpressions, once per run
    first(z_guess, [x; u; e]) -> z        the sample at t = 0 (the network at x(0))
    sample(x, z, u, e) -> (f, y, max|g|)  the derivative, signals and residual at a solution
    interval(state, [u; jump], e[, dt]) -> (state', v, y, [max|g|; Newton steps])
                                          one step, 5 ms (or dt with `variable_step`);
                                          state = [v; f; u; P], v = [x; z]
    """

    parametric: ca.Function
    first: ca.Function
    sample: ca.Function
    interval: ca.Function


@dataclass(frozen=True)
class Residual:
    """The trapezoid's equations for one 5 ms step, in symbols (SX), parameters hoisted into e.

    trap(v; q, c, e) = [x1 - x0 - dt/2 (f0 + f1 + c); g(x1, z1, u1)] with v = [x1; z1] the unknowns
    and q = [x0; f0; u1] (and dt, when it is a symbol) what changes between intervals; f1, y1 and
    gnorm are the derivative, the signals and max|g| at v; jump is the input's jump at the step's end
    (see `step_functions`). dt is the 5 ms grid step, or a symbol (`variable_step`) for a driver
    whose steps are of any length: the same expressions with the constant left unfolded.
    """

    x0: ca.SX
    f0: ca.SX
    c: ca.SX
    x1: ca.SX
    z1: ca.SX
    u1: ca.SX
    jump: ca.SX
    e: ca.SX
    dt: ca.SX | float
    parametric: ca.Function
    trap: ca.SX
    g: ca.SX
    f1: ca.SX
    y1: ca.SX
    gnorm: ca.SX

    @property
    def v(self) -> ca.SX:
        return ca.vertcat(self.x1, self.z1)

    @property
    def q(self) -> ca.SX:
        step = [self.dt] if isinstance(self.dt, ca.SX) else []
        return ca.vertcat(self.x0, self.f0, self.u1, *step)


def trapezoid_residual(model: Model, variable_step: bool = False) -> Residual:
    """The step's equations for `model` (docs/model.md section 6.4); dt a symbol with `variable_step`."""
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    dt = ca.SX.sym("dt") if variable_step else SAMPLE_TIME_S
    x0, f0, c = ca.SX.sym("x0", nx), ca.SX.sym("f0", nx), ca.SX.sym("c", nx)
    x1, z1, u1, jump = ca.SX.sym("x1", nx), ca.SX.sym("z1", nz), ca.SX.sym("u1", nu), ca.SX.sym("jump", nu)
    f1, g1 = model.dae(x1, z1, u1, model.p)
    # c: f just before the jump minus f just after it, to first order (set by `step`, frozen in the residual).
    trap = ca.vertcat(x1 - x0 - dt / 2 * (f0 + f1 + c), g1)
    y1 = model.signals(x1, z1, u1, model.p)
    (trap, g, f1e, y1e, gnorm), e, parametric = _hoisted(model, [trap, g1, f1, y1, ca.norm_inf(g1)])
    return Residual(x0, f0, c, x1, z1, u1, jump, e, dt, parametric, trap, g, f1e, y1e, gnorm)


def step_functions(model: Model, newton_name: str = "robust", variable_step: bool = False) -> StepFunctions:
    """Build the trapezoid's step for `model`, with `newton_name` ("robust" or "plain") as the fallback.

    With `variable_step` the interval takes the step length dt as a fourth input (the FMU's sub-steps);
    otherwise it is the 5 ms grid step, folded into the expressions (the back-end's runs)."""
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    r = trapezoid_residual(model, variable_step)
    x1, z1, u1, jump, c, e, dt = r.x1, r.z1, r.u1, r.jump, r.c, r.e, r.dt
    trap, g, f1e, y1e, gnorm, parametric = r.trap, r.g, r.f1, r.y1, r.gnorm, r.parametric
    v, q = r.v, r.q  # the unknowns, and what changes between intervals
    jac_v, jac_u = ca.jacobian(trap, v), ca.jacobian(trap, u1)
    predictor = ca.solve(jac_v, jac_u)  # P: v moves by -P du when the input does
    # The x-row of the Jacobians holds f's derivatives: d(x-row)/dv = [1 0 ...] - dt/2 f_v, d/du1 = -dt/2 f_u.
    f_v, f_u = -2 / dt * (jac_v[:nx, :] - ca.DM.eye(nx + nz)[:nx, :]), -2 / dt * jac_u[:nx, :]
    jump_term = ca.mtimes(f_u - ca.mtimes(f_v, predictor), jump)  # total df/du along the network
    trap_c = ca.substitute(trap, c, jump_term)
    step = ca.Function("trapezoid_step", [v, q, jump, e], ca.cse([v - ca.solve(jac_v, trap_c), predictor, jump_term]))
    # At an iterate: converged?, and the derivative, signals and residual max|g| of the sample.
    check = ca.Function("trapezoid_check", [v, q, c, e], ca.cse([ca.norm_inf(trap) <= NEWTON_ABSTOL, f1e, y1e, gnorm]))
    equations = ca.Function("trapezoid", [v, ca.vertcat(q, c, e)], [trap])
    fallback = NEWTON_SOLVES[newton_name](equations, NEWTON_ABSTOL, CONSISTENCY_MAX_ITER)
    solve = newton_chain(step, check, fallback, NEWTON_LEVELS)
    first = NEWTON_SOLVES[newton_name](
        ca.Function("consistent", [z1, ca.vertcat(x1, u1, e)], [g]), NEWTON_ABSTOL, CONSISTENCY_MAX_ITER
    )

    # One interval: predict v from the last sample's P and the input change, solve, return the sample
    # and the new state [v; f; u; P] (x moves by dt f, which the first Newton step takes exactly).
    nv = nx + nz
    state = ca.MX.sym("state", nv + nx + nu + nv * nu)
    uk, em = ca.MX.sym("u", 2 * nu), ca.MX.sym("e", e.numel())
    dt_in = [ca.MX.sym("dt")] if variable_step else []
    v_k, f_k = state[:nv], state[nv : nv + nx]
    u_k, p_k = state[nv + nx : nv + nx + nu], ca.reshape(state[nv + nx + nu :], nv, nu)
    v_guess = v_k - ca.mtimes(p_k, uk[:nu] - u_k)
    v_next, p_next, f_next, y_next, r_next, steps = solve(
        v_guess, ca.vertcat(v_k[:nx], f_k, uk[:nu], *dt_in), uk[nu:], ca.DM.zeros(nx), em
    )
    interval = ca.Function(
        "interval",
        [state, uk, em, *dt_in],
        [ca.vertcat(v_next, f_next, uk[:nu], ca.vec(p_next)), v_next, y_next, ca.vertcat(r_next, steps)],
    )
    sample = ca.Function("sample", [x1, z1, u1, e], [f1e, y1e, gnorm])
    return StepFunctions(parametric, first, sample, interval)


def trapezoid_run_function(
    model: Model, newton_name: str = "robust", n_samples: int = N_SAMPLES, varying: bool = False
) -> ca.Function:
    """run(xz0, U, P) -> (samples, y, diagnostics) over `n_samples` grid points, as one CasADi function.

    With `varying`, the third input is E (n_e x n_samples): the parameter-only terms of the
    parameters just after each sample (`parametric_map`), so that parameters can change from one
    interval to the next (a fault with an onset) with the same step as the constant run.

    xz0 = [x(0); z guess]; U = per grid point the inputs just after it and their jump there (one
    column per sample, `InputTrajectory.at_samples`); P = p. Sample 0 is the network solved for z at
    x(0); each later sample k+1 is one Newton solve, in v = (x_k+1, z_k+1), of the network with the
    input just after t_k+1 together with the trapezoidal rule for x, whose end derivative is taken
    just before the input's jump (docs/model.md section 6.4). diagnostics has two rows per sample:
    max|g| of the sample, and the Newton steps it took (`NEWTON_LEVELS` + 1: the fallback solve).
    """
    fns = step_functions(model, newton_name)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    chained = fns.interval.mapaccum("intervals", n_samples - 1, [0], [0], {"base": 80})
    xz0, u_all = ca.MX.sym("xz0", nx + nz), ca.MX.sym("U", 2 * nu, n_samples)
    if varying:
        p = ca.MX.sym("E", fns.parametric.size1_out(0), n_samples)
        ev, e_rest = p[:, 0], p[:, 1:]
    else:
        p = ca.MX.sym("p", model.p.numel())
        ev = fns.parametric(p)
        e_rest = ca.repmat(ev, 1, n_samples - 1)
    u_first = u_all[:nu, 0]
    z_first = fns.first(xz0[nx:], ca.vertcat(xz0[:nx], u_first, ev))
    f_first, y_first, r_first = fns.sample(xz0[:nx], z_first, u_first, ev)
    start = ca.vertcat(xz0[:nx], z_first, f_first, u_first, ca.DM.zeros((nx + nz) * nu))
    _, samples, y, r = chained(start, u_all[:, 1:], e_rest)
    return ca.Function(
        f"trapezoid_run_{'varying_' if varying else ''}{newton_name}",
        [xz0, u_all, p],
        [
            ca.horzcat(ca.vertcat(xz0[:nx], z_first), samples),
            ca.horzcat(y_first, y),
            ca.horzcat(ca.vertcat(r_first, 0), r),
        ],
        ["xz0", "U", "E" if varying else "p"],
        ["samples", "y", "diagnostics"],
    )


# The continuation of `TrapezoidSolver._continuation`, for drivers that run it themselves (the FMU,
# docs/model.md section 12): the first step as a fraction of the change, and the step it gives up below.
CONTINUATION_FIRST_STEP = 0.125
CONTINUATION_MIN_STEP = 1e-4


def continuation_functions(model: Model) -> tuple[ca.Function, ca.Function]:
    """The two functions `TrapezoidSolver._continuation` steps with, for drivers that continue on their
    own (the FMU generates them to C): solve(z_guess, [x; u; p]) -> z, the robust consistent solve, and
    check(x, z, u, p) -> (max|g|, f), which accepts a step and gives the derivative of the Euler step."""
    solve = base.consistent_pressures(model, "robust")
    args = [model.x, model.z, model.u, model.p]
    return solve, ca.Function("gnorm", args, [ca.norm_inf(model.alg), model.ode])


def parametric_map(model: Model, n_samples: int = N_SAMPLES) -> ca.Function:
    """P (n_p x n_samples) -> E: the parameter-only terms of each sample's parameters (a varying run's input)."""
    parametric = trapezoid_residual(model).parametric
    return parametric.map("parametric_map", "serial", n_samples, [], [])


RUN_NAME = "trapezoid_run_robust"
VARYING_RUN_NAME = "trapezoid_run_varying_robust"


def _run_key_material(model: Model) -> list[str]:
    """What determines the default run function: the model's functions and the code that wraps them."""
    return [model.dae.serialize(), model.signals.serialize(), source_of(sys.modules[__name__], newton, base)]


def stiffness_function(model: Model, n_points: int, varying: bool = False) -> ca.Function:
    """|lambda| dt of the reduced ODE x' = f(x, z(x)) at n_points samples: (X, Z, U, p) -> 1 x n_points
    (with `varying`, P has a column per point too).

    lambda = f_x - f_z g_z^-1 g_x; for several states the row-sum norm, which bounds every eigenvalue.
    """
    xs, zs, us, p = model.x, model.z, model.u, model.p
    ode, alg = model.ode, model.alg
    lam = ca.jacobian(ode, xs) - ca.mtimes(ca.jacobian(ode, zs), ca.solve(ca.jacobian(alg, zs), ca.jacobian(alg, xs)))
    one = ca.Function("stiffness", [xs, zs, us, p], [ca.mmax(ca.sum2(ca.fabs(lam))) * SAMPLE_TIME_S])
    if varying:
        return one.map("stiffness_varying_map", "serial", n_points, [], [])
    return one.map("stiffness_map", "serial", n_points, [3], [])


@dataclass(frozen=True)
class TrapezoidOptions(Options):
    """The fixed-grid trapezoid has no options: its step is the 5 ms output grid, its Newton tolerance fixed."""

    backend: ClassVar[str] = "trapezoid"


def evaluate(function: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Call `function` on float64 arrays through CasADi's buffer interface (no DM conversions).

    Each argument and result is dense; a (rows x columns) CasADi matrix is a C-ordered numpy array of
    shape (columns, rows), i.e. one row per sample, and a row or column vector a flat array. A new
    buffer per call keeps this thread-safe.
    """
    buffer, call = function.buffer()
    inputs = [np.ascontiguousarray(a, dtype=np.float64) for a in args]
    for i, a in enumerate(inputs):
        if a.size != function.nnz_in(i):
            expected = function.nnz_in(i)
            raise ValueError(f"{function.name()} input {function.name_in(i)}: {a.size} values, expected {expected}")
        buffer.set_arg(i, memoryview(a))
    outputs = []
    for i in range(function.n_out()):
        rows, columns = function.size_out(i)
        out = np.empty((columns, rows) if min(rows, columns) > 1 else rows * columns)
        buffer.set_res(i, memoryview(out))
        outputs.append(out)
    call()
    if buffer.ret() != 0:
        raise SolverError(f"{function.name()} failed (CasADi returned {buffer.ret()})")
    return outputs


@register
class TrapezoidSolver(Solver):
    """Runs the (compiled, when a C compiler is present) trapezoidal run function.

    `compile=False` keeps every function in CasADi's virtual machine (the same numbers, bit for bit).
    """

    name = "trapezoid"
    version = 2  # 2: one Newton solve per interval, parametric terms hoisted (docs/model.md 6.4)
    capabilities = Capabilities(compiled=True, differentiable=True, time_varying_parameters=True)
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
        self._sensitivity_runs: dict[int, ca.Function] = {}
        self._varying_sensitivity_runs: dict[int, dict[str, ca.Function]] = {}
        self._x0_jacobian: ca.Function | None = None
        self._varying: dict[str, ca.Function] | None = None
        self._continuation_functions: tuple[ca.Function, ca.Function] | None = None
        if functions is None:
            n_checked = len(range(0, N_SAMPLES, STIFFNESS_EVERY))
            if compile:
                compiled = {
                    "run": compile_cached(RUN_NAME, _run_key_material(model), lambda: trapezoid_run_function(model)),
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
    def cached_libraries(cls, model: Model, options: TrapezoidOptions) -> list[Path]:
        n_checked = len(range(0, N_SAMPLES, STIFFNESS_EVERY))
        stiffness = stiffness_function(model, n_checked)
        paths = [
            library_path(RUN_NAME, _run_key_material(model)),
            library_path(stiffness.name(), [stiffness.serialize()]),
        ]
        return [p for p in paths if p is not None]

    @classmethod
    def restore(cls, model: Model, options: TrapezoidOptions, libraries: dict[str, str]) -> TrapezoidSolver | None:
        """Load the run and stiffness functions compiled by another process (same machine and cache)."""
        names = {"run": RUN_NAME, "stiffness": "stiffness_map"}
        if set(libraries) != set(names) or not all(Path(path).is_file() for path in libraries.values()):
            return None
        solver = cls(model, options, functions={k: ca.external(names[k], libraries[k]) for k in names})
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
            (samples, signals, diagnostics), more = self._continued(run, u, *varying, xz0=xz0), []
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

    def _continued(self, run: ca.Function, u: np.ndarray, schedule: np.ndarray, terms: np.ndarray, xz0=None):
        """The varying run, restarted where Newton fails after a change of the parameters.

        An abrupt fault (a valve's cracking pressure up by 9 bar) can move the network so far in one
        sample that Newton from the last one does not converge. There the pressures are found by a
        continuation (`_continuation`) and the run restarts from that sample (the tank volume carried
        by one Euler step from the last good sample: it moves by 1e-9 of itself per step), at most
        `MAX_RESTARTS` times; runs that converge are the plain varying run, bit for bit."""
        n = len(u)
        xz0, start = initial_guess(self.model, schedule[0]) if xz0 is None else xz0, 0
        parts = []
        for _ in range(MAX_RESTARTS + 1):
            pad = np.repeat(u[-1:], start, axis=0), np.repeat(terms[-1:], start, axis=0)
            out = evaluate(run, xz0, np.vstack([u[start:], pad[0]]), np.vstack([terms[start:], pad[1]]))
            samples, signals, diagnostics = (a[: n - start] for a in out)
            good = (diagnostics[:, 0] <= RESIDUAL_LIMIT) & np.isfinite(samples).all(axis=1)
            bad = np.flatnonzero(~good)
            if not bad.size or bad[0] == 0:
                parts.append((samples, signals, diagnostics))
                break
            k = start + int(bad[0])
            parts.append(tuple(a[: bad[0]] for a in (samples, signals, diagnostics)))
            restart = self._continuation(samples[bad[0] - 1], u, schedule, k)
            if restart is None:
                parts.append(tuple(a[bad[0] :] for a in (samples, signals, diagnostics)))
                break
            log.info("trapezoid: restarted at t = %.3f s after a continuation in the parameters", k * SAMPLE_TIME_S)
            xz0, start = restart, k
        return [np.concatenate([part[i] for part in parts]) for i in range(3)]

    def _continuation(self, previous: np.ndarray, u: np.ndarray, schedule: np.ndarray, k: int):
        """[x_k; z_k] at sample k from the last good sample, by moving the inputs and parameters from
        sample k-1's to sample k's in adaptive steps (each a converged consistent solve); None if the
        steps shrink below 1e-4 of the change."""
        model, nx, nu = self.model, self.model.x.numel(), self.model.u.numel()
        if self._continuation_functions is None:
            solve = base.consistent_pressures(model, "robust")
            args = [model.x, model.z, model.u, model.p]
            self._continuation_functions = (solve, ca.Function("gnorm", args, [ca.norm_inf(model.alg), model.ode]))
        solve, check = self._continuation_functions
        x_prev, z = previous[:nx], previous[nx:]
        _, f_prev = check(x_prev, z, u[k - 1, :nu], schedule[k - 1])
        x_k = x_prev + SAMPLE_TIME_S * np.asarray(f_prev).ravel()
        done, step = 0.0, 0.125
        while done < 1.0:
            if step < 1e-4:
                return None
            trial = min(1.0, done + step)
            uu = u[k - 1, :nu] + trial * (u[k, :nu] - u[k - 1, :nu])
            pp = schedule[k - 1] + trial * (schedule[k] - schedule[k - 1])
            z_trial = np.asarray(solve(z, np.concatenate([x_k, uu, pp]))).ravel()
            gnorm = float(check(x_k, z_trial, uu, pp)[0])
            if gnorm <= NEWTON_ABSTOL and np.isfinite(z_trial).all():
                z, done, step = z_trial, trial, 2 * step
            else:
                step /= 2
        return np.concatenate([x_k, z])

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
        (`_continued`); a run that converges is the plain run, bit for bit."""
        if schedule is None:
            try:
                return self._run(self.run, p, u, xz0=xz0, t0_s=t0_s)[0]
            except NewtonError as exc:
                log.info("trapezoid: %s; continuing through it", exc)
                schedule = np.repeat(p[None, :], len(u), axis=0)
        functions = self._varying_functions()
        (terms,) = evaluate(functions["parametric"], schedule)
        return self._run(functions["run"], schedule[0], u, varying=(schedule, terms), xz0=xz0, t0_s=t0_s)[0]

    def _chained(self, p: np.ndarray, u: np.ndarray, schedule: np.ndarray | None) -> Trajectory:
        """A run of any length as consecutive compiled blocks of N_SAMPLES samples (docs/model.md 6.4):
        each block starts from the last sample of the one before (its state exactly, its unknowns
        as the guess of the first solve), and the last is padded with held inputs, then cut."""
        n, block = len(u), N_SAMPLES
        parts, xz0, start = [], None, 0
        while True:
            stop = min(start + block, n)
            pad = block - (stop - start)
            ub = np.vstack([u[start:stop], np.repeat(u[stop - 1 : stop], pad, axis=0)])
            ub[stop - start :, u.shape[1] // 2 :] = 0.0  # held inputs: no jumps
            sb = (
                None
                if schedule is None
                else np.vstack([schedule[start:stop], np.repeat(schedule[stop - 1 : stop], pad, axis=0)])
            )
            piece = self._block(p, ub, sb, xz0, start * SAMPLE_TIME_S)
            keep = slice(0 if not parts else 1, stop - start)
            parts.append(Trajectory(piece.state[keep], piece.algebraic[keep], piece.signals[keep]))
            if stop == n:
                break
            xz0 = np.concatenate([piece.state[stop - start - 1], piece.algebraic[stop - start - 1]])
            start = stop - 1
        return Trajectory(
            *(np.concatenate([getattr(t, name) for t in parts]) for name in ("state", "algebraic", "signals"))
        )

    def _varying_functions(self) -> dict[str, ca.Function]:
        """The run with per-sample parameters, its parametric map and stiffness check, built (compiled
        and cached, like the run) on first use: most runs never need them."""
        if self._varying is None:
            model, n_checked = self.model, len(range(0, N_SAMPLES, STIFFNESS_EVERY))
            builders = {
                "run": (VARYING_RUN_NAME, lambda: trapezoid_run_function(model, varying=True)),
                "parametric": ("parametric_map", lambda: parametric_map(model)),
                "stiffness": ("stiffness_varying_map", lambda: stiffness_function(model, n_checked, varying=True)),
            }
            if self._compile:
                material = _run_key_material(model)
                self._varying = {
                    key: compile_cached(name, [*material, name], build).function
                    for key, (name, build) in builders.items()
                }
            else:
                self._varying = {key: build() for key, (_, build) in builders.items()}
        return self._varying

    def sensitivities(self, p: np.ndarray, inputs: InputTrajectory, seeds: np.ndarray) -> Sensitivities:
        """The run and its signals' derivatives along the columns of `seeds`, carried through the
        compiled run (fuelsim.solver.sensitivities), with the same checks as `simulate`."""
        from fuelsim.solver.sensitivities import column_width

        p, seeds = np.asarray(p, dtype=float), check_seeds(self.model, seeds)
        k = seeds.shape[1]
        width = column_width(k)
        padded = np.zeros((seeds.shape[0], width))
        padded[:, :k] = seeds
        trajectory, (dy,) = self._run(self._sensitivity_run(width), p, inputs.at_samples(), padded.T)
        n_signals = trajectory.signals.shape[1]
        jacobian = dy.reshape(dy.shape[0], width, n_signals).transpose(0, 2, 1)[:, :, :k]
        return Sensitivities(trajectory, np.ascontiguousarray(jacobian))

    def varying_sensitivities(self, inputs: InputTrajectory, schedule: np.ndarray, directions: np.ndarray):
        """A varying run (parameters per sample, `schedule` n_samples x n_p) and its signals'
        derivatives along per-sample parameter directions (`directions` n_samples x n_p x k:
        d schedule / d theta, e.g. a fault's magnitude or onset; docs/model.md 6.7). 30 s runs."""
        from fuelsim.solver.sensitivities import column_width

        u = inputs.at_samples()
        schedule = check_schedule(self.model, schedule, N_SAMPLES)
        directions = np.asarray(directions, dtype=float)
        n_p = self.model.p.numel()
        if len(u) != N_SAMPLES or directions.ndim != 3 or directions.shape[:2] != (N_SAMPLES, n_p):
            raise ParameterError(
                f"varying sensitivities need a {N_SAMPLES}-sample run and directions ({N_SAMPLES}, {n_p}, k), "
                f"got {len(u)} samples and {directions.shape}"
            )
        k = directions.shape[2]
        width = column_width(k)
        functions = self._varying_sensitivity_functions(width)
        padded = np.zeros((N_SAMPLES, n_p, width))
        padded[:, :, :k] = directions
        rows = padded.transpose(0, 2, 1).reshape(N_SAMPLES, n_p * width)  # each sample's matrix, column-major
        (terms,) = evaluate(self._varying_functions()["parametric"], schedule)
        (d_terms,) = evaluate(functions["directions"], schedule, rows)
        sx0 = (self._initial_state_jacobian(schedule[0]) @ padded[0]).T  # column-major nx x width
        samples, signals, diagnostics, dy = evaluate(
            functions["run"], initial_guess(self.model, schedule[0]), u, terms, d_terms, sx0
        )
        residual = diagnostics[:, 0]
        bad = np.flatnonzero(~((residual <= RESIDUAL_LIMIT) & np.isfinite(samples).all(axis=1)))
        if bad.size:
            raise SolverError(
                f"trapezoid: Newton did not converge at t = {bad[0] * SAMPLE_TIME_S:.3f} s in the sensitivity run "
                f"(residual {residual[bad[0]]:.3g})"
            )
        trajectory = self._checked_trajectory(schedule, u, samples, signals)
        n_signals = trajectory.signals.shape[1]
        jacobian = dy.reshape(dy.shape[0], width, n_signals).transpose(0, 2, 1)[:, :, :k]
        return Sensitivities(trajectory, np.ascontiguousarray(jacobian))

    def _initial_state_jacobian(self, p: np.ndarray) -> np.ndarray:
        if self._x0_jacobian is None:
            pp = ca.SX.sym("p", self.model.p.numel())
            self._x0_jacobian = ca.Function("x0_p", [pp], [ca.jacobian(self.model.initial_state(pp), pp)])
        return np.asarray(self._x0_jacobian(p)).reshape(self.model.x.numel(), -1)

    def prepare_sensitivities(self, k: int, varying: bool = False) -> None:
        from fuelsim.solver.sensitivities import column_width

        if varying:
            self._varying_sensitivity_functions(column_width(k))
        else:
            self._sensitivity_run(column_width(k))

    def _varying_sensitivity_functions(self, width: int) -> dict[str, ca.Function]:
        if width not in self._varying_sensitivity_runs:
            from fuelsim.solver.sensitivities import varying_sensitivity_functions

            self._varying_sensitivity_runs[width] = varying_sensitivity_functions(self.model, width, self._compile)
        return self._varying_sensitivity_runs[width]

    def _sensitivity_run(self, width: int) -> ca.Function:
        if width not in self._sensitivity_runs:
            from fuelsim.solver.sensitivities import sensitivity_function

            self._sensitivity_runs[width] = sensitivity_function(self.model, width, self._compile)
        return self._sensitivity_runs[width]
