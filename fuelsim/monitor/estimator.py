"""Online health estimation: `Monitor.update(sample) -> events` (docs/model.md#online-monitoring).

Three stages share one compiled evaluation of the circuit per sample (`fuelsim.monitor.model`):

1. **Tracking.** The per-run nuisances (the drawn pump_eta_vol, injector_area, chamber_pressure,
   in log coordinates under their draw distributions as Gaussian priors, as `diagnose` has them)
   are estimated by an extended Kalman filter: recursive Gauss-Newton on each new sample, linearised
   at the current estimate, its covariance the arrival cost of everything seen before. The
   innovation covariance is the sensors' (relative parts at the predicted signal, the quantum's
   q^2/12) plus the rebuilt speed's error carried through dY/du, plus the estimate's own.
2. **Detection.** For every circuit fault kind (each changes one model parameter by a magnitude, as
   `fuelsim faults --kinds` lists them) a generalised likelihood ratio of a step of its magnitude
   at any onset within the last `window_s` (`MIN_SUPPORT` samples since it at least), on the
   innovations whitened by their covariance:
   GLR_j(tau) = (sum_{k>=tau} s_jk' S^-1 nu_k)^2 / sum_{k>=tau} s_jk' S^-1 s_jk, with s_jk the kind's
   signature dY/dm at sample k. A fault is detected when the largest exceeds `threshold`; the
   tracking learns until then. A nuisance far outside its prior (a pump leaking from the start) is detected
   too, at onset 0; a circuit signal that reads exactly 0 while the model expects it clearly
   non-zero is a dropped sensor.
3. **Isolation.** From the detection on, a bank of hypotheses (healthy and every kind) runs from the
   detected onset (the buffered samples replayed; `fuelsim.monitor.bank`): each an extended Kalman
   filter of its own nuisances and its kind's magnitude, from the tracker's pre-onset estimate and
   covariance, scored by its innovations' exact log-likelihood. The posterior is the softmax of the
   evidence integrated since the onset (equal prior odds); the kind is isolated when its posterior
   reaches `isolate_probability`, the fault cleared when the healthy hypothesis does, and the
   run's summary names the kind of the largest posterior at its end.

Events are dicts: {"t", "run", "event": "detected" | "isolated" | "cleared", "kind", "onset_s",
"probability", "estimates": {NAME: {"value", "std"}}}; `summary()` gives a run's summary.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.inputs import SAMPLE_TIME_S
from fuelsim.model.parameters import ParameterSet
from fuelsim.model.randomisation import REFERENCE_DRAWS
from fuelsim.model.sensors import SensorModel, default_sensor_model
from fuelsim.monitor.bank import Bank, Buffered
from fuelsim.monitor.hypotheses import GlrWindow, Hypotheses, circuit_kinds, clipped
from fuelsim.monitor.model import OnlineModel

INPUT_SIGNALS = ("RPM_Motor", "Signal_Throttle")
NUISANCE_KINDS = {"pump_eta_vol": "pump.leakage", "injector_area": "injector.clogging"}  # a nuisance's fault
HEALTHY = "healthy"
MIN_SPEED_RAD_S = 50.0  # below it the pump shows nothing of its health (and a noisy speed may read < 0)
WARMUP_S = 2.0  # of running pump: the nuisances learnt from their priors before anything is detected
PRESET_PROBABILITY = 0.999  # a healthy run's efficiency reads as pump_leakage's beyond 3.75 of its std (1e-4)
FIT_SAMPLES = 20  # samples after the onset the bank's magnitudes are first fitted to (0.1 s)
DRIFT_S, DRIFT_SIGMAS = 5.0, 0.25  # a nuisance's estimate moving this far (prior stds) in this time
MIN_SUPPORT = 3  # samples from an onset on before its GLR counts: one sample's outlier is no fault
ONSET_TOLERANCE = 1.0  # GLR (twice the log-likelihood ratio) an onset may fall short of the best's


def _log_normal_pdf(x: float, mean: float, std: float) -> float:
    return -0.5 * ((x - mean) / std) ** 2 - math.log(std)


class Monitor:
    """The online estimator of one stream of samples (module docstring). `update(sample)` takes a
    sample record of `fuelsim stream` (or a dict with "t", "run" and the signals by name) and
    returns the events it causes; a new run (another "run" value, or `start_run`) starts afresh."""

    def __init__(
        self,
        sensors: SensorModel | None = None,
        threshold: float = 60.0,
        window_s: float = 2.0,
        isolate_probability: float = 0.9,
        nuisance_sigmas: float = 6.0,
        drift: float = 0.02,
        settled_drift: float = 0.005,
        tempering: float = 1.0,
        magnitude_drift: float = 1e-3,
        compile: bool = True,
    ):
        if not threshold > 0:
            raise ParameterError(f"threshold {threshold!r} must be > 0")
        if not 0.02 <= window_s <= 60:
            raise ParameterError(f"window {window_s!r} s is out of range [0.02, 60] s")
        if not 0.5 < isolate_probability < 1:
            raise ParameterError(f"isolate probability {isolate_probability!r} is out of range (0.5, 1)")
        self.model = OnlineModel(compile)
        self.sensors = sensors or default_sensor_model(REFERENCE.signal_names)
        self.threshold, self.isolate_probability, self.nuisance_sigmas = threshold, isolate_probability, nuisance_sigmas
        self.window = max(2, int(round(window_s / SAMPLE_TIME_S)))
        self._warmup = int(round(WARMUP_S / SAMPLE_TIME_S))
        names = REFERENCE.signal_names
        self.fitted = np.array([names.index(n) for n in names if n not in INPUT_SIGNALS])
        self.speed_index, self.throttle_index = names.index("RPM_Motor"), names.index("Signal_Throttle")
        self.hypotheses = Hypotheses(circuit_kinds())
        self.kind_names = (HEALTHY, *(k.key for k in self.hypotheses.kinds))
        self.nuisances = tuple(d.parameter for d in REFERENCE_DRAWS)
        self.prior_mean = np.array([math.log(d.centre * d.to_si) for d in REFERENCE_DRAWS])
        self.prior_std = np.array([d.spread if d.relative else d.spread / d.centre for d in REFERENCE_DRAWS])
        self._drift = np.diag((drift * self.prior_std) ** 2)
        self._settled_drift = np.diag((settled_drift * self.prior_std) ** 2)
        self.tempering = tempering
        self._bank_drift = np.zeros_like(self._drift)
        self._magnitude_drift = magnitude_drift**2
        self._preset_draws: dict[str, list[tuple[float, float]]] = {}
        for fault in FAULTS:
            for draw in fault.draws:
                self._preset_draws.setdefault(draw.parameter, []).append((draw.centre * draw.to_si,
                                                                          draw.spread * draw.to_si))  # fmt: skip
        self._nuisance_index = [REFERENCE.parameter_names.index(n) for n in self.nuisances]
        self._defaults = np.array(ParameterSet().model_vector())
        self._throttle_gain = ParameterSet()["fmu_position_per_throttle"]
        std = self.sensors.std(names, np.zeros((1, len(names))))[0]
        self._std_abs = std
        self._std_rel = self.sensors.std(names, np.ones((1, len(names))))[0] - std
        self._quantum_var = self.sensors.resolution(names) ** 2 / 12
        self._speed_std = float(math.hypot(std[self.speed_index], self.sensors.resolution(names)[self.speed_index]
                                           / math.sqrt(12)))  # fmt: skip
        self.run = None
        self.timings: list[float] = []  # s per update, wall clock
        self.cpu_timings: list[float] = []  # s per update, this thread's CPU time (without waits for a core)

    # --- per run -------------------------------------------------------------------------------
    def start_run(self, run) -> None:
        """Forget the last run: nuisances back to their priors, no fault."""
        self.run = run
        self.theta = self.prior_mean.copy()
        self.P = np.diag(self.prior_std**2)
        self.x = None
        self.z = np.zeros(self.model.nz)
        self.history: deque[Buffered] = deque(maxlen=self.window)
        self.glr_terms = GlrWindow(self.window, len(self.hypotheses.kinds))
        self.state = "tracking"
        self.detected_t = self.onset_s = None
        self.isolated: str | None = None
        self.bank = None
        self.dropped: set[int] = set()
        self._zeros = np.zeros(len(REFERENCE.signal_names), dtype=int)
        self.events: list[dict] = []
        self.last_t = None
        self.n_samples = 0
        self.running = 0  # samples of running pump so far
        self._past: deque[np.ndarray] = deque(maxlen=int(round(DRIFT_S / SAMPLE_TIME_S)))  # the settled estimates

    def healthy_parameters(self, theta: np.ndarray | None = None) -> np.ndarray:
        """The model parameter vector at the nuisances' estimate (or at log values `theta`)."""
        p = self._defaults.copy()
        p[self._nuisance_index] = np.exp(self.theta if theta is None else theta)
        return p

    # --- the sample ----------------------------------------------------------------------------
    @staticmethod
    def _signals(sample: Mapping) -> tuple[object, float, np.ndarray]:
        values = sample.get("signals", sample)
        try:
            y = np.array([float(values[n]) for n in REFERENCE.signal_names])
            t = float(sample["t"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"not a sample: needs t and the 13 signals by name ({exc})") from None
        if not (np.isfinite(y).all() and math.isfinite(t)):
            raise ParameterError(f"sample at t = {t}: a signal is not finite")
        return sample.get("run", 0), t, y

    def _covariance(self, y_model: np.ndarray, dy_du: np.ndarray, rows: np.ndarray) -> np.ndarray:
        level = np.abs(y_model[rows])
        std = self._std_abs[rows] + self._std_rel[rows] * level
        variance = std**2 + self._quantum_var[rows] + (1e-9 * level) ** 2 + 1e-300
        g = dy_du[rows, 0] * self._speed_std
        return np.diag(variance) + np.outer(g, g)

    def update(self, sample: Mapping) -> list[dict]:
        """The events that `sample` causes (a list, usually empty)."""
        import time

        started, cpu = time.perf_counter(), time.thread_time()
        run, t, y = self._signals(sample)
        if self.run is None or run != self.run:
            self.start_run(run)
        elif self.last_t is not None and t <= self.last_t:
            raise ParameterError(f"run {run}: sample at t = {t} s is not after the last one ({self.last_t} s)")
        self.last_t = t
        self.n_samples += 1
        events = self._step(t, y)
        self.events.extend(events)
        self.timings.append(time.perf_counter() - started)
        self.cpu_timings.append(time.thread_time() - cpu)
        return events

    def _step(self, t: float, y: np.ndarray) -> list[dict]:
        events: list[dict] = []
        u = np.array([y[self.speed_index], min(1.0, max(0.0, y[self.throttle_index] / self._throttle_gain))])
        p = self.healthy_parameters()
        if self.x is None:
            self.x = self.model.initial_state(p)
        seeds = np.zeros((self.model.n_p, len(self.nuisances) + len(self.hypotheses.kinds)))
        for c, i in enumerate(self._nuisance_index):
            seeds[i, c] = p[i]  # d / d ln(nuisance)
        _, kind_directions = self.hypotheses.parameters(p, np.zeros(len(self.hypotheses.kinds)))
        seeds[:, len(self.nuisances) :] = kind_directions.T
        if u[0] < MIN_SPEED_RAD_S:  # standing still or starting: the network only, for the next guess
            u[0] = max(u[0], 0.0)
            z, f, _, _, _, _ = self.model.point(self.x, self.z, u, p, seeds[:, :1])
            self.z, self.x = z, self.x + SAMPLE_TIME_S * f
            return events
        z, f, y_model, dy, dy_du, _ = self.model.point(self.x, self.z, u, p, seeds)
        self.z = z
        self.running += 1
        events += self._dropouts(t, y, y_model)
        rows = np.array([r for r in self.fitted if r not in self.dropped])
        R = self._covariance(y_model, dy_du, rows)
        J = dy[rows, : len(self.nuisances)]
        S = R + J @ self.P @ J.T
        nu = clipped((y - y_model)[rows], np.diag(S))
        S_inv = np.linalg.inv(S)
        R_bank = self._covariance(y, dy_du, rows)  # the relative noise at the logged level: see Buffered
        self.history.append(Buffered(t, self.x.copy(), u, y.copy(), np.linalg.inv(R_bank), np.diag(R_bank).copy()))
        if self.running < self._warmup:
            self._learn(J, S_inv, nu)
        elif self.state == "tracking":
            signatures = dy[rows, len(self.nuisances) :]  # (rows, kinds)
            weighted = S_inv @ signatures
            self.glr_terms.append(weighted.T @ nu, np.einsum("rk,rk->k", signatures, weighted))
            glr, onset_index, kind = self._glr()
            if glr < self.threshold:  # learn until a fault is detected
                self._learn(J, S_inv, nu)
            if glr > self.threshold:
                onset = self.history[onset_index].t
                events.append(self._detect(t, onset, self.kind_names[1 + kind], glr))
            elif (found := self._nuisance_fault()) is not None:
                self.state, self.detected_t, self.onset_s, self.isolated = "isolated", t, 0.0, found[0]
                events.append(self._event(t, "detected", found[0], 0.0, found[1]))
                events.append(self._event(t, "isolated", found[0], 0.0, found[1]))
            elif self._out_of_prior():
                events.append(self._detect(t, 0.0, None, math.inf, from_start=True))
            elif (before := self._moved()) is not None:  # a slow fault, learnt into the nuisances
                self.theta = before
                events.append(self._detect(t, self.history[0].t, None, math.inf))
        elif self.bank is not None:
            events += self._bank_step(self.history[-1], t)
        self.x = self.x + SAMPLE_TIME_S * f
        return events

    def _learn(self, J: np.ndarray, S_inv: np.ndarray, nu: np.ndarray) -> None:
        """The nuisances' Kalman update, then their random walk (`drift`: they are constants, but a
        linearisation's early errors must not stay in the estimate for good)."""
        gain = self.P @ J.T @ S_inv
        self.theta = self.theta + gain @ nu
        self.P = self.P - gain @ J @ self.P + (self._drift if self.running < self._warmup else self._settled_drift)

    def _glr(self) -> tuple[float, int, int]:
        """The largest GLR over onsets in the window with `MIN_SUPPORT` samples since them, and kinds:
        (value, onset's index in the window, kind). A valve at its cracking point can throw one
        sample along a kind's signature far past the threshold even clipped; a fault moves them all."""
        a, b = self.glr_terms.values()
        if len(a) < MIN_SUPPORT:
            return 0.0, len(self.history) - 1, 0
        suffix_a, suffix_b = np.cumsum(a[::-1], axis=0)[::-1], np.cumsum(b[::-1], axis=0)[::-1]
        glr = suffix_a[: len(a) - MIN_SUPPORT + 1] ** 2 / np.maximum(suffix_b[: len(a) - MIN_SUPPORT + 1], 1e-300)
        where = np.unravel_index(int(np.argmax(glr)), glr.shape)
        # the latest onset as likely: samples where the kind's signature is nil (a set pressure's drift
        # while its valve is shut) add nothing, and the earliest onset of a flat run is the window's start
        onset = int(np.flatnonzero(glr[:, where[1]] >= glr[where] - ONSET_TOLERANCE)[-1])
        offset = len(self.history) - len(self.glr_terms)
        return float(glr[where]), onset + offset, int(where[1])

    def _nuisance_fault(self) -> tuple[str, float] | None:
        """A fault that acts from the start through a nuisance, as (kind, probability): a catalogue
        preset that redraws the nuisance (pump_leakage: eta_vol around 0.80) more likely than the
        healthy draw with posterior `PRESET_PROBABILITY` (equal prior odds), given the estimate and
        its std."""
        std = np.sqrt(np.diag(self.P))
        if self.running < 2 * self._warmup:
            return None
        for i, name in enumerate(self.nuisances):
            kind = NUISANCE_KINDS.get(name)
            if kind is None or std[i] > 0.2 * self.prior_std[i]:
                continue
            value = math.exp(self.theta[i])
            for centre, spread in self._preset_draws.get(name, ()):
                healthy = REFERENCE_DRAWS[i]
                log_odds = _log_normal_pdf(value, centre, math.hypot(spread, value * std[i])) - _log_normal_pdf(
                    value, healthy.centre * healthy.to_si, math.hypot(healthy.spread * healthy.to_si, value * std[i])
                )
                probability = 1.0 / (1.0 + math.exp(-min(max(log_odds, -700.0), 700.0)))
                if probability >= PRESET_PROBABILITY:
                    return kind, probability
        return None

    def _moved(self) -> np.ndarray | None:
        """The nuisances' estimate `DRIFT_S` ago if a well determined one has moved more than
        `DRIFT_SIGMAS` of its prior since (a healthy mission's move at most about 0.08 in 5 s; a slow
        fault along a nuisance, which the tracker learns as it grows, moves it 0.3 to 1.3)."""
        if self.running < 2 * self._warmup:
            return None
        self._past.append(self.theta.copy())
        if len(self._past) < self._past.maxlen:
            return None
        moved = np.abs(self.theta - self._past[0]) / self.prior_std
        determined = np.sqrt(np.diag(self.P)) < 0.2 * self.prior_std
        return self._past[0].copy() if bool(np.any((moved > DRIFT_SIGMAS) & determined)) else None

    def _out_of_prior(self) -> bool:
        """A nuisance estimate more than `nuisance_sigmas` of its prior away from it, well determined:
        a fault acting from the start, which the nuisances absorbed while they were learnt."""
        if self.running < 2 * self._warmup:
            return False
        z = np.abs(self.theta - self.prior_mean) / self.prior_std
        return bool(np.any((z > self.nuisance_sigmas) & (np.sqrt(np.diag(self.P)) < 0.2 * self.prior_std)))

    def _dropouts(self, t: float, y: np.ndarray, y_model: np.ndarray) -> list[dict]:
        """A circuit signal logged as exactly 0 for 20 samples while the model expects it far from 0."""
        events = []
        names = REFERENCE.signal_names
        std = self._std_abs + self._std_rel * np.abs(y_model)
        zero = (y == 0.0) & (np.abs(y_model) > 10 * np.maximum(std, 1e-300))
        self._zeros = np.where(zero, self._zeros + 1, 0)
        for j in self.fitted:
            if self._zeros[j] >= 20 and j not in self.dropped and len(self.dropped) < len(self.fitted) - 1:
                self.dropped.add(int(j))
                kind = f"sensor.dropout@{names[j]}"
                onset = t - (self._zeros[j] - 1) * SAMPLE_TIME_S
                events.append(self._event(t, "detected", kind, onset, 1.0))
                events.append(self._event(t, "isolated", kind, onset, 1.0))
                self.isolated = kind
        return events

    # --- detection and the bank ----------------------------------------------------------------
    def _estimates(self) -> dict:
        std = np.sqrt(np.diag(self.P))
        out = {name: {"value": float(math.exp(th)), "std": float(math.exp(th) * s)}
               for name, th, s in zip(self.nuisances, self.theta, std, strict=True)}  # fmt: skip
        if self.bank is not None and self.isolated in self.kind_names[1:]:
            j = self.kind_names.index(self.isolated) - 1
            coordinate = self.hypotheses.coordinates[j]
            phi, var = self.bank.magnitude(j)
            value = float(coordinate.magnitude(phi))
            out[f"{self.isolated}.magnitude"] = {
                "value": value,
                "std": float(abs(coordinate.slope(phi)) * math.sqrt(var)),
            }
        return out

    def _event(self, t: float, what: str, kind: str, onset: float | None, probability: float) -> dict:
        return {"t": t, "run": self.run, "event": what, "kind": kind, "onset_s": onset,
                "probability": float(probability), "estimates": self._estimates()}  # fmt: skip

    def _detect(self, t: float, onset: float, kind: str | None, glr: float, from_start: bool = False) -> dict:
        """A fault from `onset`: the bank is fitted once `FIT_SAMPLES` samples since it are in
        (`_fit_bank`). The detection's probability is the GLRs' softmax at that onset over the
        kinds; `from_start`: a fault acting from t = 0, the bank on the nuisances' prior centres and
        the whole buffer, fitted at once."""
        self.state, self.detected_t, self.onset_s = "isolating", t, onset
        n = len(self.hypotheses.kinds)
        a, b = self.glr_terms.values()
        start = max(0, len(a) - (len(self.history) - self._history_index(onset)))
        sum_a, sum_b = a[start:].sum(axis=0), np.maximum(b[start:].sum(axis=0), 1e-300)
        self.bank = Bank(self.model, self.hypotheses, self._defaults, self._nuisance_index,
                         self.prior_mean if from_start else self.theta,
                         np.diag(self.prior_std**2) if from_start else self.P,
                         np.zeros(n) if from_start else self.hypotheses.clip(np.nan_to_num(sum_a / sum_b)),
                         self.z, self._bank_drift, self._magnitude_drift, self.tempering, from_start)  # fmt: skip
        if from_start:
            return self._event(t, "detected", "unknown", onset, 1.0) | self._fit_bank(t)
        ratio = sum_a**2 / sum_b / 2
        probability = np.exp(ratio - ratio.max())
        probability /= probability.sum()
        best = int(np.argmax(probability))
        return self._event(t, "detected", kind or self.kind_names[1 + best], onset, float(probability[best]))

    def _fit_bank(self, t: float) -> dict:
        """The bank fitted to the samples since the onset (`fuelsim.monitor.bank.Bank.fit`). Returns
        the detected kind's update for the detection event (a fault from the start) or {}."""
        bank = self.bank
        items = [h for h in self.history if bank.from_start or h.t >= self.onset_s]
        bank.fit(items, self._rows())
        if bank.from_start:
            probability = bank.posterior()
            best = int(np.argmax(probability))
            return {"kind": self.kind_names[best], "probability": float(probability[best])}
        return {}

    def _rows(self) -> np.ndarray:
        return np.array([r for r in self.fitted if r not in self.dropped])

    def _history_index(self, onset: float) -> int:
        for i, item in enumerate(self.history):
            if item.t >= onset:
                return i
        return len(self.history)

    def posterior(self) -> np.ndarray:
        """The bank's posterior over (healthy, kind 1, ..., kind n)."""
        return self.bank.posterior()

    def _bank_step(self, item: Buffered, t: float) -> list[dict]:
        """One sample for every hypothesis (`fuelsim.monitor.bank.Bank.step`), the bank first fitted
        once `FIT_SAMPLES` samples since the onset are in."""
        bank = self.bank
        if not bank.fitted:
            if len([h for h in self.history if h.t >= self.onset_s]) < FIT_SAMPLES:
                return []
            self._fit_bank(t)
            return self._bank_events(t)
        rows = self._rows()
        if len(rows) != item.r_inv.shape[0]:  # a sensor dropped since the sample was taken
            return []
        bank.step(item, rows)
        return self._bank_events(t)

    def _bank_events(self, t: float) -> list[dict]:
        probability = self.posterior()
        best = int(np.argmax(probability))
        if probability[best] < self.isolate_probability:
            return []
        name = self.kind_names[best]
        if best == 0 and self.isolated is not None and not self.isolated.startswith("sensor."):
            self.isolated = None
            self.state, self.bank = "tracking", None
            self.glr_terms.clear()
            return [self._event(t, "cleared", HEALTHY, self.onset_s, float(probability[0]))]
        if best and name != self.isolated:
            self.isolated = name
            return [self._event(t, "isolated", name, self.onset_s, float(probability[best]))]
        return []

    def summary(self) -> dict:
        """The run's summary: first detection, the kind isolated at the end, its posterior and estimates."""
        fitted = self.bank is not None and self.bank.fitted
        probability = self.posterior() if fitted else None
        best = int(np.argmax(probability)) if probability is not None else 0
        kind = self.isolated or HEALTHY
        if probability is not None and not kind.startswith("sensor."):
            kind = self.kind_names[best]  # the evidence integrated since the onset decides
        detected = next((e for e in self.events if e["event"] == "detected"), None)
        isolated = [e for e in self.events if e["event"] == "isolated"]
        return {
            "run": self.run,
            "event": "summary",
            "n_samples": self.n_samples,
            "detected_t": None if detected is None else detected["t"],
            "onset_s": self.onset_s,
            "kind": kind,
            "probability": (
                float(probability[best])
                if probability is not None
                else isolated[-1]["probability"]
                if isolated
                else None
            ),  # fmt: skip
            "posterior": None
            if probability is None
            else dict(zip(self.kind_names, map(float, probability), strict=True)),
            "estimates": self._estimates(),
        }
