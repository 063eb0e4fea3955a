"""The DARMDN(10) network and loss shared by the PyTorch peers of `mbrl bench`.

Written the way an ordinary PyTorch user would: one nn.Module per target dimension.
"""
import math

import torch
from torch import nn

WIDTH, N_COMPONENTS = 100, 10
EPS = torch.finfo(torch.float32).eps


class MDN(nn.Module):
    """One DARMDN component network: a residual tanh trunk with three heads."""

    def __init__(self, n_in, w=WIDTH, d=N_COMPONENTS):
        super().__init__()
        self.inp = nn.Linear(n_in, w)
        self.block = nn.Sequential(
            nn.Linear(w, w), nn.BatchNorm1d(w), nn.Tanh(), nn.Dropout(0.1),
            nn.Linear(w, w), nn.BatchNorm1d(w), nn.Tanh())
        self.mu = nn.Sequential(nn.Linear(w, w), nn.Tanh(), nn.Linear(w, d))
        self.log_sigma = nn.Sequential(nn.Linear(w, w), nn.Tanh(), nn.Linear(w, d))
        self.logit_w = nn.Linear(w, d)

    def forward(self, x):
        raw = torch.tanh(self.inp(x))
        h = raw + self.block(raw)
        return (self.mu(h), torch.exp(self.log_sigma(h)),
                torch.softmax(self.logit_w(h), dim=-1))


def mdn_nll(mu, sigma, w, y):
    # Density space (not log-sum-exp) on purpose: the reference model clamps the mixture
    # density at float32 eps, and matching that keeps the losses comparable with mbrl's.
    z = (y.unsqueeze(-1) - mu) / sigma
    dens = (w * torch.exp(-0.5 * z * z) / (sigma * math.sqrt(2 * math.pi))).sum(-1)
    return -torch.log(dens.clamp_min(EPS)).mean()
