"""Code-generatable Newton solves: plain `fast_newton`, or the same with a damped fallback.

CasADi's `fast_newton` is plain Newton. Across a check-valve opening from a closed-valve guess it can
fall into a 2-cycle (the closed-side tangent overshoots to a wide-open state and back; seen once in
~300 noisy runs). The robust solve runs `fast_newton` first and, only where its result misses the
tolerance, redoes it from the same guess with damped Newton: each iteration takes the largest of the
steps 1, 1/2, ..., 1/32 that lowers the residual's infinity norm, which breaks such cycles. Where
`fast_newton` converges both give the same bits. The fallback is a CasADi conditional (it generates
to C), but the conditional doubles the cost of every call, so solvers use the plain solve and redo
a run with the robust one only when a sample did not converge.
"""

from __future__ import annotations

import casadi as ca

DAMPING_STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125)
DAMPED_ITERATIONS = 60


def damped_newton_step(residual: ca.Function) -> ca.Function:
    """(z, par) -> z after one damped Newton iteration on residual(z, par) = 0 (SX, no branches left)."""
    z = ca.SX.sym("z", residual.size1_in(0))
    par = ca.SX.sym("par", residual.size1_in(1))
    g = residual(z, par)
    step = -ca.solve(ca.jacobian(g, z), g)
    norm = ca.norm_inf(g)
    candidate = z + DAMPING_STEPS[-1] * step  # the smallest step if none lowers the residual
    for factor in reversed(DAMPING_STEPS[:-1]):
        trial = z + factor * step
        candidate = ca.if_else(ca.norm_inf(residual(trial, par)) < norm, trial, candidate)
    return ca.Function(f"{residual.name()}_damped_step", [z, par], [candidate])


def plain_newton(residual: ca.Function, abstol: float, max_iter: int) -> ca.Function:
    """(z_guess, par) -> z by CasADi's fast_newton (no convergence guarantee: check the residual)."""
    return ca.rootfinder(f"{residual.name()}_newton", "fast_newton", residual, {"abstol": abstol, "max_iter": max_iter})


def robust_newton(residual: ca.Function, abstol: float, max_iter: int) -> ca.Function:
    """(z_guess, par) -> z solving residual(z, par) = 0: fast_newton, else damped Newton from the guess."""
    fast = plain_newton(residual, abstol, max_iter)
    args = residual.mx_in()
    norm = ca.Function(f"{residual.name()}_norm", args, [ca.norm_inf(residual(*args))])
    step = damped_newton_step(residual)

    guess = ca.MX.sym("guess", residual.size1_in(0))
    par = ca.MX.sym("par", residual.size1_in(1))
    damped_z = guess
    for _ in range(DAMPED_ITERATIONS):
        damped_z = step(damped_z, par)
    damped = ca.Function(f"{residual.name()}_damped", [guess, par], [damped_z])

    z_fast = fast(guess, par)
    converged = norm(z_fast, par) <= abstol
    z = ca.if_else(converged, z_fast, damped(guess, par), True)  # short-circuit: fallback only if needed
    return ca.Function(f"{residual.name()}_solve", [guess, par], [z])
