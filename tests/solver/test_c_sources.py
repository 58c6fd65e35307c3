"""`fuelsim codegen --with-derivatives`: the run's adjoint as C that builds with plain gcc and gives
what fuelsim.casadi's compiled adjoint gives."""

from __future__ import annotations

import re
import subprocess

import numpy as np
from conftest import needs_compiler

from fuelsim import api
from fuelsim.casadi.graph import compiled_run
from fuelsim.faults.catalogue import HEALTHY
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.solver.compiler import find_compiler


@needs_compiler
def test_the_adjoint_example_builds_and_agrees_with_fuelsim_casadi(tmp_path):
    written = api.codegen(tmp_path / "c", with_derivatives=True)
    names = sorted(p.name for p in written)
    assert {"fuelsim_run_6001.c", "fwd1_fuelsim_run_6001.c", "adj1_fuelsim_run_6001.c", "adjoint_example.c"} <= set(
        names
    )
    folder = tmp_path / "c"
    assert "adj1_fuelsim_run_6001(p, x0, z_guess, U, out_y, out_v, adj_y" in (folder / "README.md").read_text()
    run, adjoint = (
        sorted(p.name for p in folder.glob(f"{n}*.c")) for n in ("fuelsim_run_6001", "adj1_fuelsim_run_6001")
    )
    assert len(run) == 5 and len(adjoint) == 5  # each a loop and its steps
    sources = ["adjoint_example.c", *run, *adjoint]
    subprocess.run([find_compiler(), "-O1", *sources, "-o", "adjoint_example", "-lm"], cwd=folder, check=True)
    out = subprocess.run(["./adjoint_example"], cwd=folder, capture_output=True, text=True, check=True).stdout
    printed = dict(re.findall(r"^(?:d/d )?(\S+) (\S+)$", out, re.MULTILINE))

    plan = plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.off)
    p = np.array(plan.parameters.model_vector())
    x0 = np.asarray(REFERENCE.initial_state(p)).ravel()
    u = run_inputs(plan).at_samples().T
    run = compiled_run(6001, False).external
    y, v = (np.array(a) for a in run(p, x0, np.zeros(REFERENCE.z.numel()), u))
    y_bar = np.zeros_like(y)
    y_bar[0, :] = 1e-6
    p_bar, x0_bar, _, _ = run.reverse(1)(p, x0, np.zeros(REFERENCE.z.numel()), u, y, v, y_bar, np.zeros_like(v))
    assert (
        float(printed["cost"]) == np.sum(y[0, :] * 1e-6)
        or abs(float(printed["cost"]) / np.sum(y[0] * 1e-6) - 1) < 1e-14
    )
    ours = np.array([float(printed[n]) for n in REFERENCE.parameter_names])
    np.testing.assert_allclose(ours, np.array(p_bar).ravel(), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(float(printed["x0[0]"]), float(x0_bar), rtol=1e-12)
    assert np.count_nonzero(ours) > 20  # the pump pressure depends on most parameters
