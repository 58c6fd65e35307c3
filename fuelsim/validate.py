"""Dataset validation: is a file a complete, self-consistent fuelsim dataset? (docs/data_schema.md)

`validate_dataset(path)` runs named checks and returns them as a `ValidationReport`; a bad file is a
failed check, never an exception. The checks, in report order:

- schema: the v1 reader's validation (`fuelsim.data_schema.v1.validate`: name, version, `complete`,
  required datasets, shapes) plus the fuelsim layout: the 13 signals of docs/model.md section 7 with
  their units, and `/params` columns that are registered parameters with their units;
- dtypes: float64 time, signals and params, integer fault ids, bool health and written flags, uint64
  seeds, strings for fault names and phase labels;
- finite: every signal (read run by run, one chunk at a time) and every parameter value is finite;
- time_grid: 6001 samples from 0 to 30 s every 5 ms, within 1e-12 s;
- labels: fault id/name pairs and health vectors as in the catalogue, healthy runs first as the root
  attributes say, UID1/UID2 as `fuelsim.model.phases`, all `written` flags set (and `committed_runs`
  = R), and the column a sensor-drop fault zeroes all zero;
- conservation: mass balances rebuilt from the logged signals (see `_RunBalances`);
- manifest: when a suite manifest is given or sits beside the file, the file's sha256 and attributes
  match its entry.

When the schema check fails, the content checks are not run (their columns may not exist), nor the
value checks when the dtypes check fails; a file that h5py cannot read part-way (a damaged chunk) is
reported as a failed schema check. The manifest check runs in every case.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import h5py
import numpy as np

from fuelsim.data_schema import v1
from fuelsim.errors import SchemaError
from fuelsim.faults.catalogue import COMPONENTS, FAULTS
from fuelsim.model.circuit import SIGNAL_NAMES, SIGNAL_UNITS
from fuelsim.model.fluid import mixture_density
from fuelsim.model.inputs import DURATION_S, N_SAMPLES, SAMPLE_TIME_S
from fuelsim.model.parameters import BY_NAME, DEFAULTS
from fuelsim.model.phases import UID1_PHASES, UID2_PHASES, phase_labels

TIME_TOLERANCE_S = 1e-12
# Mass balances rebuilt from the logged signals must close within CONSERVATION_RTOL of the run's
# largest pump mass flow plus CONSERVATION_ATOL_KG_S. Measured on datasets of every fault, both
# back-ends and all noise modes: worst residual 5.6e-12 of the run's max pump mass flow (at most
# 3e-11 kg/s), so the relative part leaves five decades of margin. The absolute part covers runs
# whose pump barely turns (e.g. --set motor_speed_max=0): the chain flow is then near zero, the open
# orifices are laminar (conductance ~6e-3 kg/s/Pa at 100 mm^2), and the Newton tolerance of 1e-9 bar
# on their drops allows a flow mismatch of up to ~6e-7 kg/s (5.5e-7 kg/s measured with the trapezoid).
CONSERVATION_RTOL = 1e-6
CONSERVATION_ATOL_KG_S = 2e-6
MANIFEST_NAME = "manifest.json"
MANIFEST_SCHEMA = "fuelsim-suite-manifest"
MANIFEST_VERSION = 1
_SHA256 = re.compile(r"[0-9a-fA-F]{64}")
_MAX_MANIFEST_BYTES = 1 << 24
# Errors h5py raises for a file that opens but cannot be read part-way (damaged chunk, bad object).
_READ_ERRORS = (OSError, KeyError, ValueError, TypeError)
_MAX_PROBLEMS = 3  # problems quoted in a failed check's detail


@dataclass(frozen=True)
class Check:
    """One named check: whether it passed and what it found."""

    name: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class ValidationReport:
    """The checks of one file, in order; `ok` when every check passed."""

    path: str
    checks: tuple[Check, ...]

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    def check(self, name: str) -> Check:
        """The check called `name`; KeyError if it was not run."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def format(self) -> str:
        """One line per check (PASS/FAIL, name, detail), then a summary line."""
        width = max((len(c.name) for c in self.checks), default=0)
        lines = [f"{'PASS' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.detail}" for c in self.checks]
        failed = [c.name for c in self.checks if not c.passed]
        if self.ok:
            lines.append(f"{self.path}: valid ({len(self.checks)} checks passed)")
        else:
            lines.append(
                f"{self.path}: INVALID ({len(failed)} of {len(self.checks)} checks failed: {', '.join(failed)})"
            )
        return "\n".join(lines)


def sha256_file(path: str | os.PathLike, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks (datasets are hundreds of MB)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while block := stream.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def validate_dataset(path: str | os.PathLike, manifest: str | os.PathLike | None = None) -> ValidationReport:
    """Check the dataset at `path`; a malformed file or manifest gives failed checks, never an exception.

    `manifest` is a suite manifest (JSON); without it, a `manifest.json` beside the file is used if
    there is one, and no manifest check is made otherwise.
    """
    path = Path(path)
    checks: list[Check] = []
    attrs = None
    try:
        f = v1.open_dataset(path)
    except SchemaError as exc:
        checks.append(Check("schema", False, str(exc)))
    else:
        with f:
            try:
                checks.extend(_content_checks(f))
                attrs = {k: _plain(v) for k, v in f.attrs.items()}
            except _READ_ERRORS as exc:
                checks = [Check("schema", False, f"{path}: damaged dataset ({type(exc).__name__}: {exc})")]
    manifest_check = _manifest_check(path, manifest, attrs)
    if manifest_check is not None:
        checks.append(manifest_check)
    return ValidationReport(str(path), tuple(checks))


# --- content checks ------------------------------------------------------------------------------


def _failed(name: str, problems: list[str]) -> Check:
    more = f" (and {len(problems) - _MAX_PROBLEMS} more)" if len(problems) > _MAX_PROBLEMS else ""
    return Check(name, False, "; ".join(problems[:_MAX_PROBLEMS]) + more)


def _content_checks(f: h5py.File) -> list[Check]:
    schema = _schema_check(f)
    if not schema.passed:
        return [schema]
    dtypes = _dtype_check(f)
    if not dtypes.passed:  # the value checks below would misread wrongly typed data
        return [schema, dtypes]
    params = f["params"][()]
    param_names = v1.decode_strings(f["params"].attrs["names"])
    fault_ids = f["labels/fault_id"][()]
    scan = _scan_runs(f, fault_ids, params, param_names)
    return [
        schema,
        dtypes,
        _finite_check(scan.nonfinite, params, param_names),
        _time_grid_check(f),
        _labels_check(f, fault_ids, scan.drop_problems),
        scan.conservation,
    ]


def _schema_check(f: h5py.File) -> Check:
    # v1.validate already passed (open_dataset); what remains is fuelsim's own column layout.
    problems = []
    signals = f["signals"]
    names, units = v1.decode_strings(signals.attrs["names"]), v1.decode_strings(signals.attrs["units"])
    if tuple(names) != SIGNAL_NAMES:
        problems.append(f"/signals names {names} are not the 13 signals {list(SIGNAL_NAMES)}")
    elif tuple(units) != SIGNAL_UNITS:
        problems.append(f"/signals units {units}, expected {list(SIGNAL_UNITS)}")
    prm = f["params"]
    if "units" not in prm.attrs:
        problems.append("/params has no units attribute")
    else:
        for name, unit in v1.names_and_units(prm):
            if name not in BY_NAME:
                problems.append(f"/params column {name!r} is not a registered parameter")
            elif unit != BY_NAME[name].unit:
                problems.append(f"/params column {name} has unit {unit!r}, the registry {BY_NAME[name].unit!r}")
    if len(set(v1.decode_strings(prm.attrs["names"]))) != prm.shape[1]:
        problems.append("/params has repeated column names")
    if problems:
        return _failed("schema", problems)
    n_runs, n_samples, n_signals = signals.shape
    return Check(
        "schema",
        True,
        f"{v1.SCHEMA_NAME} v{v1.SCHEMA_VERSION}, complete: {n_runs} runs x {n_samples} samples x {n_signals} "
        f"signals, {prm.shape[1]} parameters",
    )


def _dtype_check(f: h5py.File) -> Check:
    def is_str(key):
        return h5py.check_string_dtype(f[key].dtype) is not None

    rules = [
        ("time", "float64", lambda k: f[k].dtype == np.float64),
        ("signals", "float64", lambda k: f[k].dtype == np.float64),
        ("params", "float64", lambda k: f[k].dtype == np.float64),
        ("labels/fault_id", "an integer type", lambda k: np.issubdtype(f[k].dtype, np.integer)),
        ("labels/fault_name", "str", is_str),
        ("labels/health", "bool", lambda k: f[k].dtype == bool),
        ("labels/UID1", "str", is_str),
        ("labels/UID2", "str", is_str),
        ("runs/seed", "uint64", lambda k: f[k].dtype == np.uint64),
    ]
    if "runs/written" in f:
        rules.append(("runs/written", "bool", lambda k: f[k].dtype == bool))
    problems = [f"/{key} is {f[key].dtype}, expected {want}" for key, want, ok in rules if not ok(key)]
    if problems:
        return _failed("dtypes", problems)
    return Check("dtypes", True, f"{len(rules)} datasets with the types of docs/data_schema.md section 1")


def _finite_check(nonfinite: list[str], params: np.ndarray, param_names: list[str]) -> Check:
    problems = list(nonfinite)
    bad = np.argwhere(~np.isfinite(params))
    if bad.size:
        r, q = bad[0]
        problems.append(
            f"/params run {r} {param_names[q]} = {float(params[r, q])!r} "
            f"({len(np.unique(bad[:, 0]))} runs with non-finite parameters)"
        )
    if problems:
        return _failed("finite", problems)
    return Check("finite", True, f"every signal and parameter value finite ({params.shape[0]} runs)")


def _time_grid_check(f: h5py.File) -> Check:
    t = f["time"][()]
    problems = []
    if t.shape != (N_SAMPLES,):
        problems.append(f"{t.size} samples, expected {N_SAMPLES}")
    else:
        expected = np.arange(N_SAMPLES) * SAMPLE_TIME_S
        step = np.diff(t)
        if not np.all(np.abs(t - expected) <= TIME_TOLERANCE_S):
            i = int(np.argmax(~(np.abs(t - expected) <= TIME_TOLERANCE_S)))
            problems.append(f"time[{i}] = {float(t[i])!r} s, expected {float(expected[i])!r} s")
        elif not np.all(np.abs(step - SAMPLE_TIME_S) <= TIME_TOLERANCE_S):
            problems.append(f"step not uniform: {float(step.min())!r} ... {float(step.max())!r} s")
        if abs(t[-1] - DURATION_S) > TIME_TOLERANCE_S:
            problems.append(f"ends at {float(t[-1])!r} s, expected {DURATION_S} s")
    unit = _plain(f["time"].attrs.get("units"))
    if unit != "s":
        problems.append(f"/time units {unit!r}, expected 's'")
    if problems:
        return _failed("time_grid", problems)
    return Check("time_grid", True, f"{N_SAMPLES} samples, 0 to {DURATION_S:g} s every {SAMPLE_TIME_S * 1e3:g} ms")


def _labels_check(f: h5py.File, fault_ids: np.ndarray, drop_problems: list[str]) -> Check:
    problems = []
    components = v1.decode_strings(f["labels/health"].attrs.get("components", []))
    if tuple(components) != COMPONENTS:
        problems.append(f"/labels/health components {components}, expected {list(COMPONENTS)}")
    # The dataset's own fault and its healthy prefix (root attributes).
    fault_attr, id_attr = _plain(f.attrs.get("fault")), _plain(f.attrs.get("fault_id"))
    dataset_fault = _catalogue_fault(id_attr, fault_attr)
    if dataset_fault is None:
        problems.append(f"root attributes fault={fault_attr!r}, fault_id={id_attr!r} are not a catalogue pair")
    healthy_runs = _plain(f.attrs.get("healthy_runs"))
    if not isinstance(healthy_runs, int):
        problems.append(f"root attribute healthy_runs={healthy_runs!r} is not an integer")
        healthy_runs = None
    # Per run: id/name pair, health vector, healthy-then-faulty order.
    names = v1.decode_strings(f["labels/fault_name"][()])
    health = f["labels/health"][()]
    for r, (fid, name) in enumerate(zip(fault_ids.tolist(), names, strict=True)):
        fault = _catalogue_fault(fid, name)
        if fault is None:
            problems.append(f"run {r}: fault_id {fid} / fault_name {name!r} is not a catalogue pair")
            continue
        if not np.array_equal(health[r], fault.health):
            problems.append(f"run {r}: health {_bits(health[r])}, the catalogue's for {name} is {_bits(fault.health)}")
        if dataset_fault is not None and healthy_runs is not None:
            expected = FAULTS[0] if (r < healthy_runs or dataset_fault.id == 0) else dataset_fault
            if fault.id != expected.id:
                problems.append(
                    f"run {r} is {name}; a {dataset_fault.name} dataset with {healthy_runs} healthy runs first "
                    f"has {expected.name} there"
                )
    for key, phases in (("UID1", UID1_PHASES), ("UID2", UID2_PHASES)):
        got, want = v1.decode_strings(f[f"labels/{key}"][()]), phase_labels(phases).tolist()
        if len(got) != len(want):
            problems.append(f"/labels/{key} has {len(got)} labels, expected {len(want)}")
        elif got != want:
            i = next(i for i, (a, b) in enumerate(zip(got, want, strict=True)) if a != b)
            problems.append(f"/labels/{key}[{i}] = {got[i]!r}, expected {want[i]!r} (docs/model.md section 7)")
    if "runs/written" in f:
        written = f["runs/written"][()]
        if not written.all():
            problems.append(
                f"/runs/written: {int((~written).sum())} of {written.size} runs not written "
                f"(first: run {int(np.argmin(written))})"
            )
    committed = _plain(f.attrs.get("committed_runs", len(names)))
    if committed != len(names):
        problems.append(f"root attribute committed_runs = {committed!r}, a committed file has {len(names)}")
    problems.extend(drop_problems)
    if problems:
        return _failed("labels", problems)
    return Check("labels", True, f"{len(names)} runs: fault ids, names, health and phase labels as in the catalogue")


def _bits(values: np.ndarray) -> str:
    return "".join("1" if v else "0" for v in values)


def _plain(value):
    """An HDF5 attribute as a plain Python value (numpy scalars and bytes unwrapped)."""
    if isinstance(value, np.generic):
        value = value.item()
    return value.decode(errors="replace") if isinstance(value, bytes) else value


def _catalogue_fault(fault_id, name):
    """The catalogue fault with this id and name, or None if they are not a pair of the catalogue."""
    if isinstance(fault_id, bool) or not isinstance(fault_id, int | np.integer) or not 0 <= fault_id < len(FAULTS):
        return None
    fault = FAULTS[int(fault_id)]
    return fault if fault.name == name else None


# --- the run-by-run pass: finite values, mass balances, sensor drops ----------------------------


@dataclass(frozen=True)
class _Balance:
    """One mass balance between logged flows: `lhs` = sum of `rhs`, each a (flow signal, node) pair."""

    label: str
    lhs: tuple[str, str]
    rhs: tuple[tuple[str, str], ...]

    def needs(self) -> set[str]:
        signals = {self.lhs[0], *(s for s, _ in self.rhs)}
        return signals | {_NODE_PRESSURE[n] for n in {self.lhs[1], *(n for _, n in self.rhs)} if n in _NODE_PRESSURE}


# Node of each logged pressure (docs/model.md section 7): p_X = p_node - p_T. T and ATM are boundaries.
_NODE_PRESSURE = {"P": "p_Pump", "F": "p_FMU", "S": "p_Shut", "C": "p_Combustion"}
_NODE_P = _Balance(
    "node P: pump = bypass + PRV + FMU",
    ("Flow_Pump", "P"),
    (("Flow_Bypass", "T"), ("Flow_PRV", "ATM"), ("Flow_Engine1", "P")),
)
# Fault 3 zeroes Flow_Engine1: the FMU's mass flow is then read at its outlet (Flow_Engine2 at F).
_NODE_P_AT_F = _Balance(
    "node P: pump = bypass + PRV + FMU (FMU read as Flow_Engine2)",
    ("Flow_Pump", "P"),
    (("Flow_Bypass", "T"), ("Flow_PRV", "ATM"), ("Flow_Engine2", "F")),
)
_CHAIN = (
    _Balance("FMU: Flow_Engine1 at P = Flow_Engine2 at F", ("Flow_Engine1", "P"), (("Flow_Engine2", "F"),)),
    _Balance("shut-off valve: Flow_Engine2 at F = Flow_Engine3 at S", ("Flow_Engine2", "F"), (("Flow_Engine3", "S"),)),
    _Balance("injector: Flow_Engine3 at S = Flow_Engine4 at C", ("Flow_Engine3", "S"), (("Flow_Engine4", "C"),)),
)


class _RunBalances:
    """Mass conservation of one run rebuilt from its logged signals (docs/model.md sections 3, 4.10, 7).

    Absolute pressures are p = logged + p_T, with p_T = boost_pressure from /params or the registry
    default; the densities come from the model's own mixture law with the run's parameters. Each flow
    sensor reads m / rho(node) (Flow_PRV at ATM, Flow_Bypass at T, Flow_Pump and Flow_Engine1 at P,
    Flow_Engine2 at F, Flow_Engine3 at S, Flow_Engine4 at C), so flow x rho(node) is the mass flow.
    `p_Pump` is logged through an Abs block, so p_P = p_T +- p_Pump: each sample takes the sign that
    balances better (the two differ only while the stopped pump sits a few hundred Pa below p_T).
    """

    def __init__(self, y: np.ndarray, prm: Mapping[str, float]):
        col = {name: y[:, j] for j, name in enumerate(SIGNAL_NAMES)}
        p_T = prm["boost_pressure"]
        # Absolute node pressures P (both signs), F, S, C; then one density evaluation for all of them.
        pressures = p_T + np.stack([col["p_Pump"], -col["p_Pump"], col["p_FMU"], col["p_Shut"], col["p_Combustion"]])
        rho = _density(np.concatenate([[p_T, prm["atmospheric_pressure"]], pressures.ravel()]), prm)
        rho_T, rho_atm, nodes = rho[0], rho[1], rho[2:].reshape(pressures.shape)
        self.rho = {"T": (rho_T, rho_T), "ATM": (rho_atm, rho_atm), "P": (nodes[0], nodes[1])}
        self.rho |= {n: (nodes[k], nodes[k]) for k, n in ((2, "F"), (3, "S"), (4, "C"))}
        self.col = col
        self.scale = float(np.max(np.abs(col["Flow_Pump"] * nodes[0])))  # kg/s, the run's largest pump flow

    def mass_flow(self, signal: str, node: str, sign: int) -> np.ndarray:
        return self.col[signal] * self.rho[node][sign]

    def residual(self, balance: _Balance) -> np.ndarray:
        """|lhs - sum(rhs)| [kg/s] per sample, with the better of the two p_P signs."""
        candidates = []
        for sign in (0, 1):
            r = self.mass_flow(*balance.lhs, sign) - sum(self.mass_flow(s, n, sign) for s, n in balance.rhs)
            candidates.append(np.abs(r))
        return np.minimum(*candidates)


def _density(pressure_pa: np.ndarray, prm: Mapping[str, float]) -> np.ndarray:
    """rho(p) [kg/m^3] of docs/model.md section 3, through the model's own law (casadi DM, elementwise)."""
    return mixture_density(ca.DM(np.ascontiguousarray(pressure_pa, dtype=float)), prm).full().ravel()


@dataclass(frozen=True)
class _Scan:
    nonfinite: list[str]
    drop_problems: list[str]
    conservation: Check


def conservation_tolerance_kg_s(max_pump_mass_flow_kg_s: float) -> float:
    """Largest accepted mass-balance residual of a run [kg/s] (see CONSERVATION_RTOL, CONSERVATION_ATOL_KG_S)."""
    return CONSERVATION_RTOL * max_pump_mass_flow_kg_s + CONSERVATION_ATOL_KG_S


def _scan_runs(f: h5py.File, fault_ids: np.ndarray, params: np.ndarray, param_names: list[str]) -> _Scan:
    """One pass over the runs (one chunk each): non-finite values, sensor drops and mass balances."""
    signals = f["signals"]
    n_runs = signals.shape[0]
    nonfinite_runs, first_nonfinite = 0, None
    drop_problems: list[str] = []
    failures: list[str] = []
    worst = None  # (residual / tolerance, residual [kg/s], residual / max pump mass flow) over all runs
    n_balances = 0
    skipped: dict[str, list[int]] = {}  # reason -> runs
    checked_runs = 0
    for r in range(n_runs):
        try:
            y = signals[r]
        except _READ_ERRORS as exc:
            raise OSError(f"/signals run {r} cannot be read: {exc}") from None
        bad = np.argwhere(~np.isfinite(y))
        if bad.size:
            nonfinite_runs += 1
            if first_nonfinite is None:
                i, j = bad[0]
                first_nonfinite = (
                    f"run {r} sample {i} (t = {i * SAMPLE_TIME_S:g} s) {SIGNAL_NAMES[j]} = {float(y[i, j])!r}"
                )
            continue
        fid = int(fault_ids[r])
        dropped = FAULTS[fid].dropped_signal if 0 <= fid < len(FAULTS) else None
        if dropped is not None and np.any(y[:, SIGNAL_NAMES.index(dropped)] != 0):
            drop_problems.append(f"run {r} is {FAULTS[fid].name} but its {dropped} is not all zero")
        if not np.all(np.isfinite(params[r])):
            continue  # reported by the finite check
        run = _RunBalances(y, {**DEFAULTS, **dict(zip(param_names, params[r].tolist(), strict=True))})
        tolerance = conservation_tolerance_kg_s(run.scale)
        checked_runs += 1
        balances = _balances_for(dropped, skipped, r)
        n_balances = max(n_balances, len(balances))
        for balance in balances:
            residual = run.residual(balance)
            i = int(np.argmax(residual))
            relative = residual[i] / run.scale if run.scale > 0 else np.inf
            if worst is None or residual[i] / tolerance > worst[0]:
                worst = (residual[i] / tolerance, residual[i], relative)
            if not residual[i] <= tolerance:
                failures.append(
                    f"run {r} sample {i} (t = {i * SAMPLE_TIME_S:g} s) {balance.label}: residual "
                    f"{residual[i]:.3g} kg/s = {relative:.3g} of the run's max pump mass flow {run.scale:.4g} kg/s "
                    f"(tolerance {tolerance:.3g} kg/s)"
                )
    nonfinite = []
    if first_nonfinite is not None:
        nonfinite.append(f"/signals {first_nonfinite} ({nonfinite_runs} of {n_runs} runs with non-finite values)")
    notes = "".join(f"; {reason} in {len(runs)} runs" for reason, runs in skipped.items())
    if n_runs > checked_runs:
        notes += f"; {n_runs - checked_runs} runs with non-finite values not checked"
    if failures:
        conservation = Check("conservation", False, _failed("conservation", failures).detail + notes)
    elif checked_runs == 0:
        conservation = Check("conservation", False, "no run could be checked" + notes)
    else:
        _, residual, relative = worst
        conservation = Check(
            "conservation",
            True,
            f"up to {n_balances} mass balances per run in {checked_runs} runs, worst residual {residual:.2g} kg/s "
            f"= {relative:.2g} of the run's max pump mass flow (tolerance {CONSERVATION_RTOL:g} of it "
            f"+ {CONSERVATION_ATOL_KG_S:g} kg/s)" + notes,
        )
    return _Scan(nonfinite, drop_problems, conservation)


def _balances_for(dropped: str | None, skipped: dict[str, list[int]], run: int) -> list[_Balance]:
    """The balances a run's logged signals support; a sensor-drop fault's zeroed signal is left out."""
    if dropped is None:
        return [_NODE_P, *_CHAIN]
    usable = [b for b in (_NODE_P, *_CHAIN) if dropped not in b.needs()]
    if _NODE_P not in usable and dropped not in _NODE_P_AT_F.needs():
        usable.insert(0, _NODE_P_AT_F)
    for b in (_NODE_P, *_CHAIN):
        if b not in usable:
            how = "read with Flow_Engine2" if b is _NODE_P and _NODE_P_AT_F in usable else "skipped"
            skipped.setdefault(f"{how} '{b.label}' ({dropped} logged as 0)", []).append(run)
    return usable


# --- manifest -------------------------------------------------------------------------------------


def load_manifest(path: str | os.PathLike) -> dict:
    """Read and check a suite manifest (JSON, schema fuelsim-suite-manifest v1); SchemaError if malformed."""
    path = Path(path)
    try:
        if path.stat().st_size > _MAX_MANIFEST_BYTES:
            raise ValueError(f"{path.stat().st_size} bytes, a manifest has a few kB")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise SchemaError(f"{path}: not a readable JSON manifest ({exc})") from None
    problems = manifest_problems(data)
    if problems:
        more = f" (and {len(problems) - _MAX_PROBLEMS} more)" if len(problems) > _MAX_PROBLEMS else ""
        raise SchemaError(f"{path}: malformed manifest: {'; '.join(problems[:_MAX_PROBLEMS])}{more}")
    return data


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return _is_int(value) or (isinstance(value, float) and math.isfinite(value))


_TOP_FIELDS = {"fuelsim_version": str, "seed": _is_int, "runs": _is_int, "datasets": list}
_ENTRY_FIELDS = {
    "file": str,
    "fault": str,
    "fault_id": _is_int,
    "runs": _is_int,
    "seed": _is_int,
    "sha256": str,
    "schema_version": _is_int,
    "fuelsim_version": str,
    "wall_time_s": _is_number,
}


def _field_problems(obj: dict, fields: dict, where: str) -> list[str]:
    problems = []
    for key, kind in fields.items():
        if key not in obj:
            problems.append(f"{where}: missing {key!r}")
        elif not (isinstance(obj[key], kind) if isinstance(kind, type) else kind(obj[key])):
            problems.append(f"{where}: {key!r} = {obj[key]!r} has the wrong type")
    return problems


def manifest_problems(data) -> list[str]:
    """What is wrong with a parsed manifest (empty list: well formed)."""
    if not isinstance(data, dict):
        return [f"top level is {type(data).__name__}, not an object"]
    if data.get("schema") != MANIFEST_SCHEMA:
        return [f"schema {data.get('schema')!r}, expected {MANIFEST_SCHEMA!r}"]
    if data.get("version") != MANIFEST_VERSION or not _is_int(data.get("version")):
        return [f"version {data.get('version')!r}, this fuelsim reads {MANIFEST_VERSION}"]
    problems = _field_problems(data, _TOP_FIELDS, "manifest")
    seen = set()
    for k, entry in enumerate(data.get("datasets") if isinstance(data.get("datasets"), list) else []):
        where = f"datasets[{k}]"
        if not isinstance(entry, dict):
            problems.append(f"{where} is {type(entry).__name__}, not an object")
            continue
        entry_problems = _field_problems(entry, _ENTRY_FIELDS, where)
        problems += entry_problems
        if entry_problems:
            continue
        if not entry["file"] or Path(entry["file"]).name != entry["file"]:
            problems.append(f"{where}: file {entry['file']!r} is not a plain file name")
        if entry["file"] in seen:
            problems.append(f"{where}: file {entry['file']!r} is listed twice")
        seen.add(entry["file"])
        if not _SHA256.fullmatch(entry["sha256"]):
            problems.append(f"{where}: sha256 {entry['sha256']!r} is not 64 hex digits")
        if _catalogue_fault(entry["fault_id"], entry["fault"]) is None:
            problems.append(f"{where}: fault {entry['fault']!r} / fault_id {entry['fault_id']} is not a catalogue pair")
        if entry["runs"] < 1 or entry["seed"] < 0 or entry["wall_time_s"] < 0:
            problems.append(f"{where}: runs, seed or wall_time_s out of range")
        healthy = entry.get("healthy_runs", 0)  # optional (docs/data_schema.md section 7 lists it)
        if not _is_int(healthy) or not 0 <= healthy <= entry["runs"]:
            problems.append(f"{where}: healthy_runs {healthy!r} is not a count of runs 0 ... {entry['runs']}")
    return problems


def _manifest_check(path: Path, manifest: str | os.PathLike | None, attrs: dict | None) -> Check | None:
    if manifest is None:
        beside = path.parent / MANIFEST_NAME
        if not beside.is_file():
            return None
        manifest = beside
    try:
        data = load_manifest(manifest)
    except SchemaError as exc:
        return Check("manifest", False, str(exc))
    entry = next((e for e in data["datasets"] if e["file"] == path.name), None)
    if entry is None:
        return Check("manifest", False, f"{manifest} has no entry for {path.name}")
    try:
        digest = sha256_file(path)
    except OSError as exc:
        return Check("manifest", False, f"cannot read {path} for its sha256 ({exc.strerror or exc})")
    problems = []
    if digest != entry["sha256"].lower():
        problems.append(f"sha256 {digest} differs from {entry['sha256']} in {manifest}")
    if attrs is not None:
        for key, attr in (("fault", "fault"), ("fault_id", "fault_id"), ("runs", "n_runs"), ("seed", "seed"),
                          ("healthy_runs", "healthy_runs"), ("schema_version", "schema_version"),
                          ("fuelsim_version", "fuelsim_version")):  # fmt: skip
            if key in entry and attrs.get(attr) != entry[key]:
                problems.append(f"{key} {entry[key]!r} in {manifest}, the file's {attr} attribute {attrs.get(attr)!r}")
    if problems:
        return _failed("manifest", problems)
    return Check("manifest", True, f"sha256 {digest[:16]}... and attributes match {manifest}")
