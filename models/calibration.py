"""Calibration of sampled predictions: how well ``K`` samples of the predicted position at the
horizon (``Predictor.sample_episode``, integrated from the true pose at ``t`` like the means in
``metrics``) describe where the robot ended up.

Per scored start ``t`` and horizon ``H``, with ``X_1..X_K`` the sampled horizontal positions
at ``t+H`` (map frame ``x, y``, m) and ``y`` the true one:

- **Prediction region** of level ``alpha``: the ellipse of the Gaussian fitted to the samples
  (mean ``m``, unbiased covariance ``S``) that is an exact ``alpha`` prediction region for a
  new draw when the samples are Gaussian (Hotelling): with ``T2 = K / (K + 1) (y - m)^T S^-1
  (y - m)``, ``y`` is inside iff ``T2 <= 2 (K - 1) / (K - 2) F^-1_{2, K-2}(alpha)``. The
  *region level* of the truth ``u = 1 - (1 + T2 / (K - 1))^(-(K - 2) / 2)`` is the smallest
  level whose region holds ``y``, so ``y`` is covered at ``alpha`` iff ``u <= alpha``. For
  large ``K`` this is the chi-square(2) ellipse of the Mahalanobis distance, ``u = 1 -
  exp(-d^2 / 2)``; a calibrated predictor has ``u`` uniform on [0, 1]. Needs ``K >= 3``.
- **Energy score** (m, lower is better): ``ES = 1/K sum_i |X_i - y| - 1 / (2 K (K - 1))
  sum_{i != j} |X_i - X_j|``, the unbiased estimate of ``E|X - y| - E|X - X'| / 2``; for a
  point mass it is the distance to the truth.

No scale is fitted: the samples are scored as the model draws them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from forestdata.models.distributions import integrate_poses
from forestdata.models.protocol import Predictor

from forestdata.errors import InputError
from forestdata.schema import DT

#: Nominal levels of the reliability curve; the table reports the 50 % and 90 % regions.
LEVELS = tuple(round(0.1 * i, 1) for i in range(1, 10))
#: Added to the diagonal of the samples' covariance (m^2): samples that do not spread.
COV_FLOOR = 1e-12


def region_levels(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``u`` per case (module docstring): ``samples`` ``(K, S, 2)``, ``truth`` ``(S, 2)``."""
    x = np.asarray(samples, dtype=np.float64)
    k = x.shape[0]
    if k < 3:
        raise InputError(f"calibration needs at least 3 samples per start, not {k}")
    mean = x.mean(0)
    dev = x - mean
    cov = np.einsum("ksi,ksj->sij", dev, dev) / (k - 1) + COV_FLOOR * np.eye(2)
    diff = np.asarray(truth, dtype=np.float64) - mean
    d2 = np.einsum("si,si->s", diff, np.linalg.solve(cov, diff[..., None])[..., 0])
    t2 = k / (k + 1) * d2
    return 1.0 - (1.0 + t2 / (k - 1)) ** (-(k - 2) / 2)


def energy_scores(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The energy score per case (m; module docstring): ``samples`` ``(K, S, d)``, ``truth``
    ``(S, d)``."""
    x = np.asarray(samples, dtype=np.float64)
    k = x.shape[0]
    to_truth = np.linalg.norm(x - np.asarray(truth, dtype=np.float64)[None], axis=-1).mean(0)
    if k < 2:
        return to_truth
    pairs = np.linalg.norm(x[:, None] - x[None], axis=-1).sum((0, 1))  # the diagonal is 0
    return to_truth - pairs / (2 * k * (k - 1))


def sampled_scores(
    predictor: Predictor,
    window: dict,
    condition: tuple[str, ...],
    starts: np.ndarray,
    horizon: int,
    samples: int,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Region level and energy score of the sampled position at ``t+H`` for every start ``t``
    (already ``metrics.scorable``): ``{"region_level", "energy_score"}`` ``(S,)``."""
    if len(starts) == 0:
        return {"region_level": np.zeros(0), "energy_score": np.zeros(0)}
    lin, rot = predictor.sample_episode(window, condition, starts, horizon, samples, seed)
    k = lin.shape[0]
    pos = window["pose_position"].double()
    ori = window["pose_orientation"].double()
    idx = torch.as_tensor(starts)
    p0, q0 = pos[idx].repeat(k, 1), ori[idx].repeat(k, 1)
    flat = (lin.double().flatten(0, 1), rot.double().flatten(0, 1))
    pred, _ = integrate_poses(p0, q0, *flat, DT)
    final = pred[:, -1, :2].reshape(k, len(starts), 2).numpy()
    truth = pos[idx + horizon, :2].numpy()
    return {
        "region_level": region_levels(final, truth),
        "energy_score": energy_scores(final, truth),
    }


def summarize_calibration(levels: np.ndarray, scores: np.ndarray) -> dict[str, Any]:
    """Coverage of the 50 % and 90 % regions, the mean energy score (m) and the reliability
    curve ``[[nominal, empirical], ...]`` at ``LEVELS`` of some cases."""
    u, es = np.asarray(levels, dtype=float), np.asarray(scores, dtype=float)
    if u.size == 0:
        nan = float("nan")
        return {"n": 0, "coverage_50": nan, "coverage_90": nan, "energy_score": nan,
                "reliability": []}  # fmt: skip
    return {
        "n": int(u.size),
        "coverage_50": float((u <= 0.5).mean()),
        "coverage_90": float((u <= 0.9).mean()),
        "energy_score": float(es.mean()),
        "reliability": [[a, float((u <= a).mean())] for a in LEVELS],
    }


def add_calibration(results: dict[str, Any], folds: list[dict[str, Any]]) -> None:
    """Into every entry of ``results["models"]`` whose fold results hold sampled scores:
    ``calibration`` = the pooled summary (every fold and training seed), ``per_fold`` (each
    fold's seeds pooled) and ``samples`` (K)."""
    from forestdata.models.folder import split_seed_key

    pooled: dict[tuple[str, str, str], dict[int, list[dict]]] = {}
    samples: dict[tuple[str, str, str], int] = {}
    for f in folds:
        for key, conds in f["models"].items():
            model, _ = split_seed_key(key)
            for cname, hs in conds.items():
                for hname, r in hs.items():
                    if "region_level" in r:
                        pooled.setdefault((model, cname, hname), {}).setdefault(f["fold"], [])
                        pooled[(model, cname, hname)][f["fold"]].append(r)
                        samples[(model, cname, hname)] = f.get("samples", 0)
    for (model, cname, hname), by_fold in pooled.items():

        def summary(rs: list[dict]) -> dict[str, Any]:
            u = np.concatenate([np.asarray(r["region_level"], dtype=float) for r in rs])
            es = np.concatenate([np.asarray(r["energy_score"], dtype=float) for r in rs])
            return summarize_calibration(u, es)

        every = [r for k in sorted(by_fold) for r in by_fold[k]]
        results["models"][model][cname][hname]["calibration"] = {
            **summary(every),
            "samples": samples[(model, cname, hname)],
            "per_fold": [{"fold": k, **summary(by_fold[k])} for k in sorted(by_fold)],
        }


def calibration_markdown(results: dict[str, Any]) -> list[str]:
    """The calibration table of ``results.md`` (nothing without sampled entries)."""
    rows = [
        (model, cname, h, r["calibration"])
        for model, conds in results["models"].items()
        for cname, hs in conds.items()
        for h, r in hs.items()
        if "calibration" in r
    ]
    if not rows:
        return []
    lines = [
        "",
        "## Calibration of the sampled position at the horizon (`--samples K`)",
        "",
        "Coverage: the fraction of scored starts whose true horizontal position lies in the "
        "50 % / 90 % prediction ellipse of the K samples (Hotelling's region of a Gaussian "
        "fitted to them; `models/calibration.py`), pooled over folds and seeds; a calibrated "
        "model has 0.50 / 0.90. Energy score (m): lower is better; for a point prediction it "
        "is the distance error. No scale fitted.",
        "",
        "| model | condition | horizon | K | coverage 50 % | coverage 90 % | energy score (m) "
        "| n |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for model, cname, h, c in rows:
        cells = (c["samples"], *(f"{c[k]:.3f}" for k in ("coverage_50", "coverage_90",
                 "energy_score")), c["n"])  # fmt: skip
        lines.append(f"| {model} | {cname} | {h} | " + " | ".join(map(str, cells)) + " |")
    return lines


def plot_reliability(out: Path, results: dict[str, Any], prefix: str = "reliability") -> list[Path]:
    """One reliability plot per horizon (``<prefix>_<h>.png``): the empirical coverage of
    the prediction region against its nominal level (``LEVELS``), a line per model and
    condition, the diagonal for reference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    hnames = sorted({h for m in results["models"].values() for c in m.values() for h in c})
    for h in hnames:
        curves = [(f"{model} / {cname}", hs[h]["calibration"]["reliability"])
                  for model, conds in results["models"].items() for cname, hs in conds.items()
                  if h in hs and hs[h].get("calibration", {}).get("reliability")]  # fmt: skip
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
        for label, curve in curves:
            nominal, empirical = np.asarray(curve).T
            ax.plot(nominal, empirical, marker="o", ms=3, label=label)
        ax.set_xlabel("nominal level of the prediction region")
        ax.set_ylabel(f"empirical coverage of the position at {h}")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = Path(out) / f"{prefix}_{h}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths
