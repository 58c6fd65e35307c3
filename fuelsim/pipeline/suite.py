"""The full benchmark suite: the reference's ten datasets (healthy + nine faults) and a manifest.

Fault files open with healthy runs in the reference's proportion (50 of 1000). Each dataset gets
its own seed derived from the suite seed and its fault id, so no run is shared
between files (the healthy runs that open a fault file are not copies of the healthy file's runs).
`manifest.json` lists every finished file with its sha256 and is rewritten atomically after each
one, so an interrupted suite keeps what it finished; `resume=True` skips files whose checksum
matches and continues incomplete ones from their last checkpoint.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fuelsim import __version__
from fuelsim.errors import OutputError
from fuelsim.faults.catalogue import FAULTS, Fault
from fuelsim.files import sha256_file
from fuelsim.io import schema
from fuelsim.io.manifest import MANIFEST_NAME, empty_manifest, read_manifest, write_manifest
from fuelsim.pipeline.generate import DatasetRequest, Execution, generate_dataset
from fuelsim.pipeline.runs import DEFAULT_HEALTHY_RUNS

REFERENCE_RUNS = 1000


def dataset_seed(suite_seed: int, fault: Fault) -> int:
    """The seed of one dataset of the suite (independent streams per fault file)."""
    state = np.random.SeedSequence([int(suite_seed), 1_000_003, fault.id]).generate_state(1, dtype=np.uint64)
    return int(state[0] >> np.uint64(1))  # below 2^63, as dataset seeds must be


def healthy_runs(fault: Fault, runs: int) -> int | None:
    """Healthy runs opening a fault file: the reference's 50 in 1000, in proportion for other sizes."""
    return None if fault.id == 0 else round(runs * DEFAULT_HEALTHY_RUNS / REFERENCE_RUNS)


def generate_suite(
    folder: str | os.PathLike,
    runs: int = 1000,
    seed: int = 0,
    resume: bool = False,
    overwrite: bool = False,
    execution: Execution | None = None,
    progress: Callable[[Fault, int, int], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> dict:
    """Generate (or finish) the ten datasets in `folder` and return the manifest.

    `progress(fault, runs_done_increment, runs_total)` is called as runs finish.
    """
    folder = Path(folder)
    requests = [
        DatasetRequest(fault=f, runs=runs, seed=dataset_seed(seed, f), healthy_runs=healthy_runs(f, runs))
        for f in FAULTS
    ]
    targets = [folder / f"{f.name}.h5" for f in FAULTS]
    existing = [p.name for p in [*targets, folder / MANIFEST_NAME] if p.exists()]
    if existing and not (resume or overwrite):
        raise OutputError(f"{folder} already holds {', '.join(existing)}; pass --resume or --overwrite")
    folder.mkdir(parents=True, exist_ok=True)
    fault_names = [f.name for f in FAULTS]
    manifest = read_manifest(folder, fault_names) if resume else empty_manifest()
    if resume and (manifest.get("runs", runs) != runs or manifest.get("seed", seed) != seed):
        raise OutputError(
            f"{folder / MANIFEST_NAME} is for --runs {manifest.get('runs')} --seed {manifest.get('seed')}; "
            "resume with the same values or use --overwrite"
        )
    entries = {e.get("file"): e for e in manifest.get("datasets", []) if isinstance(e, dict)}
    manifest.update({"fuelsim_version": __version__, "seed": seed, "runs": runs})
    for request, target in zip(requests, targets, strict=True):
        entry = entries.get(target.name)
        if resume and entry and target.is_file() and sha256_file(target) == entry.get("sha256"):
            if progress is not None:
                progress(request.fault, runs, runs)
            continue
        start = time.perf_counter()
        generate_dataset(
            request,
            target,
            overwrite=True,
            command_line=f"fuelsim suite --runs {runs} --seed {seed}",
            progress=None if progress is None else (lambda n, f=request.fault: progress(f, n, runs)),
            execution=execution or Execution(),
            cancelled=cancelled,
            resume=resume,
        )
        entries[target.name] = {
            "file": target.name,
            "fault": request.fault.name,
            "fault_id": request.fault.id,
            "runs": runs,
            "healthy_runs": request.n_healthy,
            "seed": request.seed,
            "sha256": sha256_file(target),
            "schema_version": schema.SCHEMA_VERSION,
            "fuelsim_version": __version__,
            "wall_time_s": round(time.perf_counter() - start, 3),
        }
        manifest["datasets"] = [entries[t.name] for t in targets if t.name in entries]
        write_manifest(folder, manifest)
    return manifest
