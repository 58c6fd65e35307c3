"""Seeded, deterministic training on a fixed number of CPU threads (imports torch).

A model is fitted inside `deterministic(seed)`: torch's global generator seeded (and restored
afterwards), deterministic algorithms, `THREADS` threads; batches are drawn by a generator of
their own. The same seed on the same machine and torch build gives the same weights, bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator

import numpy as np
import torch

from fuelsim.errors import ParameterError
from fuelsim.evaluation.baselines import Scaler

THREADS = 1  # one thread: reproducible sums, and room for the other core; 2 is barely faster on 2 shared cores
Progress = Callable[[str, int, int], None]  # (description, epochs done, epochs in all)


@dataclasses.dataclass(frozen=True)
class Config:
    """What both models share: GRU width, and Adam on at most `max_windows` training windows (a
    seeded subset) in batches of `batch_size` for `epochs`."""

    hidden: int = 48
    batch_size: int = 64
    learning_rate: float = 2e-3
    max_windows: int = 3000
    epochs: int = 12


def settings(defaults: Config, config: dict, name: str) -> Config:
    """`defaults` with the settings in `config`; ParameterError for a name it does not have."""
    unknown = set(config) - {f.name for f in dataclasses.fields(defaults)}
    if unknown:
        raise ParameterError(f"{name} has no setting {sorted(unknown)[0]!r}")
    return dataclasses.replace(defaults, **config)


@contextlib.contextmanager
def deterministic(seed: int, threads: int = THREADS) -> Iterator[None]:
    """Seed torch, force deterministic algorithms and `threads` threads; restore all three after."""
    previous = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            yield
    finally:
        torch.set_num_threads(previous[0])
        torch.use_deterministic_algorithms(previous[1])


class SignalScaler:
    """Per-signal standardisation over every sample of the training windows."""

    def fit(self, windows: np.ndarray) -> SignalScaler:
        self.scaler = Scaler().fit(windows.reshape(-1, windows.shape[-1]))
        return self

    def tensor(self, windows: np.ndarray, step: int = 1) -> torch.Tensor:
        """(n, length, signals) windows, standardised and every `step`-th sample kept, as float32."""
        x = self.scaler.transform(np.asarray(windows, dtype=float)[:, ::step])
        return torch.from_numpy(x.astype(np.float32))


def subset(n: int, most: int, seed: int) -> np.ndarray:
    """At most `most` of `n` indices, a seeded choice in their original order."""
    if n <= most:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, 0x5EB]).permutation(n)[:most])


def fit(
    model: torch.nn.Module,
    data: torch.Tensor,
    loss: Callable[[torch.Tensor, torch.Generator], torch.Tensor],
    *,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    seed: int,
    progress: Progress | None = None,
    description: str = "training",
) -> list[float]:
    """Adam on shuffled mini-batches of `data` (gradient norm clipped at 5); the mean loss per epoch."""
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=learning_rate)
    history = []
    model.train()
    for epoch in range(epochs):
        total = 0.0
        for batch in torch.randperm(len(data), generator=generator).split(batch_size):
            optimiser.zero_grad()
            value = loss(data[batch], generator)
            value.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            optimiser.step()
            total += float(value.detach()) * len(batch)
        history.append(total / len(data))
        if progress is not None:
            progress(description, epoch + 1, epochs)
    model.eval()
    return history


def train(build: Callable[[int], torch.nn.Module], windows: np.ndarray, config: Config, *, step: int, seed: int,
          progress: Progress | None, description: str):  # fmt: skip
    """(scaler, model, loss per epoch): `build(n_signals)` fitted inside `deterministic(seed)` on a
    seeded subset of `windows`, standardised by a scaler fitted on it, every `step`-th sample kept."""
    windows = np.asarray(windows)
    chosen = windows[subset(len(windows), config.max_windows, seed)]
    scaler = SignalScaler().fit(chosen)
    data = scaler.tensor(chosen, step)
    with deterministic(seed):
        model = build(windows.shape[-1])
        history = fit(
            model, data, model.loss, epochs=config.epochs, batch_size=config.batch_size,
            learning_rate=config.learning_rate, seed=seed, progress=progress, description=description,
        )  # fmt: skip
    return scaler, model, history


def batched(function: Callable[[torch.Tensor], torch.Tensor], data: torch.Tensor, size: int = 1024) -> np.ndarray:
    """`function` over `data` in batches without gradients, concatenated as a numpy array."""
    with torch.inference_mode():
        return torch.cat([function(part) for part in data.split(size)]).numpy()
