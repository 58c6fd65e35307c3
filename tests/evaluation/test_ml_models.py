"""The paper's RNN-VAE and SOM-VAE (the fuelsim[ml] extra): they learn, beat a trivial baseline,
repeat themselves for a seed and write nothing. Marked ml: `make test-ml` or `pytest -m ml`.

Training is kept to seconds: a few epochs on a few hundred windows of the 15-run suite."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import fuelsim
from fuelsim import evaluation as ev
from fuelsim.cli import app
from fuelsim.errors import ParameterError

pytestmark = pytest.mark.ml
torch = pytest.importorskip("torch")

from fuelsim.evaluation.ml import RNN_VAE, SOM_VAE, rnn_vae, som_vae  # noqa: E402

TINY_RNN = {"epochs": 8, "max_windows": 600, "hidden": 24}  # 1-2 s
TINY_SOM = {"epochs": 6, "max_windows": 900, "hidden": 24}  # about 1 s per map
# A standard normal's negative log-likelihood per value: the best constant Gaussian per
# standardised signal, the trivial model of the training windows.
CONSTANT_GAUSSIAN_NLL = 0.5 * math.log(2 * math.pi * math.e)


@pytest.fixture(scope="module")
def data(small_suite):
    """Healthy training windows (runs 0-8), healthy test windows (runs 12-14) and faulty ones; the
    test windows from 6 s on, once the motor runs (before its start at 5 s no fault shows)."""
    out = {}
    with fuelsim.load(small_suite / "healthy.h5") as ds:
        out["train"], _ = ds.windows(200, 100, runs=range(9))
        x, labels = ds.windows(200, 100, runs=range(12, 15))
        out["healthy"] = x[labels["start"] >= 1200]
        out["train20"], _ = ds.windows(20, 20, runs=range(9))
        out["test20"], labels = ds.windows(20, 20, runs=range(12, 15))
        out["phases20"] = np.char.add(np.char.add(labels["uid1"].astype(str), "/"), labels["uid2"].astype(str))
    for fault in ("pump_leakage", "white_noise"):
        with fuelsim.load(small_suite / f"{fault}.h5") as ds:
            head = int(ds.attrs["healthy_runs"])
            x, labels = ds.windows(200, 100, runs=range(head, head + 3))
            out[fault] = x[labels["start"] >= 1200]
    return out


def test_the_rnn_vae_learns_healthy_windows_and_flags_a_leaky_pump(data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    epochs = []
    threads = torch.get_num_threads()
    detector = RNN_VAE(seed=0, progress=lambda *a: epochs.append(a), **TINY_RNN).fit(data["train"])
    assert epochs == [("rnn_vae seed 0", i, 8) for i in range(1, 9)]
    assert detector.history[-1] < detector.history[0]
    healthy, leaky = detector.score(data["healthy"]), detector.score(data["pump_leakage"])
    assert healthy.shape == (len(data["healthy"]),) and np.isfinite(healthy).all()
    # better than a constant Gaussian per signal on healthy windows it never saw ...
    assert healthy.mean() < CONSTANT_GAUSSIAN_NLL
    # ... and a leaky pump's windows are less likely
    labels = np.r_[np.zeros(len(healthy), bool), np.ones(len(leaky), bool)]
    assert ev.auroc(labels, np.r_[healthy, leaky]) > 0.9
    assert torch.get_num_threads() == threads and not torch.are_deterministic_algorithms_enabled()  # restored
    assert list(tmp_path.iterdir()) == []  # nothing saved


def test_the_rnn_vae_repeats_itself_for_a_seed(data):
    tiny = {**TINY_RNN, "epochs": 2}
    first = RNN_VAE(seed=3, **tiny).fit(data["train"]).score(data["white_noise"])
    again = RNN_VAE(seed=3, **tiny).fit(data["train"]).score(data["white_noise"])
    other = RNN_VAE(seed=4, **tiny).fit(data["train"]).score(data["white_noise"])
    assert np.array_equal(first, again) and not np.array_equal(first, other)


def test_the_som_vae_finds_the_phases(data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    truth = data["phases20"]
    states = SOM_VAE(9, seed=0, **TINY_SOM).fit(data["train20"]).predict(data["test20"])
    assert states.shape == truth.shape and set(states.tolist()) <= set(range(9))
    majority = ev.purity(truth, np.zeros(len(truth), dtype=int))  # one state for every window
    assert ev.purity(truth, states) > majority + 0.2 and ev.nmi(truth, states) > 0.3
    again = SOM_VAE(9, seed=0, **TINY_SOM).fit(data["train20"]).predict(data["test20"])
    assert np.array_equal(states, again)
    assert list(tmp_path.iterdir()) == []


def test_the_som_vae_map_and_its_neighbours():
    model = som_vae.SOMVAE(13, (3, 3), som_vae.DEFAULTS)
    # node 0 (a corner) stands in for its missing neighbours up and left; node 4 is the centre
    assert model.neighbours(torch.tensor([0, 4])).tolist() == [[0, 0, 3, 0, 1], [4, 1, 7, 3, 5]]
    with pytest.raises(ParameterError, match="square number of states"):
        SOM_VAE(10)
    with pytest.raises(ParameterError, match="rnn_vae has no setting 'layers'"):
        RNN_VAE(layers=2)


def test_the_cli_trains_both_models(small_suite, tmp_path, monkeypatch):
    # the models' defaults shrunk further: this checks the plumbing, the tests above the learning
    monkeypatch.setattr(rnn_vae, "DEFAULTS", rnn_vae.Config(**{**TINY_RNN, "epochs": 3, "max_windows": 300}))
    monkeypatch.setattr(som_vae, "DEFAULTS", som_vae.Config(**{**TINY_SOM, "epochs": 2, "max_windows": 300}))
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--data", str(small_suite), "--detector", "rnn_vae", "--seeds", "1",
                                 "--stride", "200", "--json"])  # fmt: skip
    assert result.exit_code == 0, result.output
    [report] = json.loads(result.stdout)["reports"]
    assert report["detector"] == "rnn_vae" and report["model"]["epochs"] == 3 and len(report["fit_seconds"]) == 1
    assert report["faults"]["prv_leakage"]["auroc"] == 1.0  # the relief valve's leak shows in Flow_PRV
    result = runner.invoke(app, ["evaluate", "--data", str(small_suite), "--discretize", "--detector", "som_vae",
                                 "--seeds", "1"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert result.stdout.count("| som_vae |") == 9 and "| som_vae | 9 | 20 | 0.7988 |" in result.stdout
    assert "som_vae: Model: hidden 24, batch_size 64, learning_rate 0.002, max_windows 300, epochs 2, latent 16" in (
        result.stdout
    )
    assert list(tmp_path.iterdir()) == []
