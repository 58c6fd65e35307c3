"""Every back-end against the spec's check values (model.md sections 6.3 and 9)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PARAMETER_FAULTS, column, simulate_case
from reference_values import (
    BYPASS_OPENS_S,
    CHECK_VALVE_OPENS_S,
    COLUMNS,
    PLATEAU_TIMES_S,
    T0_ABSOLUTE_PRESSURES_PA,
    T0_LOGGED,
    TABLE_A,
    TABLE_C,
    TABLE_C_OTHER,
    TABLE_C_OTHER_COLUMNS,
)

from fuelsim.model.inputs import SAMPLE_TIME_S

TOLERANCE = 1e-3  # 0.1 % of the table value


def sample(trajectory, t_s: float) -> np.ndarray:
    return trajectory.signals[int(round(t_s / SAMPLE_TIME_S))]


def assert_matches(values: dict[str, float], expected: dict[str, float]):
    for name, want in expected.items():
        got = values[name]
        assert got == pytest.approx(want, rel=TOLERANCE), f"{name}: {got:.5g} vs table {want:.5g}"


def named(row) -> dict[str, float]:
    return dict(zip(COLUMNS, row, strict=False))


@pytest.mark.parametrize("theta", [0.2, 0.9, 0.3])
def test_healthy_plateaus_match_table_a(theta, backend):
    _, _, _, trajectory = simulate_case("healthy", backend=backend)
    y = sample(trajectory, PLATEAU_TIMES_S[theta])
    values = dict(zip(COLUMNS, y, strict=False))
    assert_matches(values, named(TABLE_A[theta]))
    assert y[11] == pytest.approx(628.32, rel=1e-12)  # RPM_Motor
    assert y[12] == pytest.approx(theta * 1e-3, rel=1e-12)  # Signal_Throttle, logged already scaled


@pytest.mark.parametrize("fault", sorted(PARAMETER_FAULTS))
def test_fault_plateau_at_throttle_02_matches_table_c(fault, backend):
    _, _, _, trajectory = simulate_case(fault, backend=backend)
    values = dict(zip(COLUMNS, sample(trajectory, 10.0), strict=False))
    expected = named(TABLE_C[fault])
    if fault == "pump_leakage":
        # The closed bypass passes only its leakage; the table gives it to 4 digits.
        assert values["Flow_Bypass"] == pytest.approx(expected.pop("Flow_Bypass"), rel=2e-3)
    assert_matches(values, expected)


@pytest.mark.parametrize(("fault", "theta"), sorted(TABLE_C_OTHER))
def test_fault_plateaus_at_other_throttles_match_table_c(fault, theta, backend):
    _, _, _, trajectory = simulate_case(fault, backend=backend)
    values = dict(zip(COLUMNS, sample(trajectory, PLATEAU_TIMES_S[theta]), strict=False))
    expected = dict(zip(TABLE_C_OTHER_COLUMNS, TABLE_C_OTHER[(fault, theta)], strict=True))
    if fault == "pump_leakage":
        assert values["Flow_Bypass"] == pytest.approx(expected.pop("Flow_Bypass"), rel=5e-3)
    assert_matches(values, expected)


def test_initial_state_pump_at_rest(healthy_case):
    plan, _, _, trajectory = healthy_case
    p_T = plan.parameters["boost_pressure"]
    drops_pa = trajectory.algebraic[0, :4] * 1e5
    absolute = np.cumsum([p_T + drops_pa[0], -drops_pa[1], -drops_pa[2], -drops_pa[3]])
    np.testing.assert_allclose(absolute, T0_ABSOLUTE_PRESSURES_PA, rtol=0, atol=0.01)
    values = dict(zip(COLUMNS, trajectory.signals[0], strict=False))
    for name, want in T0_LOGGED.items():
        assert values[name] == pytest.approx(want, rel=5e-3), name
    assert trajectory.state[0, 0] == pytest.approx(5.0)  # V(0) = L0 x A_tank


def test_transient_landmarks(healthy_case):
    _, _, _, trajectory = healthy_case
    t = np.arange(trajectory.signals.shape[0]) * SAMPLE_TIME_S
    engine = column(trajectory.signals, "Flow_Engine4")
    bypass = column(trajectory.signals, "Flow_Bypass")
    assert t[np.argmax(engine > 1e-6)] == pytest.approx(CHECK_VALVE_OPENS_S, abs=0.006)
    assert t[np.argmax(bypass > 1e-6)] == pytest.approx(BYPASS_OPENS_S, abs=0.006)
    # Before the motor starts nothing moves.
    idle = trajectory.signals[:1000]
    np.testing.assert_allclose(idle, np.broadcast_to(idle[0], idle.shape), rtol=1e-6)


def test_tank_level_rises_with_the_injected_volume(healthy_case):
    _, _, _, trajectory = healthy_case
    volume = trajectory.state[:, 0]
    assert np.all(np.diff(volume[1100:]) > 0)
    flow = column(trajectory.signals, "Flow_Engine4")  # at node C, ~ the chamber density
    integral = np.sum((flow[:-1] + flow[1:]) / 2) * SAMPLE_TIME_S
    # About 3.6 cm of level in 30 s (model.md 4.9); the volume integral agrees with the logged flow.
    assert volume[-1] - volume[0] == pytest.approx(0.036, rel=0.05)
    assert volume[-1] - volume[0] == pytest.approx(integral, rel=3e-3)
