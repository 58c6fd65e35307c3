"""Parameter identification: weighted least squares of one logged run (docs/model.md#identify).

The residuals are (model - measured) / std over the chosen signals and samples, the model run with
the inputs rebuilt from the log, and the Jacobian comes from the solver's sensitivities (one run
gives both; runs of any length, `fuelsim.solver.chained`). Standard errors and correlations come
from (J^T J)^-1 at the optimum: with a sensor model the weights are the sensors' true standard
deviations, so the covariance is used as it is; for exactly logged data it is scaled by the
residual variance (chi^2 / (n - k)).

The rebuilt speed's error moves every signal of a sample at once. `identify` adds its effect to
each signal's variance (diagonal weights); `Weights` with `correlated` keeps it as what it is, one
error shared by the samples of a noise block and all their signals (a rank-one term per block,
whitened exactly): the likelihood `fuelsim diagnose` compares hypotheses by, which otherwise counts
the start-up transient, where the speed's error dominates every signal, about ten times over.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.inference.least_squares import CHI2_TOLERANCE, Coordinate, FitResult, Prior, levenberg_marquardt
from fuelsim.inference.measurements import Measurement
from fuelsim.model import inputs as inp
from fuelsim.model.parameters import BY_NAME, ParameterSet, lookup
from fuelsim.solver import chained
from fuelsim.solver.base import Solver

COVERAGE_Z = 1.959963984540054  # the 95 % two-sided normal quantile, for the reported intervals
# The signals' response to the rebuilt speed's error: runs with the speed moved by the nodes of the
# 5-point Gauss-Hermite rule of its distribution (node in standard deviations, weight), so that a valve
# the error may open or shut (a kink) weighs its signals as loosely as the error may move them.
SPEED_NODES = ((0.0, 0.533333333333), (1.355626179974, 0.222075922006), (-1.355626179974, 0.222075922006),
               (2.856970013873, 0.011257411328), (-2.856970013873, 0.011257411328))  # fmt: skip


@dataclass(frozen=True)
class Identification:
    """Estimates of `names` with standard errors, their correlation, the residual RMS per signal
    (the signal's unit), and how the fit went."""

    names: tuple[str, ...]
    estimates: dict[str, float]
    std_errors: dict[str, float]
    correlation: np.ndarray
    residual_rms: dict[str, float]
    iterations: int
    evaluations: int
    converged: bool
    message: str
    at_bound: tuple[str, ...]
    fit: FitResult
    log_normaliser: float  # of the data's Gaussian likelihood (differs between fits with other weights)
    std: np.ndarray  # the weights' standard deviations (samples x fitted signals)
    weights: Weights | None = None  # the weights in full (with the rebuilt speed's shared error)

    def to_json(self) -> dict:
        """The `--json` document of `fuelsim identify`."""
        return {
            "estimates": {
                n: {"value": self.estimates[n], "std_error": _finite(self.std_errors[n])} for n in self.names
            },
            "correlation": {
                "names": list(self.names),
                "matrix": [[_finite(v) for v in row] for row in self.correlation],
            },
            "residual_rms": self.residual_rms,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "converged": self.converged,
            "message": self.message,
            "at_bound": list(self.at_bound),
        }


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def check_fitted(names: Sequence[str], model_names: Sequence[str] = ()) -> tuple[str, ...]:
    """Names of model parameters to fit, each once (a physics part's where `model_names`, the
    fitted model's p, hold it); ParameterError naming a bad one."""
    if not names:
        raise ParameterError("--params must name at least one parameter")
    for name in names:
        parameter = lookup(name)
        if parameter.role == "physics":
            if name not in model_names:
                raise ParameterError(
                    f"{name} belongs to the {parameter.part} part of the physics (docs/model.md#optional-physics), "
                    "which the logged run's model does not have"
                )
            continue
        if parameter.role != "model":
            raise ParameterError(
                f"{name} shapes the inputs, which are rebuilt from the logged RPM_Motor and Signal_Throttle; "
                "it cannot be fitted"
            )
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if list(names).count(n) > 1)
        raise ParameterError(f"parameter {duplicate} is named twice in --params")
    return tuple(names)


@dataclass(frozen=True, eq=False)
class Weights:
    """The noise of a fit's residuals (rows x signals): independent parts `std`, and, if `speed` is
    given, the rebuilt speed's error as a shared one: `speed` its effect on each entry in units of
    `std`, the same error on every entry of the rows of one `group` (consecutive ids from 0)."""

    std: np.ndarray
    speed: np.ndarray | None = None
    group: np.ndarray | None = None
    counted: np.ndarray | None = None  # (rows x signals) bool: the entries that count (None: all)

    @functools.cached_property
    def _whitening(self):
        """(beta_g w_hat, w_hat) per entry: x_white = x - beta_g w_hat_g (w_hat_g . x_g) per group,
        the inverse square root of I + w w^T (beta = 1 - 1 / sqrt(1 + |w|^2))."""
        speed = self.speed if self.counted is None else self.speed * self.counted
        norm2 = np.bincount(self.group, weights=(speed**2).sum(axis=1))
        norm = np.sqrt(norm2)
        beta = 1.0 - 1.0 / np.sqrt(1.0 + norm2)
        unit = speed / np.where(norm > 0, norm, 1.0)[self.group, None]
        return unit * beta[self.group, None], unit, norm2

    def whiten(self, x: np.ndarray) -> np.ndarray:
        """Residuals or Jacobian columns (rows x signals [x k]) already divided by `std`, whitened;
        entries that do not count are 0."""
        if self.counted is not None:
            x = x * self.counted.reshape(*self.counted.shape, *(1,) * (x.ndim - 2))
        if self.speed is None:
            return x
        scaled, unit, _ = self._whitening
        extra = x.shape[2:]
        flat = x.reshape(x.shape[0], x.shape[1], -1)
        dots = np.einsum("rs,rsk->rk", unit, flat)
        per_group = np.zeros((int(self.group.max()) + 1, flat.shape[2]))
        np.add.at(per_group, self.group, dots)
        return (flat - scaled[:, :, None] * per_group[self.group][:, None, :]).reshape(x.shape[0], x.shape[1], *extra)

    def log_normaliser(self) -> float:
        """log of the Gaussian likelihood's normalisation: -log det(covariance) / 2 - n/2 log 2 pi."""
        log_std = np.log(self.std) if self.counted is None else np.log(self.std)[self.counted]
        out = -log_std.sum() - 0.5 * log_std.size * math.log(2 * math.pi)
        if self.speed is not None:
            out -= 0.5 * np.log1p(self._whitening[2]).sum()
        return float(out)

    @property
    def n_counted(self) -> int:
        return self.std.size if self.counted is None else int(self.counted.sum())

    def rows(self, selected: np.ndarray) -> Weights:
        """These weights on a subset of their rows (whole groups stay whole where all their rows are kept)."""
        counted = None if self.counted is None else self.counted[selected]
        if self.speed is None:
            return Weights(self.std[selected], counted=counted)
        _, group = np.unique(self.group[selected], return_inverse=True)
        return Weights(self.std[selected], self.speed[selected], group, counted)

    def masked(self, counted: np.ndarray | None) -> Weights:
        """These weights with only the entries `counted` (rows x signals bool) counting."""
        return Weights(self.std, self.speed, self.group, counted)


class WeightedRun:
    """The residual function of one measurement: model parameters -> weighted residuals and Jacobian."""

    def __init__(
        self,
        measurement: Measurement,
        solver: Solver,
        names: Sequence[str],
        fixed: Mapping[str, float],
        signals: Sequence[str] | None = None,
        window_s: tuple[float, float | None] = (0.0, None),
        counted: np.ndarray | None = None,
    ):
        self.measurement, self.solver, self.names = measurement, solver, tuple(names)
        if solver.model.signal_names != measurement.signal_names:
            raise ParameterError(
                f"{measurement.source} was logged with the physics {measurement.physics or 'none'}; the solver's "
                "model is another (fuelsim.solver.backends.get_solver(options, measurement.model))"
            )
        self.coordinates = [Coordinate(BY_NAME[n]) for n in self.names]
        self.base = ParameterSet({**measurement.rebuilt_parameters, **fixed})  # a constant T_Fuel's temperature
        self.signals = measurement.fitted_signals(signals)
        self.columns = [measurement.signal_names.index(n) for n in self.signals]
        self.rows = measurement.samples(*window_s)
        self.measured = measurement.signals[np.ix_(self.rows, self.columns)]
        self.sensor_std = measurement.std()[np.ix_(self.rows, self.columns)]
        self.counted = counted  # (rows x signals) bool: the entries that count (None: all)
        self.weights = Weights(self.sensor_std)
        self.speed_error_std = measurement.speed_error_std()
        self.evaluations = 0
        self._seen: list[tuple[np.ndarray, np.ndarray]] = []  # (values, model signals) of the last evaluations
        self.balance = np.ones(len(self.columns))  # extra weight per signal (the first stage's balance)
        self._index = [solver.model.parameter_names.index(n) for n in self.names]

    @property
    def weights(self) -> Weights:
        return self._weights

    @weights.setter
    def weights(self, value: Weights) -> None:
        self._weights = value if self.counted is None else value.masked(self.counted)

    @property
    def std(self) -> np.ndarray:
        """The weights' independent standard deviations (rows x signals)."""
        return self.weights.std

    @std.setter
    def std(self, value: np.ndarray) -> None:
        self.weights = Weights(value)

    def weighted(self, difference: np.ndarray) -> np.ndarray:
        """Model minus measured (rows x signals [x k]) as whitened residuals (or Jacobian columns)."""
        std = self.weights.std if difference.ndim == 2 else self.weights.std[:, :, None]
        return self.weights.whiten(difference / std)

    def parameter_vector(self, values: Sequence[float]) -> np.ndarray:
        overrides = dict(zip(self.names, (float(v) for v in values), strict=True))
        return np.array(self.base.with_values(**overrides).vector(self.solver.model.parameter_names))

    def schedule(self, p: np.ndarray) -> np.ndarray | None:
        """`p` at every sample with the log's own per-sample parameters (a fuel-temperature mission's
        logged T_Fuel, docs/model.md#fit-data), or None where the log has none (the plain run)."""
        varying = self.measurement.varying_parameters
        if not varying:
            return None
        out = np.tile(np.asarray(p, dtype=float), (self.measurement.n_samples, 1))
        for name, values in varying.items():
            out[:, self.solver.model.parameter_names.index(name)] = values
        return out

    def simulate(self, p: np.ndarray, inputs=None):
        """The run of `p` on the log's inputs (or `inputs`) and per-sample parameters."""
        return self.solver.simulate(p, inputs or self.measurement.inputs, self.schedule(p))

    def sensitivities(self, p: np.ndarray, seeds: np.ndarray):
        """The run of `p` and its Jacobian along `seeds` (n_p x k), with the log's per-sample parameters."""
        schedule = self.schedule(p)
        if schedule is None:
            return chained.sensitivities(self.solver, p, self.measurement.inputs, seeds)
        directions = np.ascontiguousarray(np.broadcast_to(seeds, (len(schedule), *seeds.shape)))
        return chained.varying_sensitivities(self.solver, self.measurement.inputs, schedule, directions)

    def model_signals(self, values: Sequence[float]) -> np.ndarray:
        """The fitted signals of the model at `values` (samples x signals of the fit)."""
        trajectory = self.simulate(self.parameter_vector(values))
        return trajectory.signals[np.ix_(self.rows, self.columns)]

    def __call__(self, values: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        self.evaluations += 1
        if not jacobian:
            return (self.weighted(self.model_signals(values) - self.measured) * self.balance).ravel(), None
        p = self.parameter_vector(values)
        seeds = np.zeros((p.size, len(self.names)))
        for c, (i, coordinate, value) in enumerate(zip(self._index, self.coordinates, values, strict=True)):
            seeds[i, c] = coordinate.value_per_theta(float(value))
        result = self.sensitivities(p, seeds)
        model = result.trajectory.signals[np.ix_(self.rows, self.columns)]
        jac = self.weighted(result.jacobian[np.ix_(self.rows, self.columns)]) * self.balance[:, None]
        self.remember(values, model)
        r = self.weighted(model - self.measured) * self.balance
        return r.ravel(), jac.reshape(-1, len(self.names))

    def account_for_speed_errors(self, values: Sequence[float], correlated: bool = False, schedule=None) -> None:
        """Add the noise that the speed sensor's error brings in through the rebuilt input: the
        signals' response to that error, from runs at `values` (or of the parameter `schedule`) with
        the speed moved by the Gauss-Hermite nodes of its distribution (`SPEED_NODES`), in
        quadrature with the sensors' own (docs/model.md#fit-data). Its linear part (the central
        difference of the inner nodes) is, with `correlated`, the error shared by the signals and the
        samples of a noise block (`Weights`); what the response does beyond it (a valve the error
        may open: a kink) is added to each entry's own variance."""
        sigma = self.speed_error_std
        p, inputs = self.parameter_vector(values), self.measurement.inputs
        cells = np.ix_(self.rows, self.columns)
        schedule = self.schedule(p) if schedule is None else schedule
        nominal = self.solver.simulate(p, inputs, schedule).signals
        self.evaluations += 1
        # the sensors' relative noise of the model's signals there (not of the noisy log: a signal that
        # swings faster than its smoothing, a bypass valve opening and shutting, would get wrong weights)
        self.sensor_std = self.measurement.sensor_std(nominal)[cells]
        if not np.any(sigma):
            self.weights = Weights(self.sensor_std)
            return
        # With the drive the speed input is the loop's command, and its error moves the current at once
        # but the rotor (a state) hardly: the error moved with alternating signs from one noise block to
        # the next shows the signals' response to each block's own error (the states average it out),
        # as the one shift of the quasi-static circuit does.
        sign = np.ones(len(sigma))
        drive = "I_Motor" in self.measurement.signal_names
        if drive:
            sign = np.where((self.measurement.speed_group // 2) % 2 == 0, 1.0, -1.0)
        response = {}
        for node, _ in SPEED_NODES:
            if node:
                moved = dataclasses.replace(inputs, speed_rad_s=inputs.speed_rad_s + node * sigma * sign)
                moved_signals = self.solver.simulate(p, moved, schedule).signals[cells]
                response[node] = (moved_signals - nominal[cells]) * sign[self.rows, None]
        self.evaluations += len(response)
        inner = SPEED_NODES[1][0]
        effect = (response[inner] - response[-inner]) / (2 * inner)  # per unit of the error's std
        variance = sum(w * response[node] ** 2 for node, w in SPEED_NODES if node)
        beyond = np.maximum(variance - effect**2, 0.0)
        if drive:
            self.weights = self._drive_weights(p, inputs, schedule, nominal[cells], variance)
        elif correlated:
            _, group = np.unique(self.measurement.speed_group[self.rows], return_inverse=True)
            std = np.sqrt(self.sensor_std**2 + beyond)
            self.weights = Weights(std, effect / std, group)
        else:
            self.weights = Weights(np.sqrt(self.sensor_std**2 + np.maximum(variance, effect**2)))

    def _drive_weights(self, p, inputs, schedule, nominal: np.ndarray, local: np.ndarray) -> Weights:
        """With the drive, the rotor follows the rebuilt command's error averaged over its loop's time
        (a slow error the signals of many samples share; docs/model.md#fit-data): one shared error per
        window of the loop's correlation time, the window's mean of the per-block errors, its effect
        the signals' response to a shift of the command by it; the blocks' own errors (`local`) in
        each entry's variance. The window T = 4 zeta / (omega (1 + 4 zeta^2)) is the one whose
        piecewise-constant error has the rotor's filtered error's variance and low-frequency power
        (the loop's poles omega^2 = k_i k_t / J, 2 zeta omega = k_p k_t / J: 0.47 s)."""
        sigma, group = self.measurement.speed_error_std(), self.measurement.speed_group
        prm = self.base
        omega = math.sqrt(prm["speed_loop_ki"] * prm["motor_torque_constant"] / prm["rotor_inertia"])
        zeta = prm["speed_loop_kp"] * prm["motor_torque_constant"] / (2 * prm["rotor_inertia"] * omega)
        window_s = 4 * zeta / (omega * (1 + 4 * zeta**2))
        # the windows from the motor noise's first sample on (a window across its start would average
        # its error with the exact command's before it)
        start, width = int(np.argmax(sigma > 0)), max(int(round(window_s / inp.SAMPLE_TIME_S)), 1)
        sample = np.arange(len(sigma))
        window = np.where(sample < start, 0, (sample - start) // width + 1)
        per_block = np.zeros(len(sigma))
        np.add.at(per_block, group, sigma**2)  # a block's error variance, counted once
        first = group == np.arange(len(sigma))
        slow_var = np.bincount(window, weights=per_block * first) * 4.0 / np.maximum(np.bincount(window), 1) ** 2
        slow = np.sqrt(slow_var)[window]
        moved = dataclasses.replace(inputs, speed_rad_s=inputs.speed_rad_s + slow)
        self.evaluations += 1
        effect = self.solver.simulate(p, moved, schedule).signals[np.ix_(self.rows, self.columns)] - nominal
        std = np.sqrt(self.sensor_std**2 + local)
        _, ids = np.unique(window[self.rows], return_inverse=True)
        return Weights(std, effect / std, ids)

    def log_normaliser(self) -> float:
        """log of the Gaussian likelihood's normalisation over the fitted samples: -log det(cov) / 2 - n/2 log 2 pi."""
        return self.weights.log_normaliser()

    def remember(self, values: Sequence[float], model: np.ndarray) -> None:
        """Keep the model's fitted signals at `values` (a Jacobian evaluation's) for `residual_rms`."""
        self._seen = [(np.array(values, dtype=float), model), *self._seen[:3]]

    def residual_rms(self, values: Sequence[float]) -> dict[str, float]:
        """RMS of model minus measured per fitted signal, in the signal's unit (at a fit's optimum,
        from its last evaluations there: no run)."""
        values = np.asarray(values, dtype=float)
        seen = next((model for v, model in self._seen if np.array_equal(v, values)), None)
        difference = (self.model_signals(values) if seen is None else seen) - self.measured
        return {n: float(np.sqrt(np.mean(difference[:, j] ** 2))) for j, n in enumerate(self.signals)}


def start_values(names: Sequence[str], start: Mapping[str, float]) -> list[float]:
    """Start of each fitted parameter: `start` (checked against the registry) or its catalogue default."""
    for name in start:
        if name not in names:
            raise ParameterError(f"--start {name}: not one of the fitted parameters ({', '.join(names)})")
    return [lookup(n).check(start[n]) if n in start else lookup(n).default for n in names]


def identify(
    measurement: Measurement,
    solver: Solver,
    names: Sequence[str],
    start: Mapping[str, float] | None = None,
    fixed: Mapping[str, float] | None = None,
    signals: Sequence[str] | None = None,
    window_s: tuple[float, float | None] = (0.0, None),
    priors: Sequence[Prior | None] | None = None,
    max_iterations: int = 30,
    balance: bool = True,
    std: np.ndarray | Weights | None = None,
    correlated: bool = False,
    counted: np.ndarray | None = None,
    chi2_tolerance: float = CHI2_TOLERANCE,
) -> Identification:
    """Fit `names` to `measurement` from `start` (default: the catalogue's nominal values); the other
    parameters at `fixed` or nominal. `std` (samples x fitted signals, or `Weights`) fixes the
    weights, as another fit's, instead of accounting for the speed errors at this fit's own
    first-stage point (`correlated`: as an error shared by the signals, `Weights`); the last stage
    converged where its Gauss-Newton step would gain less than `chi2_tolerance`."""
    names = check_fitted(list(names), solver.model.parameter_names)
    fixed = {k: lookup(k).check(v) for k, v in (fixed or {}).items()}
    clash = sorted(set(fixed) & set(names))
    if clash:
        raise ParameterError(f"{clash[0]} is both fitted and fixed")
    problem = WeightedRun(measurement, solver, names, fixed, signals, window_s, counted)
    begin = start_values(names, start or {})
    first_iterations = 0
    if balance:
        # Stage 1: each signal weighted so that it contributes equally at the start, so that one signal
        # far off (a valve open in the model and shut in the log) does not steer the first steps.
        r0, _ = problem(np.array(begin), False)
        rms = np.sqrt(np.mean(r0.reshape(-1, len(problem.columns)) ** 2, axis=0))
        problem.balance = 1.0 / np.maximum(rms, 1e-300)
        first = levenberg_marquardt(problem, problem.coordinates, begin, priors, max_iterations, cost_tolerance=1e-4)
        begin, first_iterations = list(first.values), first.iterations
        problem.balance = np.ones(len(problem.columns))
    if std is None:
        problem.account_for_speed_errors(begin, correlated)
    else:
        weights = std if isinstance(std, Weights) else Weights(std)
        if weights.std.shape != problem.std.shape:
            raise ParameterError(
                f"std has shape {weights.std.shape}, the fit's samples x signals are {problem.std.shape}"
            )
        problem.weights = weights
    fit = levenberg_marquardt(
        problem, problem.coordinates, begin, priors, max_iterations, chi2_tolerance=chi2_tolerance
    )
    exact = measurement.sensors is None and priors is None
    return identification(problem, fit, first_iterations, scale_by_residuals=exact)


def identification(problem: WeightedRun, fit: FitResult, first_iterations: int = 0, scale_by_residuals: bool = False):
    """The `Identification` of `fit` of `problem`: estimates, standard errors from (J^T J)^-1 (scaled
    by chi^2 / (n - k) with `scale_by_residuals`, for exact data without priors) and correlations."""
    names = problem.names
    covariance = fit.covariance_theta()
    dof = fit.residuals.size - len(names)
    if scale_by_residuals and dof > 0:
        covariance = covariance * fit.chi_squared / dof
    sd_theta = np.sqrt(np.diag(covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(sd_theta, sd_theta)
    std_errors = {
        n: float(c.value_per_theta(v) * s)
        for n, c, v, s in zip(names, problem.coordinates, fit.values, sd_theta, strict=True)
    }
    return Identification(
        names=names,
        estimates={n: float(v) for n, v in zip(names, fit.values, strict=True)},
        std_errors=std_errors,
        correlation=correlation,
        residual_rms=problem.residual_rms(fit.values),
        iterations=first_iterations + fit.iterations,
        evaluations=problem.evaluations + 1,
        converged=fit.converged,
        message=fit.message,
        at_bound=tuple(n for n, b in zip(names, fit.at_bound, strict=True) if b),
        fit=fit,
        log_normaliser=problem.log_normaliser(),
        std=problem.std,
        weights=problem.weights,
    )


def log_evidence(fit: Identification, priors: Sequence[Prior]) -> float:
    """The Laplace evidence of a MAP fit under Gaussian priors on its coordinates (docs/model.md#diagnose):
    log N - (chi^2 + prior rows^2) / 2 - sum log(prior std) - log det(J^T J) / 2."""
    result = fit.fit
    log_det = result.log_det_hessian()
    occam = sum(math.log(p.log_density_std) for p in priors)
    return fit.log_normaliser - 0.5 * result.objective - occam - 0.5 * log_det
