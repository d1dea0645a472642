"""Prediction for planning: one ``DynamicsModel.predict`` call for N candidate action sequences
x H steps on one CPU thread (an MPC's inner loop), the mean rollout and K prior samples.

    python benchmarks/bench_predict.py                       # study preset, 1000 x 30, K = 8
    python benchmarks/bench_predict.py --preset tiny --candidates 200 --samples 0

The model has random weights (the ``study`` sizes, every modality; the timing does not depend
on the weights) and unit normalisation; the state is a filtered-like random ``(h, s)`` of batch
1, shared by the candidates. Each figure is the median of ``--calls`` timed calls after two
warm-up calls (min and max beside it: the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time


def build(preset: str):
    import numpy as np
    import torch
    from forestdata.models.config import make_config
    from forestdata.models.data import STAT_NAMES, Normalizer
    from forestdata.models.predictor import DynamicsModel
    from forestdata.models.rssm import MRSSM

    cfg = make_config(preset, {})
    sizes = {"action": 2, "angular_velocity": 4}
    norm = Normalizer(
        {
            n: {"mean": np.zeros(sizes.get(n, 3)), "std": np.ones(sizes.get(n, 3))}
            for n in STAT_NAMES
        }
    )
    torch.manual_seed(0)
    return DynamicsModel(MRSSM(cfg.model), norm, cfg, preset, "cpu")


def timed(call, calls: int) -> tuple[float, float, float]:
    """Median, min and max wall time of ``calls`` calls (ms), after two warm-up calls."""
    call()
    call()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        call()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times), min(times), max(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="study")
    p.add_argument("--candidates", type=int, default=1000)
    p.add_argument("--horizon", type=int, default=30)
    p.add_argument("--samples", type=int, default=8, help="K prior samples (0: mean only)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--calls", type=int, default=20)
    a = p.parse_args()
    import torch
    from forestdata.models.predictor import LatentState

    torch.set_num_threads(a.threads)
    model = build(a.preset)
    cfg = model.config.model
    g = torch.Generator().manual_seed(0)
    state = LatentState(
        torch.randn(1, cfg.belief_size, generator=g).tanh(),
        torch.randn(1, cfg.state_size, generator=g),
    )
    actions = torch.rand(a.candidates, a.horizon, 2, generator=g) * torch.tensor([1.5, 1.0])
    pos, ori = torch.zeros(3), torch.tensor([1.0, 0.0, 0.0, 0.0])
    print(f"command: python {' '.join(sys.argv)}")
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__}, python {platform.python_version()}, "
        f"{torch.get_num_threads()} thread(s), load average {os.getloadavg()[0]:.2f}"
    )
    print()
    print(f"| call ({a.preset}, {a.candidates} x {a.horizon}) | median ms | min | max |")
    print("|---|---|---|---|")
    runs = {
        "predict (mean)": lambda: model.predict(state, actions),
        "predict_poses (mean)": lambda: model.predict_poses(state, actions, pos, ori),
    }
    if a.samples:
        k = a.samples
        runs[f"predict, K={k} samples"] = lambda: model.predict(state, actions, samples=k, seed=0)
        runs[f"predict_poses, K={k} samples"] = lambda: model.predict_poses(
            state, actions, pos, ori, samples=k, seed=0
        )
    for name, call in runs.items():
        med, lo, hi = timed(call, a.calls)
        print(f"| {name} | {med:.1f} | {lo:.1f} | {hi:.1f} |")


if __name__ == "__main__":
    main()
