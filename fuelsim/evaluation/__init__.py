"""The benchmark's metrics (numpy only: importable without CasADi); see `fuelsim.evaluation.metrics`."""

from fuelsim.evaluation.metrics import (
    EvaluationWarning,
    Scores,
    ari,
    auprc,
    auroc,
    composite_f1,
    detection_delay,
    events,
    nmi,
    pa_k_f1,
    point_adjusted_f1,
    pointwise_f1,
    purity,
    tpr_at_far,
)

__all__ = [
    "EvaluationWarning",
    "Scores",
    "ari",
    "auprc",
    "auroc",
    "composite_f1",
    "detection_delay",
    "events",
    "nmi",
    "pa_k_f1",
    "point_adjusted_f1",
    "pointwise_f1",
    "purity",
    "tpr_at_far",
]
