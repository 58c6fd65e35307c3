"""The trapezoid run as a compiled CasADi function whose derivatives are compiled too (docs/model.md 6.8).

One cached library per run length and kind (constant or per-sample parameters) holds three functions
under CasADi's names, so that `casadi.external` finds the derivatives beside the run:

    fuelsim_run_N(p, x0, z_guess, U) -> (y, v)          the run: the plain compiled run of
                                                        fuelsim.solver.step, failing (CasADi's
                                                        "Evaluation failed") where a sample's
                                                        Newton solve did not converge
    fwd1_fuelsim_run_N(..., out_y, out_v, fwd_...)      one tangent sweep over the stored samples
    adj1_fuelsim_run_N(..., out_y, out_v, adj_y, adj_v) the adjoint sweep (fuelsim.solver.adjoint)

y is ny x N, v = [x; z] per sample nv x N; z_guess (the unknowns' start at sample 0) and U (the
inputs, `InputTrajectory.at_samples`) are data: CasADi is told they are not differentiable.
`fuelsim_run_varying_N` takes P, the parameters per sample (n_p x N), in place of p, and is given
no derivatives of its own: CasADi would build the sparsity of y wrt P, 78013 x 282047, dense.

CasADi asks an external for `fwd<k>` only for powers of two and maps `fwd1` otherwise, so the
Jacobian of a run along k parameter directions is given separately (`jacobian_columns`, for both
kinds): the chunked tangent sweeps of fuelsim.solver.sensitivities, k columns in one pass.
"""

from __future__ import annotations

import re
import sys

import casadi as ca

from fuelsim.model.declaration import Model
from fuelsim.model.inputs import N_SAMPLES
from fuelsim.solver import adjoint, sensitivities
from fuelsim.solver.compiler import compile_cached_functions
from fuelsim.solver.sensitivities import Tangents, chunks, tangent_function
from fuelsim.solver.step import RESIDUAL_LIMIT, parametric_map, run_key_material, trapezoid_run_function

NOT_CONVERGED = "fuelsim run: a sample's Newton solve did not converge"


def run_name(n_samples: int, varying: bool) -> str:
    return f"fuelsim_run{'_varying' if varying else ''}_{n_samples}"


# The names of the run libraries (`run_library`), for `fuelsim cache info`.
RUN_LIBRARY = re.compile(r"fuelsim_run(?P<varying>_varying)?_(?P<n_samples>[0-9]+)")


def run_library(model: Model, n_samples: int = N_SAMPLES, varying: bool = False) -> tuple[str, list]:
    """(name, key material) of the cached library of `DifferentiableRun(model, n_samples, varying)`."""
    material = [*run_key_material(model, sys.modules[__name__], sensitivities, adjoint), f"n={n_samples}"]
    return run_name(n_samples, varying), [*material, f"{varying=}"]


def _finite(*matrices: ca.MX) -> ca.MX:
    """1 where every entry is finite: a sum is NaN or infinite otherwise, and then s - s is not 0."""
    total = sum(ca.sum1(ca.sum2(m)) for m in matrices)
    return (total - total) == 0


class RunLibrary:
    """The functions of a run's library (`run_name` and, for a constant run, its fwd1_ and adj1_),
    built but not compiled: `DifferentiableRun` compiles them, `fuelsim codegen` writes their C."""

    def __init__(self, model: Model, n_samples: int = N_SAMPLES, varying: bool = False):
        self.model, self.n_samples, self.varying = model, n_samples, varying
        self.nx, self.nz, self.nu = model.x.numel(), model.z.numel(), model.u.numel()
        self.nv, self.ny, self.n_p = self.nx + self.nz, model.signals.size1_out(0), model.p.numel()
        self.name = run_name(n_samples, varying)
        self.names = [self.name] if varying else [self.name, f"fwd1_{self.name}", f"adj1_{self.name}"]

    def functions(self) -> list[ca.Function]:
        """The library's functions, in the order of `names`."""
        return [self._run()] if self.varying else [self._run(), self._forward(), self._reverse()]

    def _symbols(self) -> list[ca.MX]:
        p = ca.MX.sym("P", self.n_p, self.n_samples) if self.varying else ca.MX.sym("p", self.n_p)
        return [
            p,
            ca.MX.sym("x0", self.nx),
            ca.MX.sym("z_guess", self.nz),
            ca.MX.sym("U", 2 * self.nu, self.n_samples),
        ]

    def _names(self) -> list[str]:
        return ["P" if self.varying else "p", "x0", "z_guess", "U"]

    def _run(self) -> ca.Function:
        p, x0, z_guess, u = self._symbols()
        run = trapezoid_run_function(self.model, n_samples=self.n_samples, varying=self.varying)
        parameters = parametric_map(self.model, self.n_samples)(p) if self.varying else p
        samples, y, diagnostics = run(ca.vertcat(x0, z_guess), u, parameters)
        converged = (ca.mmax(diagnostics[0, :]) <= RESIDUAL_LIMIT) * _finite(samples, y)
        y = y.attachAssert(converged, NOT_CONVERGED)
        return ca.Function(
            run_name(self.n_samples, self.varying), [p, x0, z_guess, u], [y, samples], self._names(), ["y", "v"]
        )

    def _forward(self) -> ca.Function:
        """fwd1: one tangent sweep over the nominal samples out_v (z_guess and U are data)."""
        p, x0, z_guess, u = self._symbols()
        out_y, out_v = (
            ca.MX.sym("out_y", ca.Sparsity(self.ny, self.n_samples)),
            ca.MX.sym("out_v", self.nv, self.n_samples),
        )
        seeds = [ca.MX.sym(f"fwd_{n}", s.sparsity()) for n, s in zip(self._names(), (p, x0, z_guess, u), strict=True)]
        dy, dv = tangent_function(self.model, 1, self.n_samples)(out_v, u, p, seeds[0], seeds[1])
        name = run_name(self.n_samples, self.varying)
        inputs = [p, x0, z_guess, u, out_y, out_v, *seeds]
        input_names = [*self._names(), "out_y", "out_v", *(f"fwd_{n}" for n in self._names())]
        return ca.Function(f"fwd1_{name}", inputs, [dy, dv], input_names, ["fwd_y", "fwd_v"])

    def _reverse(self) -> ca.Function:
        """adj1: the adjoint sweep over the nominal samples out_v (nothing flows to z_guess and U)."""
        p, x0, z_guess, u = self._symbols()
        out_y, out_v = (
            ca.MX.sym("out_y", ca.Sparsity(self.ny, self.n_samples)),
            ca.MX.sym("out_v", self.nv, self.n_samples),
        )
        adj_y, adj_v = ca.MX.sym("adj_y", self.ny, self.n_samples), ca.MX.sym("adj_v", self.nv, self.n_samples)
        sweep = adjoint.adjoint_function(self.model, self.n_samples, self.varying)
        p_bar, x0_bar = sweep(out_v, u, p, adj_y, adj_v)
        name = run_name(self.n_samples, self.varying)
        inputs = [p, x0, z_guess, u, out_y, out_v, adj_y, adj_v]
        input_names = [*self._names(), "out_y", "out_v", "adj_y", "adj_v"]
        outputs = [p_bar, x0_bar, ca.MX(self.nz, 1), ca.MX(2 * self.nu, self.n_samples)]
        return ca.Function(f"adj1_{name}", inputs, outputs, input_names, [f"adj_{n}" for n in self._names()])


class DifferentiableRun:
    """The compiled run of `n_samples` samples and its compiled derivatives, for `model`: `external`
    (the run, with fwd1_/adj1_ beside it) and the tangent sweeps of its Jacobians."""

    def __init__(self, model: Model, n_samples: int = N_SAMPLES, varying: bool = False, compile: bool = True):
        library = RunLibrary(model, n_samples, varying)
        self.model, self.n_samples, self.varying = model, n_samples, varying
        self.nx, self.nv, self.ny, self.n_p = library.nx, library.nv, library.ny, library.n_p
        differentiable = {"is_diff_in": [not varying, not varying, False, False]}
        if compile:
            _, material = run_library(model, n_samples, varying)
            functions = compile_cached_functions(
                library.name, material, library.names, library.functions, options={library.name: differentiable}
            )
            self.external = functions[library.name]
        else:  # CasADi's VM: the run with CasADi's own derivatives of its graph (correct, much slower)
            run = library.functions()[0]
            self.external = ca.Function(library.name, run.mx_in(), run.call(run.mx_in()), differentiable)
        self.tangents = Tangents(model, n_samples, compile)

    def jacobian_columns(self, p: ca.MX, v: ca.MX, u: ca.DM, dp: ca.MX, dx0: ca.MX) -> tuple[ca.MX, ca.MX]:
        """(d y, d v) along k directions from the nominal samples `v` (nv x N) of the run at `p` (n_p,
        or per sample n_p x N) with inputs `u`: dp (n_p x k, the same at every sample) and dx0 (nx x k)
        are the directions of the parameters and of the initial state. Each column is the derivative
        of y (N x ny) or of v' (N x nv) stacked column by column: sample i of signal j at i + N j.
        One pass per chunk of compiled width."""
        k, n = dp.size2(), self.n_samples
        jy, jv = [], []
        for start, width in chunks(k):
            cols = list(range(start, min(start + width, k)))
            pad = width - len(cols)
            seeds = ca.horzcat(dp[:, cols], ca.MX(self.n_p, pad)), ca.horzcat(dx0[:, cols], ca.MX(self.nx, pad))
            kernels = self.tangents.kernels(width, self.varying)
            if self.varying:
                terms = kernels["parametric"](p)
                d_terms = kernels["directions"](p, ca.repmat(ca.vec(seeds[0]), 1, n))
                dy, dv = kernels["tangent"](v, u, terms, d_terms, seeds[1])
            else:
                dy, dv = kernels["tangent"](v, u, p, *seeds)
            # dy's column i is vec(d y_i, ny x width): its transpose, read column-major, is the layout above
            jy.append(ca.reshape(dy.T, n * self.ny, width)[:, : len(cols)])
            jv.append(ca.reshape(dv.T, n * self.nv, width)[:, : len(cols)])
        return ca.horzcat(*jy), ca.horzcat(*jv)
