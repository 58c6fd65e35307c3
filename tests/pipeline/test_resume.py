"""Interrupted runs (Ctrl-C, kill -9) leave only a hidden, incomplete file that --resume finishes,
ending with the same data as an uninterrupted run."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from fuelsim.errors import OutputError, SchemaError
from fuelsim.io import schema as v1
from fuelsim.io.reader import read_dataset

EXE = os.path.join(os.path.dirname(sys.executable), "fuelsim")
ARGS = ["run", "--fault", "pump_leakage", "--runs", "120", "--healthy-runs", "10", "--seed", "5",
        "--batch-size", "4", "--jobs", "2"]  # fmt: skip


def fuelsim(*args, **kwargs):
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300, **kwargs)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "x.h5"
    assert fuelsim(*ARGS, "--out", str(out)).returncode == 0
    with h5py.File(out) as f:
        return {k: f[k][()] for k in ("signals", "params", "runs/seed", "labels/fault_id")}


def interrupt_midway(out, sig):
    """Start a run, wait until a few batches are on disk, then send `sig` to its whole process group."""
    partial = v1.temporary_path(out)
    proc = subprocess.Popen([EXE, *ARGS, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip
    for _ in range(2400):  # at most 2 minutes: until ~10 runs (0.6 MB each) have been written
        if partial.is_file() and partial.stat().st_size > 6e6:
            break
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=0.05)
        assert proc.returncode is None, proc.communicate()
    os.killpg(proc.pid, sig) if sig == signal.SIGKILL else proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    return proc.returncode, stderr, partial


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_interrupt_then_resume_gives_the_uninterrupted_data(tmp_path, uninterrupted, sig):
    out = tmp_path / "x.h5"
    code, stderr, partial = interrupt_midway(out, sig)
    if sig == signal.SIGINT:
        assert code == 130 and "--resume" in stderr and "Traceback" not in stderr
    else:
        assert code == -signal.SIGKILL
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == [partial.name]
    with pytest.raises(SchemaError, match="incomplete dataset"):
        read_dataset(partial)
    rejected = fuelsim("validate", str(partial))
    assert rejected.returncode == 1 and "FAIL  schema" in rejected.stdout and "incomplete" in rejected.stdout
    with h5py.File(partial) as f:
        done = int(f.attrs["committed_runs"])
    assert 0 < done < 120
    result = fuelsim(*ARGS, "--out", str(out), "--resume")
    assert result.returncode == 0, result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["x.h5"]
    resumed = read_dataset(out)
    assert resumed.attrs["resumed"] == 1 and resumed.attrs["complete"]
    assert resumed.signals.tobytes() == uninterrupted["signals"].tobytes()
    assert np.array_equal(resumed.params, uninterrupted["params"])
    assert np.array_equal(resumed.seeds, uninterrupted["runs/seed"])
    assert np.array_equal(resumed.fault_id, uninterrupted["labels/fault_id"])


def test_resume_refuses_a_partial_file_of_another_request(tmp_path):
    out = tmp_path / "x.h5"
    _, _, partial = interrupt_midway(out, signal.SIGKILL)
    result = fuelsim(*[a if a != "5" else "6" for a in ARGS], "--out", str(out), "--resume")
    assert result.returncode == 2 and "was written for another request (seed: 5, now 6)" in result.stderr
    assert partial.is_file() and not out.exists()


def test_writer_resume_checks(tmp_path):
    layout = v1.Layout(np.arange(3) * 0.005, ("a",), ("1",), np.array(["x"] * 3), np.array(["y"] * 3), ("p",), ("1",),
                       tuple("abcdefg"))  # fmt: skip
    with pytest.raises(KeyboardInterrupt), v1.DatasetWriter(tmp_path / "d.h5", 2, layout, {"n_runs": 2}) as w:
        w.write_run(0, np.zeros((3, 1)), 0, "healthy", np.ones(7, bool), [1.0], 1)
        w.checkpoint(1)
        raise KeyboardInterrupt
    resumed = v1.DatasetWriter(tmp_path / "d.h5", 2, layout, {"n_runs": 2}, resume=True)
    assert resumed.committed == 1
    resumed.write_run(1, np.ones((3, 1)), 0, "healthy", np.ones(7, bool), [1.0], 2)
    resumed.commit()
    assert read_dataset(tmp_path / "d.h5").signals[:, :, 0].tolist() == [[0, 0, 0], [1, 1, 1]]
    with pytest.raises(KeyboardInterrupt), v1.DatasetWriter(tmp_path / "e.h5", 3, layout, {"n_runs": 3}):
        raise KeyboardInterrupt
    with pytest.raises(OutputError, match="holds 3 runs, not 2"):
        v1.DatasetWriter(tmp_path / "e.h5", 2, layout, {"n_runs": 3}, resume=True)
