"""Sensor faults the log shows by itself: readings of exactly 0 (a dropout) and one value held
(a stuck sensor), recognised from the readings, never fitted (docs/model.md#diagnose-kinds).

A live sensor never logs exactly 0, and a noisy one never logs the same value twice in a row: no
circuit explains either, so they are observations of their own, like the catalogue's dropped
signals. Each stretch of such readings is a dropout or stuck `Term`, abrupt when it runs to the end
of the run and intermittent when it comes back with a period (its onset, period and duty read off
its edges); its samples are left out of every fit of the circuit (all hypotheses are then compared
on the same data), and every hypothesis that does not explain them is `MISMATCH` nats less likely.
Stuck needs a noisy sensor: an exactly logged signal may hold a value in a quiet stretch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fuelsim.faults.kinds import BY_KEY
from fuelsim.inference.activation import DT, pattern_samples
from fuelsim.inference.hypotheses import ABRUPT, INTERMITTENT, PERIOD_RANGE_S, SENSOR_SIGNALS, Term
from fuelsim.inference.measurements import Measurement
from fuelsim.model.circuit import REFERENCE

MISMATCH = 1e4  # nats against a hypothesis per signal whose exact readings it does not explain
MIN_HELD = 10  # a noisy reading held this many samples is stuck


@dataclass(frozen=True)
class Reading:
    """A stretch (or a pattern of stretches) of exact readings of one signal, as a sensor fault."""

    term: Term
    samples: np.ndarray  # bool (n_samples,): the readings it explains
    onset_s: float
    period_s: float | None = None
    duty: float | None = None

    @property
    def signal(self) -> str:
        return self.term.signal

    def values(self) -> dict[str, float]:
        out = {"onset_s": self.onset_s}
        if self.period_s is not None:
            out |= {"period_s": self.period_s, "duty": self.duty}
        return out

    def log_timing(self, duration_s: float) -> float:
        """log prior mass of the timing the readings pin down to one sample (and one step of the
        period and duty): the onset's, and an intermittent pattern's period and duty's."""
        out = math.log(DT / duration_s)
        if self.period_s is not None:
            n_periods = max((duration_s - self.onset_s) / self.period_s, 1.0)
            out += math.log(DT / n_periods / (self.period_s * math.log(PERIOD_RANGE_S[1] / PERIOD_RANGE_S[0])))
            out += math.log(DT / self.period_s)
        return out


def _as_reading(kind_key: str, signal: str, samples: np.ndarray) -> Reading:
    """The abrupt or intermittent term whose pattern is `samples` (True where it explains)."""
    n = len(samples)
    first = int(np.argmax(samples))
    onset = first * DT
    kind = BY_KEY[kind_key]
    if samples[first:].all():
        return Reading(Term(kind, ABRUPT, signal), samples, onset)
    rises = np.flatnonzero(np.diff(samples.astype(int)) == 1) + 1
    rises = np.concatenate([[first], rises[rises > first]])
    falls = np.flatnonzero(np.diff(samples.astype(int)) == -1) + 1
    if len(rises) >= 2:
        period = float(np.median(np.diff(rises))) * DT
        on = [falls[falls > r][0] - r if np.any(falls > r) else n - r for r in rises]
        duty = float(np.clip(np.median(on) * DT / period, 1e-3, 1 - 1e-3))
        pattern = pattern_samples(n, onset, period, duty)
        if pattern.sum() and (pattern == samples).mean() > 0.99:
            return Reading(Term(kind, INTERMITTENT, signal), samples, onset, period, duty)
    return Reading(Term(kind, ABRUPT, signal), samples, onset)


def exact_readings(measurement: Measurement) -> tuple[Reading, ...]:
    """The dropouts and stuck sensors of a run's circuit signals (module docstring)."""
    out = []
    noisy = measurement.sensors.std(measurement.signal_names, measurement.signals) if measurement.sensors else None
    for signal in SENSOR_SIGNALS:
        j = REFERENCE.index("output", signal)
        x = measurement.signals[:, j]
        zeros = x == 0.0
        if zeros.sum() >= 2:
            out.append(_as_reading("sensor.dropout", signal, zeros))
            continue
        if noisy is None or not np.all(noisy[:, j] > 0):
            continue
        values, counts = np.unique(x, return_counts=True)
        if counts.max() >= MIN_HELD:
            out.append(_as_reading("sensor.stuck", signal, x == values[np.argmax(counts)]))
    return tuple(out)
