"""The screens of a diagnosis: which hypotheses are worth a fit, and where each one's fit starts,
from the healthy fit alone (docs/model.md#diagnose, #diagnose-kinds).

Everything here is linearised at the healthy fit: one sensitivity run there (the nuisances'
columns and every circuit kind's tangent at no fault), one run per circuit kind to 30 % of its
range (the secant: the tangent of a check valve held open is zero) and one per catalogue fault,
against the data's whitened residuals. A fault acting with a(t) is then the column a(t) c(t) and
the best joint step in the nuisances and its magnitude gives its chi^2 for every abrupt onset,
incipient ramp and intermittent pattern at once (fuelsim.inference.activation). Sensor kinds need no
run at all: a bias is the column 1 on its signal, a gain the signal itself, a drift t - t0.
A catalogue fault (fixed values, the nuisances free) is its run's residuals with one Gauss-Newton
step in the nuisances on the healthy Jacobian, under its own priors.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fuelsim.errors import SolverError
from fuelsim.faults.kinds import FaultKind
from fuelsim.inference.activation import INCIPIENT_DURATIONS_S, StepScan
from fuelsim.inference.hypotheses import ABRUPT, INCIPIENT, INTERMITTENT, Term, profiles_of, signal_scale
from fuelsim.inference.identify import WeightedRun, Weights
from fuelsim.inference.least_squares import EVIDENCE_CHI2_TOLERANCE, Coordinate, Prior
from fuelsim.inference.measurements import Measurement
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import Parameter
from fuelsim.solver.base import Solver

SECANT_FRACTION = 0.3
# the cavitation part's kinds starve the pump only past the inlet's NPSH margin (docs/model.md#cavitation),
# beyond the first secant, and then steeply (the filling's S-curve): secants this far out too
FAR_SECANT_FRACTIONS = (0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0)
MAX_ONSET_CANDIDATES = 3000  # incipient onsets per scan (every 10 ms of a 30 s run; a long run's strided)
# a column whose best abrupt step gains less than this (chi^2) is not scanned for ramps and patterns:
# they cannot gain the diagnosis's minimum either
MIN_SCANNED_GAIN = 12.0
SETTLED_SHARE = 0.9  # a far catalogue screen's step that keeps this share of its objective has settled


@dataclass(frozen=True)
class Candidate:
    """A hypothesis's screened chi^2 and the start of its fit (magnitude, onset_s, duration_s,
    period_s, duty as the profile has them)."""

    term: Term
    chi2: float
    start: dict


@dataclass
class Linearisation:
    """The healthy fit's run, residuals and Jacobian, whitened: what every screen starts from."""

    problem: WeightedRun
    p: np.ndarray
    logged: np.ndarray  # the model's signals (n_samples x 13)
    r: np.ndarray  # rows x fitted signals
    jn: np.ndarray  # rows x fitted signals x nuisances (per unit of their coordinates)
    tangents: dict[str, np.ndarray]  # circuit kind key -> column per unit magnitude

    values: dict[str, float] | None = None  # the values jn's columns are along, by name (their coordinates'
    coordinates: list | None = None  # ... default: the problem's nuisances)

    @property
    def chi2(self) -> float:
        return float((self.r**2).sum())

    @functools.cached_property
    def gram(self) -> np.ndarray:
        """J'J of the nuisances' columns (computed once for every catalogue screen)."""
        flat = self.jn.reshape(-1, self.jn.shape[2])
        return flat.T @ flat

    def nuisance_theta(self):
        """(coordinates, theta, names) of the values the columns jn are along."""
        coordinates = self.coordinates or self.problem.coordinates[: self.jn.shape[2]]
        names = list(self.values) if self.values else list(self.problem.names)[: self.jn.shape[2]]
        values = self.values or {}
        theta = [c.to_theta(values.get(n, c.parameter.default)) for c, n in zip(coordinates, names, strict=True)]
        return coordinates, theta, names


def linearise(
    measurement: Measurement,
    solver: Solver,
    nuisances: Mapping[str, float],
    weights: Weights,
    kinds: Sequence[FaultKind] = (),
    fixed: Mapping[str, float] | None = None,
    counted: np.ndarray | None = None,
) -> Linearisation:
    """One sensitivity run at the nuisances' values: the nuisances' columns and the circuit kinds'
    tangents at no fault."""
    problem = WeightedRun(measurement, solver, tuple(nuisances), fixed or {}, counted=counted)
    problem.weights = weights
    values = list(nuisances.values())
    p = problem.parameter_vector(values)
    names = solver.model.parameter_names
    k = len(values)
    seeds = np.zeros((p.size, k + len(kinds)))
    for c, (name, value) in enumerate(nuisances.items()):
        seeds[names.index(name), c] = problem.coordinates[c].value_per_theta(value)
    for c, kind in enumerate(kinds, start=k):
        for name in kind.parameters:
            i = names.index(name)
            seeds[i, c] = kind.law.derivatives(p[i], kind.neutral)[0]
    result = problem.sensitivities(p, seeds)
    cells = np.ix_(problem.rows, problem.columns)
    jac = result.jacobian[cells]
    return Linearisation(
        problem,
        p,
        result.trajectory.signals,
        problem.weighted(result.trajectory.signals[cells] - problem.measured),
        problem.weighted(jac[:, :, :k]),
        {kind.key: problem.weighted(jac[:, :, c]) for c, kind in enumerate(kinds, start=k)},
        dict(nuisances),
    )


def toward_far_end(kind: FaultKind, fraction: float, parameter: Parameter | None = None) -> float:
    """The magnitude `fraction` of the way (in the fit's coordinate) from no fault to the far end of
    the kind's range (or `parameter`'s)."""
    parameter = parameter or Term(kind, ABRUPT).magnitude()
    coordinate = Coordinate(parameter)
    neutral = coordinate.to_theta(kind.neutral)
    far = max(coordinate.bounds, key=lambda end: abs(end - neutral))
    return coordinate.to_value(neutral + fraction * (far - neutral))


def _onset_grid(n: int) -> np.ndarray:
    return np.arange(0, n, max(1, -(-n // MAX_ONSET_CANDIDATES)))


def _scan_column(scan: StepScan, neutral_shift: float, n: int, profiles, drift: bool = False) -> dict:
    """{profile: (chi2, start)} of one column (per unit of magnitude - neutral_shift's origin)."""
    out = {}
    chi2, coefficient = scan.drift() if drift else scan.abrupt()
    b = int(np.argmin(chi2))
    if ABRUPT in profiles:
        out[ABRUPT] = (float(chi2[b]), {"magnitude": neutral_shift + coefficient[b], "onset_s": b * inp.SAMPLE_TIME_S})
    if scan.chi2 - scan.g @ scan.a_inv @ scan.g - chi2[b] < MIN_SCANNED_GAIN:
        return out
    if INCIPIENT in profiles:
        onsets = _onset_grid(n)
        chi2, coefficient = scan.ramps(onsets, np.array(INCIPIENT_DURATIONS_S))
        b = int(np.argmin(chi2))
        onset = onsets[b // len(INCIPIENT_DURATIONS_S)] * inp.SAMPLE_TIME_S
        duration = INCIPIENT_DURATIONS_S[b % len(INCIPIENT_DURATIONS_S)]
        out[INCIPIENT] = (
            float(chi2[b]),
            {"magnitude": neutral_shift + coefficient[b], "onset_s": onset, "duration_s": duration},
        )
    if INTERMITTENT in profiles:
        chi2, coefficient, pattern = scan.intermittent(drift)
        if pattern is not None:
            onset, period, duty = pattern
            start = {"magnitude": neutral_shift + coefficient, "onset_s": onset, "period_s": period, "duty": duty}
            out[INTERMITTENT] = (chi2, start)
    return out


def activation_of(profile, start: dict, n: int, drift: bool = False) -> np.ndarray:
    """The activation a(t) (n samples) a candidate's start describes (a drift's: a (t - t0))."""
    t = np.arange(n) * inp.SAMPLE_TIME_S
    onset = start["onset_s"]
    if profile is INCIPIENT:
        a = np.clip((t - onset) / start["duration_s"], 0.0, 1.0)
    elif profile is INTERMITTENT:
        from fuelsim.inference.activation import pattern_samples

        a = pattern_samples(n, onset, start["period_s"], start["duty"]).astype(float)
    else:
        a = (t >= onset - 1e-9).astype(float)
    return a * np.maximum(t - onset, 0.0) if drift else a


def _with_nuisances(scan: StepScan, found: dict, n: int, coordinates, theta, names, drift: bool = False) -> dict:
    """Each profile's start with the nuisances' values of its joint step."""
    out = {}
    for profile, (chi2, start) in found.items():
        step, _ = scan.step(activation_of(profile, start, n, drift))
        values = {name: c.to_value(min(max(x + d, c.bounds[0]), c.bounds[1]))
                  for name, c, x, d in zip(names, coordinates, theta, step, strict=True)}  # fmt: skip
        out[profile] = (chi2, {**start, "nuisances": values})
    return out


def screen_circuit(
    lin: Linearisation, measurement: Measurement, solver: Solver, kinds: Sequence[FaultKind]
) -> list[Candidate]:
    """Every circuit kind with every profile: the better of its tangent's and its secant's scan."""
    n = len(lin.r)
    base, nuisance = StepScan.base(lin.r, lin.jn), lin.nuisance_theta()
    out = []
    for kind in kinds:
        fractions = (SECANT_FRACTION, *(FAR_SECANT_FRACTIONS if kind.part == "cavitation" else ()))
        best: dict = {}
        columns = kind_columns(lin, solver, kind, fractions)
        points = [m for _, _, m in columns]
        for k, (column, origin, _) in enumerate(columns):
            scan = StepScan.of(lin.r, lin.jn, column, base)
            found = _with_nuisances(scan, _scan_column(scan, origin, n, profiles_of(kind)), n, *nuisance)
            if kind.part == "cavitation":
                # the filling's S-curve: a secant's step says little beyond its own point, where the
                # pump starves by far more and the solver may not run, or below the point before it
                lo, hi = points[max(k - 1, 0)], points[k] if k else points[min(1, len(points) - 1)]
                found = {p: (c, {**s, "magnitude": min(max(s["magnitude"], min(lo, hi)), max(lo, hi))})
                         for p, (c, s) in found.items()}  # fmt: skip
            for profile, value in found.items():
                if profile not in best or value[0] < best[profile][0]:
                    best[profile] = value
        out += [Candidate(Term(kind, profile), chi2, start) for profile, (chi2, start) in best.items()]
    return out


def kind_columns(lin: Linearisation, solver: Solver, kind: FaultKind, fractions: Sequence[float]):
    """A circuit kind's weighted signal columns per unit magnitude at `lin`, each with its origin and
    the magnitude it is taken at: its tangent (at no fault), and its secant to each of `fractions` of
    the way to its range's far end (one run each; a secant the solver cannot run is left out)."""
    problem, names = lin.problem, solver.model.parameter_names
    cells = np.ix_(problem.rows, problem.columns)
    columns = [(lin.tangents[kind.key], kind.neutral, kind.neutral)]
    for fraction in fractions:
        m_ref = toward_far_end(kind, fraction)
        moved = lin.p.copy()
        for name in kind.parameters:
            i = names.index(name)
            moved[i] = kind.law.apply(lin.p[i], m_ref)
        with contextlib.suppress(SolverError):
            faulty = problem.simulate(moved).signals[cells]
            column = problem.weighted(faulty - lin.logged[cells]) / (m_ref - kind.neutral)
            columns.append((column, kind.neutral, m_ref))
    return columns


def screen_sensors(lin: Linearisation, kinds: Sequence[FaultKind], signals: Sequence[str]) -> list[Candidate]:
    """Bias, gain and drift of each signal in `signals`, every profile: no run (module docstring)."""
    problem, n = lin.problem, len(lin.r)
    std = problem.weights.std
    shared, nuisance = StepScan.base(lin.r, lin.jn), lin.nuisance_theta()
    out = []
    for signal in signals:
        if signal not in problem.signals:
            continue
        jj = problem.signals.index(signal)
        j = REFERENCE.index("output", signal)
        base = np.zeros_like(lin.r)
        base[:, jj] = 1.0 / std[:, jj]
        for kind in kinds:
            if kind.kind == "bias":
                column, origin = problem.weights.whiten(base), 0.0
            elif kind.kind == "gain":
                column = problem.weights.whiten(base * lin.logged[problem.rows, j][:, None])
                origin = 1.0
            elif kind.kind == "drift":
                column, origin = problem.weights.whiten(base), 0.0
            else:
                continue
            scan = StepScan.of(lin.r, lin.jn, column, shared)
            drift = kind.kind == "drift"
            found = _with_nuisances(scan, _scan_column(scan, origin, n, profiles_of(kind), drift), n, *nuisance, drift)
            out += [Candidate(Term(kind, p, signal), c, s) for p, (c, s) in found.items()]
    return out


def sensor_scales(measurement: Measurement) -> dict[str, float]:
    return {n: signal_scale(measurement.signals, j) for j, n in enumerate(measurement.signal_names)}


@dataclass(frozen=True)
class CatalogueScreen:
    """A catalogue fault's predicted MAP objective and log evidence after one Gauss-Newton step in the
    nuisances from the healthy fit, and the nuisances that step reaches."""

    objective: float
    log_evidence: float
    nuisances: dict[str, float]


def screen_catalogue(
    lin: Linearisation,
    measurement: Measurement,
    solver: Solver,
    fixed: Mapping[str, float],
    priors: Sequence[Prior],
    nuisances: Mapping[str, float],
    steps: int = 1,
    hopeless=None,
) -> CatalogueScreen:
    """A catalogue fault with `fixed` values and nuisance `priors` (in the fit's coordinates): its
    run at the `nuisances` (none if it fixes nothing and they are the linearisation's), then
    Gauss-Newton steps on the linearisation's Jacobian, `steps` of them (each after the first with
    a run at the step's nuisances: a fixed-Jacobian iteration, for a fault that moves the circuit
    far from the healthy fit). `hopeless`: a test of a screen (its fault not worth a fit); passed by
    two steps in a row, the second of which kept `SETTLED_SHARE` of the objective, the steps stop:
    a far fault's later steps then move its screen by a few per cent where it is orders of magnitude
    out of a fit's reach (one still falling fast may yet come within it)."""
    problem = lin.problem
    names = solver.model.parameter_names
    coordinates = problem.coordinates
    j = lin.jn.reshape(-1, lin.jn.shape[2])
    prior_j = np.diag([1 / p.std for p in priors])
    hessian = lin.gram + prior_j.T @ prior_j  # the normal equations: J is long and thin (samples x 3)
    log_det = np.linalg.slogdet(hessian)[1]
    occam = sum(math.log(p.std) for p in priors)
    log_normaliser = problem.weights.log_normaliser()
    current, best, previous, actual = dict(nuisances), None, None, math.inf
    for _ in range(steps):
        p = lin.p.copy()
        for name, value in {**current, **fixed}.items():
            p[names.index(name)] = value
        if not np.array_equal(p, lin.p):
            try:
                signals = problem.simulate(p).signals
            except SolverError:
                break
            r = problem.weighted(signals[np.ix_(problem.rows, problem.columns)] - problem.measured)
        else:
            r = lin.r
        theta = np.array([c.to_theta(v) for c, v in zip(coordinates, current.values(), strict=True)])
        prior_r = np.array([(t - p.mean) / p.std for t, p in zip(theta, priors, strict=True)])
        cost = float(r.ravel() @ r.ravel() + prior_r @ prior_r)
        if cost > actual:
            best = previous  # the last step made things worse: the fixed Jacobian is no guide any more
            break
        actual = cost
        gradient = j.T @ r.ravel() + prior_j.T @ prior_r
        step = -np.linalg.lstsq(hessian, gradient, rcond=None)[0]
        objective = cost + 2 * float(step @ gradient) + float(step @ hessian @ step)
        log_z = log_normaliser - 0.5 * objective - occam - 0.5 * log_det
        bounded = [min(max(t + d, c.bounds[0]), c.bounds[1]) for c, t, d in zip(coordinates, theta, step, strict=True)]
        values = {n: c.to_value(t) for n, c, t in zip(current, coordinates, bounded, strict=True)}
        previous, best = best, CatalogueScreen(objective, float(log_z), values)
        if values == current or cost - objective <= EVIDENCE_CHI2_TOLERANCE:
            break  # at its fixed point (a step held at a bound, or too small to gain): a run there repeats this
        settled = previous is not None and best.objective >= SETTLED_SHARE * previous.objective
        if hopeless is not None and settled and hopeless(previous) and hopeless(best):
            break
        current = values
    return best or CatalogueScreen(math.inf, -math.inf, dict(nuisances))
