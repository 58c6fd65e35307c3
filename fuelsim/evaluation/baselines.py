"""Baseline detectors and discretisers on windows of runs (docs/evaluation.md, baselines).

Every baseline works on per-window features: for each signal the mean, standard deviation, standard
deviation of the first differences, minimum and maximum over the window (`window_features`),
standardised with a scaler fitted on the training windows only. A detector is fitted on healthy
training windows and scores windows (higher = more anomalous):

- `PCAResidual` (SPE): squared distance to the principal subspace that keeps `variance` of the
  training variance;
- `HotellingT2`: T^2 in that subspace;
- `PhaseMahalanobis`: Mahalanobis distance to the training windows of the same operating phase
  (the window's last UID label), with a ridge of `ridge` times the mean variance;
- `IsolationForestDetector`: scikit-learn's Isolation Forest, seeded;
- `RunPhaseResidual`: a run-level PCA residual of the per-phase averages of a run's windows;
- `rnn_vae` (optional extra `fuelsim[ml]`): the paper's RNN-VAE, `fuelsim.evaluation.ml.rnn_vae`.

Discretisers (`kmeans_clusters`, `gmm_clusters`) give each window a cluster at the SOM-VAE's map
sizes (9, 36, 144), to score with `purity`, `nmi` and `ari`; so does `som_vae` (optional extra `fuelsim[ml]`), the
paper's SOM-VAE, `fuelsim.evaluation.ml.som_vae`. The two ML entries are `LazyModel`s: torch is
imported only when one is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fuelsim.errors import ParameterError
from fuelsim.evaluation.ml import RNN_VAE, SOM_VAE

FEATURES = ("mean", "std", "diff_std", "min", "max")
SOM_SIZES = (9, 36, 144)


def window_features(windows: np.ndarray) -> np.ndarray:
    """(n_windows, length, n_signals) -> (n_windows, 5 n_signals): mean, std, std of first
    differences, min, max of each signal (feature-major: all means, then all stds, ...)."""
    windows = np.asarray(windows, dtype=float)
    if windows.ndim != 3 or windows.shape[1] < 2:
        raise ParameterError(f"windows must be (n_windows, length >= 2, n_signals), got {windows.shape}")
    diffs = np.diff(windows, axis=1)
    return np.concatenate(
        [windows.mean(axis=1), windows.std(axis=1), diffs.std(axis=1), windows.min(axis=1), windows.max(axis=1)],
        axis=1,
    )


@dataclass
class Scaler:
    """Standardisation fitted on training features (a constant feature is left unscaled)."""

    mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale: np.ndarray = field(default_factory=lambda: np.ones(0))

    def fit(self, x: np.ndarray) -> Scaler:
        self.mean = x.mean(axis=0)
        std = x.std(axis=0)
        self.scale = np.where(std > 0, std, 1.0)
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.scale


class _Subspace:
    """The principal subspace of standardised training features that keeps `variance` of their variance."""

    def __init__(self, variance: float = 0.99):
        if not 0 < variance <= 1:
            raise ParameterError(f"variance={variance!r} is out of range (0, 1]")
        self.variance = variance

    def fit(self, windows: np.ndarray, phases=None):
        x = window_features(windows)
        self.scaler = Scaler().fit(x)
        z = self.scaler.transform(x)
        _, s, vt = np.linalg.svd(z - z.mean(axis=0), full_matrices=False)
        explained = s**2 / max((s**2).sum(), 1e-300)
        k = int(np.searchsorted(np.cumsum(explained), self.variance - 1e-12) + 1)
        self.components = vt[: min(k, len(s))]
        self.center = z.mean(axis=0)
        self.latent_var = np.maximum(s[: len(self.components)] ** 2 / max(len(z) - 1, 1), 1e-12)
        return self

    def _project(self, windows):
        z = self.scaler.transform(window_features(windows)) - self.center
        return z, z @ self.components.T


class PCAResidual(_Subspace):
    """Squared prediction error (SPE, Q statistic) off the principal subspace."""

    name = "pca_spe"

    def score(self, windows, phases=None) -> np.ndarray:
        z, t = self._project(windows)
        return ((z - t @ self.components) ** 2).sum(axis=1)


class HotellingT2(_Subspace):
    """Hotelling's T^2 inside the principal subspace."""

    name = "hotelling_t2"

    def score(self, windows, phases=None) -> np.ndarray:
        _, t = self._project(windows)
        return (t**2 / self.latent_var).sum(axis=1)


class PhaseMahalanobis:
    """Mahalanobis distance to the training windows of the same phase (ridge-regularised)."""

    name = "phase_mahalanobis"

    def __init__(self, ridge: float = 1e-3):
        self.ridge = ridge

    def fit(self, windows, phases):
        x = window_features(windows)
        self.scaler = Scaler().fit(x)
        z = self.scaler.transform(x)
        phases = np.asarray(phases)
        self.stats = {}
        for phase in np.unique(phases):
            rows = z[phases == phase]
            mean = rows.mean(axis=0)
            cov = np.cov(rows, rowvar=False) if len(rows) > 1 else np.zeros((z.shape[1], z.shape[1]))
            cov = np.atleast_2d(cov) + self.ridge * max(float(np.trace(np.atleast_2d(cov))) / z.shape[1], 1.0) * np.eye(
                z.shape[1]
            )
            self.stats[phase] = (mean, np.linalg.inv(cov))
        return self

    def score(self, windows, phases) -> np.ndarray:
        z = self.scaler.transform(window_features(windows))
        phases = np.asarray(phases)
        unknown = set(np.unique(phases)) - set(self.stats)
        if unknown:
            raise ParameterError(f"phase {str(sorted(unknown)[0])!r} has no training windows")
        out = np.empty(len(z))
        for phase, (mean, precision) in self.stats.items():
            rows = phases == phase
            d = z[rows] - mean
            out[rows] = np.sqrt(np.einsum("ij,jk,ik->i", d, precision, d))
        return out


class IsolationForestDetector:
    """scikit-learn's Isolation Forest on the standardised features (score: minus its sample score)."""

    name = "isolation_forest"
    seeded = True

    def __init__(self, seed: int = 0, n_estimators: int = 200):
        self.seed, self.n_estimators = seed, n_estimators

    def fit(self, windows, phases=None):
        from sklearn.ensemble import IsolationForest

        x = window_features(windows)
        self.scaler = Scaler().fit(x)
        self.forest = IsolationForest(n_estimators=self.n_estimators, random_state=self.seed)
        self.forest.fit(self.scaler.transform(x))
        return self

    def score(self, windows, phases=None) -> np.ndarray:
        return -self.forest.score_samples(self.scaler.transform(window_features(windows)))


class RunPhaseResidual:
    """A run-level PCA residual: a run is the vector of its window features averaged per phase
    (phases x features), standardised over the training runs, and its score the squared distance
    to their principal subspace (99 % of the variance). Averaging a phase's windows removes the
    motor noise that hides small faults (the bypass orifice) from every single window.

    Causal: once every phase has `min_windows` windows (or all it has in the shortest training run),
    each window is scored by the averages of its run's windows so far (before that: NaN, not
    scored). The run's score is its last sample's (`run_score = "last"`): the whole run averaged."""

    name = "run_phase_spe"
    needs_runs = True
    run_score = "last"

    def __init__(self, variance: float = 0.99, min_windows: int = 10):
        self.variance, self.min_windows = variance, min_windows

    def _runs(self, windows, phases, runs):
        """Per run: (feature rows in window order, phase index of each) ."""
        f = window_features(windows)
        phases, runs = np.asarray(phases), np.asarray(runs)
        index = {p: i for i, p in enumerate(self.phases)}
        for phase in set(phases.tolist()) - set(index):
            raise ParameterError(f"phase {str(phase)!r} has no training windows")
        for run in dict.fromkeys(runs.tolist()):
            rows = np.flatnonzero(runs == run)
            yield f[rows], np.array([index[p] for p in phases[rows]])

    def _averages(self, f, which):
        sums = np.zeros((len(self.phases), f.shape[1]))
        np.add.at(sums, which, f)
        counts = np.bincount(which, minlength=len(self.phases))
        return (sums / np.maximum(counts, 1)[:, None]).ravel(), counts

    def fit(self, windows, phases, runs):
        self.phases = sorted(set(np.asarray(phases).tolist()))
        vectors, counts = zip(*(self._averages(f, w) for f, w in self._runs(windows, phases, runs)), strict=True)
        self.ready_counts = np.minimum(self.min_windows, np.min(counts, axis=0))
        x = np.array(vectors)
        self.scaler = Scaler().fit(x)
        z = self.scaler.transform(x)
        _, s, vt = np.linalg.svd(z - z.mean(axis=0), full_matrices=False)
        explained = s**2 / max((s**2).sum(), 1e-300)
        k = int(np.searchsorted(np.cumsum(explained), self.variance - 1e-12) + 1)
        self.components, self.center = vt[: min(k, len(s))], z.mean(axis=0)
        return self

    def _spe(self, vectors: np.ndarray) -> np.ndarray:
        z = self.scaler.transform(vectors) - self.center
        return ((z - (z @ self.components.T) @ self.components) ** 2).sum(axis=1)

    def score(self, windows, phases, runs) -> np.ndarray:
        """One score per window, from its run's averages up to it (NaN until every phase is ready)."""
        parts = []
        for f, which in self._runs(windows, phases, runs):
            one_hot = np.zeros((len(which), len(self.phases)))
            one_hot[np.arange(len(which)), which] = 1
            counts = one_hot.cumsum(axis=0)  # windows of each phase so far
            sums = np.einsum("wp,wf->wpf", one_hot, f).cumsum(axis=0)
            vectors = (sums / np.maximum(counts, 1)[:, :, None]).reshape(len(which), -1)
            ready = (counts >= self.ready_counts).all(axis=1)
            scores = np.full(len(which), np.nan)
            if ready.any():
                scores[ready] = self._spe(vectors[ready])
            parts.append(scores)
        return np.concatenate(parts)


DETECTORS = {
    d.name: d for d in (PCAResidual, HotellingT2, PhaseMahalanobis, IsolationForestDetector, RunPhaseResidual, RNN_VAE)
}


class _Discretiser:
    """Clusters of standardised window features: fitted on training windows, assigned to others."""

    def __init__(self, k: int, seed: int = 0):
        self.k, self.seed = k, seed

    def fit(self, windows) -> _Discretiser:
        x = window_features(windows)
        self.scaler = Scaler().fit(x)
        self.model = self._model().fit(self.scaler.transform(x))
        return self

    def predict(self, windows) -> np.ndarray:
        return self.model.predict(self.scaler.transform(window_features(windows)))


class KMeansDiscretiser(_Discretiser):
    """k-means (k-means++ start, 10 restarts)."""

    name = "kmeans"

    def _model(self):
        from sklearn.cluster import KMeans

        return KMeans(n_clusters=self.k, n_init=10, random_state=self.seed)


class GMMDiscretiser(_Discretiser):
    """A Gaussian mixture with diagonal covariances."""

    name = "gmm"

    def _model(self):
        from sklearn.mixture import GaussianMixture

        return GaussianMixture(n_components=self.k, covariance_type="diag", random_state=self.seed, reg_covar=1e-4)


DISCRETISERS = {d.name: d for d in (KMeansDiscretiser, GMMDiscretiser, SOM_VAE)}


def kmeans_clusters(windows, k: int, seed: int = 0) -> np.ndarray:
    """k-means clusters of the windows themselves (fitted on them)."""
    return KMeansDiscretiser(k, seed).fit(windows).predict(windows)


def gmm_clusters(windows, k: int, seed: int = 0) -> np.ndarray:
    """Gaussian-mixture clusters of the windows themselves (fitted on them)."""
    return GMMDiscretiser(k, seed).fit(windows).predict(windows)
