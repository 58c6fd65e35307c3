"""Throttle, motor command and noise on the reference grid (model.md section 5)."""

from __future__ import annotations

import numpy as np
import pytest
from reference_values import (
    LEGACY_N10_50,
    LEGACY_N10_FIRST,
    LEGACY_N100_501,
    LEGACY_N100_FIRST,
    LEGACY_SCRAMBLED_SEEDS,
)

from fuelsim.errors import ParameterError
from fuelsim.model import inputs as inp
from fuelsim.model import simulink_random
from fuelsim.model.parameters import DEFAULTS


def test_grid_is_6001_points_every_5_ms():
    t = inp.time_grid_s()
    assert t.shape == (6001,) and t[0] == 0 and t[-1] == pytest.approx(30.0)
    assert np.all(np.diff(t) == pytest.approx(0.005))


def test_legacy_generator_reproduces_the_reference_sequence():
    for seed, scrambled in LEGACY_SCRAMBLED_SEEDS.items():
        assert simulink_random.scramble_seed(seed) == scrambled
    fast, slow = inp.standard_noise(inp.NoiseMode.legacy, None)
    n100, n10 = np.sqrt(0.05 / 0.01) * fast, np.sqrt(0.05 / 0.1) * slow
    np.testing.assert_allclose(n100[:5], LEGACY_N100_FIRST, atol=1e-6)
    np.testing.assert_allclose(n100[501:506], LEGACY_N100_501, atol=1e-6)
    np.testing.assert_allclose(n10[:5], LEGACY_N10_FIRST, atol=1e-6)
    np.testing.assert_allclose(n10[50:53], LEGACY_N10_50, atol=1e-6)


def test_noise_switches_on_at_sample_1002_and_holds_per_block():
    fast, slow = inp.standard_noise(inp.NoiseMode.legacy, None)
    noise = inp.motor_noise_rad_s(fast, slow, DEFAULTS)
    assert np.all(noise[:1002] == 0) and noise[1002] != 0
    # 100 Hz block: samples 2k and 2k+1 hold the same value (right-continuous ZOH).
    assert np.array_equal(noise[1002::2][:-1], noise[1003::2])
    i = 1500
    assert noise[i] == pytest.approx(np.sqrt(5) * fast[i // 2] + np.sqrt(0.5) * slow[i // 20])


def test_independent_noise_has_the_reference_variance():
    rng = np.random.default_rng(123)
    stds = [np.std(inp.motor_noise_rad_s(*inp.standard_noise(inp.NoiseMode.independent, rng), DEFAULTS)[1300:])
            for _ in range(40)]  # fmt: skip
    assert np.mean(stds) == pytest.approx(np.sqrt(5.5), rel=0.05)  # 2.345 rad/s


def test_motor_command_and_throttle():
    prm = DEFAULTS
    t = inp.time_grid_s()
    ramp = inp.motor_ramp_rad_s(t, prm)
    assert np.all(ramp[t <= 5] == 0) and ramp[t >= 6.2567].min() == pytest.approx(628.32)
    assert inp.motor_ramp_rad_s(np.array([5.5]), prm)[0] == pytest.approx(250.0)
    theta = inp.REFERENCE_THROTTLE.sample(np.array([0, 12, 13.5, 16, 18.5, 25, 30]))
    np.testing.assert_allclose(theta, [0.2, 0.2, 0.55, 0.9, 0.6, 0.3, 0.3])


def test_inputs_are_exact_at_samples_and_secant_in_between():
    traj = inp.build_inputs(DEFAULTS, inp.standard_noise(inp.NoiseMode.off, None))
    t = inp.time_grid_s()
    end_of_interval = traj.speed_rad_s[:-1] + traj.speed_slope_rad_s2[:-1] * inp.SAMPLE_TIME_S
    np.testing.assert_allclose(end_of_interval, inp.motor_ramp_rad_s(t[1:], DEFAULTS), atol=1e-9)
    np.testing.assert_allclose(traj.throttle, inp.REFERENCE_THROTTLE.sample(t))


@pytest.mark.parametrize(
    ("times", "values", "message"),
    [((0, 1), (0.2,), "equally many"), ((1, 0), (0.2, 0.3), "strictly increasing"), ((0, 1), (0.2, 1.3), r"1.3")],
)
def test_bad_throttle_profiles_are_rejected(times, values, message):
    with pytest.raises(ParameterError, match=message):
        inp.ThrottleProfile(times, values)
