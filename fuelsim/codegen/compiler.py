"""Compile CasADi functions to C once and cache the shared library (docs/model.md section 6.4).

The cache key is a hash of the serialised function, the CasADi version, the compiler and its flags,
so a changed model, CasADi or flag set never loads a stale library. Builds go to a temporary file
that is renamed into place, so processes that compile at the same time cannot corrupt the cache.
Without a C compiler the function runs in CasADi's virtual machine, with one warning.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

FLAGS = ("-O3", "-fPIC", "-shared")
log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """$FUELSIM_CACHE_DIR, else $XDG_CACHE_HOME/fuelsim, else ~/.cache/fuelsim."""
    if os.environ.get("FUELSIM_CACHE_DIR"):
        return Path(os.environ["FUELSIM_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fuelsim"


def find_compiler() -> str | None:
    """$CC if set, else gcc, else cc: the first one on PATH."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@dataclass(frozen=True)
class CompiledFunction:
    """A function backed by a cached shared library (or the VM fallback), and how it was obtained."""

    function: ca.Function
    library: Path | None  # None: running in CasADi's virtual machine
    cache_hit: bool
    compile_seconds: float


def cache_key(function: ca.Function, compiler: str, flags: tuple[str, ...] = FLAGS) -> str:
    digest = hashlib.sha256()
    for part in (function.serialize(), ca.__version__, os.path.basename(compiler), " ".join(flags)):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()[:20]


def write_c_source(function: ca.Function, folder: Path) -> Path:
    """Generate `<name>.c` for `function` (and everything it calls) into `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": True})
    generator.add(function)
    generator.generate(str(folder) + os.sep)
    return folder / f"{function.name()}.c"


@functools.lru_cache(maxsize=1)
def _warn_no_compiler() -> None:
    warnings.warn(
        "no C compiler found (set CC or install gcc): fuelsim runs its model in CasADi's virtual machine, "
        "which is correct but much slower",
        RuntimeWarning,
        stacklevel=3,
    )


def compile_function(function: ca.Function, flags: tuple[str, ...] = FLAGS) -> CompiledFunction:
    """`function` as a compiled external, built at first use and then loaded from the cache."""
    compiler = find_compiler()
    if compiler is None:
        _warn_no_compiler()
        return CompiledFunction(function, None, False, 0.0)
    name = function.name()
    folder = cache_dir()
    library = folder / f"{name}-{cache_key(function, compiler, flags)}.so"
    if library.is_file():
        return CompiledFunction(ca.external(name, str(library)), library, True, 0.0)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
        source = write_c_source(function, Path(tmp))
        partial = Path(tmp) / library.name
        result = subprocess.run(
            [compiler, *flags, str(source), "-o", str(partial), "-lm"], capture_output=True, text=True
        )
        if result.returncode != 0:
            raise RuntimeError(f"compiling {name} with {compiler} failed:\n{result.stderr[-2000:]}")
        os.replace(partial, library)
    seconds = time.perf_counter() - start
    log.info("compiled %s in %.1f s (cached as %s)", name, seconds, library)
    return CompiledFunction(ca.external(name, str(library)), library, False, seconds)


def jit_options() -> dict | None:
    """CasADi JIT options for functions that cannot be generated whole (IDAS), or None without a compiler.

    CasADi compiles these in each process (about 0.3 s per integrator) into uniquely named temporary
    files under the cache's jit folder and removes them when the function is released.
    """
    compiler = find_compiler()
    if compiler is None:
        _warn_no_compiler()
        return None
    folder = cache_dir() / "jit"
    folder.mkdir(parents=True, exist_ok=True)
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"compiler": compiler, "flags": ["-O2"], "directory": str(folder) + os.sep},
    }
