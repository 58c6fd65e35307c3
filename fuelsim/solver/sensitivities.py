"""Forward sensitivities of the trapezoid run: the signals' Jacobian wrt parameters (docs/model.md 6.7).

The sensitivities are carried through the run as extra loop state, alongside the solution, instead
of differentiating the whole run (which recomputes the run inside the derivative: 7x its cost).
For a seed matrix S (parameters x k, the columns the caller wants), each step differentiates its
own equations at the converged point v = [x1; z1]:

    trap_v dv = -(trap_x0 dx0 + trap_f0 df0 + trap_e dE)    dE = e_p S: the hoisted parameter terms
    df = f_v dv + f_e dE,   dy = y_v dv + y_e dE,

and the first sample g(x0, z0, u0, e) = 0 likewise with dx0 = x0_p S. `trap_v` is the step's own
Jacobian, so the linear solves are generated for its sparsity as in the run. The input's jump
correction c (section 6.4) is held at its value: its parameter derivative is of second order in the
5 ms step and below 1e-9 of every column (tests/solver/test_sensitivities.py). S is an input, so one
compiled library per column count serves any parameter subset.
"""

from __future__ import annotations

import sys

import casadi as ca
import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S
from fuelsim.solver import trapezoid
from fuelsim.solver.compiler import compile_cached, source_of
from fuelsim.solver.trapezoid import step_functions, trapezoid_residual

# Column counts compiled (each once, 10-30 s of gcc): a request for k columns runs the next one up,
# its extra columns zero, so that a handful of libraries serve every parameter subset.
COLUMN_WIDTHS = (1, 3, 8, 16)


def column_width(k: int) -> int:
    """The compiled column count that serves `k` columns."""
    for width in COLUMN_WIDTHS:
        if k <= width:
            return width
    raise ParameterError(f"sensitivities of {k} parameters at once; at most {COLUMN_WIDTHS[-1]}")


def sensitivity_function(model: Model, width: int, compile: bool = True) -> ca.Function:
    """The run with `width` sensitivity columns, compiled and cached (CasADi's VM without `compile`)."""
    name = f"trapezoid_sensitivities{width}_robust"
    if not compile:
        return sensitivity_run_function(model, width)
    material = [*trapezoid._run_key_material(model), source_of(sys.modules[__name__]), f"width={width}"]
    return compile_cached(name, material, lambda: sensitivity_run_function(model, width)).function


def _sensitivity_steps(model: Model, k: int) -> tuple[ca.Function, ca.Function]:
    """(first, step) as SX functions of the solution and the incoming sensitivities.

    first(x0, z0, u0, e, Sx0, dE) -> (Sz0, Sf0, dY0)
    step(v1, u1, e, Sx0, Sf0, dE) -> (Sv1, Sf1, dY1)
    """
    r = trapezoid_residual(model)
    nx = model.x.numel()
    ne = r.e.numel()
    v = r.v
    sx0, sf0 = ca.SX.sym("Sx0", nx, k), ca.SX.sym("Sf0", nx, k)
    de = ca.SX.sym("dE", ne, k)
    dt = SAMPLE_TIME_S

    # Directional derivatives (forward mode, one sweep per column) instead of full Jacobians times
    # the seeds: the hoisted terms e number about a hundred, the columns at most 16.
    trap_v = ca.jacobian(r.trap, v)
    # trap's x-row is x1 - x0 - dt/2 (f0 + f1 + c): its x0 and f0 derivatives are -1 and -dt/2.
    incoming = ca.vertcat(-sx0 - dt / 2 * sf0, ca.SX.zeros(model.z.numel(), k)) + ca.jtimes(r.trap, r.e, de)
    sv1 = -ca.solve(trap_v, incoming)
    fy = ca.vertcat(r.f1, r.y1)
    dfy = ca.jtimes(fy, ca.vertcat(v, r.e), ca.vertcat(sv1, de))
    step = ca.Function("sensitivity_step", [v, r.u1, r.e, sx0, sf0, de], ca.cse([sv1, dfy[:nx, :], dfy[nx:, :]]))

    g_z = ca.jacobian(r.g, r.z1)
    sz0 = -ca.solve(g_z, ca.jtimes(r.g, ca.vertcat(r.x1, r.e), ca.vertcat(sx0, de)))
    dfy0 = ca.jtimes(fy, ca.vertcat(v, r.e), ca.vertcat(sx0, sz0, de))
    outputs = ca.cse([sz0, dfy0[:nx, :], dfy0[nx:, :]])
    first = ca.Function("sensitivity_first", [r.x1, r.z1, r.u1, r.e, sx0, de], outputs)
    return first, step


BLOCK_INTERVALS = 80


def _blocked_mapaccum(step: ca.Function, n: int, n_repeated: int) -> ca.Function:
    """step(state, w, c1, ..) chained over n intervals: (state0, W, c1, ..) -> (outputs...), the
    outputs after the state, one column per interval (the states themselves are not kept).

    The last `n_repeated` inputs are the same for every interval. They are repeated inside blocks of
    `BLOCK_INTERVALS` intervals rather than for the whole run: a whole-run copy of the ~500 seed
    values per interval is 23 MB of memory traffic, which cost more than the sensitivities themselves.
    """
    block = min(BLOCK_INTERVALS, n)
    inner = step.mapaccum("block_intervals", block, [0], [0])
    state, w = ca.MX.sym("state", step.size1_in(0)), ca.MX.sym("W", step.size1_in(1), block)
    constants = [ca.MX.sym(f"c{i}", step.size1_in(2 + i)) for i in range(n_repeated)]
    outs = inner(state, w, *(ca.repmat(c, 1, block) for c in constants))
    last = ca.Function("block", [state, w, *constants], [outs[0][:, -1], *outs[1:]])
    n_blocks, rest = divmod(n, block)
    outer = last.mapaccum("blocks", n_blocks, [0], [0])
    state0, w_all = ca.MX.sym("state0", step.size1_in(0)), ca.MX.sym("W", step.size1_in(1), n)
    consts = [ca.MX.sym(f"k{i}", step.size1_in(2 + i)) for i in range(n_repeated)]
    reps = [ca.repmat(c, 1, n_blocks) for c in consts]
    ends, *outs = outer(state0, w_all[:, : n_blocks * block], *reps)
    pieces = [[o] for o in outs]
    if rest:
        tail = step.mapaccum("tail_intervals", rest, [0], [0])
        tail_outs = tail(ends[:, -1], w_all[:, n_blocks * block :], *(ca.repmat(c, 1, rest) for c in consts))
        for piece, extra in zip(pieces, tail_outs[1:], strict=True):
            piece.append(extra)
    return ca.Function("chained", [state0, w_all, *consts], [ca.horzcat(*piece) for piece in pieces])


class _SensitivityRun:
    """What the constant and the varying sensitivity runs share: the interval with [vec(Sv); vec(Sf)]
    appended to the run's state (and dE an input), the first sample, and the outputs."""

    def __init__(self, model: Model, k: int, newton_name: str):
        self.model, self.k = model, k
        self.fns = fns = step_functions(model, newton_name)
        self.first_sens, step_sens = _sensitivity_steps(model, k)
        nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
        self.nx, self.nv, self.nu = nx, nx + nz, nu
        self.ne = ne = fns.parametric.size1_out(0)
        n_state = fns.interval.size1_in(0)
        state = ca.MX.sym("state", n_state + (self.nv + nx) * k)
        uk, em, dem = ca.MX.sym("u", 2 * nu), ca.MX.sym("e", ne), ca.MX.sym("dE", ne * k)
        sv = ca.reshape(state[n_state : n_state + self.nv * k], self.nv, k)
        sf = ca.reshape(state[n_state + self.nv * k :], nx, k)
        next_state, v_next, y_next, diag = fns.interval(state[:n_state], uk, em)
        sv1, sf1, dy1 = step_sens(v_next, uk[:nu], em, sv[:nx, :], sf, ca.reshape(dem, ne, k))
        self.interval = ca.Function(
            "sensitivity_interval",
            [state, uk, em, dem],
            [ca.vertcat(next_state, ca.vec(sv1), ca.vec(sf1)), v_next, y_next, diag, ca.vec(dy1)],
        )

    def first(self, xz0, u_first, ev, sx0, de0):
        """The first sample (the network solved at x(0)) and the loop's start state."""
        nx, fns = self.nx, self.fns
        z = fns.first(xz0[nx:], ca.vertcat(xz0[:nx], u_first, ev))
        f, y, r = fns.sample(xz0[:nx], z, u_first, ev)
        sz, sf, dy = self.first_sens(xz0[:nx], z, u_first, ev, sx0, de0)
        start = ca.vertcat(
            xz0[:nx], z, f, u_first, ca.DM.zeros(self.nv * self.nu), ca.vec(ca.vertcat(sx0, sz)), ca.vec(sf)
        )
        return z, y, r, dy, start

    def outputs(self, xz0, first, samples, y, r, dy) -> list:
        z0, y0, r0, dy0, _ = first
        return [
            ca.horzcat(ca.vertcat(xz0[: self.nx], z0), samples),
            ca.horzcat(y0, y),
            ca.horzcat(ca.vertcat(r0, 0), r),
            ca.densify(ca.horzcat(ca.vec(dy0), dy)),  # (signals without a dependence are structural zeros)
        ]


def sensitivity_run_function(model: Model, k: int, newton_name: str = "robust", n_samples: int = N_SAMPLES):
    """run(xz0, U, P, S) -> (samples, y, diagnostics, dy): the trapezoid run and dy/dS.

    As `trapezoid_run_function`, plus S (parameters x k seed matrix) and dy, whose column j holds
    d vec(y_j)/dS (the signals of sample j, then their derivatives: signal-major, n_signals x k,
    column-major over k).
    """
    run = _SensitivityRun(model, k, newton_name)
    chained = _blocked_mapaccum(run.interval, n_samples - 1, n_repeated=2)  # dE the same every interval
    xz0, u_all = ca.MX.sym("xz0", run.nv), ca.MX.sym("U", 2 * run.nu, n_samples)
    p, seeds = ca.MX.sym("p", model.p.numel()), ca.MX.sym("S", model.p.numel(), k)
    ev = run.fns.parametric(p)
    de = ca.mtimes(ca.jacobian(ev, p), seeds)
    sx0 = ca.mtimes(ca.jacobian(model.initial_state(p), p), seeds)
    first = run.first(xz0, u_all[: run.nu, 0], ev, sx0, de)
    samples, y, r, dy = chained(first[-1], u_all[:, 1:], ev, ca.vec(de))
    return ca.Function(
        f"trapezoid_sensitivities{k}_{newton_name}",
        [xz0, u_all, p, seeds],
        run.outputs(xz0, first, samples, y, r, dy),
        ["xz0", "U", "p", "S"],
        ["samples", "y", "diagnostics", "dy"],
    )


def varying_sensitivity_run_function(model: Model, k: int, newton_name: str = "robust", n_samples: int = N_SAMPLES):
    """run(xz0, U, E, dE, Sx0) -> (samples, y, diagnostics, dy): the varying run (parameters per
    sample, `trapezoid_run_function(varying=True)`) and its signals' derivatives, for per-sample
    directions: column k of dE holds d(parametric terms of sample k)/d theta (ne x k, flattened
    column-major), Sx0 = d x(0)/d theta. A fault's magnitude or onset moves the parameters of the
    samples where it acts; this carries that through every later step."""
    run = _SensitivityRun(model, k, newton_name)
    chained = run.interval.mapaccum("intervals", n_samples - 1, [0], [0], {"base": 80})
    xz0, u_all = ca.MX.sym("xz0", run.nv), ca.MX.sym("U", 2 * run.nu, n_samples)
    e_all, de_all = ca.MX.sym("E", run.ne, n_samples), ca.MX.sym("dE", run.ne * k, n_samples)
    sx0 = ca.MX.sym("Sx0", run.nx, k)
    first = run.first(xz0, u_all[: run.nu, 0], e_all[:, 0], sx0, ca.reshape(de_all[:, 0], run.ne, k))
    _, samples, y, r, dy = chained(first[-1], u_all[:, 1:], e_all[:, 1:], de_all[:, 1:])
    return ca.Function(
        f"trapezoid_varying_sensitivities{k}_{newton_name}",
        [xz0, u_all, e_all, de_all, sx0],
        run.outputs(xz0, first, samples, y, r, dy),
        ["xz0", "U", "E", "dE", "Sx0"],
        ["samples", "y", "diagnostics", "dy"],
    )


def parametric_directions_map(model: Model, k: int, n_samples: int = N_SAMPLES) -> ca.Function:
    """(P, D) -> dE: per sample, the parametric terms' derivative along that sample's k parameter
    directions (P: n_p x n_samples; D: n_p k x n_samples, each column a flattened n_p x k matrix)."""
    parametric = trapezoid_residual(model).parametric
    p = ca.MX.sym("p", model.p.numel())
    d = ca.MX.sym("d", model.p.numel() * k)
    de = ca.jtimes(parametric(p), p, ca.reshape(d, model.p.numel(), k))
    one = ca.Function("parametric_directions", [p, d], [ca.vec(de)])
    return one.map(f"parametric_directions{k}_map", "serial", n_samples, [], [])


def varying_sensitivity_functions(model: Model, width: int, compile: bool = True) -> dict[str, ca.Function]:
    """The varying run with `width` columns and its directions map, compiled and cached."""
    builders = {
        "run": (
            f"trapezoid_varying_sensitivities{width}_robust",
            lambda: varying_sensitivity_run_function(model, width),
        ),
        "directions": (f"parametric_directions{width}_map", lambda: parametric_directions_map(model, width)),
    }
    if not compile:
        return {key: build() for key, (_, build) in builders.items()}
    material = [*trapezoid._run_key_material(model), source_of(sys.modules[__name__]), f"width={width}"]
    return {key: compile_cached(name, [*material, name], build).function for key, (name, build) in builders.items()}


def column_errors(jacobian: np.ndarray, reference: np.ndarray, signals: np.ndarray) -> np.ndarray:
    """Per column, the largest difference from the reference relative to the column's size, both in
    units of each signal's own magnitude (max_t |y_i|; signals that are zero throughout count 1):

        max_i max_t |J_i - R_i| / s_i  /  max_i max_t |R_i| / s_i

    so that a parameter that moves one signal strongly and the others by rounding noise is judged
    by the signal it moves, as a fit sees it."""
    scale = np.abs(signals).max(axis=0)
    scale = np.where(scale > 0, scale, 1.0)[None, :, None]
    size = (np.abs(reference) / scale).max(axis=(0, 1))
    error = (np.abs(jacobian - reference) / scale).max(axis=(0, 1))
    return np.where(size > 0, error / np.where(size > 0, size, 1.0), np.where(error > 0, np.inf, 0.0))
