"""A run as an MX graph of the compiled run library, with its Jacobian as the compiled tangent sweeps
(docs/model.md#casadi-functions): what `fuelsim.casadi`'s functions are built from."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fuelsim.faults.timeline import SignalTransform
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES
from fuelsim.solver.chained import block_inputs
from fuelsim.solver.chained import blocks as blocks_of
from fuelsim.solver.differentiable import DifferentiableRun
from fuelsim.solver.sensitivities import ADJOINT_COST, sweep_cost


def compiled_run(n_samples: int, varying: bool, model: Model = REFERENCE) -> DifferentiableRun:
    """The compiled run of `n_samples` samples of `model` (the reference circuit, or one with physics
    parts on), built or loaded from the cache once per process."""
    return _compiled_run(n_samples, varying, model)


@functools.lru_cache(maxsize=8)
def _compiled_run(n_samples: int, varying: bool, model: Model) -> DifferentiableRun:
    return DifferentiableRun(model, n_samples, varying)


def transformed(y: ca.MX, transforms: Sequence[SignalTransform], derivative: bool = False) -> ca.MX:
    """`y` (n_samples x n_signals, or such matrices stacked column by column: n_samples n_signals x m,
    e.g. derivatives) after the sensor transforms, with the arithmetic of `SignalTransform.apply`;
    `derivative`: derivatives (no offsets)."""
    if not transforms:
        return y
    n = transforms[0].touched.size
    stacked = y.size1() != n
    blocks = (
        [y[j * n : (j + 1) * n, :] for j in range(y.size1() // n)] if stacked else [y[:, j] for j in range(y.size2())]
    )
    m = blocks[0].size2()
    for t in transforms:
        block = blocks[t.column]
        value = block if t.rows is None else block[[int(r) for r in t.rows], :]
        if t.factor is not None:
            value = value * ca.repmat(ca.DM(np.broadcast_to(t.factor, n)), 1, m)
        if t.offset is not None and not derivative:
            value = value + ca.repmat(ca.DM(np.broadcast_to(t.offset, n)), 1, m)
        blocks[t.column] = ca.if_else(ca.repmat(ca.DM(t.touched.astype(float)), 1, m), value, block)
    return ca.vertcat(*blocks) if stacked else ca.horzcat(*blocks)


@dataclass(frozen=True)
class RunData:
    """What a differentiable run is built from: the fitted names, the run's parameter vector (or
    schedule), its inputs, its sensor transforms and the stretch of samples it covers."""

    names: tuple[str, ...]
    p: np.ndarray  # n_p: the run's parameters (the fitted ones' values are theta0)
    u: np.ndarray  # (n, 4): the inputs at_samples
    transforms: tuple[SignalTransform, ...] = ()
    schedule: np.ndarray | None = None  # (n, n_p) for a varying run
    model: Model = REFERENCE  # the circuit (with the optional physics parts on: docs/model.md#optional-physics)

    @property
    def index(self) -> list[int]:
        return [self.model.parameter_names.index(n) for n in self.names]

    @property
    def theta0(self) -> np.ndarray:
        return self.p[self.index]

    @property
    def n_samples(self) -> int:
        return len(self.u)


def embedded(theta: ca.MX, index: Sequence[int], base: np.ndarray) -> ca.MX:
    """The parameter vector `base` with the entries `index` replaced by theta (exactly: no arithmetic)."""
    entries = [theta[index.index(i)] if i in index else ca.MX(float(b)) for i, b in enumerate(base)]
    return ca.vertcat(*entries)


class Graph:
    """The MX graph of a run from (x0, p) or (x0, P): blocks of the compiled run of `N_SAMPLES`
    samples, chained as the solver chains them (or one block of the run's own length)."""

    def __init__(self, data: RunData, own_length: bool = False, z_guess: np.ndarray | None = None):
        self.data = data
        self.model = data.model
        self.z_guess = ca.DM.zeros(self.model.z.numel()) if z_guess is None else ca.DM(z_guess)
        n = data.n_samples
        self.blocks = [(0, n)] if own_length else blocks_of(n)
        self.compiled = n if own_length else N_SAMPLES
        self.varying = data.schedule is not None
        self.run = compiled_run(self.compiled, self.varying, self.model)

    def _inputs(self, start: int, count: int) -> ca.DM:
        u = self.data.u[start : start + count] if count == self.compiled else block_inputs(self.data.u, start, count)
        return ca.DM(u.T)

    def _padded(self, matrix: ca.MX, start: int, count: int) -> ca.MX:
        """Columns start .. start+count of `matrix`, the last repeated up to the compiled length."""
        block = matrix[:, start : start + count]
        return block if count == self.compiled else ca.horzcat(block, ca.repmat(block[:, -1], 1, self.compiled - count))

    def _kept(self, b: int, count: int) -> range:
        """The samples of block b that the run keeps (a later block's first is the last before it)."""
        return range(0 if b == 0 else 1, count)

    def evaluate(self, x0: ca.MX, p: ca.MX) -> tuple[ca.MX, ca.MX]:
        """(y, s): the signals (n_samples x n_signals) and the samples [x; z]' (n_samples x nv) of the
        run from state x0 at p (n_p, or n_p x n for a varying run)."""
        nx = self.model.x.numel()
        ys, ss, z_guess = [], [], self.z_guess
        for b, (start, count) in enumerate(self.blocks):
            pb = self._padded(p, start, count) if self.varying else p
            y, v = self.run.external(pb, x0, z_guess, self._inputs(start, count))
            kept = self._kept(b, count)
            ys.append(y[:, kept.start : kept.stop].T)
            ss.append(v[:, kept.start : kept.stop].T)
            x0, z_guess = v[:nx, count - 1], v[nx:, count - 1]
        return transformed(ca.vertcat(*ys), self.data.transforms), ca.vertcat(*ss)

    def jacobian(self, p: ca.MX, s: ca.MX, dp: ca.MX, dx0: ca.MX) -> tuple[ca.MX, ca.MX]:
        """(d y, d s) along k directions dp (n_p x k, the same at every sample), dx0 (nx x k) from the
        run's nominal samples s (n_samples x nv), each column y or s stacked column by column: each
        block's tangent sweep, the state's direction carried on from block to block."""
        nx, ny, nv = self.model.x.numel(), self.model.signals.size1_out(0), s.size2()
        if len(self.blocks) == 1 and self.blocks[0][1] == self.compiled:  # the common case: the layout as it is
            jy, js = self.run.jacobian_columns(p, s.T, self._inputs(0, self.compiled), dp, dx0)
            return transformed(jy, self.data.transforms, derivative=True), js
        pieces_y, pieces_s, nc = [[] for _ in range(ny)], [[] for _ in range(nv)], self.compiled
        for b, (start, count) in enumerate(self.blocks):
            pb = self._padded(p, start, count) if self.varying else p
            jy, js = self.run.jacobian_columns(pb, self._padded(s.T, start, count), self._inputs(start, count), dp, dx0)
            kept = self._kept(b, count)
            for j in range(ny):
                pieces_y[j].append(jy[j * nc + kept.start : j * nc + kept.stop, :])
            for r in range(nv):
                pieces_s[r].append(js[r * nc + kept.start : r * nc + kept.stop, :])
            dx0 = js[[r * nc + count - 1 for r in range(nx)], :]
        jy = ca.vertcat(*(ca.vertcat(*pieces) for pieces in pieces_y))
        return transformed(jy, self.data.transforms, derivative=True), ca.vertcat(
            *(ca.vertcat(*pieces) for pieces in pieces_s)
        )


def with_custom_jacobian(name: str, graph: Graph, symbols: list[ca.MX], p: ca.MX, x0: ca.MX) -> ca.Function:
    """symbols -> (y, s), the signals and the samples, through `graph`, with its Jacobian as one
    chunked tangent sweep per block (`Graph.jacobian`) and CasADi told to take it for every forward
    derivative (and, for a varying run or many reverse directions, reverse ones too). A varying
    run's schedule P (the second symbol) is data: not differentiated."""
    input_names = [s.name() for s in symbols]
    differentiable = [not (graph.varying and i == 1) for i in range(len(symbols))]
    y, v = graph.evaluate(x0, p)
    stacked = ca.vertcat(*(ca.vec(s) for s, d in zip(symbols, differentiable, strict=True) if d))
    out_y, out_s = ca.MX.sym("out_y", y.sparsity()), ca.MX.sym("out_s", v.sparsity())
    p_first = p[:, 0]  # a varying run's theta is the same at every sample
    d_y, d_v = graph.jacobian(p, out_s, ca.jacobian(p_first, stacked), ca.jacobian(x0, stacked))
    sizes = [s.numel() if d else 0 for s, d in zip(symbols, differentiable, strict=True)]
    at, blocks = np.cumsum([0, *sizes]), []
    for d in (d_y, d_v):
        for i, symbol in enumerate(symbols):
            blocks.append(d[:, at[i] : at[i + 1]] if differentiable[i] else ca.MX(d.size1(), symbol.numel()))
    block_names = [f"jac_{o}_{n}" for o in ("y", "s") for n in input_names]
    jacobian = ca.Function(
        f"jac_{name}", [*symbols, out_y, out_s], blocks, [*input_names, "out_y", "out_s"], block_names
    )
    # CasADi takes the Jacobian for a forward derivative when jac_penalty * nnz_in < directions (so:
    # always), and for reverse ones when jac_penalty * ad_weight * nnz_in < (1 - ad_weight) * directions,
    # i.e. above `cheaper` directions: where the sweep of all columns costs less than the reverse
    # route (the run again inside this function's reverse, then one adjoint sweep per direction),
    # and always for a varying run, which has no adjoint of its own.
    columns = stacked.numel()
    cheaper = 0.0 if graph.varying else max(0.0, (sweep_cost(columns) - 1.0) / ADJOINT_COST)
    options = {
        "custom_jacobian": jacobian,
        "jac_penalty": 0.5 / sum(s.numel() for s in symbols),
        "ad_weight": cheaper / (0.5 + cheaper),
        **({"ad_weight_sp": -1} if graph.varying else {}),  # dense in theta: no sparsity through the run
        "never_inline": True,
        "is_diff_in": differentiable,
    }
    return ca.Function(name, symbols, [y, v], input_names, ["y", "s"], options)
