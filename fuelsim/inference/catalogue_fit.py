"""The catalogue's hypotheses and what every hypothesis of a diagnosis shares (docs/model.md#diagnose):
a catalogue fault's free parameters and priors, its MAP fit and Laplace evidence, the screen that says
which are worth a fit, the motor noise's likelihood, and `Scored`, a hypothesis on its way to the
ranking (fuelsim.inference.diagnose)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fuelsim.errors import SolverError
from fuelsim.faults.catalogue import FAULTS, Fault
from fuelsim.inference import screen as screens
from fuelsim.inference.fault_fit import KindFit
from fuelsim.inference.hypotheses import Term, log_prior
from fuelsim.inference.identify import Identification, WeightedRun, identify, log_evidence
from fuelsim.inference.least_squares import EVIDENCE_CHI2_TOLERANCE, Coordinate, Prior
from fuelsim.inference.measurements import Measurement
from fuelsim.inference.readings import Reading
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import BY_NAME, ParameterSet
from fuelsim.model.randomisation import REFERENCE_DRAWS, Draw

NUISANCES = tuple(d.parameter for d in REFERENCE_DRAWS)
CATALOGUE_MARGIN = 15.0  # catalogue faults screened this far (nats) below the best are not fitted
FAR_SCREEN_STEPS, FAR_CATALOGUE_FITS = 5, 3  # where the healthy fit is far from the data (`catalogue_fits`)
# ... where a fit lowered its screen's objective by a fifth at most (bench/diagnose_kinds.py): a fault
# whose screen, with this much of its objective gone, stays below the best fit so far is not fitted
# (a screen's first steps are no guide: from the prior centre they lower its objective a millionfold)
FAR_SCREEN_SLACK = 0.9


@dataclass(frozen=True)
class Hypothesis:
    """One catalogue fault's free parameters with their priors, the model parameters it fixes, the
    motor noise power it implies and the signal it drops."""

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
HEALTHY_HYPOTHESIS = HYPOTHESES[0]  # the catalogue's healthy run: the kinds' nuisances and start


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
    """log p(logged RPM_Motor | noise power): its deviation from the speed command, per slow block.

    Within one slow noise block (20 samples) the speed is fast block (2 samples, variance P/0.01)
    plus slow block (variance P/0.1) plus the speed sensor's noise, so the 10 pair means of a block
    have covariance a I + (P/0.1) 1 1^T with a = P/0.01 + s^2/2: eigenvalues a (9 times) and a + 100 P.
    """
    defaults = ParameterSet({k: v for k, v in measurement.true_parameters.items() if k == "noise_start"})
    j = REFERENCE.index("output", "RPM_Motor")
    logged = measurement.signals[:, j] if measurement.logged_command is None else measurement.logged_command
    deviation = logged - measurement.speed_command  # with the drive: the loop's command, rebuilt
    fast = int(round(inp.NOISE_FAST_PERIOD_S / inp.SAMPLE_TIME_S))
    slow = int(round(inp.NOISE_SLOW_PERIOD_S / inp.SAMPLE_TIME_S))
    first = int(math.ceil(defaults["noise_start"] / inp.NOISE_SLOW_PERIOD_S - 1e-9)) * slow
    n_blocks = (len(deviation) - first) // slow
    blocks = deviation[first : first + n_blocks * slow].reshape(n_blocks, slow // fast, fast).mean(axis=2)
    sensor_var = float(np.mean(measurement.std()[first : first + n_blocks * slow, j] ** 2))
    a = noise_power / inp.NOISE_FAST_PERIOD_S + sensor_var / fast
    b = a + (slow // fast) * noise_power / inp.NOISE_SLOW_PERIOD_S
    m = blocks.shape[1]
    mean = blocks.mean(axis=1)
    spread = ((blocks - mean[:, None]) ** 2).sum(axis=1)
    per_block = (m - 1) * math.log(a) + math.log(b) + spread / a + m * mean**2 / b + m * math.log(2 * math.pi)
    return float(-0.5 * per_block.sum())


@dataclass
class Scored:
    """A hypothesis on its way to the ranking: its terms (or catalogue fault), fit and log evidence
    before its prior and the unfitted terms."""

    terms: tuple[Term, ...]
    catalogue: Hypothesis | None
    fit: Identification | None
    log_z: float
    kind_fit: KindFit | None = None
    screened: bool = False
    readings: tuple[Reading, ...] = field(default_factory=tuple)

    @property
    def key(self):
        return (self.catalogue.fault.name if self.catalogue else None, self.terms)


def at_noise(chi2: float, n: int) -> bool:
    """chi^2 of n weighted residuals no larger than the noise explains (5 standard deviations above n)."""
    return chi2 <= n + 5.0 * math.sqrt(2.0 * n)


def counted_entries(measurement: Measurement, problem_columns: Sequence[int], readings: Sequence[Reading]):
    """(samples x fitted signals) bool: the entries every fit compares (exact readings left out)."""
    counted = np.ones((measurement.n_samples, len(problem_columns)), dtype=bool)
    for reading in readings:
        j = REFERENCE.index("output", reading.signal)
        if j in problem_columns:
            counted[reading.samples, list(problem_columns).index(j)] = False
    return None if counted.all() else counted


def fit_catalogue(measurement, solver, hyp: Hypothesis, start=None, std=None, balance=True, counted=None):
    """(fit, log evidence before its prior) of one catalogue hypothesis; (None, -inf) where it cannot run."""
    priors = theta_priors(hyp)
    if start is None:
        start = {
            n: min(max(c, BY_NAME[n].lower), BY_NAME[n].upper)
            for n, (c, _, _) in zip(hyp.free, hyp.priors, strict=True)
        }
    try:
        fit = identify(
            measurement, solver, hyp.free, start, dict(hyp.fixed), priors=priors, balance=balance, std=std,
            correlated=True, counted=counted, max_iterations=20, chi2_tolerance=EVIDENCE_CHI2_TOLERANCE,
        )  # fmt: skip
    except SolverError:
        return None, -math.inf
    return fit, log_evidence(fit, priors)


_fit = fit_catalogue  # the name the tests and benchmarks know


def linearisation_of(fit: Identification, measurement, solver, counted) -> screens.Linearisation:
    """The healthy fit's own last Jacobian as a linearisation (no run): enough for the catalogue screen."""
    problem = WeightedRun(measurement, solver, fit.names, {}, counted=counted)
    problem.weights = fit.weights
    n_data = fit.fit.residuals.size
    shape = (len(problem.rows), len(problem.columns))
    p = problem.parameter_vector(list(fit.estimates.values()))
    r = fit.fit.residuals.reshape(shape)
    jn = fit.fit.jacobian[:n_data].reshape(*shape, len(fit.names))
    return screens.Linearisation(problem, p, None, r, jn, {})


def catalogue_fits(
    measurement, solver, hypotheses, lin, weights, nuisances, healthy_z, counted, rival=-math.inf
) -> dict:
    """{fit key: (fit, log evidence, screened)} of the catalogue faults other than healthy's fit: the
    screen's prediction for each, and a fit of those within `CATALOGUE_MARGIN` of the best. Where
    the healthy fit is far from the data one linearised step is no guide (a fault moves the circuit
    into another regime): the screen iterates on the healthy Jacobian with a run per step
    (`FAR_SCREEN_STEPS`, fewer once two steps in a row leave it out of reach) and the best
    `FAR_CATALOGUE_FITS` are fitted, unless their screen with most of its objective gone
    (`FAR_SCREEN_SLACK`) stays below the best fit so far (the healthy one, `rival`: the best kind
    fit's evidence under the same weights, or one of these)."""
    keys = {}
    for hyp in hypotheses:
        if hyp.fit_key != HEALTHY_HYPOTHESIS.fit_key and hyp.fit_key not in keys:
            keys[hyp.fit_key] = hyp
    near = at_noise(lin.chi2, weights.n_counted)
    steps = 1 if near else FAR_SCREEN_STEPS
    leader = max(healthy_z, rival)  # raised by each fit below, which `hopeless` then reads

    def hopeless(guess: screens.CatalogueScreen) -> bool:
        return guess.log_evidence + 0.5 * FAR_SCREEN_SLACK * guess.objective < leader - CATALOGUE_MARGIN

    predicted = {}
    for key, hyp in keys.items():
        # from the healthy fit, and where that is far from the data (a compromise, maybe in another
        # regime) from the fault's own prior centre too: the better
        priors, fixed = theta_priors(hyp), dict(hyp.fixed)
        starts = [nuisances] if near else [nuisances, {n: c for n, (c, _, _) in zip(hyp.free, hyp.priors, strict=True)}]
        guesses = [
            screens.screen_catalogue(lin, measurement, solver, fixed, priors, start, steps, hopeless)
            for start in starts
        ]
        predicted[key] = max(guesses, key=lambda g: g.log_evidence)
    best = max([healthy_z, *(p.log_evidence for p in predicted.values())])
    order = sorted(keys, key=lambda key: -predicted[key].log_evidence)
    out = {}
    for rank, key in enumerate(order):
        hyp, guess = keys[key], predicted[key]
        if hopeless(guess) or (guess.log_evidence < best - CATALOGUE_MARGIN and (near or rank >= FAR_CATALOGUE_FITS)):
            out[key] = (None, guess.log_evidence, True)
            continue
        if near:
            fit, z = fit_catalogue(measurement, solver, hyp, guess.nuisances, weights, balance=False, counted=counted)
        else:  # from its prior centre, balanced first (one signal far off does not steer it), then the common weights
            fit, z = fit_catalogue(measurement, solver, hyp, std=weights, counted=counted)
            if fit is None:
                fit, z = fit_catalogue(measurement, solver, hyp, guess.nuisances, weights, False, counted)
        out[key] = (fit, z, False)
        leader = max(leader, z)
    return out


def is_healthy(hyp: Hypothesis | None) -> bool:
    return hyp is None or hyp.fault.name == "healthy"


def prior_of(s: Scored, kinds: bool) -> float:
    catalogue = not is_healthy(s.catalogue)
    return log_prior((*s.terms, *(r.term for r in s.readings)), kinds, catalogue)
