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
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from fuelsim.errors import SolverError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S, InputTrajectory
from fuelsim.solver.base import (
    CONSISTENCY_MAX_ITER,
    NEWTON_ABSTOL,
    NEWTON_SOLVES,
    Capabilities,
    Options,
    Solver,
    Trajectory,
    consistent_pressures,
    initial_guess,
    interval_input,
    map_over_intervals,
    register,
    split_samples,
)
from fuelsim.solver.compiler import compile_function

log = logging.getLogger(__name__)

# Accept a run only if every Newton solve met its tolerance (with margin) and the state's own
# dynamics stay slow against the step: |lambda| dt below this bound.
RESIDUAL_LIMIT = 1e3 * NEWTON_ABSTOL
STIFFNESS_LIMIT = 0.05
STIFFNESS_EVERY = 50  # |lambda| dt is checked on every 50th sample (it varies slowly)


def trapezoid_run_function(model: Model, newton: str = "plain") -> ca.Function:
    """run(xz0, W, P) -> (xz_end, samples, signals, residual), mapped over all 6001 intervals."""
    nx, nz = model.x.numel(), model.z.numel()
    dt = SAMPLE_TIME_S
    consistent = consistent_pressures(model, newton)

    # Implicit trapezoidal step: unknowns (x1, z1) at the interval end, with the interval's input.
    x0, z0, x1, z1 = (ca.SX.sym(n, k) for n, k in (("x0", nx), ("z0", nz), ("x1", nx), ("z1", nz)))
    w, p = ca.SX.sym("w", 4), model.p
    f0, _ = model.dae(x0, z0, interval_input(w, 0), p)
    f1, g1 = model.dae(x1, z1, interval_input(w, dt), p)
    residual = ca.vertcat(x1 - x0 - dt / 2 * (f0 + f1), g1)
    step_eq = ca.Function("trapezoid", [ca.vertcat(x1, z1), ca.vertcat(x0, z0, w, p)], [residual])
    step_solve = NEWTON_SOLVES[newton](step_eq, NEWTON_ABSTOL, CONSISTENCY_MAX_ITER)

    residual_norm = ca.Function("residual_norm", [model.x, model.z, model.u, p], [ca.norm_inf(model.alg)])

    xz = ca.MX.sym("xz", nx + nz)
    wk = ca.MX.sym("w", 4)
    pm = ca.MX.sym("p", p.numel())
    x_start, z_guess = xz[:nx], xz[nx:]
    u0 = wk[[0, 2]]
    z_start = consistent(z_guess, ca.vertcat(x_start, u0, pm))
    guess = ca.vertcat(x_start, z_start)
    end = step_solve(guess, ca.vertcat(x_start, z_start, wk, pm))
    diagnostics = residual_norm(x_start, z_start, u0, pm)
    step = ca.Function(
        "trapezoid_step",
        [xz, wk, pm],
        [end, ca.vertcat(x_start, z_start), model.signals(x_start, z_start, u0, pm), diagnostics],
        ["xz", "w", "p"],
        ["xz_end", "xz_sample", "y", "diagnostics"],
    )
    return map_over_intervals(step, f"trapezoid_run_{newton}", N_SAMPLES)


def stiffness_function(model: Model) -> ca.Function:
    """|lambda| dt of the reduced ODE x' = f(x, z(x)), lambda = f_x - f_z g_z^-1 g_x, at (x, z, u, p)."""
    xs, zs, us, p = model.x, model.z, model.u, model.p
    ode, alg = model.ode, model.alg
    lam = ca.jacobian(ode, xs) - ca.mtimes(ca.jacobian(ode, zs), ca.solve(ca.jacobian(alg, zs), ca.jacobian(alg, xs)))
    return ca.Function("stiffness", [xs, zs, us, p], [ca.fabs(lam) * SAMPLE_TIME_S])


@dataclass(frozen=True)
class TrapezoidOptions(Options):
    """The fixed-grid trapezoid has no options: its step is the 5 ms output grid, its Newton tolerance fixed."""

    backend: ClassVar[str] = "trapezoid"


@register
class TrapezoidSolver(Solver):
    """Runs the (compiled, when a C compiler is present) trapezoidal run function.

    `compile=False` keeps both run functions in CasADi's virtual machine (the same numbers, bit for bit).
    """

    name = "trapezoid"
    version = 1
    capabilities = Capabilities(compiled=True, differentiable=False, time_varying_parameters=False)
    options_class = TrapezoidOptions

    def __init__(self, model: Model, options: TrapezoidOptions | None = None, compile: bool = True):
        super().__init__(model, options or TrapezoidOptions())
        functions = [trapezoid_run_function(model, newton) for newton in ("plain", "robust")]
        if compile:
            functions = [compile_function(f).function for f in functions]
        self.run, self.robust_run = functions  # the same result where plain Newton converges
        self.stiffness = stiffness_function(model).map(len(range(0, N_SAMPLES, STIFFNESS_EVERY)))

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

    def _run(self, run: ca.Function, p: np.ndarray, w: np.ndarray):
        _, samples, signals, residual = run(initial_guess(self.model, p), w, p)
        samples, signals, residual = np.asarray(samples).T, np.asarray(signals).T, np.asarray(residual).ravel()
        # norm_inf skips NaN (it is built on fmax), so a non-finite sample counts as unconverged too.
        converged = (residual <= RESIDUAL_LIMIT) & np.isfinite(samples).all(axis=1) & np.isfinite(signals).all(axis=1)
        return samples, signals, residual, np.flatnonzero(~converged)

    def simulate(self, p: np.ndarray, inputs: InputTrajectory) -> Trajectory:
        p = np.asarray(p, dtype=float)
        w = inputs.as_matrix()
        samples, signals, residual, bad = self._run(self.run, p, w)
        if bad.size:
            log.info(
                "trapezoid: plain Newton missed at t = %.3f s; run redone with damped Newton", bad[0] * SAMPLE_TIME_S
            )
            samples, signals, residual, bad = self._run(self.robust_run, p, w)
        if bad.size:
            t = bad[0] * SAMPLE_TIME_S
            raise SolverError(
                f"trapezoid: Newton did not converge at t = {t:.3f} s (residual {residual[bad[0]]:.3g} in g/s "
                "or bar); use --solver idas"
            )
        states, unknowns = split_samples(self.model, samples)
        every = slice(0, None, STIFFNESS_EVERY)
        stiffness = np.asarray(self.stiffness(states[every].T, unknowns[every].T, w[[0, 2]][:, every], p)).ravel()
        stiff = np.flatnonzero(~(stiffness <= STIFFNESS_LIMIT))
        if stiff.size:
            t = stiff[0] * STIFFNESS_EVERY * SAMPLE_TIME_S
            raise SolverError(
                f"trapezoid: dynamics too fast for the 5 ms grid at t = {t:.3f} s "
                f"(|lambda| dt = {stiffness[stiff[0]]:.3g}); use --solver idas"
            )
        return Trajectory(state=states, algebraic=unknowns, signals=signals)
