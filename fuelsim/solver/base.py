"""What every solver back-end shares: the interval input, the consistent restart and the result type.

Every back-end walks the 5 ms grid the same way (docs/model.md section 6.4): at each interval start it
solves the network for pressures consistent with the post-jump input, samples the signals there
(right-continuous), then advances the tank volume to the interval end.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.model.circuit import Circuit
from fuelsim.model.inputs import InputTrajectory
from fuelsim.solver.newton import plain_newton, robust_newton

# Newton tolerance on the residuals g: g/s for the mass balances, bar for the orifice drops.
NEWTON_ABSTOL = 1e-9
CONSISTENCY_MAX_ITER = 50

SOLVERS = ("idas", "trapezoid")
NEWTON_SOLVES = {"plain": plain_newton, "robust": robust_newton}


@dataclass(frozen=True)
class SolverOptions:
    """Which back-end and its tolerances. rtol/atol are IDAS's (atol in the units of the unknowns: m^3
    for the tank volume, bar for the drops, g/s for the chain flow); the fixed-grid trapezoid is set by
    its Newton tolerance and the 5 ms grid."""

    method: str = "trapezoid"
    rtol: float = 1e-4
    atol: float = 1e-6

    def __post_init__(self):
        if self.method not in SOLVERS:
            raise ParameterError(f"solver {self.method!r} is not one of: {', '.join(SOLVERS)}")
        for name, value, lower, upper in (("rtol", self.rtol, 1e-12, 1e-2), ("atol", self.atol, 1e-14, 1e-2)):
            if not (lower <= value <= upper):
                raise ParameterError(f"{name}={value:g} is out of range [{lower:g}, {upper:g}]")


@dataclass(frozen=True)
class Trajectory:
    """One run on the output grid: state, algebraic unknowns and the 13 logged signals."""

    state: np.ndarray  # (n_samples, 1), tank volume [m^3]
    algebraic: np.ndarray  # (n_samples, 5), pressure drops [bar] and chain mass flow [g/s]
    signals: np.ndarray  # (n_samples, 13), section 7 units


class Solver(Protocol):
    """What the run layer needs of a back-end."""

    name: str

    def simulate(self, p: np.ndarray, inputs: InputTrajectory) -> Trajectory: ...


def interval_input(w, t):
    """u(t) inside an interval from its row (speed, speed slope, throttle, throttle slope)."""
    return ca.vertcat(w[0] + w[1] * t, w[2] + w[3] * t)


def consistent_pressures(circuit: Circuit, plugin: str) -> ca.Function:
    """Newton on g(x, z, u, p) = 0 for z: (z_guess, [x; u; p]) -> z.

    'newton' is CasADi's (interpreted, errors on failure); 'plain' and 'robust' are the
    code-generatable solves of fuelsim.solver.newton.
    """
    residual = ca.Function("consistent", [circuit.z, ca.vertcat(circuit.x, circuit.u, circuit.p)], [circuit.alg])
    if plugin in NEWTON_SOLVES:
        return NEWTON_SOLVES[plugin](residual, NEWTON_ABSTOL, CONSISTENCY_MAX_ITER)
    options = {"abstol": NEWTON_ABSTOL, "max_iter": CONSISTENCY_MAX_ITER, "error_on_fail": True}
    return ca.rootfinder("consistent", plugin, residual, options)


def initial_guess(circuit: Circuit, p: np.ndarray) -> np.ndarray:
    """x(0) from the parameters and pressures all at the boost node (pump at rest)."""
    x0 = np.asarray(circuit.initial_state(p)).ravel()
    return np.concatenate([x0, np.zeros(circuit.z.numel())])


def map_over_intervals(step: ca.Function, name: str, n: int) -> ca.Function:
    """step(xz, w, p) -> (xz_end, outputs...) chained over n intervals: (xz0, W, p) -> (xz_last, outputs...).

    W has one column per interval; p is shared by all of them and repeated inside the function, not
    by the caller (passing one column to a mapped input makes CasADi rebuild its sparsity each call).
    """
    chained = step.mapaccum(f"{name}_intervals", n, [0], [0])
    xz0 = ca.MX.sym("xz0", step.size1_in(0))
    w = ca.MX.sym("W", step.size1_in(1), n)
    p = ca.MX.sym("p", step.size1_in(2))
    outputs = chained(xz0, w, ca.repmat(p, 1, n))
    return ca.Function(
        name, [xz0, w, p], [outputs[0][:, -1], *outputs[1:]], ["xz0", "W", "p"], ["xz_last", *step.name_out()[1:]]
    )
