"""The MRSSM training loop: what ``forestdata train --model NAME`` runs for an RSSM entry
(``DynamicsModel.train_folder``).

The output folder holds ``model.safetensors`` (weights), ``config.json`` (the full config),
``normalization.json`` (statistics of the training episodes only), ``meta.json`` (model name,
data, trajectories, timing), ``checkpoint.pt`` (weights + optimiser + RNG state, for
``--resume``), ``curves.csv`` / ``curves.png`` (every loss term) and the model card
``README.md`` (YAML front matter for the hub: dataset, licence, library, tags, metrics once
evaluated). ``forestdata push`` publishes all but the checkpoint.

Determinism: batches are drawn with a numpy generator and the model's noise with torch's, both
seeded by ``train.seed`` and saved in the checkpoint, so a resumed run continues the same
sequence as an uninterrupted one (on the same device).
"""

from __future__ import annotations

import csv
import json
import math
import platform
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from forestdata.models.config import MODALITY_NAMES, Config, TrainConfig, make_config
from forestdata.models.data import (
    ISOTROPIC_NAMES,
    ModelInputs,
    Normalizer,
    pool_arrays,
    prepare_inputs,
)
from forestdata.models.fitting import data_meta, loaded_dataset, training_episodes
from forestdata.models.folder import (
    CARD_FILE,
    CONFIG_FILE,
    HUB_TAGS,
    LIBRARY_NAME,
    META_FILE,
    MODEL_LICENSE,
    PIPELINE_TAG,
    STATS_FILE,
    WEIGHTS_FILE,
    pick_device,
    save_weights,
)
from forestdata.models.objectives import compute_losses
from forestdata.models.protocol import TrainOptions
from forestdata.models.rssm import MRSSM

from forestdata.card import template
from forestdata.errors import InputError
from forestdata.hub import is_local_id
from forestdata.loader import ForestDataset, WindowDataset

if TYPE_CHECKING:
    from forestdata.models.protocol import ZooEntry

CHECKPOINT_FILE = "checkpoint.pt"
CURVES_CSV = "curves.csv"
CURVES_PNG = "curves.png"
#: The card under the folder's former name (same text as ``README.md``), for older readers.
RESULTS_BEGIN, RESULTS_END = "<!-- results -->", "<!-- /results -->"


def _present_modalities(ds, episodes: list[int], wanted: tuple[str, ...]) -> tuple[str, ...]:
    """The modalities of ``wanted`` available in at least one training frame."""
    any_avail = np.zeros(len(MODALITY_NAMES), dtype=bool)
    for e in episodes:
        any_avail |= ds.arrays(e)["observation.available"].any(0)
    return tuple(m for m in wanted if any_avail[MODALITY_NAMES.index(m)])


def _save_checkpoint(path: Path, model, opt, step: int, rng, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "numpy_rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            "curves": rows,
        },
        tmp,
    )
    tmp.replace(path)


def _write_curves(out: Path, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for row in rows for k in row))  # rows resumed from older runs
    with open(out / CURVES_CSV, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def plot_curves(out: Path, rows: list[dict]) -> None:
    """One panel per logged term against the step, into ``curves.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in rows[0] if k not in ("step", "time_s")]
    cols = 4
    nrows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 2.6 * nrows), squeeze=False)
    steps = [r["step"] for r in rows]
    for ax, k in zip(axes.flat, keys, strict=False):
        ax.plot(steps, [r[k] for r in rows])
        ax.set_title(k, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.locator_params(nbins=4)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    fig.supxlabel("step", fontsize=9)
    # a fixed layout: tight_layout measured every tick label of the ~36 panels and took
    # longer than drawing them (about half of a short training run's wall time)
    height = fig.get_figheight()  # inches
    fig.subplots_adjust(
        left=0.04, right=0.99, bottom=0.6 / height, top=1 - 0.3 / height, hspace=0.45, wspace=0.25
    )
    fig.savefig(out / CURVES_PNG, dpi=80)
    plt.close(fig)


def _card_metrics(results: str) -> list[tuple[str, str, float]]:
    """``(condition, horizon, median m)`` of the rows of ``report.summary_markdown`` tables
    in a card's results section."""
    rows = re.findall(r"^\| ([\w-]+) \| (\d+s) \| ([\d.]+|nan) \|", results, flags=re.M)
    return [(c, h, float(v)) for c, h, v in rows if v != "nan"]


def card_metadata(meta: dict, results: str | None) -> str:
    """The YAML front matter of a model card (huggingface_hub's ``ModelCardData``): library,
    licence, tags, the training dataset when it is a hub repository, and, once evaluated, the
    median final translation errors as ``model-index`` results."""
    from huggingface_hub import EvalResult, ModelCardData

    dataset = meta.get("dataset")
    hub_dataset = dataset if dataset and not is_local_id(dataset) else None
    metrics = _card_metrics(results or "")
    evals = [
        EvalResult(
            task_type=PIPELINE_TAG,
            task_name="motion prediction (pose error after an open-loop roll-out)",
            dataset_type=hub_dataset or "forestdata",
            dataset_name=hub_dataset or dataset or "forestdata dataset",
            metric_type=f"translation_error_{horizon}",
            metric_name=f"median translation error at {horizon}, {condition} (m)",
            metric_config=condition,
            metric_value=value,
        )
        for condition, horizon, value in metrics
    ]
    data = ModelCardData(
        model_name=meta["model"],
        library_name=LIBRARY_NAME,
        license=meta.get("license", MODEL_LICENSE),
        pipeline_tag=PIPELINE_TAG,
        tags=[*HUB_TAGS, meta["model"]],
        datasets=[hub_dataset] if hub_dataset else None,
        metrics=sorted({e.metric_type for e in evals}) or None,
        eval_results=evals or None,
    )
    return data.to_yaml()


def write_model_card(out: Path, results: str | None = None) -> Path:
    """Render the model card ``README.md`` from the folder's
    config and meta; ``results``: markdown for the results section (kept from the existing card
    when ``None``), its tables also giving the card's metrics."""
    out = Path(out)
    cfg = json.loads((out / CONFIG_FILE).read_text())
    meta = json.loads((out / META_FILE).read_text())
    old = (out / CARD_FILE).read_text() if (out / CARD_FILE).is_file() else ""
    if results is None and RESULTS_BEGIN in old:
        results = old.split(RESULTS_BEGIN, 1)[1].split(RESULTS_END, 1)[0].strip()
    final = meta.get("final_losses", {})
    dataset = meta.get("dataset")
    text = template("model_card.md").substitute(
        front_matter=card_metadata(meta, results).strip(),
        model=meta["model"],
        description=meta["description"],
        date=meta["date"],
        dataset=dataset if dataset and not is_local_id(dataset) else meta["data_root"],
        sites=", ".join(meta["sites"]),
        train_trajectories=", ".join(meta["train_trajectories"]),
        excluded_trajectories=", ".join(meta["excluded_trajectories"]) or "none",
        train_frames=meta["train_frames"],
        modalities=", ".join(cfg["model"]["modalities"]),
        fusion=cfg["model"]["fusion"],
        objective=cfg["model"]["objective"],
        preset=meta["preset"],
        steps=meta["steps_done"],
        device=meta["device"],
        wall_time_min=f"{meta['wall_time_s'] / 60:.1f}",
        parameters=meta["parameters"],
        final_losses="\n".join(f"| {k} | {v:.4f} |" for k, v in final.items()) or "| - | - |",
        config=json.dumps(cfg, indent=1),
        results_begin=RESULTS_BEGIN,
        results=results or "Not evaluated yet (`forestdata eval`).",
        results_end=RESULTS_END,
    )
    (out / CARD_FILE).write_text(text)
    return out / CARD_FILE


#: Held-out diagnostics: windows of 2 s of filtering then a 3 s open-loop roll-out.
DIAG_CONTEXT, DIAG_HORIZON, DIAG_WINDOWS = 20, 30, 16


def split_windows(
    ds, episodes: list[int], length: int, holdout_fraction: float, image_size: int
) -> tuple[WindowDataset, WindowDataset | None]:
    """Training windows from the first ``1 - holdout_fraction`` of every episode, and
    diagnostic windows (``DIAG_CONTEXT + DIAG_HORIZON`` frames, not overlapping) from the rest
    (``None`` when nothing is held out); images pooled to ``image_size`` once (``pool_arrays``)."""
    if not 0 <= holdout_fraction < 0.5:
        raise InputError(f"train.holdout_fraction must be in [0, 0.5): {holdout_fraction}")
    pooled = {e: pool_arrays(ds.arrays(e), image_size) for e in episodes}
    if holdout_fraction == 0:
        return WindowDataset(pooled, length), None
    train_arrays, held_arrays = {}, {}
    for e in episodes:
        arrays = pooled[e]
        cut = int(round(len(arrays["action"]) * (1 - holdout_fraction)))
        train_arrays[e] = {k: v[:cut] for k, v in arrays.items()}
        held_arrays[e] = {k: v[cut:] for k, v in arrays.items()}
    diag = DIAG_CONTEXT + DIAG_HORIZON
    return WindowDataset(train_arrays, length), WindowDataset(held_arrays, diag, stride=diag)


@torch.no_grad()
def heldout_openloop_errors(
    model: MRSSM, inputs: ModelInputs, normalizer: Normalizer
) -> dict[str, float]:
    """Mean linear-velocity error (m/s) of the open-loop prediction over the first 1 s and
    3 s after ``DIAG_CONTEXT`` frames of filtering with every modality (posterior means), on
    the held-out windows; ``control`` (the command as the velocity) on the same frames."""
    if "linear_velocity" not in model.modalities:
        return {}
    was_training = model.training
    model.eval()
    t = DIAG_CONTEXT - 1  # last filtered frame
    ctx = ModelInputs(
        obs={m: x[:, : t + 1] for m, x in inputs.obs.items()},
        targets={},
        weights={},
        available=inputs.available[:, : t + 1],
        action=inputs.action[:, : t + 1],
    )
    f = model.filter(ctx, sample=False)
    actions = inputs.action[:, t : t + DIAG_HORIZON]  # a_t .. a_{t+H-1}
    h, s = model.imagine(f.beliefs[:, -1], f.states[:, -1], actions)
    out: dict[str, float] = {}
    j = model.modalities.index("linear_velocity")
    pred = normalizer.denormalize(
        "linear_velocity", model.decode(h, s, ("linear_velocity",), actions)["linear_velocity"]
    )
    frames = slice(t + 1, t + 1 + DIAG_HORIZON)
    true = normalizer.denormalize("linear_velocity", inputs.targets["linear_velocity"][:, frames])
    ok = inputs.available[:, frames, j].float()
    command = torch.zeros_like(true)
    command[..., 0] = normalizer.denormalize("action", actions)[..., 0]
    errors = {"": (pred - true).norm(dim=-1), "control_": (command - true).norm(dim=-1)}
    for name, err in errors.items():
        for label, k in (("1s", 10), ("3s", DIAG_HORIZON)):
            value = (err[:, :k] * ok[:, :k]).sum() / ok[:, :k].sum().clamp_min(1.0)
            out[f"heldout_{name}vel_err_{label}"] = float(value)
    if was_training:
        model.train()
    return out


def learning_rate(tc: TrainConfig, step: int) -> float:
    """The learning rate of gradient step ``step`` (0-based) under ``tc.lr_schedule``."""
    if tc.lr_schedule == "constant":
        return tc.lr
    if step < tc.warmup_steps:
        return tc.lr * (step + 1) / tc.warmup_steps
    span = max(tc.steps - tc.warmup_steps - 1, 1)
    progress = min((step - tc.warmup_steps) / span, 1.0)
    low = tc.lr * tc.lr_final_fraction
    return low + 0.5 * (tc.lr - low) * (1.0 + math.cos(math.pi * progress))


def _run_config(
    entry: ZooEntry, out: Path, options: TrainOptions
) -> tuple[Config, dict[str, Any] | None, TrainOptions]:
    """The run's config, the earlier run's meta (``None`` for a new run) and the options, whose
    episode selection a resumed run takes from its earlier run.

    A new run: the preset, the entry's settings, the config file and the overrides. A resumed
    run (``options.resume`` and a checkpoint in ``out``): the folder's config. meta.json is
    written when a run ends; a run interrupted after a checkpoint resumes with the selection
    it is given (its elapsed time is then the checkpoint's last row)."""
    if not (options.resume and (out / CHECKPOINT_FILE).is_file()):
        cfg = make_config(options.preset, entry.settings, options.config_file, options.overrides)
        if options.steps is not None:
            cfg.train.steps = options.steps
        return cfg, None, options
    cfg = Config.from_dict(json.loads((out / CONFIG_FILE).read_text()))
    if options.steps is not None:
        cfg.train.steps = options.steps
    meta_path = out / META_FILE
    old_meta = json.loads(meta_path.read_text()) if meta_path.is_file() else None
    if old_meta is None:
        old_meta = {
            "excluded_trajectories": list(options.exclude_trajectories or []),
            "site_filter": options.sites,
            "preset": options.preset,
            "wall_time_s": None,
        }
    selection = replace(
        options,
        exclude_trajectories=old_meta["excluded_trajectories"],
        sites=old_meta["site_filter"],
    )
    return cfg, old_meta, selection


@dataclass
class _Run:
    """One training run's state: the model, its optimiser, the batch generator (numpy, seeded
    by ``train.seed``), the step count and the logged rows."""

    cfg: Config
    normalizer: Normalizer
    device: torch.device
    model: MRSSM
    opt: torch.optim.Optimizer
    rng: np.random.Generator
    step: int = 0
    rows: list[dict] = field(default_factory=list)


def _start_run(
    cfg: Config, normalizer: Normalizer, device: torch.device, out: Path, old_meta: dict | None
) -> _Run:
    """A new model seeded by ``train.seed``, or, resuming (``old_meta``), the checkpoint's
    weights, optimiser, step, rows and RNG states."""
    tc = cfg.train
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    model = MRSSM(cfg.model)
    model.set_statistics(normalizer.stats)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=tc.lr, eps=tc.adam_eps)
    run = _Run(cfg, normalizer, device, model, opt, rng)
    if old_meta is not None:
        ck = torch.load(out / CHECKPOINT_FILE, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        run.step, run.rows = ck["step"], ck["curves"]
        if old_meta["wall_time_s"] is None:
            old_meta["wall_time_s"] = run.rows[-1]["time_s"] if run.rows else 0.0
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
        if ck["cuda_rng"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(ck["cuda_rng"])
    return run


def _diagnostic_inputs(run: _Run, heldout: WindowDataset | None) -> ModelInputs | None:
    """``DIAG_WINDOWS`` held-out windows (a fixed pick, seeded by ``train.seed + 1``)."""
    if heldout is None or not len(heldout):
        return None
    pick = np.random.default_rng(run.cfg.train.seed + 1).permutation(len(heldout))[:DIAG_WINDOWS]
    batch = heldout.batch([int(i) for i in pick])
    return prepare_inputs(
        batch, run.normalizer, run.model.modalities, run.cfg.model.image_size, run.device
    )


def _gradient_step(run: _Run, windows: WindowDataset) -> tuple[Any, ...]:
    """One Adam step on a batch drawn by ``run.rng``: its total loss, loss terms and metrics
    (tensors on the device), gradient norm (before clipping) and learning rate."""
    tc = run.cfg.train
    idx = run.rng.integers(len(windows), size=tc.batch_size)
    batch = windows.batch([int(i) for i in idx])
    inputs = prepare_inputs(
        batch, run.normalizer, run.model.modalities, run.cfg.model.image_size, run.device
    )
    total, terms, metrics = compute_losses(run.model, inputs)
    lr = learning_rate(tc, run.step)
    for group in run.opt.param_groups:
        group["lr"] = lr
    run.opt.zero_grad(set_to_none=True)
    total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), tc.grad_clip)
    run.opt.step()
    run.step += 1
    return total, terms, metrics, grad_norm, lr


def _optimise(
    run: _Run,
    windows: WindowDataset,
    diag_inputs: ModelInputs | None,
    out: Path,
    name: str,
    progress: bool,
    wall0: float,
) -> dict[str, float]:
    """Gradient steps up to ``train.steps``: a row every ``log_every`` steps (with the held-out
    diagnostics), a checkpoint, the weights and the curves every ``checkpoint_every``.
    ``wall0``: seconds of the earlier runs. Returns the last logged loss terms."""
    tc = run.cfg.train
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=tc.steps, initial=run.step, desc=name, dynamic_ncols=True)
    run.model.train()
    last_terms: dict[str, float] = {}
    while run.step < tc.steps:
        total, terms, metrics, grad_norm, lr = _gradient_step(run, windows)
        step = run.step
        if step % tc.log_every == 0 or step == tc.steps or step == 1:
            last_terms = {"loss": total.item(), **{k: v.item() for k, v in terms.items()}}
            row = {
                "step": step,
                "time_s": wall0 + time.perf_counter() - t_start,
                **last_terms,
                **{k: float(v) for k, v in metrics.items()},
                "grad_norm": float(grad_norm),
                "lr": lr,
            }
            if diag_inputs is not None:
                row.update(heldout_openloop_errors(run.model, diag_inputs, run.normalizer))
            run.rows.append(row)
            if bar is not None:
                short = {
                    k.replace("recon_", "").replace("_velocity", "_v"): f"{v:.3g}"
                    for k, v in last_terms.items()
                }
                bar.set_postfix(short, refresh=False)
        if bar is not None:
            bar.update(1)
        if step % tc.checkpoint_every == 0 or step == tc.steps:
            _save_checkpoint(out / CHECKPOINT_FILE, run.model, run.opt, step, run.rng, run.rows)
            save_weights(run.model, out)
            _write_curves(out, run.rows)
    if bar is not None:
        bar.close()
    return last_terms


def train_rssm(
    entry: ZooEntry, data: str | Path | ForestDataset, out: Path, options: TrainOptions
) -> Path:
    """Train ``entry``'s ``MRSSM`` (``DynamicsModel.train_folder``): write the model folder
    ``out`` (module docstring), resuming from its checkpoint with ``options.resume``."""
    out = Path(out)
    cfg, old_meta, options = _run_config(entry, out, options)
    ds = loaded_dataset(data)
    episodes = training_episodes(ds, options)
    if old_meta is None:
        cfg.model.modalities = _present_modalities(ds, episodes, tuple(cfg.model.modalities))
        if not cfg.model.modalities:
            raise InputError(f"{ds.root}: the training episodes hold no available modality")
    tc = cfg.train
    if tc.threads:
        torch.set_num_threads(tc.threads)
    device = pick_device(tc.device)
    windows, heldout = split_windows(
        ds, episodes, tc.seq_len, tc.holdout_fraction, cfg.model.image_size
    )
    if len(windows) == 0:
        raise InputError(f"{ds.root}: no training episode has {tc.seq_len} frames (seq_len)")

    out.mkdir(parents=True, exist_ok=True)
    iso = ISOTROPIC_NAMES if cfg.model.isotropic_vectors else ()
    normalizer = (
        Normalizer.load(out / STATS_FILE) if old_meta else Normalizer(ds.stats(episodes), iso)
    )
    normalizer.save(out / STATS_FILE)
    (out / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=1))

    run = _start_run(cfg, normalizer, device, out, old_meta)
    meta = {
        **data_meta(entry, ds, episodes, options),
        "preset": old_meta["preset"] if old_meta else options.preset,
        "device": str(device),
        "machine": f"{platform.machine()} {platform.processor()} {torch.get_num_threads()} threads",
        "parameters": int(sum(p.numel() for p in run.model.parameters())),
        "steps_done": run.step,
        "wall_time_s": old_meta["wall_time_s"] if old_meta else 0.0,
    }
    t_start, wall0 = time.perf_counter(), meta["wall_time_s"]
    diag_inputs = _diagnostic_inputs(run, heldout)
    last_terms = _optimise(run, windows, diag_inputs, out, entry.name, options.progress, wall0)
    if not (out / WEIGHTS_FILE).is_file() or run.step == 0:
        save_weights(run.model, out)
    meta["steps_done"] = run.step
    meta["wall_time_s"] = wall0 + time.perf_counter() - t_start
    final = last_terms or (run.rows[-1] if run.rows else {})
    meta["final_losses"] = {k: v for k, v in final.items() if k not in ("step", "time_s")}
    (out / META_FILE).write_text(json.dumps(meta, indent=1))
    _write_curves(out, run.rows)
    if run.rows:
        plot_curves(out, run.rows)
    write_model_card(out)
    return out
