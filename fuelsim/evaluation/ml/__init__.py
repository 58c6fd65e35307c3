"""The reference paper's neural models, the optional extra `fuelsim[ml]` (PyTorch, CPU).

- `rnn_vae`: the RNN-VAE detector, windows scored by their negative reconstruction log-likelihood;
- `som_vae`: the SOM-VAE discretiser (Fortuin et al. 2019), a discrete state per window;
- `networks`: the recurrent encoder and decoder both use; `training`: seeded, deterministic
  fitting on a fixed number of threads, reporting its epochs.

Nothing in this module imports torch. The registries (`fuelsim.evaluation.baselines.DETECTORS`
and `DISCRETISERS`) hold `LazyModel` entries that import their module only when a model is built;
without torch that raises `ExtraMissing` (exit 2 in the CLI) naming the extra to install, and
`fuelsim evaluate` leaves the entry out of `all` with a note in the report.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass

from fuelsim.errors import ExtraMissing

INSTALL_HINT = "pip install 'fuelsim[ml]'"


def torch_available() -> bool:
    """Whether torch can be imported (without importing it)."""
    try:
        return importlib.util.find_spec("torch") is not None
    except (ImportError, ValueError):  # a module set to None in sys.modules, or a broken install
        return False


def require_torch(what: str):
    """The torch module, or ExtraMissing saying that `what` needs the `ml` extra."""
    try:
        import torch
    except ImportError:
        raise ExtraMissing(f"{what} needs PyTorch, which is not installed: {INSTALL_HINT}") from None
    return torch


@dataclass(frozen=True)
class LazyModel:
    """A registry entry whose class lives in a module that imports torch: imported when built.

    Calling it builds the model (`seed` and `progress` as keywords); `available()` says whether
    it can be built here."""

    name: str
    module: str
    attr: str
    description: str
    trains = True  # a neural model: seeded, and it reports its training epochs to `progress`

    def available(self) -> bool:
        return torch_available()

    def load(self) -> type:
        require_torch(f"{self.description} ({self.name})")
        return getattr(importlib.import_module(self.module), self.attr)

    def __call__(self, *args, **kwargs):
        return self.load()(*args, **kwargs)


RNN_VAE = LazyModel("rnn_vae", "fuelsim.evaluation.ml.rnn_vae", "RNNVAEDetector", "the RNN-VAE detector")
SOM_VAE = LazyModel("som_vae", "fuelsim.evaluation.ml.som_vae", "SOMVAEDiscretiser", "the SOM-VAE discretiser")


def split_available(registry: dict, names: list[str]) -> tuple[list[str], dict[str, str]]:
    """`names` that can be built here, and a note per name left out (its extra is not installed)."""
    kept, skipped = [], {}
    for name in names:
        entry = registry[name]
        if isinstance(entry, LazyModel) and not entry.available():
            skipped[name] = f"skipped: PyTorch is not installed ({INSTALL_HINT})"
        else:
            kept.append(name)
    return kept, skipped
