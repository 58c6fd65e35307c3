"""Forward sensitivities of the trapezoid run: tangent sweeps over a run's stored samples (docs/model.md#sensitivities).

A run's samples v_k = [x_k; z_k] are computed once (the plain compiled run, with its checks); the
derivatives along the columns of a seed matrix then follow from one sweep over them, each step
differentiating its own converged equations at the stored point (the implicit function theorem on
the trapezoid residual and g = 0):

    trap_v dv = -(trap_x0 dx0 + trap_f0 df0 + trap_e dE)    dE = e_p S: the hoisted parameter terms
    df = f_v dv + f_e dE,   dy = y_v dv + y_e dE,

and the first sample g(x0, z0, u0, e) = 0 likewise with dx0 = Sx0, the initial state's direction.
`trap_v` is the step's own Jacobian, so the linear solves are generated for its sparsity as in the
run. The input's jump correction c (docs/model.md#numerical-method) is held at its value: its parameter derivative is
of second order in the 5 ms step and below 1e-9 of every column (tests/solver/test_sensitivities.py).

A sweep costs about what the run costs for 3 columns (no Newton: the samples are given), so the run
and its sensitivities cost what the old single pass did, and the same sweep serves
`Solver.sensitivities`, the compiled Jacobians of `fuelsim.casadi` and any column count: k columns
run in chunks of the compiled widths (`chunks`), each width compiled once and cached.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES, SAMPLE_TIME_S
from fuelsim.solver import loops
from fuelsim.solver.fast_states import fast_residual
from fuelsim.solver.step import evaluate, parametric_map, run_key_material, trapezoid_residual

# The compiled sweep widths: k columns run as whole chunks of 16 and one chunk of the smallest
# width that holds the rest, so a request pays for at most a few padded columns.
TANGENT_WIDTHS = (1, 2, 3, 4, 6, 8, 12, 16)


def chunks(k: int) -> list[tuple[int, int]]:
    """(first column, width) of the sweeps that give `k` columns (the last padded with zeros)."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise ParameterError(f"sensitivities of {k!r} columns; give at least one")
    widest = TANGENT_WIDTHS[-1]
    out = [(start, widest) for start in range(0, k - k % widest, widest)]
    if k % widest:
        out.append((k - k % widest, next(w for w in TANGENT_WIDTHS if w >= k % widest)))
    return out


def sweep_cost(k: int) -> float:
    """The cost of `k` tangent columns in runs (a run = 1), as measured (bench/gradients.py): each
    chunk about 0.45 plus 0.25 per column of its width; an adjoint sweep costs about 0.7."""
    return sum(0.45 + 0.25 * width for _, width in chunks(k))


ADJOINT_COST = 0.7  # one adjoint sweep, in runs (bench/gradients.py)


@dataclass(frozen=True)
class TangentSteps:
    """A tangent sweep's SX functions (named `prefix`_first, _step, _prep), shared by its C loop
    and its `mapaccum` version, so both give the same bits.

    first(x0, z0, u0, e, Sx0, dE) -> (Sv0, Sf0, dY0)    sample 0; Sv0 = [Sx0; Sz0]
    step(v1, u1, e, Sx0, Sf0, dE) -> (Sv1, Sf1, dY1)    sample k+1 from sample k's Sx, Sf
        (fast states: step(v1, [u1; jump], e, Sv0, Sf0, dE, v0, u0), from sample k's Sv, Sf and v, u)
    prep(p, S) -> (e, dE)                              a constant run's terms and their directions
    """

    first: ca.Function
    step: ca.Function
    prep: ca.Function


def tangent_steps(model: Model, k: int, prefix: str = "tangent") -> TangentSteps:
    """The SX functions of a `k`-column tangent sweep of `model` (docs/model.md#sensitivities)."""
    fr = fast_residual(model) if model.fast_states else None  # (its residual's symbols are r's)
    r = fr.r if fr is not None else trapezoid_residual(model)
    nx = model.x.numel()
    ne = r.e.numel()
    v = r.v
    sx0, sf0 = ca.SX.sym("Sx0", nx, k), ca.SX.sym("Sf0", nx, k)
    de = ca.SX.sym("dE", ne, k)
    dt = SAMPLE_TIME_S

    # Directional derivatives (forward mode, one sweep per column) instead of full Jacobians times
    # the seeds: the hoisted terms e number about a hundred, the columns at most 16.
    fy = ca.vertcat(r.f1, r.y1)
    if model.fast_states:  # the whole residual, c included, from the last sample's Sv0 (fuelsim.solver.fast_states)
        sv0 = ca.SX.sym("Sv0", fr.v0.numel(), k)
        incoming = ca.jtimes(fr.trap, ca.vertcat(fr.v0, r.f0, r.e), ca.vertcat(sv0, sf0, de))
        sv1 = -ca.solve(ca.jacobian(fr.trap, v), incoming)
        dfy = ca.jtimes(fy, ca.vertcat(v, r.e), ca.vertcat(sv1, de))
        outputs = [ca.densify(ca.substitute(m, r.f0, fr.f0)) for m in ca.cse([sv1, dfy[:nx, :], dfy[nx:, :]])]
        arguments = [v, ca.vertcat(r.u1, r.jump), r.e, sv0, sf0, de, fr.v0, fr.u0]
        step = ca.Function(f"{prefix}_step", arguments, outputs)
    else:
        trap_v = ca.jacobian(r.trap, v)
        # trap's x-row is x1 - x0 - dt/2 (f0 + f1 + c): its x0 and f0 derivatives are -1 and -dt/2.
        incoming = ca.vertcat(-sx0 - dt / 2 * sf0, ca.SX.zeros(model.z.numel(), k)) + ca.jtimes(r.trap, r.e, de)
        sv1 = -ca.solve(trap_v, incoming)
        dfy = ca.jtimes(fy, ca.vertcat(v, r.e), ca.vertcat(sv1, de))
        outputs = [ca.densify(m) for m in ca.cse([sv1, dfy[:nx, :], dfy[nx:, :]])]
        step = ca.Function(f"{prefix}_step", [v, r.u1, r.e, sx0, sf0, de], outputs)

    g_z = ca.jacobian(r.g, r.z1)
    sz0 = -ca.solve(g_z, ca.jtimes(r.g, ca.vertcat(r.x1, r.e), ca.vertcat(sx0, de)))
    dfy0 = ca.jtimes(fy, ca.vertcat(v, r.e), ca.vertcat(sx0, sz0, de))
    outputs = [ca.densify(m) for m in ca.cse([ca.vertcat(sx0, sz0), dfy0[:nx, :], dfy0[nx:, :]])]
    first = ca.Function(f"{prefix}_first", [r.x1, r.z1, r.u1, r.e, sx0, de], outputs)

    p, seeds = ca.SX.sym("p", model.p.numel()), ca.SX.sym("S", model.p.numel(), k)
    e = r.parametric(p)
    prep = ca.Function(f"{prefix}_prep", [p, seeds], [ca.densify(e), ca.densify(ca.mtimes(ca.jacobian(e, p), seeds))])
    return TangentSteps(first, step, prep)


BLOCK_INTERVALS = 80


def blocked_mapaccum(step: ca.Function, n: int, n_repeated: int) -> ca.Function:
    """step(state, w, c1, ..) chained over n intervals: (state0, W, c1, ..) -> (final state, outputs...),
    the outputs after the state one column per interval (the intermediate states are not kept).

    The last `n_repeated` inputs are the same for every interval. They are repeated inside blocks of
    `BLOCK_INTERVALS` intervals rather than for the whole run: a whole-run copy of the ~500 seed
    values per interval is 23 MB of memory traffic, which cost more than the sensitivities themselves.
    """
    block = min(BLOCK_INTERVALS, n)
    inner = step.mapaccum("block_intervals", block, [0], [0])
    state, w = ca.MX.sym("state", step.size1_in(0)), ca.MX.sym("W", step.size1_in(1), block)
    constants = [ca.MX.sym(f"c{i}", step.sparsity_in(2 + i)) for i in range(n_repeated)]
    outs = inner.call([state, w, *(ca.repmat(c, 1, block) for c in constants)])
    last = ca.Function("block", [state, w, *constants], [outs[0][:, -1], *outs[1:]])
    n_blocks, rest = divmod(n, block)
    outer = last.mapaccum("blocks", n_blocks, [0], [0])
    state0, w_all = ca.MX.sym("state0", step.size1_in(0)), ca.MX.sym("W", step.size1_in(1), n)
    consts = [ca.MX.sym(f"k{i}", step.sparsity_in(2 + i)) for i in range(n_repeated)]
    reps = [ca.repmat(c, 1, n_blocks) for c in consts]
    ends, *outs = outer.call([state0, w_all[:, : n_blocks * block], *reps])
    final, pieces = ends[:, -1], [[o] for o in outs]
    if rest:
        tail = step.mapaccum("tail_intervals", rest, [0], [0])
        tail_ends, *tail_outs = tail.call(
            [final, w_all[:, n_blocks * block :], *(ca.repmat(c, 1, rest) for c in consts)]
        )
        final = tail_ends[:, -1]
        for piece, extra in zip(pieces, tail_outs, strict=True):
            piece.append(extra)
    return ca.Function("chained", [state0, w_all, *consts], [final, *(ca.horzcat(*piece) for piece in pieces)])


def tangent_function(model: Model, k: int, n_samples: int = N_SAMPLES, varying: bool = False) -> ca.Function:
    """The tangent sweep of `k` columns over a run of `n_samples` samples, as one CasADi function
    (with `mapaccum`: the version CasADi's virtual machine runs; `tangent_loop` is the compiled one).

    constant:  (V, U, p, S, Sx0)  -> (dY, dV)      S: parameters x k seeds, p: the parameters
    varying:   (V, U, E, dE, Sx0) -> (dY, dV)      E: the parametric terms per sample (ne x n),
                                                   dE: their derivative along the k directions per
                                                   sample (ne k x n, each column ne x k column-major)

    V (nv x n) are the run's samples [x; z], U (2 nu x n) its inputs (`InputTrajectory.at_samples`,
    of which the values just after each sample are used), Sx0 (nx x k) d x(0) / d theta. Column c of
    dY (n ny x k) is d y / d theta_c with y the n x ny signals stacked column by column (sample i
    of signal j at i + n j), of dV (n nv x k) d v' / d theta_c likewise: the layout of a Jacobian.
    """
    steps = tangent_steps(model, k)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    nv, ne = nx + nz, trapezoid_residual(model).e.numel()
    fast = bool(model.fast_states)  # its sweep carries the whole Sv and takes each interval's both ends
    ns = nv if fast else nx
    state, column = ca.MX.sym("state", (ns + nx) * k), ca.MX.sym("column", 2 * nv + 3 * nu if fast else nv + nu)
    e, de = ca.MX.sym("e", ne), ca.MX.sym("dE", ne * k)
    sx, sf = ca.reshape(state[: ns * k], ns, k), ca.reshape(state[ns * k :], nx, k)
    ends = [column[nv + 2 * nu : 2 * nv + 2 * nu], column[2 * nv + 2 * nu :]] if fast else []
    u1 = column[nv : nv + 2 * nu] if fast else column[nv:]
    sv1, sf1, dy1 = steps.step(column[:nv], u1, e, sx, sf, ca.reshape(de, ne, k), *ends)
    carried = ca.vertcat(ca.vec(sv1[:ns, :]), ca.vec(sf1))
    interval = ca.Function("tangent_interval", [state, column, e, de], [carried, ca.vec(dy1), ca.vec(sv1)])
    V, U = ca.MX.sym("V", nv, n_samples), ca.MX.sym("U", 2 * nu, n_samples)
    sx0 = ca.MX.sym("Sx0", nx, k)
    columns = ca.vertcat(V[:, 1:], U[:, 1:], V[:, :-1], U[:nu, :-1]) if fast else ca.vertcat(V[:, 1:], U[:nu, 1:])
    if varying:
        E, dE = ca.MX.sym("E", ne, n_samples), ca.MX.sym("dE", ne * k, n_samples)
        inputs, names = [V, U, E, dE, sx0], ["V", "U", "E", "dE", "Sx0"]
        e0, de0 = E[:, 0], ca.reshape(dE[:, 0], ne, k)
        chained = interval.mapaccum("tangent_intervals", n_samples - 1, [0], [0], {"base": BLOCK_INTERVALS})
        rest = (E[:, 1:], dE[:, 1:])
    else:
        p, seeds = ca.MX.sym("p", model.p.numel()), ca.MX.sym("S", model.p.numel(), k)
        inputs, names = [V, U, p, seeds, sx0], ["V", "U", "p", "S", "Sx0"]
        e0, de0 = steps.prep(p, seeds)
        chained = blocked_mapaccum(interval, n_samples - 1, n_repeated=2)  # e and dE the same every interval
        rest = (e0, ca.vec(de0))
    sv0, sf0, dy0 = steps.first(V[:nx, 0], V[nx:, 0], U[:nu, 0], e0, sx0, de0)
    start = ca.vertcat(ca.vec(sv0[:ns, :]) if fast else ca.vec(sx0), ca.vec(sf0))
    _, dy, dv = chained(start, columns, *rest)
    dy, dv = ca.horzcat(ca.vec(dy0), dy), ca.horzcat(ca.vec(sv0), dv)  # sample j's ny x k (nv x k) in column j
    ny = model.signals.size1_out(0)
    outputs = [ca.reshape(dy.T, n_samples * ny, k), ca.reshape(dv.T, n_samples * nv, k)]
    return ca.Function(tangent_name(k, n_samples, varying), inputs, outputs, names, ["dY", "dV"])


def tangent_name(k: int, n_samples: int, varying: bool) -> str:
    return f"fuelsim_tangent{'_varying' if varying else ''}{k}_{n_samples}"


def tangent_loop(
    model: Model, k: int, n_samples: int, varying: bool, name: str | None = None, interface: str = "sweep"
) -> loops.Loop:
    """The tangent sweep as a C loop (`fuelsim.solver.loops`), the same steps as `tangent_function`.

    interface "sweep": `tangent_function`'s inputs and outputs; "fwd": a constant run's fwd1_
    function (p, x0, z_guess, U, out_y, out_v, fwd_p, fwd_x0, fwd_z_guess, fwd_U) -> (fwd_y, fwd_v),
    one column, the nominal samples out_v (fuelsim.solver.differentiable)."""
    name = name or tangent_name(k, n_samples, varying)
    steps = tangent_steps(model, k, prefix=name)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    nv, ne, ny, n_p = nx + nz, trapezoid_residual(model).e.numel(), model.signals.size1_out(0), model.p.numel()
    n = n_samples
    if interface == "fwd":
        names = ["p", "x0", "z_guess", "U"]
        shapes = [(n_p, 1), (nx, 1), (nz, 1), (2 * nu, n)]
        inputs = [*((a, *b) for a, b in zip(names, shapes, strict=True)), ("out_y", ny, n), ("out_v", nv, n)]
        inputs += [(f"fwd_{a}", *b) for a, b in zip(names, shapes, strict=True)]
        outputs = [("fwd_y", ny, n), ("fwd_v", nv, n)]  # one column: sample j's derivatives in column j
        where = {"V": "arg[5]", "U": "arg[3]", "p": "arg[0]", "S": "arg[6]", "Sx0": "arg[7]"}
        stacked = False
    elif varying:
        inputs = [("V", nv, n), ("U", 2 * nu, n), ("E", ne, n), ("dE", ne * k, n), ("Sx0", nx, k)]
        outputs = [("dY", n * ny, k), ("dV", n * nv, k)]
        where = {"V": "arg[0]", "U": "arg[1]", "E": "arg[2]", "dE": "arg[3]", "Sx0": "arg[4]"}
        stacked = True
    else:
        inputs = [("V", nv, n), ("U", 2 * nu, n), ("p", n_p, 1), ("S", n_p, k), ("Sx0", nx, k)]
        outputs = [("dY", n * ny, k), ("dV", n * nv, k)]
        where = {"V": "arg[0]", "U": "arg[1]", "p": "arg[2]", "S": "arg[3]", "Sx0": "arg[4]"}
        stacked = True
    # own work: the carried Sx and Sf (and Sf's next), scratch for absent outputs, a constant run's e and
    # dE; with fast states the carried Sx is the whole Sv, and each step also takes the last sample
    fast = bool(model.fast_states)
    ns = nv if fast else nx
    layout = {"sx": ns * k, "sf": nx * k, "sf1": nx * k, "ys": ny * k, "vs": nv * k}
    declare, at = loops.own_work(layout if varying else layout | {"e": ne, "de": ne * k})
    e_k, de_k = ("e", "de") if not varying else (loops.pointer(where["E"], ne), loops.pointer(where["dE"], ne * k))
    prep = (
        ""
        if varying
        else f"""  a[0] = {where["p"]}; a[1] = {where["S"]}; r[0] = e; r[1] = de;
  if ({steps.prep.name()}(a, r, iw, wk, 0)) return 1;
"""
    )
    # each sample's derivatives (ny x k, nv x k) into the output: contiguous (fwd) or stacked per column
    if stacked:
        y_at, v_at = f"k + {n} * i + {n * ny} * c", f"k + {n} * i + {n * nv} * c"
        store = f"""    if (dY) for (c = 0; c < {k}; ++c) for (i = 0; i < {ny}; ++i) dY[{y_at}] = ys[i + {ny} * c];
    if (dV) for (c = 0; c < {k}; ++c) for (i = 0; i < {nv}; ++i) dV[{v_at}] = sv[i + {nv} * c];"""
        sample_out, state_out = "ys", "vs"
    else:
        store = ""
        sample_out, state_out = f"(dY ? dY + {ny * k} * k : ys)", f"(dV ? dV + {nv * k} * k : vs)"
    copy = f"for (c = 0; c < {k}; ++c) for (i = 0; i < {ns}; ++i) sx[i + {ns} * c] = sv[i + {nv} * c];"
    last = f" a[6] = V + {nv} * (k - 1); a[7] = U + {2 * nu} * (k - 1);" if fast else ""
    body = f"""  const casadi_real *V = {where["V"]}, *U = {where["U"]}, *Sx0 = {where["Sx0"]};
  casadi_real *dY = res[0], *dV = res[1], *sv;
{declare}
  if (!V || !U) return 1;
{prep}  for (i = 0; i < {nx * k}; ++i) sx[i] = Sx0 ? Sx0[i] : 0;
  for (k = 0; k < {n}; ++k) {{
    sv = {state_out};
    r[0] = sv; r[1] = k ? sf1 : sf; r[2] = {sample_out};
    if (k == 0) {{
      a[0] = V; a[1] = V + {nx}; a[2] = U; a[3] = {e_k}; a[4] = sx; a[5] = {de_k};
      if ({steps.first.name()}(a, r, iw, wk, 0)) return 1;
    }} else {{
      a[0] = V + {nv} * k; a[1] = U + {2 * nu} * k; a[2] = {e_k}; a[3] = sx; a[4] = sf; a[5] = {de_k};{last}
      if ({steps.step.name()}(a, r, iw, wk, 0)) return 1;
      {"" if fast else copy}
      memcpy(sf, sf1, {nx * k} * sizeof(casadi_real));
    }}
    {copy if fast else ""}
{store}
  }}"""
    used = [steps.first, steps.step] if varying else [steps.prep, steps.first, steps.step]
    return loops.Loop(name, inputs, outputs, used, at, body)


def parametric_directions_map(model: Model, k: int, n_samples: int = N_SAMPLES) -> ca.Function:
    """(P, D) -> dE: per sample, the parametric terms' derivative along that sample's k parameter
    directions (P: n_p x n_samples; D: n_p k x n_samples, each column a flattened n_p x k matrix)."""
    parametric = trapezoid_residual(model).parametric
    p = ca.MX.sym("p", model.p.numel())
    d = ca.MX.sym("d", model.p.numel() * k)
    de = ca.jtimes(parametric(p), p, ca.reshape(d, model.p.numel(), k))
    one = ca.Function("parametric_directions", [p, d], [ca.vec(de)])
    return one.map(f"parametric_directions{k}_map", "serial", n_samples, [], [])


def tangent_kernels(
    model: Model, width: int, n_samples: int = N_SAMPLES, varying: bool = False, compile: bool = True
) -> dict[str, ca.Function]:
    """The sweep of `width` columns ("tangent") and, for a varying run, the map of its parametric
    terms ("parametric") and their directions ("directions"): compiled into one cached library (the
    sweep as a C loop, `tangent_loop`), or CasADi's VM without `compile` or a compiler."""
    maps = {}
    if varying:
        maps = {
            "directions": parametric_directions_map(model, width, n_samples),
            "parametric": parametric_map(model, n_samples),
        }
    if compile:
        name, material = tangent_library(model, width, n_samples, varying)
        built = loops.compiled(
            name,
            material,
            lambda: (list(maps.values()), [tangent_loop(model, width, n_samples, varying)]),
            [name, *(f.name() for f in maps.values())],
        )
        if built is not None:
            return {"tangent": built[name], **{key: built[f.name()] for key, f in maps.items()}}
    return {"tangent": tangent_function(model, width, n_samples, varying), **maps}


# The names of the tangent sweeps' cached libraries (`tangent_library`), for `fuelsim cache info`.
TANGENT_LIBRARY = re.compile(r"fuelsim_tangent(?P<varying>_varying)?(?P<width>[0-9]+)_(?P<n_samples>[0-9]+)")


def tangent_library(model: Model, width: int, n_samples: int = N_SAMPLES, varying: bool = False) -> tuple[str, list]:
    """(name, key material) of the cached library of `tangent_kernels(model, width, n_samples, varying)`."""
    material = [*run_key_material(model, sys.modules[__name__], loops), f"width={width}", f"n={n_samples}"]
    return tangent_name(width, n_samples, varying), [*material, f"{varying=}"]


class Tangents:
    """The tangent sweeps of one model and run length, built (or loaded) per width at first use."""

    def __init__(self, model: Model, n_samples: int = N_SAMPLES, compile: bool = True):
        self.model, self.n_samples, self.compile = model, n_samples, compile
        self._kernels: dict[tuple[int, bool], dict[str, ca.Function]] = {}
        self._x0_jacobian: ca.Function | None = None

    def kernels(self, width: int, varying: bool = False) -> dict[str, ca.Function]:
        key = (width, varying)
        if key not in self._kernels:
            self._kernels[key] = tangent_kernels(self.model, width, self.n_samples, varying, self.compile)
        return self._kernels[key]

    def prepare(self, k: int, varying: bool = False) -> None:
        """Build (or load) every width that `k` columns run in."""
        for _, width in chunks(k):
            self.kernels(width, varying)

    def initial_state_jacobian(self, p: np.ndarray) -> np.ndarray:
        """d x(0) / d p (nx x n_p) at `p`."""
        if self._x0_jacobian is None:
            pp = ca.SX.sym("p", self.model.p.numel())
            self._x0_jacobian = ca.Function("x0_p", [pp], [ca.jacobian(self.model.initial_state(pp), pp)])
        return np.asarray(self._x0_jacobian(p)).reshape(self.model.x.numel(), -1)

    def constant(self, samples: np.ndarray, u: np.ndarray, p: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """d signals / d theta (n_samples, n_signals, k) of a run with parameters `p` (its samples and
        inputs rows `at_samples`), p = p0 + seeds theta."""
        sx0 = self.initial_state_jacobian(p) @ seeds
        return self._swept(
            seeds.shape[1], lambda w, cols: (samples, u, p, _pad(seeds[:, cols], w).T, _pad(sx0[:, cols], w).T)
        )

    def varying(
        self, samples: np.ndarray, u: np.ndarray, schedule: np.ndarray, terms: np.ndarray, directions: np.ndarray
    ) -> np.ndarray:
        """d signals / d theta (n_samples, n_signals, k) of a varying run (parameters per sample,
        `schedule` n x n_p, and their parametric terms `terms`, `fuelsim.solver.step.parametric_map`)
        along per-sample parameter directions (n x n_p x k)."""
        sx0 = self.initial_state_jacobian(schedule[0]) @ directions[0]
        n, n_p = schedule.shape

        def arguments(width, cols):
            padded = np.zeros((n, n_p, width))
            padded[:, :, : len(cols)] = directions[:, :, cols]
            rows = padded.transpose(0, 2, 1).reshape(n, n_p * width)  # each sample's matrix, column-major
            (d_terms,) = evaluate(self.kernels(width, varying=True)["directions"], schedule, rows)
            return samples, u, terms, d_terms, _pad(sx0[:, cols], width).T

        return self._swept(directions.shape[2], arguments, varying=True)

    def _swept(self, k: int, arguments, varying: bool = False) -> np.ndarray:
        parts = []
        for start, width in chunks(k):
            cols = list(range(start, min(start + width, k)))
            dy, _ = evaluate(self.kernels(width, varying)["tangent"], *arguments(width, cols))
            dy = dy.reshape(width, -1)  # column c: d y / d theta_c, samples x signals stacked (evaluate's layout)
            n_signals = dy.shape[1] // self.n_samples
            parts.append(dy[: len(cols)].reshape(len(cols), n_signals, self.n_samples).transpose(2, 1, 0))
        return np.ascontiguousarray(np.concatenate(parts, axis=2))


def _pad(matrix: np.ndarray, width: int) -> np.ndarray:
    """`matrix` (rows x k) with zero columns up to `width`."""
    out = np.zeros((matrix.shape[0], width))
    out[:, : matrix.shape[1]] = matrix
    return out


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
