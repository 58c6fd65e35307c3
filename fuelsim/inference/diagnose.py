"""Fault isolation by fitting: the posterior probability of each catalogue fault for one logged run
(docs/model.md section 11.4).

Each hypothesis is a fault of the catalogue. Its free parameters are the per-run nuisances (the
drawn pump_eta_vol, injector_area and chamber_pressure, with the catalogue's draw distributions as
Gaussian priors, the fault's own draws replacing the healthy ones); the parameters a fault changes
are fixed at the catalogue's value, the only one the paper's faults take (or, with a magnitude
spread, fitted under a log-normal prior around it). A maximum a posteriori fit gives each
hypothesis its Laplace evidence

    log Z = log N - (chi^2 + prior rows^2) / 2 - sum log(prior std) - log det(J^T J) / 2,

with log N = -sum log(std) - n/2 log(2 pi) the likelihood's normalisation, whose last two terms are
the complexity penalty (Occam factor): a free parameter that the data pin down costs about
log(prior width / posterior width). Healthy and pump_leakage share their free parameters and differ
in the efficiency's prior, so the fitted efficiency's place decides. The hypotheses are equally
likely a priori; the posterior is the softmax of log Z (two passes: see `diagnose`). Two
observations are not fitted, since the circuit never sees them:
- a dropped sensor logs exactly 0 at every sample, which no live sensor does: each signal logged
  as all zeros counts for the hypothesis that drops it and `DROP_MISMATCH` nats against every
  other (the signal is left out of every fit);
- the motor noise (the white_noise fault raises its power) is in the logged RPM_Motor, whose
  deviation from the catalogue ramp is scored by its exact Gaussian likelihood under each
  hypothesis's noise power (the two held noise blocks of section 5.2 and the speed sensor's noise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fuelsim.errors import SolverError
from fuelsim.faults.catalogue import FAULTS, Fault
from fuelsim.inference.identify import Identification, identify
from fuelsim.inference.least_squares import Coordinate, Prior
from fuelsim.inference.measurements import Measurement
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import BY_NAME, ParameterSet
from fuelsim.model.randomisation import REFERENCE_DRAWS, Draw
from fuelsim.solver.base import Solver

DROP_MISMATCH = 1e4  # nats against a hypothesis per all-zero signal it does not explain (and back)


@dataclass(frozen=True)
class Hypothesis:
    """One fault's free parameters with their priors, the model parameters it fixes, the motor noise
    power it implies and the signal it drops."""

    fault: Fault
    free: tuple[str, ...]
    priors: tuple[tuple[float, float, bool], ...]  # (centre, std, lognormal) per free parameter
    fixed: tuple[tuple[str, float], ...]
    noise_power: float
    dropped_signal: str | None

    @property
    def fit_key(self) -> tuple:
        """Hypotheses with one key share one fit (they differ only in what is not fitted)."""
        return self.free, self.priors, self.fixed


def _draw_prior(draw: Draw) -> tuple[float, float, bool]:
    centre = draw.centre * draw.to_si
    std = draw.spread * centre if draw.relative else draw.spread * draw.to_si
    return centre, std, False


def hypothesis(fault: Fault, magnitude_log_std: float = 0.0) -> Hypothesis:
    """A catalogue fault as a hypothesis (module docstring). The paper's faults have one magnitude
    each, so by default their changed parameters are fixed at it (a point prior); with
    `magnitude_log_std` > 0 they are fitted too, under a log-normal prior that wide around it."""
    draws = {d.parameter: d for d in REFERENCE_DRAWS + fault.draws}
    free = list(draws)
    priors = [_draw_prior(draws[n]) for n in free]
    fixed = []
    noise_power = BY_NAME["noise_power"].default
    for name, value in fault.parameters.items():
        if BY_NAME[name].role != "model":
            if name == "noise_power":
                noise_power = float(value)
        elif magnitude_log_std > 0:
            free.append(name)
            priors.append((float(value), magnitude_log_std, True))
        else:
            fixed.append((name, float(value)))
    return Hypothesis(fault, tuple(free), tuple(priors), tuple(fixed), noise_power, fault.dropped_signal)


HYPOTHESES = tuple(hypothesis(f) for f in FAULTS)


def theta_priors(hyp: Hypothesis) -> list[Prior]:
    """The priors on the fit's coordinates (log or linear, fuelsim.inference.least_squares)."""
    out = []
    for name, (centre, std, lognormal) in zip(hyp.free, hyp.priors, strict=True):
        coordinate = Coordinate(BY_NAME[name])
        if lognormal:
            out.append(Prior(math.log(centre), std))
        else:  # a Gaussian in value, carried to theta by its slope at the centre
            out.append(Prior(coordinate.to_theta(centre), std / coordinate.value_per_theta(centre)))
    return out


def motor_noise_log_likelihood(measurement: Measurement, noise_power: float) -> float:
    """log p(logged RPM_Motor | noise power): its deviation from the catalogue ramp, per slow block.

    Within one slow noise block (20 samples) the speed is fast block (2 samples, variance P/0.01)
    plus slow block (variance P/0.1) plus the speed sensor's noise, so the 10 pair means of a block
    have covariance a I + (P/0.1) 1 1^T with a = P/0.01 + s^2/2: eigenvalues a (9 times) and a + 100 P.
    """
    defaults = ParameterSet()
    t = measurement.time_s
    j = REFERENCE.index("output", "RPM_Motor")
    deviation = measurement.signals[:, j] - inp.motor_ramp_rad_s(t, defaults)
    fast = int(round(inp.NOISE_FAST_PERIOD_S / inp.SAMPLE_TIME_S))
    slow = int(round(inp.NOISE_SLOW_PERIOD_S / inp.SAMPLE_TIME_S))
    first = int(math.ceil(defaults["noise_start"] / inp.NOISE_SLOW_PERIOD_S - 1e-9)) * slow
    n_blocks = (len(t) - first) // slow
    blocks = deviation[first : first + n_blocks * slow].reshape(n_blocks, slow // fast, fast).mean(axis=2)
    sensor_var = float(np.mean(measurement.std()[first : first + n_blocks * slow, j] ** 2))
    a = noise_power / inp.NOISE_FAST_PERIOD_S + sensor_var / fast
    b = a + (slow // fast) * noise_power / inp.NOISE_SLOW_PERIOD_S
    m = blocks.shape[1]
    mean = blocks.mean(axis=1)
    spread = ((blocks - mean[:, None]) ** 2).sum(axis=1)
    per_block = (m - 1) * math.log(a) + math.log(b) + spread / a + m * mean**2 / b + m * math.log(2 * math.pi)
    return float(-0.5 * per_block.sum())


@dataclass(frozen=True)
class Ranked:
    """One hypothesis of a diagnosis: its posterior probability, log evidence and fit."""

    fault: str
    probability: float
    log_evidence: float
    fitted: dict[str, float]
    residual_rms: float  # RMS of the weighted residuals (1 = at the sensors' noise level)
    converged: bool


@dataclass(frozen=True)
class Diagnosis:
    run: int
    ranking: tuple[Ranked, ...]  # best first
    dropped_signals: tuple[str, ...]

    @property
    def best(self) -> str:
        return self.ranking[0].fault

    def to_json(self) -> dict:
        return {
            "run": self.run,
            "ranking": [
                {
                    "fault": r.fault,
                    "probability": r.probability,
                    "log_evidence": r.log_evidence,
                    "fitted": r.fitted,
                    "residual_rms": r.residual_rms,
                    "converged": r.converged,
                }
                for r in self.ranking
            ],
            "dropped_signals": list(self.dropped_signals),
        }


def _log_evidence(fit: Identification, priors: Sequence[Prior]) -> float:
    result = fit.fit
    log_det = result.log_det_hessian()
    return fit.log_normaliser - 0.5 * result.objective - sum(math.log(p.std) for p in priors) - 0.5 * log_det


def _fit(measurement, solver, hyp: Hypothesis, start=None, std=None, balance=True):
    """(fit, log evidence without the unfitted terms) of one hypothesis; (None, -inf) where it cannot run."""
    priors = theta_priors(hyp)
    if start is None:
        start = {
            n: min(max(c, BY_NAME[n].lower), BY_NAME[n].upper)
            for n, (c, _, _) in zip(hyp.free, hyp.priors, strict=True)
        }
    try:
        fit = identify(measurement, solver, hyp.free, start, dict(hyp.fixed), priors=priors, balance=balance, std=std)
    except SolverError:
        return None, -math.inf
    return fit, _log_evidence(fit, priors)


def diagnose(measurement: Measurement, solver: Solver, hypotheses: Sequence[Hypothesis] = HYPOTHESES) -> Diagnosis:
    """Rank `hypotheses` for `measurement` by posterior probability (module docstring)."""
    dropped = measurement.dropped_signals()
    noise_terms = {p: motor_noise_log_likelihood(measurement, p) for p in {h.noise_power for h in hypotheses}}

    def unfitted_terms(hyp: Hypothesis) -> float:
        unexplained = len([s for s in dropped if s != hyp.dropped_signal])
        claimed_live = hyp.dropped_signal is not None and hyp.dropped_signal not in dropped
        return noise_terms[hyp.noise_power] - DROP_MISMATCH * (unexplained + claimed_live)

    # Pass 1: every fit with the weights of its own point; pass 2: every other fit again (from its
    # optimum) with the weights of the best one's point, so that all evidences share one likelihood.
    keys = list(dict.fromkeys(h.fit_key for h in hypotheses))
    first = {h.fit_key: h for h in reversed(hypotheses)}
    fits = {key: _fit(measurement, solver, first[key]) for key in keys}
    best = max(hypotheses, key=lambda h: fits[h.fit_key][1] + unfitted_terms(h)).fit_key
    common = fits[best][0]
    if common is not None:
        for key in keys:
            if key != best and fits[key][0] is not None:
                fits[key] = _fit(measurement, solver, first[key], fits[key][0].estimates, common.std, balance=False)
    scored = [(h, fits[h.fit_key][0], fits[h.fit_key][1] + unfitted_terms(h)) for h in hypotheses]
    log_zs = np.array([s[2] for s in scored])
    finite = np.isfinite(log_zs)
    weights = np.zeros_like(log_zs)
    if finite.any():
        weights[finite] = np.exp(log_zs[finite] - log_zs[finite].max())
        weights /= weights.sum()
    ranking = []
    for (hyp, fit, log_z), probability in zip(scored, weights, strict=True):
        rms = math.inf if fit is None else math.sqrt(fit.fit.chi_squared / max(fit.fit.residuals.size, 1))
        ranking.append(
            Ranked(
                fault=hyp.fault.name,
                probability=float(probability),
                log_evidence=float(log_z),
                fitted={} if fit is None else dict(fit.estimates),
                residual_rms=rms,
                converged=fit is not None and fit.converged,
            )
        )
    ranking.sort(key=lambda r: (-r.probability, -r.log_evidence))
    return Diagnosis(measurement.run, tuple(ranking), dropped)
