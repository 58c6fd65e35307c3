"""Reverse mode of the trapezoid run: one backward sweep over a run's stored samples (docs/model.md#casadi-functions).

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

from dataclasses import dataclass

import casadi as ca

from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S
from fuelsim.solver import loops
from fuelsim.solver.fast_states import fast_residual
from fuelsim.solver.sensitivities import blocked_mapaccum
from fuelsim.solver.step import trapezoid_residual


@dataclass(frozen=True)
class AdjointSteps:
    """An adjoint sweep's SX functions (named `prefix`_step, _first, _prep, _pull), shared by its C
    loop and its `mapaccum` version, so both give the same bits.

    step(v, u, e, ybar, vbar, xbar, fbar)  -> (xbar_prev, fbar_prev, ebar)   samples n-1 ... 1
    first(v, u, e, ybar, vbar, xbar, fbar) -> (x0bar, ebar)                  sample 0
    prep(p) -> e,   pull(p, ebar) -> pbar = e_p' ebar                        the parametric terms
    ebar: this sample's contribution to the parametric terms' adjoint.
    """

    step: ca.Function
    first: ca.Function
    prep: ca.Function
    pull: ca.Function


def adjoint_steps(model: Model, prefix: str = "adjoint") -> AdjointSteps:
    """The SX functions of the adjoint sweep of `model` (this module's docstring gives the equations)."""
    fr = fast_residual(model) if model.fast_states else None  # (its residual's symbols are r's)
    r = fr.r if fr is not None else trapezoid_residual(model)
    nx, nz, ny = model.x.numel(), model.z.numel(), model.signals.size1_out(0)
    nv = nx + nz
    v, e = r.v, r.e
    fast = bool(model.fast_states)  # the whole residual, handing back to the last sample's v (fast_states)
    ybar, vbar_in = ca.SX.sym("ybar", ny), ca.SX.sym("vbar", nv)
    xbar, fbar = ca.SX.sym("xbar", nv if fast else nx), ca.SX.sym("fbar", nx)
    fy = ca.vertcat(r.f1, r.y1)
    seeded = ca.jtimes(fy, ca.vertcat(v, e), ca.vertcat(fbar, ybar), True)  # [fy_v' ; fy_e'] [fbar; ybar]
    vbar = seeded[:nv] + (xbar if fast else ca.vertcat(xbar, ca.SX.zeros(nz))) + vbar_in
    arguments = [v, r.u1, e, ybar, vbar_in, xbar, fbar]

    if fast:
        mu = -ca.solve(ca.jacobian(fr.trap, v).T, vbar)
        handed = ca.jtimes(fr.trap, ca.vertcat(fr.v0, r.f0, e), mu, True)  # [R_v0'; R_f0'; R_e'] mu
        outputs = [handed[:nv], handed[nv : nv + nx], seeded[nv:] + handed[nv + nx :]]
        outputs = [ca.densify(ca.substitute(m, r.f0, fr.f0)) for m in ca.cse(outputs)]
        step_arguments = [v, ca.vertcat(r.u1, r.jump), e, ybar, vbar_in, xbar, fbar, fr.v0, fr.u0]
        step = ca.Function(f"{prefix}_step", step_arguments, outputs)
    else:
        mu = -ca.solve(ca.jacobian(r.trap, v).T, vbar)
        ebar = seeded[nv:] + ca.jtimes(r.trap, e, mu, True)
        outputs = [ca.densify(m) for m in ca.cse([-mu[:nx], -SAMPLE_TIME_S / 2 * mu[:nx], ebar])]
        step = ca.Function(f"{prefix}_step", arguments, outputs)

    nu = -ca.solve(ca.jacobian(r.g, r.z1).T, vbar[nx:])
    g_bar = ca.jtimes(r.g, ca.vertcat(r.x1, e), nu, True)
    outputs = [ca.densify(m) for m in ca.cse([vbar[:nx] + g_bar[:nx], seeded[nv:] + g_bar[nx:]])]
    first = ca.Function(f"{prefix}_first", arguments, outputs)

    p, e_bar = ca.SX.sym("p", model.p.numel()), ca.SX.sym("ebar", e.numel())
    terms = r.parametric(p)
    prep = ca.Function(f"{prefix}_prep", [p], [ca.densify(terms)])
    pull = ca.Function(f"{prefix}_pull", [p, e_bar], [ca.densify(ca.jtimes(terms, p, e_bar, True))])
    return AdjointSteps(step, first, prep, pull)


def _reversed_columns(n: int) -> ca.DM:
    """The n x n permutation that reverses a matrix's columns (A @ R), as a sparse constant: a
    reversing index list would put one entry per element of the matrix into the generated C."""
    return ca.DM(ca.Sparsity.triplet(n, n, list(range(n)), list(range(n - 1, -1, -1))), 1.0)


def adjoint_name(n_samples: int) -> str:
    return f"fuelsim_adjoint_{n_samples}"


def adjoint_function(model: Model, n_samples: int = N_SAMPLES) -> ca.Function:
    """The adjoint sweep of a run of `n_samples` samples, as one CasADi function (with `mapaccum`: the
    version CasADi's virtual machine runs; `adjoint_loop` is the compiled one).

    (V, U, p, YB, VB) -> (pbar [n_p], x0bar [nx])

    V (nv x n) are the run's samples [x; z], U (2 nu x n) its inputs (`InputTrajectory.at_samples`),
    p its parameters, YB (ny x n) and VB (nv x n) the seeds on the signals and the samples; the
    results are sum_k YB_k . dy_k + VB_k . dv_k differentiated along p and the initial state x(0).
    """
    steps = adjoint_steps(model)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    nv, ny, ne = nx + nz, model.signals.size1_out(0), trapezoid_residual(model).e.numel()
    V, U = ca.MX.sym("V", nv, n_samples), ca.MX.sym("U", 2 * nu, n_samples)
    YB, VB = ca.MX.sym("YB", ny, n_samples), ca.MX.sym("VB", nv, n_samples)
    fast = bool(model.fast_states)  # its step takes the jump and the last sample, and hands back a whole vbar
    nh = nv if fast else nx
    if fast:
        before = ca.horzcat(ca.MX.zeros(nv + nu, 1), ca.vertcat(V, U[:nu, :])[:, :-1])
        columns = ca.vertcat(V, U[:nu, :], YB, VB, U[nu:, :], before)
    else:
        columns = ca.vertcat(V, U[:nu, :], YB, VB)
    backwards = ca.mtimes(columns[:, 1:], _reversed_columns(n_samples - 1))  # samples n-1, ..., 1

    def at(column, e, carried, first=False):  # a sample's step arguments: its value and inputs, e, its seeds,
        # what is handed back (and with fast states, for a step, the jump and the last sample's v and u)
        v, u, ybar = column[:nv], column[nv : nv + nu], column[nv + nu : nv + nu + ny]
        vbar = column[nv + nu + ny : 2 * nv + nu + ny]
        rest = column[2 * nv + nu + ny :]
        if fast and not first:
            u = ca.vertcat(u, rest[:nu])
            return v, u, e, ybar, vbar, carried[:nh], carried[nh : nh + nx], rest[nu : nu + nv], rest[nu + nv :]
        return v, u, e, ybar, vbar, carried[:nh], carried[nh : nh + nx]

    carried, column = ca.MX.sym("carried", nh + nx + ne), ca.MX.sym("column", columns.size1())
    e = ca.MX.sym("e", ne)
    x_prev, f_prev, ebar = steps.step(*at(column, e, carried))
    interval = ca.Function(
        "adjoint_interval", [carried, column, e], [ca.vertcat(x_prev, f_prev, carried[nh + nx :] + ebar)]
    )
    p = ca.MX.sym("p", model.p.numel())
    ev = steps.prep(p)
    chained = blocked_mapaccum(interval, n_samples - 1, n_repeated=1)  # e the same every interval
    (last,) = chained.call([ca.DM.zeros(nh + nx + ne), backwards, ev])
    x0bar, ebar0 = steps.first(*at(columns[:, 0], ev, last, first=True))
    pbar = steps.pull(p, last[nh + nx :] + ebar0)
    names = ["V", "U", "p", "YB", "VB"]
    return ca.Function(adjoint_name(n_samples), [V, U, p, YB, VB], [pbar, x0bar], names, ["pbar", "x0bar"])


def adjoint_loop(model: Model, n_samples: int, name: str | None = None, interface: str = "sweep") -> loops.Loop:
    """The adjoint sweep as a C loop (`fuelsim.solver.loops`), the same steps as `adjoint_function`.

    interface "sweep": `adjoint_function`'s inputs and outputs; "adj": a constant run's adj1_
    function (p, x0, z_guess, U, out_y, out_v, adj_y, adj_v) -> (adj_p, adj_x0, adj_z_guess, adj_U),
    the nominal samples out_v, nothing flowing to z_guess and U (fuelsim.solver.differentiable)."""
    name = name or adjoint_name(n_samples)
    steps = adjoint_steps(model, prefix=name)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    nv, ny, ne, n_p, n = (
        nx + nz,
        model.signals.size1_out(0),
        trapezoid_residual(model).e.numel(),
        model.p.numel(),
        n_samples,
    )
    if interface == "adj":
        inputs = [("p", n_p, 1), ("x0", nx, 1), ("z_guess", nz, 1), ("U", 2 * nu, n), ("out_y", ny, n)]
        inputs += [("out_v", nv, n), ("adj_y", ny, n), ("adj_v", nv, n)]
        outputs = [("adj_p", n_p, 1), ("adj_x0", nx, 1), ("adj_z_guess", nz, 1), ("adj_U", 2 * nu, n)]
        where = {"V": "arg[5]", "U": "arg[3]", "p": "arg[0]", "YB": "arg[6]", "VB": "arg[7]"}
        clear = f"""  if (res[2]) memset(res[2], 0, {nz} * sizeof(casadi_real));
  if (res[3]) memset(res[3], 0, {2 * nu * n} * sizeof(casadi_real));
"""
    else:
        inputs = [("V", nv, n), ("U", 2 * nu, n), ("p", n_p, 1), ("YB", ny, n), ("VB", nv, n)]
        outputs = [("pbar", n_p, 1), ("x0bar", nx, 1)]
        where = {"V": "arg[0]", "U": "arg[1]", "p": "arg[2]", "YB": "arg[3]", "VB": "arg[4]"}
        clear = ""
    # with fast states the whole vbar is handed back, and a step takes the last sample's v and u
    nh = nv if model.fast_states else nx
    last = f" a[7] = V + {nv} * (k - 1); a[8] = U + {2 * nu} * (k - 1);" if model.fast_states else ""
    declare, at = loops.own_work(
        {"e": ne, "acc": ne, "eb": ne, "xb": nh, "fb": nx, "xb1": nh, "fb1": nx, "x0b": nx, "pb": n_p}
    )
    yb, vb = loops.pointer("YB", ny), loops.pointer("VB", nv)
    body = f"""  const casadi_real *V = {where["V"]}, *U = {where["U"]}, *p = {where["p"]};
  const casadi_real *YB = {where["YB"]}, *VB = {where["VB"]};
{declare}
  if (!V || !U || !p) return 1;
  a[0] = p; r[0] = e;
  if ({steps.prep.name()}(a, r, iw, wk, 0)) return 1;
  memset(acc, 0, {ne} * sizeof(casadi_real));
  memset(xb, 0, {nh} * sizeof(casadi_real));
  memset(fb, 0, {nx} * sizeof(casadi_real));
  for (k = {n - 1}; k >= 1; --k) {{
    a[0] = V + {nv} * k; a[1] = U + {2 * nu} * k; a[2] = e; a[3] = {yb}; a[4] = {vb}; a[5] = xb; a[6] = fb;{last}
    r[0] = xb1; r[1] = fb1; r[2] = eb;
    if ({steps.step.name()}(a, r, iw, wk, 0)) return 1;
    for (i = 0; i < {ne}; ++i) acc[i] += eb[i];
    memcpy(xb, xb1, {nh} * sizeof(casadi_real));
    memcpy(fb, fb1, {nx} * sizeof(casadi_real));
  }}
  k = 0;
  a[0] = V; a[1] = U; a[2] = e; a[3] = {yb}; a[4] = {vb}; a[5] = xb; a[6] = fb;
  r[0] = x0b; r[1] = eb;
  if ({steps.first.name()}(a, r, iw, wk, 0)) return 1;
  for (i = 0; i < {ne}; ++i) acc[i] += eb[i];
  a[0] = p; a[1] = acc; r[0] = pb;
  if ({steps.pull.name()}(a, r, iw, wk, 0)) return 1;
  if (res[0]) memcpy(res[0], pb, {n_p} * sizeof(casadi_real));
  if (res[1]) memcpy(res[1], x0b, {nx} * sizeof(casadi_real));
{clear}"""
    return loops.Loop(name, inputs, outputs, [steps.prep, steps.step, steps.first, steps.pull], at, body)
