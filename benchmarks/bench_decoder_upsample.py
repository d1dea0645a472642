"""The image decoder's upsampling layer: PlaNet's transposed convolution against a sub-pixel
convolution (``model.decoder_upsample``), forward and forward+backward, on one CPU thread.

    python benchmarks/bench_decoder_upsample.py [--images 800] [--repeats 10]

800 images = one ``study`` batch (16 windows x 50 frames); the layers are the ``study``
preset's two decoder layers (16x16 images, conv depth 8): 16 -> 8 channels at 4x4 -> 8x8, and
8 -> 3 channels at 8x8 -> 16x16. Prints seconds per call, the machine and the command.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch
from forestdata.models.networks import upsample_layer


def timed(layer: torch.nn.Module, x: torch.Tensor, repeats: int) -> tuple[float, float]:
    for _ in range(2):
        layer(x).sum().backward()
    t = time.perf_counter()
    for _ in range(repeats):
        with torch.no_grad():
            layer(x)
    forward = (time.perf_counter() - t) / repeats
    t = time.perf_counter()
    for _ in range(repeats):
        layer(x).sum().backward()
    return forward, (time.perf_counter() - t) / repeats


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--images", type=int, default=800)
    p.add_argument("--repeats", type=int, default=10)
    a = p.parse_args()
    torch.set_num_threads(1)
    print("$", " ".join(sys.argv))
    machine = f"{platform.machine()} {os.cpu_count()} cores, torch {torch.__version__}"
    print(f"machine: {machine}, 1 thread, load average {os.getloadavg()[0]:.1f}")
    print("| layer | kind | forward (ms) | forward + backward (ms) |")
    print("|---|---|---|---|")
    for cin, cout, side in ((16, 8, 4), (8, 3, 8)):
        x = torch.randn(a.images, cin, side, side, requires_grad=True)
        for kind in ("transpose", "subpixel"):
            torch.manual_seed(0)
            f, fb = timed(upsample_layer(cin, cout, kind), x, a.repeats)
            print(
                f"| {cin}->{cout}, {side}->{2 * side} | {kind} | {1e3 * f:.1f} | {1e3 * fb:.1f} |"
            )


if __name__ == "__main__":
    main()
