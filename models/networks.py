"""Encoders and decoders of the zoo: MLPs for the vectors, PlaNet-style conv stacks for images.

The conv stacks use kernel 4, stride 2, padding 1 layers (each halves the side) down to a 4x4
map, so one class serves 16x16, 32x32 and 64x64 inputs; channels double per layer from
``depth`` (PlaNet: 32). The decoder doubles the side per layer either with PlaNet's transposed
convolutions or with sub-pixel convolutions (Shi et al. 2016: a 3x3 conv to 4x the channels,
then ``PixelShuffle(2)``). A kernel-4 stride-2 transposed conv is a sub-pixel conv whose 3x3
kernels are zero outside a 2x2 block per output phase, so the sub-pixel layer can represent
everything the transposed one can; on one CPU thread it runs about twice as fast
(BENCHMARKS.md "Decoder upsampling").
"""

from __future__ import annotations

import math

import torch
from forestdata.models.config import UPSAMPLE_KINDS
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


def upsample_layer(inputs: int, outputs: int, kind: str) -> nn.Module:
    """One decoder layer: ``(N, inputs, S, S)`` -> ``(N, outputs, 2S, 2S)``."""
    if kind == "transpose":
        return nn.ConvTranspose2d(inputs, outputs, 4, stride=2, padding=1)
    if kind == "subpixel":
        return nn.Sequential(nn.Conv2d(inputs, 4 * outputs, 3, padding=1), nn.PixelShuffle(2))
    raise ValueError(f"unknown upsampling {kind!r}; kinds: {UPSAMPLE_KINDS}")


class ConvDecoder(nn.Module):
    """``(N, features)`` -> ``(N, C, S, S)`` image mean (the encoder mirrored)."""

    def __init__(
        self, features: int, channels: int, size: int, depth: int, upsample: str = "subpixel"
    ) -> None:
        super().__init__()
        n = _n_conv_layers(size)
        self.top = depth * 2 ** (n - 1)
        self.fc = nn.Linear(features, self.top * 16)
        mods: list[nn.Module] = []
        c = self.top
        for i in reversed(range(n)):
            out = channels if i == 0 else depth * 2 ** (i - 1)
            mods.append(upsample_layer(c, out, upsample))
            if i > 0:
                mods.append(nn.ELU())
            c = out
        self.deconv = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.fc(x).view(-1, self.top, 4, 4))
