"""Fault isolation by fitting: the posterior probability of each fault hypothesis for one logged run
(docs/model.md#diagnose, #diagnose-kinds).

Each hypothesis of the catalogue is one of its faults. Its free parameters are the per-run nuisances
(the drawn pump_eta_vol, injector_area and chamber_pressure, with the catalogue's draw distributions
as Gaussian priors, the fault's own draws replacing the healthy ones); the parameters a fault
changes are fixed at the catalogue's value, the only one the paper's faults take (or, with a
magnitude spread, fitted under a log-normal prior around it). A maximum a posteriori fit gives each
hypothesis its Laplace evidence

    log Z = log N - (chi^2 + prior rows^2) / 2 - sum log(prior std) - log det(J^T J) / 2,

with log N the likelihood's normalisation, whose last two terms are the complexity penalty (Occam
factor): a free parameter the data pin down costs about log(prior width / posterior width). With
the kinds (`kinds`), the hypotheses also hold every fault kind with a time profile, one or two of
them (fuelsim.inference.hypotheses, fault_fit). The posterior is the softmax of log Z plus the log
prior probabilities. Observations the circuit never sees are scored apart:

- readings of exactly 0, or one value held by a noisy sensor (fuelsim.inference.readings), count
  for the hypotheses that explain them and `MISMATCH` nats against every other, and are left out
  of every fit;
- the motor noise (the white_noise fault raises its power) is in the logged RPM_Motor, whose
  deviation from the speed command is scored by its exact Gaussian likelihood under each
  hypothesis's noise power.

All hypotheses are compared under one likelihood: the weights (the sensors' noise and the rebuilt
speed's error, which moves every signal of a noise block at once, as one shared error per block)
are the healthy fit's, then those of the leading hypothesis's point, with which the close
competitors are fitted again. What keeps a diagnosis cheap: one healthy fit and one sensitivity run
at it serve every hypothesis (fuelsim.inference.screen); the screens say which are worth a fit and
where it starts; a second fault is looked for only where the best single one leaves the data above
their noise; with the kinds, they are searched before the catalogue's faults, so that a far fault
whose screen cannot reach the best kind fit is not fitted (catalogue_fit.catalogue_fits); the fits
stop at a tenth of a chi^2 (least_squares.EVIDENCE_CHI2_TOLERANCE); the leader's weights and its
refit with them are computed once (kind_search); and the linear algebra, products of long thin
matrices, runs on one BLAS thread.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fuelsim.inference import retries
from fuelsim.inference import screen as screens

# (_fit, hypothesis, theta_priors: the names the tests and benchmarks know from here)
from fuelsim.inference.catalogue_fit import (  # noqa: F401
    HEALTHY_HYPOTHESIS,
    HYPOTHESES,
    NUISANCES,
    Hypothesis,
    Scored,
    _fit,
    catalogue_fits,
    counted_entries,
    fit_catalogue,
    hypothesis,
    is_healthy,
    linearisation_of,
    motor_noise_log_likelihood,
    prior_of,
    theta_priors,
)
from fuelsim.inference.hypotheses import BY_KEY, Term, circuit_kinds, kind_terms
from fuelsim.inference.kind_search import Once, search_kinds, search_pairs, second_pass, swap_pairs
from fuelsim.inference.least_squares import ONE_BLAS_THREAD
from fuelsim.inference.measurements import Measurement
from fuelsim.inference.readings import MISMATCH, exact_readings
from fuelsim.model.parameters import BY_NAME
from fuelsim.solver.base import Solver

# the best fit's residual RMS (in units of the data's noise) above which the data are not explained
UNEXPLAINED_RMS = 1.1
DROP_MISMATCH = MISMATCH  # nats against a hypothesis per exact reading it does not explain (and back)


def kinds_of(parts: Sequence[str] = ()) -> tuple[Term, ...]:
    """The kinds a diagnosis of a run logged with the physics `parts` fits (the stuck and dropped
    readings are recognised from the log itself): the circuit kinds of its model, the sensor kinds."""
    sensors = [BY_KEY[k] for k in ("sensor.bias", "sensor.gain", "sensor.drift")]
    return kind_terms(circuit_kinds(tuple(parts))) + kind_terms(sensors)


KIND_TERMS = kinds_of()  # the reference model's


@dataclass(frozen=True)
class Ranked:
    """One hypothesis of a diagnosis: its posterior probability, log evidence and fit."""

    fault: str  # a catalogue fault, a kind's component.kind(@signal), or several joined by " + "
    probability: float
    log_evidence: float
    fitted: dict[str, float]  # the nuisances, and a kind's magnitude (its unit), onset_s, duration_s, ...
    residual_rms: float  # RMS of the weighted residuals (1 = at the sensors' noise level)
    converged: bool
    profile: str | None = None  # a kind's time profile (several joined by " + "); None for the catalogue's
    faults: tuple[dict, ...] = ()  # each fault of the hypothesis: fault, profile, signal and its values
    at_bound: tuple[str, ...] = ()  # fitted values at a bound of their range
    unidentified: tuple[str, ...] = ()  # what the data cannot tell (a ramp cut by the run's end, ...)
    screened: bool = False  # not fitted: its evidence is the screen's (far below the best)

    @property
    def label(self) -> str:
        """The hypothesis as printed: a catalogue fault's name, or kinds with their profiles."""
        return self.fault if self.profile is None else f"{self.fault} ({self.profile})"

    def to_json(self) -> dict:
        return {
            "fault": self.fault,
            "probability": self.probability,
            "log_evidence": self.log_evidence,
            "fitted": self.fitted,
            "residual_rms": self.residual_rms,
            "converged": self.converged,
            "profile": self.profile,
            "faults": [dict(f) for f in self.faults],
            "at_bound": list(self.at_bound),
            "unidentified": list(self.unidentified),
            "screened": self.screened,
        }


@dataclass(frozen=True)
class Diagnosis:
    run: int
    ranking: tuple[Ranked, ...]  # best first
    dropped_signals: tuple[str, ...]
    screened_out: tuple[str, ...] = ()  # kinds not fitted (as "label (profile)"): far worse in the linearised screen
    readings: tuple[str, ...] = ()  # exact readings seen (dropouts, stuck sensors), as their faults

    @property
    def best(self) -> str:
        return self.ranking[0].fault

    @property
    def explained(self) -> bool:
        """Whether the best hypothesis's fit reaches the data's noise (`UNEXPLAINED_RMS`): where it
        does not, the ranking compares poor fits (a fault outside the hypotheses, or one whose
        screen let no fit of it through) and its probabilities say which is least bad, no more."""
        return bool(self.ranking) and self.ranking[0].residual_rms <= UNEXPLAINED_RMS

    def to_json(self) -> dict:
        return {
            "run": self.run,
            "explained": self.explained,
            "ranking": [r.to_json() for r in self.ranking],
            "dropped_signals": list(self.dropped_signals),
            "screened_out": list(self.screened_out),
            "readings": list(self.readings),
        }


@ONE_BLAS_THREAD
def diagnose(
    measurement: Measurement,
    solver: Solver,
    hypotheses: Sequence[Hypothesis] = HYPOTHESES,
    kinds: Sequence[Term] | bool = (),
    pairs: bool = True,
    jobs: int = 1,
) -> Diagnosis:
    """Rank `hypotheses` (the catalogue) for `measurement` by posterior probability, and with `kinds`
    (True: every kind of the run's model, `kinds_of`) the fault kinds too, each with its magnitude and timing fitted,
    with `pairs` two faults at once where one leaves the data unexplained (module docstring);
    `jobs` worker processes for the fits."""
    kinds = kinds_of(measurement.physics) if kinds is True else tuple(kinds or ())
    with_kinds = bool(kinds)
    dropped = measurement.dropped_signals()
    readings = exact_readings(measurement)
    columns = [measurement.signal_names.index(n) for n in measurement.fitted_signals()]
    counted = counted_entries(measurement, columns, readings)
    once = Once()  # the refits and weights asked for twice, computed once
    powers = {h.noise_power for h in hypotheses} | {BY_NAME["noise_power"].default}
    noise_terms = {p: motor_noise_log_likelihood(measurement, p) for p in powers}

    # the healthy fit: its point gives the common weights, its Jacobian every screen
    healthy_fit, healthy_z = fit_catalogue(measurement, solver, HEALTHY_HYPOTHESIS, counted=counted)
    scored: list[Scored] = []
    screened_out: tuple[str, ...] = ()
    by_key = {}
    if healthy_fit is None:  # nothing runs at the nominal point: every catalogue fault fitted on its own
        for hyp in hypotheses:
            fit, z = fit_catalogue(measurement, solver, hyp, counted=counted)
            by_key.setdefault(hyp.fit_key, (fit, z, False))
    else:
        weights = healthy_fit.weights
        nuisances = dict(healthy_fit.estimates)
        kinds_circuit = [t.kind for t in kinds if t.circuit]
        circuit_kinds = list({k.key: k for k in kinds_circuit}.values())
        lin = (
            screens.linearise(measurement, solver, nuisances, weights, circuit_kinds, counted=counted)
            if with_kinds
            else linearisation_of(healthy_fit, measurement, solver, counted)
        )
        by_key[HEALTHY_HYPOTHESIS.fit_key] = (healthy_fit, healthy_z, False)
        if with_kinds:  # first: the best kind fit tells which far catalogue faults are not worth a fit
            found, screened_out = search_kinds(
                measurement, solver, kinds, lin, healthy_fit, weights, counted, jobs, once
            )
            found += retries.intermittent_retries(measurement, solver, found, weights, counted)
            found += retries.pattern_transfers(measurement, solver, found, kinds, weights, counted)
            found += retries.sensor_siblings(measurement, solver, found, kinds, weights, counted)
            scored += retries.best_of_each(found)
        rival = max((s.log_z for s in scored), default=-math.inf)
        by_key.update(
            catalogue_fits(measurement, solver, hypotheses, lin, weights, nuisances, healthy_z, counted, rival)
        )
    for hyp in hypotheses:
        fit, z, screened = by_key.get(hyp.fit_key, (None, -math.inf, False))
        scored.append(Scored((), hyp, fit, z, screened=screened))
    scored = second_pass(measurement, solver, scored, healthy_fit, counted, hypotheses, once)
    if with_kinds and pairs and healthy_fit is not None:
        # a second fault only where the best single one, fitted under its own point's weights,
        # leaves the data above their noise
        more = search_pairs(measurement, solver, kinds, scored, healthy_fit, counted)
        if more:
            scored = second_pass(measurement, solver, scored + more, healthy_fit, counted, hypotheses, once)
            swapped = swap_pairs(measurement, solver, kinds, scored, healthy_fit, counted)
            if swapped:
                scored = second_pass(measurement, solver, scored + swapped, healthy_fit, counted, hypotheses, once)
    if with_kinds:
        scored = retries.gain_noise(measurement, retries.cut_ramps_as_drifts(measurement, scored))
    ranking = _ranking(measurement, scored, readings, noise_terms, dropped, with_kinds)
    return Diagnosis(measurement.run, ranking, dropped, screened_out, tuple(r.term.label for r in readings))


def _term_dict(term: Term, values: dict) -> dict:
    out = {"fault": term.label, "kind": term.kind.key, "profile": term.profile.value, "signal": term.signal}
    return out | {k: float(v) for k, v in values.items() if v is not None}


_OWN = ("fault", "kind", "profile", "signal")


def _ranked(s: Scored, log_z: float, probability: float) -> Ranked:
    fit = s.fit
    terms = (*s.terms, *(r.term for r in s.readings))
    values = dict(s.kind_fit.values) if s.kind_fit else {}
    values |= {r.term.label: r.values() for r in s.readings}
    faults = tuple(_term_dict(t, values.get(t.label, {})) for t in terms)
    names = [] if is_healthy(s.catalogue) and terms else [s.catalogue.fault.name] if s.catalogue else []
    label = " + ".join([*names, *(t.label for t in terms)])
    fitted = {} if fit is None else {k: v for k, v in fit.estimates.items() if k in NUISANCES or not s.terms}
    for f in faults:
        prefix = "" if len(faults) == 1 else f"{f['fault']}:"
        fitted |= {prefix + k: v for k, v in f.items() if k not in _OWN}
    n_counted = fit.weights.n_counted if fit is not None and fit.weights is not None else 1
    rms = math.inf if fit is None else math.sqrt(fit.fit.chi_squared / max(n_counted, 1))
    at_bound = tuple(s.kind_fit.at_bound) if s.kind_fit else (tuple(fit.at_bound) if fit is not None else ())
    return Ranked(
        fault=label,
        probability=float(probability),
        log_evidence=float(log_z),
        fitted=fitted,
        residual_rms=rms,
        converged=fit is not None and fit.converged,
        profile=" + ".join(t.profile.value for t in terms) if terms else None,
        faults=faults,
        at_bound=at_bound,
        unidentified=tuple(s.kind_fit.unidentified) if s.kind_fit else (),
        screened=s.screened,
    )


def _ranking(measurement, scored, readings, noise_terms, dropped, with_kinds) -> tuple[Ranked, ...]:
    """Every hypothesis with its prior and the terms the circuit never sees, as posterior probabilities."""
    entries = []
    default_power = BY_NAME["noise_power"].default
    for s in scored:
        hyp = s.catalogue
        explained = set()
        if hyp is not None and hyp.dropped_signal is not None:
            explained = {id(r) for r in readings if r.signal == hyp.dropped_signal and r.samples.all()}
        claimed_live = hyp is not None and hyp.dropped_signal is not None and hyp.dropped_signal not in dropped
        others = tuple(r for r in readings if id(r) not in explained)
        s.readings = others if with_kinds else ()  # with the kinds, the readings' faults join every hypothesis
        log_z = s.log_z + prior_of(s, with_kinds)
        log_z += sum(r.log_timing(measurement.duration_s) for r in s.readings)
        log_z -= MISMATCH * ((0 if with_kinds else len(others)) + claimed_live)
        log_z += noise_terms[hyp.noise_power if hyp is not None else default_power]
        entries.append((s, log_z))
    log_zs = np.array([z for _, z in entries])
    finite = np.isfinite(log_zs)
    weights = np.zeros_like(log_zs)
    if finite.any():
        weights[finite] = np.exp(log_zs[finite] - log_zs[finite].max())
        weights /= weights.sum()
    ranking = [_ranked(s, z, w) for (s, z), w in zip(entries, weights, strict=True)]
    ranking.sort(key=lambda r: (-r.probability, -r.log_evidence))
    return tuple(ranking)
