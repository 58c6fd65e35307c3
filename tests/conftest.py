"""Shared fixtures: one IDAS solver per session and a cache of simulated reference cases."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from reference_values import SAVED_PARAMETERS  # noqa: E402

from fuelsim.faults.catalogue import get_fault  # noqa: E402
from fuelsim.model.circuit import SIGNAL_NAMES  # noqa: E402
from fuelsim.model.inputs import NoiseMode  # noqa: E402
from fuelsim.pipeline.runs import plan_run, run_inputs  # noqa: E402
from fuelsim.solver.backends import get_solver  # noqa: E402
from fuelsim.solver.idas import IdasOptions

# The reference's parameter faults with the values their table uses (F4 at eta_vol = 0.80).
PARAMETER_FAULTS = {
    "pump_leakage": {"pump_eta_vol": 0.80},
    "pump_displacement": {},
    "prv_leakage": {},
    "fmu_orifice": {},
    "bypass_orifice": {},
    "high_boost_pressure": {},
}


@functools.lru_cache(maxsize=64)
def _simulate(fault: str, fixed: tuple, noise: str, seed: int, rtol: float, atol: float):
    plan = plan_run(0, seed, get_fault(fault), 0, dict(fixed), NoiseMode(noise))
    solver = get_solver(IdasOptions(rtol=rtol, atol=atol))
    inputs = run_inputs(plan)
    p = np.array(plan.parameters.model_vector())
    trajectory = solver.simulate(p, inputs)
    return plan, inputs, p, trajectory


def simulate_case(fault: str = "healthy", noise: str = "off", seed: int = 0, rtol=1e-4, atol=1e-6, **fixed):
    """(plan, inputs, p, trajectory) of one faulty run with the spec's saved parameters unless overridden."""
    values = {**SAVED_PARAMETERS, **PARAMETER_FAULTS.get(fault, {}), **fixed}
    return _simulate(fault, tuple(sorted(values.items())), noise, seed, rtol, atol)


def small_dataset(path, fault="pump_leakage", runs=2, seed=5, healthy_runs=1, jobs=1):
    """Write a small real dataset with the default (compiled) solver and return its path."""
    from fuelsim import api

    request = api.DatasetRequest(fault=get_fault(fault), runs=runs, seed=seed, healthy_runs=healthy_runs)
    return api.generate_dataset(request, path, execution=api.Execution(jobs=jobs))


def read_stored(path) -> dict:
    """A dataset read directly with h5py: the reference the API and export tests compare against."""
    import h5py

    with h5py.File(path, "r") as f:
        return {
            "time": f["time"][()],
            "signals": f["signals"][()],
            "names": [n.decode() if isinstance(n, bytes) else n for n in f["signals"].attrs["names"]],
            "health": f["labels/health"][()],
            "uid1": f["labels/UID1"].asstr()[()],
            "uid2": f["labels/UID2"].asstr()[()],
            "params": f["params"][()],
            "seeds": f["runs/seed"][()],
        }


def column(signals: np.ndarray, name: str) -> np.ndarray:
    return signals[:, SIGNAL_NAMES.index(name)]


@pytest.fixture(scope="session")
def healthy_case():
    return simulate_case("healthy")
