"""Scans over when a fault acts: its onset, an incipient ramp, an intermittent pattern (docs/model.md#diagnose-kinds).

Two kinds of scan, both sums over the samples a candidate activation a(t) selects, from prefix sums
(so every onset on the 5 ms grid, every ramp of a dense grid, costs a few array operations):

- **Linear steps** (`StepScan`, the screen): a fault acting with a(t) is, to first order, the
  column a(t) c(t) of the signals' response; the best joint step in the nuisances (columns J) and
  the fault's magnitude lowers chi^2 by

      g' A^-1 g + (V - U' A^-1 g)^2 / (W - U' A^-1 U),   A = J'J, g = J'r,
      U = sum_t a_t J_t' c_t,  W = sum_t a_t^2 c_t' c_t,  V = sum_t a_t c_t' r_t,

  with U, W, V from prefix sums of the per-sample terms times 1, t and t^2 (a ramp is linear in t).
- **Quasi-static scans** (`onset_profile`, `pattern_chi2`): the circuit is quasi-static (the tank's
  volume, its only state, moves by days), so a run whose fault switches on and off is, sample by
  sample, the healthy run where a = 0 and the always-faulty run where a = 1. chi^2 of any 0/1
  pattern is then the per-sample chi^2 of one or the other, summed: two runs give every abrupt
  onset and every intermittent pattern (to the tank's memory, below 1e-4 of the signals).

An intermittent pattern (onset, period, duty) is found from where the fault's per-sample gain is
negative (`estimate_pattern`) and refined on the grid of its natural resolution (one sample at the
onset, at the last edge of the run, of the on-time), which is also the grid of its marginal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fuelsim.model import inputs as inp

DT = inp.SAMPLE_TIME_S
INCIPIENT_DURATIONS_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


def _prefix(x: np.ndarray) -> np.ndarray:
    """Prefix sums along the first axis with a leading zero: P[i] = sum of x[:i]."""
    out = np.zeros((x.shape[0] + 1, *x.shape[1:]))
    np.cumsum(x, axis=0, out=out[1:])
    return out


@dataclass(frozen=True)
class StepScan:
    """The linear-step screen of one fault column at a fit (module docstring): per-sample u (n x k),
    w (n), v (n) and the nuisances' Gram matrix A and gradient g; `chi2` the fit's own chi^2."""

    u: np.ndarray
    w: np.ndarray
    v: np.ndarray
    a_inv: np.ndarray
    g: np.ndarray
    chi2: float

    @staticmethod
    def base(r: np.ndarray, jn: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(A^-1, g, chi^2) of residuals r (n x s) and nuisance columns jn (n x s x k): shared by every column."""
        flat = jn.reshape(-1, jn.shape[2])
        a = flat.T @ flat
        a_inv = np.linalg.pinv(a + 1e-12 * np.diag(np.diag(a)) + 1e-300 * np.eye(len(a)))
        return a_inv, flat.T @ r.ravel(), float(r.ravel() @ r.ravel())

    @classmethod
    def of(cls, r: np.ndarray, jn: np.ndarray, column: np.ndarray, base=None) -> StepScan:
        """From whitened residuals r (n x s), nuisance columns jn (n x s x k) and the column (n x s)
        (`base` as `StepScan.base` gives it, computed once for many columns)."""
        a_inv, g, chi2 = cls.base(r, jn) if base is None else base
        u = np.matmul(column[:, None, :], jn)[:, 0, :]
        return cls(u, (column**2).sum(axis=1), (column * r).sum(axis=1), a_inv, g, chi2)

    def step(self, a: np.ndarray) -> tuple[np.ndarray, float]:
        """(the nuisances' step, the fault's coefficient) of the best joint step for activation a (n)."""
        big_u, big_w, big_v = a @ self.u, (a**2) @ self.w, a @ self.v
        _, coefficient = self.best(big_u[None, :], np.array([big_w]), np.array([big_v]))
        return -self.a_inv @ (self.g + big_u * coefficient[0]), float(coefficient[0])

    def best(self, big_u: np.ndarray, big_w: np.ndarray, big_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(chi^2 after the best step, the fault's coefficient) per candidate, from its sums U (c x k), W, V (c)."""
        ag = self.a_inv @ self.g
        q = big_u @ ag
        s = big_w - np.einsum("ck,kl,cl->c", big_u, self.a_inv, big_u)
        # a candidate that activates (almost) nothing, or whose column the nuisances explain, gains
        # nothing; its sums are differences of prefix sums, exact to about 1e-13 of the whole column's
        ok = (big_w > 1e-8 * max(float(self.w.sum()), 1e-300)) & (s > 1e-9 * big_w)
        s = np.where(ok, s, 1.0)
        coefficient = np.where(ok, -(big_v - q) / s, 0.0)
        gain = np.where(ok, (big_v - q) ** 2 / s, 0.0)
        return self.chi2 - self.g @ ag - gain, coefficient

    def abrupt(self) -> tuple[np.ndarray, np.ndarray]:
        """Every onset sample: a = 1 from it on (suffix sums)."""
        su, sw, sv = (np.cumsum(x[::-1], axis=0)[::-1] for x in (self.u, self.w, self.v))
        return self.best(su, sw, sv)

    def ramps(self, onsets: np.ndarray, durations_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Incipient ramps a = clip((t - t0) / d, 0, 1) for onset samples x durations (flattened,
        onset-major): the sums from prefix sums of the terms times 1, t, t^2."""
        n = len(self.w)
        t = np.arange(n) * DT
        pu, ptu = _prefix(self.u), _prefix(self.u * t[:, None])
        pw, ptw, pttw = _prefix(self.w), _prefix(self.w * t), _prefix(self.w * t**2)
        pv, ptv = _prefix(self.v), _prefix(self.v * t)
        t0 = np.repeat(onsets * DT, len(durations_s))
        d = np.tile(np.asarray(durations_s, float), len(onsets))
        i0 = np.repeat(onsets, len(durations_s))
        i1 = np.minimum(np.ceil((t0 + d) / DT - 1e-9).astype(int), n)  # first sample at full magnitude
        lin = lambda p, pt, scale: ((pt[i1] - pt[i0]) - t0[:, None] * (p[i1] - p[i0])) * scale  # noqa: E731
        big_u = lin(pu, ptu, (1 / d)[:, None]) + (pu[n] - pu[i1])
        big_v = lin(pv[:, None], ptv[:, None], (1 / d)[:, None])[:, 0] + (pv[n] - pv[i1])
        quad = (pttw[i1] - pttw[i0]) - 2 * t0 * (ptw[i1] - ptw[i0]) + t0**2 * (pw[i1] - pw[i0])
        big_w = quad / d**2 + (pw[n] - pw[i1])
        return self.best(big_u, big_w, big_v)

    def drift(self) -> tuple[np.ndarray, np.ndarray]:
        """Every onset sample of a drift: a = (t - t0) from it on (suffix sums of the terms times 1, t, t^2)."""
        t = np.arange(len(self.w)) * DT

        def suffix(x):
            return np.cumsum(x[::-1], axis=0)[::-1]

        su, stu = suffix(self.u), suffix(self.u * t[:, None])
        sw, stw, sttw = suffix(self.w), suffix(self.w * t), suffix(self.w * t**2)
        sv, stv = suffix(self.v), suffix(self.v * t)
        return self.best(stu - t[:, None] * su, sttw - 2 * t * stw + t**2 * sw, stv - t * sv)

    def pattern(self, onset_s: float, period_s: float, duty: float, drift: bool = False) -> tuple[float, float]:
        """(chi^2, coefficient) of one intermittent pattern (a drift's: a = t - t0 while on)."""
        n = len(self.w)
        a = pattern_samples(n, onset_s, period_s, duty).astype(float)
        if drift:
            a *= np.arange(n) * DT - onset_s
        chi2, coefficient = self.best((a @ self.u)[None, :], np.array([a**2 @ self.w]), np.array([a @ self.v]))
        return float(chi2[0]), float(coefficient[0])

    def intermittent(self, drift: bool = False) -> tuple[float, float, tuple[float, float, float] | None]:
        """The best intermittent pattern the per-sample gains show, from the best abrupt step's
        coefficient over a few duties: (chi^2, coefficient, (onset_s, period_s, duty)) or (inf, 0, None)."""
        chi2, coefficient = self.drift() if drift else self.abrupt()
        b = int(np.argmin(chi2))
        t = np.arange(len(self.w)) * DT
        scale = np.maximum(t - t[b], 0.0) if drift else 1.0
        best = (math.inf, 0.0, None)
        for duty in (0.25, 0.5, 0.75):
            m = coefficient[b] / duty
            gain = 2 * m * scale * self.v + (m * scale) ** 2 * self.w
            pattern = estimate_pattern(gain)
            if pattern is None:
                continue
            for shifted in whole_periods(pattern, len(self.w)):  # a first pulse lost in the noise, or one seen early
                found = self.pattern(*shifted, drift=drift)
                if found[0] < best[0]:
                    best = (*found, shifted)
        return best


def whole_periods(pattern: tuple[float, float, float], n: int, reach: int = 2) -> list[tuple[float, float, float]]:
    """An intermittent pattern with its onset moved by up to `reach` whole periods each way (within the run)."""
    onset, period, duty = pattern
    onsets = [onset + k * period for k in range(-reach, reach + 1)]
    return [(o, period, duty) for o in onsets if 0.0 <= o < (n - 1) * DT]


def onset_profile(chi2_off: np.ndarray, chi2_on: np.ndarray) -> np.ndarray:
    """chi^2 of every abrupt onset sample from the per-sample chi^2 without and with the fault."""
    before = np.concatenate([[0.0], np.cumsum(chi2_off)[:-1]])
    after = np.cumsum(chi2_on[::-1])[::-1]
    return before + after


def pattern_samples(n: int, onset_s: float, period_s: float, duty: float) -> np.ndarray:
    """The samples an intermittent profile is on at (`Profile.activation` > 0), as a bool array."""
    t = np.arange(n) * DT
    since = t - onset_s
    phase = np.mod(np.maximum(since, 0.0) + 1e-9, period_s)
    return (since >= -1e-9) & (phase < duty * period_s - 1e-9)


def pattern_chi2(difference_prefix: np.ndarray, n: int, onset_s: float, period_s: float, duty: float) -> float:
    """Sum of the per-sample chi^2 differences (on - off) over the samples an intermittent pattern is
    on at, from their prefix sums (`_prefix`): one interval per period."""
    return float(pattern_chi2_grid(difference_prefix, n, [onset_s], [period_s], [duty])[0, 0, 0])


def pattern_chi2_grid(difference_prefix: np.ndarray, n: int, onsets_s, periods_s, duties) -> np.ndarray:
    """`pattern_chi2` of every (onset, period, duty) of three axes at once (onsets x periods x
    duties): the periods' intervals of every pattern side by side, those past a pattern's own last
    period counting 0."""
    onset = np.asarray(onsets_s, dtype=float)[:, None, None, None]
    period = np.asarray(periods_s, dtype=float)[None, :, None, None]
    duty = np.asarray(duties, dtype=float)[None, None, :, None]
    counts = (np.maximum(n * DT - onset, 0.0) // period).astype(int) + 1
    k = np.arange(int(counts.max()))
    starts = onset + period * k
    first = np.clip(np.ceil(starts / DT - 1e-9 / DT).astype(int), 0, n)
    last = np.clip(np.ceil((starts + duty * period) / DT - 1e-9 / DT - 1e-6).astype(int), 0, n)  # exclusive
    return np.where(k < counts, difference_prefix[last] - difference_prefix[first], 0.0).sum(axis=-1)


def stretches(on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first sample, length) of each stretch of True in `on`."""
    padded = np.concatenate([[0], on.astype(np.int8), [0]])
    change = np.diff(padded)
    starts, ends = np.flatnonzero(change == 1), np.flatnonzero(change == -1)
    return starts, ends - starts


def estimate_pattern(gain: np.ndarray, smooth: int = 5) -> tuple[float, float, float] | None:
    """(onset_s, period_s, duty) of the stretches where `gain` (per-sample chi^2 with the fault minus
    without) is negative, smoothed over `smooth` samples, or None when there are not two of them."""
    kernel = np.ones(smooth) / smooth
    starts, lengths = stretches(np.convolve(gain, kernel, mode="same") < 0)
    keep = lengths >= smooth  # stretches shorter than the smoothing are noise
    rises, lengths = starts[keep], lengths[keep]
    if len(rises) < 2:
        return None
    period = float(np.median(np.diff(rises))) * DT
    if period <= 0:
        return None
    duty = float(np.clip(np.median(lengths) * DT / period, 0.02, 0.98))
    return float(rises[0] * DT), period, duty


def refine_pattern(difference: np.ndarray, start: tuple[float, float, float], reach: int = 4):
    """The grid of intermittent patterns around `start` at their natural resolution (the onset one
    sample, the period one sample over the run, the duty one sample of the on-time), `reach` steps
    each way: (onsets, periods, duties, chi^2 differences (3-D), the grid's cell sizes)."""
    n = len(difference)
    prefix = _prefix(difference)
    onset, period, duty = start
    n_periods = max((n * DT - onset) / period, 1.0)
    steps = np.arange(-reach, reach + 1)
    onsets = np.clip(onset + steps * DT, 0.0, (n - 1) * DT)
    periods = np.clip(period + steps * DT / n_periods, 2 * DT, None)
    duties = np.clip(duty + steps * DT / period, DT / period, 1 - DT / period)
    grid = pattern_chi2_grid(prefix, n, onsets, periods, duties)
    return onsets, periods, duties, grid, (DT, DT / n_periods, DT / period)


def log_mean_exp(values: np.ndarray) -> float:
    """log of the mean of exp(values), stable."""
    top = float(np.max(values))
    return top + math.log(float(np.mean(np.exp(values - top))))
