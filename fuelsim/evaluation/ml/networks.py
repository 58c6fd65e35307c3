"""The recurrent encoder and decoder of the RNN-VAE and the SOM-VAE (imports torch).

Encoder: a one-layer GRU over the window, its last hidden state mapped linearly to `outputs`
numbers (the RNN-VAE's posterior mean and log-variance, the SOM-VAE's embedding). Decoder: a
latent vector sets the GRU's initial state (tanh of a linear map) and is its input at every step;
each step's hidden state is mapped linearly to `outputs` numbers per time step.
"""

from __future__ import annotations

import torch
from torch import nn


class Encoder(nn.Module):
    def __init__(self, n_inputs: int, hidden: int, outputs: int):
        super().__init__()
        self.rnn = nn.GRU(n_inputs, hidden, batch_first=True)
        self.head = nn.Linear(hidden, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(batch, steps, inputs) -> (batch, outputs)."""
        _, last = self.rnn(x)
        return self.head(last[-1])


class Decoder(nn.Module):
    def __init__(self, latent: int, hidden: int, outputs: int):
        super().__init__()
        self.start = nn.Linear(latent, hidden)
        self.rnn = nn.GRU(latent, hidden, batch_first=True)
        self.head = nn.Linear(hidden, outputs)

    def forward(self, z: torch.Tensor, steps: int) -> torch.Tensor:
        """(batch, latent) -> (batch, steps, outputs)."""
        h0 = torch.tanh(self.start(z)).unsqueeze(0)
        out, _ = self.rnn(z.unsqueeze(1).expand(-1, steps, -1).contiguous(), h0)
        return self.head(out)
