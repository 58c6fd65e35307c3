"""The reference paper's RNN-VAE detector (imports torch; built through `fuelsim.evaluation.ml.RNN_VAE`).

A variational autoencoder over windows of the 13 standardised signals with a standard normal prior
N(0, I) on the latent space: a GRU encoder gives the posterior's mean and log-variance, a GRU
decoder the mean and log-variance of a Gaussian per time step and signal. Trained on healthy
windows by the ELBO (Gaussian negative log-likelihood plus `beta` times the KL divergence to the
prior, both per sample and signal); a window's anomaly score is the negative log-likelihood of the
window under the decoder at the posterior mean (per sample and signal): the paper's "model
likelihood of the observed data as a probabilistic residual".

The paper gives no architecture or hyper-parameters; `Config` holds ours (docs/evaluation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fuelsim.evaluation.ml import training
from fuelsim.evaluation.ml.networks import Decoder, Encoder

_LOG_2PI = math.log(2 * math.pi)


@dataclass(frozen=True)
class Config(training.Config):
    """The shared settings, the latent size, every `step`-th sample of a window kept (200 -> 50
    steps), the KL weight `beta` and the decoder's variance floor (standardised units)."""

    latent: int = 8
    step: int = 4
    beta: float = 1.0
    min_log_var: float = math.log(1e-4)


DEFAULTS = Config()  # what a model is built with, less the settings passed to it


class RNNVAE(nn.Module):
    def __init__(self, n_signals: int, config: Config):
        super().__init__()
        self.config = config
        self.encoder = Encoder(n_signals, config.hidden, 2 * config.latent)
        self.decoder = Decoder(config.latent, config.hidden, 2 * n_signals)

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_var = self.encoder(x).chunk(2, dim=-1)
        return mean, log_var

    def likelihood(self, z: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.decoder(z, steps).chunk(2, dim=-1)
        floor = self.config.min_log_var
        return mean, floor + nn.functional.softplus(raw - floor)

    @staticmethod
    def nll(x, mean, log_var) -> torch.Tensor:
        """Gaussian negative log-likelihood per window, averaged over its samples and signals."""
        return 0.5 * (_LOG_2PI + log_var + (x - mean) ** 2 / log_var.exp()).mean(dim=(1, 2))

    def loss(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        mean, log_var = self.posterior(x)
        z = mean + (0.5 * log_var).exp() * torch.randn(mean.shape, generator=generator)
        kl = -0.5 * (1 + log_var - mean**2 - log_var.exp()).sum(dim=1) / (x.shape[1] * x.shape[2])
        return (self.nll(x, *self.likelihood(z, x.shape[1])) + self.config.beta * kl).mean()

    def score(self, x: torch.Tensor) -> torch.Tensor:
        mean, _ = self.posterior(x)
        return self.nll(x, *self.likelihood(mean, x.shape[1]))


class RNNVAEDetector:
    """fit(windows) on healthy windows, score(windows): higher = less likely under the model."""

    name = "rnn_vae"

    def __init__(self, seed: int = 0, progress: training.Progress | None = None, **config):
        self.seed, self.progress, self.config = seed, progress, training.settings(DEFAULTS, config, self.name)

    def fit(self, windows: np.ndarray, phases=None) -> RNNVAEDetector:
        self.scaler, self.model, self.history = training.train(
            lambda n_signals: RNNVAE(n_signals, self.config), windows, self.config, step=self.config.step,
            seed=self.seed, progress=self.progress, description=f"rnn_vae seed {self.seed}",
        )  # fmt: skip
        return self

    def score(self, windows: np.ndarray, phases=None) -> np.ndarray:
        data = self.scaler.tensor(windows, self.config.step)
        with training.deterministic(self.seed):
            return training.batched(self.model.score, data).astype(float)
