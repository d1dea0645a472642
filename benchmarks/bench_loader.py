"""Loader benchmark: write a synthetic dataset, preload it, time window sampling.

Prints: write rate, preload time, memory per hour of data, windows per second (T=50, batch 50,
the paper's training shape) through a torch DataLoader, and the platform.

    .venv/bin/python benchmarks/bench_loader.py [--episodes 3] [--frames 3000]
"""

from __future__ import annotations

import argparse
import atexit
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ["HF_HUB_OFFLINE"] = "1"
if "HF_DATASETS_CACHE" not in os.environ:  # a cache of its own, removed at exit
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="bench-loader-hf-")
    atexit.register(shutil.rmtree, os.environ["HF_DATASETS_CACHE"], True)

import numpy as np  # noqa: E402
import torch  # noqa: E402
from synthetic import make_episode  # noqa: E402

from forestdata.dataset import write_dataset  # noqa: E402
from forestdata.loader import load_episodes  # noqa: E402
from forestdata.schema import FPS, Schema  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--batch", type=int, default=50)
    p.add_argument("--batches", type=int, default=40)
    a = p.parse_args()
    print(f"command: python benchmarks/bench_loader.py {' '.join(sys.argv[1:])}")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}, "
        f"torch threads {torch.get_num_threads()}"
    )
    schema = Schema()
    root = Path(tempfile.mkdtemp()) / "bench"
    t0 = time.perf_counter()
    write_dataset(
        root, (make_episode(schema, a.frames, i, f"t{i}") for i in range(a.episodes)), schema
    )
    t_write = time.perf_counter() - t0
    n = a.episodes * a.frames
    hours = n / FPS / 3600
    print(
        f"write: {n} frames ({hours * 60:.1f} min of data) in {t_write:.1f} s "
        f"= {n / t_write:.0f} frames/s"
    )
    t0 = time.perf_counter()
    fd = load_episodes(root)
    fd.arrays(0)
    t_load = time.perf_counter() - t0
    mem = fd.memory_bytes()
    print(
        f"preload: {t_load:.1f} s = {n / t_load:.0f} frames/s; in memory {mem / 1e6:.0f} MB "
        f"= {mem / 1e9 / hours:.2f} GB per hour of data"
    )
    ds = fd.windows(list(range(a.episodes)), a.length)
    loader = torch.utils.data.DataLoader(ds, batch_size=a.batch, shuffle=True, num_workers=0)
    it = iter(loader)
    next(it)
    t0 = time.perf_counter()
    for _ in range(a.batches):
        batch = next(it)
    dt = time.perf_counter() - t0
    assert batch["camera"].shape == (a.batch, a.length, 3, 64, 64)
    print(
        f"windows via DataLoader: T={a.length}, batch {a.batch}: "
        f"{a.batches * a.batch / dt:.0f} windows/s "
        f"({a.batches / dt:.1f} batches/s, {a.batches * a.batch * a.length / dt:.0f} frames/s)"
    )
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(a.batches):
        batch = ds.batch(rng.integers(0, len(ds), a.batch).tolist())
    dt = time.perf_counter() - t0
    print(
        f"windows via WindowDataset.batch: {a.batches * a.batch / dt:.0f} windows/s "
        f"({a.batches / dt:.1f} batches/s)"
    )
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")


if __name__ == "__main__":
    main()
