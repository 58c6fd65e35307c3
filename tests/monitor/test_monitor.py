"""`fuelsim monitor`: the compiled point is the simulator's sample, a fault with an onset is detected,
isolated and dated, a healthy run raises nothing, and the stream-to-monitor pipe works."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pytest

from fuelsim import api
from fuelsim import stream as live
from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.circuit import REFERENCE
from fuelsim.model.inputs import NoiseMode
from fuelsim.monitor import Monitor, monitor_records
from fuelsim.monitor.bank import Buffered
from fuelsim.monitor.model import OnlineModel
from fuelsim.monitor.sources import records
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver

FUELSIM = [sys.executable, "-m", "fuelsim"]
ONSET = """
[[faults]]
component = "fmu"
kind = "orifice"
magnitude = 0.6
onset = 12.0
"""


def _samples(request):
    names = REFERENCE.signal_names
    for run in live.simulate_runs(request):
        yield "run_start", run.start
        for t, row in zip(run.time_s.tolist(), run.signals.tolist(), strict=True):
            yield "sample", {"record": "sample", "run": run.run, "t": t, "signals": dict(zip(names, row, strict=True))}
        yield "run_end", run.end


def test_the_point_is_the_simulators_sample_and_its_derivatives_are_exact():
    model = OnlineModel()
    plan = plan_run(2, 0, get_fault("healthy"), 0, {}, NoiseMode.independent)
    p = np.array(plan.parameters.model_vector())
    inputs = run_inputs(plan)
    trajectory = get_solver(DEFAULT_OPTIONS).simulate(p, inputs)
    u = inputs.at_samples()[:, :2]
    seeds = np.zeros((model.n_p, 1))
    i = REFERENCE.parameter_names.index("fmu_area_max")
    seeds[i, 0] = p[i]
    z = np.zeros(model.nz)
    for k in (0, 1500, 3000, 4500, 6000):
        z, _, y, dy, _, residual = model.point(trajectory.state[k], z, u[k], p, seeds)
        assert np.allclose(y, trajectory.signals[k], rtol=1e-8, atol=1e-9) and residual < 1e-6
    moved = p.copy()
    moved[i] *= 1 + 1e-6
    _, _, y_moved, _, _, _ = model.point(trajectory.state[6000], z, u[6000], moved, seeds)
    assert np.allclose((y_moved - y) / 1e-6, dy[:, 0], rtol=1e-3, atol=1e-3 * np.abs(dy).max())


def test_an_abrupt_fault_is_detected_isolated_and_dated(tmp_path):
    (tmp_path / "onset.toml").write_text(ONSET)
    request = live.stream_request(scenario=str(tmp_path / "onset.toml"), runs=1, seed=7, sensor_noise="default")
    events = []
    [summary] = monitor_records(_samples(request), Monitor(), events.append)
    detected = [e for e in events if e["event"] == "detected"]
    assert len(detected) == 1 and 12.0 <= detected[0]["t"] <= 12.25
    assert abs(detected[0]["onset_s"] - 12.0) <= 0.25
    assert summary["kind"] == "fmu.orifice" and summary["probability"] >= 0.9
    magnitude = summary["estimates"]["fmu.orifice.magnitude"]
    assert abs(magnitude["value"] - 0.6) < 0.05 and magnitude["std"] < 0.05
    assert set(summary["estimates"]) >= {"pump_eta_vol", "injector_area", "chamber_pressure"}


def test_a_healthy_noisy_run_raises_nothing():
    request = live.stream_request("healthy", runs=1, seed=8, sensor_noise="default")
    events = []
    monitor = Monitor()
    [summary] = monitor_records(_samples(request), monitor, events.append)
    assert [e for e in events if e["event"] != "summary"] == [] and summary["kind"] == "healthy"
    truth = live.stream_request("healthy", runs=1, seed=8)
    plan = plan_run(0, truth.seed, get_fault("healthy"), 0, {}, NoiseMode.independent)
    for name, estimate in summary["estimates"].items():  # the drawn nuisances, within 4 std
        assert abs(estimate["value"] - plan.parameters[name]) < 4 * estimate["std"] + 1e-3 * plan.parameters[name]


OPENS_BYPASS = """
throttle = "random"
speed = "random"
duration = 25.0
[[faults]]
component = "injector"
kind = "clogging"
magnitude = 0.42
onset = 12.0
"""


def test_a_fault_that_opens_the_bypass_is_scored_at_its_flows_noise(tmp_path):
    """The clogged injector raises the pump's pressure past the bypass valve's set point: its flow is
    some 800 times the healthy one. Weighed at the healthy prediction's 1 %, the true hypothesis's
    evidence was -17.5 per sample (a chi^2 of 35 on 11 signals; wrong kinds won on other missions);
    at its own level's it is the noise's, about -(11 + log det)/2."""
    (tmp_path / "bypass.toml").write_text(OPENS_BYPASS)
    request = live.stream_request(scenario=str(tmp_path / "bypass.toml"), runs=1, seed=127, sensor_noise="default")
    monitor = Monitor()
    [summary] = monitor_records(_samples(request), monitor, lambda event: None)
    assert summary["kind"] == "injector.clogging" and abs(summary["onset_s"] - 12.0) <= 0.05
    assert abs(summary["estimates"]["injector.clogging.magnitude"]["value"] - 0.42) < 0.02
    samples = round((25.0 - summary["onset_s"]) / 0.005)
    true = monitor.bank.score[monitor.kind_names.index("injector.clogging")] / samples
    assert true > -10.0 and np.sort(monitor.bank.score)[-2] / samples < true - 5.0


def test_sources_give_the_same_samples(tmp_path):
    request = live.stream_request("prv_leakage", runs=2, seed=1)
    jsonl, arrow = io.BytesIO(), io.BytesIO()
    api.stream(request, "-", "jsonl", sink=jsonl)
    api.stream(request, "-", "arrow", sink=arrow)
    path = api.generate_dataset(request, tmp_path / "prv.h5")

    def samples(source, stdin=None):
        return [(r["run"], r["t"], r["signals"]) for kind, r in records(source, stdin) if kind == "sample"]

    reference = samples("-", io.BytesIO(jsonl.getvalue()))
    assert len(reference) == 2 * 6001
    assert samples("-", io.BytesIO(arrow.getvalue())) == reference
    assert samples(str(path)) == reference


@pytest.mark.parametrize(
    "text, message",
    [(b"not json\n", "line 1 is not JSON"), (b'{"record": "other"}\n', "not a record of fuelsim stream"),
     (b'{"record": "sample", "run": 0, "t": 0.0, "signals": {}}\n', "not a sample")],
)  # fmt: skip
def test_bad_records_are_refused(text, message):
    with pytest.raises(ParameterError, match=message):
        monitor_records(records("-", io.BytesIO(text)))


def test_samples_must_move_forward():
    monitor = Monitor()
    sample = {"run": 0, "t": 1.0, "signals": dict.fromkeys(REFERENCE.signal_names, 0.0)}
    monitor.update(sample)
    with pytest.raises(ParameterError, match="not after"):
        monitor.update(sample)


def test_stream_into_monitor_as_a_pipe():
    producer = subprocess.Popen([*FUELSIM, "stream", "--fault", "pump_leakage", "--runs", "1", "--format", "jsonl"],
                                stdout=subprocess.PIPE)  # fmt: skip
    consumer = subprocess.run([*FUELSIM, "monitor", "--from", "-", "--json"], stdin=producer.stdout,
                              capture_output=True, timeout=300)  # fmt: skip
    producer.stdout.close()
    assert producer.wait(timeout=60) == 0 and consumer.returncode == 0, consumer.stderr
    lines = [json.loads(line) for line in consumer.stdout.decode().splitlines()]
    assert [e["event"] for e in lines] == ["detected", "isolated", "summary"]
    assert lines[0]["kind"] == "pump.leakage" and lines[0]["onset_s"] == 0.0
    assert lines[-1]["kind"] == "pump.leakage" and lines[-1]["n_samples"] == 6001


def test_monitor_refuses_bad_options(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{oops\n")
    for args, message in ((["--from", str(bad)], "line 1 is not JSON"), (["--sensor-noise", "off"], "sensor model"),
                          (["--from", str(tmp_path / "none.jsonl")], "no such file")):  # fmt: skip
        result = subprocess.run([*FUELSIM, "monitor", *args], capture_output=True, stdin=subprocess.DEVNULL)
        lines = result.stderr.decode().strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and message in lines[0], result.stderr


def test_an_onset_is_dated_where_the_kinds_signature_starts():
    """Samples where a kind's signature is nil (a set pressure's drift while its valve is shut) leave
    its GLR flat over every onset before them: the onset is the first sample the kind moves, not the
    window's start (a bypass set-pressure drift was dated 2 s before it showed)."""
    monitor = Monitor(window_s=1.0)
    monitor.start_run(0)
    n_kinds = len(monitor.hypotheses.kinds)
    rng = np.random.default_rng(3)
    for k in range(200):
        monitor.history.append(Buffered(k * 0.005, np.zeros(1), np.zeros(2), np.zeros(13), np.eye(1), np.ones(1)))
        signature = np.zeros(n_kinds)
        if k >= 150:  # from here on kind 5 moves the signals, by 4 sigmas along a unit signature
            signature[5] = 1.0
        monitor.glr_terms.append(signature * (4.0 + rng.normal()), signature**2)
    glr, onset_index, kind = monitor._glr()
    assert kind == 5 and glr > 0.5 * 50 * 16 and monitor.history[onset_index].t == 150 * 0.005
