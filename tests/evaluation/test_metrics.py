"""The metrics against hand-computed cases, their edge cases, and the published implementations."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from fuelsim import evaluation as ev
from fuelsim.errors import ParameterError

LABELS = [0, 1, 1, 0, 0, 1]
FLAGS = [0, 0, 1, 0, 1, 0]


def test_importable_without_casadi():
    code = "import sys, fuelsim.evaluation; assert 'casadi' not in sys.modules and 'sklearn' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_hand_computed_cases():
    c = ev.composite_f1(LABELS, FLAGS)  # precision 1/2 (one of two flags true), events [1,2] found, [5] missed
    assert (c.precision, c.recall, c.f1) == (0.5, 0.5, 0.5)
    pa = ev.point_adjusted_f1(LABELS, FLAGS)  # event [1,2] adjusted: tp 2, fp 1, fn 1
    assert pa.precision == pytest.approx(2 / 3) and pa.recall == pytest.approx(2 / 3)
    pw = ev.pointwise_f1(LABELS, FLAGS)
    assert (pw.precision, pw.recall) == (0.5, pytest.approx(1 / 3))
    assert ev.pa_k_f1(LABELS, FLAGS, 50).recall == pytest.approx(1 / 3)  # 1 of 2 flagged is not > 50 %
    assert ev.pa_k_f1(LABELS, FLAGS, 49).recall == pytest.approx(2 / 3)  # ... but > 49 %


def test_the_all_positive_detector_on_the_papers_split():
    """50 healthy and 950 faulty runs, every sample flagged: precision 0.95, recall 1, F1 0.974359."""
    labels = np.zeros((1000, 200), dtype=bool)
    labels[50:] = True
    result = ev.composite_f1(labels, np.ones_like(labels))
    assert result.precision == pytest.approx(0.95) and result.recall == 1.0
    assert round(result.f1, 6) == 0.974359


def test_edge_cases():
    nothing = ev.composite_f1([0, 1, 1, 0], [0, 0, 0, 0])
    assert (nothing.precision, nothing.recall, nothing.f1) == (0.0, 0.0, 0.0)
    with pytest.warns(ev.EvaluationWarning, match="no event"):
        none = ev.composite_f1([0, 0, 0], [0, 1, 0])
    assert math.isnan(none.recall) and none.precision == 0.0 and math.isnan(none.f1)
    # an event that reaches the end of the series keeps its last sample (Garg et al.'s code drops it)
    assert ev.composite_f1([0, 0, 1], [0, 0, 1]).recall == 1.0
    # 2-D: an event never crosses a run boundary
    two = np.array([[0, 1, 1], [1, 1, 0]])
    assert ev.events(two) == [(0, 1, 3), (1, 0, 2)]
    assert ev.composite_f1(two, [[0, 0, 1], [0, 0, 0]]).recall == 0.5
    for bad, message in (([0, 2], "boolean"), ([[[0]]], "shape"), ([], "shape")):
        with pytest.raises(ParameterError, match=message):
            ev.composite_f1(bad, bad)
    with pytest.raises(ParameterError, match="differ in shape"):
        ev.composite_f1([0, 1], [0, 1, 1])
    with pytest.raises(ParameterError, match=r"k=101 is out of range \[0, 100\]"):
        ev.pa_k_f1(LABELS, FLAGS, 101)


def test_run_level_metrics():
    labels, scores = [0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8]
    assert ev.auroc(labels, scores) == 0.75
    assert ev.auroc([0, 1], [0.5, 0.5]) == 0.5  # a tie counts one half
    assert ev.auprc(labels, scores) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    assert ev.tpr_at_far(labels, scores, 0.0) == 0.5  # above the highest negative (0.4)
    assert ev.tpr_at_far(labels, scores, 0.5) == 1.0  # one false alarm of two allowed: above 0.1
    with pytest.raises(ParameterError, match="both positive and negative"):
        ev.auroc([1, 1], [0.2, 0.3])
    delays = ev.detection_delay([[0, 0, 1, 1], [0, 0, 0, 0], [1, 0, 0, 1]], [1, 1, 2], sample_time_s=0.5)
    assert delays[0] == 0.5 and math.isnan(delays[1]) and delays[2] == 0.5  # a flag before onset does not count


def test_discretisation_metrics():
    truth, clusters = [0, 0, 1, 1, 2, 2], [5, 5, 6, 6, 6, 7]
    assert ev.purity(truth, clusters) == pytest.approx(5 / 6)
    assert ev.nmi(truth, truth) == 1.0 and ev.ari(truth, truth) == 1.0
    assert ev.ari([0, 0, 0], [1, 1, 1]) == 1.0 and ev.nmi([0, 0], [1, 1]) == 1.0


@pytest.mark.parametrize("seed", range(40))
def test_agreement_with_the_published_implementations(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 300))
    labels = np.zeros(n, dtype=int)
    for _ in range(int(rng.integers(1, 6))):
        a = int(rng.integers(0, n))
        labels[a : a + int(rng.integers(1, 30))] = 1
    flags = (rng.random(n) < rng.uniform(0.02, 0.5)).astype(int)

    from tsadmetrics.metrics.tem.tpdm.CompositeFScore import CompositeFScore
    from tsadmetrics.metrics.tem.tpdm.PointadjustedFScore import PointadjustedFScore

    ours = ev.composite_f1(labels, flags)
    assert ours.f1 == pytest.approx(CompositeFScore().compute(labels, flags), abs=1e-12)
    assert ev.point_adjusted_f1(labels, flags).f1 == pytest.approx(
        PointadjustedFScore().compute(labels, flags), abs=1e-12
    )

    from tadpak.pak import pak

    for k in (0, 20, 50, 80):
        adjusted = pak(flags.astype(float), labels, 0.5, k=k)
        expected = ev.pointwise_f1(labels, adjusted.astype(int))
        assert ev.pa_k_f1(labels, flags, k).f1 == pytest.approx(expected.f1, abs=1e-12)

    from sklearn import metrics as sk

    truth, clusters = rng.integers(0, 4, n), rng.integers(0, int(rng.integers(1, 9)), n)
    assert ev.nmi(truth, clusters) == pytest.approx(sk.normalized_mutual_info_score(truth, clusters), abs=1e-10)
    assert ev.ari(truth, clusters) == pytest.approx(sk.adjusted_rand_score(truth, clusters), abs=1e-10)
    run_labels = rng.integers(0, 2, 30)
    run_labels[:2] = (0, 1)
    run_scores = np.round(rng.random(30), 1)  # with ties
    assert ev.auroc(run_labels, run_scores) == pytest.approx(sk.roc_auc_score(run_labels, run_scores), abs=1e-12)
    assert ev.auprc(run_labels, run_scores) == pytest.approx(
        sk.average_precision_score(run_labels, run_scores), abs=1e-12
    )
