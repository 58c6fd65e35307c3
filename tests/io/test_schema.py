"""HDF5 layout v1: round trip, atomic write, rejection of files that are not complete v1 datasets."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from fuelsim.errors import OutputError, SchemaError
from fuelsim.io import schema as v1
from fuelsim.io.reader import read_dataset


def layout(n_samples=11, params=("pump_eta_vol", "injector_area")):
    return v1.Layout(
        time_s=np.arange(n_samples) * 0.005,
        signal_names=("a", "b", "c"),
        signal_units=("Pa", "m^3/s", "1"),
        uid1=np.array(["idle"] * n_samples),
        uid2=np.array(["slow1"] * (n_samples - 1) + ["fast"]),
        parameter_names=params,
        parameter_units=("1", "m^2"),
        health_names=("motor", "sensor", "pump", "prv", "fmu", "bypass_valve", "reservoir"),
    )


def write(path, n_runs=3, commit=True, **kw):
    rng = np.random.default_rng(1)
    signals = rng.standard_normal((n_runs, 11, 3))
    with v1.DatasetWriter(path, n_runs, layout(), {"n_runs": n_runs, "fault": "x"}, **kw) as w:
        for i in range(n_runs):
            health = np.ones(7, bool)
            health[2] = i == 0
            w.write_run(i, signals[i], 0 if i == 0 else 4, "healthy" if i == 0 else "pump_leakage", health,
                        [0.9, 2.5e-5], np.uint64(2**63 + i))  # fmt: skip
        if commit:
            w.commit()
    return signals


def test_round_trip(tmp_path):
    path = tmp_path / "d.h5"
    signals = write(path)
    d = read_dataset(path)
    assert np.array_equal(d.signals, signals)
    assert d.signal_names == ["a", "b", "c"] and d.signal_units == ["Pa", "m^3/s", "1"]
    assert d.fault_name == ["healthy", "pump_leakage", "pump_leakage"] and list(d.fault_id) == [0, 4, 4]
    assert d.health.dtype == bool and d.health[0].all() and not d.health[1, 2]
    assert d.uid2[-1] == "fast" and d.seeds.dtype == np.uint64 and d.seeds[1] == 2**63 + 1
    assert d.param_names == ["pump_eta_vol", "injector_area"] and d.params.shape == (3, 2)
    assert d.attrs["schema"] == "fuelsim-dataset" and d.attrs["schema_version"] == 1 and d.attrs["complete"]
    with h5py.File(path) as f:
        assert f["signals"].chunks == (1, 11, 3) and f["signals"].compression == "gzip"
    assert list(tmp_path.iterdir()) == [path]  # no temporary left


def test_an_interrupted_write_leaves_nothing(tmp_path):
    path = tmp_path / "d.h5"
    with pytest.raises(RuntimeError), v1.DatasetWriter(path, 2, layout(), {"n_runs": 2}) as w:
        w.write_run(0, np.zeros((11, 3)), 0, "healthy", np.ones(7, bool), [0.9, 2.5e-5], 1)
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_commit_refuses_missing_runs(tmp_path):
    path = tmp_path / "d.h5"
    with (
        pytest.raises(SchemaError, match="1 of 2 runs were not written"),
        v1.DatasetWriter(path, 2, layout(), {"n_runs": 2}) as w,
    ):
        w.write_run(0, np.zeros((11, 3)), 0, "healthy", np.ones(7, bool), [0.9, 2.5e-5], 1)
        w.commit()
    assert list(tmp_path.iterdir()) == []


def test_an_unwritable_place_is_one_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot write"):
        write(blocker / "d.h5")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda f: f.attrs.__setitem__("schema", "other"), "not a fuelsim dataset"),
        (lambda f: f.attrs.__setitem__("schema_version", 3), "schema version 3, this fuelsim reads 1 and 2"),
        (lambda f: f.attrs.__setitem__("complete", False), "incomplete dataset"),
        (lambda f: f.__delitem__("labels/health"), "missing dataset /labels/health"),
        (lambda f: f.attrs.__setitem__("n_runs", 5), "n_runs does not match"),
        (lambda f: (f.__delitem__("runs/seed"), f.create_dataset("runs/seed", data=np.zeros(2, np.uint64))),
         r"/runs/seed has shape \(2,\)"),
    ],
)  # fmt: skip
def test_malformed_files_are_rejected(tmp_path, damage, message):
    path = tmp_path / "d.h5"
    write(path)
    with h5py.File(path, "r+") as f:
        damage(f)
    with pytest.raises(SchemaError, match=message):
        read_dataset(path)


def test_truncated_and_foreign_files_are_rejected(tmp_path):
    path = tmp_path / "d.h5"
    write(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(SchemaError, match="d.h5"):
        read_dataset(path)
    text = tmp_path / "t.h5"
    text.write_text("t,p_Pump\n0,1\n")
    with pytest.raises(SchemaError, match="not a readable HDF5 file"):
        read_dataset(text)
    with pytest.raises(SchemaError, match="no such file"):
        read_dataset(tmp_path / "missing.h5")


def test_precompressed_chunks_read_back_exactly(tmp_path):
    path = tmp_path / "d.h5"
    rng = np.random.default_rng(5)
    signals = rng.standard_normal((2, 11, 3)) * 1e6
    with v1.DatasetWriter(path, 2, layout(), {"n_runs": 2}) as w:
        for i in range(2):
            chunk = v1.encode_signal_chunk(signals[i])
            assert len(chunk) < signals[i].nbytes + 64
            w.write_run(i, chunk, 0, "healthy", np.ones(7, bool), [0.9, 2.5e-5], i)
        w.commit()
    assert np.array_equal(read_dataset(path).signals, signals)
