"""The bank of hypotheses that isolates a detected fault (docs/model.md#online-monitoring).

Every hypothesis (healthy, and each circuit kind with its magnitude phi free) carries its own
estimate of the per-run nuisances theta (their logs) beside its magnitude: w_h = (theta_h, phi_h)
with a covariance Sigma_h, from the tracker's estimate and covariance before the onset (the
nuisances' uncertainty, which a bank holding them fixed would ignore, is what lets one kind pass
for another) and the magnitude's N(0, 1) prior. Each hypothesis is an extended Kalman filter of
w_h on the innovations nu = y - h(x, u, p_h(w_h)) with the signals' Jacobian H_h = [J, s_h] (J the
nuisances' columns at the tracked estimate, s_h the kind's signature at its magnitude), scored by
the innovations' exact log-likelihood under S = R + H Sigma H' (the prediction error decomposition
of the marginal likelihood), in the information form on 4 x 4 matrices:

    A = H' R^-1 H,  b = H' R^-1 nu,  M = I + A Sigma,
    log L = -(nu' R^-1 nu - b' Sigma M^-1 b + log det M) / 2 / tempering,
    w += Sigma M^-1 b,  Sigma <- Sigma M^-1.

`tempering` counts the samples per independent one: the residuals of a hypothesis near the truth
stay correlated over a few samples (the linearisation and the rebuilt inputs), and summed as
independent they make the posterior overconfident. The first samples after the onset are fitted
at once (Gauss-Newton on w_h with its prior, a worse step halved back) and scored by their Laplace
evidence -(cost + log det(I + A Sigma_0))/2 / tempering."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fuelsim.monitor.hypotheses import Hypotheses, clipped
from fuelsim.monitor.model import OnlineModel

FIT_ITERATIONS = 5  # Gauss-Newton iterations of the first fit (a worse step is halved back)
EVIDENCE_CAP = 12.5  # one sample's evidence against a hypothesis, at most (one 5-sigma innovation's)
START_GRID = 9  # magnitudes over each kind's range the first fit starts from the best of


@dataclass
class Buffered:
    """One sample kept for the bank's replay: the state, inputs and signals, and the sensors'
    covariance R at the fitted rows (its inverse and diagonal), its relative parts at the logged
    level. Not at the tracker's prediction: a fault that opens the bypass valve makes its flow a
    hundred times what the healthy model predicts, whose 1 % would weigh it 5000 sigmas off under
    every hypothesis, the right one too (an injector clogged 41 % was named a closing shut-off
    valve, a stuck check valve a clogged injector)."""

    t: float
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    r_inv: np.ndarray
    r_diag: np.ndarray


class Bank:
    """The hypotheses (healthy, kind 1, ..., kind n) from an onset on (module docstring)."""

    def __init__(self, model: OnlineModel, hypotheses: Hypotheses, defaults: np.ndarray, nuisance_index: list[int],
                 theta: np.ndarray, P: np.ndarray, phi: np.ndarray, z: np.ndarray, drift: np.ndarray,
                 magnitude_drift: float, tempering: float, from_start: bool = False):  # fmt: skip
        self.model, self.hypotheses = model, hypotheses
        self.defaults, self.nuisance_index = defaults, nuisance_index
        n, m = len(hypotheses.kinds), len(theta)
        self.m, self.size = m, n + 1
        self.theta = np.repeat(theta[None, :], self.size, axis=0)
        self.phi = np.concatenate([[0.0], phi])
        self.Sigma = np.zeros((self.size, m + 1, m + 1))
        self.Sigma[:, :m, :m] = P
        self.Sigma[1:, m, m] = 1.0
        self.prior_theta, self.prior_information = theta.copy(), np.linalg.inv(P)
        self.z = np.repeat(z[None, :], self.size, axis=0)
        self.score = np.zeros(self.size)
        self.drift = np.zeros((m + 1, m + 1))
        self.drift[:m, :m] = drift
        self.magnitude_drift, self.tempering = magnitude_drift, tempering
        self.fitted, self.from_start = False, from_start
        self._eye = np.eye(m + 1)

    # --- the hypotheses at one sample ------------------------------------------------------------
    def parameters(self) -> tuple[np.ndarray, np.ndarray]:
        """Each hypothesis's parameter vector (size, n_p) and its directions (size, n_p, m + 1), in
        w's order: dp/d ln(nuisance) at its own parameters, then dp/dphi of its kind (none for healthy)."""
        healthy = np.repeat(self.defaults[None, :], self.size, axis=0)
        healthy[:, self.nuisance_index] = np.exp(self.theta)
        p, d = self.hypotheses.parameters(healthy[1:], self.phi[1:])
        directions = np.zeros((self.size, p.shape[1], self.m + 1))
        directions[1:, :, self.m] = d
        directions[1:, :, : self.m] = self.hypotheses.nuisance_directions(healthy[1:], self.phi[1:],
                                                                           self.nuisance_index)  # fmt: skip
        directions[0, self.nuisance_index, np.arange(self.m)] = healthy[0, self.nuisance_index]
        return np.vstack([healthy[:1], p]), directions

    def normal(self, item: Buffered, rows: np.ndarray, with_estimate: bool = True):
        """(A, b, q) of every hypothesis at one sample: H' R^-1 H (size, m+1, m+1), H' R^-1 nu and
        nu' R^-1 nu, its innovation clipped at its sensors' noise (`with_estimate`: and its own
        estimate's)."""
        ps, ds = self.parameters()
        z, y_model, dy, self.residual = self.model.bank(item.x, self.z, item.u, ps, ds)
        self.z = z
        H = dy[:, rows]
        variance = item.r_diag[None, :]
        if with_estimate:
            variance = variance + ((H @ self.Sigma) * H).sum(axis=2)
        raw = item.y[None, rows] - y_model[:, rows]
        root = np.sqrt(np.divide(clipped(raw, variance), raw, out=np.ones_like(raw), where=raw != 0))
        nu, H = root * raw, root[:, :, None] * H  # Huber's weights, on the innovation and its Jacobian alike
        RH = item.r_inv @ H
        A = np.swapaxes(H, 1, 2) @ RH
        b = (RH * nu[:, :, None]).sum(axis=1)
        q = ((nu @ item.r_inv) * nu).sum(axis=1)
        return A, b, q

    def _set(self, w: np.ndarray) -> None:
        self.theta = w[:, : self.m].copy()
        self.phi = np.concatenate([[0.0], self.hypotheses.clip(w[1:, self.m])])

    def _w(self) -> np.ndarray:
        return np.concatenate([self.theta, self.phi[:, None]], axis=1)

    # --- the first fit and every later sample ----------------------------------------------------
    def fit(self, items: list[Buffered], rows: np.ndarray) -> None:
        """Every hypothesis's w fitted to `items` (the samples since the onset) with its prior:
        Gauss-Newton, a worse step halved back; its score the Laplace evidence, its covariance the
        fit's (module docstring)."""
        items = [item for item in items if item.r_inv.shape[0] == len(rows)]
        self._start(items, rows)
        prior = np.concatenate([np.repeat(self.prior_theta[None, :], self.size, axis=0), np.zeros((self.size, 1))], 1)
        sigma0 = self.Sigma.copy()
        z_start = self.z.copy()
        w = self._w()
        best_w, best_cost = w.copy(), np.full(self.size, np.inf)
        best_A = np.zeros_like(sigma0)
        step = np.zeros_like(w)
        for _ in range(FIT_ITERATIONS + 1):
            self.z = z_start.copy()
            A, b, q = np.zeros_like(sigma0), np.zeros_like(w), np.zeros(self.size)
            for item in items:
                a_k, b_k, q_k = self.normal(item, rows, with_estimate=False)
                A, b, q = A + a_k, b + b_k, q + q_k
            e = w - prior
            cost = q + np.einsum("hk,kl,hl->h", e[:, : self.m], self.prior_information, e[:, : self.m])
            cost[1:] += e[1:, self.m] ** 2
            better = cost < best_cost
            best_w, best_cost = np.where(better[:, None], w, best_w), np.where(better, cost, best_cost)
            best_A = np.where(better[:, None, None], A, best_A)
            delta = np.einsum("hkl,hl->hk", sigma0, np.linalg.solve(self._eye + A @ sigma0, b[:, :, None])[:, :, 0])
            delta -= np.linalg.solve(self._eye + sigma0 @ A, e[:, :, None])[:, :, 0]
            step = np.where(better[:, None], delta, step / 2)
            self._set(best_w + step)
            w = self._w()
        self._set(best_w)
        M = self._eye + best_A @ sigma0
        self.score = -0.5 * (best_cost + np.linalg.slogdet(M)[1]) / self.tempering
        self.Sigma = self._symmetric(sigma0 @ np.linalg.inv(M))
        self.fitted = True

    def _cost(self, items: list[Buffered], rows: np.ndarray, z_start: np.ndarray) -> np.ndarray:
        """Each hypothesis's clipped chi^2 over `items` plus its magnitude's prior, at its current w
        with the nuisances at their prior centre."""
        self.z = z_start.copy()
        total = self.phi**2
        for item in items:
            total = total + self.normal(item, rows, with_estimate=False)[2]
        return total

    def _start(self, items: list[Buffered], rows: np.ndarray) -> None:
        """Each kind's magnitude started from the best of `START_GRID` points over its range (and the
        detector's estimate): far from a large fault every innovation is clipped, the cost is flat
        there and Gauss-Newton from the detector's estimate (itself of clipped innovations) stalls."""
        n = self.size - 1
        low, high = self.hypotheses.clip(np.full(n, -np.inf)), self.hypotheses.clip(np.full(n, np.inf))
        z_start = self.z.copy()
        best_phi = self.phi.copy()
        best_cost = self._cost(items, rows, z_start)
        for fraction in np.linspace(0.0, 1.0, START_GRID):
            self.phi[1:] = low + fraction * (high - low)
            cost = self._cost(items, rows, z_start)
            better = cost < best_cost
            best_phi, best_cost = np.where(better, self.phi, best_phi), np.where(better, cost, best_cost)
        self.phi, self.z = best_phi, z_start

    def step(self, item: Buffered, rows: np.ndarray) -> None:
        """One sample for every hypothesis: its filter's update and its score (module docstring)."""
        A, b, q = self.normal(item, rows)
        M = self._eye + A @ self.Sigma
        m_inv = np.linalg.inv(M)
        sigma_m_inv = self.Sigma @ m_inv
        gain_b = np.einsum("hkl,hl->hk", sigma_m_inv, b)
        evidence = -0.5 * (q - np.einsum("hk,hk->h", b, gain_b) + np.linalg.slogdet(M)[1])
        self.score += np.maximum(evidence, evidence.max() - EVIDENCE_CAP) / self.tempering
        self._set(self._w() + gain_b)
        self.Sigma = self._symmetric(sigma_m_inv) + self.drift
        self.Sigma[1:, self.m, self.m] += self.magnitude_drift

    @staticmethod
    def _symmetric(a: np.ndarray) -> np.ndarray:
        return 0.5 * (a + np.swapaxes(a, 1, 2))

    def posterior(self) -> np.ndarray:
        """The posterior over (healthy, kind 1, ..., kind n): the scores' softmax (equal prior odds)."""
        w = np.exp(self.score - self.score.max())
        return w / w.sum()

    def magnitude(self, j: int) -> tuple[float, float]:
        """Kind j's (0-based) magnitude coordinate phi and its variance."""
        return float(self.phi[j + 1]), float(self.Sigma[j + 1, self.m, self.m])
