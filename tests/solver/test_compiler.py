"""Compile once, cache by content, survive concurrent first use, fall back without a compiler."""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import time

import casadi as ca
import numpy as np
import psutil
import pytest
from conftest import needs_compiler

from fuelsim.errors import OutputError
from fuelsim.solver import compiler
from fuelsim.solver.c_sources import export_c_sources


def small_function(scale=2.0):
    x = ca.SX.sym("x", 3)
    return ca.Function("small", [x], [scale * ca.sin(x) + x**2])


@needs_compiler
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


@needs_compiler
def test_concurrent_first_use_yields_one_good_library(tmp_path):
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        paths = pool.map(_compile_in_child, [str(tmp_path)] * 2)
    assert paths[0] == paths[1]
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == [os.path.basename(paths[0])]
    assert float(ca.external("small", paths[0])(1.0)[0]) == pytest.approx(5 * np.sin(1.0) + 1.0)


def test_without_a_compiler_the_virtual_machine_runs_with_one_warning(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiler, "find_compiler", lambda: None)
    compiler._warn_no_compiler.cache_clear()
    with caplog.at_level("WARNING", logger="fuelsim"):
        result = compiler.compile_function(small_function())
        compiler.compile_function(small_function(3.0))
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "no C compiler found" in warnings[0] and "\n" not in warnings[0]
    assert result.library is None and result.function.name() == "small"
    assert list(tmp_path.iterdir()) == []


@needs_compiler
def test_second_cli_invocation_does_not_recompile(tmp_path):
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(tmp_path / "cache")}
    exe = os.path.join(os.path.dirname(sys.executable), "fuelsim")
    runs = [
        subprocess.run(
            [exe, "-v", "run", "--runs", "1", "--jobs", "1", "--out", str(tmp_path / f"{k}.h5")],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )  # fmt: skip
        for k in range(2)
    ]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert "compiled trapezoid_run_robust in" in runs[0].stderr
    assert "compiled" not in runs[1].stderr and "loaded trapezoid_run_robust from the cache" in runs[1].stderr


def test_export_writes_compilable_sources_and_a_readme(tmp_path):
    out = tmp_path / "c"
    paths = export_c_sources(out)
    names = {p.name for p in out.iterdir()}
    assert {"dae.c", "dae.h", "signals.c", "trapezoid_run_robust.c", "README.md"} <= names
    readme = (out / "README.md").read_text()
    assert "pump_eta_vol [1]" in readme and "p_Combustion [Pa]" in readme
    with pytest.raises(OutputError, match="not empty"):
        export_c_sources(out)
    assert len(paths) == 4


@needs_compiler
def test_exported_sources_compile(tmp_path):
    out = tmp_path / "c"
    export_c_sources(out)
    for name in ("dae", "signals"):
        subprocess.run(
            [
                compiler.find_compiler(),
                *compiler.FLAGS,
                str(out / f"{name}.c"),
                "-o",
                str(tmp_path / f"{name}.so"),
                "-lm",
            ],
            check=True,
        )
        assert ca.external(name, str(tmp_path / f"{name}.so")).n_in() == 4


def test_cache_info_and_clear_keep_what_this_fuelsim_uses(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from fuelsim.cli import app
    from fuelsim.model.circuit import REFERENCE
    from fuelsim.solver.trapezoid import TrapezoidOptions, TrapezoidSolver

    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    used = TrapezoidSolver.cached_libraries(REFERENCE, TrapezoidOptions()) if compiler.find_compiler() else []
    for path in [*used, tmp_path / "trapezoid_run_robust-0123456789abcdef0123.so", tmp_path / "old-1.so"]:
        path.write_bytes(b"\0" * 1000)
    info = CliRunner().invoke(app, ["cache", "info"])
    assert info.exit_code == 0 and str(tmp_path) in info.output
    assert re.search(rf"{len(used) + 2} \([0-9] kB\), {len(used)} used by this fuelsim, 2 stale", info.output)
    cleared = CliRunner().invoke(app, ["cache", "clear", "--stale"])
    assert cleared.exit_code == 0 and "removed 2 libraries" in cleared.output
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in used)
    assert CliRunner().invoke(app, ["cache", "clear"]).output.startswith(f"removed {len(used)} libraries")
    assert list(tmp_path.iterdir()) == []


def test_cache_info_counts_the_libraries_of_a_physics_model_as_used(tmp_path, monkeypatch):
    # They were "stale" (and `cache clear --stale` deleted them): cache info knew the reference only.
    from fuelsim import api
    from fuelsim.solver.backends import physics_model
    from fuelsim.solver.trapezoid import TrapezoidOptions, TrapezoidSolver

    if compiler.find_compiler() is None:
        pytest.skip("needs a C compiler (gcc, cc or $CC)")
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    used = [
        *TrapezoidSolver.cached_libraries(physics_model(("drive",)), TrapezoidOptions()),
        *TrapezoidSolver.cached_libraries(physics_model(("temperature", "cavitation")), TrapezoidOptions()),
    ]
    for path in [*used, tmp_path / "trapezoid_run_robust-0123456789abcdef0123.so"]:
        path.write_bytes(b"\0" * 1000)
    entries = {entry.path.name: in_use for entry, in_use in api.cache_info()["entries"]}
    assert entries == {**{p.name: True for p in used}, "trapezoid_run_robust-0123456789abcdef0123.so": False}


def test_a_changed_model_never_loads_the_old_library():
    from fuelsim.model.circuit import REFERENCE, build_circuit
    from fuelsim.model.declaration import Sensor
    from fuelsim.solver.trapezoid import TrapezoidOptions, TrapezoidSolver

    def extra_sensor(b):
        b.output("RPM_Twice", "rad/s", 2 * b.variable("motor_speed"), "test", Sensor("input", source="motor_speed"))

    if compiler.find_compiler() is None:
        pytest.skip("needs a C compiler (gcc, cc or $CC)")
    reference = TrapezoidSolver.cached_libraries(REFERENCE, TrapezoidOptions())
    variant = TrapezoidSolver.cached_libraries(build_circuit(extra_sensor), TrapezoidOptions())
    assert reference[0] != variant[0] and reference[0].name.startswith("trapezoid_run_robust-")


# --- a compile cache that verifies what it loads (issue 19) -----------------------------------------
# A truncated library was a SIGBUS on every run until the cache was cleared; an empty or random one,
# or another library copied over it, a RuntimeError traceback; a read-only cache folder, a cache
# path that is a file or /proc/x, an OSError traceback; and gcc outlived a killed command.


def _built(scale=2.0):
    """The library of `small_function(scale)`, built into the cache but not loaded here (damaging a
    library this process has mapped would crash it, whatever fuelsim does)."""
    function = small_function(scale)
    write = lambda folder: compiler.write_c_source(function, folder)  # noqa: E731
    return compiler.cached_library("small", [function.serialize()], write, compiler.find_compiler())[0]


def _damage(library, how):
    if how == "truncated":
        os.truncate(library, 10_000)
    elif how == "empty":
        library.write_bytes(b"")
    elif how == "random":
        library.write_bytes(os.urandom(50_000))
    else:  # another library copied over it
        library.write_bytes(_built(7.0).read_bytes())


DAMAGED_CHILD = """
import json, logging
import casadi as ca
from fuelsim.solver import compiler

def small_function(scale=2.0):  # as in the test module
    x = ca.SX.sym("x", 3)
    return ca.Function("small", [x], [scale * ca.sin(x) + x**2])

messages = []
handler = logging.Handler()
handler.emit = lambda record: messages.append(record.getMessage())
logging.getLogger("fuelsim").addHandler(handler)
again = compiler.compile_function(small_function())
value = float(again.function(1.0)[0])
trusted = compiler.compile_function(small_function()).cache_hit
print(json.dumps([messages, again.cache_hit, str(again.library), value, trusted]))
"""


@needs_compiler
@pytest.mark.parametrize("how", ["truncated", "empty", "random", "another library"])
def test_a_damaged_library_is_rebuilt_once_with_a_message(tmp_path, monkeypatch, how):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    library = _built()
    _damage(library, how)
    # loaded in a child: a damaged library loaded unchecked kills the process (SIGBUS)
    child = subprocess.run([sys.executable, "-c", DAMAGED_CHILD], capture_output=True, text=True, timeout=300)
    assert child.returncode == 0, child.stderr[-2000:]
    messages, hit, rebuilt, value, trusted = json.loads(child.stdout)
    assert len(messages) == 1 and "\n" not in messages[0], messages
    assert f"{library.name} is damaged" in messages[0] and "rebuilding it" in messages[0]
    assert not hit and rebuilt == str(library) and trusted
    assert value == pytest.approx(2 * np.sin(1.0) + 1.0)


@needs_compiler
def test_a_library_without_its_recorded_digest_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    first = compiler.compile_function(small_function())
    compiler.digest_path(first.library).unlink()
    assert not compiler.compile_function(small_function()).cache_hit
    assert compiler.compile_function(small_function()).cache_hit


def _cached_run_library(cache):
    """The run library of the default back-end, copied with its digest into a new private cache."""
    cache.mkdir()
    return _cached_run_library_into(cache)


def _cached_run_library_into(cache):
    from fuelsim.model.circuit import REFERENCE
    from fuelsim.solver.trapezoid import TrapezoidOptions, TrapezoidSolver

    TrapezoidSolver(REFERENCE, TrapezoidOptions())  # built in the usual cache if it was not yet
    for library in TrapezoidSolver.cached_libraries(REFERENCE, TrapezoidOptions()):
        if not library.exists():  # the varying run's, where no run of this cache needed it yet
            continue
        for path in (library, compiler.digest_path(library)):
            (cache / path.name).write_bytes(path.read_bytes())
    return cache / TrapezoidSolver.cached_libraries(REFERENCE, TrapezoidOptions())[0].name


@needs_compiler
def test_a_truncated_run_library_is_rebuilt_not_a_crash(tmp_path):
    library = _cached_run_library(tmp_path / "cache")
    os.truncate(library, 10_000)
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(tmp_path / "cache")}
    exe = os.path.join(os.path.dirname(sys.executable), "fuelsim")
    result = subprocess.run([exe, "run", "--runs", "1", "--jobs", "1", "--out", str(tmp_path / "x.h5")],
                            capture_output=True, text=True, env=env, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr  # not 135 (SIGBUS) as before
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "is damaged" in lines[0] and "rebuilding it" in lines[0], lines
    assert library.stat().st_size > 10_000 and compiler.library_problem(library) is None


@needs_compiler
def test_a_verified_library_that_does_not_load_is_rebuilt_once_then_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path))
    compiler.compile_function(small_function())
    real, calls = ca.external, []

    def external(name, path, *options):
        calls.append(path)
        raise RuntimeError("Error in Function::Function for 'small'\n  dlopen: cannot load")

    monkeypatch.setattr(compiler.ca, "external", external)
    with pytest.raises(compiler.CompileError, match=r"cannot load .*small-.*\.so.*dlopen: cannot load"):
        compiler.compile_function(small_function())
    assert len(calls) == 2  # the cached library, then the rebuilt one: never a loop
    monkeypatch.setattr(compiler.ca, "external", real)


def _run_with_cache(tmp_path, cache):
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(cache)}
    exe = os.path.join(os.path.dirname(sys.executable), "fuelsim")
    return subprocess.run([exe, "run", "--runs", "1", "--jobs", "1", "--out", str(tmp_path / "x.h5")],
                          capture_output=True, text=True, env=env, timeout=600)  # fmt: skip


@needs_compiler
@pytest.mark.parametrize("where", ["a file", "under /proc", "read-only"])
def test_a_cache_folder_that_cannot_hold_a_build_is_one_line(tmp_path, read_only_dir, where):
    cache = {"a file": tmp_path / "cachefile", "under /proc": "/proc/fuelsim-cache", "read-only": read_only_dir}[where]
    if where == "a file":
        cache.write_text("not a folder")
    result = _run_with_cache(tmp_path, cache)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "FUELSIM_CACHE_DIR" in lines[0], lines
    assert not (tmp_path / "x.h5").exists()


SLOW_COMPILER = """#!/bin/sh
case "$1" in --version) echo "slow-cc 1.0"; exit 0;; esac
echo $$ > {pidfile}
exec sleep 120
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_the_compiler_dies_with_its_command_and_leaves_no_build_folder(tmp_path, sig):
    cc = tmp_path / "slow-cc"
    cc.write_text(SLOW_COMPILER.format(pidfile=tmp_path / "cc.pid"))
    cc.chmod(0o755)
    cache = tmp_path / "cache"
    env = {**os.environ, "FUELSIM_CACHE_DIR": str(cache), "CC": str(cc)}
    exe = os.path.join(os.path.dirname(sys.executable), "fuelsim")
    proc = subprocess.Popen([exe, "run", "--runs", "1", "--jobs", "1", "--out", str(tmp_path / "x.h5")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (tmp_path / "cc.pid").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    pid = int((tmp_path / "cc.pid").read_text())
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert "Traceback" not in stderr
    deadline = time.monotonic() + 5  # like every child of fuelsim: gone within seconds
    while psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
        assert time.monotonic() < deadline, "the compiler outlived its command"
        time.sleep(0.05)
    while list(cache.glob(".build-*")):
        assert time.monotonic() < deadline + 5, "a .build-* folder was left"
        time.sleep(0.05)


@needs_compiler
def test_a_read_only_cache_of_verified_libraries_is_used(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(cache)]).returncode != 0:
        pytest.skip("mounting a tmpfs needs root here")
    try:
        _cached_run_library_into(cache)
        assert subprocess.run(["mount", "-o", "remount,ro", str(cache)]).returncode == 0
        result = _run_with_cache(tmp_path, cache)
        assert result.returncode == 0 and result.stderr == "", result.stderr
    finally:
        subprocess.run(["umount", "-l", str(cache)], check=True)


def test_a_failing_compiler_is_one_line_naming_it(tmp_path, monkeypatch):
    cc = tmp_path / "bad-cc"
    cc.write_text('#!/bin/sh\ncase "$1" in --version) echo "bad-cc 1"; exit 0;; esac\necho "x.c:1: error: one" >&2\n'
                  'echo "x.c:2: error: two" >&2\nexit 1\n')  # fmt: skip
    cc.chmod(0o755)
    monkeypatch.setenv("FUELSIM_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    with pytest.raises(compiler.CompileError) as failed:
        compiler.compile_function(small_function())
    message = str(failed.value)
    assert "\n" not in message and f"with {cc} failed" in message and "error: one x.c:2: error: two" in message
    assert [p.name for p in (tmp_path / "cache").iterdir()] == []  # no build folder left
