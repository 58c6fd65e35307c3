"""HDF5 attributes and string datasets as plain Python values: one decoder for every reader."""

from __future__ import annotations

import numpy as np


def plain(value):
    """An attribute as a plain Python value: bytes decoded, numpy scalars unwrapped, arrays as lists."""
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return plain(value.item())
    return value


def decode_strings(values) -> list[str]:
    """A string attribute or dataset (bytes or str, any shape) as a flat list of str."""
    return [v.decode(errors="replace") if isinstance(v, bytes) else str(v) for v in np.asarray(values).ravel()]
