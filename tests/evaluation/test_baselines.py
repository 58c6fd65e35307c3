"""Baseline detectors and discretisers: they find what they should, on synthetic and on real runs."""

from __future__ import annotations

import numpy as np
import pytest

from fuelsim import evaluation as ev
from fuelsim.errors import ParameterError
from fuelsim.evaluation.baselines import DETECTORS, SOM_SIZES, gmm_clusters, kmeans_clusters, window_features


def _synthetic(rng, n, shift=0.0, scale=1.0, broken=False):
    """Windows of three signals driven by one latent signal (as the circuit's are by speed and
    throttle); a fault shifts and scales them, or breaks their coupling."""
    latent = rng.normal(size=(n, 40, 1)).cumsum(axis=1) * 0.3 + rng.normal(size=(n, 1, 1))
    noise = rng.normal(size=(n, 40, 3)) * 0.05
    coupling = np.array([1.0, 2.0, 1.0 if broken else -1.0])
    return (latent * coupling + noise) * scale + shift


def test_window_features():
    windows = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2)
    f = window_features(windows)
    assert f.shape == (2, 10)
    np.testing.assert_allclose(f[0, :2], [3.0, 4.0])  # means of the two signals of window 0
    np.testing.assert_allclose(f[0, 4:6], [0.0, 0.0])  # constant first differences
    with pytest.raises(ParameterError, match="windows must be"):
        window_features(np.zeros((3, 1, 2)))


@pytest.mark.parametrize(
    "name",
    sorted(n for n, d in DETECTORS.items() if not getattr(d, "needs_runs", False) and not getattr(d, "trains", False)),
)  # the neural models: tests/evaluation/test_ml_models.py
def test_every_window_detector_scores_shifted_windows_higher(name):
    rng = np.random.default_rng(1)
    train, healthy = _synthetic(rng, 300), _synthetic(rng, 100)
    faulty = _synthetic(rng, 100, shift=1.0, scale=1.5, broken=True)
    phases = np.array(["a", "b"] * 150)
    detector = DETECTORS[name]().fit(train, phases)
    scores = np.concatenate([detector.score(healthy, phases[:100]), detector.score(faulty, phases[:100])])
    labels = np.r_[np.zeros(100, bool), np.ones(100, bool)]
    assert ev.auroc(labels, scores) > 0.9


def test_phase_mahalanobis_needs_every_phase_in_training():
    rng = np.random.default_rng(2)
    detector = DETECTORS["phase_mahalanobis"]().fit(_synthetic(rng, 50), np.array(["a"] * 50))
    with pytest.raises(ParameterError, match="phase 'b' has no training windows"):
        detector.score(_synthetic(rng, 2), np.array(["a", "b"]))


def test_discretisers_recover_separated_groups():
    rng = np.random.default_rng(3)
    groups = [_synthetic(rng, 60, shift=s) for s in (0.0, 6.0, 12.0)]
    truth = np.repeat([0, 1, 2], 60)
    windows = np.concatenate(groups)
    for clusters in (kmeans_clusters(windows, 3), gmm_clusters(windows, 3)):
        assert ev.purity(truth, clusters) > 0.95 and ev.ari(truth, clusters) > 0.9
    assert SOM_SIZES == (9, 36, 144)
    assert len(np.unique(kmeans_clusters(windows, 9))) == 9


def test_the_pca_residual_tells_leaky_pumps_from_healthy_runs(tmp_path):
    """Trained on 4 healthy runs, scored on 2 other healthy and 4 leaky ones: run maximum of the window scores."""
    from conftest import small_dataset

    import fuelsim

    path = small_dataset(tmp_path / "leak.h5", runs=10, healthy_runs=6)
    with fuelsim.load(path) as ds:
        train, _ = ds.windows(400, 400, runs=range(4))
        test, labels = ds.windows(400, 400, runs=range(4, 10))
    detector = DETECTORS["pca_spe"]().fit(train)
    scores = detector.score(test)
    runs = np.unique(labels["run"])
    run_scores = np.array([scores[labels["run"] == r].max() for r in runs])
    assert ev.auroc(runs >= 6, run_scores) == 1.0


def test_the_run_level_residual_sees_a_shift_that_single_windows_hide():
    """Runs of 40 windows in two phases; faulty runs shift one signal by 0.3 sample-noise std in
    phase b: a single window barely shows it, the run's phase average does. (The features here are
    independent noise, so the subspace keeps half the variance, not 99 %.)"""
    rng = np.random.default_rng(4)

    def runs(n, shift):
        windows = rng.normal(size=(n * 40, 20, 3))
        phases = np.tile(np.repeat(["a", "b"], 20), n)
        windows[phases == "b", :, 2] += shift
        return windows, phases, np.repeat(np.arange(n), 40)

    detector = DETECTORS["run_phase_spe"](variance=0.5)
    x, phases, run = runs(60, 0.0)
    detector.fit(x, phases, run)
    healthy, faulty = runs(20, 0.0), runs(20, 0.3)
    last = [detector.score(*data)[39::40] for data in (healthy, faulty)]  # each run's last window
    labels = np.r_[np.zeros(20, bool), np.ones(20, bool)]
    assert ev.auroc(labels, np.concatenate(last)) > 0.9
    early = detector.score(*healthy)
    assert np.isnan(early[:10]).all() and np.isfinite(early[39])  # scored once both phases have 10 windows
    window_level = DETECTORS["pca_spe"](variance=0.5).fit(x)
    scores = np.concatenate([window_level.score(healthy[0]), window_level.score(faulty[0])])
    assert ev.auroc(np.repeat(labels, 40), scores) < 0.7
