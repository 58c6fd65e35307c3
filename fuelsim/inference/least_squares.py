"""Bounded Levenberg-Marquardt on exact Jacobians, in scaled coordinates (docs/model.md#levenberg-marquardt).

Each fitted parameter has a coordinate theta: log(value) where its registry range is positive (a
step is then relative, and a value can never cross zero), else (value - lower) / (upper - lower).
Steps are clipped to the registry range, so a trial never leaves what the model accepts (the
unbounded fits of issue 12 wandered to areas of 1e-17 and 1e12 m^2). A trial that the solver
cannot run (SolverError) is a rejected step, like one that raises the cost. Optional Gaussian
priors on theta enter as extra residual rows, which makes the result a maximum a posteriori
estimate and its inverse Hessian the Laplace posterior covariance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from fuelsim.errors import ParameterError, SolverError
from fuelsim.model.parameters import Parameter

# A diagnosis's linear algebra is products of long thin matrices (samples x a few values): a BLAS thread
# pool only spins on them, half a diagnosis's CPU where the cores are busy (the fits' worker processes)
ONE_BLAS_THREAD = threadpool_limits.wrap(limits=1, user_api="blas")
MAX_ITERATIONS = 30
STEP_TOLERANCE = 1e-9  # converged when the Gauss-Newton step moves no coordinate more than this
COST_TOLERANCE = 1e-13  # ... or an accepted step lowers the cost by less than this fraction
MAX_DAMPING = 1e12
# ... or the Gauss-Newton step would lower the cost by less than this: in chi^2 units, where a change
# of 1 is one standard error, a step of about a thousandth of one (the cost is then flat to the noise,
# and at a kink of the model, a valve's opening, the steps stall before the first two tests hold).
CHI2_TOLERANCE = 1e-6
# A diagnosis's fits stop sooner: its evidence needs the optimum to a tenth of a chi^2 (0.05 nats), and
# near it a fault's varying run (an onset on the sample grid) is rough enough that the steps creep on
# by hundredths, each a sensitivity run (fuelsim.inference.catalogue_fit, fault_fit)
EVIDENCE_CHI2_TOLERANCE = 0.1
# A trust radius on the longest coordinate step (0.1 = 10 % for log ones): the runs respond to the
# parameters far from linearly (valves open and close), and unbounded Gauss-Newton steps overshoot.
START_RADIUS, MIN_RADIUS, MAX_RADIUS = 0.1, 1e-6, 1.0


@dataclass(frozen=True)
class Coordinate:
    """How one parameter is fitted: log or linear scale within its registry range."""

    parameter: Parameter

    @property
    def log(self) -> bool:
        return self.parameter.lower > 0

    @property
    def _span(self) -> float:
        return self.parameter.upper - self.parameter.lower

    def to_theta(self, value: float) -> float:
        return math.log(value) if self.log else (value - self.parameter.lower) / self._span

    def to_value(self, theta: float) -> float:
        value = math.exp(theta) if self.log else self.parameter.lower + theta * self._span
        return min(max(value, self.parameter.lower), self.parameter.upper)  # exp(log(upper)) may round above

    def value_per_theta(self, value: float) -> float:
        """d value / d theta at `value` (a column of the solver's seed matrix)."""
        return value if self.log else self._span

    @property
    def bounds(self) -> tuple[float, float]:
        return self.to_theta(self.parameter.lower), self.to_theta(self.parameter.upper)


@dataclass(frozen=True)
class Prior:
    """A Gaussian prior on a coordinate theta: mean and standard deviation. A uniform prior (on a
    range of width w in theta) is a weak row (`std` 3 w, which keeps the Hessian regular where the
    data leave the coordinate free) whose evidence term is its density's: `occam_std` = w / sqrt(2 pi)."""

    mean: float
    std: float
    occam_std: float | None = None  # the std in the evidence's sum log(prior std), if not `std`

    @classmethod
    def uniform(cls, lower: float, upper: float) -> Prior:
        width = upper - lower
        return cls(0.5 * (lower + upper), 3.0 * width, width / math.sqrt(2 * math.pi))

    @property
    def log_density_std(self) -> float:
        return self.std if self.occam_std is None else self.occam_std


# (values) -> (weighted residuals r, d r / d theta) when jacobian, else (r, None); SolverError if it
# cannot be evaluated there.
Residuals = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]]


@dataclass(frozen=True)
class FitResult:
    """The outcome of a fit: values, coordinates, the residuals and Jacobian there (priors' rows
    included), the iterations and evaluations it took and whether it converged."""

    values: np.ndarray
    theta: np.ndarray
    residuals: np.ndarray  # data rows only
    jacobian: np.ndarray  # data and prior rows
    prior_residuals: np.ndarray
    iterations: int
    evaluations: int
    converged: bool
    message: str
    at_bound: tuple[bool, ...]

    @property
    def chi_squared(self) -> float:
        """Sum of squared weighted data residuals."""
        return float(self.residuals @ self.residuals)

    @property
    def objective(self) -> float:
        """Data plus prior: sum of squares of every residual row."""
        return self.chi_squared + float(self.prior_residuals @ self.prior_residuals)

    def covariance_theta(self) -> np.ndarray:
        """(J^T J)^-1 in the coordinates (the Laplace covariance with priors), over the coordinates
        not held at a bound (their rows and columns NaN: an estimate on a bound has no symmetric
        error); inf where J^T J is singular (a parameter the data do not determine)."""
        hessian = self.jacobian.T @ self.jacobian
        inside = ~np.array(self.at_bound, dtype=bool)
        covariance = np.full_like(hessian, np.nan)
        block = hessian[np.ix_(inside, inside)]
        if block.size:
            if np.linalg.cond(block) > 1e14:
                covariance[np.ix_(inside, inside)] = np.inf
            else:
                covariance[np.ix_(inside, inside)] = np.linalg.inv(block)
        return covariance

    def log_det_hessian(self) -> float:
        sign, log_det = np.linalg.slogdet(self.jacobian.T @ self.jacobian)
        return float(log_det) if sign > 0 else math.inf


def _augmented(theta, r, jac, priors: Sequence[Prior | None]):
    rows = [(i, p) for i, p in enumerate(priors) if p is not None]
    prior_r = np.array([(theta[i] - p.mean) / p.std for i, p in rows])
    if jac is None:
        return r, prior_r, None
    prior_j = np.zeros((len(rows), theta.size))
    for row, (i, p) in enumerate(rows):
        prior_j[row, i] = 1.0 / p.std
    return r, prior_r, np.vstack([jac, prior_j])


def _gain(step: np.ndarray, gradient: np.ndarray, hessian: np.ndarray) -> float:
    """The cost a step lowers in the quadratic model (the gradient and J^T J of half the cost's)."""
    return float(-2.0 * (gradient @ step) - step @ hessian @ step)


def levenberg_marquardt(
    residuals: Residuals,
    coordinates: Sequence[Coordinate],
    start: Sequence[float],
    priors: Sequence[Prior | None] | None = None,
    max_iterations: int = MAX_ITERATIONS,
    cost_tolerance: float = COST_TOLERANCE,
    chi2_tolerance: float = CHI2_TOLERANCE,
    projected: bool = False,
) -> FitResult:
    """Minimise |r|^2 (+ prior rows) over the coordinates from `start` (values), within bounds.

    Marquardt's diagonal scaling and Nielsen's damping update; every trial evaluates the Jacobian
    too, since most trials are accepted. SolverError at the start is raised; at a trial it rejects
    the step. `projected`: where the bounds cut the Gauss-Newton step to one that would raise the
    cost, the chi^2 tolerance is held against the step with each cut value held at its bound and the
    others solved again (in a narrow valley the cut step points uphill far from the optimum, which
    otherwise ends the fit as converged; off by default: elsewhere the fits it lets go on gain little
    for their cost, issue 22's diagnosis bench)."""
    priors = list(priors) if priors is not None else [None] * len(coordinates)
    lower, upper = (np.array(b) for b in zip(*(c.bounds for c in coordinates), strict=True))
    theta = np.array([c.to_theta(v) for c, v in zip(coordinates, start, strict=True)])
    if not np.all((theta >= lower) & (theta <= upper)):
        raise ParameterError("a start value lies outside its parameter's range")

    def values_of(t: np.ndarray) -> np.ndarray:
        return np.array([c.to_value(x) for c, x in zip(coordinates, t, strict=True)])

    r, jac = residuals(values_of(theta), True)
    r, prior_r, jac = _augmented(theta, r, jac, priors)
    cost = float(r @ r + prior_r @ prior_r)
    evaluations, damping, nu, radius = 1, None, 2.0, START_RADIUS
    converged, message, iterations = False, f"not converged after {max_iterations} iterations", 0
    while True:
        full_r = np.concatenate([r, prior_r])
        hessian, gradient = jac.T @ jac, jac.T @ full_r
        scale = np.maximum(np.diag(hessian), 1e-12 * max(np.max(np.diag(hessian)), 1e-300))
        if damping is None:
            damping = 1e-3
        # Coordinates on a bound that the gradient pushes outwards stay there; the step solves for the rest.
        held = ((theta <= lower) & (gradient > 0)) | ((theta >= upper) & (gradient < 0))
        free = ~held
        newton = np.zeros_like(theta)
        newton[free] = np.linalg.lstsq(hessian[np.ix_(free, free)], -gradient[free], rcond=None)[0]
        crossing = free & ((theta + newton < lower) | (theta + newton > upper))
        newton = np.clip(theta + newton, lower, upper) - theta
        if np.max(np.abs(newton), initial=0.0) <= STEP_TOLERANCE:
            converged, message = True, "Gauss-Newton step below tolerance"
            break
        # (a step the bounds cut is no longer along the Gauss-Newton direction: in a narrow valley its
        # predicted gain can be negative far from the optimum; then, with each value it takes to a
        # bound held there and the others' step solved again, what is left to gain)
        gain = _gain(newton, gradient, hessian)
        for k in np.flatnonzero(crossing) if projected and gain < 0.0 else ():
            rest = free.copy()
            rest[k] = False
            held_step = np.zeros_like(theta)
            held_step[k] = newton[k]
            rhs = -gradient[rest] - hessian[rest, k] * newton[k]
            if rest.any():
                held_step[rest] = np.linalg.lstsq(hessian[np.ix_(rest, rest)], rhs, rcond=None)[0]
            gain = max(gain, _gain(np.clip(theta + held_step, lower, upper) - theta, gradient, hessian))
        if gain <= chi2_tolerance:
            converged, message = True, "Gauss-Newton step would lower chi^2 by less than the tolerance"
            break
        if iterations == max_iterations:
            break
        iterations += 1
        while True:
            try:
                step = np.zeros_like(theta)
                damped = hessian[np.ix_(free, free)] + damping * np.diag(scale[free])
                step[free] = np.linalg.solve(damped, -gradient[free])
            except np.linalg.LinAlgError:
                step = np.zeros_like(theta)
            longest = np.max(np.abs(step), initial=0.0)
            if longest > radius:
                step = step * (radius / longest)
            trial = np.clip(theta + step, lower, upper)
            step = trial - theta
            predicted = -(gradient @ step) - 0.5 * step @ hessian @ step
            try:
                r_new, jac_new = residuals(values_of(trial), True)
                evaluations += 1
                r_new, prior_new, jac_new = _augmented(trial, r_new, jac_new, priors)
                cost_new = float(r_new @ r_new + prior_new @ prior_new)
            except SolverError:
                evaluations += 1
                cost_new = math.inf
            if np.isfinite(cost_new) and cost_new < cost:
                rho = 0.5 * (cost - cost_new) / max(predicted, 1e-300)
                if rho > 0.75:
                    radius = min(2.0 * radius, MAX_RADIUS)
                elif rho < 0.25:
                    radius = max(0.5 * radius, MIN_RADIUS)
                damping *= max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3)
                nu = 2.0
                relative = (cost - cost_new) / max(cost, 1e-300)
                theta, r, prior_r, jac, cost = trial, r_new, prior_new, jac_new, cost_new
                if relative <= cost_tolerance:
                    converged, message = True, "cost change below tolerance"
                break
            damping *= nu
            nu *= 2.0
            radius = max(0.5 * min(radius, np.max(np.abs(step), initial=0.0)), MIN_RADIUS)
            if damping > MAX_DAMPING:
                message = "no step lowers the cost (damping limit)"
                break
        if converged or damping > MAX_DAMPING:
            break
    at_bound = tuple(
        bool(np.isclose(t, lo) or np.isclose(t, hi)) for t, lo, hi in zip(theta, lower, upper, strict=True)
    )
    return FitResult(values_of(theta), theta, r, jac, prior_r, iterations, evaluations, converged, message, at_bound)
