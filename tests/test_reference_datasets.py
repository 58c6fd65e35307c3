"""The reference datasets keep their contents: checksums of /signals, /params, the labels and the seeds.

tests/data/reference_checksums.json holds, per back-end and solver version, the digests of the ten
suite files of suite seed 0 at 20 runs with the default back-end, and of two IDAS runs per fault with
the same dataset seeds. The version-1 digests were recorded before the restructuring of issue 7,
which changed no bit of them; version 2 (one Newton solve per interval, the density law through
exp/log) changed the numbers, and the tests below hold version 2 within 1e-6 (trapezoid) and 1e-12
(IDAS) of version 1's values. Any further change of the numerics needs a new solver version, new
digests here, and the accuracy bound of tests/solver/test_trapezoid.py.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from fuelsim import api
from fuelsim.faults.catalogue import FAULTS
from fuelsim.pipeline.suite import dataset_seed, generate_suite
from fuelsim.solver.backends import backend
from fuelsim.solver.idas import IdasOptions

DATA = Path(__file__).parent / "data"
RECORDED = json.loads((DATA / "reference_checksums.json").read_text())
PREVIOUS = json.loads((DATA / "trapezoid_v1_samples.json").read_text())
PREVIOUS_IDAS = json.loads((DATA / "idas_v1_samples.json").read_text())
CONTENT = ("signals", "params", "labels/fault_id", "labels/fault_name", "labels/health", "labels/UID1", "labels/UID2",
           "runs/seed")  # fmt: skip


def digests(path: Path) -> dict:
    """sha256 prefix of each content dataset's values (strings joined by newlines), and the parameter names."""
    out = {}
    with h5py.File(path) as f:
        for key in CONTENT:
            node = f[key]
            values = node.asstr()[()] if h5py.check_string_dtype(node.dtype) else node[()]
            raw = "\n".join(values.tolist()).encode() if values.dtype.kind in "OU" else np.ascontiguousarray(values)
            out[key] = hashlib.sha256(raw if isinstance(raw, bytes) else raw.tobytes()).hexdigest()[:16]
        out["param_names"] = [n.decode() if isinstance(n, bytes) else str(n) for n in f["params"].attrs["names"]]
    return out


@pytest.fixture(scope="module")
def trapezoid_suite(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reference")
    generate_suite(folder, runs=20, seed=0)
    return folder


def recorded(name: str, fault: str) -> dict:
    return RECORDED[name][f"v{backend(name).version}"][fault]


@pytest.mark.parametrize("fault", [f.name for f in FAULTS])
def test_default_back_end_reproduces_the_recorded_suite(trapezoid_suite, fault):
    assert digests(trapezoid_suite / f"{fault}.h5") == recorded("trapezoid", fault)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_idas_reproduces_the_recorded_runs(tmp_path, fault):
    request = api.DatasetRequest(
        fault=fault,
        runs=2,
        seed=dataset_seed(0, fault),
        healthy_runs=None if fault.id == 0 else 1,
        solver=IdasOptions(),
    )
    path = api.generate_dataset(request, tmp_path / f"{fault.name}.h5")
    assert digests(path) == recorded("idas", fault.name)
    with h5py.File(path) as f:
        y = f["signals"][PREVIOUS_IDAS["run"]][PREVIOUS_IDAS["sample_index"]]
    assert worst_relative(y, PREVIOUS_IDAS["values"][fault.name]) <= 1e-12


def worst_relative(y: np.ndarray, before) -> float:
    """Largest relative difference per sample, with a floor of 1e-6 of each signal's range (zero crossings)."""
    before = np.array(before)
    floor = 1e-6 * np.maximum(np.abs(before).max(axis=0), 1e-300)
    return float((np.abs(y - before) / np.maximum(np.abs(before), floor)).max())


@pytest.mark.parametrize("fault", [f.name for f in FAULTS])
def test_default_back_end_stays_within_1e6_of_its_first_version(trapezoid_suite, fault):
    # Run 1 (faulty) of each suite file, sampled as the first trapezoid version wrote it.
    with h5py.File(trapezoid_suite / f"{fault}.h5") as f:
        y = f["signals"][PREVIOUS["run"]][PREVIOUS["sample_index"]]
    assert worst_relative(y, PREVIOUS["values"][fault]) <= 1e-6
