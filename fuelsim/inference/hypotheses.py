"""What `fuelsim diagnose --kinds` can name: fault kinds acting with a time profile (on a signal, for
the sensor kinds), their free values and ranges, their labels and their prior probabilities
(docs/model.md#diagnose-kinds).

A hypothesis of the kinds is one or two `Term`s. A term is a fault kind of fuelsim.faults.kinds with
a profile kind; its free values are the magnitude (uniform over the kind's range), an incipient
fault's onset and duration (fitted), an abrupt one's onset and an intermittent one's onset, period
and duty (searched, `fuelsim.inference.activation`). A sensor kind's magnitude has no finite range of
its own (a bias of any size); its range here is that of the signal: a bias or added noise up to the
signal's largest logged value S, a drift up to S over the run.

Prior probabilities: healthy and every fault class (a catalogue fault, a kind) are equally likely,
and a class shares its probability equally among its variants (profiles, and signals for a sensor
kind), so no class is favoured by having many variants. Two faults together are, as a whole, as
likely a priori as one fault of a given class (`log_prior`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fuelsim.faults.catalogue import FAULTS
from fuelsim.faults.kinds import KINDS, MAGNITUDELESS, FaultKind
from fuelsim.faults.profiles import ProfileKind
from fuelsim.model import inputs as inp
from fuelsim.model.circuit import INPUT_SIGNALS, SIGNAL_NAMES
from fuelsim.model.parameters import BY_NAME, Parameter

ABRUPT, INCIPIENT, INTERMITTENT = ProfileKind.abrupt, ProfileKind.incipient, ProfileKind.intermittent
DURATION_RANGE_S = (0.1, 120.0)  # an incipient fault's time to full magnitude (log-uniform prior)
PERIOD_RANGE_S = (0.05, 30.0)  # an intermittent fault's period (log-uniform prior); duty uniform on (0, 1)
SENSOR_SIGNALS = tuple(n for n in SIGNAL_NAMES if n not in INPUT_SIGNALS)  # the inputs' sensors: not hypotheses
# A reading that holds one value (stuck) or 0 (dropout) is recognised from the log itself
# (fuelsim.inference.readings); drift and stuck act alike from the onset whatever the ramp, so they
# have no incipient variant.
EXACT_READING_KINDS = ("sensor.stuck", "sensor.dropout")
SENSOR_KINDS = ("sensor.bias", "sensor.gain", "sensor.drift", *EXACT_READING_KINDS)
MOTOR_KINDS = ("motor.noise", "motor.speed_droop")


def circuit_kind(kind: FaultKind) -> bool:
    """Kinds that change a parameter of the circuit's DAE (the reference's or a physics part's)."""
    return kind.target == "parameter" and BY_NAME[kind.parameter].role in ("model", "physics")


def circuit_kinds(parts: Sequence[str] = ()) -> tuple[FaultKind, ...]:
    """The circuit kinds a run logged with the physics `parts` on is diagnosed with: the reference
    model's, and those of each part on (`FaultKind.part`: the drive's motor kinds, the inlet
    strainer's clogging and, with the cavitation, the low boost; docs/model.md#optional-physics)."""
    return tuple(k for k in KINDS if circuit_kind(k) and (not k.part or k.part in parts))


CIRCUIT_KINDS = circuit_kinds()  # the reference model's
BY_KEY = {k.key: k for k in KINDS}


def profiles_of(kind: FaultKind) -> tuple[ProfileKind, ...]:
    """The time profiles a kind is tried with."""
    if kind.key in ("sensor.drift", *EXACT_READING_KINDS):
        return (ABRUPT, INTERMITTENT)
    return (ABRUPT, INCIPIENT, INTERMITTENT)


@dataclass(frozen=True)
class Term:
    """One fault of a hypothesis: a kind with a profile kind, on `signal` for a sensor kind."""

    kind: FaultKind
    profile: ProfileKind
    signal: str | None = None

    @property
    def label(self) -> str:
        """`component.kind`, and `@signal` for a sensor kind (as the dataset's /faults name it)."""
        return self.kind.key + (f"@{self.signal}" if self.signal else "")

    @property
    def circuit(self) -> bool:
        return circuit_kind(self.kind)

    @property
    def sensor(self) -> bool:
        return self.kind.target == "signal"

    @property
    def motor(self) -> bool:
        return self.kind.key in MOTOR_KINDS

    @property
    def has_magnitude(self) -> bool:
        return self.kind.key not in MAGNITUDELESS

    def magnitude(self, scale: float = 1.0, duration_s: float = inp.DURATION_S) -> Parameter:
        """The magnitude as a fitted parameter: the kind's range, or a sensor kind's range from the
        signal's largest logged value `scale` (module docstring)."""
        kind = self.kind
        lower, upper = kind.lower, kind.upper
        if kind.key == "sensor.bias":
            lower, upper = -scale, scale
        elif kind.key == "sensor.drift":
            lower, upper = -scale / duration_s, scale / duration_s
        elif kind.key == "sensor.noise":
            lower, upper = 0.0, scale
        unit = kind.magnitude_unit(self.signal)
        return Parameter("magnitude", unit, kind.neutral, lower, upper, kind.description, "8.4")


def timing_parameters(duration_s: float) -> dict[str, Parameter]:
    """The timing values of a run of `duration_s`: onset (uniform on the run), duration and period
    (log-uniform), duty (uniform)."""
    return {
        "onset_s": Parameter("onset_s", "s", duration_s / 2, 0.0, duration_s, "fault onset", "11.5"),
        "duration_s": Parameter("duration_s", "s", 5.0, *DURATION_RANGE_S, "time to full magnitude", "11.5"),
        "period_s": Parameter("period_s", "s", 1.0, *PERIOD_RANGE_S, "intermittent period", "11.5"),
        "duty": Parameter("duty", "1", 0.5, 0.0, 1.0, "fraction of each period on", "11.5"),
    }


def variants(kind: FaultKind) -> int:
    """How many variants (profiles x signals) a kind's class is shared among."""
    return len(profiles_of(kind)) * (len(SENSOR_SIGNALS) if kind.target == "signal" else 1)


def kind_terms(kinds: Sequence[FaultKind], signals: Sequence[str] = SENSOR_SIGNALS) -> tuple[Term, ...]:
    """Every term of `kinds`: each profile, each of `signals` for a sensor kind."""
    out = []
    for kind in kinds:
        for profile in profiles_of(kind):
            if kind.target == "signal":
                out += [Term(kind, profile, s) for s in signals]
            else:
                out.append(Term(kind, profile))
    return tuple(out)


DIAGNOSED_KINDS = CIRCUIT_KINDS + tuple(BY_KEY[k] for k in SENSOR_KINDS + MOTOR_KINDS)
N_CATALOGUE_FAULTS = len(FAULTS) - 1


def n_classes(kinds: bool) -> int:
    """The fault classes of a diagnosis: the catalogue's faults, and with the kinds every kind."""
    return N_CATALOGUE_FAULTS + (len(DIAGNOSED_KINDS) if kinds else 0)


def log_prior(terms: Sequence[Term], kinds: bool, catalogue: bool = False) -> float:
    """log prior probability of a hypothesis (module docstring), up to a constant shared by all:
    healthy (no term, not `catalogue`) and each class 1, shared among its variants; a catalogue
    fault is a class of one variant; a second fault multiplies by K = 2 (1 + C) / C^2, which makes
    all pairs together as likely as one class (C classes)."""
    c = n_classes(kinds)
    out = -math.log(1 + c) * (len(terms) + int(catalogue))
    out -= sum(math.log(variants(t.kind)) for t in terms)
    if len(terms) + int(catalogue) == 2:
        out += math.log(2 * (1 + c) / c**2)
    if not terms and not catalogue:
        out = -math.log(1 + c)
    return out


def signal_scale(signals: np.ndarray, j: int) -> float:
    """The largest logged value of signal j (its range for a bias; at least one unit of rounding)."""
    return max(float(np.max(np.abs(signals[:, j]))), 1e-300)
