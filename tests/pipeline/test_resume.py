"""Interrupted runs (kill -9, SIGTERM, Ctrl-C) keep every finished batch in a journal, leave no process
running, and `--resume` finishes them with the same data as an uninterrupted run."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from chaos import session_processes

from fuelsim.io.journal import journal_path
from fuelsim.io.reader import read_dataset

EXE = os.path.join(os.path.dirname(sys.executable), "fuelsim")
ARGS = ["run", "--fault", "pump_leakage", "--runs", "120", "--healthy-runs", "10", "--seed", "5",
        "--batch-size", "4", "--jobs", "2"]  # fmt: skip
KEYS = ("signals", "params", "runs/seed", "labels/fault_id", "labels/fault_name", "labels/health")


def fuelsim(*args, **kwargs):
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300, **kwargs)


def contents(path) -> dict:
    with h5py.File(path) as f:
        return {k: f[k][()] for k in KEYS}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "x.h5"
    assert fuelsim(*ARGS, "--out", str(out)).returncode == 0
    return contents(out)


def interrupt_midway(out, sig, group: bool = False):
    """Start a run in its own session, wait until some batches are journaled, then send `sig` to the
    main process (or, like a terminal's Ctrl-C, to its whole process group)."""
    journal = journal_path(out)
    proc = subprocess.Popen([EXE, *ARGS, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip
    for _ in range(2400):  # at most 2 minutes: until ~10 runs (0.4 MB each) are in the journal
        if journal.is_file() and journal.stat().st_size > 4e6:
            break
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=0.05)
        assert proc.returncode is None, proc.communicate()
    os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    deadline = time.monotonic() + 5
    while session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert session_processes(proc.pid) == [], "workers outlived their parent by more than 5 s"
    return proc.returncode, stderr


@pytest.mark.parametrize(("sig", "group", "code"), [(signal.SIGKILL, False, -9), (signal.SIGTERM, False, 143),
                                                    (signal.SIGINT, True, 130)])  # fmt: skip
def test_interrupt_then_resume_gives_the_uninterrupted_data(tmp_path, uninterrupted, sig, group, code):
    out = tmp_path / "x.h5"
    returncode, stderr = interrupt_midway(out, sig, group)
    assert returncode == code
    if sig != signal.SIGKILL:
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and "--resume continues" in lines[0] and "Traceback" not in stderr
    assert not out.exists() and journal_path(out).is_file()
    again = fuelsim(*ARGS, "--out", str(out))  # without --resume: refused, nothing discarded
    assert again.returncode == 2 and "pass --resume to continue it or --overwrite" in again.stderr
    result = fuelsim(*ARGS, "--out", str(out), "--resume")
    assert result.returncode == 0, result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["x.h5"]
    resumed = contents(out)
    assert all(np.array_equal(resumed[k], uninterrupted[k]) for k in KEYS)
    assert read_dataset(out).attrs["resumed"] == 1


def test_resume_refuses_a_journal_of_another_request(tmp_path):
    out = tmp_path / "x.h5"
    interrupt_midway(out, signal.SIGKILL)
    result = fuelsim(*[a if a != "5" else "6" for a in ARGS], "--out", str(out), "--resume")
    assert result.returncode == 2 and "was written for another request (seed: 5, now 6)" in result.stderr
    assert journal_path(out).is_file() and not out.exists()
