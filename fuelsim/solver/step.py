"""The trapezoid's step on the 5 ms output grid and the whole run built from it (docs/model.md#numerical-method).

At each interval start Newton gives the pressures consistent with the post-jump input (the sample),
then one implicit trapezoidal step on (x, z) advances the tank volume to the interval end. The
network is quasi-static and the only state, the tank volume, moves with a time constant of days
(|lambda| dt ~ 1e-8), so a 5 ms step is far inside its accuracy and stability range. This module
builds the CasADi functions (the step, the run over a grid, the parameter-only terms, the stiffness
check); the back-end that runs and checks them is `fuelsim.solver.trapezoid`, its sensitivities
`fuelsim.solver.sensitivities` and `fuelsim.solver.adjoint`.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fuelsim.errors import SolverError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S
from fuelsim.solver import base, loops, newton
from fuelsim.solver.base import CONSISTENCY_MAX_ITER, NEWTON_ABSTOL, NEWTON_SOLVES
from fuelsim.solver.compiler import source_of
from fuelsim.solver.newton import newton_chain

# Accept a sample only if its Newton solve met its tolerance (with margin).
RESIDUAL_LIMIT = 1e3 * NEWTON_ABSTOL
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
    (fuelsim.fmu) drives the same step from its own loop (docs/model.md#numerical-method, #fmu).

    parametric(p) -> e                    the parameter-only subexpressions, once per run
    first(z_guess, [x; u; e]) -> z        the sample at t = 0 (the network at x(0))
    sample(x, z, u, e) -> (f, y, max|g|)  the derivative, signals and residual at a solution
    interval(state, [u; jump], e[, dt]) -> (state', v, y, [max|g|; Newton steps])
                                          one step, 5 ms (or dt with `variable_step`);
                                          state = [v; f; u; P], v = [x; z] (with fast
                                          states also [A; B; flag]: `fast_correction`)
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
    """The step's equations for `model` (docs/model.md#numerical-method); dt a symbol with `variable_step`."""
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


def step_functions(
    model: Model, newton_name: str = "robust", variable_step: bool = False, drift: bool = False
) -> StepFunctions:
    """Build the trapezoid's step for `model`, with `newton_name` ("robust" or "plain") as the fallback.

    With `variable_step` the interval takes the step length dt as a fourth input (the FMU's sub-steps);
    otherwise it is the 5 ms grid step, folded into the expressions (the back-end's runs). With
    `drift` (the drifting varying run, fuelsim.casadi's varying runs and the FMU, whose parameters can
    move between steps) the interval carries what its guess needs where they do (below); a constant
    run's state stays small."""
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    r = trapezoid_residual(model, variable_step)
    x1, z1, u1, jump, c, e, dt = r.x1, r.z1, r.u1, r.jump, r.c, r.e, r.dt
    trap, g, f1e, y1e, gnorm, parametric = r.trap, r.g, r.f1, r.y1, r.gnorm, r.parametric
    v, q = r.v, r.q  # the unknowns, and what changes between intervals
    jac_v, jac_u = ca.jacobian(trap, v), ca.jacobian(trap, u1)
    fast = [model.index("state", name) for name in model.fast_states]
    # P: v moves by -P du when the input does; with fast states also D = Jv^-1 [E; 0] (E selects them).
    solved = ca.solve(jac_v, ca.horzcat(jac_u, _selection(nx + nz, fast))) if fast else ca.solve(jac_v, jac_u)
    predictor = solved[:, :nu]
    # The x-row of the Jacobians holds f's derivatives: d(x-row)/dv = [1 0 ...] - dt/2 f_v, d/du1 = -dt/2 f_u.
    f_v, f_u = -2 / dt * (jac_v[:nx, :] - ca.DM.eye(nx + nz)[:nx, :]), -2 / dt * jac_u[:nx, :]
    jump_gain = f_u - ca.mtimes(f_v, predictor)  # total df/du along the network
    jump_term = ca.mtimes(jump_gain, jump)
    if fast:  # the fast states' rule is of fourth order (`fast_correction`): c adds its term, q the last sample's
        nf = len(fast)
        a0, b0, u0 = ca.SX.sym("A0", nf, nx), ca.SX.sym("B0", nf, nu), ca.SX.sym("u0", nu)
        jump_term, a1, b1 = fast_correction(r, fast, jump_term, a0, b0, u0)  # (the whole c, despite the name)
        q = ca.vertcat(q, ca.vec(a0), ca.vec(b0), u0)
    trap_c = ca.substitute(trap, c, jump_term)
    # What the next interval's guess needs (`_predicted`): P, and with fast states [P, D, D M] with M
    # the fast rows of the jump gain.
    carried = predictor
    if fast:
        carried = ca.horzcat(predictor, solved[:, nu:], ca.mtimes(solved[:, nu:], jump_gain[fast, :]))
    width = carried.size2()
    if fast:  # and the rates at the iterate, the next interval's A0, B0
        # (dense: the state is read back as a dense vector, and a structural zero of A would shift it)
        carried = ca.densify(ca.vertcat(ca.vec(carried), ca.vec(a1), ca.vec(b1)))
    step = ca.Function("trapezoid_step", [v, q, jump, e], ca.cse([v - ca.solve(jac_v, trap_c), carried, jump_term]))
    # At an iterate: converged?, and the derivative, signals and residual max|g| of the sample.
    check = ca.Function("trapezoid_check", [v, q, c, e], ca.cse([ca.norm_inf(trap) <= NEWTON_ABSTOL, f1e, y1e, gnorm]))
    equations = ca.Function("trapezoid", [v, ca.vertcat(q, c, e)], [trap])
    fallback = NEWTON_SOLVES[newton_name](equations, NEWTON_ABSTOL, CONSISTENCY_MAX_ITER)
    solve = newton_chain(step, check, fallback, NEWTON_LEVELS)
    first = NEWTON_SOLVES[newton_name](
        ca.Function("consistent", [z1, ca.vertcat(x1, u1, e)], [g]), NEWTON_ABSTOL, CONSISTENCY_MAX_ITER
    )

    # One interval: predict v from the last sample (`_predicted`), solve, return the sample and the new
    # state [v; f; u; carried] (x moves by dt f, which the first Newton step takes exactly) and, with
    # `drift`, [e; r]: e the parameter terms the sample was solved with, r the correction Newton made
    # to its guess where they had changed. Parameters that drift (a fuel temperature mission, an
    # incipient fault) move the network by about as much again at the next sample, so its guess adds
    # r where they change again: without it nearly every such sample took a second Newton step. Where
    # they do not change, the guess is the plain prediction.
    # With fast states the state also holds A, B at the last sample and a flag: 0 (a run's first state,
    # the FMU's settled one) has them computed there instead.
    nv, ne, nf = nx + nz, e.numel(), len(fast)
    n_rates = nf * (nx + nu)
    at = nv + nx + nu + nv * width + (n_rates + 1 if fast else 0)
    state = ca.MX.sym("state", at + (ne + nv if drift else 0))
    uk, em = ca.MX.sym("u", 2 * nu), ca.MX.sym("e", ne)
    dt_in = [ca.MX.sym("dt")] if variable_step else []
    v_k, f_k, u_k = state[:nv], state[nv : nv + nx], state[nv + nx : nv + nx + nu]
    p_k = ca.reshape(state[nv + nx + nu : nv + nx + nu + nv * width], nv, width)
    v_guess = v_plain = _predicted(v_k, f_k, u_k, p_k, uk, fast, dt_in[0] if variable_step else dt)
    if drift:
        e_k, r_k = state[at : at + ne], state[at + ne :]
        moved = ca.sumsqr(em - e_k) > 0  # (norm_inf calls fmax per entry: a sixth of a run)
        # (if_else without short-circuit: CasADi's short-circuit form would evaluate a branch's whole
        # graph again, the Newton solve included, as a function of the interval's inputs)
        v_guess = v_plain + ca.if_else(moved, r_k, ca.DM.zeros(nv))
    last, flag = [], []
    if fast:  # the fast states' rule needs the last sample's rates and input
        a1, b1 = reduced_rates(r, fast)
        rates = ca.Function("fast_rates", [x1, z1, u1, e], [ca.vertcat(ca.vec(a1), ca.vec(b1))])
        held = state[at - 1 - n_rates : at - 1]
        last = [ca.if_else(state[at - 1] > 0, held, rates(v_k[:nx], v_k[nx:], u_k, em), True), u_k]
        flag = [ca.DM.ones(1)]
    v_next, p_next, f_next, y_next, r_next, steps = solve(
        v_guess, ca.vertcat(v_k[:nx], f_k, uk[:nu], *dt_in, *last), uk[nu:], ca.DM.zeros(nx), em
    )
    carry = [em, ca.if_else(moved, v_next - v_plain, ca.DM.zeros(nv))] if drift else []
    interval = ca.Function(
        "interval",
        [state, uk, em, *dt_in],
        [
            ca.vertcat(v_next, f_next, uk[:nu], ca.vec(p_next), *flag, *carry),
            v_next,
            y_next,
            ca.vertcat(r_next, steps),
        ],
    )
    sample = ca.Function("sample", [x1, z1, u1, e], [f1e, y1e, gnorm])
    return StepFunctions(parametric, first, sample, interval)


def reduced_rates(r: Residual, fast: list[int]) -> tuple[ca.SX, ca.SX]:
    """(A, B): the fast states' rows of dF/dx and dF/du of the reduced ODE x' = F(x, u) = f(x, z(x, u), u)
    at (x1, z1, u1), the network followed through g = 0 at a fixed state (A = f_x - f_z g_z^-1 g_x, B
    likewise in u)."""
    f = r.f1[fast]
    w = ca.solve(ca.jacobian(r.g, r.z1).T, ca.jacobian(f, r.z1).T).T
    a = ca.jacobian(f, r.x1) - ca.mtimes(w, ca.jacobian(r.g, r.x1))
    return a, ca.jacobian(f, r.u1) - ca.mtimes(w, ca.jacobian(r.g, r.u1))


def fast_correction(
    r: Residual, fast: list[int], jump_term: ca.SX, a0: ca.SX, b0: ca.SX, u0: ca.SX
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(c, A1, B1) for a model with fast states (docs/model.md#numerical-method), A1 and B1 the
    `reduced_rates` at the step's end. On the fast states' rows the jump term is B1 jump, the
    derivative's jump at the state x1: the step's own total derivative f_u - f_v P lets x1 follow the
    input by dt/2 f_u, which a state that moves within a step does not (dt^2/4 |A B| per unit of jump
    on x1, 2e-4 rad/s of rotor speed at a noise jump). And c adds there the term that makes their rule
    the two-derivative (Hermite) quadrature of fourth order,

        x1 - x0 = dt/2 (f0 + f1-) + dt^2/12 (f0' - f1'),   f' = A f + B u',

    f0' just after the last sample (A0, B0 the rates there, input u0), f1' just before the jump at
    the step's end, u' the interval's slope (u1 + jump - u0) / dt: dt/2 c = dt^2/12 (f0' - f1')."""
    a1, b1 = reduced_rates(r, fast)
    select = _selection(r.x1.numel(), fast)
    jump_term = jump_term + ca.mtimes(select, ca.mtimes(b1, r.jump) - jump_term[fast])
    slope = (r.u1 + r.jump - u0) / r.dt
    rates = ca.mtimes(a0, r.f0) - ca.mtimes(a1, r.f1 + jump_term) + ca.mtimes(b0 - b1, slope)
    return jump_term + ca.mtimes(select, r.dt / 6 * rates), a1, b1


def _selection(n: int, rows: list[int]) -> ca.DM:
    """The n x len(rows) matrix whose column i is the unit vector of rows[i]."""
    out = ca.DM.zeros(n, len(rows))
    for i, row in enumerate(rows):
        out[row, i] = 1.0
    return out


def _predicted(v_k, f_k, u_k, carried, uk, fast: list[int], dt):
    """The next sample's first Newton guess (docs/model.md#numerical-method): v_k - P du, the network
    following the input's change; for the model's fast states also the linearly implicit step of their
    motion, D (dt f_k + dt/2 M jump) (a rotor turning with its speed loop moves in 5 ms by more than a
    converged Newton step's first iterate tolerates). Slow states (the tank, with a time constant of
    days) are taken as held, as the reference always did: the first Newton step moves them exactly."""
    nu = u_k.numel()
    guess = v_k - ca.mtimes(carried[:, :nu], uk[:nu] - u_k)
    if not fast:
        return guess
    nf = len(fast)
    motion = ca.mtimes(carried[:, nu : nu + nf], dt * f_k[fast])
    return guess + motion + ca.mtimes(carried[:, nu + nf :], dt / 2 * uk[nu:])


def trapezoid_run_function(
    model: Model, newton_name: str = "robust", n_samples: int = N_SAMPLES, varying: bool = False, drift: bool = False
) -> ca.Function:
    """run(xz0, U, P) -> (samples, y, diagnostics) over `n_samples` grid points, as one CasADi function.

    With `varying`, the third input is E (n_e x n_samples): the parameter-only terms of the
    parameters just after each sample (`parametric_map`), so that parameters can change from one
    interval to the next (a fault with an onset) with the same step as the constant run. With
    `drift` its guess follows parameters that move at consecutive samples (`step_functions`): the
    same samples bit for bit wherever no two consecutive samples move.

    xz0 = [x(0); z guess]; U = per grid point the inputs just after it and their jump there (one
    column per sample, `InputTrajectory.at_samples`); P = p. Sample 0 is the network solved for z at
    x(0); each later sample k+1 is one Newton solve, in v = (x_k+1, z_k+1), of the network with the
    input just after t_k+1 together with the trapezoidal rule for x, whose end derivative is taken
    just before the input's jump (docs/model.md#numerical-method). diagnostics has two rows per sample:
    max|g| of the sample, and the Newton steps it took (`NEWTON_LEVELS` + 1: the fallback solve).
    """
    fns = step_functions(model, newton_name, drift=drift)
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
    start = ca.vertcat(xz0[:nx], z_first, f_first, u_first, ca.DM.zeros(fns.interval.size1_in(0) - 2 * nx - nz - nu))
    _, samples, y, r = chained(start, u_all[:, 1:], e_rest)
    return ca.Function(
        f"trapezoid_run_{'varying_' if varying else ''}{'drift_' if drift else ''}{newton_name}",
        [xz0, u_all, p],
        [
            ca.horzcat(ca.vertcat(xz0[:nx], z_first), samples),
            ca.horzcat(y_first, y),
            ca.horzcat(ca.vertcat(r_first, 0), r),
        ],
        ["xz0", "U", "E" if varying else "p"],
        ["samples", "y", "diagnostics"],
    )


def parametric_map(model: Model, n_samples: int = N_SAMPLES) -> ca.Function:
    """P (n_p x n_samples) -> E: the parameter-only terms of each sample's parameters (a varying run's input)."""
    parametric = trapezoid_residual(model).parametric
    return parametric.map("parametric_map", "serial", n_samples, [], [])


RUN_NAME = "trapezoid_run_robust"
VARYING_RUN_NAME = "trapezoid_run_varying_robust"
DRIFT_RUN_NAME = "trapezoid_run_varying_drift_robust"


def run_key_material(model: Model, *modules) -> list[str]:
    """What determines a compiled function built from the step: the model's functions, the code that
    builds the step (this module, newton, base) and `modules`, which build the rest."""
    return [
        model.dae.serialize(),
        model.signals.serialize(),
        f"fast_states={model.fast_states}",
        source_of(sys.modules[__name__], newton, base, *modules),
    ]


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


def _renamed(function: ca.Function, name: str) -> ca.Function:
    """`function` under another name (a loop's steps are named after it: no two libraries clash)."""
    symbols = function.mx_in()
    return ca.Function(name, symbols, function.call(symbols), function.name_in(), function.name_out())


def run_loop(
    model: Model, n_samples: int = N_SAMPLES, varying: bool = False, name: str | None = None, checked: bool = False
) -> loops.Loop:
    """`trapezoid_run_function` as a C loop over the same steps (`fuelsim.solver.loops`): the same
    samples bit for bit, without the copies of CasADi's map (about a fifth of a run).

    Its interface is `trapezoid_run_function`'s, or with `checked` that of fuelsim.casadi's run
    (p, x0, z_guess, U) -> (y, v) (P, the parameters per sample, for a varying run), which fails
    (returns 1) where a sample's Newton solve did not converge or a value is not finite."""
    name = name or trapezoid_run_function(model, n_samples=2, varying=varying, drift=varying).name()
    fns = step_functions(model, drift=varying)
    first, sample = _renamed(fns.first, f"{name}_first"), _renamed(fns.sample, f"{name}_sample")
    interval, parametric = _renamed(fns.interval, f"{name}_interval"), _renamed(fns.parametric, f"{name}_parametric")
    nx, nz, nu, n_p = model.x.numel(), model.z.numel(), model.u.numel(), model.p.numel()
    nv, ny, ne, n = nx + nz, model.signals.size1_out(0), fns.parametric.size1_out(0), n_samples
    n_state = fns.interval.size1_in(0)
    declare, own = loops.own_work(
        {
            "e": ne,
            "cat": nx + nu + ne,
            "s0": n_state,
            "s1": n_state,
            "f": nx,
            "z": nz,
            "rr": 1,
            "vs": nv,
            "ys": ny,
            "ds": 2,
        }
    )
    if checked:
        inputs = [("P", n_p, n) if varying else ("p", n_p, 1), ("x0", nx, 1), ("z_guess", nz, 1), ("U", 2 * nu, n)]
        outputs = [("y", ny, n), ("v", nv, n)]
        where = {"p": "arg[0]", "x0": "arg[1]", "zg": "arg[2]", "U": "arg[3]", "Y": "res[0]", "V": "res[1]", "D": "0"}
    else:
        inputs = [("xz0", nv, 1), ("U", 2 * nu, n), ("E", ne, n) if varying else ("p", n_p, 1)]
        outputs = [("samples", nv, n), ("y", ny, n), ("diagnostics", 2, n)]
        where = {"p": "arg[2]", "x0": "arg[0]", "zg": f"(arg[0] ? arg[0] + {nx} : 0)", "U": "arg[1]",
                 "Y": "res[1]", "V": "res[0]", "D": "res[2]"}  # fmt: skip
    if not varying:
        terms = f"""  a[0] = P; r[0] = e;
  if ({parametric.name()}(a, r, iw, wk, 0)) return 1;"""
        e_k = "e"
    elif checked:  # each sample's terms from its parameters, as the varying library's map gives them
        terms = f"""  a[0] = P + {n_p} * k; r[0] = e;
  if ({parametric.name()}(a, r, iw, wk, 0)) return 1;"""
        e_k = "e"
    else:
        terms, e_k = "", f"P + {ne} * k"
    limit = repr(RESIDUAL_LIMIT)
    check = (
        f"""    if (!(d[0] <= {limit})) return 1;
    for (i = 0; i < {ny}; ++i) if (!(y[i] - y[i] == 0)) return 1;
    for (i = 0; i < {nv}; ++i) if (!(v[i] - v[i] == 0)) return 1;"""
        if checked
        else ""
    )
    body = f"""  const casadi_real *P = {where["p"]}, *x0 = {where["x0"]}, *zg = {where["zg"]}, *U = {where["U"]};
  casadi_real *Y = {where["Y"]}, *V = {where["V"]}, *D = {where["D"]};
  casadi_real *y, *v, *d, *swap;
{declare}
  if (!U || !P || !x0) return 1;
  k = 0;
{terms if not varying or checked else ""}
  for (i = 0; i < {nx}; ++i) cat[i] = x0[i];
  for (i = 0; i < {nu}; ++i) cat[{nx} + i] = U[i];
  memcpy(cat + {nx + nu}, {e_k}, {ne} * sizeof(casadi_real));
  a[0] = zg; a[1] = cat; r[0] = z;
  if ({first.name()}(a, r, iw, wk, 0)) return 1;
  y = Y ? Y : ys; v = V ? V : vs; d = D ? D : ds;
  a[0] = x0; a[1] = z; a[2] = U; a[3] = {e_k}; r[0] = f; r[1] = y; r[2] = rr;
  if ({sample.name()}(a, r, iw, wk, 0)) return 1;
  for (i = 0; i < {nx}; ++i) v[i] = x0[i];
  for (i = 0; i < {nz}; ++i) v[{nx} + i] = z[i];
  d[0] = rr[0]; d[1] = 0;
  {{
{check}
  }}
  memset(s0, 0, {n_state} * sizeof(casadi_real));
  memcpy(s0, v, {nv} * sizeof(casadi_real));
  memcpy(s0 + {nv}, f, {nx} * sizeof(casadi_real));
  memcpy(s0 + {nv + nx}, U, {nu} * sizeof(casadi_real));
  for (k = 1; k < {n}; ++k) {{
{terms if varying and checked else ""}
    y = Y ? Y + {ny} * k : ys; v = V ? V + {nv} * k : vs; d = D ? D + 2 * k : ds;
    a[0] = s0; a[1] = U + {2 * nu} * k; a[2] = {e_k}; r[0] = s1; r[1] = v; r[2] = y; r[3] = d;
    if ({interval.name()}(a, r, iw, wk, 0)) return 1;
{check}
    swap = s0; s0 = s1; s1 = swap;
  }}"""
    steps = [first, sample, interval] + ([parametric] if not varying or checked else [])
    return loops.Loop(name, inputs, outputs, steps, own, body)
