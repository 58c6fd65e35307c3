"""One logged run as the data of a fit: its signals, their noise and the inputs rebuilt from them
(docs/model.md#fit-data).

A fit needs the run's inputs, and files carry no noise sequence (a CSV in the reference layout
carries no seed either). Both inputs are logged, so they are rebuilt from the log, for any run
fuelsim writes (the reference's 30 s, missions, CSV throttles, other durations, other motor ramps):

- the throttle is `Signal_Throttle / fmu_position_per_throttle` with secant slopes;
- the motor speed just after each sample is `RPM_Motor`, and its slope over an interval the slope
  of the speed command (the band-limited noise is held within its 10 ms blocks, docs/model.md#speed-command). The
  command is the catalogue's motor ramp wherever the log follows it (within `RAMP_TOLERANCE_RAD_S`
  on average over `RAMP_WINDOW_S`), else the slope seen within the noise blocks (the noise cancels
  there): exactly the within-block difference of an exact log, a running median of them over
  `SLOPE_HALF_WINDOW` blocks of a noisy one. For the reference's inputs this is the run's own input
  trajectory, exactly.

Where the speed sensor is noisy, the speed is averaged over each 10 ms block (the motor noise is
held over it, and the command moves by its slope), which halves the variance of the measurement
error entering the fit; a block whose two samples differ by more than the sensor explains
(`SPEED_JUMP_Z` standard deviations: the speed itself jumped, an intermittent speed fault) keeps
its samples. Before the motor noise starts the speed is the command itself (a pump standing still,
not one jittering about zero). The rebuilt speed's error is recorded per sample with the samples
that share it (a block's), for the weights (docs/model.md#fit-data).

The weights are the sensor model's standard deviations (with the quantisation's q^2/12). Signals
logged exactly are weighted as if measured by the default sensors, so a fit of exact data is the
same problem with zero noise. A CSV records no sensor model: it is read as measured by the default
sensors unless told otherwise (`sensors`; `EXACT` for an exactly logged one).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from fuelsim.errors import ParameterError, SchemaError
from fuelsim.files import missing_input
from fuelsim.inference import physics_inputs as phys
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import ParameterSet
from fuelsim.model.sensors import SensorModel, default_sensor_model, from_json
from fuelsim.solver.backends import physics_model

EXACT = SensorModel("off", ())  # `sensors` of an exactly logged run (no sensor noise on any signal)
_STD_WINDOW = 41  # samples (0.2 s) over which the signals are smoothed for their relative noise
_FAST_BLOCK = int(round(inp.NOISE_FAST_PERIOD_S / inp.SAMPLE_TIME_S))
RAMP_TOLERANCE_RAD_S, RAMP_WINDOW_S = 3.0, 0.5  # where the log follows the catalogue ramp (module docstring)
SLOPE_HALF_WINDOW = 25  # blocks (0.25 s) each side of the running median of a noisy log's slopes
SPEED_JUMP_Z = 5.0  # a block whose samples differ by more than this many sensor std: the speed jumped
COMMAND_WINDOW_S = 1.0  # a speed command estimated from the log: its running mean over this window
# the parameters that shape the inputs or convert the throttle, taken from the run's record when it has them
INPUT_PARAMETERS = ("motor_ramp_start", "motor_ramp_rate", "motor_speed_max", "noise_start",
                    "fmu_position_per_throttle")  # fmt: skip
MIN_SAMPLES = 3


@dataclass(frozen=True)
class Measurement:
    """A logged run: signals (n_samples, 13 and the physics parts' own) in the model's order and
    units, the inputs rebuilt from them, the sensor model they were measured with (None: exact), and
    where they came from; the rebuilt speed's error (std per sample, rad/s, and the group of samples
    sharing one error); the physics parts of the model it was logged with (docs/model.md#optional-physics)."""

    source: str
    run: int
    signals: np.ndarray
    inputs: inp.InputTrajectory
    sensors: SensorModel | None
    true_parameters: dict[str, float]  # the values stored with the run (empty for CSV)
    speed_error: np.ndarray = field(repr=False, default=None)
    speed_group: np.ndarray = field(repr=False, default=None)
    # the noise-free speed command (rad/s per sample) and whether it is known (the catalogue ramp the
    # log follows, or a recorded mission's) or estimated from the log (a running mean)
    speed_command: np.ndarray = field(repr=False, default=None)
    command_known: bool = False
    physics: tuple[str, ...] = ()
    rebuilt_parameters: dict = field(default_factory=dict)  # parameters the log fixes (a constant T_Fuel's)
    varying_parameters: dict = field(default_factory=dict)  # ... per sample (a temperature mission's T_Fuel)
    # the speed the motor noise is in: RPM_Motor (None), or the drive's command rebuilt
    logged_command: np.ndarray = field(repr=False, default=None)

    @property
    def model(self):
        """The circuit of the log: the reference, or with its physics parts on."""
        return physics_model(self.physics)

    @property
    def signal_names(self) -> tuple[str, ...]:
        return self.model.signal_names

    @property
    def input_signals(self) -> tuple[str, ...]:
        """The logged signals rebuilt into the inputs, never fitted: with the drive RPM_Motor is a
        state's, but the command is rebuilt from it (its residual would say nothing of the command's
        slow error, which it carries: fuelsim.inference.physics_inputs)."""
        inputs = self.model.input_signals
        return ("RPM_Motor", *inputs) if "RPM_Motor" not in inputs else inputs

    @property
    def n_samples(self) -> int:
        return len(self.signals)

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * inp.SAMPLE_TIME_S

    @property
    def time_s(self) -> np.ndarray:
        return inp.time_grid_s(self.n_samples)

    def std(self) -> np.ndarray:
        """Noise standard deviation of every sample (n_samples, 13), in the signals' units.

        The relative part is taken of the signal smoothed over `_STD_WINDOW` samples: a weight from
        the noisy sample itself would favour the samples whose noise happens to be negative and bias
        every estimate (by several standard errors at the default sensors)."""
        model = self.sensors or default_sensor_model(self.signal_names)
        quantum = model.resolution(self.signal_names)
        kernel = np.ones(_STD_WINDOW) / _STD_WINDOW
        padded = np.pad(self.signals, ((_STD_WINDOW // 2, _STD_WINDOW // 2), (0, 0)), mode="edge")
        smooth = np.column_stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(padded.shape[1])])
        std = np.sqrt(model.std(self.signal_names, smooth) ** 2 + quantum**2 / 12.0)
        return phys.exact_floor(self.signal_names, smooth, std)

    def sensor_std(self, signals: np.ndarray) -> np.ndarray:
        """The sensors' noise standard deviation (n_samples, 13) of exact `signals` (a model's run)."""
        model = self.sensors or default_sensor_model(self.signal_names)
        quantum = model.resolution(self.signal_names)
        std = np.sqrt(model.std(self.signal_names, signals) ** 2 + quantum**2 / 12.0)
        return phys.exact_floor(self.signal_names, signals, std)

    def speed_error_std(self) -> np.ndarray:
        """Std of the rebuilt speed's error per sample (rad/s): the speed sensor's, halved in variance
        by the block means; 0 before the motor noise starts (the command is exact) or for an exact log."""
        return self.speed_error

    def dropped_signals(self) -> tuple[str, ...]:
        """Signals logged as exactly 0 at every sample: a dropped sensor (no live sensor does that)."""
        return tuple(n for j, n in enumerate(self.signal_names) if not np.any(self.signals[:, j]))

    def fitted_signals(self, names: Sequence[str] | None = None) -> tuple[str, ...]:
        """The signals a fit compares: `names` checked, or every logged signal that is neither an
        input nor dropped."""
        if names is None:
            skip = set(self.input_signals) | set(self.dropped_signals())
            return tuple(n for n in self.signal_names if n not in skip)
        for name in names:
            if name not in self.signal_names:
                raise ParameterError(f"unknown signal {name!r}; known: {', '.join(self.signal_names)}")
            if name in self.input_signals:
                raise ParameterError(f"signal {name} is an input (rebuilt from the log), not fitted")
            if name in self.dropped_signals():
                raise ParameterError(f"signal {name} is logged as exactly 0 throughout (a dropped sensor); not fitted")
        if not names:
            raise ParameterError("--signals must name at least one signal")
        return tuple(dict.fromkeys(names))

    def samples(self, t_from_s: float = 0.0, t_to_s: float | None = None) -> np.ndarray:
        """Indices of the samples in [t_from_s, t_to_s] (default: to the run's end); ParameterError for
        an empty or reversed window."""
        end = self.duration_s
        t_to_s = end if t_to_s is None else t_to_s
        for name, value in (("--t-from", t_from_s), ("--t-to", t_to_s)):
            if not 0.0 <= value <= end + 1e-9:
                raise ParameterError(f"{name}={value:g} s is out of range [0, {end:g}] s (the run's duration)")
        if t_to_s <= t_from_s:
            raise ParameterError(f"--t-to={t_to_s:g} s must be later than --t-from={t_from_s:g} s")
        t = self.time_s
        return np.flatnonzero((t >= t_from_s - 1e-9) & (t <= t_to_s + 1e-9))


def input_parameters(recorded: Mapping[str, float] | None = None) -> ParameterSet:
    """The parameters the inputs are rebuilt with: the catalogue's, with the run's own values of
    `INPUT_PARAMETERS` where its record has them (a run made with `--set motor_ramp_rate=...`)."""
    recorded = recorded or {}
    return ParameterSet({n: recorded[n] for n in INPUT_PARAMETERS if n in recorded})


def _running_median(values: np.ndarray, half: int) -> np.ndarray:
    """The median of `values` over a window of 2 half + 1 entries around each (edges repeated)."""
    if values.size == 0:
        return values
    return np.median(sliding_window_view(np.pad(values, half, mode="edge"), 2 * half + 1), axis=1)


def _running_sum(values: np.ndarray, half: int) -> np.ndarray:
    """The sum of `values` over a window of 2 half + 1 entries around each (edges repeated)."""
    total = np.concatenate([[0.0], np.cumsum(np.pad(values.astype(float), half, mode="edge"))])
    return total[2 * half + 1 :] - total[: -2 * half - 1]


@dataclass(frozen=True)
class RebuiltSpeed:
    """The speed input rebuilt from a log: values just after each sample, slopes over each interval,
    and the error of the values (std per sample and the group of samples that share it)."""

    values: np.ndarray
    slopes: np.ndarray
    error_std: np.ndarray
    group: np.ndarray
    command: np.ndarray  # the command's estimate: the catalogue ramp where the log follows it, else a running mean
    on_ramp: np.ndarray  # bool per sample: the log follows the catalogue ramp
    logged: np.ndarray | None = None  # the speed as logged, its motor noise in it (the drive's: the command)


def rebuild_speed(speed: np.ndarray, sensor_std: np.ndarray | None, prm: Mapping[str, float]) -> RebuiltSpeed:
    """The speed input from a logged `speed` (rad/s) measured with `sensor_std` per sample (None:
    exactly), the catalogue ramp and the noise's start from `prm` (module docstring)."""
    n, dt = len(speed), inp.SAMPLE_TIME_S
    t = inp.time_grid_s(n)
    ramp = inp.motor_ramp_rad_s(t, prm)
    ramp_slope = np.zeros(n)
    ramp_slope[:-1] = np.diff(ramp) / dt
    noisy = sensor_std is not None and bool(np.any(sensor_std > 0))
    # where the log follows the catalogue ramp, on average over RAMP_WINDOW_S (then widened by it)
    window = max(int(round(RAMP_WINDOW_S / dt)) // 2, 1)
    mean_deviation = _running_sum(speed - ramp, window) / (2 * window + 1)
    off_ramp = _running_sum(np.abs(mean_deviation) > RAMP_TOLERANCE_RAD_S, window) > 0
    on_ramp = ~off_ramp
    noise_on = t >= prm["noise_start"] - 1e-9
    blocks = n // _FAST_BLOCK
    first = np.arange(blocks) * _FAST_BLOCK  # each fast block's first sample (noise held to the next)
    within = (speed[first + 1] - speed[first]) / dt  # the command's slope there, the noise cancelled
    slopes = np.zeros(n)
    if noisy:
        block_slope = _running_median(within, SLOPE_HALF_WINDOW)
        for offset in range(_FAST_BLOCK):
            slopes[first + offset] = block_slope
    else:
        slopes[:-1] = np.diff(speed) / dt  # exact within blocks and where the noise is off
        crossing = np.flatnonzero(noise_on[1:] & (np.arange(n - 1) % _FAST_BLOCK == _FAST_BLOCK - 1))
        crossing = crossing[crossing + 1 < n - 1]
        neighbours = 0.5 * (slopes[crossing - 1] + slopes[crossing + 1]) if crossing.size else []
        slopes[crossing] = neighbours  # the noise jumps there: the command's slope from either side
    slopes[on_ramp] = ramp_slope[on_ramp]
    slopes[-1] = 0.0
    values = speed.astype(float).copy()
    error, group = np.zeros(n), np.arange(n)
    half = int(round(COMMAND_WINDOW_S / dt)) // 2
    command = np.where(on_ramp, ramp, _running_sum(speed, half) / (2 * half + 1))
    if not noisy:
        return RebuiltSpeed(values, slopes, error, group, command, on_ramp)
    # noise off: the command itself (the ramp where the log follows it, else the log's running median)
    median = _running_median(speed, 10)
    values[~noise_on] = np.where(on_ramp, ramp, median)[~noise_on]
    error[~noise_on & off_ramp] = 1.25 * sensor_std[~noise_on & off_ramp] / math.sqrt(21)
    # noise on: block means where the block's two samples agree with the command's slope
    a, b = first, first + 1
    full = noise_on[a] & noise_on[b]
    spread = np.sqrt(sensor_std[a] ** 2 + sensor_std[b] ** 2)
    step = slopes[a] * dt
    agree = full & (np.abs(speed[b] - speed[a] - step) <= SPEED_JUMP_Z * spread)
    mean = 0.5 * (speed[a] + speed[b] - step)
    values[a[agree]], values[b[agree]] = mean[agree], mean[agree] + step[agree]
    # the block mean's error, and where the slope is the running median's, that median's (to first order)
    slope_var = np.where(on_ramp[a], 0.0, (1.2533 * spread / dt) ** 2 / (2 * SLOPE_HALF_WINDOW + 1))
    block_error = np.sqrt(0.25 * spread**2 + 0.25 * dt**2 * slope_var)
    error[a[agree]] = error[b[agree]] = block_error[agree]
    group[b[agree]] = a[agree]
    raw = noise_on.copy()
    raw[a[agree]] = raw[b[agree]] = False
    error[raw] = sensor_std[raw]
    return RebuiltSpeed(values, slopes, error, group, command, on_ramp)


def rebuild_inputs(
    signals: np.ndarray,
    sensors: SensorModel | None = None,
    recorded: Mapping[str, float] | None = None,
    names: tuple[str, ...] = REFERENCE.signal_names,
    command: np.ndarray | None = None,
) -> tuple[inp.InputTrajectory, RebuiltSpeed]:
    """The run's input trajectory from its logged RPM_Motor and Signal_Throttle (module docstring),
    and the rebuilt speed with its error; with the drive (`names` hold I_Motor) the speed input is
    the loop's command, rebuilt from the logged current (fuelsim.inference.physics_inputs), and
    `command` the noise-free one (default: the motor ramp)."""
    prm = input_parameters(recorded)
    j_speed, j_throttle = (REFERENCE.index("output", n) for n in ("RPM_Motor", "Signal_Throttle"))
    speed = signals[:, j_speed].astype(float)
    throttle = signals[:, j_throttle] / prm["fmu_position_per_throttle"]
    if not (np.isfinite(speed).all() and np.isfinite(throttle).all()):
        raise SchemaError("RPM_Motor or Signal_Throttle has non-finite samples: the inputs cannot be rebuilt")
    bad = throttle[(throttle < -1e-9) | (throttle > 1 + 1e-9)]
    if bad.size:
        raise SchemaError(f"Signal_Throttle gives a throttle of {bad[0]:g}, out of range [0, 1]")
    sensor_std = current_std = None
    if sensors is not None:
        std = sensors.std(names, signals)
        quantum = sensors.resolution(names)
        sensor_std = np.sqrt(std[:, j_speed] ** 2 + quantum[j_speed] ** 2 / 12.0)
        if "I_Motor" in names:
            j = names.index("I_Motor")
            current_std = np.sqrt(std[:, j] ** 2 + quantum[j] ** 2 / 12.0)
        if np.any(std[:, j_throttle] > 0) or quantum[j_throttle] > 0:
            throttle = _running_median(throttle, 10)  # a noisy throttle reading: its running median
    throttle = np.clip(throttle, 0.0, 1.0)
    if "I_Motor" in names:
        free = inp.motor_ramp_rad_s(inp.time_grid_s(len(speed)), prm) if command is None else command
        values, slopes, error, group, logged = phys.drive_command(
            signals, names, free, recorded or {}, sensor_std, current_std
        )
        rebuilt = RebuiltSpeed(values, slopes, error, group, free, np.ones(len(speed), dtype=bool))
        speed = logged
    else:
        rebuilt = rebuild_speed(speed, sensor_std, prm)
    throttle_slope = np.zeros(len(throttle))
    throttle_slope[:-1] = np.diff(throttle) / inp.SAMPLE_TIME_S
    trajectory = inp.InputTrajectory(rebuilt.values, rebuilt.slopes, throttle, throttle_slope)
    return trajectory, dataclasses.replace(rebuilt, logged=speed)


def from_signals(
    signals: np.ndarray,
    sensors: SensorModel | None = None,
    source: str = "signals",
    run: int = 0,
    truth=None,
    command: np.ndarray | None = None,
    physics: tuple[str, ...] = (),
) -> Measurement:
    """A measurement of logged `signals` (n_samples, 13 and the `physics` parts' own), measured by
    `sensors` (None or `EXACT`: exact); `command` the run's speed command where it is known (a
    recorded mission's)."""
    signals = np.asarray(signals, dtype=float)
    physics = tuple(physics)
    names = physics_model(physics).signal_names
    n_max = inp.samples_for(inp.MAX_DURATION_S)
    if signals.ndim != 2 or signals.shape[1] != len(names) or not MIN_SAMPLES <= len(signals) <= n_max:
        raise SchemaError(
            f"{source}: run {run} has shape {signals.shape}; identify and diagnose fit runs of "
            f"{MIN_SAMPLES} to {n_max} samples (up to {inp.MAX_DURATION_S:g} s) of the {len(names)} signals"
        )
    bad = np.argwhere(~np.isfinite(signals))
    if bad.size:  # (a least-squares fit of them would end in a LinAlgError)
        i, j = bad[0]
        raise SchemaError(
            f"{source}: run {run} has a non-finite value ({signals[i, j]:g}) in {names[j]} at "
            f"t = {i * inp.SAMPLE_TIME_S:g} s ({len(bad)} such values); identify and diagnose fit finite logs"
        )
    if sensors is not None and not sensors.sensors:
        sensors = None
    inputs, rebuilt = rebuild_inputs(signals, sensors, truth, names, command)
    known = command is not None or bool(rebuilt.on_ramp.all())
    command = rebuilt.command if command is None else np.asarray(command, dtype=float)
    std = None if sensors is None else sensors.std(names, signals)
    fixed, varying = phys.rebuilt_parameters(signals, names, std)
    return Measurement(
        source, run, signals, inputs, sensors, dict(truth or {}), rebuilt.error_std, rebuilt.group, command, known,
        physics, fixed, varying, rebuilt.logged,
    )  # fmt: skip


def recorded_command(mission_json: str | None, seed, recorded: Mapping[str, float], n_samples: int) -> np.ndarray:
    """The speed command of a run of a dataset: its mission's (from the run's seed) or the ramp."""
    from fuelsim.pipeline.runs import Mission

    prm = input_parameters(recorded)
    t = inp.time_grid_s(n_samples)
    if mission_json is None:
        return inp.motor_ramp_rad_s(t, prm)
    _, speed = Mission.from_json(mission_json).profiles(np.uint64(seed), prm)
    return inp.motor_ramp_rad_s(t, prm) if speed is None else speed.sample(t)


def _from_hdf5(path: Path, run: int) -> Measurement:
    from fuelsim.io.reader import Dataset

    with Dataset(path) as ds:
        physics = phys.file_physics(ds.attrs)
        names = physics_model(physics).signal_names
        if tuple(ds.signal_names) != names:
            raise SchemaError(f"{path}: signals {', '.join(ds.signal_names)} are not the circuit's")
        signals = np.array(ds.run_signals(run))
        text = ds.attrs.get("sensor_noise")
        sensors = from_json(text, names) if text else None
        row = ds.params.iloc[ds.run_index(run)]
        truth = {name: float(value) for name, value in row.items()}
        mission, seed = ds.attrs.get("mission"), ds.seeds[ds.run_index(run)]
    command = recorded_command(mission, seed, truth, len(signals))
    return from_signals(signals, sensors, str(path), run, truth, command, physics)


CSV_HEADER = ("t", *REFERENCE.signal_names, "UID1", "UID2")


def _csv_lines(path: Path):
    """The data rows of a reference-layout CSV, (line number, cells); SchemaError for another header."""
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        reader = csv.reader(fh)
        first = next(reader, None)
        if first is None or [c.strip() for c in first] != list(CSV_HEADER):
            raise SchemaError(f"{path}: not the reference CSV layout (header must be {','.join(CSV_HEADER)})")
        yield from enumerate(reader, start=2)


def _starts_run(cells: list[str]) -> bool:
    """A row at t = 0 starts a run (the runs of a CSV are stacked, each from t = 0)."""
    text = cells[0].strip() if cells else ""
    try:
        return float(text) == 0.0
    except ValueError:
        return False


def csv_run_count(path: str | os.PathLike) -> int:
    """How many runs a reference-layout CSV holds (each starts at a row with t = 0)."""
    return sum(_starts_run(row) for _, row in _csv_lines(Path(path)))


def _from_csv(path: Path, run: int, sensors: SensorModel | None) -> Measurement:
    """Run `run` of a CSV in the reference layout: header t, 13 signals, UID1, UID2; the runs stacked,
    each from t = 0 on the 5 ms grid (any duration)."""
    index, rows, first_line = -1, [], 0
    for line, row in _csv_lines(path):
        if _starts_run(row):
            index += 1
            if index > run:
                break
            first_line = line
        if index == run:
            rows.append(row)
    if index < run:
        n_runs = index + 1
        plural = "" if n_runs == 1 else "s"
        raise ParameterError(f"run {run} is out of range: {path} holds {n_runs} complete run{plural}")
    n_values = 1 + len(REFERENCE.signal_names)
    if any(len(row) < n_values for row in rows):
        raise SchemaError(
            f"{path}: run {run} (from line {first_line}) has rows with fewer than {len(CSV_HEADER)} columns"
        )
    try:
        values = np.array([[float(v) for v in row[:n_values]] for row in rows])
    except ValueError as exc:
        raise SchemaError(f"{path}: run {run} has a value that is not a number ({exc})") from None
    grid = inp.time_grid_s(len(values))
    # %.5e keeps 6 digits: past 1000 s the logged time is rounded to 10 ms
    if np.any(np.abs(values[:, 0] - grid) > np.maximum(1e-6, 6e-6 * grid)):
        raise SchemaError(f"{path}: run {run} (from line {first_line}) is not on the {inp.SAMPLE_TIME_S} s grid from 0")
    return from_signals(values[:, 1:], sensors, str(path), run)


def load_measurement(path: str | os.PathLike, run: int, sensors: SensorModel | None = None) -> Measurement:
    """Run `run` of a fuelsim HDF5 dataset or a reference-layout CSV (by its suffix .csv).

    `sensors` overrides the sensor model of the weights (`EXACT`: an exact log); without it an HDF5
    file's own is used, and a CSV, which records none, is read as measured by the default sensors."""
    if problem := missing_input(path):
        raise ParameterError(problem)
    path = Path(path)
    if isinstance(run, bool) or not isinstance(run, int | np.integer) or run < 0:
        raise ParameterError(f"--run must be a run index >= 0, got {run!r}")
    if path.suffix.lower() == ".csv":
        return _from_csv(path, int(run), sensors or default_sensor_model(REFERENCE.signal_names))
    measurement = _from_hdf5(path, int(run))
    if sensors is None:
        return measurement
    m = measurement
    return from_signals(m.signals, sensors, m.source, m.run, m.true_parameters, m.speed_command, m.physics)


def fault_rows(path: str | os.PathLike, runs: Sequence[int]) -> dict[int, tuple[dict, ...]]:
    """Each run's faults as its dataset records them (the /faults table of a v2 file, the preset of
    a v1 file; none for a healthy run or a CSV), by run."""
    out: dict[int, tuple[dict, ...]] = {int(r): () for r in runs}
    if str(path).lower().endswith(".csv"):
        return out
    from fuelsim.io.reader import Dataset

    with Dataset(path) as ds:
        table = ds.faults
    for record in table.to_dict("records"):
        if int(record["run"]) in out:
            out[int(record["run"])] += ({k: v for k, v in record.items() if k != "run"},)
    return out
