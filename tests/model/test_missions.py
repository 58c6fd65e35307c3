"""Missions: random and file throttle profiles, random pump-speed profiles, flown by the circuit (issue 9)."""

from __future__ import annotations

import numpy as np
import pytest

from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import HEALTHY
from fuelsim.model.circuit import SIGNAL_NAMES
from fuelsim.model.inputs import NoiseMode, time_grid_s
from fuelsim.model.missions import (
    MAX_SPEED_ACCELERATION_RAD_S2,
    MAX_THROTTLE_RATE_1_S,
    random_speed,
    random_throttle,
    throttle_from_csv,
)
from fuelsim.model.parameters import ParameterSet
from fuelsim.pipeline.runs import Mission, plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

T = time_grid_s()


def _slopes(times, values):
    return np.diff(values) / np.diff(times)


@pytest.mark.parametrize("seed", range(20))
def test_a_random_throttle_is_plausible(seed):
    profile = random_throttle(np.random.default_rng(seed))
    times, values = np.array(profile.times_s), np.array(profile.values)
    assert 0.1 <= values[0] <= 0.25 and np.all(profile.sample(T[T <= 5.0]) == values[0])  # idle at start-up
    assert values.min() >= 0.1 and values.max() <= 1.0
    assert np.all(np.abs(_slopes(times, values)) <= MAX_THROTTLE_RATE_1_S + 1e-9)
    np.testing.assert_allclose(times / 0.005, np.round(times / 0.005), atol=1e-6)  # on the 5 ms grid
    assert times[-1] >= 30.0 - 6.0 and len(times) >= 4
    assert profile == random_throttle(np.random.default_rng(seed))


@pytest.mark.parametrize("seed", range(20))
def test_a_random_speed_starts_like_the_reference_and_stays_in_range(seed):
    prm = ParameterSet()
    profile = random_speed(np.random.default_rng(seed), prm)
    times, values = np.array(profile.times_s), np.array(profile.values_rad_s)
    top = prm["motor_speed_max"]
    reference = np.clip(prm["motor_ramp_rate"] * (T - prm["motor_ramp_start"]), 0, top)
    up = prm["motor_ramp_start"] + top / prm["motor_ramp_rate"] >= T
    np.testing.assert_allclose(profile.sample(T[up]), reference[up], rtol=1e-12, atol=1e-9)
    after = times > prm["motor_ramp_start"] + top / prm["motor_ramp_rate"] + 1e-9
    assert np.all((values[after] >= 0.7 * top - 1e-9) & (values[after] <= top + 1e-9))
    assert np.all(np.abs(_slopes(times, values))[2:] <= MAX_SPEED_ACCELERATION_RAD_S2 + 1e-6)


def test_the_circuit_flies_random_missions():
    solver = get_solver(options_for("trapezoid"))
    mission = Mission(throttle="random", speed="random")
    for index in range(6):
        plan = plan_run(index, 3, HEALTHY, 0, {}, NoiseMode.off, mission=mission)
        y = simulate_run(plan, solver)
        np.testing.assert_allclose(
            y[:, SIGNAL_NAMES.index("Signal_Throttle")], plan.throttle.sample(T) * 1e-3, rtol=1e-12
        )
        np.testing.assert_allclose(y[:, SIGNAL_NAMES.index("RPM_Motor")], plan.speed.sample(T), rtol=1e-12, atol=1e-9)
        assert np.all(y[T > 8.0, SIGNAL_NAMES.index("Flow_Engine4")] > 0)
    first, again = (plan_run(0, 3, HEALTHY, 0, {}, NoiseMode.off, mission=mission) for _ in range(2))
    assert first.throttle == again.throttle and first.speed == again.speed
    assert first.parameters == plan_run(0, 3, HEALTHY, 0, {}, NoiseMode.off).parameters  # draws untouched


def test_a_throttle_profile_from_csv(tmp_path):
    good = tmp_path / "throttle.csv"
    good.write_text("time,value\n0,0.2\n10,0.2\n12,0.8\n30,0.8\n")
    profile = throttle_from_csv(good)
    assert profile.times_s == (0.0, 10.0, 12.0, 30.0) and profile.values == (0.2, 0.2, 0.8, 0.8)
    plan = plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.off, mission=Mission(throttle=profile))
    assert plan.throttle == profile
    cases = {
        "0,0.2\n5,abc\n": "line 2: \\['5', 'abc'\\] is not two numbers",
        "0,0.2,1\n": "line 1: expected 2 columns",
        "0,0.2\n5,1.3\n": "throttle value 1.3 is out of range \\[0, 1\\]",
        "0,0.2\n0,0.3\n": "strictly increasing",
        "time,value\n": "no \\(time, value\\) rows",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(ParameterError, match=message):
            throttle_from_csv(bad)
    with pytest.raises(ParameterError, match="no such file"):
        throttle_from_csv(tmp_path / "none.csv")


def test_a_mission_names_what_it_cannot_fly():
    with pytest.raises(ParameterError, match="throttle 'randm' is not reference, random"):
        Mission(throttle="randm")
    with pytest.raises(ParameterError, match="speed 'fast' is not reference or random"):
        Mission(speed="fast")
