"""Mass conservation at every sample and sensor/density consistency, on every back-end (model.md 4.10, 6.2)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import column, simulate_case

from fuelsim.model.circuit import BRANCH_NAMES, build_circuit

CASES = [("healthy", "independent"), ("pump_leakage", "independent"), ("high_boost_pressure", "legacy")]


def branch_flows(case):
    _, inputs, p, trajectory = case
    circuit = build_circuit()
    u = np.vstack([inputs.speed_rad_s, inputs.throttle])
    args = (trajectory.state.T, trajectory.algebraic.T, u, np.repeat(p[:, None], u.shape[1], axis=1))
    m = np.asarray(circuit.mass_flows.map(u.shape[1])(*args)).T
    rho = np.asarray(circuit.densities.map(u.shape[1])(*args)).T
    return dict(zip(BRANCH_NAMES, m.T, strict=True)), rho


@pytest.mark.parametrize(("fault", "noise"), CASES)
def test_node_mass_balances_hold_at_every_sample(fault, noise, backend):
    m, _ = branch_flows(simulate_case(fault, noise=noise, seed=3, backend=backend))
    scale = np.max(np.abs(m["pump"]))  # kg/s, ~1.9 when running
    # Node P: the pump feeds bypass, relief valve and FMU.
    np.testing.assert_allclose(m["pump"], m["bypass"] + m["prv"] + m["fmu"], rtol=0, atol=1e-9 * scale)
    # Series chain: FMU = shut-off = injector = check valve.
    for branch in ("sov", "injector", "check_valve"):
        np.testing.assert_allclose(m[branch], m["fmu"], rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize(("fault", "noise"), CASES)
def test_each_flow_sensor_reads_mass_flow_over_its_local_density(fault, noise, backend):
    case = simulate_case(fault, noise=noise, seed=3, backend=backend)
    m, rho = branch_flows(case)
    rho_T, rho_atm, rho_P, rho_F, rho_S, rho_C = rho.T
    y = case[3].signals
    expected = {
        "Flow_PRV": m["prv"] / rho_atm,
        "Flow_Bypass": m["bypass"] / rho_T,
        "Flow_Pump": m["pump"] / rho_P,
        "Flow_Engine1": m["fmu"] / rho_P,
        "Flow_Engine2": m["fmu"] / rho_F,
        "Flow_Engine3": m["injector"] / rho_S,
        "Flow_Engine4": m["injector"] / rho_C,
    }
    for name, want in expected.items():
        np.testing.assert_allclose(column(y, name), want, rtol=1e-12, atol=0, err_msg=name)
    # Volumetric flow along the chain grows as the pressure and so the density falls.
    running = slice(2000, None)
    e1, e2, e3, e4 = (column(y, f"Flow_Engine{k}")[running] for k in (1, 2, 3, 4))
    assert np.all(e1 < e2) and np.all(e2 < e3) and np.all(e3 < e4)
    assert np.all(e4 / e1 - 1 < 0.005)  # at most 0.4 % (model.md 3)


def test_volumetric_flows_balance_only_with_densities(healthy_case):
    y = healthy_case[3].signals
    pump, bypass, prv, eng1 = (column(y, n) for n in ("Flow_Pump", "Flow_Bypass", "Flow_PRV", "Flow_Engine1"))
    # Sensors at P balance in volume only up to the density differences (bypass read at T, PRV at ATM).
    running = slice(2000, None)
    residual = pump[running] - bypass[running] - prv[running] - eng1[running]
    assert np.max(np.abs(residual)) < 0.01 * np.max(pump)
    assert np.max(np.abs(residual)) > 1e-7  # and does not hold exactly: a real density effect
