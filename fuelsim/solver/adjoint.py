"""Reverse mode of the trapezoid run: one backward sweep over a run's stored samples (docs/model.md 6.8).

The run is the chain of the step's converged equations (fuelsim.solver.sensitivities states them in
forward mode): sample 0 solves g(x0, z0, u0, e) = 0, sample k+1 solves trap(v_k+1; x_k, f_k, e) = 0,
and every sample gives f_k = f(v_k, u_k, e) and y_k = y(v_k, u_k, e). For the seeds ybar_k (on the
signals) and vbar_k (on the samples), the sweep from the last sample to the first carries the
adjoints of x_k and f_k, which the next interval's equations hand back:

    vbar   = y_v' ybar_k + f_v' fbar_k + [xbar_k; 0] + vbar_k     (what sample k is worth)
    mu     = -trap_v'^-1 vbar                                      (its interval's equations)
    xbar_k-1 = -mu_x,   fbar_k-1 = -dt/2 mu_x,   ebar += y_e' ybar_k + f_e' fbar_k + trap_e' mu

and at sample 0, with nu = -g_z'^-1 vbar_z, x0bar = vbar_x + g_x' nu and ebar += g_e' nu. Then
pbar = e_p' ebar (and x0bar, for a run whose initial state is an input). It is the transpose of
the forward sweep, the same linearisation (the jump correction held), so the two agree to rounding;
its cost does not depend on the number of parameters: about one run.
"""

from __future__ import annotations

import casadi as ca

from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S
from fuelsim.solver.sensitivities import BLOCK_INTERVALS, blocked_mapaccum
from fuelsim.solver.step import trapezoid_residual


def adjoint_steps(model: Model) -> tuple[ca.Function, ca.Function]:
    """(first, step) as SX functions of a stored sample, its seeds and the adjoints handed back.

    step(v, u, e, ybar, vbar, xbar, fbar)  -> (xbar_prev, fbar_prev, ebar)   samples 1 ... n-1
    first(v, u, e, ybar, vbar, xbar, fbar) -> (x0bar, ebar)                  sample 0
    ebar: this sample's contribution to the parametric terms' adjoint.
    """
    r = trapezoid_residual(model)
    nx, nz, ny = model.x.numel(), model.z.numel(), model.signals.size1_out(0)
    nv = nx + nz
    v, e = r.v, r.e
    ybar, vbar_in = ca.SX.sym("ybar", ny), ca.SX.sym("vbar", nv)
    xbar, fbar = ca.SX.sym("xbar", nx), ca.SX.sym("fbar", nx)
    fy = ca.vertcat(r.f1, r.y1)
    seeded = ca.jtimes(fy, ca.vertcat(v, e), ca.vertcat(fbar, ybar), True)  # [fy_v' ; fy_e'] [fbar; ybar]
    vbar = seeded[:nv] + ca.vertcat(xbar, ca.SX.zeros(nz)) + vbar_in
    arguments = [v, r.u1, e, ybar, vbar_in, xbar, fbar]

    mu = -ca.solve(ca.jacobian(r.trap, v).T, vbar)
    ebar = seeded[nv:] + ca.jtimes(r.trap, e, mu, True)
    step = ca.Function("adjoint_step", arguments, ca.cse([-mu[:nx], -SAMPLE_TIME_S / 2 * mu[:nx], ebar]))

    nu = -ca.solve(ca.jacobian(r.g, r.z1).T, vbar[nx:])
    g_bar = ca.jtimes(r.g, ca.vertcat(r.x1, e), nu, True)
    first = ca.Function("adjoint_first", arguments, ca.cse([vbar[:nx] + g_bar[:nx], seeded[nv:] + g_bar[nx:]]))
    return first, step


def _reversed_columns(n: int) -> ca.DM:
    """The n x n permutation that reverses a matrix's columns (A @ R), as a sparse constant: a
    reversing index list would put one entry per element of the matrix into the generated C."""
    return ca.DM(ca.Sparsity.triplet(n, n, list(range(n)), list(range(n - 1, -1, -1))), 1.0)


def adjoint_function(model: Model, n_samples: int = N_SAMPLES, varying: bool = False) -> ca.Function:
    """The adjoint sweep of a run of `n_samples` samples, as one CasADi function.

    constant: (V, U, p, YB, VB) -> (pbar [n_p], x0bar [nx])
    varying:  (V, U, P, YB, VB) -> (Pbar [n_p x n], x0bar [nx])

    V (nv x n) are the run's samples [x; z], U (2 nu x n) its inputs (`InputTrajectory.at_samples`),
    p its parameters (P: per sample, n_p x n), YB (ny x n) and VB (nv x n) the seeds on the signals
    and the samples; the results are sum_k YB_k . dy_k + VB_k . dv_k differentiated along p (or each
    sample's parameters) and the initial state x(0).
    """
    first, step = adjoint_steps(model)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    nv, ny = nx + nz, model.signals.size1_out(0)
    parametric = trapezoid_residual(model).parametric
    ne = parametric.size1_out(0)
    V, U = ca.MX.sym("V", nv, n_samples), ca.MX.sym("U", 2 * nu, n_samples)
    YB, VB = ca.MX.sym("YB", ny, n_samples), ca.MX.sym("VB", nv, n_samples)
    columns = ca.vertcat(V, U[:nu, :], YB, VB)
    backwards = ca.mtimes(columns[:, 1:], _reversed_columns(n_samples - 1))  # samples n-1, ..., 1

    def at(column, e, carried):  # a sample's step arguments: its value and inputs, e, its seeds, what is handed back
        v, u, ybar, vbar = column[:nv], column[nv : nv + nu], column[nv + nu : nv + nu + ny], column[nv + nu + ny :]
        return v, u, e, ybar, vbar, carried[:nx], carried[nx : 2 * nx]

    carried, column, e = (
        ca.MX.sym("carried", 2 * nx + (0 if varying else ne)),
        ca.MX.sym("column", columns.size1()),
        ca.MX.sym("e", ne),
    )
    x_prev, f_prev, ebar = step(*at(column, e, carried))
    if varying:
        P = ca.MX.sym("P", model.p.numel(), n_samples)
        E = parametric.map(n_samples)(P)
        interval = ca.Function("adjoint_interval", [carried, column, e], [ca.vertcat(x_prev, f_prev), ebar])
        chained = interval.mapaccum("adjoint_intervals", n_samples - 1, [0], [0], {"base": BLOCK_INTERVALS})
        ends, ebars = chained(ca.DM.zeros(2 * nx), backwards, ca.mtimes(E[:, 1:], _reversed_columns(n_samples - 1)))
        last = ends[:, -1]
        x0bar, ebar0 = first(*at(columns[:, 0], E[:, 0], last))
        Ebar = ca.horzcat(ebar0, ca.mtimes(ebars, _reversed_columns(n_samples - 1)))
        p1, eb1 = ca.MX.sym("p", model.p.numel()), ca.MX.sym("ebar", ne)
        pullback = ca.Function("parametric_adjoint", [p1, eb1], [ca.jtimes(parametric(p1), p1, eb1, True)])
        Pbar = pullback.map(n_samples)(P, Ebar)
        name, inputs, names = f"fuelsim_adjoint_varying_{n_samples}", [V, U, P, YB, VB], ["V", "U", "P", "YB", "VB"]
        return ca.Function(name, inputs, [Pbar, x0bar], names, ["Pbar", "x0bar"])
    p = ca.MX.sym("p", model.p.numel())
    ev = parametric(p)
    interval = ca.Function(
        "adjoint_interval", [carried, column, e], [ca.vertcat(x_prev, f_prev, carried[2 * nx :] + ebar)]
    )
    chained = blocked_mapaccum(interval, n_samples - 1, n_repeated=1)  # e the same every interval
    (last,) = chained.call([ca.DM.zeros(2 * nx + ne), backwards, ev])
    x0bar, ebar0 = first(*at(columns[:, 0], ev, last))
    pbar = ca.jtimes(ev, p, last[2 * nx :] + ebar0, True)
    name, inputs, names = f"fuelsim_adjoint_{n_samples}", [V, U, p, YB, VB], ["V", "U", "p", "YB", "VB"]
    return ca.Function(name, inputs, [pbar, x0bar], names, ["pbar", "x0bar"])
