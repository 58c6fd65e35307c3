"""The circuit fault kinds as the monitor's hypotheses (docs/model.md#online-monitoring): each kind's
magnitude as a coordinate with a unit Gaussian prior, the parameter directions of every kind at
once, the innovations' clipping they are scored with and the window of their GLR terms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fuelsim.faults.kinds import KINDS, FaultKind, Law
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.parameters import BY_NAME


def circuit_kinds() -> tuple[FaultKind, ...]:
    """The kinds that change a model parameter (what the circuit shows; `diagnose --kinds` fits the same)."""
    return tuple(k for k in KINDS if k.target == "parameter" and BY_NAME[k.parameter].role == "model")


@dataclass(frozen=True)
class Coordinate:
    """A kind's magnitude m as a coordinate phi with a Gaussian prior N(0, 1) at the no-fault value:
    m = neutral exp(scale phi) for a kind that sets a positive value over decades (a leak area),
    else m = neutral + scale phi, with m kept inside the kind's range."""

    kind: FaultKind
    logarithmic: bool
    scale: float

    @classmethod
    def of(cls, kind: FaultKind) -> Coordinate:
        """The coordinate of `kind`: logarithmic for a positive value set over decades, else linear."""
        if kind.law is Law.set and kind.lower > 0:
            return cls(kind, True, max(abs(math.log(kind.lower / kind.neutral)), math.log(kind.upper / kind.neutral)))
        return cls(kind, False, max(kind.upper - kind.neutral, kind.neutral - kind.lower))

    def magnitude(self, phi):
        """m at phi, inside the kind's range."""
        k = self.kind
        m = k.neutral * np.exp(self.scale * phi) if self.logarithmic else k.neutral + self.scale * phi
        return np.clip(m, k.lower, k.upper)

    def slope(self, phi):
        """dm / dphi."""
        return self.scale * self.magnitude(phi) if self.logarithmic else self.scale * np.ones_like(phi)


class Hypotheses:
    """The kinds as parameter directions: p(phi) and dp/dphi about a run's healthy parameters, for
    all kinds at once (each kind's entries: the parameters it changes, by its law)."""

    _LAWS = (Law.set, Law.add, Law.subtract, Law.remaining, Law.loss)

    def __init__(self, kinds: tuple[FaultKind, ...]):
        names = REFERENCE.parameter_names
        self.kinds = kinds
        self.coordinates = tuple(Coordinate.of(k) for k in kinds)
        entries = [(j, names.index(p), self._LAWS.index(k.law)) for j, k in enumerate(kinds) for p in k.parameters]
        self._kind, self._parameter, self._law = (np.array(column) for column in zip(*entries, strict=True))
        self._neutral = np.array([k.neutral for k in kinds])
        self._scale = np.array([c.scale for c in self.coordinates])
        self._log = np.array([c.logarithmic for c in self.coordinates])
        self._lower, self._upper = np.array([k.lower for k in kinds]), np.array([k.upper for k in kinds])
        for j, k in enumerate(kinds):  # a boost below nominal is reservoir.low_boost_pressure, not a second name
            if k.law is Law.add and any(o.law is Law.subtract and o.parameters == k.parameters for o in kinds):
                self._lower[j] = max(self._lower[j], k.neutral)
        self._touching: dict[tuple, tuple] = {}

    def clip(self, phi: np.ndarray) -> np.ndarray:
        """phi kept where its magnitude lies inside the kind's range."""
        with np.errstate(divide="ignore", invalid="ignore"):
            low = np.where(self._log, np.log(self._lower / self._neutral), self._lower - self._neutral) / self._scale
            high = np.where(self._log, np.log(self._upper / self._neutral), self._upper - self._neutral) / self._scale
        return np.clip(phi, low, high)

    def magnitudes(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m, dm/dphi) per kind (`Coordinate`, vectorised)."""
        scaled = self._scale * phi
        m = np.where(self._log, self._neutral * np.exp(np.where(self._log, scaled, 0.0)), self._neutral + scaled)
        m = np.clip(m, self._lower, self._upper)
        return m, np.where(self._log, self._scale * m, self._scale)

    def parameters(self, healthy: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p per kind, dp/dphi per kind), both (n_kinds, n_p), at magnitudes phi (n_kinds,) about the
        healthy parameters `healthy`: one vector (n_p,) for every kind, or one row per kind (n_kinds, n_p)."""
        m, slope = self.magnitudes(phi)
        per_kind = np.ndim(healthy) == 2
        h = healthy[self._kind, self._parameter] if per_kind else healthy[self._parameter]
        mm, law = m[self._kind], self._law
        value = np.choose(law, [mm, h + mm, h - mm, h * mm, h * (1 - mm)])
        dvalue = np.choose(law, [np.ones_like(h), np.ones_like(h), -np.ones_like(h), h, -h]) * slope[self._kind]
        p = np.array(healthy, dtype=float) if per_kind else np.repeat(healthy[None, :], len(self.kinds), axis=0)
        d = np.zeros_like(p)
        p[self._kind, self._parameter] = value
        d[self._kind, self._parameter] = dvalue
        return p, d

    def nuisance_directions(self, healthy: np.ndarray, phi: np.ndarray, nuisance_index: list[int]) -> np.ndarray:
        """dp/d ln(nuisance) per kind and nuisance, (n_kinds, n_p, len(nuisance_index)), about one healthy
        row per kind: the nuisance itself where the kind leaves it, else its value's slope in it."""
        n = len(nuisance_index)
        out = np.zeros((len(self.kinds), healthy.shape[1], n))
        out[:, nuisance_index, np.arange(n)] = healthy[:, nuisance_index]
        key = tuple(nuisance_index)
        if key not in self._touching:  # the kinds' entries that change a nuisance, and its column
            entries = [e for e, p in enumerate(self._parameter) if p in key]
            self._touching[key] = (self._kind[entries], self._parameter[entries], self._law[entries],
                                   np.array([key.index(self._parameter[e]) for e in entries], dtype=int))  # fmt: skip
        kind, parameter, law, columns = self._touching[key]
        if len(kind):  # pump leakage, a clogged injector
            m = self.magnitudes(phi)[0][kind]
            slope = np.choose(law, [np.zeros_like(m), np.ones_like(m), np.ones_like(m), m, 1 - m])
            out[kind, parameter, columns] = healthy[kind, parameter] * slope
        return out


CLIP_SIGMAS = 5.0  # an innovation's component counts at most this many of its standard deviations


def clipped(nu: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """`nu` with each component limited to CLIP_SIGMAS of its standard deviation: a valve at its
    cracking point turns the speed sensor's noise into a flow far outside the linearised noise,
    for one sample; a fault moves many samples, each still counting CLIP_SIGMAS^2."""
    limit = CLIP_SIGMAS * np.sqrt(variance)
    return np.clip(nu, -limit, limit)


class GlrWindow:
    """The last `size` samples' GLR terms per kind, oldest first, in two preallocated arrays."""

    def __init__(self, size: int, n_kinds: int):
        self.a, self.b = np.zeros((size, n_kinds)), np.zeros((size, n_kinds))
        self.n = 0

    def append(self, a: np.ndarray, b: np.ndarray) -> None:
        """Add one sample's terms (per kind), dropping the oldest when full."""
        if self.n == len(self.a):
            self.a[:-1], self.b[:-1] = self.a[1:], self.b[1:]
            self.n -= 1
        self.a[self.n], self.b[self.n] = a, b
        self.n += 1

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """The terms held, (samples, kinds) each, oldest first."""
        return self.a[: self.n], self.b[: self.n]

    def clear(self) -> None:
        """Forget every term."""
        self.n = 0

    def __len__(self) -> int:
        return self.n
