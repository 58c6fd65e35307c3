"""A given seed reproduces a dataset bit for bit; each run depends only on the seed and its index."""

from __future__ import annotations

import h5py
import numpy as np

from fuelsim import api
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import get_solver

KEYS = ("time", "signals", "labels/fault_id", "labels/health", "params", "runs/seed")


def generate(path, seed, runs=3, fault="pump_leakage", noise=NoiseMode.independent):
    request = api.DatasetRequest(fault=get_fault(fault), runs=runs, seed=seed, healthy_runs=1, noise=noise)
    return api.generate_dataset(request, path)


def contents(path):
    with h5py.File(path) as f:
        return {k: f[k][()].tobytes() for k in KEYS}


def test_same_seed_same_bytes_other_seed_other_data(tmp_path):
    a, b, c = (generate(tmp_path / n, s) for n, s in (("a.h5", 7), ("b.h5", 7), ("c.h5", 8)))
    assert contents(a) == contents(b)
    assert contents(a)["signals"] != contents(c)["signals"]


def test_a_run_alone_equals_the_run_in_its_dataset(tmp_path):
    path = generate(tmp_path / "a.h5", 7)
    with h5py.File(path) as f:
        stored = f["signals"][2]
        seeds = f["runs/seed"][()]
    plan = plan_run(2, 7, get_fault("pump_leakage"), 1, {}, NoiseMode.independent)
    assert plan.seed == seeds[2] and len(set(seeds.tolist())) == 3
    assert np.array_equal(simulate_run(plan, get_solver()), stored)


def test_legacy_noise_is_the_same_in_every_run():
    plans = [plan_run(i, 1, get_fault("healthy"), 0, {}, NoiseMode.legacy) for i in range(2)]
    from fuelsim.pipeline.runs import run_inputs

    a, b = (run_inputs(p) for p in plans)
    ramp = run_inputs(plan_run(0, 1, get_fault("healthy"), 0, {}, NoiseMode.off)).speed_rad_s
    assert np.array_equal(a.speed_rad_s - ramp, b.speed_rad_s - ramp)
    assert plans[0].parameters != plans[1].parameters  # the parameter draws still differ per run
