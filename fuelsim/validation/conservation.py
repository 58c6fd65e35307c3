"""The run-by-run pass: finite values, mass balances rebuilt from the logged signals, sensor drops."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import h5py
import numpy as np

from fuelsim.faults.catalogue import FAULTS
from fuelsim.io import schema
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.fluid import fuel_at_temperature, mixture_density
from fuelsim.model.inputs import SAMPLE_TIME_S
from fuelsim.model.parameters import DEFAULTS, MODEL_PARAMETERS
from fuelsim.model.topology import Balance, mass_balances
from fuelsim.text import plural
from fuelsim.validation.report import READ_ERRORS, Check, failed, version

# Mass balances rebuilt from the logged signals must close within CONSERVATION_RTOL of the run's
# largest pump mass flow plus CONSERVATION_ATOL_KG_S. Measured on datasets of every fault, both
# back-ends and all noise modes: worst residual 5.6e-12 of the run's max pump mass flow (at most
# 3e-11 kg/s), so the relative part leaves five decades of margin. The absolute part covers runs
# whose pump barely turns (e.g. --set motor_speed_max=0): the chain flow is then near zero, the open
# orifices are laminar (conductance ~6e-3 kg/s/Pa at 100 mm^2), and the Newton tolerance of 1e-9 bar
# on their drops allows a flow mismatch of up to ~6e-7 kg/s (5.5e-7 kg/s measured with the trapezoid).
CONSERVATION_RTOL = 1e-6
CONSERVATION_ATOL_KG_S = 2e-6
SIGNAL_NAMES = REFERENCE.signal_names
BALANCES = mass_balances(REFERENCE)


# --- the run-by-run pass: finite values, mass balances, sensor drops ----------------------------


# Node -> the logged signal of its pressure relative to T, and whether it is logged rectified (|.|).
_NODE_PRESSURE = {
    sensor.node: (name, sensor.rectified) for name, sensor in REFERENCE.sensors.items() if sensor.kind == "pressure"
}
_BOUNDARY_PRESSURE = {node.name: node.pressure_parameter for node in REFERENCE.nodes if node.pressure_parameter}


class _RunBalances:
    """Mass conservation of one run rebuilt from its logged signals (docs/model.md#fluid-properties,
    #sensors, #logged-outputs).

    The balances are those the declared topology implies (`fuelsim.model.topology.mass_balances`).
    Absolute pressures are p = logged + p_T at internal nodes and the parameter value at fixed
    boundaries (from /params or the registry default); densities come from the model's own mixture
    law with the run's parameters, and each flow reading times the density at its node is a mass
    flow. A pressure logged rectified (`p_Pump`, through an Abs block) leaves the sign open: each
    sample takes the sign that balances better (they differ only while the stopped pump sits a few
    hundred Pa below p_T).
    """

    def __init__(self, y: np.ndarray, prm: Mapping[str, float]):
        self.col = {name: y[:, j] for j, name in enumerate(SIGNAL_NAMES)}
        p_T = prm[_BOUNDARY_PRESSURE["T"]]
        self.rho: dict[str, tuple[np.ndarray, ...]] = {}
        for node, parameter in _BOUNDARY_PRESSURE.items():
            self.rho[node] = (_density(np.array([prm[parameter]]), prm),)
        for node, (signal, rectified) in _NODE_PRESSURE.items():
            signs = (1, -1) if rectified else (1,)
            self.rho[node] = tuple(_density(p_T + sign * self.col[signal], prm) for sign in signs)
        pump = next(t.readings[0] for b in BALANCES for t in b.terms if t.branch == "pump")
        self.scale = float(np.max(np.abs(self.col[pump.signal] * self.rho[pump.node][0])))  # kg/s

    def residual(self, balance: Balance, readings) -> np.ndarray:
        """|sum of signed mass flows| [kg/s] per sample, with the better sign of every rectified node."""
        nodes = sorted({r.node for r in readings if len(self.rho[r.node]) > 1})
        best = None
        for choice in itertools.product(*(range(len(self.rho[n])) for n in nodes)):
            pick = dict(zip(nodes, choice, strict=True))
            total = sum(
                t.sign * self.col[r.signal] * self.rho[r.node][pick.get(r.node, 0)]
                for t, r in zip(balance.terms, readings, strict=True)
            )
            best = np.abs(total) if best is None else np.minimum(best, np.abs(total))
        return best


def _needs(reading) -> set[str]:
    """The logged signals a reading depends on: its flow and the pressure that sets its density."""
    pressure = _NODE_PRESSURE.get(reading.node)
    return {reading.signal} | ({pressure[0]} if pressure else set())


def _usable(balance: Balance, dropped: frozenset[str]):
    """The first reading of each term that does not depend on a dropped signal, or None."""
    readings = []
    for term in balance.terms:
        reading = next((r for r in term.readings if not dropped & _needs(r)), None)
        if reading is None:
            return None
        readings.append(reading)
    return readings


def _names(signals: frozenset[str]) -> str:
    return ", ".join(sorted(signals))


def scenario_run_truth(plan, prm: Mapping[str, float]) -> tuple[dict, frozenset[str]]:
    """What the balances of a scenario run need beyond /params: the parameters its faults schedule,
    per sample, and the signals a sensor fault changed (not usable for the balances)."""
    prm = dict(prm)
    schedule = plan.schedule()
    if schedule is not None:
        varies = np.any(schedule != schedule[0], axis=0)
        for i, entry in enumerate(MODEL_PARAMETERS):
            if entry.name in prm:
                prm[entry.name] = schedule[:, i].copy() if varies[i] else float(schedule[0, i])
    faulted = {spec.signal for spec in plan.extra if spec.kind.target == "signal"}
    if plan.fault.dropped_signal is not None:
        faulted.add(plan.fault.dropped_signal)
    return prm, frozenset(faulted)


def _density(pressure_pa: np.ndarray, prm: Mapping[str, float]) -> np.ndarray:
    """rho(p) [kg/m^3] of docs/model.md#fluid-properties, through the model's own law (casadi DM, elementwise)."""
    return mixture_density(ca.DM(np.ascontiguousarray(pressure_pa, dtype=float)), prm).full().ravel()


@dataclass(frozen=True)
class _Scan:
    nonfinite: list[str]
    drop_problems: list[str]
    conservation: Check
    checksums: np.ndarray  # CRC-32 of each run's signals as read


def conservation_tolerance_kg_s(max_pump_mass_flow_kg_s: float) -> float:
    """Largest accepted mass-balance residual of a run [kg/s] (see CONSERVATION_RTOL, CONSERVATION_ATOL_KG_S)."""
    return CONSERVATION_RTOL * max_pump_mass_flow_kg_s + CONSERVATION_ATOL_KG_S


class Conservation:
    """The mass balances of every run, tallied into the `conservation` check."""

    def __init__(self):
        self.failures: list[str] = []
        self.worst = None  # (residual / tolerance, residual [kg/s], residual / max pump mass flow)
        self.n_balances = 0
        self.skipped: dict[str, list[int]] = {}  # reason -> runs
        self.checked_runs = 0

    def add(self, r: int, y: np.ndarray, prm: Mapping[str, float], dropped, why="logged as 0"):
        """Tally run r's balances; those reading a `dropped` signal (logged 0 or faulted) are skipped
        or read from another sensor where the topology has one."""
        if not isinstance(dropped, frozenset):  # one signal name, or None
            dropped = frozenset({dropped} - {None})
        run = _RunBalances(y, prm)
        tolerance = conservation_tolerance_kg_s(run.scale)
        self.checked_runs += 1
        checked = 0
        for balance in BALANCES:
            readings = _usable(balance, dropped)
            if readings is None:
                self.skipped.setdefault(f"skipped '{balance.label}' ({_names(dropped)} {why})", []).append(r)
                continue
            if readings != [t.readings[0] for t in balance.terms]:
                how = ", ".join(reading.signal for reading in readings)
                self.skipped.setdefault(f"read '{balance.label}' with {how} ({_names(dropped)} {why})", []).append(r)
            checked += 1
            residual = run.residual(balance, readings)
            i = int(np.argmax(residual))
            relative = residual[i] / run.scale if run.scale > 0 else np.inf
            if self.worst is None or residual[i] / tolerance > self.worst[0]:
                self.worst = (residual[i] / tolerance, residual[i], relative)
            if not residual[i] <= tolerance:
                self.failures.append(
                    f"run {r} sample {i} (t = {i * SAMPLE_TIME_S:g} s) {balance.label}: residual "
                    f"{residual[i]:.3g} kg/s = {relative:.3g} of the run's max pump mass flow {run.scale:.4g} kg/s "
                    f"(tolerance {tolerance:.3g} kg/s)"
                )
        self.n_balances = max(self.n_balances, checked)

    def check(self, n_runs: int) -> Check:
        notes = "".join(f"; {reason} in {plural(len(runs), 'run')}" for reason, runs in self.skipped.items())
        if n_runs > self.checked_runs:
            notes += f"; {plural(n_runs - self.checked_runs, 'run')} with non-finite values not checked"
        if self.failures:
            return Check("conservation", False, failed("conservation", self.failures).detail + notes)
        if self.checked_runs == 0:
            return Check("conservation", False, "no run could be checked" + notes)
        _, residual, relative = self.worst
        return Check(
            "conservation",
            True,
            f"up to {self.n_balances} mass balances per run in {plural(self.checked_runs, 'run')}, worst residual "
            f"{residual:.2g} kg/s = {relative:.2g} of the run's max pump mass flow (tolerance "
            f"{CONSERVATION_RTOL:g} of it + {CONSERVATION_ATOL_KG_S:g} kg/s)" + notes,
        )


def scan_runs(
    f: h5py.File, fault_ids: np.ndarray, params: np.ndarray, param_names: list[str], recipe, model=REFERENCE
) -> _Scan:
    """One pass over the runs (one chunk each): non-finite values, sensor drops and mass balances
    (with the fuel-temperature part, each sample's liquid density and bulk modulus are the fuel's at its
    logged T_Fuel)."""
    temperature = model.signal_names.index("T_Fuel") if "T_Fuel" in model.signal_names else None
    signals = f["signals"]
    n_runs = signals.shape[0]
    nonfinite_runs, first_nonfinite = 0, None
    drop_problems: list[str] = []
    conservation = Conservation()
    checksums = np.zeros(n_runs, dtype=np.int64)
    for r in range(n_runs):
        try:
            y = signals[r]
        except READ_ERRORS as exc:
            raise OSError(f"/signals run {r} cannot be read: {exc}") from None
        checksums[r] = schema.signal_checksum(y)
        bad = np.argwhere(~np.isfinite(y))
        if bad.size:
            nonfinite_runs += 1
            if first_nonfinite is None:
                i, j = bad[0]
                first_nonfinite = (
                    f"run {r} sample {i} (t = {i * SAMPLE_TIME_S:g} s) {model.signal_names[j]} = {float(y[i, j])!r}"
                )
            continue
        fid = int(fault_ids[r])
        dropped = FAULTS[fid].dropped_signal if 0 <= fid < len(FAULTS) else None
        if dropped is not None and version(f) == 1 and np.any(y[:, SIGNAL_NAMES.index(dropped)] != 0):
            drop_problems.append(f"run {r} is {FAULTS[fid].name} but its {dropped} is not all zero")
        if np.all(np.isfinite(params[r])):  # else reported by the finite check
            prm = {**DEFAULTS, **dict(zip(param_names, params[r].tolist(), strict=True))}
            faulted, why = frozenset({dropped} - {None}), "logged as 0"
            if recipe is not None and recipe.scenario is not None:
                (prm, faulted), why = scenario_run_truth(recipe.plan(r), prm), "faulted"
            if temperature is not None:  # after the schedule, which holds the registry's constant fluid
                fuel = fuel_at_temperature(y[:, temperature], prm)
                prm.update({k: ca.DM(fuel[k]) for k in ("liquid_density", "bulk_modulus")})
            conservation.add(r, y, prm, faulted, why)
    nonfinite = []
    if first_nonfinite is not None:
        nonfinite.append(f"/signals {first_nonfinite} ({nonfinite_runs} of {n_runs} runs with non-finite values)")
    return _Scan(nonfinite, drop_problems, conservation.check(n_runs), checksums)
