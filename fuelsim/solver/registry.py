"""One place that turns solver options into a ready solver, built once per process and reused."""

from __future__ import annotations

import functools

from fuelsim.codegen.compiler import compile_function, jit_options, jit_workspace
from fuelsim.model.circuit import build_circuit
from fuelsim.solver.base import SolverOptions
from fuelsim.solver.fixed_grid import TrapezoidSolver, trapezoid_run_function
from fuelsim.solver.idas import IdasSolver

DEFAULT_OPTIONS = SolverOptions()


@functools.lru_cache(maxsize=8)
def get_solver(options: SolverOptions = DEFAULT_OPTIONS) -> IdasSolver | TrapezoidSolver:
    """The solver for `options`: the trapezoid's run function compiled and cached on disk, IDAS with its
    model functions JIT-compiled in this process; both fall back to CasADi's VM without a compiler."""
    circuit = build_circuit()
    if options.method == "idas":
        jit = jit_options()
        if jit is None:
            return IdasSolver(circuit, options)
        with jit_workspace():
            return IdasSolver(circuit, options, jit)
    plain, robust = (compile_function(trapezoid_run_function(circuit, n)).function for n in ("plain", "robust"))
    return TrapezoidSolver(circuit, plain, robust)
