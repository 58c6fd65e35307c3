"""Measurement noise of the logged signals: an optional sensor model (docs/model.md#measurement-noise).

The reference logs its signals exactly (its only noise is on the motor speed, an input), so a fit
to them is exact to rounding and says nothing about a real test bench. With a sensor model each
logged sample y becomes round((y + std * n) / quantum) * quantum, with std = absolute + relative
|y| in the signal's own unit and n a standard normal. The normals come from a generator of their
own, seeded from the run seed and `SENSOR_STREAM`, so the runs' parameter draws and motor noise are
unchanged and a dataset without sensor noise is the same bytes as before. Off by default.

A sensor model is data: the built-in `default` (plausible accuracies of test-bench sensors), or a
TOML file with one table per signal,

    [p_Pump]
    std = 2000.0        # absolute standard deviation, in the signal's unit (Pa)
    relative = 0.001    # plus this fraction of |y|
    quantum = 0.0       # resolution (0: none)

    [p_Pump.dynamics]   # optional (docs/model.md#sensor-dynamics): applied lag -> delay -> hold, before the noise
    time_constant_s = 0.02   # first-order lag
    delay_samples = 2        # transport delay, whole 5 ms samples
    update_period_s = 0.02   # sample and hold: a new reading every 20 ms (a multiple of 5 ms)

Signals not listed are exact. The model is stored in each dataset as JSON (`sensor_noise`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fuelsim.checks import parse_toml
from fuelsim.errors import ParameterError
from fuelsim.files import read_limited
from fuelsim.model import sensor_dynamics as dyn

SENSOR_STREAM = 0x5E4_5012  # the extra entropy word of the sensor generator (any fixed value)
_KEYS = ("std", "relative", "quantum")
_DYNAMICS_KEYS = ("time_constant_s", "delay_samples", "update_period_s")
# The largest dynamics a sensor file may declare: slower than this is no longer a sensor of a 30 s run.
MAX_TIME_CONSTANT_S = 10.0
MAX_DELAY_SAMPLES = 2000
MAX_UPDATE_PERIOD_S = 10.0


@dataclass(frozen=True)
class SensorDynamics:
    """A sensor's response (docs/model.md#sensor-dynamics): lag time constant [s], transport delay [samples] and
    update period [s] (0: a reading every sample)."""

    time_constant_s: float = 0.0
    delay_samples: int = 0
    update_period_s: float = 0.0

    def apply(self, x: np.ndarray) -> np.ndarray:
        """lag -> delay -> hold of one signal's samples (first axis)."""
        y = dyn.lag(x, self.time_constant_s) if self.time_constant_s > 0 else np.asarray(x, dtype=float)
        if self.delay_samples:
            y = y[dyn.delay_rows(len(y), self.delay_samples)]
        return y[self.hold_rows(len(y))] if self.update_period_s > 0 else y

    def hold_rows(self, n_samples: int) -> np.ndarray:
        return dyn.hold_rows(n_samples, dyn.samples_of_period("update_period_s", self.update_period_s))

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in _DYNAMICS_KEYS}


_MAX_FILE_BYTES = 1 << 20


@dataclass(frozen=True)
class SensorAccuracy:
    """One signal's sensor: absolute std (signal unit), relative std (of |y|) and resolution."""

    signal: str
    std: float = 0.0
    relative: float = 0.0
    quantum: float = 0.0
    dynamics: SensorDynamics | None = None  # None: an ideal response (the reference's)


@dataclass(frozen=True)
class SensorModel:
    """The sensors of some signals, in signal order; `name` says where it came from."""

    name: str
    sensors: tuple[SensorAccuracy, ...]

    def std(self, signal_names: Sequence[str], signals: np.ndarray) -> np.ndarray:
        """The noise standard deviation of every sample (n_samples, n_signals); 0 for exact signals."""
        std = np.zeros_like(signals, dtype=float)
        for sensor in self.sensors:
            j = signal_names.index(sensor.signal)
            std[:, j] = sensor.std + sensor.relative * np.abs(signals[:, j])
        return std

    def resolution(self, signal_names: Sequence[str]) -> np.ndarray:
        """Each signal's quantum (0 where exact or not quantised)."""
        out = np.zeros(len(signal_names))
        for sensor in self.sensors:
            out[signal_names.index(sensor.signal)] = sensor.quantum
        return out

    def respond(self, signal_names: Sequence[str], signals: np.ndarray) -> np.ndarray:
        """The signals as the sensors' dynamics pass them (lag -> delay -> hold); a copy. Signals of
        the same dynamics pass together (column by column the same arithmetic)."""
        out = np.array(signals, dtype=float, copy=True)
        for dynamics, columns in self._dynamics_groups(signal_names).items():
            out[:, columns] = dynamics.apply(out[:, columns])
        return out

    def _dynamics_groups(self, signal_names: Sequence[str]) -> dict[SensorDynamics, list[int]]:
        groups: dict[SensorDynamics, list[int]] = {}
        for sensor in self.sensors:
            if sensor.dynamics is not None:
                groups.setdefault(sensor.dynamics, []).append(signal_names.index(sensor.signal))
        return groups

    @property
    def has_dynamics(self) -> bool:
        return any(s.dynamics is not None for s in self.sensors)

    def measure(self, signal_names: Sequence[str], signals: np.ndarray, run_seed: int) -> np.ndarray:
        """The logged samples of one run: the sensors' dynamics, noise from the run's sensor
        generator (held with the reading where a sensor updates slower than the log), then
        quantisation."""
        if self.has_dynamics:
            signals = self.respond(signal_names, signals)
        if not any(s.std or s.relative for s in self.sensors):  # no noise (a response, a resolution): no draws
            return self._quantised(signal_names, signals if self.has_dynamics else np.array(signals, dtype=float))
        rng = np.random.default_rng([int(run_seed), SENSOR_STREAM])
        normals = rng.standard_normal(signals.shape)
        if self.has_dynamics:
            for dynamics, columns in self._dynamics_groups(signal_names).items():
                if dynamics.update_period_s > 0:
                    normals[:, columns] = normals[dynamics.hold_rows(len(signals))][:, columns]
        return self._quantised(signal_names, signals + self.std(signal_names, signals) * normals)

    def _quantised(self, signal_names: Sequence[str], noisy: np.ndarray) -> np.ndarray:
        for j, quantum in enumerate(self.resolution(signal_names)):
            if quantum > 0:
                noisy[:, j] = np.round(noisy[:, j] / quantum) * quantum
        return noisy

    def to_json(self) -> str:
        """The model as stored in a dataset's `sensor_noise` attribute."""
        table = {
            s.signal: {k: getattr(s, k) for k in _KEYS} | ({"dynamics": s.dynamics.to_dict()} if s.dynamics else {})
            for s in self.sensors
        }
        return json.dumps({"name": self.name, "sensors": table}, sort_keys=True)


def from_table(name: str, table: Mapping, signal_names: Sequence[str], where: str) -> SensorModel:
    """A sensor model from {signal: {std, relative, quantum}}; ParameterError naming what is wrong."""
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where}: expected one table per signal, got {type(table).__name__}")
    sensors = []
    for signal, entry in table.items():
        if signal not in signal_names:
            raise ParameterError(f"{where}: unknown signal {signal!r}; known: {', '.join(signal_names)}")
        if not isinstance(entry, Mapping):
            raise ParameterError(f"{where}: [{signal}] must be a table of {', '.join(_KEYS)}")
        allowed = (*_KEYS, "dynamics")
        unknown = sorted(set(entry) - set(allowed))
        if unknown:
            raise ParameterError(f"{where}: [{signal}] has unknown key {unknown[0]!r}; allowed: {', '.join(allowed)}")
        values = {key: _non_negative(where, f"[{signal}] {key}", entry.get(key, 0.0)) for key in _KEYS}
        if values["relative"] > 1:
            raise ParameterError(f"{where}: [{signal}] relative = {values['relative']!r} is out of range [0, 1]")
        dynamics = _dynamics(where, signal, entry["dynamics"]) if "dynamics" in entry else None
        sensors.append(SensorAccuracy(signal, **values, dynamics=dynamics))
    order = {n: i for i, n in enumerate(signal_names)}
    return SensorModel(name, tuple(sorted(sensors, key=lambda s: order[s.signal])))


def _non_negative(where: str, what: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ParameterError(f"{where}: {what} = {value!r} must be a finite number >= 0")
    return float(value)


def _dynamics(where: str, signal: str, table) -> SensorDynamics:
    """A [SIGNAL.dynamics] table, checked: known keys, ranges, a whole delay and a 5 ms update grid."""
    what = f"[{signal}.dynamics]"
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where}: {what} must be a table of {', '.join(_DYNAMICS_KEYS)}")
    unknown = sorted(set(table) - set(_DYNAMICS_KEYS))
    if unknown:
        raise ParameterError(f"{where}: {what} has unknown key {unknown[0]!r}; allowed: {', '.join(_DYNAMICS_KEYS)}")
    tau = _non_negative(where, f"{what} time_constant_s", table.get("time_constant_s", 0.0))
    delay = _non_negative(where, f"{what} delay_samples", table.get("delay_samples", 0))
    period = _non_negative(where, f"{what} update_period_s", table.get("update_period_s", 0.0))
    for name, value, top, unit in (
        ("time_constant_s", tau, MAX_TIME_CONSTANT_S, " s"),
        ("delay_samples", delay, MAX_DELAY_SAMPLES, " samples"),
        ("update_period_s", period, MAX_UPDATE_PERIOD_S, " s"),
    ):
        if value > top:
            raise ParameterError(f"{where}: {what} {name} = {value:g} is out of range [0, {top:g}]{unit}")
    if delay != int(delay):
        raise ParameterError(f"{where}: {what} delay_samples = {delay:g} must be a whole number of samples")
    try:
        dyn.samples_of_period("update_period_s", period)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {what} {exc}") from None
    return SensorDynamics(tau, int(delay), period)


def from_json(text: str, signal_names: Sequence[str]) -> SensorModel:
    """The model stored in a dataset (`to_json`); ParameterError if it is not one."""
    try:
        data = json.loads(text)
        name, table = data["name"], data["sensors"]
    except (ValueError, KeyError, TypeError, RecursionError):
        raise ParameterError(f"sensor_noise attribute is not a sensor model: {text[:80]!r}") from None
    return from_table(str(name), table, signal_names, "sensor_noise attribute")


# Plausible accuracies of test-bench sensors (1 sigma), in SI units: pressure transducers about
# 0.1 % of reading plus 0.02 bar; turbine flowmeters 0.5 % of reading; the small PRV and bypass flows
# 1 % plus 1e-9 m^3/s; the motor-speed encoder 0.5 rad/s with 0.1 rad/s resolution; the throttle
# command exact. (Orders of magnitude of datasheet values; docs/model.md#measurement-noise.)
_DEFAULT = {
    **{p: {"std": 2000.0, "relative": 0.001} for p in ("p_Pump", "p_FMU", "p_Shut")},
    "p_Combustion": {"std": 1000.0, "relative": 0.001},
    **{q: {"std": 1e-9, "relative": 0.01} for q in ("Flow_PRV", "Flow_Bypass")},
    **{
        q: {"std": 1e-6, "relative": 0.005}
        for q in ("Flow_Pump", "Flow_Engine1", "Flow_Engine2", "Flow_Engine3", "Flow_Engine4")
    },  # fmt: skip
    "RPM_Motor": {"std": 0.5, "quantum": 0.1},
}


def default_sensor_model(signal_names: Sequence[str]) -> SensorModel:
    return from_table("default", _DEFAULT, signal_names, "default sensor model")


def load_sensor_model(spec: str | os.PathLike, signal_names: Sequence[str]) -> SensorModel | None:
    """`--sensor-noise`: "off" (None), "default", or a TOML file of sensors (parsed, never evaluated)."""
    text = os.fspath(spec)
    if text == "off":
        return None
    if text == "default":
        return default_sensor_model(signal_names)
    path = Path(text)
    if not os.path.exists(path):
        raise ParameterError(f"--sensor-noise {text!r}: not 'default', 'off' or an existing TOML file")
    try:
        raw = read_limited(path, _MAX_FILE_BYTES)
    except ValueError as exc:
        raise ParameterError(f"--sensor-noise {text!r}: {exc} (a sensor file has a few hundred bytes)") from None
    try:
        decoded = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"--sensor-noise {text!r}: not valid TOML ({exc})") from None
    table = parse_toml(decoded, f"--sensor-noise {text!r}")
    return from_table(path.name, table, signal_names, f"--sensor-noise {path.name}")
