"""The HDF5 dataset layout, version 1 (docs/data_schema.md): writer, structural check and opener.

The writer streams runs into a file under a temporary name beside the target and renames it only when
every run is written and the root attribute `complete` is set, so an interrupted run never leaves a
file that looks complete. The reader validates the schema name, version, shapes and dtypes before it
hands anything out.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from isal import isal_zlib

from fuelsim.errors import OutputError, SchemaError
from fuelsim.files import check_output_file
from fuelsim.io.attrs import decode_strings, plain

SCHEMA_NAME = "fuelsim-dataset"
SCHEMA_VERSION = 1
_STR = h5py.string_dtype("utf-8")
# Signals: byte shuffle then deflate level 1, one run per chunk (readable by any HDF5 tool).
_DEFLATE_LEVEL = 1
_COMPRESSION = {"compression": "gzip", "compression_opts": _DEFLATE_LEVEL, "shuffle": True}


def encode_signal_chunk(signals: np.ndarray) -> bytes:
    """One run's signals through the dataset's filter pipeline (shuffle, deflate), ready to write.

    Runs are compressed where they are simulated, in the worker processes, so the writing process
    only copies bytes; HDF5 decodes them like any chunk it compressed itself. ISA-L writes the same
    zlib stream format about ten times faster than zlib at level 1 (files ~8 % larger).
    """
    raw = np.ascontiguousarray(signals, dtype="<f8")
    shuffled = np.ascontiguousarray(raw.reshape(-1).view(np.uint8).reshape(-1, raw.itemsize).T)
    return isal_zlib.compress(shuffled, _DEFLATE_LEVEL)


@dataclass(frozen=True)
class Layout:
    """The fixed part of a dataset: time grid, signals, phase labels and per-run parameters."""

    time_s: np.ndarray
    signal_names: Sequence[str]
    signal_units: Sequence[str]
    uid1: np.ndarray
    uid2: np.ndarray
    parameter_names: Sequence[str]
    parameter_units: Sequence[str]
    health_names: Sequence[str]


# Attributes that describe how and when a file was made, not what it contains: a resumed file may
# differ from its first attempt in these.
VOLATILE_ATTRS = ("created_utc", "command_line", "complete", "committed_runs", "resumed")


REQUIRED_DATASETS = (
    "time",
    "signals",
    "labels/fault_id",
    "labels/fault_name",
    "labels/health",
    "labels/UID1",
    "labels/UID2",
    "params",
    "runs/seed",
)


def temporary_path(path: Path) -> Path:
    """Where a dataset is written until it is complete: hidden, beside the target, never 'complete'."""
    return path.with_name(f".{path.name}.partial")


class DatasetWriter:
    """Write one dataset run by run into a hidden temporary file; `commit()` makes it visible.

    `checkpoint(n)` flushes and records that runs 0..n-1 are safely on disk (`committed_runs`), so a
    run killed at any point can be resumed (`resume=True`) from the last checkpoint of a temporary
    file written for the same request. Leaving the context with an error deletes the temporary
    file; leaving it with KeyboardInterrupt keeps it for a later resume.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        n_runs: int,
        layout: Layout,
        attrs: Mapping,
        overwrite: bool = False,
        resume: bool = False,
    ):
        self.path = Path(path)
        check_output_file(self.path, overwrite)
        self._tmp = temporary_path(self.path)
        self.n_runs = n_runs
        self.committed = 0
        if resume and self._tmp.is_file():
            self._reopen(attrs)
            return
        try:
            self._file = h5py.File(self._tmp, "w", track_order=True)
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {exc}") from None
        try:
            self._create_layout(layout, attrs)
            self.checkpoint(0)
        except BaseException:  # including Ctrl-C: never leave a half-made layout behind
            self.abort()
            raise

    def _reopen(self, attrs: Mapping) -> None:
        """Continue a temporary file left by an interrupted run of the same request."""
        try:
            self._file = h5py.File(self._tmp, "r+")
        except OSError as exc:
            raise OutputError(f"cannot resume {self._tmp} ({exc}); delete it to start again") from None
        stored = self._file.attrs
        for key, value in attrs.items():
            if key in VOLATILE_ATTRS:
                continue
            if key not in stored or str(plain(stored[key])) != str(plain(value)):
                old = plain(stored.get(key))
                self._file.close()
                raise OutputError(
                    f"{self._tmp} was written for another request ({key}: {old!r}, now {plain(value)!r}); "
                    "delete it or rerun without --resume"
                )
        held = self._file["signals"].shape[0]
        if held != self.n_runs:
            self._file.close()
            raise OutputError(f"{self._tmp} holds {held} runs, not {self.n_runs}")
        self.committed = int(stored.get("committed_runs", 0))
        stored["resumed"] = int(stored.get("resumed", 0)) + 1

    def _create_layout(self, layout: Layout, attrs: Mapping) -> None:
        n_runs = self.n_runs
        f = self._file
        f.attrs.update({"schema": SCHEMA_NAME, "schema_version": SCHEMA_VERSION, "complete": False})
        f.attrs.update(dict(attrs))
        n_samples, n_signals = len(layout.time_s), len(layout.signal_names)
        t = f.create_dataset("time", data=np.asarray(layout.time_s, np.float64), track_times=False)
        t.attrs["units"] = "s"
        s = f.create_dataset(
            "signals",
            shape=(n_runs, n_samples, n_signals),
            dtype=np.float64,
            chunks=(1, n_samples, n_signals),
            track_times=False,
            **_COMPRESSION,
        )
        s.attrs["names"] = np.array(layout.signal_names, dtype=object).astype(_STR)
        s.attrs["units"] = np.array(layout.signal_units, dtype=object).astype(_STR)
        labels = f.create_group("labels", track_order=True)
        labels.create_dataset("fault_id", shape=(n_runs,), dtype=np.int16, track_times=False)
        labels.create_dataset("fault_name", shape=(n_runs,), dtype=_STR, track_times=False)
        h = labels.create_dataset("health", shape=(n_runs, len(layout.health_names)), dtype=bool, track_times=False)
        h.attrs["components"] = np.array(layout.health_names, dtype=object).astype(_STR)
        h.attrs["meaning"] = "True = nominal component"
        labels.create_dataset("UID1", data=np.asarray(layout.uid1, dtype=object), dtype=_STR, track_times=False)
        labels.create_dataset("UID2", data=np.asarray(layout.uid2, dtype=object), dtype=_STR, track_times=False)
        n_params = len(layout.parameter_names)
        prm = f.create_dataset("params", shape=(n_runs, n_params), dtype=np.float64, track_times=False)
        prm.attrs["names"] = np.array(layout.parameter_names, dtype=object).astype(_STR)
        prm.attrs["units"] = np.array(layout.parameter_units, dtype=object).astype(_STR)
        runs = f.create_group("runs")
        runs.create_dataset("seed", shape=(n_runs,), dtype=np.uint64, track_times=False)
        runs.create_dataset("written", shape=(n_runs,), dtype=bool, track_times=False)

    def write_run(self, index: int, signals, fault_id: int, fault_name: str, health, params, seed) -> None:
        """Store run `index`; `signals` is an (n_samples, n_signals) array or `encode_signal_chunk` bytes."""
        self.write_runs(index, [signals], [fault_id], [fault_name], [health], [params], [seed])

    def write_runs(self, start: int, signals, fault_ids, fault_names, health, params, seeds) -> None:
        """Store runs start, start + 1, ... (one entry of each sequence per run), one write per dataset."""
        d = self._datasets()
        stop = start + len(signals)
        chunks = d["signals"].id
        for k, run in enumerate(signals):
            if isinstance(run, bytes):
                chunks.write_direct_chunk((start + k, 0, 0), run, filter_mask=0)
            else:
                d["signals"][start + k] = run
        d["labels/fault_id"][start:stop] = np.asarray(fault_ids)
        d["labels/fault_name"][start:stop] = np.asarray(fault_names, dtype=object)
        d["labels/health"][start:stop] = np.asarray(health, dtype=bool)
        d["params"][start:stop] = np.asarray(params, dtype=np.float64).reshape(stop - start, -1)
        d["runs/seed"][start:stop] = np.asarray(seeds, dtype=np.uint64)
        d["runs/written"][start:stop] = True

    def _datasets(self) -> dict[str, h5py.Dataset]:
        """The datasets written per run, looked up once (path lookups cost more than small writes)."""
        if getattr(self, "_open_datasets", None) is None:
            keys = ("signals", "labels/fault_id", "labels/fault_name", "labels/health", "params", "runs/seed")
            self._open_datasets = {key: self._file[key] for key in (*keys, "runs/written")}
        return self._open_datasets

    def checkpoint(self, runs_done: int) -> None:
        """Flush, then record that runs 0..runs_done-1 are complete (a second flush makes that durable)."""
        self._file.flush()
        self._file.attrs["committed_runs"] = runs_done
        self._file.flush()
        self.committed = runs_done

    def commit(self) -> Path:
        """Mark the file complete and move it to its final name; fails if a run is missing."""
        written = self._file["runs/written"][()]
        if not written.all():
            raise SchemaError(f"{int((~written).sum())} of {self.n_runs} runs were not written")
        self._file.attrs["complete"] = True
        self._file.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._file.id.valid:
            self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._file.id.valid:
            return
        if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
            self._file.close()  # keep the checkpointed temporary file: `--resume` continues it
        else:
            self.abort()


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise SchemaError(message)


def names_and_units(dataset: h5py.Dataset) -> list[tuple[str, str]]:
    """The (name, unit) pairs of a dataset's columns, from its `names` and `units` attributes."""
    return list(zip(decode_strings(dataset.attrs["names"]), decode_strings(dataset.attrs["units"]), strict=True))


def validate(f: h5py.File) -> None:
    """Raise SchemaError unless `f` is a complete fuelsim dataset of this schema version."""
    name = f.filename
    schema = plain(f.attrs.get("schema"))
    _require(schema == SCHEMA_NAME, f"{name}: not a fuelsim dataset (schema attribute {schema!r})")
    version = plain(f.attrs.get("schema_version"))
    _require(version == SCHEMA_VERSION, f"{name}: schema version {version!r}, this fuelsim reads {SCHEMA_VERSION}")
    _require(bool(f.attrs.get("complete")), f"{name}: incomplete dataset (the run that wrote it did not finish)")
    for key in REQUIRED_DATASETS:
        _require(isinstance(f.get(key), h5py.Dataset), f"{name}: missing dataset /{key}")
    n_samples = f["time"].shape[0]
    _require(f["time"].shape == (n_samples,) and f["time"].dtype == np.float64, f"{name}: /time must be float64 (n,)")
    sig = f["signals"]
    _require(sig.ndim == 3 and sig.dtype == np.float64, f"{name}: /signals must be float64 (runs, samples, signals)")
    n_runs, n_sig = sig.shape[0], sig.shape[2]
    _require(sig.shape[1] == n_samples, f"{name}: /signals has {sig.shape[1]} samples, /time {n_samples}")
    _require(len(sig.attrs.get("names", ())) == n_sig, f"{name}: /signals attribute names does not match")
    _require(len(sig.attrs.get("units", ())) == n_sig, f"{name}: /signals attribute units does not match")
    _require(f.attrs.get("n_runs") == n_runs, f"{name}: attribute n_runs does not match /signals")
    _require("components" in f["labels/health"].attrs, f"{name}: /labels/health has no components attribute")
    for key, shape in (
        ("labels/fault_id", (n_runs,)),
        ("labels/fault_name", (n_runs,)),
        ("labels/health", (n_runs, len(f["labels/health"].attrs.get("components", ())))),
        ("labels/UID1", (n_samples,)),
        ("labels/UID2", (n_samples,)),
        ("runs/seed", (n_runs,)),
    ):
        _require(f[key].shape == shape, f"{name}: /{key} has shape {f[key].shape}, expected {shape}")
    _require(f["labels/health"].dtype == bool, f"{name}: /labels/health must be bool")
    _require(f["runs/seed"].dtype == np.uint64, f"{name}: /runs/seed must be uint64")
    prm = f["params"]
    _require(prm.ndim == 2 and prm.shape[0] == n_runs, f"{name}: /params must be (runs, parameters)")
    _require(len(prm.attrs.get("names", ())) == prm.shape[1], f"{name}: /params attribute names does not match")


def open_dataset(path: str | os.PathLike) -> h5py.File:
    """Open and validate a dataset for reading; SchemaError for anything that is not one."""
    path = Path(path)
    if not path.is_file():
        raise SchemaError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise SchemaError(f"{path}: not a readable HDF5 file ({exc})") from None
    try:
        validate(f)
    except SchemaError:
        f.close()
        raise
    except Exception as exc:  # a damaged file can fail anywhere inside h5py
        f.close()
        raise SchemaError(f"{path}: damaged dataset ({exc})") from None
    return f
