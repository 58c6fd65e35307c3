"""Compile once, cache by content, survive concurrent first use, fall back without a compiler."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from fuelsim.codegen import compiler
from fuelsim.codegen.export import export_c_sources
from fuelsim.errors import OutputError


def small_function(scale=2.0):
    x = ca.SX.sym("x", 3)
    return ca.Function("small", [x], [scale * ca.sin(x) + x**2])


def test_cache_hit_and_key(tmp_path, monkeypatch):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    first = compiler.compile_function(small_function())
    second = compiler.compile_function(small_function())
    other = compiler.compile_function(small_function(3.0))
    assert not first.cache_hit and second.cache_hit and not other.cache_hit
    assert first.library == second.library != other.library
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == sorted(
        [first.library.name, other.library.name]
    )
    x = np.array([0.1, -0.5, 2.0])
    np.testing.assert_allclose(
        np.asarray(second.function(x)).ravel(), np.asarray(small_function()(x)).ravel(), rtol=1e-15
    )


def _compile_in_child(cache):
    os.environ["FUELSIM_CACHE_DIR"] = cache
    return str(compiler.compile_function(small_function(5.0)).library)


def test_concurrent_first_use_yields_one_good_library(tmp_path):
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        paths = pool.map(_compile_in_child, [str(tmp_path)] * 2)
    assert paths[0] == paths[1]
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == [os.path.basename(paths[0])]
    assert float(ca.external("small", paths[0])(1.0)[0]) == pytest.approx(5 * np.sin(1.0) + 1.0)


def test_without_a_compiler_the_virtual_machine_runs_with_one_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "find_compiler", lambda: None)
    compiler._warn_no_compiler.cache_clear()
    with pytest.warns(RuntimeWarning, match="no C compiler found"):
        result = compiler.compile_function(small_function())
    assert result.library is None and result.function.name() == "small"
    assert list(tmp_path.iterdir()) == []


def test_second_cli_invocation_does_not_recompile(tmp_path):
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(tmp_path / "cache")}
    exe = os.path.join(os.path.dirname(sys.executable), "fuelsim")
    runs = [
        subprocess.run(
            [exe, "run", "--runs", "1", "--jobs", "1", "--out", str(tmp_path / f"{k}.h5")],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )  # fmt: skip
        for k in range(2)
    ]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert "compiled trapezoid_run_plain in" in runs[0].stderr
    assert "compiled" not in runs[1].stderr


def test_export_writes_compilable_sources_and_a_readme(tmp_path):
    out = tmp_path / "c"
    paths = export_c_sources(out)
    names = {p.name for p in out.iterdir()}
    assert {"dae.c", "dae.h", "signals.c", "trapezoid_run_robust.c", "README.md"} <= names
    readme = (out / "README.md").read_text()
    assert "pump_eta_vol [1]" in readme and "p_Combustion [Pa]" in readme
    cc = compiler.find_compiler()
    if cc:
        subprocess.run([cc, *compiler.FLAGS, str(out / "dae.c"), "-o", str(tmp_path / "dae.so"), "-lm"], check=True)
    with pytest.raises(OutputError, match="not empty"):
        export_c_sources(out)
    assert len(paths) == 4
