"""`diagnose --kinds` picks the right kind among those that fit alike (issue 21): a sensor's gain, drift
and bias, and an intermittent fault's pattern (docs/model.md#diagnose-kinds)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from fuelsim.faults.catalogue import get_fault
from fuelsim.faults.kinds import FaultSpec, get_kind
from fuelsim.faults.profiles import Profile
from fuelsim.inference.catalogue_fit import Scored
from fuelsim.inference.diagnose import diagnose
from fuelsim.inference.hypotheses import ABRUPT, Term
from fuelsim.inference.measurements import from_signals
from fuelsim.inference.retries import gain_noise
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for


@pytest.fixture(scope="module")
def solver():
    return get_solver(options_for("trapezoid"))


def diagnosed(solver, spec: FaultSpec, index: int = 3, seed: int = 7):
    sensors = default_sensor_model(solver.model.signal_names)
    plan = plan_run(index, seed, get_fault("healthy"), 0, {}, NoiseMode.independent, sensors, extra=(spec,))
    return diagnose(from_signals(simulate_run(plan, solver), sensors, run=index), solver, kinds=True).ranking[0]


def test_a_gain_on_a_steady_signal_is_named_a_gain(solver):
    """After 20 s the throttle holds and every signal with it: a gain then moves its reading as a bias
    of (g - 1) y would, and only the reading's noise, multiplied by g too, tells them apart."""
    best = diagnosed(solver, FaultSpec(get_kind("sensor", "gain"), 0.92, Profile("abrupt", 21.0), "Flow_Engine1"))
    assert best.fault == "sensor.gain@Flow_Engine1"
    assert best.probability > 0.9
    assert best.fitted["magnitude"] == pytest.approx(0.92, abs=0.005)
    assert abs(best.fitted["onset_s"] - 21.0) <= 0.2


def test_a_drift_is_named_a_drift_not_a_ramp_cut_by_the_runs_end(solver):
    """A drift is an incipient bias whose ramp never ends: its onset scanned with its offset from that
    onset, and the cut ramp scored by the drift's evidence times their priors' ratio on the slope."""
    best = diagnosed(solver, FaultSpec(get_kind("sensor", "drift"), -2e-6, Profile("abrupt", 8.0), "Flow_Engine3"))
    assert best.fault == "sensor.drift@Flow_Engine3"
    assert best.profile == "abrupt"
    assert best.fitted["magnitude"] == pytest.approx(-2e-6, rel=0.1)
    assert abs(best.fitted["onset_s"] - 8.0) <= 0.2


def test_an_intermittent_gain_is_named_a_gain_not_the_bias_its_screen_ties_with(solver):
    """Over an intermittent fault's short on-times the reading holds still: a gain's screen ties with
    a bias's of (g - 1) y, and the bias alone used to be fitted and named. The leader's sibling is
    fitted from its point, and the noise the gain scales names it."""
    profile = Profile("intermittent", 16.795, period_s=0.7, duty=0.37)
    best = diagnosed(solver, FaultSpec(get_kind("sensor", "gain"), 0.948, profile, "Flow_Engine1"))
    assert best.fault == "sensor.gain@Flow_Engine1" and best.profile == "intermittent"
    assert best.probability > 0.9
    assert best.fitted["magnitude"] == pytest.approx(0.948, abs=0.003)
    assert abs(best.fitted["onset_s"] - 16.795) <= 0.2
    assert best.fitted["period_s"] == pytest.approx(0.7, rel=0.01)


def test_an_intermittent_drift_is_named_a_drift_from_its_own_onset_not_a_later_bias(solver):
    """A drift's first on-times are too small to see, and a bias fitted from two periods later
    (24.045 s) used to be named. The drift is started from the onset, whole periods before the
    bias's, whose pattern scores best, with the slope that gives the bias's mean offset."""
    profile = Profile("intermittent", 15.245, period_s=4.4, duty=0.22)
    best = diagnosed(solver, FaultSpec(get_kind("sensor", "drift"), -2.4e-6, profile, "Flow_Engine4"))
    assert best.fault == "sensor.drift@Flow_Engine4" and best.profile == "intermittent"
    assert best.probability > 0.9
    assert best.fitted["magnitude"] == pytest.approx(-2.4e-6, rel=0.05)
    assert abs(best.fitted["onset_s"] - 15.245) <= 0.2


def test_a_large_intermittent_fault_is_named_intermittent_with_its_first_activation(solver):
    """A large fault moves the circuit where the healthy fit's linear screen says little: the leading
    kind is retried intermittent from its exact runs, and the pattern's grid climbs to its best."""
    profile = Profile("intermittent", 6.0, period_s=4.5, duty=0.66)
    best = diagnosed(solver, FaultSpec(get_kind("sov", "partial_closure"), 0.44, profile))
    assert best.fault == "sov.partial_closure"
    assert best.profile == "intermittent"
    assert best.probability > 0.99
    assert best.residual_rms < 1.1
    assert abs(best.fitted["onset_s"] - 6.0) <= 0.2
    assert best.fitted["period_s"] == pytest.approx(4.5, rel=0.01)
    assert best.fitted["duty"] == pytest.approx(0.66, abs=0.02)


def _gain_hypothesis(residual_std: float, gain: float = 0.85, onset_s: float = 20.0):
    """A fitted sensor gain on Flow_Engine1 (abrupt at `onset_s`) whose whitened residuals on that
    signal have `residual_std` after the onset (1 elsewhere)."""
    signals = ("Flow_Engine1", "p_Pump")
    t = np.arange(6001) * 0.005
    rng = np.random.default_rng(1)
    r = rng.standard_normal((len(t), len(signals)))
    r[t >= onset_s, 0] *= residual_std
    term = Term(get_kind("sensor", "gain"), ABRUPT, "Flow_Engine1")
    fit = SimpleNamespace(
        std=np.ones_like(r), fit=SimpleNamespace(residuals=r.ravel()), weights=SimpleNamespace(counted=None)
    )
    kind_fit = SimpleNamespace(values={term.label: {"magnitude": gain, "onset_s": onset_s}})
    measurement = SimpleNamespace(time_s=t, fitted_signals=lambda: list(signals))
    return measurement, Scored((term,), None, fit, 0.0, kind_fit), int((t >= onset_s).sum())


def test_a_gains_likelihood_scales_its_readings_noise():
    """A gain multiplies the noisy reading: residuals whose spread is g after the onset are what it
    predicts (about N/2 (g^2 - 1 - log g^2) nats for it), a spread of 1 is what a bias predicts."""
    measurement, scaled, n = _gain_hypothesis(0.85)
    gained = gain_noise(measurement, [scaled])[0].log_z
    assert gained == pytest.approx(n / 2 * (0.85**2 - 1 - math.log(0.85**2)), rel=0.15)
    measurement, unscaled, n = _gain_hypothesis(1.0)
    lost = gain_noise(measurement, [unscaled])[0].log_z
    assert lost == pytest.approx(-n / 2 * (1 / 0.85**2 - 1 - math.log(1 / 0.85**2)), rel=0.15)


def test_a_prv_leak_whose_screen_ties_with_a_bias_of_its_flow_is_fitted_and_named(solver):
    """Far from the healthy fit the linear screen misses the fits by far more than its margin, and a
    PRV leak (the bypass takes back the flow it loses) screens within 1 % of a bias of Flow_PRV, which
    alone used to be fitted: candidates screened within a share of that miss are fitted too."""
    spec = FaultSpec(get_kind("prv", "leakage"), 8.8e-8, Profile("incipient", 6.3, 14.6))
    best = diagnosed(solver, spec)
    assert best.fault == "prv.leakage" and best.profile == "incipient"
    assert best.fitted["magnitude"] == pytest.approx(8.8e-8, rel=0.05)
    assert abs(best.fitted["onset_s"] - 6.3) <= 0.2


def test_a_pairs_prv_leak_is_not_left_to_the_gain_of_its_flow_that_mimics_it(solver):
    """The greedy pair chose its first fault while the second was unexplained: a PRV leak screened
    just above a Flow_PRV gain, which the pair then kept. The pairs are searched again from the
    leading pair's second fault alone."""
    specs = (
        FaultSpec(get_kind("bypass_valve", "setpoint_drift"), -5.1e5, Profile("abrupt", 9.5)),
        FaultSpec(get_kind("prv", "leakage"), 5.7e-8, Profile("abrupt", 13.0)),
    )
    sensors = default_sensor_model(solver.model.signal_names)
    plan = plan_run(3, 7, get_fault("healthy"), 0, {}, NoiseMode.independent, sensors, extra=specs)
    best = diagnose(from_signals(simulate_run(plan, solver), sensors, run=3), solver, kinds=True).ranking[0]
    assert sorted(f["fault"] for f in best.faults) == ["bypass_valve.setpoint_drift", "prv.leakage"]
    onsets = {f["fault"]: f["onset_s"] for f in best.faults}
    assert abs(onsets["bypass_valve.setpoint_drift"] - 9.5) <= 0.2 and abs(onsets["prv.leakage"] - 13.0) <= 0.2
