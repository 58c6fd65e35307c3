"""fuelsim.export: the reference CSV layout, long Parquet, run selections, atomic and refusing writes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import read_stored, small_dataset

from fuelsim.errors import OutputError, ParameterError, SchemaError
from fuelsim.io import export
from fuelsim.io import reader as fd

HEADER = (
    "t,p_Pump,p_FMU,p_Shut,p_Combustion,Flow_PRV,Flow_Bypass,Flow_Pump,Flow_Engine1,Flow_Engine2,Flow_Engine3,"
    "Flow_Engine4,RPM_Motor,Signal_Throttle,UID1,UID2"
)
N = 6001
# The reference phase table by 1-based row within a run (specification section 7, "CSV layout").
UID1_ROWS = (("idle", 1, 1001), ("ramp up", 1002, 1239), ("running", 1240, 6001))
UID2_ROWS = (("slow1", 1, 2402), ("accelerating", 2403, 3001), ("fast", 3002, 3401), ("decelerating", 3402, 4001),
             ("slow2", 4002, 6001))  # fmt: skip
COMPONENTS = ["motor", "sensor", "pump", "prv", "fmu", "bypass_valve", "reservoir"]


def labels_by_row(table):
    out = np.empty(N, dtype=object)
    for label, first, last in table:
        out[first - 1 : last] = label
    return out


@pytest.fixture(scope="module")
def path(tmp_path_factory):
    """Two real runs: run 0 healthy, run 1 pump leakage."""
    return small_dataset(tmp_path_factory.mktemp("ds") / "d.h5")


@pytest.fixture(scope="module")
def stored(path):
    return read_stored(path)


@pytest.fixture(scope="module")
def csv_lines(path, tmp_path_factory):
    out = tmp_path_factory.mktemp("csv") / "d.csv"
    calls = []
    assert export.export_csv(path, out, progress=calls.append) == out
    assert calls == [1, 1]
    return out, out.read_text().split("\n")


def reference_line(stored, run, i):
    """Row i of a run written field by field with '%.5e' (MATLAB sprintf), the labels as they are."""
    numbers = [stored["time"][i], *stored["signals"][run, i]]
    fields = ["%.5e" % v for v in numbers]  # noqa: UP031 (the printf format is the point)
    return ",".join(fields) + f",{stored['uid1'][i]},{stored['uid2'][i]}"


def test_csv_header_rows_and_formatting(csv_lines, stored):
    _, lines = csv_lines
    assert lines[0] == HEADER
    assert lines[-1] == "" and len(lines) - 2 == 2 * N  # header + 2 x 6001 rows, newline-terminated
    for run, i in [(0, 0), (0, 1), (0, 1001), (0, 1239), (0, 6000), (1, 0), (1, 2402), (1, 3001), (1, 6000)]:
        assert lines[1 + run * N + i] == reference_line(stored, run, i)
    first = lines[1].split(",")
    assert first[0] == "0.00000e+00" and first[-2:] == ["idle", "slow1"] and len(first) == 16
    assert lines[1 + N].startswith("0.00000e+00,")  # run 1 restarts the time column; no run column
    assert lines[1 + N - 1].startswith("3.00000e+01,")


def test_csv_number_format_matches_matlab_examples():
    template = export._csv_template(13, np.array(["ramp up"]), np.array(["fast"]))
    row = export.format_csv_run(template, np.array([0.0]), np.array([[6.73560e06, -397.94] + [1e-9] * 11]))
    assert row == "0.00000e+00,6.73560e+06,-3.97940e+02" + ",1.00000e-09" * 11 + ",ramp up,fast\n"
    row = export.format_csv_run(template, np.array([1.5]), np.array([[np.nan, np.inf, -np.inf] + [1e-300] * 10]))
    assert row.startswith("1.50000e+00,NaN,Inf,-Inf,1.00000e-300,")  # MATLAB spells non-finite values so


def test_csv_phase_labels_at_reference_rows(csv_lines):
    _, lines = csv_lines
    uid1, uid2 = labels_by_row(UID1_ROWS), labels_by_row(UID2_ROWS)
    for run in range(2):
        rows = [line.split(",") for line in lines[1 + run * N : 1 + (run + 1) * N]]
        assert [r[14] for r in rows] == uid1.tolist()
        assert [r[15] for r in rows] == uid2.tolist()


def test_csv_reads_back_with_pandas(csv_lines, stored):
    out, _ = csv_lines
    df = pd.read_csv(out)
    assert list(df.columns) == HEADER.split(",") and len(df) == 2 * N
    assert df["UID1"].iloc[1001] == "ramp up" and set(df["UID2"]) == {label for label, _, _ in UID2_ROWS}
    assert (df["UID1"].to_numpy() == np.tile(stored["uid1"], 2)).all()
    expected = np.concatenate([stored["signals"][0], stored["signals"][1]])
    # 6 significant digits: within half a unit of the 6th digit, relative (zeros stay exact).
    np.testing.assert_allclose(df.iloc[:, 1:14].to_numpy(), expected, rtol=5.0001e-6, atol=0)
    np.testing.assert_allclose(df["t"].to_numpy(), np.tile(stored["time"], 2), rtol=5.0001e-6, atol=0)


def test_parquet(path, stored, tmp_path):
    out = tmp_path / "d.parquet"
    calls = []
    export.export_parquet(path, out, progress=calls.append)
    assert calls == [1, 1]
    meta = pq.ParquetFile(out).metadata
    assert meta.num_rows == 2 * N and meta.num_row_groups == 2
    table = pq.read_table(out)
    schema = table.schema
    assert schema.field("run").type == pa.int32() and schema.field("t").type == pa.float64()
    assert schema.field("fault_id").type == pa.int16() and schema.field("fault_name").type == pa.string()
    assert schema.field("health_bypass_valve").type == pa.bool_() and schema.field("UID1").type == pa.string()
    names = HEADER.split(",")[1:14]
    assert schema.names == ["run", "t", *names, "fault_id", "fault_name", *[f"health_{c}" for c in COMPONENTS],
                            "UID1", "UID2"]  # fmt: skip
    assert all(schema.field(n).type == pa.float64() for n in names)
    units = json.loads(schema.metadata[b"units"])
    assert units["t"] == "s" and units["p_Pump"] == "Pa" and units["RPM_Motor"] == "rad/s" and len(units) == 14
    assert json.loads(schema.metadata[b"fuelsim_attrs"])["fault"] == "pump_leakage"
    df = table.to_pandas()
    assert df["run"].tolist() == [0] * N + [1] * N
    assert np.array_equal(df["t"].to_numpy(), np.tile(stored["time"], 2))
    assert np.array_equal(df[names].to_numpy(), np.concatenate(stored["signals"]))  # exact
    assert df["fault_id"].tolist() == [0] * N + [4] * N
    assert df["fault_name"].iloc[0] == "healthy" and df["fault_name"].iloc[-1] == "pump_leakage"
    health = df[[f"health_{c}" for c in COMPONENTS]].to_numpy()
    assert np.array_equal(health, np.repeat(stored["health"], N, axis=0))
    assert df["UID1"].tolist() == np.tile(stored["uid1"], 2).tolist()
    assert df["UID2"].tolist() == np.tile(stored["uid2"], 2).tolist()


def test_run_selection(path, stored, tmp_path):
    out = export.export_csv(path, tmp_path / "r.csv", runs="1:2")
    lines = out.read_text().splitlines()
    assert (
        len(lines) == 1 + N
        and lines[1] == reference_line(stored, 1, 0)
        and lines[-1] == reference_line(stored, 1, N - 1)
    )
    out = export.export_parquet(path, tmp_path / "r.parquet", runs=[1, 0])
    assert pq.read_table(out, columns=["run"])["run"].to_pylist() == [1] * N + [0] * N
    out = export.export_parquet(path, tmp_path / "one.parquet", runs="1", overwrite=True)
    assert set(pq.read_table(out, columns=["run"])["run"].to_pylist()) == {1}


@pytest.mark.parametrize(
    "text,expected",
    [("0:2", range(0, 2)), ("1:", range(1, 5)), (":3", range(0, 3)), (":", range(5)), ("4", range(4, 5)),
     (" 2 ", range(2, 3)), ("0:5", range(5)), ("4:5", range(4, 5))],
)  # fmt: skip
def test_parse_runs(text, expected):
    assert export.parse_runs(text, 5) == expected


# Negative indices and bounds past the end are refused, not read from the end or clipped: the
# selection means the same as in `plot` and the API (issue 8: `--runs -1` exported the last run).
@pytest.mark.parametrize(
    "text", ["5", "-1", "-6", "-2:", ":-1", "0:99", "0:6", "3:3", "4:2", "7:", "", "a:b", "1.5", "0:2:1", "1,2",
             "0x1", None],
)  # fmt: skip
def test_parse_runs_rejects(text):
    with pytest.raises(ParameterError, match=r"valid runs are 0 to 4 \(5 runs\)") as info:
        export.parse_runs(text, 5)
    assert repr(text) in str(info.value)


@pytest.mark.parametrize("fn", [export.export_csv, export.export_parquet])
def test_bad_selection_writes_nothing(fn, path, tmp_path):
    with pytest.raises(ParameterError, match="runs '2'"):
        fn(path, tmp_path / "x", runs="2")
    with pytest.raises(ParameterError, match=r"run 5 is out of range \[0, 1\]"):
        fn(path, tmp_path / "x", runs=[0, 5])
    with pytest.raises(ParameterError, match="selects no run"):
        fn(path, tmp_path / "x", runs=[])
    assert list(tmp_path.iterdir()) == []


def fail_on_run_1(monkeypatch):
    """Make reading run 1 fail, after run 0 has been written."""
    original = fd.Dataset.run_signals

    def run_signals(self, run):
        if run == 1:
            raise RuntimeError("simulated crash mid-export")
        return original(self, run)

    monkeypatch.setattr(fd.Dataset, "run_signals", run_signals)


@pytest.mark.parametrize("fn", [export.export_csv, export.export_parquet])
def test_an_interrupted_export_leaves_nothing(fn, path, tmp_path, monkeypatch):
    out = tmp_path / "out"
    fail_on_run_1(monkeypatch)
    with pytest.raises(RuntimeError, match="mid-export"):
        fn(path, out)
    assert list(tmp_path.iterdir()) == []
    out.write_text("previous")
    with pytest.raises(RuntimeError, match="mid-export"):
        fn(path, out, overwrite=True)
    assert list(tmp_path.iterdir()) == [out] and out.read_text() == "previous"  # the old file is untouched


def test_an_interrupted_csv_format_leaves_nothing(path, tmp_path, monkeypatch):
    def broken(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(export, "format_csv_run", broken)
    with pytest.raises(KeyboardInterrupt):
        export.export_csv(path, tmp_path / "d.csv")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fn", [export.export_csv, export.export_parquet])
def test_existing_output_needs_overwrite(fn, path, tmp_path):
    out = tmp_path / "out"
    out.write_text("previous")
    with pytest.raises(OutputError, match="exists"):
        fn(path, out, runs="0")
    assert out.read_text() == "previous"
    fn(path, out, runs="0", overwrite=True)
    assert out.stat().st_size > 1000 and sorted(tmp_path.iterdir()) == [out]
    with pytest.raises(OutputError, match="is the dataset being exported"):
        fn(path, path, overwrite=True)
    with pytest.raises(OutputError, match="is a folder"):
        fn(path, tmp_path, overwrite=True)


@pytest.mark.parametrize("fn", [export.export_csv, export.export_parquet])
def test_export_of_a_non_dataset(fn, tmp_path):
    (tmp_path / "x.h5").write_text("nope")
    with pytest.raises(SchemaError, match="not a readable HDF5 file"):
        fn(tmp_path / "x.h5", tmp_path / "out")
    assert sorted(tmp_path.iterdir()) == [tmp_path / "x.h5"]
