"""Parallel sweeps: the same file for any number of workers, batch size or executor."""

from __future__ import annotations

import h5py
import pytest

from fuelsim import api
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import get_fault
from fuelsim.io import schema as v1
from fuelsim.model.inputs import NoiseMode

KEYS = v1.REQUIRED_DATASETS
VOLATILE = {"created_utc", "command_line"}


def generate(path, **execution):
    request = api.DatasetRequest(fault=get_fault("fmu_orifice"), runs=5, seed=3, healthy_runs=2,
                                 noise=NoiseMode.independent)  # fmt: skip
    return api.generate_dataset(request, path, execution=api.Execution(**execution))


def contents(path):
    with h5py.File(path) as f:
        data = {k: f[k][()].tolist() if f[k].dtype == object else f[k][()].tobytes() for k in KEYS}
        attrs = {k: v for k, v in f.attrs.items() if k not in VOLATILE}
        chunks = [f["signals"].id.read_direct_chunk((i, 0, 0))[1] for i in range(f["signals"].shape[0])]
    return data, attrs, chunks


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return contents(generate(tmp_path_factory.mktemp("s") / "serial.h5", jobs=1, batch_size=8))


def test_two_workers_and_other_batch_sizes_write_identical_files(tmp_path, serial):
    for jobs, batch_size in ((2, 1), (2, 3)):
        path = generate(tmp_path / f"j{jobs}b{batch_size}.h5", jobs=jobs, batch_size=batch_size)
        assert contents(path) == serial, (jobs, batch_size)


def test_dask_local_cluster_writes_the_same_file(tmp_path, serial):
    pytest.importorskip("dask.distributed")
    path = generate(tmp_path / "dask.h5", jobs=2, batch_size=2, executor="dask")
    assert contents(path) == serial


@pytest.mark.parametrize(
    ("execution", "message"),
    [
        ({"jobs": 0}, r"jobs=0 is out of range"),
        ({"batch_size": 0}, r"batch-size=0 is out of range"),
        ({"executor": "mpi"}, r"executor 'mpi' is not one of"),
        ({"scheduler": "tcp://127.0.0.1:1"}, r"--scheduler needs --executor dask"),
    ],
)
def test_bad_execution_options(tmp_path, execution, message):
    with pytest.raises(ParameterError, match=message):
        generate(tmp_path / "x.h5", **execution)
    assert list(tmp_path.iterdir()) == []


def test_dask_scheduler_address_writes_the_same_file(tmp_path, serial):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        path = generate(tmp_path / "remote.h5", jobs=2, batch_size=3, executor="dask", scheduler=c.scheduler_address)
    assert contents(path) == serial


def test_unreachable_dask_scheduler_is_a_clear_error(tmp_path):
    pytest.importorskip("dask.distributed")
    with pytest.raises(ParameterError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        generate(tmp_path / "x.h5", executor="dask", scheduler="tcp://127.0.0.1:9")
    assert list(tmp_path.iterdir()) == []
