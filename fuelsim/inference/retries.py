"""Second looks at the kinds' hypotheses before the ranking (docs/model.md#diagnose-kinds): the
intermittent profile tried on the leading kind from its exact runs, and on the circuit kinds with a
leading intermittent fault's pattern; an incipient bias whose ramp the run's end cuts scored as the
drift it cannot be told from; a gain's likelihood with its reading's noise scaled.

- **Intermittent retry.** The screen finds an intermittent pattern from the linearised step at the
  healthy fit; a large fault (one that leaves the healthy fit far above the noise) moves the circuit
  where that linearisation says little, and its intermittent hypothesis is then neither screened in
  nor fitted, and a step or a pair takes its place. The leading single kind (`RETRIED_KINDS`), where
  it leaves the data above their noise, is tried intermittent: the quasi-static scan of its exact
  runs without and with the fault (`fuelsim.inference.activation`) at a few on-magnitudes (the step's
  magnitude is the pattern's average) gives the pattern, and the fit starts from it (at the leader's
  nuisances, and at those fitted before the pattern's first activation).
- **Pattern transfer.** Where the leader is intermittent and still above the noise, its pattern is
  right more often than its kind: the circuit kinds are screened with that pattern known and the
  best `TRANSFERRED` fitted.
- **A cut ramp is a drift.** An incipient bias whose ramp has not reached its magnitude by the run's
  end is seen only as its slope: it is a drift of that slope from its onset. Its Laplace evidence,
  from a Gaussian at one point of that ridge, is no measure of the ridge; the exact one is the
  drift's, times the ratio of the two hypotheses' prior densities of the slope: a bias's magnitude
  (uniform on [-S, S]) over a duration (log-uniform) at least the rest of the run, against a drift's
  slope (uniform on [-S, S] / T).
- **A gain scales its noise** (`gain_noise`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fuelsim.errors import SolverError
from fuelsim.inference import activation
from fuelsim.inference import screen as screens
from fuelsim.inference.catalogue_fit import HEALTHY_HYPOTHESIS, NUISANCES, Scored, at_noise, prior_of, theta_priors
from fuelsim.inference.fault_fit import Held, HypothesisRun, fit_terms
from fuelsim.inference.hypotheses import (
    ABRUPT,
    DURATION_RANGE_S,
    INCIPIENT,
    INTERMITTENT,
    Term,
    profiles_of,
    signal_scale,
)
from fuelsim.inference.kind_search import PRE_ONSET_MIN_S, nuisances_before
from fuelsim.model.circuit import REFERENCE

RETRIED_KINDS = 1  # the leading single kinds tried intermittent (two named no more on seeds 9001-9004)
TRANSFERRED = 2  # the circuit kinds fitted with a leading intermittent fault's pattern
# a pattern predicted (quasi-static, at the start's nuisances) this many times the leader's chi^2 is not
# fitted: on 30 bench runs a retry's fit came at most 104x below its prediction (the one that beat its leader: 0.96x)
RETRY_REACH = 300.0
RETRY_DUTIES = (0.25, 0.5, 0.75)  # the on-magnitudes tried: the step's magnitude over these duties
# the per-sample gains smoothed over these many samples before their stretches are read as a pattern:
# the leader's nuisances absorb part of a large fault, and its gains are noisy at the sample's scale
RETRY_SMOOTHING = (5, 25, 51)


def _singles(scored: list[Scored]) -> list[Scored]:
    """The fitted single kinds (no catalogue fault with them), the most probable first."""
    singles = [s for s in scored if len(s.terms) == 1 and s.fit is not None and not s.catalogue]
    return sorted(singles, key=lambda s: -(s.log_z + prior_of(s, True)))


def intermittent_retries(measurement, solver, scored: list[Scored], weights, counted) -> list[Scored]:
    """The leading single kind's intermittent fit (module docstring), where the best single kind
    leaves the data above their noise."""
    singles = _singles(scored)
    if not singles or at_noise(singles[0].fit.fit.chi_squared, singles[0].fit.weights.n_counted):
        return []
    tried, out = set(), []
    for s in singles:
        term = s.terms[0]
        key = (term.kind.key, term.signal)
        if key in tried or term.profile is INTERMITTENT or term.kind.key == "sensor.drift" or not term.has_magnitude:
            continue
        tried.add(key)
        if INTERMITTENT in profiles_of(term.kind):
            found = _retry(measurement, solver, s, Term(term.kind, INTERMITTENT, term.signal), weights, counted)
            if found is not None:
                out.append(found)
        if len(tried) == RETRIED_KINDS:
            break
    return out


def _retry(measurement, solver, leader: Scored, term: Term, weights, counted) -> Scored | None:
    """`term` (the leader's kind, intermittent) fitted from the pattern its exact runs show at the
    leader's nuisances and, for a pattern from `PRE_ONSET_MIN_S` on, at the nuisances fitted before its
    first activation (the leader's absorb part of a large fault: an injector's clogging into its area)."""
    nuisances = {n: leader.fit.estimates[n] for n in NUISANCES}
    magnitude = leader.kind_fit.values[leader.terms[0].label]["magnitude"]
    problem = HypothesisRun(measurement, solver, (term,), NUISANCES, weights, None, None, counted)
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    best, starts = None, []
    try:
        found = _pattern(problem, nuisances, magnitude)
        if found is not None:
            starts.append((nuisances, found))
            if found[2][0] >= PRE_ONSET_MIN_S:
                early = nuisances_before(measurement, solver, nuisances, weights, counted, found[2][0])
                again = _pattern(problem, early, magnitude, found[2])
                if again is not None:
                    starts.append((early, again))
    except SolverError:
        pass
    reach = RETRY_REACH * leader.fit.fit.chi_squared
    for start_nuisances, (_, on_magnitude, (onset, period, duty), predicted) in sorted(starts, key=lambda s: s[1][0]):
        if predicted > reach:
            continue
        start = {"magnitude": on_magnitude, "onset_s": onset, "period_s": period, "duty": duty}
        fit = fit_terms(measurement, solver, (term,), start_nuisances, weights, priors, [start], counted=counted)
        if fit.fit is not None and (best is None or fit.log_evidence > best.log_evidence):
            best = fit
        if best is not None and at_noise(best.fit.fit.chi_squared, weights.n_counted):
            break  # the better-screened start explains the data: the other is not fitted
    return None if best is None else Scored(best.terms, None, best.fit, best.log_evidence, best)


def _pattern(problem: HypothesisRun, nuisances: dict, magnitude: float, known=None):
    """(chi^2 gain, on-magnitude, (onset_s, period_s, duty), predicted chi^2) of the best pattern the
    per-sample gains of the term's exact runs show at `nuisances` (or the `known` one), over the
    on-magnitudes of `RETRY_DUTIES`, or None."""
    coordinate = problem.coordinates[problem.n_nuisances]
    neutral, theta = coordinate.to_theta(problem.terms[0].kind.neutral), coordinate.to_theta(magnitude)
    lo, hi = coordinate.bounds
    n, best, off = len(problem.rows), None, None
    for duty in RETRY_DUTIES:
        on_theta = min(max(neutral + (theta - neutral) / duty, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo))
        values = [*nuisances.values(), coordinate.to_value(on_theta)]
        if off is None:
            off, on = problem.off_on(values, 0)
        else:
            on = problem.per_sample_chi2(problem.logged(values, force=0))
        difference = on - off
        prefix = activation._prefix(difference)
        for smooth in RETRY_SMOOTHING:
            pattern = activation.estimate_pattern(difference, smooth)
            for shifted in [*(activation.whole_periods(pattern, n) if pattern else ()), *([known] if known else [])]:
                chi2 = activation.pattern_chi2(prefix, n, *shifted)
                if best is None or chi2 < best[0]:
                    best = (chi2, values[-1], shifted, float(off.sum() + chi2))
    return best


def cut_ramps_as_drifts(measurement, scored: list[Scored]) -> list[Scored]:
    """Each incipient bias whose ramp the run's end cuts, with the evidence of the drift of its signal
    (module docstring) where that is lower than its own."""
    end = measurement.duration_s
    drifts = {
        s.terms[0].signal: s
        for s in scored
        if len(s.terms) == 1 and s.fit is not None and s.terms[0].kind.key == "sensor.drift"
        and s.terms[0].profile is ABRUPT and not s.catalogue
    }  # fmt: skip
    out = []
    for s in scored:
        term = s.terms[0] if len(s.terms) == 1 else None
        drift = drifts.get(term.signal) if term is not None and not s.catalogue else None
        if drift is None or term.kind.key != "sensor.bias" or term.profile is not INCIPIENT or s.kind_fit is None:
            out.append(s)
            continue
        own = s.kind_fit.values[term.label]
        if own["onset_s"] + own["duration_s"] <= end:
            out.append(s)
            continue
        values = drift.kind_fit.values[drift.terms[0].label]
        slope, onset = abs(values["magnitude"]), values["onset_s"]
        scale = signal_scale(measurement.signals, REFERENCE.index("output", term.signal))
        shortest = end - onset
        longest = min(DURATION_RANGE_S[1], scale / max(slope, 1e-300))
        span = math.log(DURATION_RANGE_S[1] / DURATION_RANGE_S[0])
        ratio = (longest - shortest) / (end * span)  # bias's prior density of the slope over the drift's
        log_z = drift.log_z + (math.log(ratio) if ratio > 0 else -math.inf)
        out.append(dataclasses.replace(s, log_z=min(s.log_z, log_z)) if np.isfinite(drift.log_z) else s)
    return out


def gain_noise(measurement, scored: list[Scored]) -> list[Scored]:
    """Each hypothesis with a sensor gain, its log likelihood with the gain's reading's noise scaled
    by its factor f(t) = 1 + a(t) (g - 1) (a gain multiplies the noisy reading, noise and all): the
    residuals r of its signal become r / f and the normalisation gains -sum log |f|. Where the signal
    holds still after the onset, this is all that tells a gain from a bias."""
    out = []
    for s in scored:
        gains = [(i, t) for i, t in enumerate(s.terms) if t.kind.key == "sensor.gain"]
        if not gains or s.fit is None or s.kind_fit is None or not np.isfinite(s.log_z):
            out.append(s)
            continue
        fit, signals = s.fit, measurement.fitted_signals()
        rows = np.arange(fit.std.shape[0])  # a diagnosis fits the whole run
        r = fit.fit.residuals[: fit.std.size].reshape(fit.std.shape)
        counted = fit.weights.counted if fit.weights is not None else None
        t, change = measurement.time_s[rows], 0.0
        for _, term in gains:
            values = s.kind_fit.values[term.label]
            f = 1.0 + _activation(term, values, t) * (values["magnitude"] - 1.0)
            jj = signals.index(term.signal)
            live = np.ones(len(rows), bool) if counted is None else counted[:, jj]
            rj, fj = r[live, jj], np.abs(f[live])
            change += float(-0.5 * np.sum(rj**2 * (1.0 / fj**2 - 1.0)) - np.sum(np.log(fj)))
        out.append(dataclasses.replace(s, log_z=s.log_z + change))
    return out


def _activation(term: Term, values: dict, t: np.ndarray) -> np.ndarray:
    from fuelsim.faults.profiles import Profile

    if term.profile is INCIPIENT:
        profile = Profile(INCIPIENT, values["onset_s"], duration_s=values["duration_s"])
    elif term.profile is INTERMITTENT:
        profile = Profile(INTERMITTENT, values["onset_s"], period_s=values["period_s"], duty=values["duty"])
    else:
        profile = Profile(ABRUPT, values["onset_s"])
    return profile.activation(t)


def pattern_transfers(measurement, solver, scored: list[Scored], kinds, weights, counted) -> list[Scored]:
    """Where the best single kind is intermittent and leaves the data above their noise, the circuit
    kinds with its pattern: screened (their tangent and secant columns, the pattern known) at the
    nuisances fitted before its first activation, the best `TRANSFERRED` fitted. A large fault's
    pattern is plain in the data whichever kind is fitted to it; which kind is not, in the healthy
    fit's linear screen."""
    singles = _singles(scored)
    if not singles:
        return []
    leader = singles[0]
    term = leader.terms[0]
    if term.profile is not INTERMITTENT or at_noise(leader.fit.fit.chi_squared, leader.fit.weights.n_counted):
        return []
    values = leader.kind_fit.values[term.label]
    pattern = (values["onset_s"], values["period_s"], values["duty"])
    nuisances = {n: leader.fit.estimates[n] for n in NUISANCES}
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    circuit = [k for k in {t.kind.key: t.kind for t in kinds if t.circuit}.values() if k.key != term.kind.key]
    try:
        if pattern[0] >= PRE_ONSET_MIN_S:
            nuisances = nuisances_before(measurement, solver, nuisances, weights, counted, pattern[0])
        lin = screens.linearise(measurement, solver, nuisances, weights, circuit, counted=counted)
    except SolverError:
        return []
    found = []
    base = activation.StepScan.base(lin.r, lin.jn)
    for kind in circuit:
        for column, *_ in screens.kind_columns(lin, solver, kind, (screens.SECANT_FRACTION,)):
            chi2, coefficient = activation.StepScan.of(lin.r, lin.jn, column, base).pattern(*pattern)
            found.append((chi2, kind, kind.neutral + coefficient))
    best: dict = {}  # per kind, the better of its tangent's and its secant's screen
    for chi2, kind, magnitude in found:
        if kind.key not in best or chi2 < best[kind.key][0]:
            best[kind.key] = (chi2, kind, magnitude)
    out = []
    for _, kind, magnitude in sorted(best.values(), key=lambda f: f[0])[:TRANSFERRED]:
        new = Term(kind, INTERMITTENT)
        parameter = new.magnitude()
        start = {"magnitude": min(max(magnitude, parameter.lower), parameter.upper), "onset_s": pattern[0],
                 "period_s": pattern[1], "duty": pattern[2]}  # fmt: skip
        fit = fit_terms(measurement, solver, (new,), nuisances, weights, priors, [start], counted=counted)
        if fit.fit is not None:
            out.append(Scored(fit.terms, None, fit.fit, fit.log_evidence, fit))
    return out


# a sensor's kinds that move its reading alike while it holds still: each tried from the other's fit
SIBLINGS = {"sensor.bias": ("sensor.gain", "sensor.drift"), "sensor.gain": ("sensor.bias",)}
DRIFT_PERIODS_BACK = 3  # a drift's onsets tried this many whole periods before a bias's (its early on-times are small)


def sensor_siblings(measurement, solver, scored: list[Scored], kinds, weights, counted) -> list[Scored]:
    """Where the best single kind is a sensor's intermittent bias or gain, its siblings (`SIBLINGS`)
    on its signal with its profile, fitted from the leader's point and its offset of the reading.
    The signal holds still over an intermittent fault's short on-times, so a gain moves the reading
    as a bias does and their screens tie (only the noise a gain scales, `gain_noise`, tells them
    apart), and a drift's first on-times are too small to see: a bias fits from a later onset. The
    drift starts from the onset, whole periods before the bias's, that its pattern scores best at."""
    singles = _singles(scored)
    if not singles:
        return []
    leader = singles[0]
    term = leader.terms[0]
    if term.kind.key not in SIBLINGS or term.profile is not INTERMITTENT:
        return []  # a step's or a ramp's siblings are told apart by the screen (a steady reading is rarer)
    values = dict(leader.kind_fit.values[term.label])
    j = measurement.signal_names.index(term.signal)
    after = measurement.time_s >= values["onset_s"]
    level = float(np.mean(measurement.signals[after, j]))  # the reading a gain multiplies
    offset = values["magnitude"] - 1.0 if term.kind.key == "sensor.gain" else values["magnitude"]
    offset *= level if term.kind.key == "sensor.gain" else 1.0
    nuisances = {n: leader.fit.estimates[n] for n in NUISANCES}
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    fitted = {s.terms for s in singles}
    out = []
    for sibling in kinds:
        if sibling.kind.key not in SIBLINGS[term.kind.key] or sibling.profile is not term.profile:
            continue
        if sibling.signal != term.signal or (sibling,) in fitted:
            continue
        if sibling.kind.key == "sensor.gain":
            if level == 0.0:
                continue
            start = values | {"magnitude": 1.0 + offset / level}
        elif sibling.kind.key == "sensor.bias":
            start = values | {"magnitude": offset}
        else:
            start = _drift_start(measurement, solver, sibling, nuisances, values, offset, weights, counted)
            if start is None:
                continue
        fit = fit_terms(measurement, solver, (sibling,), nuisances, weights, priors, [start], counted=counted)
        if fit.fit is not None:
            out.append(Scored(fit.terms, None, fit.fit, fit.log_evidence, fit))
    return out


def _drift_start(measurement, solver, term: Term, nuisances: dict, values: dict, offset: float, weights, counted):
    """The start of an intermittent drift whose on-times read a bias's `offset` on average from its
    onset on: of the onsets 0 ... `DRIFT_PERIODS_BACK` whole periods before the bias's, with the slope
    that gives that mean offset, the one whose pattern's chi^2 is least (from its exact run)."""
    onset, period, duty = values["onset_s"], values["period_s"], values["duty"]
    problem = HypothesisRun(
        measurement, solver, (term,), NUISANCES, weights, None, [Held(onset, period, duty)], counted
    )
    n = len(problem.rows)
    mean_t = float(np.mean(measurement.time_s[measurement.time_s >= onset]))
    best = None
    try:
        base = problem.logged([*nuisances.values(), 0.0], without=0)  # one run serves every slope
    except SolverError:
        return None
    for k in range(DRIFT_PERIODS_BACK + 1):
        t0 = onset - k * period
        if t0 < 0.0:
            break
        slope = offset / (mean_t - t0)
        off, a, b, c = problem.drift_terms([*nuisances.values(), slope], 0, base)
        chi2 = float(off.sum()) + activation.pattern_chi2(
            activation._prefix(a - 2 * t0 * b + t0**2 * c - off), n, t0, period, duty
        )
        if best is None or chi2 < best[0]:
            best = (chi2, {"magnitude": slope, "onset_s": t0, "period_s": period, "duty": duty})
    return None if best is None else best[1]


def best_of_each(scored: list[Scored]) -> list[Scored]:
    """One fit per hypothesis of the kinds (the best evidence of those from several starts: the search's,
    a retry's, a transfer's), so that none splits its probability with a copy of itself."""
    best: dict = {}
    for s in scored:
        if s.terms and not s.catalogue and (s.terms not in best or s.log_z > best[s.terms].log_z):
            best[s.terms] = s
    return [s for s in scored if not s.terms or s.catalogue or best[s.terms] is s]
