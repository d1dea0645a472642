"""Encoders and decoders of the zoo: MLPs for the vectors, PlaNet-style conv stacks for images.

The conv stacks use kernel 4, stride 2, padding 1 layers (each halves the side) down to a 4x4
map, so one class serves 16x16, 32x32 and 64x64 inputs; channels double per layer from
``depth`` (PlaNet: 32).
"""

from __future__ import annotations

import math

import torch
from torch import nn


def mlp(inputs: int, hidden: int, outputs: int, layers: int = 2) -> nn.Sequential:
    """``layers`` hidden layers of ``hidden`` units with ELU, then a linear output."""
    mods: list[nn.Module] = []
    width = inputs
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.ELU()]
        width = hidden
    mods.append(nn.Linear(width, outputs))
    return nn.Sequential(*mods)


def _n_conv_layers(size: int) -> int:
    n = int(math.log2(size // 4))
    if 4 * 2**n != size:
        raise ValueError(f"image size {size} is not 4 * 2^n")
    return n


class ConvEncoder(nn.Module):
    """``(N, C, S, S)`` image -> ``(N, embedding)`` feature."""

    def __init__(self, channels: int, size: int, depth: int, embedding: int) -> None:
        super().__init__()
        mods: list[nn.Module] = []
        c = channels
        for i in range(_n_conv_layers(size)):
            mods += [nn.Conv2d(c, depth * 2**i, 4, stride=2, padding=1), nn.ELU()]
            c = depth * 2**i
        self.conv = nn.Sequential(*mods)
        self.fc = nn.Linear(c * 16, embedding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x).flatten(1))


class ConvDecoder(nn.Module):
    """``(N, features)`` -> ``(N, C, S, S)`` image mean (transposed convs, the encoder mirrored)."""

    def __init__(self, features: int, channels: int, size: int, depth: int) -> None:
        super().__init__()
        n = _n_conv_layers(size)
        self.top = depth * 2 ** (n - 1)
        self.fc = nn.Linear(features, self.top * 16)
        mods: list[nn.Module] = []
        c = self.top
        for i in reversed(range(n)):
            out = channels if i == 0 else depth * 2 ** (i - 1)
            mods.append(nn.ConvTranspose2d(c, out, 4, stride=2, padding=1))
            if i > 0:
                mods.append(nn.ELU())
            c = out
        self.deconv = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.fc(x).view(-1, self.top, 4, 4))
