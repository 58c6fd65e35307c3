"""The circuit and its runs as CasADi objects, for CasADi scripts of one's own (docs/model.md#casadi-functions).

    import casadi as ca
    import fuelsim.casadi as fc

    run = fc.run_function(["pump_eta_vol", "injector_area"], fault="pump_leakage", seed=0, run=3)
    theta = ca.MX.sym("theta", 2)
    y = run(theta)                                 # 6001 x 13, the /signals layout, compiled C
    J = ca.jacobian(y, theta)                      # one compiled tangent sweep over the run
    g = ca.gradient(ca.sumsqr(y[:, 0]), theta)     # one compiled adjoint sweep

- `dae()`: the DAE's symbols and expressions by name, for CasADi's own integrators;
- `inputs()`: a run's input grid, exactly as the solver sees it;
- `run_function()`: a whole run as a compiled `casadi.Function` theta -> y, bit-identical to
  `fuelsim run`, whose `forward`, `reverse` and `jacobian` are compiled too;
- `block_function()`: a stretch of a run from a given state, (x0, theta) -> (y, x_end), for
  multiple shooting;
- `residual_function()`: the weighted residuals of a logged run (HDF5 or reference CSV), weighed
  as `fuelsim identify` weighs them.

Everything is in SI units; names, units and orders come from the model's declaration and the
parameter registry. `physics=("temperature", "cavitation", "drive")` (any of them) makes each
function but `residual_function` the model with those optional parts on
(docs/model.md#optional-physics): their states, parameters and signals join the reference's; the
default is the reference model. Bad input raises a `fuelsim.errors` error naming it
(ParameterError for names, shapes and values, FaultError for a fault, SolverError for a run that
does not converge).
"""

from fuelsim.casadi.circuit import INPUT_COLUMNS, CircuitDae, dae, input_frame, inputs
from fuelsim.casadi.functions import (
    BlockFunction,
    ResidualFunction,
    RunFunction,
    block_function,
    residual_function,
    run_function,
)

__all__ = [
    "INPUT_COLUMNS",
    "BlockFunction",
    "CircuitDae",
    "ResidualFunction",
    "RunFunction",
    "block_function",
    "dae",
    "input_frame",
    "inputs",
    "residual_function",
    "run_function",
]
