"""`fuelsim stream`: records equal to the dataset of the same request, the same bytes for one seed,
pacing on a monotonic clock, and the ends of a stream (Ctrl-C, a closed pipe) as one line."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

import fuelsim
from fuelsim import api
from fuelsim import stream as live
from fuelsim.errors import ParameterError
from fuelsim.model.circuit import REFERENCE

SCENARIO = """
runs = 3
healthy_runs = 1
seed = 11
[[faults]]
component = "fmu"
kind = "orifice"
magnitude = 0.6
onset = {uniform = [2.0, 20.0]}
[[faults]]
component = "sensor"
kind = "bias"
signal = "p_FMU"
magnitude = 5e4
onset = 25.0
probability = 0.5
"""
FUELSIM = [sys.executable, "-m", "fuelsim"]


def _jsonl(request, **options) -> bytes:
    sink = io.BytesIO()
    api.stream(request, "-", "jsonl", sink=sink, **options)
    return sink.getvalue()


def _arrow(request) -> bytes:
    sink = io.BytesIO()
    api.stream(request, "-", "arrow", sink=sink)
    return sink.getvalue()


def _records(data: bytes) -> list[dict]:
    return [json.loads(line) for line in data.splitlines()]


def _check_against_dataset(records: list[dict], path: Path) -> int:
    """Every run's sample records equal the dataset's /signals, fault_active and health_t."""
    checked = 0
    with fuelsim.load(path) as ds:
        for run in range(ds.n_runs):
            mine = [r for r in records if r["run"] == run]
            assert mine[0]["record"] == "run_start" and mine[-1]["record"] == "run_end"
            samples = mine[1:-1]
            assert mine[0]["fault_tables"] == list(ds.fault_tables)
            assert mine[0]["fault_name"] == ds.fault_names[run]
            assert mine[0]["seed"] == int(ds.seeds[run])
            signals = np.array([[s["signals"][n] for n in ds.signal_names] for s in samples])
            assert np.array_equal(signals, ds.run_signals(run))  # bit for bit (repr reads back exactly)
            assert np.array_equal([s["t"] for s in samples], ds.time_s)
            active = np.array([[s["fault_active"][t] for t in ds.fault_tables] for s in samples]).reshape(
                len(samples), len(ds.fault_tables)
            )
            assert np.array_equal(active, ds.fault_active(run))
            assert np.array_equal(np.array([s["health"] for s in samples]), ds.health_t(run))
            assert mine[-1]["faulty_samples"] == int(ds.faulty_samples(run).sum())
            checked += 1
    return checked


def test_scenario_stream_equals_its_dataset_and_repeats_byte_for_byte(tmp_path):
    (tmp_path / "onsets.toml").write_text(SCENARIO)
    request = live.stream_request(scenario=str(tmp_path / "onsets.toml"), runs=3, seed=11, healthy_runs=1)
    data = _jsonl(request)
    assert data == _jsonl(request)  # the same seed, the same bytes
    path = api.generate_dataset(request, tmp_path / "onsets.h5")
    records = _records(data)
    assert _check_against_dataset(records, path) == 3
    starts = [r for r in records if r["record"] == "run_start"]
    assert starts[0]["faults"] == [] and starts[1]["faults"][0]["onset_s"] > 2.0  # run 0 healthy, then onsets
    with fuelsim.load(path) as ds:
        onsets = ds.faults
        assert starts[1]["faults"][0]["onset_s"] == float(onsets[onsets.run == 1].onset_s.iloc[0])
        first = np.flatnonzero(ds.faulty_samples(1))[0]
    samples = [r for r in records if r["record"] == "sample" and r["run"] == 1]
    assert not any(samples[first - 1]["fault_active"].values()) and samples[first]["fault_active"]["fmu.orifice"]
    assert _jsonl(live.stream_request(scenario=str(tmp_path / "onsets.toml"), runs=3, seed=12)) != data


def test_preset_stream_equals_its_dataset(tmp_path):
    request = live.stream_request("pump_leakage", runs=2, seed=4, healthy_runs=1, sensor_noise="default")
    path = api.generate_dataset(request, tmp_path / "leak.h5")
    assert _check_against_dataset(_records(_jsonl(request)), path) == 2


def test_arrow_stream_holds_the_same_samples_and_records():
    request = live.stream_request("fmu_orifice", runs=2, seed=3)
    data = _arrow(request)
    assert data == _arrow(request)
    records = _records(_jsonl(request))
    reader = pa.ipc.open_stream(data)
    batches = list(reader.iter_batches_with_custom_metadata())
    assert len(batches) == 2 * 7  # blocks of 1000 samples, 6001 per run
    table = pa.Table.from_batches([b.batch for b in batches])
    samples = [r for r in records if r["record"] == "sample"]
    for name in REFERENCE.signal_names:
        assert np.array_equal(table.column(name).to_numpy(), [s["signals"][name] for s in samples])
    assert table.column("fault_active.fmu_orifice").to_pylist() == [s["fault_active"]["fmu_orifice"] for s in samples]
    assert table.column("health.fmu").to_pylist() == [s["health"][4] for s in samples]
    assert table.schema.field("p_Pump").metadata[b"unit"] == b"Pa"
    metadata = [dict(b.custom_metadata or {}) for b in batches]
    starts = [json.loads(m[b"run_start"]) for m in metadata if b"run_start" in m]
    ends = [json.loads(m[b"run_end"]) for m in metadata if b"run_end" in m]
    assert starts == [r for r in records if r["record"] == "run_start"]
    assert ends == [r for r in records if r["record"] == "run_end"]


def test_python_samples_and_river_pairs():
    records = list(live.samples("prv_leakage", runs=1, seed=2))
    pairs = list(live.samples("prv_leakage", runs=1, seed=2, xy=True))
    assert len(records) == len(pairs) == 6001
    x, y = pairs[100]
    assert y is True and x["t"] == records[100]["t"] and x["p_Pump"] == records[100]["signals"]["p_Pump"]
    assert list(live.samples(runs=1, xy=True))[0][1] is False  # healthy


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        self.now += 1e-4  # each look at the clock takes 0.1 ms
        return self.now


def test_pacer_holds_each_send_to_its_stream_time(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(live.time, "sleep", lambda s: setattr(clock, "now", clock.now + s))
    pacer = live.Pacer(2.0, clock=clock, keep=True)
    sent = []
    for t in (0.0, 0.5, 1.0, 3.0):
        pacer.wait(t)
        sent.append(clock.now)
    assert np.allclose(np.diff(sent), [0.25, 0.25, 1.0], atol=2e-4)  # twice real time
    assert max(pacer.lateness_s) < 2e-4
    live.Pacer(None).wait(1e9)  # max: never waits


def test_pacer_sleeps_to_its_margin_spins_an_early_wake_and_keeps_absolute_deadlines(monkeypatch):
    clock = FakeClock()
    asked = []

    def sleep(seconds):  # the first sleep wakes early (half of it), the second late by 3 ms
        asked.append(seconds)
        clock.now += seconds / 2 if len(asked) == 1 else seconds + 3e-3

    monkeypatch.setattr(live.time, "sleep", sleep)
    pacer = live.Pacer(1.0, clock=clock, keep=True)
    sent = []
    for t in (0.0, 0.1, 0.2, 0.3):
        pacer.wait(t)
        sent.append(clock.now - pacer.origin)
    margin = live.Pacer.SPIN_S  # each look at the clock takes 0.1 ms
    assert 0.1 - margin - 5e-4 < asked[0] < 0.1 - margin
    assert 0.1 <= sent[1] < 0.1 + 2e-4  # the early wake spun to the deadline, not sent early
    late = 3e-3 - margin  # the late wake's delay past the deadline
    assert sent[2] == pytest.approx(0.2 + late, abs=2e-4) and pacer.lateness_s[2] == pytest.approx(late, abs=2e-4)
    assert asked[2] == pytest.approx(0.1 - late - margin, abs=5e-4)  # the stream's next deadline, not the late send's


@pytest.mark.parametrize("rate", ["0", "-1", "fast", "nan", "1e7"])
def test_bad_rate_is_refused(rate):
    with pytest.raises(ParameterError, match="--rate"):
        live.parse_rate(rate)


def test_real_time_stream_keeps_its_pace():
    request = live.stream_request("healthy", runs=1, seed=0)
    pacer = live.Pacer(20.0, keep=True)
    sink = io.BytesIO()
    started = time.perf_counter()
    live.write_stream(request, sink, "jsonl", 20.0, pacer=pacer)
    elapsed = time.perf_counter() - started
    assert elapsed >= 30.0 / 20.0  # 30 s of samples at 20 times real time
    assert len(pacer.lateness_s) == 6001 + 1 and min(pacer.lateness_s) >= 0.0


def _env():
    return {**os.environ, "COLUMNS": "200"}


def test_closed_pipe_ends_the_stream_with_one_line():
    producer = subprocess.Popen([*FUELSIM, "stream", "--runs", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env=_env())  # fmt: skip
    first = producer.stdout.readline()
    producer.stdout.close()  # the reader goes away
    _, err = producer.communicate(timeout=120)
    assert json.loads(first)["record"] == "run_start"
    lines = err.decode().strip().splitlines()
    assert producer.returncode == 0 and len(lines) == 1 and "closed the output" in lines[0], err


STOPS = [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]


@pytest.mark.parametrize("signum, code, word", STOPS)
def test_stop_ends_a_real_time_stream_with_one_line(tmp_path, signum, code, word):
    out = tmp_path / "live.jsonl"
    producer = subprocess.Popen([*FUELSIM, "stream", "--rate", "1", "--out", str(out)], stderr=subprocess.PIPE,
                                env=_env())  # fmt: skip
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".*")) and time.monotonic() < deadline:  # its temporary file: streaming
        time.sleep(0.05)
    time.sleep(0.3)
    producer.send_signal(signum)
    _, err = producer.communicate(timeout=60)
    lines = err.decode().strip().splitlines()
    assert producer.returncode == code and len(lines) == 1, err
    assert lines[0].startswith(f"error: {word} after ") and "not written" in lines[0]
    assert list(tmp_path.iterdir()) == []  # no half-written stream that looks complete


def test_a_zeromq_stream_publishes_the_json_lines():
    zmq = pytest.importorskip("zmq")
    import socket
    import threading

    with socket.socket() as probe:  # a free local port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    request = live.stream_request("bypass_orifice", runs=1, seed=2)
    expected = _jsonl(request).splitlines(keepends=True)
    subscriber = zmq.Context.instance().socket(zmq.SUB)
    subscriber.setsockopt(zmq.SUBSCRIBE, b"")
    subscriber.setsockopt(zmq.RCVTIMEO, 20_000)
    subscriber.connect(address)
    sender = threading.Thread(target=api.stream, args=(request, address, "jsonl", "60"))
    sender.start()
    received = []
    try:
        while not received or not received[-1].startswith(b'{"record":"run_end"'):
            received += subscriber.recv().splitlines(keepends=True)
    finally:
        sender.join(timeout=60)
        subscriber.close(0)
    # a subscriber joining late misses the first messages (ZeroMQ's PUB drops them), never others
    assert len(received) > len(expected) // 2 and received == expected[-len(received) :]
