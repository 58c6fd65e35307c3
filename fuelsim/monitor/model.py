"""The circuit at one sample with its derivatives, compiled: what an online estimator evaluates at
every sample (docs/model.md#online-monitoring).

The network is quasi-static and its one state, the tank volume, moves with a time constant of days
(docs/model.md#numerical-method), so a logged sample is the network solved at the sample's inputs and parameters:
y_k = h(x_k, u_k, p). `point(x, z_guess, u, p, S)` solves it with the trapezoid's own Newton
(`fuelsim.solver.step.step_functions`: the same solve as the run's first sample) from the last
sample's pressures and returns, besides z, f and y, the signals' derivatives along the K parameter
directions S (n_p x K) and along the inputs, by the implicit function theorem on g(x, z, u, p) = 0:

    dz = -g_z^-1 (g_p S),   dY = y_z dz + y_p S,   dY/du = y_u - y_z g_z^-1 g_u.

`bank(...)` is the same point mapped over H parameter vectors with BANK_COLUMNS directions each: a bank of
hypotheses in one call. Both are generated to C and compiled into the cache once
(`fuelsim.solver.loops.compiled`); without a compiler CasADi's virtual machine runs them.
"""

from __future__ import annotations

import functools
import sys

import casadi as ca
import numpy as np

from fuelsim.model.circuit import REFERENCE
from fuelsim.solver import loops
from fuelsim.solver.step import run_key_material, step_functions

POINT_COLUMNS = 16  # directions of the single point: the nuisances and every kind's signature
BANK_SIZE = 12  # hypotheses of one bank call (padded)
BANK_COLUMNS = 4  # directions of each hypothesis in the bank: its kind's and the 3 nuisances'


def _point_function(model, k: int, name: str) -> ca.Function:
    fns = step_functions(model)
    nx, nz, nu, n_p = model.x.numel(), model.z.numel(), model.u.numel(), model.p.numel()
    xs, zs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("z", nz), ca.SX.sym("u", nu), ca.SX.sym("p", n_p)
    seeds = ca.SX.sym("S", n_p, k)
    _, g = model.dae(xs, zs, us, ps)
    y = model.signals(xs, zs, us, ps)
    g_z = ca.jacobian(g, zs)
    dz = -ca.solve(g_z, ca.jtimes(g, ps, seeds))
    dy = ca.jtimes(y, ca.vertcat(zs, ps), ca.vertcat(dz, seeds))
    dy_du = ca.jacobian(y, us) - ca.mtimes(ca.jacobian(y, zs), ca.solve(g_z, ca.jacobian(g, us)))
    derivatives = ca.Function(f"{name}_derivatives", [xs, zs, us, ps, seeds], [ca.densify(dy), ca.densify(dy_du)])
    x, zg, u = ca.MX.sym("x", nx), ca.MX.sym("z_guess", nz), ca.MX.sym("u", nu)
    p, s = ca.MX.sym("p", n_p), ca.MX.sym("S", n_p, k)
    e = fns.parametric(p)
    z = fns.first(zg, ca.vertcat(x, u, e))
    f, y_out, residual = fns.sample(x, z, u, e)
    dy_out, dy_du_out = derivatives(x, z, u, p, s)
    return ca.Function(name, [x, zg, u, p, s], [z, f, y_out, dy_out, dy_du_out, residual],
                       ["x", "z_guess", "u", "p", "S"], ["z", "f", "y", "dY", "dY_du", "residual"])  # fmt: skip


def _bank_function(model, name: str) -> ca.Function:
    one = _point_function(model, BANK_COLUMNS, f"{name}_one")
    return one.map(name, "serial", BANK_SIZE, [], [])


LIBRARY_NAME = "fuelsim_online"


def _material(model) -> list:
    return [
        *run_key_material(model, sys.modules[__name__], loops),
        f"{POINT_COLUMNS=}",
        f"{BANK_SIZE=}",
        f"{BANK_COLUMNS=}",
    ]


def cached_libraries(model=REFERENCE) -> set:
    """Where the monitor's library is kept in the compile cache (for `fuelsim cache info`)."""
    path = loops.library_path(LIBRARY_NAME, _material(model))
    return set() if path is None else {path}


@functools.cache
def functions(compile: bool = True) -> dict[str, ca.Function]:
    """{"point": K = POINT_COLUMNS directions, "bank": BANK_SIZE points of one direction each}."""
    model = REFERENCE
    names = {"point": f"fuelsim_online_point{POINT_COLUMNS}", "bank": f"fuelsim_online_bank{BANK_SIZE}x{BANK_COLUMNS}"}

    def build():
        return [_point_function(model, POINT_COLUMNS, names["point"]), _bank_function(model, names["bank"])], []

    if compile:
        built = loops.compiled(LIBRARY_NAME, _material(model), build, list(names.values()))
        if built is not None:
            return {key: built[n] for key, n in names.items()}
    point, bank = build()[0]
    return {"point": point, "bank": bank}


class _Call:
    """A compiled function called on numpy arrays through one persistent CasADi buffer: the inputs
    are copied into arrays the buffer holds, the outputs are read from the ones it writes (a call
    costs the function and a few copies, not a buffer's set-up). Not thread-safe: one per user."""

    def __init__(self, function: ca.Function):
        self.buffer, self.call = function.buffer()
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(a))
        self.name = function.name()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for target, a in zip(self.inputs, args, strict=True):
            target[:] = np.ravel(a)
        self.call()
        if self.buffer.ret() != 0:
            from fuelsim.errors import SolverError

            raise SolverError(f"{self.name} failed (CasADi returned {self.buffer.ret()})")
        return [a.copy() for a in self.outputs]


class OnlineModel:
    """The circuit sample by sample: `point` and `bank` on numpy arrays (module docstring)."""

    def __init__(self, compile: bool = True):
        self.model = REFERENCE
        fns = functions(compile)
        self._point, self._bank = _Call(fns["point"]), _Call(fns["bank"])
        self.nx, self.nz, self.nu = self.model.x.numel(), self.model.z.numel(), self.model.u.numel()
        self.n_p = self.model.p.numel()
        self._x0 = ca.Function("x0", [self.model.p], [self.model.initial_state(self.model.p)])

    def initial_state(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(self._x0(p)).ravel()

    def point(self, x, z_guess, u, p, seeds):
        """(z, f, y, dY (n_signals x K), dY_du (n_signals x nu), max|g|) at one sample; `seeds` n_p x K
        (K <= POINT_COLUMNS, padded here)."""
        k = seeds.shape[1]
        padded = np.zeros((self.n_p, POINT_COLUMNS))
        padded[:, :k] = seeds
        z, f, y, dy, dy_du, residual = self._point(x, z_guess, u, p, padded.T)
        ny = y.size
        return z, f, y, dy.reshape(POINT_COLUMNS, ny).T[:, :k], dy_du.reshape(self.nu, ny).T, float(residual[0])

    def bank(self, x, z_guesses, u, ps, seeds):
        """The point at H <= BANK_SIZE parameter vectors `ps` (H x n_p), each with its own
        BANK_COLUMNS directions (`seeds` H x n_p x BANK_COLUMNS) and its own guess (H x nz):
        z (H x nz), y (H x ny), dY (H x ny x BANK_COLUMNS), residual (H,)."""
        h = ps.shape[0]

        def padded(a, width):
            out = np.zeros((BANK_SIZE, width))
            out[:h] = a.reshape(h, width)
            out[h:] = out[0]
            return out

        xs = np.repeat(np.atleast_2d(x), BANK_SIZE, axis=0)
        us = np.repeat(np.atleast_2d(u), BANK_SIZE, axis=0)
        directions = np.swapaxes(seeds, 1, 2).reshape(h, -1)  # each hypothesis's S' (column-major S)
        z, _, y, dy, _, residual = self._bank(
            xs, padded(z_guesses, self.nz), us, padded(ps, self.n_p), padded(directions, self.n_p * BANK_COLUMNS)
        )
        ny = y.size // BANK_SIZE
        dy = np.swapaxes(dy.reshape(BANK_SIZE, BANK_COLUMNS, ny), 1, 2)
        return z.reshape(BANK_SIZE, -1)[:h], y.reshape(BANK_SIZE, ny)[:h], dy[:h], residual[:h]
