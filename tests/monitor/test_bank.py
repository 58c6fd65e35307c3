"""The bank of hypotheses (fuelsim.monitor.bank): each hypothesis's step is the Kalman filter's
update of its nuisances and magnitude, scored by the innovation's exact Gaussian log-likelihood
under R + H Sigma H'; one sample's evidence against a hypothesis is bounded; the kinds' nuisance
directions are the parameters' derivatives; a large abrupt fault is fitted from its range's grid."""

from __future__ import annotations

import numpy as np
import pytest

from fuelsim import stream as live
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import ParameterSet
from fuelsim.monitor import Monitor, monitor_records
from fuelsim.monitor.bank import EVIDENCE_CAP, Bank, Buffered
from fuelsim.monitor.hypotheses import Hypotheses, circuit_kinds

NUISANCES = [REFERENCE.parameter_names.index(n) for n in ("pump_eta_vol", "injector_area", "chamber_pressure")]


class LinearModel:
    """A bank whose signals are linear in the parameters, y = C p: its dY along S is C S, exactly."""

    def __init__(self, n_p: int, n_y: int, seed: int = 0):
        self.C = np.random.default_rng(seed).normal(size=(n_y, n_p))

    def bank(self, x, z_guesses, u, ps, seeds):
        return z_guesses, ps @ self.C.T, np.einsum("yp,hpk->hyk", self.C, seeds), np.zeros(len(ps))


def _bank(scale: np.ndarray, seed: int = 0):
    hypotheses = Hypotheses(circuit_kinds())
    defaults = np.array(ParameterSet().model_vector())
    theta = np.log(defaults[NUISANCES])
    model = LinearModel(len(defaults), 6, seed)
    model.C /= scale  # signals of order one at the default parameters
    P = np.diag([1e-4, 4e-4, 9e-4])
    n = len(hypotheses.kinds)
    phi = 0.5 * (hypotheses.clip(np.full(n, -np.inf)) + hypotheses.clip(np.full(n, np.inf)))  # mid-range
    bank = Bank(model, hypotheses, defaults, NUISANCES, theta, P, phi, np.zeros(5), np.zeros((3, 3)), 0.0, 1.0)
    bank.fitted = True
    return bank, model


def test_a_step_is_the_kalman_update_and_the_exact_likelihood():
    defaults = np.array(ParameterSet().model_vector())
    bank, model = _bank(np.abs(defaults)[None, :] * len(defaults))
    rng = np.random.default_rng(1)
    R = np.diag(rng.uniform(0.5, 2.0, 6)) * 1e-2
    ps, _ = bank.parameters()
    y = ps[3] @ model.C.T + rng.normal(0, 0.05, 6)  # near hypothesis 3's prediction: nothing is clipped
    item = Buffered(0.0, np.zeros(1), np.zeros(2), y, np.linalg.inv(R), np.diag(R).copy())
    rows = np.arange(6)
    before_w, before_sigma, before_score = bank._w(), bank.Sigma.copy(), bank.score.copy()
    _, directions = bank.parameters()
    bank.step(item, rows)
    increments = bank.score - before_score
    expected = []
    for h in range(bank.size):
        H = model.C @ directions[h]
        S = R + H @ before_sigma[h] @ H.T
        nu = y - ps[h] @ model.C.T
        gain = before_sigma[h] @ H.T @ np.linalg.inv(S)
        assert np.allclose(bank._w()[h], before_w[h] + gain @ nu, rtol=1e-9, atol=1e-12)
        assert np.allclose(bank.Sigma[h], before_sigma[h] - gain @ H @ before_sigma[h], rtol=1e-6, atol=1e-15)
        log_det = np.linalg.slogdet(S)[1] - np.linalg.slogdet(R)[1]
        expected.append(-0.5 * (nu @ np.linalg.solve(S, nu) + log_det))
    expected = np.array(expected)
    best = expected.max()
    assert np.allclose(increments, np.maximum(expected, best - EVIDENCE_CAP), rtol=1e-6, atol=1e-6)


def test_one_sample_counts_at_most_the_cap_against_a_hypothesis():
    defaults = np.array(ParameterSet().model_vector())
    bank, model = _bank(np.abs(defaults)[None, :] * len(defaults), seed=2)
    ps, _ = bank.parameters()
    R = np.eye(6) * 1e-10  # every other hypothesis far off: its innovations clipped, its evidence capped
    item = Buffered(0.0, np.zeros(1), np.zeros(2), ps[5] @ model.C.T, np.linalg.inv(R), np.diag(R).copy())
    before = bank.score.copy()
    bank.step(item, np.arange(6))
    increments = bank.score - before
    assert increments.max() - increments.min() <= EVIDENCE_CAP + 1e-9
    assert int(np.argmax(increments)) == 5


def test_nuisance_directions_are_the_parameters_derivatives():
    hypotheses = Hypotheses(circuit_kinds())
    healthy = np.repeat(np.array(ParameterSet().model_vector())[None, :], len(hypotheses.kinds), axis=0)
    phi = np.random.default_rng(3).uniform(0.05, 0.6, len(hypotheses.kinds))
    p, _ = hypotheses.parameters(healthy, phi)
    assert np.allclose(p, hypotheses.parameters(healthy[0], phi)[0])  # rows as one vector
    directions = hypotheses.nuisance_directions(healthy, phi, NUISANCES)
    for c, i in enumerate(NUISANCES):
        moved = healthy.copy()
        moved[:, i] *= np.exp(1e-7)
        numeric = (hypotheses.parameters(moved, phi)[0] - p) / 1e-7
        assert np.allclose(directions[:, :, c], numeric, rtol=1e-5, atol=1e-12 * np.abs(p).max())


WEAR = """
throttle = "random"
speed = "random"
duration = 30.0
[[faults]]
component = "pump"
kind = "wear"
magnitude = 0.7
onset = 14.0
"""


@pytest.mark.parametrize("seed", [21])
def test_a_large_wear_is_fitted_and_held_to_the_end(tmp_path, seed):
    """Far from a large fault every innovation is clipped: the first fit starts from its range's
    grid, and the integrated evidence keeps the kind (it ended as pump.leakage or a valve before)."""
    (tmp_path / "wear.toml").write_text(WEAR)
    request = live.stream_request(scenario=str(tmp_path / "wear.toml"), runs=1, seed=seed, sensor_noise="default")
    monitor = Monitor()
    true_index = monitor.kind_names.index("pump.wear")
    posterior = []

    def samples():
        names = REFERENCE.signal_names
        for run in live.simulate_runs(request):
            for t, row in zip(run.time_s.tolist(), run.signals.tolist(), strict=True):
                yield "sample", {"run": 0, "t": t, "signals": dict(zip(names, row, strict=True))}
                if monitor.bank is not None and monitor.bank.fitted:
                    posterior.append(monitor.posterior()[true_index])

    [summary] = monitor_records(samples(), monitor)
    assert summary["kind"] == "pump.wear" and abs(summary["onset_s"] - 14.0) <= 0.25
    assert abs(summary["estimates"]["pump.wear.magnitude"]["value"] - 0.7) < 0.03
    assert np.mean(posterior) >= 0.9


def test_a_nuisance_that_moves_is_a_slow_fault_and_one_that_holds_is_not():
    monitor = Monitor()
    monitor.start_run(0)
    monitor.running = 10 * monitor._warmup
    monitor.P = np.diag((0.01 * monitor.prior_std) ** 2)  # well determined
    start = monitor.prior_mean.copy()
    steps = monitor._past.maxlen
    for k in range(steps):  # healthy: the estimate wanders by 0.1 prior std over the lag
        monitor.theta = start + 0.1 * monitor.prior_std * np.sin(k / steps * np.pi)
        assert monitor._moved() is None
    for k in range(steps):  # a slow fault learnt into pump_eta_vol: 0.4 prior std over the lag
        monitor.theta = start + np.array([0.4 * k / steps, 0.0, 0.0]) * monitor.prior_std
        before = monitor._moved()
        if before is not None:
            break
    assert before is not None and k < steps - 1
    assert np.abs(before - start).max() < 0.2 * monitor.prior_std.max()  # the estimate before the move
    monitor.P = np.diag(monitor.prior_std**2)  # not determined: no detection from a move
    monitor.theta = start + monitor.prior_std
    assert monitor._moved() is None
