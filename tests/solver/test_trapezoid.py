"""The compiled fixed-grid back-end against IDAS at tight tolerances on all ten reference cases."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_compiler, simulate_case

from fuelsim.errors import SolverError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.model.circuit import build_circuit
from fuelsim.model.inputs import InputTrajectory
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import initial_guess
from fuelsim.solver.idas import IdasOptions
from fuelsim.solver.step import RESIDUAL_LIMIT, evaluate, trapezoid_run_function
from fuelsim.solver.trapezoid import TrapezoidOptions, TrapezoidSolver


@pytest.mark.parametrize("fault", [f.name for f in FAULTS])
def test_agrees_with_idas_at_rtol_1e8_on_every_signal(fault):
    plan, inputs, p, reference = simulate_case(fault, noise="independent", seed=21, rtol=1e-8, atol=1e-10)
    fast = get_solver(TrapezoidOptions()).simulate(p, inputs)
    y, y_ref = (plan.timeline.apply_to_signals(r.signals, int(plan.seed)) for r in (fast, reference))
    # Relative to each sample, with a floor of 1e-6 of the signal's range for values crossing zero.
    floor = 1e-6 * np.maximum(np.abs(y_ref).max(axis=0), 1e-300)
    relative = np.abs(y - y_ref) / np.maximum(np.abs(y_ref), floor)
    assert relative.max() < 1e-6, f"{fault}: worst {relative.max():.2e} on signal {relative.max(axis=0).argmax()}"


@needs_compiler
def test_compiled_equals_the_virtual_machine_bit_for_bit():
    _, inputs, p, _ = simulate_case("pump_leakage", noise="independent", seed=2)
    compiled = get_solver(TrapezoidOptions()).simulate(p, inputs)
    circuit = build_circuit()
    interpreted = TrapezoidSolver(circuit, compile=False).simulate(p, inputs)
    assert np.array_equal(compiled.signals, interpreted.signals)


def test_a_run_that_newton_cannot_solve_is_reported_not_written():
    _, inputs, p, _ = simulate_case("healthy", noise="off")
    w = inputs.as_matrix().copy()
    w[0, 3000:] = np.nan  # a broken input: no pressure solves the network
    broken = InputTrajectory(*w)
    with pytest.raises(SolverError, match=r"Newton did not converge at t = 15.000 s"):
        get_solver(TrapezoidOptions()).simulate(p, broken)


def test_newton_2_cycle_at_the_check_valve_is_caught_and_solved_by_the_damped_fallback(caplog):
    # Run 287 of seed 0 (healthy, independent noise): a noise jump at 5.08 s opens the check valve
    # from a closed-valve guess, where plain Newton cycles between closed and wide open.
    _, inputs, p, reference = simulate_case_of_run(287)
    model = build_circuit()
    plain = trapezoid_run_function(model, "plain")  # the same run with fast_newton as its only fallback
    _, _, diagnostics = evaluate(plain, initial_guess(model, p), inputs.at_samples(), p)
    assert diagnostics[1016, 0] > RESIDUAL_LIMIT  # the plain solve misses the tolerance there
    with caplog.at_level("INFO", logger="fuelsim"):
        fast = get_solver(TrapezoidOptions()).simulate(p, inputs)  # ... and the damped fallback solves it
    np.testing.assert_allclose(fast.signals, reference.signals, rtol=1e-4, atol=1e-12)
    # -v shows the fallback: which samples needed more than the fast path
    assert any("needed the rootfinder after 6 Newton steps" in r.getMessage() for r in caplog.records)


def simulate_case_of_run(index):
    from fuelsim.faults.catalogue import get_fault
    from fuelsim.model.inputs import NoiseMode
    from fuelsim.pipeline.runs import plan_run, run_inputs

    plan = plan_run(index, 0, get_fault("healthy"), 0, {}, NoiseMode.independent)
    p, inputs = np.array(plan.parameters.model_vector()), run_inputs(plan)
    return plan, inputs, p, get_solver(IdasOptions(rtol=1e-8, atol=1e-10)).simulate(p, inputs)


def _physics_pair(parts, mission=None, rtol=1e-8, atol=1e-10):
    """A noisy pump-leak run of the model with `parts`, from the trapezoid and from IDAS at `rtol`."""
    from fuelsim.faults.catalogue import get_fault
    from fuelsim.model.circuit import Physics
    from fuelsim.model.inputs import NoiseMode
    from fuelsim.pipeline.runs import plan_run, simulate_run

    physics = Physics.of(parts)
    model = build_circuit(physics=physics)
    plan = plan_run(0, 1, get_fault("pump_leakage"), 50, {}, NoiseMode.independent, physics=physics, mission=mission)
    fast = simulate_run(plan, get_solver(TrapezoidOptions(), model))
    careful = simulate_run(plan, get_solver(IdasOptions(rtol=rtol, atol=atol), model))
    return model, fast, careful


def test_the_static_physics_parts_agree_with_idas_as_the_reference_does():
    # Temperature (here a random mission, so a varying run with the parameter-drift guess) and
    # cavitation change only the network's laws: the reference test's 1e-6 holds (measured 1.2e-8).
    from fuelsim.pipeline.runs import Mission

    _, y, y_ref = _physics_pair(("temperature", "cavitation"), Mission(temperature="random"))
    floor = 1e-6 * np.abs(y_ref).max(axis=0)
    assert (np.abs(y - y_ref) / np.maximum(np.abs(y_ref), floor)).max() < 1e-6


def test_the_drive_agrees_with_a_converged_idas_to_its_fourth_order_rule():
    # The rotor (J = 1 kg m^2 under a PI loop, a 0.36 s time constant) is a real dynamic state. Its
    # rule is of fourth order and its jump term taken at the state (docs/model.md#numerical-method):
    # against IDAS at rtol 1e-11 (whose own change from 1e-10 is 7e-8 of the ranges) the worst
    # difference is 1.6e-7 of each signal's largest value (the trapezoid's second order left 1.8e-5),
    # from the valve openings of the ramp at 5.1 - 5.3 s, where the laws are only C1; sample by sample
    # 4e-5, at I_Motor's passage through 0 A. IDAS at the reference test's rtol 1e-8 is itself 1.4e-5
    # of the ranges off here: the loop's integral carries its error of the ramp's transient.
    model, y, y_ref = _physics_pair(("drive",), rtol=1e-11, atol=1e-13)
    scale = np.abs(y_ref).max(axis=0)
    worst = (np.abs(y - y_ref).max(axis=0) / scale).max()
    assert worst < 5e-7, worst
    relative = np.abs(y - y_ref) / np.maximum(np.abs(y_ref), 1e-6 * scale)
    assert relative.max() < 2e-4, relative.max()
    late = slice(int(20 / 0.005), None)  # after the transient has died out: the reference's agreement and better
    assert (np.abs(y[late] - y_ref[late]).max(axis=0) / scale).max() < 1e-8


def test_the_drifting_varying_run_is_the_plain_one_unless_parameters_move_and_then_saves_newton_steps():
    _, inputs, p, _ = simulate_case("pump_leakage", noise="independent", seed=3)
    solver = get_solver(TrapezoidOptions())
    functions = solver._varying_functions(drift=True)
    u, j = inputs.at_samples(), solver.model.parameter_names.index("pump_eta_vol")
    step, ramp = np.repeat(p[None, :], len(u), axis=0), np.repeat(p[None, :], len(u), axis=0)
    step[3000:, j] = 0.85  # an abrupt fault: no two consecutive samples move
    ramp[2000:4001, j] = np.linspace(p[j], 0.85, 2001)  # an incipient one: 2000 of them do
    ramp[4001:, j] = 0.85
    runs = {}
    for name, schedule in (("step", step), ("ramp", ramp)):
        (terms,) = evaluate(functions["parametric"], schedule)
        runs[name] = [evaluate(functions[k], initial_guess(solver.model, p), u, terms) for k in ("run", "drift")]
    (plain, _, d_plain), (drift, _, d_drift) = runs["step"]
    assert np.array_equal(plain, drift) and np.array_equal(d_plain, d_drift)
    (plain, _, d_plain), (drift, _, d_drift) = runs["ramp"]
    assert d_drift[2000:4001, 1].mean() < d_plain[2000:4001, 1].mean() - 0.2  # measured 1.0 against 1.9
    assert (d_drift[:, 0] <= RESIDUAL_LIMIT).all() and np.allclose(drift, plain, rtol=1e-8, atol=1e-12)
    assert np.array_equal(drift[:2000], plain[:2000])  # before the ramp: bit for bit
