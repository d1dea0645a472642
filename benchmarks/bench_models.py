"""Model-zoo benchmarks: training steps per second and peak memory per preset, and batched
prediction throughput (N candidate action sequences x H steps per call).

    python benchmarks/bench_models.py                      # all presets, CUDA if present
    python benchmarks/bench_models.py --presets tiny cpu --steps 10 --threads 2

Each preset runs in its own subprocess so that its peak memory (max RSS on CPU,
``torch.cuda.max_memory_allocated`` on CUDA) is its own. Training batches are random tensors
with the dataset's shapes (64x64 camera and heightmap, as stored), so the figures measure the
model (``mrssm-newelbo``, the costliest objective: two filters per batch), not data loading.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time


def child(preset: str, steps: int, device: str, threads: int, candidates: int, horizon: int):
    import numpy as np
    import torch
    from forestdata.models.config import make_config
    from forestdata.models.data import STAT_NAMES, Normalizer, prepare_inputs
    from forestdata.models.objectives import compute_losses
    from forestdata.models.predictor import DynamicsModel, LatentState, pick_device
    from forestdata.models.rssm import MRSSM

    if threads:
        torch.set_num_threads(threads)
    dev = pick_device(device)
    cfg = make_config(preset, {"model.objective": "newelbo"})
    b, t = cfg.train.batch_size, cfg.train.seq_len
    g = torch.Generator().manual_seed(0)
    batch = {
        "action": torch.randn(b, t, 2, generator=g),
        "linear_velocity": torch.randn(b, t, 3, generator=g),
        "angular_velocity": torch.nn.functional.normalize(
            torch.randn(b, t, 4, generator=g) * 0.05 + torch.tensor([1.0, 0, 0, 0]), dim=-1
        ),
        "accelerometer": torch.randn(b, t, 3, generator=g),
        "lidar": torch.randn(b, t, 3, 64, 64, generator=g),
        "lidar_mask": torch.rand(b, t, 64, 64, generator=g) > 0.3,
        "camera": torch.rand(b, t, 3, 64, 64, generator=g),
        "available": torch.ones(b, t, 5, dtype=torch.bool),
    }
    sizes = {"action": 2, "angular_velocity": 4}
    norm = Normalizer(
        {
            n: {"mean": np.zeros(sizes.get(n, 3)), "std": np.ones(sizes.get(n, 3))}
            for n in STAT_NAMES
        }
    )
    torch.manual_seed(0)
    model = MRSSM(cfg.model).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step():
        inputs = prepare_inputs(batch, norm, model.modalities, cfg.model.image_size, dev)
        total, _, _ = compute_losses(model, inputs)
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
        opt.step()

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    step()  # warm-up
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    train_s = (time.perf_counter() - t0) / steps

    dm = DynamicsModel(model, norm, cfg, "mrssm-newelbo", dev)
    state = LatentState(
        torch.zeros(1, cfg.model.belief_size, device=dev),
        torch.zeros(1, cfg.model.state_size, device=dev),
    )
    actions = torch.rand(candidates, horizon, 2, generator=g, device="cpu").to(dev)
    dm.predict(state, actions)
    sync()
    calls = 5
    t0 = time.perf_counter()
    for _ in range(calls):
        dm.predict(state, actions)
    sync()
    predict_s = (time.perf_counter() - t0) / calls
    peak = (
        torch.cuda.max_memory_allocated(dev) / 2**20
        if dev.type == "cuda"
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )
    return {
        "preset": preset,
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "batch": f"{b} x {t}",
        "parameters": sum(p.numel() for p in model.parameters()),
        "train_step_s": train_s,
        "steps_per_s": 1.0 / train_s,
        "peak_mib": peak,
        "predict_call_ms": predict_s * 1000,
        "candidates": candidates,
        "horizon": horizon,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["tiny", "study", "paper"])
    p.add_argument("--steps", type=int, default=5, help="timed training steps per preset")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--candidates", type=int, default=1000)
    p.add_argument("--horizon", type=int, default=30)
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        r = child(a.child, a.steps, a.device, a.threads, a.candidates, a.horizon)
        print(json.dumps(r))
        return
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    print(f"command: python {' '.join(sys.argv)}")
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
        f"GPU: {gpu}, torch {torch.__version__}, python {platform.python_version()}"
    )
    print()
    print(
        "| preset | device | threads | batch (seq x steps) | parameters | train step (s) "
        "| steps/s | peak memory (MiB) | predict "
        f"{a.candidates} x {a.horizon} (ms/call) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for preset in a.presets:
        cmd = [sys.executable, __file__, "--child", preset, "--steps", str(a.steps),
               "--device", a.device, "--threads", str(a.threads),
               "--candidates", str(a.candidates), "--horizon", str(a.horizon)]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            print(f"| {preset} | failed: {out.stderr.strip().splitlines()[-1]} |")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"| {r['preset']} | {r['device']} | {r['threads']} | {r['batch']} | "
            f"{r['parameters']:,} | {r['train_step_s']:.3f} | {r['steps_per_s']:.2f} | "
            f"{r['peak_mib']:.0f} | {r['predict_call_ms']:.1f} |"
        )


if __name__ == "__main__":
    main()
