"""The SOM-VAE discretiser (Fortuin et al. 2019; imports torch; built through `fuelsim.evaluation.ml.SOM_VAE`).

An encoder maps a window of the standardised signals to z_e; the nearest of the k1 x k2 embeddings
of a self-organising map grid is z_q, the window's discrete state (row-major index). Two decoders
reconstruct the window, one from z_e, one from z_q. The loss, as the authors' code has it:

    L = MSE(x, dec_e(z_e)) + MSE(x, dec_q(z_q)) + alpha ||z_e - z_q||^2 + beta sum_n ||e_n - sg(z_e)||^2

where the commitment term (alpha) pulls encoder and winner together, and the SOM term (beta) pulls
the winner and its four grid neighbours n (an edge node standing in for a missing neighbour) toward
the encoding, sg being stop-gradient; each squared distance averaged over the latent dimensions.
The argmin is not differentiable: dec_q's gradient reaches the embedding through z_q and the encoder
through a straight-through copy to z_e. The authors' probabilistic extension (a Markov transition
model and a smoothness loss over consecutive states) is left out: the paper scores states only.

The paper gives no architecture or hyper-parameters beyond the map sizes and sequence lengths;
`Config` holds ours (docs/evaluation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fuelsim.errors import ParameterError
from fuelsim.evaluation.ml import training
from fuelsim.evaluation.ml.networks import Decoder, Encoder


@dataclass(frozen=True)
class Config(training.Config):
    """The shared settings, the latent size, the loss weights; windows longer than `max_steps`
    samples keep every k-th sample to fit it."""

    latent: int = 16
    epochs: int = 15
    max_steps: int = 50
    alpha: float = 1.0  # commitment (the authors' default)
    beta: float = 0.9  # SOM neighbourhood (the authors' default)


DEFAULTS = Config()  # what a model is built with, less the settings passed to it


class SOMVAE(nn.Module):
    def __init__(self, n_signals: int, shape: tuple[int, int], config: Config):
        super().__init__()
        self.shape, self.config = shape, config
        self.encoder = Encoder(n_signals, config.hidden, config.latent)
        self.decoder_e = Decoder(config.latent, config.hidden, n_signals)
        self.decoder_q = Decoder(config.latent, config.hidden, n_signals)
        self.embeddings = nn.Parameter(0.05 * torch.randn(shape[0] * shape[1], config.latent))

    def assign(self, z_e: torch.Tensor) -> torch.Tensor:
        """The index of each encoding's nearest embedding."""
        return torch.cdist(z_e, self.embeddings).argmin(dim=1)

    def neighbours(self, k: torch.Tensor) -> torch.Tensor:
        """(batch, 5) indices: the node and its grid neighbours up, down, left, right (clamped at the edges)."""
        rows, cols = self.shape
        i, j = k // cols, k % cols
        steps = ((i, j), ((i - 1).clamp(min=0), j), ((i + 1).clamp(max=rows - 1), j),
                 (i, (j - 1).clamp(min=0)), (i, (j + 1).clamp(max=cols - 1)))  # fmt: skip
        return torch.stack([a * cols + b for a, b in steps], dim=1)

    def loss(self, x: torch.Tensor, generator=None) -> torch.Tensor:
        z_e = self.encoder(x)
        k = self.assign(z_e.detach())
        z_q = self.embeddings[k]
        steps = x.shape[1]
        reconstruction = ((self.decoder_e(z_e, steps) - x) ** 2).mean() + (
            (self.decoder_q(z_q + z_e - z_e.detach(), steps) - x) ** 2
        ).mean()
        commitment = ((z_e - z_q) ** 2).mean()
        som = ((self.embeddings[self.neighbours(k)] - z_e.detach().unsqueeze(1)) ** 2).mean()
        return reconstruction + self.config.alpha * commitment + self.config.beta * som

    def states(self, x: torch.Tensor) -> torch.Tensor:
        return self.assign(self.encoder(x))


class SOMVAEDiscretiser:
    """fit(windows), predict(windows) -> a state in [0, k) per window; k = 9, 36, 144 are the
    paper's [3,3], [6,6] and [12,12] maps (any square k is a k^0.5 x k^0.5 map)."""

    name = "som_vae"

    def __init__(self, k: int, seed: int = 0, progress: training.Progress | None = None, **config):
        side = math.isqrt(k)
        if k < 1 or side * side != k:
            raise ParameterError(f"som_vae needs a square number of states (a square map), got {k}")
        self.k, self.shape, self.seed, self.progress = k, (side, side), seed, progress
        self.config = training.settings(DEFAULTS, config, self.name)

    def fit(self, windows: np.ndarray) -> SOMVAEDiscretiser:
        self.step = max(1, math.ceil(np.shape(windows)[1] / self.config.max_steps))
        self.scaler, self.model, self.history = training.train(
            lambda n_signals: SOMVAE(n_signals, self.shape, self.config), windows, self.config, step=self.step,
            seed=self.seed, progress=self.progress,
            description=f"som_vae {self.shape[0]}x{self.shape[1]} length {np.shape(windows)[1]} seed {self.seed}",
        )  # fmt: skip
        return self

    def predict(self, windows: np.ndarray) -> np.ndarray:
        data = self.scaler.tensor(windows, self.step)
        with training.deterministic(self.seed):
            return training.batched(self.model.states, data)
