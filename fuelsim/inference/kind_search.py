"""The search over fault kinds of `diagnose --kinds` (docs/model.md#diagnose-kinds): the screened kinds fitted
(on worker processes where asked), the nuisances fitted again before a late onset, greedy pairs on the
best single fault's residual, and the second pass that judges the leader's competitors under the
weights of its point."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import operator

import numpy as np

from fuelsim.errors import SolverError
from fuelsim.inference import screen as screens
from fuelsim.inference.catalogue_fit import (
    HEALTHY_HYPOTHESIS,
    NUISANCES,
    Scored,
    at_noise,
    fit_catalogue,
    prior_of,
    theta_priors,
)
from fuelsim.inference.fault_fit import KindFit, fit_terms, refit_with
from fuelsim.inference.hypotheses import SENSOR_SIGNALS
from fuelsim.inference.identify import WeightedRun, Weights, identify
from fuelsim.inference.least_squares import ONE_BLAS_THREAD
from fuelsim.model import inputs as inp

# which kinds the screen lets through to a fit: 10 nats of gain at least, and within the margin of the
# best screened (or among the best few)
MIN_GAIN_CHI2, SCREEN_MARGIN_CHI2, MIN_FITTED, MAX_FITTED = 20.0, 200.0, 1, 6
SCREEN_MISS_SHARE = 0.05  # of the best fits' screen misses: a margin of screens no better than tied
PASS2_MARGIN = 25.0  # hypotheses this close (nats) to the best are fitted again with the leader's weights
PASS2_BEST = 3  # and the best few of them in any case, unless their chi^2 is over this share of the leader's:
# (on 44 bench runs the one refit that overtook its leader had 1.08 times its chi^2; from 1.7 times up none
# came within 10^4 nats, while a far one's refit, the healthy fit's in every faulty run, costs a fit)
PASS2_CHI2_RATIO = 1.5
PRE_ONSET_MIN_S, MAX_PRE_ONSETS = 2.0, 2  # nuisances refitted before screened onsets at least this late
PRE_ONSET_APART_S = 1.0  # and this far apart (the best screened onsets of a late fault cluster at the motor start)


class Once:
    """The results of one diagnosis's costly calls, by the objects (compared by identity) and values
    (by equality) they are of: `_at_noise_at_its_point` and `second_pass` ask for the best kind fit's
    weights and its refit with them alike, each a few sensitivity runs. One per diagnosis, so nothing
    outlives it; it holds its objects, so none of their identities is reused while it is there."""

    def __init__(self):
        self._results: list[tuple[tuple, tuple, object]] = []

    def __call__(self, objects: tuple, compute, values: tuple = ()):
        for seen, seen_values, result in self._results:
            if seen_values == values and len(seen) == len(objects) and all(map(operator.is_, seen, objects)):
                return result
        result = compute()
        self._results.append((objects, values, result))
        return result


def _worth_fitting(candidates: list[screens.Candidate], healthy_chi2: float) -> list[screens.Candidate]:
    """The candidates that gain `MIN_GAIN_CHI2` on the healthy fit at least, best first."""
    return sorted((c for c in candidates if c.chi2 <= healthy_chi2 - MIN_GAIN_CHI2), key=lambda c: c.chi2)


def _screen_all(measurement, solver, kinds, lin):
    circuit = list({t.kind.key: t.kind for t in kinds if t.circuit}.values())
    sensor = list({t.kind.key: t.kind for t in kinds if t.sensor}.values())
    signals = sorted({t.signal for t in kinds if t.sensor}, key=SENSOR_SIGNALS.index)
    wanted = {(t.kind.key, t.profile, t.signal) for t in kinds}
    found = screens.screen_circuit(lin, measurement, solver, circuit) + screens.screen_sensors(lin, sensor, signals)
    return [c for c in found if (c.term.kind.key, c.term.profile, c.term.signal) in wanted]


def _fit_candidates(measurement, solver, order, fixed_nuisances, weights, counted, jobs, first=(), fixed=None):
    """Fit the candidates in screen order: the best `MIN_FITTED`, and further ones while the next
    one's screened chi^2 is within `SCREEN_MARGIN_CHI2` of the best fit's (at most `MAX_FITTED`).
    `first`: the terms (and their starts) of a pair's first fault."""
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    fits: list[KindFit] = []

    def task(c):
        nuisances = dict(fixed_nuisances) if first else dict(c.start.get("nuisances", fixed_nuisances))
        nuisances = {k: nuisances.get(k, fixed_nuisances[k]) for k in NUISANCES}
        terms = (*(t for t, _ in first), c.term)
        starts = [*(s for _, s in first), c.start]
        return (terms, nuisances, weights, priors, starts, fixed, counted)

    pending, screened = list(order), {}
    while pending and len(fits) < MAX_FITTED:
        done = [f for f in fits if f.fit is not None]
        best = min((f.fit.fit.chi_squared for f in done), default=math.inf)
        # far from the healthy fit the linear screen misses its fits by far more than the margin, and
        # a nonlinear circuit kind's screen then ties with an exactly linear sensor kind's: those
        # screened within a share of that miss of the best screen are fitted too
        misses = [screened[id(f)] - f.fit.fit.chi_squared for f in done if id(f) in screened]
        tied = min(screened.values(), default=-math.inf) + SCREEN_MISS_SHARE * max(misses, default=0.0)
        if len(fits) >= MIN_FITTED and pending[0].chi2 > max(best + SCREEN_MARGIN_CHI2, tied):
            break
        batch = [pending.pop(0)] if jobs <= 1 else [pending.pop(0) for _ in range(min(jobs, len(pending)))]
        more = _fit_all(measurement, solver, [task(c) for c in batch], jobs)
        screened.update({id(f): c.chi2 for f, c in zip(more, batch, strict=True)})
        fits += more
    return fits


def search_kinds(measurement, solver, kinds, lin, healthy_fit, weights, counted, jobs, once: Once):
    """The kinds' hypotheses the screen lets through, fitted, and the labels of those it screened out."""
    candidates = _screen_all(measurement, solver, kinds, lin)
    nuisances = dict(healthy_fit.estimates)
    n = weights.n_counted
    fits = _fit_candidates(measurement, solver, _worth_fitting(candidates, lin.chi2), nuisances, weights, counted, jobs)
    best = min((f.fit.fit.chi_squared for f in fits if f.fit is not None), default=math.inf)
    if (
        not at_noise(best, n)
        and not at_noise(lin.chi2, n)
        and not _at_noise_at_its_point(measurement, solver, fits, counted, once)
    ):
        # The healthy fit of the whole run absorbs a late fault into the nuisances (a leaking pump
        # into a low efficiency) and can move the circuit into another regime, where no kind's
        # first-order step explains the data: the nuisances fitted again before the best screened
        # onsets, and the kinds screened and fitted from there.
        onsets = []
        for c in sorted(candidates, key=lambda c: c.chi2):
            onset = c.start.get("onset_s", 0.0)
            if onset >= PRE_ONSET_MIN_S and all(abs(onset - o) > PRE_ONSET_APART_S for o in onsets):
                onsets.append(onset)
            if len(onsets) == MAX_PRE_ONSETS:
                break
        for onset in onsets:
            with contextlib.suppress(SolverError):
                early = nuisances_before(measurement, solver, nuisances, weights, counted, onset)
                circuit = [t.kind for t in kinds if t.circuit]
                lin2 = screens.linearise(measurement, solver, early, weights, circuit, counted=counted)
                again = _worth_fitting(_screen_all(measurement, solver, kinds, lin2), lin.chi2)
                more = _fit_candidates(measurement, solver, again[:MIN_FITTED], early, weights, counted, jobs)
                fits += more
                candidates += again
                best = min([best, *(f.fit.fit.chi_squared for f in more if f.fit is not None)])
                if at_noise(best, n):
                    break
    out, seen = [], set()
    for f in sorted(fits, key=lambda f: -f.log_evidence):
        if f.terms not in seen:  # the same hypothesis from two starts: the better fit
            seen.add(f.terms)
            out.append(Scored(f.terms, None, f.fit, f.log_evidence, f))
    screened_out = tuple(f"{t.label} ({t.profile.value})" for t in kinds if (t,) not in seen)  # screened or not scanned
    return out, screened_out


def nuisances_before(measurement, solver, nuisances: dict, weights: Weights, counted, onset_s: float) -> dict:
    """The nuisances fitted again on the samples before `onset_s` (from `nuisances`, under the healthy
    hypothesis's priors): a fault's data do not pull them there."""
    window = (0.0, onset_s - inp.SAMPLE_TIME_S)
    rows = measurement.samples(*window)
    early = identify(
        measurement, solver, NUISANCES, nuisances, priors=theta_priors(HEALTHY_HYPOTHESIS), balance=False,
        window_s=window, std=weights.rows(rows), counted=None if counted is None else counted[rows],
        max_iterations=10,
    )  # fmt: skip
    return dict(early.estimates)


def _at_noise_at_its_point(measurement, solver, fits: list[KindFit], counted, once: Once) -> bool:
    """Whether the best kind fit explains the data to their noise under the weights of its own
    point (the healthy fit's, far from it, can leave a right fit well above the noise)."""
    done = [f for f in fits if f.fit is not None]
    if not done:
        return False
    best = min(done, key=lambda f: f.fit.fit.chi_squared)
    leader = Scored(best.terms, None, best.fit, best.log_evidence, best)
    weights = _weights_at(measurement, solver, leader, counted, once)
    if weights is None:
        return False
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    again = _refit(best, measurement, solver, priors, weights, None, counted, once)
    return again.fit is not None and at_noise(again.fit.fit.chi_squared, weights.n_counted)


def _fit_task(measurement, solver, task) -> KindFit:
    terms, nuisances, weights, priors, start, fixed, counted = task
    return fit_terms(measurement, solver, terms, nuisances, weights, priors, start, fixed, counted=counted)


def _fit_all(measurement, solver, tasks, jobs: int) -> list[KindFit]:
    """The fits of `tasks`, in order: here, or on `jobs` worker processes (forkserver, the solver
    loaded from the compile cache)."""
    if jobs <= 1 or len(tasks) <= 1:
        return [_fit_task(measurement, solver, task) for task in tasks]
    from fuelsim.pipeline.sweep import start_worker
    from fuelsim.processes import child_context

    with cf.ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=child_context(), initializer=start_worker) as pool:
        futures = [pool.submit(_remote_fit, measurement, solver.options, task) for task in tasks]
        return [f.result() for f in futures]


def _remote_fit(measurement, options, task) -> KindFit:
    from fuelsim.solver.backends import get_solver  # built once a process

    return ONE_BLAS_THREAD(_fit_task)(measurement, get_solver(options, measurement.model), task)


def search_pairs(measurement, solver, kinds, scored, healthy_fit, counted) -> list[Scored]:
    """Greedy pairs: the best single fault, then a second on its residual (screened at its fit, the
    first fault's values free in the step), fitted with it; kept when their evidence says so."""
    singles = [s for s in scored if s.fit is not None and (s.terms or s.catalogue.fault.name != "healthy")]
    if not singles:
        return []
    first = max(singles, key=lambda s: s.log_z + prior_of(s, True))
    n = first.fit.weights.n_counted
    if at_noise(first.fit.fit.chi_squared, n):
        return []
    weights = first.fit.weights
    nuisances = {k: first.fit.estimates[k] for k in NUISANCES}
    fixed = dict(first.catalogue.fixed) if first.catalogue else None
    lin = _pair_linearisation(measurement, solver, first, kinds, nuisances, fixed, counted)
    if lin is None:
        return []
    used = {t.kind.key for t in first.terms} | {t.signal for t in first.terms if t.sensor}
    others = [t for t in kinds if t.kind.key not in used and (not t.sensor or t.signal not in used)]
    order = _worth_fitting(_screen_all(measurement, solver, others, lin), lin.chi2)
    base = [(t, dict(first.kind_fit.values[t.label])) for t in first.terms] if first.kind_fit else []
    fits = _fit_candidates(measurement, solver, order, nuisances, weights, counted, 1, base, fixed)
    return [Scored(f.terms, first.catalogue, f.fit, f.log_evidence, f) for f in fits if f.fit is not None]


def swap_pairs(measurement, solver, kinds, scored, healthy_fit, counted) -> list[Scored]:
    """The greedy pairs again from the leading pair's second fault alone: the first fault was chosen
    while the second was unexplained, where a nonlinear circuit kind can screen just above an
    exactly linear sensor kind that mimics it on one signal (a PRV leak and a gain of Flow_PRV)."""
    pairs = [s for s in scored if len(s.terms) == 2 and s.fit is not None and s.kind_fit is not None]
    if not pairs:
        return []
    leader = max(scored, key=lambda s: s.log_z + prior_of(s, True) if s.fit is not None else -math.inf)
    if leader not in pairs:
        return []
    second = leader.terms[-1]
    fixed = dict(leader.catalogue.fixed) if leader.catalogue else None
    nuisances = {k: leader.fit.estimates[k] for k in NUISANCES}
    start = [dict(leader.kind_fit.values[second.label])]
    task = ((second,), nuisances, leader.fit.weights, theta_priors(HEALTHY_HYPOTHESIS), start, fixed, counted)
    alone = _fit_task(measurement, solver, task)
    if alone.fit is None:
        return []
    single = Scored(alone.terms, leader.catalogue, alone.fit, alone.log_evidence, alone)
    known = {frozenset(s.terms) for s in scored if s.terms}
    found = [single, *search_pairs(measurement, solver, kinds, [single], healthy_fit, counted)]
    return [s for s in found if frozenset(s.terms) not in known]


def _pair_linearisation(measurement, solver, first: Scored, kinds, nuisances, fixed, counted):
    """The best single fault's fit linearised: its residuals and Jacobian (all its values free), and
    the other circuit kinds' tangents on top of it (one sensitivity run)."""
    fit = first.fit
    problem = WeightedRun(measurement, solver, NUISANCES, fixed or {}, counted=counted)
    problem.weights = fit.weights
    r = fit.fit.residuals.reshape(len(problem.rows), len(problem.columns))
    jn = fit.fit.jacobian[: r.size].reshape(*r.shape, -1)
    circuit = [k for k in {t.kind.key: t.kind for t in kinds if t.circuit}.values()
               if all(k.key != t.kind.key for t in first.terms)]  # fmt: skip
    tangents, logged, p = {}, None, problem.parameter_vector(list(nuisances.values()))
    try:
        if first.kind_fit is not None:
            from fuelsim.inference.fault_fit import HypothesisRun

            run = HypothesisRun(measurement, solver, first.terms, NUISANCES, fit.weights, fixed,
                                first.kind_fit.held, counted)  # fmt: skip
            timeline = run.timeline(fit.fit.values)
            schedule, _ = timeline.schedule_with_directions([])
            logged = timeline.apply_to_signals(solver.simulate(schedule[0], measurement.inputs, schedule).signals, 0)
        else:
            schedule = problem.schedule(p)
            schedule = np.tile(p, (measurement.n_samples, 1)) if schedule is None else schedule
            logged = problem.simulate(p).signals
        if circuit:
            from fuelsim.solver import chained

            names = solver.model.parameter_names
            directions = np.zeros((*schedule.shape, len(circuit)))
            for c, kind in enumerate(circuit):
                for name in kind.parameters:
                    i = names.index(name)
                    directions[:, i, c] = kind.law.derivatives(schedule[:, i], kind.neutral)[0]
            result = chained.varying_sensitivities(solver, measurement.inputs, schedule, directions)
            cells = np.ix_(problem.rows, problem.columns)
            tangents = {k.key: problem.weighted(result.jacobian[cells][:, :, c]) for c, k in enumerate(circuit)}
    except SolverError:
        return None
    coordinates = run.coordinates if first.kind_fit is not None else problem.coordinates
    values = dict(zip(fit.names, fit.fit.values, strict=True))
    return screens.Linearisation(problem, schedule[0], logged, r, jn, tangents, values, list(coordinates))


def second_pass(measurement, solver, scored, healthy_fit, counted, hypotheses, once: Once) -> list[Scored]:
    """The leading hypothesis's competitors fitted again with the weights of its point: those close
    to it, the `PASS2_BEST` best whose chi^2 is near the leader's (`PASS2_CHI2_RATIO`) and the single
    faults of a leading pair (whose fits under the healthy fit's weights, far from their own point,
    say little); once more where the leader changes."""
    for _ in range(2):
        live = [s for s in scored if s.fit is not None and not s.screened]
        if not live or healthy_fit is None:
            return scored
        leader = max(live, key=lambda s: s.log_z + prior_of(s, True))
        if not leader.terms and leader.catalogue.fit_key == HEALTHY_HYPOTHESIS.fit_key:
            return scored  # the common weights are the healthy fit's already
        weights = _weights_at(measurement, solver, leader, counted, once)
        if weights is None:
            return scored
        scored = _refit_competitors(measurement, solver, scored, leader, weights, counted, once)
        live = [s for s in scored if s.fit is not None and not s.screened]
        if max(live, key=lambda s: s.log_z + prior_of(s, True)).key == leader.key:
            return scored
    return scored


def _refit_competitors(
    measurement, solver, scored, leader: Scored, weights: Weights, counted, once: Once
) -> list[Scored]:
    """`second_pass`'s refits under `weights`."""
    live = sorted(
        (s for s in scored if s.fit is not None and not s.screened), key=lambda s: -(s.log_z + prior_of(s, True))
    )
    top = leader.log_z + prior_of(leader, True)
    near = leader.fit.fit.chi_squared * PASS2_CHI2_RATIO
    chosen = {id(s) for s in live[:PASS2_BEST] if s.fit.fit.chi_squared <= near}
    chosen |= {id(s) for s in live if s.log_z + prior_of(s, True) >= top - PASS2_MARGIN}
    chosen |= {id(s) for s in live if s.terms and set(s.terms) < set(leader.terms)}
    priors = theta_priors(HEALTHY_HYPOTHESIS)
    done = {}
    out = []
    for s in scored:
        if id(s) not in chosen:
            out.append(s)
            continue
        key = s.key if s.terms else s.catalogue.fit_key
        if key not in done:
            if s.terms:
                fixed = dict(s.catalogue.fixed) if s.catalogue else None
                fit = _refit(s.kind_fit, measurement, solver, priors, weights, fixed, counted, once)
                done[key] = Scored(s.terms, s.catalogue, fit.fit, fit.log_evidence, fit)
            else:
                fit, z = fit_catalogue(measurement, solver, s.catalogue, s.fit.estimates, weights, False, counted)
                done[key] = (fit, z)
        again = done[key]
        out.append(again if s.terms else Scored((), s.catalogue, *again))
    return out


def _refit(fit: KindFit, measurement, solver, priors, weights: Weights, fixed, counted, once: Once) -> KindFit:
    """`refit_with`, once per fit and weights (`once`; `priors` are the healthy hypothesis's, as every caller's)."""
    objects, values = (fit, measurement, solver, weights, counted), tuple(sorted((fixed or {}).items()))
    return once(objects, lambda: refit_with(fit, measurement, solver, priors, weights, fixed, counted), values)


def _weights_at(measurement, solver, leader: Scored, counted, once: Once) -> Weights | None:
    """The weights of the leading hypothesis's point: the speed error's effect there (once per fit, `once`)."""
    objects = (leader.fit, leader.kind_fit, leader.catalogue, measurement, solver, counted)
    return once(objects, lambda: _weights_of(measurement, solver, leader, counted))


def _weights_of(measurement, solver, leader: Scored, counted) -> Weights | None:
    fixed = dict(leader.catalogue.fixed) if leader.catalogue else {}
    problem = WeightedRun(measurement, solver, NUISANCES, fixed, counted=counted)
    values = [leader.fit.estimates[n] for n in NUISANCES]
    schedule = None
    if leader.kind_fit is not None:
        from fuelsim.inference.fault_fit import HypothesisRun

        run = HypothesisRun(measurement, solver, leader.terms, NUISANCES, leader.fit.weights, fixed,
                            leader.kind_fit.held, counted)  # fmt: skip
        with contextlib.suppress(SolverError):
            schedule = run.timeline(leader.fit.fit.values).schedule()
    try:
        problem.account_for_speed_errors(values, correlated=True, schedule=schedule)
    except SolverError:
        return None
    return problem.weights
