"""The step's equations of a model with fast states, for the sweeps that differentiate them
(docs/model.md#numerical-method, #sensitivities).

For a model with fast states (the drive) the step's correction c is no longer a small first-order
term held at its value: it carries the fast states' Hermite term dt/6 (f0' - f1') and their jump
term B1 jump, both of which move with the parameters (k_t / J is in B) and with the samples at both
ends of the interval (`fuelsim.solver.step.fast_correction`). The forward and reverse sweeps
(fuelsim.solver.sensitivities, fuelsim.solver.adjoint) therefore differentiate the whole residual

    R(v1; v0, f0, u0, u1, jump, e) = trap(v1; x0, f0, c(v1, v0, f0, u0, u1, jump, e))

with the rates A0, B0 at the last sample v0 (where the run takes them at the last Newton iterate
of the interval before: the same point to Newton's tolerance). A model without fast states keeps
its sweeps as they were (c held, of second order in the step there).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from fuelsim.model.declaration import Model
from fuelsim.solver.step import Residual, _selection, fast_correction, reduced_rates, trapezoid_residual


@dataclass(frozen=True)
class FastResidual:
    """R in symbols: `trap` of the unknowns r.v = [x1; z1] at the inputs r.u1 and r.jump, from the
    last sample v0 = [r.x0; z0] with its input u0 and derivative r.f0 (`f0` is f there, in the
    same symbols, for the sweeps to substitute once they have differentiated along r.f0)."""

    r: Residual
    trap: ca.SX
    z0: ca.SX
    u0: ca.SX
    f0: ca.SX

    @property
    def v0(self) -> ca.SX:
        return ca.vertcat(self.r.x0, self.z0)


def fast_residual(model: Model) -> FastResidual:
    """The residual of `model`'s step with its whole correction c (`fast_correction`), as the run
    solves it; the model has fast states."""
    r = trapezoid_residual(model)
    nx, nz, nu = model.x.numel(), model.z.numel(), model.u.numel()
    fast = [model.index("state", name) for name in model.fast_states]
    jac_v, jac_u = ca.jacobian(r.trap, r.v), ca.jacobian(r.trap, r.u1)
    predictor = ca.solve(jac_v, ca.horzcat(jac_u, _selection(nx + nz, fast)))[:, :nu]
    f_v, f_u = -2 / r.dt * (jac_v[:nx, :] - ca.DM.eye(nx + nz)[:nx, :]), -2 / r.dt * jac_u[:nx, :]
    jump_term = ca.mtimes(f_u - ca.mtimes(f_v, predictor), r.jump)
    z0, u0 = ca.SX.sym("z0", nz), ca.SX.sym("u0", nu)
    at_end, at_start = ca.vertcat(r.x1, r.z1, r.u1), ca.vertcat(r.x0, z0, u0)
    a0, b0 = (ca.substitute(m, at_end, at_start) for m in reduced_rates(r, fast))
    c, _, _ = fast_correction(r, fast, jump_term, a0, b0, u0)
    trap = ca.substitute(r.trap, r.c, c)
    return FastResidual(r, trap, z0, u0, ca.substitute(r.f1, at_end, at_start))
