"""The reference's operating-phase labels UID1 and UID2 per sample (docs/model.md section 7).

They are fixed by the reference throttle and motor ramp and are the same for every run. Each phase is
given by the 0-based index of its first sample on the 6001-point grid.
"""

from __future__ import annotations

import numpy as np

from fuelsim.model.inputs import N_SAMPLES

# (label, first sample index); the reference lists 1-based rows 1, 1002, 1240 and 1, 2403, 3002, 3402, 4002.
UID1_PHASES = (("idle", 0), ("ramp up", 1001), ("running", 1239))
UID2_PHASES = (("slow1", 0), ("accelerating", 2402), ("fast", 3001), ("decelerating", 3401), ("slow2", 4001))


def phase_labels(phases: tuple[tuple[str, int], ...]) -> np.ndarray:
    """One label per sample (array of str) for a table of (label, first index)."""
    labels = np.empty(N_SAMPLES, dtype=object)
    starts = [start for _, start in phases] + [N_SAMPLES]
    for (label, _), start, stop in zip(phases, starts[:-1], starts[1:], strict=True):
        labels[start:stop] = label
    return labels.astype(str)
