"""Detection and discretisation metrics, implemented from their definitions (docs/evaluation.md).

numpy only (importable without CasADi or scikit-learn). Sample-level metrics take boolean arrays of
labels and flags of shape (n_samples,) or (n_runs, n_samples); in 2-D an event (a maximal run of
positive labels) never crosses from one run into the next. Run-level metrics take one label and one
score per run.

- `composite_f1` (Garg et al. 2021, doi:10.1109/TNNLS.2021.3105827): time-wise precision (0 when
  nothing is flagged), event-wise recall (an event is found if any of its samples is flagged), F1 =
  2PR / (P + R), 0 when both are 0. Without events recall is NaN (with an `EvaluationWarning`).
  Garg et al.'s published code loses the last sample of an event that reaches the end of a series;
  this is the definition, with that sample counted.
- `point_adjusted_f1` and `pa_k_f1` (Kim et al. 2022, AAAI): a true event with c of its L samples
  flagged counts as wholly flagged when c / L > k / 100, strictly (as the authors' `tadpak`); k = 0
  is the classic point adjustment, k = 100 the plain point-wise F1.
- `auroc`, `auprc` (average precision), `tpr_at_far`, `detection_delay`: over runs.
- `purity`, `nmi` (arithmetic-mean normalisation, as scikit-learn's default), `ari`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from fuelsim.errors import ParameterError


class EvaluationWarning(UserWarning):
    """A metric that is undefined for its input (e.g. recall without any true event)."""


@dataclass(frozen=True)
class Scores:
    """Precision, recall and their F1."""

    precision: float
    recall: float
    f1: float


def _binary(name: str, values) -> np.ndarray:
    array = np.asarray(values)
    if array.dtype != bool:
        if array.dtype.kind not in "iuf" or not np.isin(array, (0, 1)).all():
            raise ParameterError(f"{name} must be boolean (or 0/1), got values {np.unique(array)[:5]}")
        array = array.astype(bool)
    if array.ndim not in (1, 2) or array.size == 0:
        raise ParameterError(f"{name} must have shape (n_samples,) or (n_runs, n_samples), got {array.shape}")
    return array


def _pair(labels, flags) -> tuple[np.ndarray, np.ndarray]:
    labels, flags = _binary("labels", labels), _binary("flags", flags)
    if labels.shape != flags.shape:
        raise ParameterError(f"labels {labels.shape} and flags {flags.shape} differ in shape")
    return np.atleast_2d(labels), np.atleast_2d(flags)


def events(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """(run, start, stop) of every maximal run of positive labels, stop exclusive, per run."""
    out = []
    for r, row in enumerate(np.atleast_2d(labels)):
        padded = np.concatenate([[False], row, [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(padded))
        out += [(r, int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    return out


def _f1(precision: float, recall: float) -> float:
    if math.isnan(recall) or math.isnan(precision):
        return math.nan
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def _precision(labels: np.ndarray, flags: np.ndarray) -> float:
    flagged = int(flags.sum())
    return 0.0 if flagged == 0 else float((flags & labels).sum()) / flagged


def composite_f1(labels, flags) -> Scores:
    """Time-wise precision, event-wise recall and their F1 (module docstring)."""
    labels, flags = _pair(labels, flags)
    found = [bool(flags[r, a:b].any()) for r, a, b in events(labels)]
    if not found:
        warnings.warn("composite_f1: the labels hold no event, recall is undefined (NaN)", EvaluationWarning, 2)
        recall = math.nan
    else:
        recall = sum(found) / len(found)
    precision = _precision(labels, flags)
    return Scores(precision, recall, _f1(precision, recall))


def pa_k_f1(labels, flags, k: float) -> Scores:
    """Point-wise precision, recall and F1 after the PA%K adjustment (module docstring)."""
    if isinstance(k, bool) or not isinstance(k, int | float) or not 0 <= k <= 100:
        raise ParameterError(f"k={k!r} is out of range [0, 100] (per cent of an event's samples)")
    labels, flags = _pair(labels, flags)
    adjusted = flags.copy()
    for r, a, b in events(labels):
        if flags[r, a:b].sum() > k / 100 * (b - a):
            adjusted[r, a:b] = True
    positives = int(labels.sum())
    if positives == 0:
        warnings.warn("pa_k_f1: the labels hold no event, recall is undefined (NaN)", EvaluationWarning, 2)
        recall = math.nan
    else:
        recall = float((adjusted & labels).sum()) / positives
    precision = _precision(labels, adjusted)
    return Scores(precision, recall, _f1(precision, recall))


def point_adjusted_f1(labels, flags) -> Scores:
    """The classic point adjustment: an event with any flagged sample counts as wholly flagged."""
    return pa_k_f1(labels, flags, 0)


def pointwise_f1(labels, flags) -> Scores:
    """Precision, recall and F1 over samples, without any adjustment."""
    return pa_k_f1(labels, flags, 100)


def _run_level(labels, scores) -> tuple[np.ndarray, np.ndarray]:
    labels = _binary("labels", labels).ravel()
    scores = np.asarray(scores, dtype=float).ravel()
    if scores.shape != labels.shape or not np.isfinite(scores).all():
        raise ParameterError(f"scores must be {labels.shape[0]} finite numbers, one per label")
    if labels.all() or not labels.any():
        raise ParameterError("run-level metrics need both positive and negative runs")
    return labels, scores


def auroc(labels, scores) -> float:
    """Area under the ROC curve: the probability that a positive run scores above a negative one
    (ties count one half), from the ranks (Mann-Whitney)."""
    labels, scores = _run_level(labels, scores)
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    i = 0
    while i < len(scores):
        j = i
        while j + 1 < len(scores) and sorted_scores[j + 1] == sorted_scores[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def auprc(labels, scores) -> float:
    """Average precision: sum over thresholds of (recall step) x precision, as scikit-learn computes it."""
    labels, scores = _run_level(labels, scores)
    thresholds = np.unique(scores)[::-1]
    n_pos = int(labels.sum())
    total, last_recall = 0.0, 0.0
    for t in thresholds:
        flagged = scores >= t
        tp = int((flagged & labels).sum())
        recall, precision = tp / n_pos, tp / int(flagged.sum())
        total += (recall - last_recall) * precision
        last_recall = recall
    return float(total)


def tpr_at_far(labels, scores, far: float) -> float:
    """The fraction of positive runs that score above the threshold at which at most `far` of the
    negative runs do (the strictest threshold that keeps the false-alarm rate within `far`)."""
    if not 0 <= far <= 1:
        raise ParameterError(f"far={far!r} is out of range [0, 1]")
    labels, scores = _run_level(labels, scores)
    negatives = np.sort(scores[~labels])[::-1]
    allowed = int(math.floor(far * len(negatives) + 1e-12))
    threshold = negatives[allowed] if allowed < len(negatives) else -math.inf
    return float((scores[labels] > threshold).mean())


def detection_delay(flags, onsets, sample_time_s: float = 0.005) -> np.ndarray:
    """Per run, seconds from its onset sample to its first flag at or after it (NaN: never flagged,
    or no onset, given as a negative index)."""
    flags = np.atleast_2d(_binary("flags", flags))
    onsets = np.atleast_1d(np.asarray(onsets))
    if onsets.shape != (flags.shape[0],) or onsets.dtype.kind not in "iu":
        raise ParameterError(f"onsets must be {flags.shape[0]} sample indices, one per run")
    out = np.full(flags.shape[0], np.nan)
    for r, onset in enumerate(onsets.tolist()):
        if 0 <= onset < flags.shape[1]:
            after = np.flatnonzero(flags[r, onset:])
            if after.size:
                out[r] = after[0] * sample_time_s
    return out


def _contingency(truth, clusters) -> np.ndarray:
    truth, clusters = np.asarray(truth).ravel(), np.asarray(clusters).ravel()
    if truth.shape != clusters.shape or truth.size == 0:
        raise ParameterError(f"truth {truth.shape} and clusters {clusters.shape} must be equal, non-empty")
    _, t = np.unique(truth, return_inverse=True)
    _, c = np.unique(clusters, return_inverse=True)
    table = np.zeros((t.max() + 1, c.max() + 1), dtype=np.int64)
    np.add.at(table, (t, c), 1)
    return table


def purity(truth, clusters) -> float:
    """The fraction of samples whose cluster's most common true class is their own."""
    table = _contingency(truth, clusters)
    return float(table.max(axis=0).sum() / table.sum())


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


def nmi(truth, clusters) -> float:
    """Normalised mutual information, I / mean(H_truth, H_clusters) (1 for identical partitions,
    1 when both are a single class)."""
    table = _contingency(truth, clusters)
    n = table.sum()
    h_t, h_c = _entropy(table.sum(axis=1)), _entropy(table.sum(axis=0))
    if h_t == 0 and h_c == 0:
        return 1.0
    nz = table > 0
    outer = np.outer(table.sum(axis=1), table.sum(axis=0))
    mi = float((table[nz] / n * np.log(table[nz] * n / outer[nz])).sum())
    denominator = (h_t + h_c) / 2
    return 0.0 if denominator == 0 else max(mi, 0.0) / denominator


def ari(truth, clusters) -> float:
    """Adjusted Rand index (Hubert and Arabie): 1 for identical partitions, about 0 by chance."""
    table = _contingency(truth, clusters)

    def pairs(x):
        return (x * (x - 1) / 2).sum()

    n = table.sum()
    index, a, b = pairs(table), pairs(table.sum(axis=1)), pairs(table.sum(axis=0))
    expected = a * b / (n * (n - 1) / 2) if n > 1 else 0.0
    maximum = (a + b) / 2
    if maximum == expected:
        return 1.0
    return float((index - expected) / (maximum - expected))
