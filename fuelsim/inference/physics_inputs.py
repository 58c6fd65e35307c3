"""The inputs of a run logged with physics parts on, rebuilt from its log (docs/model.md#fit-data,
#optional-physics): the drive's speed command and the fuel temperature.

With the drive the pump turns at the rotor's speed (a state, the logged `RPM_Motor`), and the speed
input is the PI loop's command, whose band-limited noise the log does not show directly. The loop
law does: the logged current is i = k_p e + q with e = w_cmd - w and q' = k_i e, so from the logged
`I_Motor` and `RPM_Motor` the trapezoid's own recursion (the solver's rule, exact for this linear
law) gives, sample by sample,

    e_k = (i_k - q_k) / k_p,   q_{k+1} = q_k + dt/2 k_i (2 e_k + s_k dt - (w_{k+1} - w_k)),   q_0 = 0,

and the command just after sample k is w_k + e_k; its slope s_k over an interval is the noise-free
command's (the ramp's, or the mission's: the noise is held within its blocks). For an exact log this
is the run's own input. With a noisy speed sensor the command carries the sensor's error of w_k: it
is averaged over each 10 ms noise block (the noise is held there), and its error (the sensor's
std / sqrt 2 per block, with the current sensor's / k_p where it is noisy) goes into the weights as
the rebuilt speed's does (docs/model.md#fit-data). Before the motor noise starts the command is the
noise-free one itself.

The fuel temperature is a parameter of the DAE: a constant logged `T_Fuel` is its value for the
fit; one that moves over the run (a temperature mission) is its value per sample, a parameter
schedule every run of the fit carries (`WeightedRun.schedule`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence

import numpy as np

from fuelsim.errors import ParameterError, SchemaError
from fuelsim.model import inputs as inp
from fuelsim.model.parameters import ParameterSet
from fuelsim.solver.backends import physics_model

# Weights of the parts' signals where the sensor model logs them exactly (the default sensors have
# none): (std, relative) as a plausible current / voltage transducer, 1 sigma; docs/model.md#fit-data.
EXACT_SIGNAL_WEIGHTS = {"I_Motor": (0.05, 0.002), "V_Motor": (0.2, 0.001), "T_Fuel": (0.1, 0.0)}
TEMPERATURE_TOLERANCE_K = 1e-6  # a logged T_Fuel within this of its mean (beyond its noise) is constant
_FAST_BLOCK = int(round(inp.NOISE_FAST_PERIOD_S / inp.SAMPLE_TIME_S))


def rebuilt_parameters(
    signals: np.ndarray, names: Sequence[str], std: np.ndarray | None
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """The parameters a log fixes for its fits, (constant, per sample): the fuel temperature of its
    `T_Fuel` (`std` the signals' noise, None: exact), a constant where it is one, else per sample
    (a noisy reading by its running median over 21 samples)."""
    if "T_Fuel" not in names:
        return {}, {}
    j = list(names).index("T_Fuel")
    values = signals[:, j].astype(float)
    mean = float(np.mean(values))
    noise = 0.0 if std is None else float(np.max(std[:, j]))
    if np.max(np.abs(values - mean)) <= TEMPERATURE_TOLERANCE_K + 6.0 * noise:
        return {"fuel_temperature": mean}, {}
    if noise > 0:
        padded = np.pad(values, 10, mode="edge")
        values = np.median(np.lib.stride_tricks.sliding_window_view(padded, 21), axis=1)
    return {}, {"fuel_temperature": values}


def drive_command(
    signals: np.ndarray,
    names: Sequence[str],
    free_command: np.ndarray,
    recorded: Mapping[str, float],
    speed_std: np.ndarray | None,
    current_std: np.ndarray | None,
):
    """The drive's speed command from the logged current and rotor speed (module docstring):
    (values just after each sample, slopes, error std per sample, group of samples sharing the
    error, the command as logged: w + e before any averaging)."""
    prm = ParameterSet({k: v for k, v in recorded.items() if k in ("speed_loop_kp", "speed_loop_ki", "noise_start")})
    kp, ki, dt = prm["speed_loop_kp"], prm["speed_loop_ki"], inp.SAMPLE_TIME_S
    w = signals[:, list(names).index("RPM_Motor")].astype(float)
    current = signals[:, list(names).index("I_Motor")].astype(float)
    n = len(w)
    slopes = np.zeros(n)
    slopes[:-1] = np.diff(free_command) / dt
    error = np.zeros(n)
    q, dw = 0.0, np.diff(w)
    for k in range(n):
        error[k] = (current[k] - q) / kp
        if k + 1 < n:
            q += 0.5 * dt * ki * (2.0 * error[k] + slopes[k] * dt - dw[k])
    logged = w + error
    values, group, error_std = logged.copy(), np.arange(n), np.zeros(n)
    noise_on = inp.time_grid_s(n) >= prm["noise_start"] - 1e-9
    values[~noise_on] = free_command[~noise_on]
    variance = np.zeros(n)
    if speed_std is not None:
        variance += speed_std**2
    if current_std is not None:
        variance += (current_std / kp) ** 2
    if not np.any(variance > 0):
        return values, slopes, error_std, group, logged
    a = np.arange(n // _FAST_BLOCK) * _FAST_BLOCK
    b = a + 1
    full = noise_on[a] & noise_on[b]
    a, b = a[full], b[full]
    step = slopes[a] * dt
    mean = 0.5 * (logged[a] + logged[b] - step)
    values[a], values[b] = mean, mean + step
    error_std[a] = error_std[b] = np.sqrt(0.25 * (variance[a] + variance[b]))
    group[b] = a
    single = noise_on.copy()
    single[a] = single[b] = False
    error_std[single] = np.sqrt(variance[single])
    return values, slopes, error_std, group, logged


def exact_floor(names: Sequence[str], signals: np.ndarray, std: np.ndarray) -> np.ndarray:
    """`std` (n_samples x signals) with the parts' signals that it leaves exact weighted by
    `EXACT_SIGNAL_WEIGHTS` (a fit needs a finite weight for each signal it compares)."""
    out = std
    for j, name in enumerate(names):
        if name in EXACT_SIGNAL_WEIGHTS and not np.any(std[:, j] > 0):
            absolute, relative = EXACT_SIGNAL_WEIGHTS[name]
            out = out.copy() if out is std else out
            out[:, j] = np.sqrt(absolute**2 + (relative * signals[:, j]) ** 2)
    return out


def dataset_physics(path: str | os.PathLike) -> tuple[str, ...]:
    """The physics parts of a dataset's runs (none for a CSV, which has the reference's signals)."""
    if str(path).lower().endswith(".csv"):
        return ()
    from fuelsim.io.reader import Dataset

    with Dataset(path) as ds:
        return file_physics(ds.attrs)


def file_physics(attrs) -> tuple[str, ...]:
    """The physics parts a dataset's runs were made with (its `physics` attribute; none: the reference)."""
    text = attrs.get("physics")
    try:
        parts = tuple(json.loads(text)) if text else ()
        physics_model(parts)  # (ParameterError for an unknown part)
    except (ValueError, TypeError, ParameterError):
        raise SchemaError(f"physics attribute is not a list of physics parts: {str(text)[:80]!r}") from None
    return parts
