"""A failing integration names the run, its parameters and the time reached."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_compiler

from fuelsim.errors import SolverError
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.idas import IdasOptions


class FailingFrom:
    """Stands in for a CasADi function that fails from interval `k` on (as IDAS would)."""

    def __init__(self, k):
        self.k, self.calls = k, 0

    def __call__(self, xz, w, p):
        if np.ndim(w) == 2 or self.calls >= self.k:  # a whole block, or the k-th single interval
            raise RuntimeError('IDASolve returned "IDA_CONV_FAIL"')
        self.calls += 1
        return (xz, xz, np.zeros(13))


def test_failure_reports_run_parameters_and_time(monkeypatch):
    solver = get_solver(IdasOptions(rtol=2e-4))  # a solver of its own, patched below
    monkeypatch.setattr(solver, "fast_block", FailingFrom(0))
    monkeypatch.setattr(solver, "careful_block", FailingFrom(0))
    monkeypatch.setattr(solver, "step", FailingFrom(3))
    plan = plan_run(4, 2, get_fault("prv_leakage"), 0, {}, NoiseMode.off)
    with pytest.raises(SolverError) as info:
        simulate_run(plan, solver)
    message = str(info.value)
    assert message.startswith("run 4 (seed ")
    assert "fault prv_leakage" in message and "prv_leak_area=1e-06" in message and "pump_eta_vol=" in message
    assert "IDAS failed at t = 0.015 s" in message and "IDA_CONV_FAIL" in message


def test_bold_path_failure_falls_back_to_the_careful_path(monkeypatch):
    solver = get_solver(IdasOptions(rtol=3e-4))
    reference = solver.simulate(*_healthy_inputs())
    monkeypatch.setattr(solver, "fast_block", FailingFrom(0))
    again = solver.simulate(*_healthy_inputs())
    np.testing.assert_allclose(again.signals, reference.signals, rtol=1e-6, atol=1e-12)


def _healthy_inputs():
    from fuelsim.pipeline.runs import run_inputs

    plan = plan_run(0, 1, get_fault("healthy"), 0, {}, NoiseMode.independent)
    return np.array(plan.parameters.model_vector()), run_inputs(plan)


@needs_compiler
def test_jit_compiled_idas_equals_the_interpreted_one():
    from fuelsim.model.circuit import build_circuit
    from fuelsim.solver.idas import IdasSolver

    p, inputs = _healthy_inputs()
    compiled = IdasSolver(build_circuit(), IdasOptions(), jit=True).simulate(p, inputs)
    interpreted = IdasSolver(build_circuit(), IdasOptions(), jit=False).simulate(p, inputs)
    np.testing.assert_allclose(compiled.signals, interpreted.signals, rtol=1e-9, atol=1e-15)
