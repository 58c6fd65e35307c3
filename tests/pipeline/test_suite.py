"""The benchmark suite: ten datasets, a manifest whose checksums verify, and resume."""

from __future__ import annotations

import json

import h5py
import pytest
from typer.testing import CliRunner

from fuelsim import api
from fuelsim.cli import app
from fuelsim.errors import OutputError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.io.reader import read_dataset
from fuelsim.pipeline.suite import MANIFEST_NAME, generate_suite, sha256_file


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("suite")
    result = CliRunner().invoke(app, ["suite", "--out", str(folder), "--runs", "20", "--seed", "3"])
    assert result.exit_code == 0, result.output
    return folder


def test_suite_has_the_ten_reference_datasets_and_a_verifying_manifest(suite_dir):
    manifest = json.loads((suite_dir / MANIFEST_NAME).read_text())
    assert manifest["schema"] == "fuelsim-suite-manifest" and manifest["runs"] == 20 and manifest["seed"] == 3
    assert [e["fault"] for e in manifest["datasets"]] == [f.name for f in FAULTS]
    seeds = set()
    for entry, fault in zip(manifest["datasets"], FAULTS, strict=True):
        path = suite_dir / entry["file"]
        assert sha256_file(path) == entry["sha256"] and entry["wall_time_s"] > 0
        d = read_dataset(path)
        expected = [0] * 20 if fault.id == 0 else [0] + [fault.id] * 19  # 50 of 1000 healthy, in proportion
        assert (
            list(d.fault_id) == expected
            and d.attrs["fault"] == fault.name
            and entry["healthy_runs"] == 20 - 19 * (fault.id > 0)
        )
        seeds.add(int(d.attrs["seed"]))
    assert len(seeds) == 10  # each file its own seed: no run is shared between files


def test_resume_skips_verified_files_and_redoes_a_damaged_one(suite_dir):
    victim = suite_dir / "prv_leakage.h5"
    original = read_dataset(victim)
    with h5py.File(victim, "r+") as f:
        f["params"][0, 0] = 0.5  # damage a value: the checksum no longer matches
    untouched = {p.name: p.stat().st_mtime_ns for p in suite_dir.glob("*.h5") if p != victim}
    generate_suite(suite_dir, runs=20, seed=3, resume=True, execution=api.Execution(jobs=1))
    after = json.loads((suite_dir / MANIFEST_NAME).read_text())
    assert {p.name: p.stat().st_mtime_ns for p in suite_dir.glob("*.h5") if p != victim} == untouched
    assert sha256_file(victim) == next(e["sha256"] for e in after["datasets"] if e["file"] == victim.name)
    redone = read_dataset(victim)  # same data again (only the creation time differs)
    assert redone.signals.tobytes() == original.signals.tobytes() and (redone.params == original.params).all()


def test_suite_refuses_to_overwrite_without_a_flag(suite_dir):
    with pytest.raises(OutputError, match="already holds"):
        generate_suite(suite_dir, runs=20, seed=3)
    with pytest.raises(OutputError, match="is for --runs 20 --seed 3"):
        generate_suite(suite_dir, runs=21, seed=3, resume=True)
