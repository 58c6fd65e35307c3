"""Fitting a hypothesis of fault kinds to a logged run: each fault's magnitude and timing with the
per-run nuisances (docs/model.md#diagnose-kinds).

A hypothesis is one or two `Term`s (fuelsim.inference.hypotheses) on top of the run's nuisances (and
a catalogue preset's values, for a pair with one). Its run is the one DAE with the circuit faults as
a parameter schedule and the sensor faults as transforms of their signals (`FaultTimeline`), so a
fit is a Levenberg-Marquardt fit like `identify`'s: the Jacobian along the nuisances' values, the
circuit faults' magnitudes and incipient onsets and durations from the compiled varying
sensitivities, through the sensor transforms, and the sensor faults' own columns written out (a
bias moves its signal by a, a gain by y a, a drift by t - t0). Onsets of abrupt faults and the
patterns of intermittent ones have no derivative: they are held in the fit and searched by the
quasi-static scans of fuelsim.inference.activation (two runs give every onset), the fit redone where
they move, and marginalised under their priors in the evidence.

The magnitude, an incipient fault's onset and duration have uniform priors over their ranges (the
duration's on its logarithm); an abrupt onset is uniform on the run, an intermittent period
log-uniform and its duty uniform. So the Laplace evidence carries each free value's complexity
penalty, log(prior width / posterior width), and a searched one its look-elsewhere cost.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fuelsim.errors import ParameterError, SolverError
from fuelsim.faults.catalogue import HEALTHY
from fuelsim.faults.kinds import FaultSpec
from fuelsim.faults.profiles import FROM_START, Profile
from fuelsim.faults.timeline import FaultTimeline
from fuelsim.inference import activation
from fuelsim.inference.hypotheses import (
    ABRUPT,
    INCIPIENT,
    INTERMITTENT,
    PERIOD_RANGE_S,
    Term,
    signal_scale,
    timing_parameters,
)
from fuelsim.inference.identify import Identification, WeightedRun, Weights, identification, log_evidence
from fuelsim.inference.least_squares import EVIDENCE_CHI2_TOLERANCE, Coordinate, Prior, levenberg_marquardt
from fuelsim.inference.measurements import Measurement
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import REFERENCE
from fuelsim.solver import chained
from fuelsim.solver.base import Solver

MAX_REFINEMENTS = 2  # a searched onset or pattern moved, and the fit redone, at most this often
# the grid of an intermittent pattern moved at most this often (a start from the screen or a retry
# can be tens of its cells from the best pattern: the period one sample over the run, the duty one of the on-time)
PATTERN_CLIMBS = 40
COARSE_DUTIES = tuple(np.arange(1, 40) / 40)
UNIDENTIFIED_FRACTION = 0.5  # a value whose posterior is this wide against its prior: the data say little


@dataclass
class Held:
    """A term's searched timing, held during a fit: the onset, an intermittent period and duty."""

    onset_s: float
    period_s: float | None = None
    duty: float | None = None


class HypothesisRun(WeightedRun):
    """The weighted residuals of a hypothesis (module docstring): (nuisances..., per term its
    magnitude [, incipient onset and duration]) -> whitened residuals and Jacobian; the searched
    timing in `held`."""

    def __init__(
        self,
        measurement: Measurement,
        solver: Solver,
        terms: Sequence[Term],
        nuisances: Sequence[str],
        weights: Weights,
        fixed: Mapping[str, float] | None = None,
        held: Sequence[Held] | None = None,
        counted: np.ndarray | None = None,
    ):
        super().__init__(measurement, solver, nuisances, fixed or {}, counted=counted)
        self.weights = weights
        self.terms, self.n_nuisances = tuple(terms), len(nuisances)
        timing = timing_parameters(measurement.duration_s)
        self.layout: list[tuple[int, str]] = []  # (term, value) of each coordinate after the nuisances
        names, coordinates = list(self.names), list(self.coordinates)
        for i, term in enumerate(self.terms):
            prefix = "" if len(self.terms) == 1 else f"{term.label}:"
            own = []
            if term.has_magnitude:
                scale = signal_scale(measurement.signals, REFERENCE.index("output", term.signal)) if term.sensor else 1
                own.append(("magnitude", term.magnitude(scale, measurement.duration_s)))
            if term.profile is INCIPIENT:
                own += [("onset_s", timing["onset_s"]), ("duration_s", timing["duration_s"])]
            for what, parameter in own:
                self.layout.append((i, what))
                names.append(prefix + what)
                coordinates.append(Coordinate(parameter))
        self.names, self.coordinates = tuple(names), coordinates
        self.held = list(held) if held is not None else [Held(measurement.duration_s / 2) for _ in self.terms]
        self._t = measurement.time_s
        self._nuisance_index = [solver.model.parameter_names.index(n) for n in nuisances]

    # -- the hypothesis at given values ----------------------------------------------------------

    def parameters_at(self, values: Sequence[float]):
        """The parameter set at `values`: the fixed ones with the nuisances' values."""
        nuisances = {n: float(v) for n, v in zip(self.names[: self.n_nuisances], values, strict=False)}
        return self.base.with_values(**nuisances)

    def parameter_vector(self, values: Sequence[float]) -> np.ndarray:
        return np.array(self.parameters_at(values).vector(self.solver.model.parameter_names))

    def term_values(self, values: Sequence[float], i: int) -> dict[str, float]:
        return {what: float(v) for (j, what), v in zip(self.layout, values[self.n_nuisances :], strict=True) if j == i}

    def profile(self, values: Sequence[float], i: int, force: bool | None = None) -> Profile:
        """Term i's profile at `values` (`force` True: acting from t = 0)."""
        if force:
            return FROM_START
        term, own, held = self.terms[i], self.term_values(values, i), self.held[i]
        if term.profile is INCIPIENT:
            return Profile(INCIPIENT, own["onset_s"], duration_s=own["duration_s"])
        if term.profile is INTERMITTENT:
            return Profile(INTERMITTENT, held.onset_s, period_s=held.period_s, duty=held.duty)
        return Profile(ABRUPT, held.onset_s)

    def specs(self, values: Sequence[float], without: int | None = None, force: int | None = None):
        out = []
        for i, term in enumerate(self.terms):
            if i == without:
                continue
            magnitude = self.term_values(values, i).get("magnitude") if term.has_magnitude else None
            out.append(FaultSpec(term.kind, magnitude, self.profile(values, i, force == i), term.signal))
        return tuple(out)

    def timeline(self, values: Sequence[float], without: int | None = None, force: int | None = None):
        parameters = self.parameters_at(values)
        try:
            specs = self.specs(values, without, force)
        except ParameterError as exc:
            raise SolverError(str(exc)) from None
        names = self.solver.model.parameter_names
        n, varying = self.measurement.n_samples, self.measurement.varying_parameters or None
        return FaultTimeline(HEALTHY, FROM_START, parameters, parameters, specs, n, names, varying)

    def logged(self, values: Sequence[float], without: int | None = None, force: int | None = None) -> np.ndarray:
        """The model's logged signals (n_samples x 13): the circuit's run, then the sensor faults."""
        timeline = self.timeline(values, without, force)
        try:
            schedule = timeline.schedule()
        except ParameterError as exc:  # a fault takes a parameter out of its range: a trial that cannot run
            raise SolverError(str(exc)) from None
        p = self.parameter_vector(values) if schedule is None else schedule[0]
        if schedule is not None and np.ptp(schedule, axis=0).max() == 0:
            schedule = None  # constant (a fault from t = 0): the plain run
        signals = self.solver.simulate(p, self.measurement.inputs, schedule).signals
        return timeline.apply_to_signals(signals, 0)

    def model_signals(self, values: Sequence[float]) -> np.ndarray:
        return self.logged(values)[np.ix_(self.rows, self.columns)]

    def __call__(self, values: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        self.evaluations += 1
        if not jacobian:
            return self.weighted(self.model_signals(values) - self.measured).ravel(), None
        timeline = self.timeline(values)
        circuit = [(i, what) for i, what in self.layout if self.terms[i].circuit]
        wrt = [
            *((n, "value") for n in self.names[: self.n_nuisances]),
            *((i, w.removesuffix("_s")) for i, w in circuit),
        ]
        try:
            if any(t.circuit for t in self.terms):
                schedule, directions = timeline.schedule_with_directions(wrt)
                result = chained.varying_sensitivities(self.solver, self.measurement.inputs, schedule, directions)
            else:
                p = self.parameter_vector(values)
                seeds = np.zeros((p.size, self.n_nuisances))
                seeds[self._nuisance_index, np.arange(self.n_nuisances)] = 1.0
                result = self.sensitivities(p, seeds)
        except ParameterError as exc:
            raise SolverError(str(exc)) from None
        exact = result.trajectory.signals
        logged = timeline.apply_to_signals(exact, 0)
        passed = timeline.transform_jacobian(result.jacobian)
        columns = [passed[:, :, c] for c in range(self.n_nuisances)]
        k_circuit = iter(range(self.n_nuisances, passed.shape[2]))
        specs = timeline.extra
        for i, what in self.layout:
            columns.append(
                passed[:, :, next(k_circuit)] if self.terms[i].circuit else self._sensor_column(exact, specs[i], what)
            )
        per_theta = np.array([c.value_per_theta(float(v)) for c, v in zip(self.coordinates, values, strict=True)])
        jac = np.stack(columns, axis=2)[np.ix_(self.rows, self.columns)] * per_theta
        self.remember(values, logged[np.ix_(self.rows, self.columns)])
        r = self.weighted(logged[np.ix_(self.rows, self.columns)] - self.measured)
        return r.ravel(), self.weighted(jac).reshape(-1, len(self.names))

    def _sensor_column(self, exact: np.ndarray, spec: FaultSpec, what: str) -> np.ndarray:
        """d logged / d (a sensor fault's magnitude, onset or duration), n_samples x 13."""
        out = np.zeros_like(exact)
        j, t, profile = REFERENCE.index("output", spec.signal), self._t, spec.profile
        a = profile.activation(t)
        kind, m = spec.kind.kind, spec.magnitude
        if what == "magnitude":
            out[:, j] = {"bias": a, "gain": exact[:, j] * a, "drift": (t - profile.onset_s) * (a > 0)}[kind]
        else:
            d = profile.onset_derivative(t) if what == "onset_s" else profile.duration_derivative(t)
            out[:, j] = m * d if kind == "bias" else exact[:, j] * (m - 1.0) * d
        return out

    # -- the searched timing ---------------------------------------------------------------------

    def per_sample_chi2(self, logged: np.ndarray) -> np.ndarray:
        r = self.weighted(logged[np.ix_(self.rows, self.columns)] - self.measured)
        return (r**2).sum(axis=1)

    def off_on(self, values: Sequence[float], i: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample chi^2 with term i off at every sample and on at every sample (the others as they are)."""
        if self.terms[i].sensor:  # one run: the circuit without it, then its transform or not
            base = self.logged(values, without=i)
            spec = self.specs(values, force=i)[i]
            timeline = FaultTimeline(
                HEALTHY, FROM_START, self.parameters_at(values), self.parameters_at(values), (spec,)
            )
            return self.per_sample_chi2(base), self.per_sample_chi2(timeline.apply_to_signals(base, 0))
        return self.per_sample_chi2(self.logged(values, without=i)), self.per_sample_chi2(self.logged(values, force=i))

    def drift_terms(
        self, values: Sequence[float], i: int, base: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-sample chi^2 with term i (a drift) off, and the per-sample (A, B, C) of it on from
        onset t0: chi^2_t(t0) = A_t - 2 t0 B_t + t0^2 C_t (a drift's offset m (t - t0) depends on its
        onset, so one run "on" does not give every onset as for a step). `base`: the logged signals
        without it (`logged(values, without=i)`), for many slopes at one point."""
        base = self.logged(values, without=i) if base is None else base
        j, m = REFERENCE.index("output", self.terms[i].signal), self.term_values(values, i)["magnitude"]
        cells = np.ix_(self.rows, self.columns)
        unit = np.zeros_like(base)
        unit[:, j] = m
        r_off = self.weighted(base[cells] - self.measured)
        c0 = self.weighted(unit[cells])
        on = r_off + self.weighted((unit * self._t[:, None])[cells])
        return (r_off**2).sum(axis=1), (on**2).sum(axis=1), (on * c0).sum(axis=1), (c0**2).sum(axis=1)


@dataclass(frozen=True)
class KindFit:
    """A hypothesis's fit, its searched timing and its log evidence (the searched timing's marginals
    included; its prior probability and the terms the circuit never sees are added by the diagnosis),
    with what the output must not hide: values at a bound, and what the data cannot tell."""

    terms: tuple[Term, ...]
    fit: Identification | None
    log_evidence: float
    held: tuple[Held, ...] = ()
    at_bound: tuple[str, ...] = ()
    unidentified: tuple[str, ...] = ()
    values: dict = field(default_factory=dict)  # per term: magnitude, onset_s, duration_s, period_s, duty

    @property
    def label(self) -> str:
        return " + ".join(t.label for t in self.terms)


def term_priors(problem: HypothesisRun, nuisance_priors: Sequence[Prior]) -> list[Prior]:
    """The nuisances' Gaussian priors, then a uniform prior on each fault value's coordinate."""
    return [*nuisance_priors, *(Prior.uniform(*c.bounds) for c in problem.coordinates[problem.n_nuisances :])]


def _start(problem: HypothesisRun, values: Sequence[float]) -> list[float]:
    """`values` moved inside their ranges (a fault value by 2 % of its range: a start on a bound
    has a one-sided step)."""
    out = []
    for k, (c, v) in enumerate(zip(problem.coordinates, values, strict=True)):
        lo, hi = c.bounds
        theta = c.to_theta(min(max(float(v), c.parameter.lower), c.parameter.upper))
        if k >= problem.n_nuisances:
            margin = 0.02 * (hi - lo)
            theta = min(max(theta, lo + margin), hi - margin)
        out.append(c.to_value(theta))
    return out


def _searched(problem: HypothesisRun, values, i: int):
    """Term i's searched timing at `values`: (best Held, log marginal against the best, profile)."""
    duration = problem.measurement.duration_s
    drift = problem.terms[i].kind.key == "sensor.drift"
    if drift:
        off, *abc = problem.drift_terms(values, i)
        on_from = lambda t0: abc[0] - 2 * t0 * abc[1] + t0**2 * abc[2]  # noqa: E731
    else:
        off, on = problem.off_on(values, i)
        on_from = lambda t0: on  # noqa: E731
    if problem.terms[i].profile is ABRUPT:
        if drift:
            t = problem.measurement.time_s[problem.rows]
            a, b, c = (np.cumsum(x[::-1])[::-1] for x in abc)
            profile = np.concatenate([[0.0], np.cumsum(off)[:-1]]) + a - 2 * t * b + t**2 * c
        else:
            profile = activation.onset_profile(off, on)
        best = int(np.argmin(profile))
        terms = -0.5 * (profile - profile[best])
        log_marginal = float(np.log(np.sum(np.exp(terms)) * activation.DT / duration))
        return Held(problem.rows[best] * inp.SAMPLE_TIME_S), log_marginal, profile
    held = problem.held[i]
    n = len(off)

    def pattern_chi2(pattern):
        return activation.pattern_chi2(activation._prefix(on_from(pattern[0]) - off), n, *pattern)

    start = min(activation.whole_periods((held.onset_s, held.period_s, held.duty), n), key=pattern_chi2)
    # (the onset one period off is a deep local optimum the grid below does not reach; so is a duty
    # far off, whose grid cells are one sample of the on-time: the duty scanned coarsely first)
    difference = on_from(start[0]) - off
    prefix = activation._prefix(difference)
    duty = min((start[2], *COARSE_DUTIES), key=lambda d: activation.pattern_chi2(prefix, n, start[0], start[1], d))
    start = (start[0], start[1], duty)
    for _ in range(PATTERN_CLIMBS):  # the grid moved to its best until that is inside it (no run needed)
        onsets, periods, duties, grid, cells = activation.refine_pattern(difference, start)
        k = np.unravel_index(int(np.argmin(grid)), grid.shape)
        if all(0 < x < size - 1 for x, size in zip(k, grid.shape, strict=True)):
            break
        start = (float(onsets[k[0]]), float(periods[k[1]]), float(duties[k[2]]))
    best = Held(float(onsets[k[0]]), float(periods[k[1]]), float(duties[k[2]]))
    span = math.log(PERIOD_RANGE_S[1] / PERIOD_RANGE_S[0])
    cell = cells[0] / duration * (cells[1] / (periods[:, None] * span)) * cells[2]  # prior mass per grid cell
    terms = -0.5 * (grid - grid[k]) + np.log(cell)[None, :, :]
    top = float(np.max(terms))
    return best, top + math.log(float(np.sum(np.exp(terms - top)))), grid


def fit_terms(
    measurement: Measurement,
    solver: Solver,
    terms: Sequence[Term],
    nuisances: Mapping[str, float],
    weights: Weights,
    nuisance_priors: Sequence[Prior],
    start: Sequence[Mapping[str, float]],
    fixed: Mapping[str, float] | None = None,
    max_iterations: int = 12,
    counted: np.ndarray | None = None,
) -> KindFit:
    """Fit a hypothesis of `terms` from the nuisances and each term's `start` (magnitude, onset_s,
    duration_s, period_s, duty), with the weights `weights` (module docstring), the other parameters
    at `fixed` (a catalogue fault's values, for a pair with one) or nominal."""
    terms = tuple(terms)
    held = [
        Held(float(s.get("onset_s", 0.0)), s.get("period_s"), s.get("duty"))
        if t.profile is not INCIPIENT
        else Held(0.0)
        for t, s in zip(terms, start, strict=True)
    ]
    problem = HypothesisRun(measurement, solver, terms, tuple(nuisances), weights, fixed, held, counted)
    priors = term_priors(problem, nuisance_priors)
    begin = [*nuisances.values(), *(start[i][what] for i, what in problem.layout)]
    begin = _start(problem, begin)

    # the cavitation part's kinds (the filling's S-curve): an incipient one's fit is a narrow valley
    projected = any(t.kind.part == "cavitation" for t in terms)

    def run_fit(values, iterations):
        fit = levenberg_marquardt(
            problem,
            problem.coordinates,
            values,
            priors,
            iterations,
            chi2_tolerance=EVIDENCE_CHI2_TOLERANCE,
            projected=projected,
        )
        return identification(problem, fit)

    try:
        result = run_fit(begin, max_iterations)
        marginals = {}
        for _ in range(MAX_REFINEMENTS + 1):
            moved = False
            for i, term in enumerate(terms):
                if term.profile is INCIPIENT:
                    continue
                best, marginals[i], _ = _searched(problem, result.fit.values, i)
                if best != problem.held[i]:
                    problem.held[i], moved = best, True
            if not moved:
                break
            result = run_fit(list(result.fit.values), max_iterations)
    except SolverError:
        return KindFit(terms, None, -math.inf)
    log_z = log_evidence(result, priors) + sum(marginals.values())
    values = _term_values(problem, result)
    at_bound = tuple(result.at_bound) + _searched_bounds(problem)
    return KindFit(terms, result, log_z, tuple(problem.held), at_bound, _unidentified(problem, result, priors), values)


def _term_values(problem: HypothesisRun, result: Identification) -> dict:
    out = {}
    for i, term in enumerate(problem.terms):
        own = problem.term_values(result.fit.values, i)
        held = problem.held[i]
        if term.profile is not INCIPIENT:
            own["onset_s"] = held.onset_s
        if term.profile is INTERMITTENT:
            own |= {"period_s": held.period_s, "duty": held.duty}
        out[term.label] = own
    return out


def _searched_bounds(problem: HypothesisRun) -> tuple[str, ...]:
    """Searched values at the end of their ranges (an intermittent fault on almost always or never)."""
    out = []
    for term, held in zip(problem.terms, problem.held, strict=True):
        if term.profile is INTERMITTENT:
            prefix = "" if len(problem.terms) == 1 else f"{term.label}:"
            if (
                held.duty <= 2 * inp.SAMPLE_TIME_S / held.period_s
                or held.duty >= 1 - 2 * inp.SAMPLE_TIME_S / held.period_s
            ):
                out.append(prefix + "duty")
            if not PERIOD_RANGE_S[0] * 1.01 < held.period_s < PERIOD_RANGE_S[1] * 0.99:
                out.append(prefix + "period_s")
    return tuple(out)


def _unidentified(problem: HypothesisRun, result: Identification, priors: Sequence[Prior]) -> tuple[str, ...]:
    """What the data cannot tell: an incipient ramp cut by the run's end (its magnitude and duration
    seen only as their ratio), and fault values whose posterior is about as wide as their prior."""
    out = []
    values = result.fit.values
    end = problem.measurement.duration_s
    covariance = result.fit.covariance_theta()
    for i, term in enumerate(problem.terms):
        prefix = "" if len(problem.terms) == 1 else f"{term.label}:"
        own = problem.term_values(values, i)
        if term.profile is INCIPIENT and term.has_magnitude:
            reached = (end - own["onset_s"]) / own["duration_s"]
            if reached < 1.0:
                slope = (
                    (own["magnitude"] - term.kind.neutral) / own["duration_s"]
                    if not term.sensor
                    else own["magnitude"] / own["duration_s"]
                )
                out.append(
                    f"{prefix}magnitude and {prefix}duration_s: the ramp is cut by the run's end at "
                    f"{100 * reached:.0f} % of its magnitude; the data see their ratio ({slope:.4g} per s), "
                    "and a longer, larger ramp fits alike"
                )
    for k, name in enumerate(problem.names):
        if k < problem.n_nuisances or not np.isfinite(covariance[k, k]):
            continue
        if math.sqrt(covariance[k, k]) >= UNIDENTIFIED_FRACTION * priors[k].log_density_std:
            out.append(f"{name}: not determined by the data (its posterior is about as wide as its prior)")
    if np.isinf(covariance).any():
        out.append("the fit's Hessian is singular: some direction of its values is not determined by the data")
    return tuple(out)


def refit_with(
    fit: KindFit, measurement, solver, nuisance_priors, weights: Weights, fixed=None, counted=None
) -> KindFit:
    """`fit` done again from its optimum with other weights (the common weights of a diagnosis)."""
    if fit.fit is None:
        return fit
    nuisances = {n: fit.fit.estimates[n] for n in fit.fit.names[: len(nuisance_priors)]}
    start = [dict(fit.values[t.label]) for t in fit.terms]
    return fit_terms(measurement, solver, fit.terms, nuisances, weights, nuisance_priors, start, fixed, 6, counted)
