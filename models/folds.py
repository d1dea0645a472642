"""Leave-one-trajectory-out folds: which trajectory each fold holds out, the trainings it needs,
their scheduling over worker processes, and resumption from the files of an earlier run.

Fold ``K`` of a site holds out its ``K``-th trajectory (sorted by name), trains every learned
entry on every other trajectory of the dataset (``train_fold_model``, into
``out/folds/<K>-<trajectory>/<model>``), evaluates every entry on the held-out one
(``evaluate.evaluate_predictor``) and writes ``out/folds/<K>-<trajectory>.json`` (``run_fold``);
``report.collect`` merges the fold files. A rerun keeps finished model folders and the
per-model results of the same protocol (site, trajectory, stride, conditions, horizons).

Training seeds (``seeds`` = N): an entry whose training draws from ``train.seed`` (``Predictor.
seeded``: the RSSM entries) trains N times per fold, the k-th with ``train.seed`` = S + k (S:
``--set train.seed``, 0 when not given), each its own task, folder and result: ``<model>`` for
k = 0 (the layout of a one-seed run, so its folders resume) and ``<model>.seed<k>`` for k >= 1,
in the fold's folder and as the key of the fold file's ``models`` (``folder.seed_key``). A
baseline or a one-pass fit (``ridge``, ``gbm``: no seed drawn) is trained and scored once per
fold.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from forestdata.models.config import CONDITIONS
from forestdata.models.evaluate import PER_START, evaluate_predictor, get_predictor
from forestdata.models.fitting import loaded_dataset
from forestdata.models.folder import seed_key, split_seed_key
from forestdata.models.metrics import HORIZONS
from forestdata.models.report import summary_markdown
from forestdata.models.zoo import get_entry

from forestdata.errors import UnknownNameError
from forestdata.loader import load_episodes


def fold_trajectories(ds, site: str | None) -> tuple[str, list[str]]:
    """The evaluated site (the one with most frames when ``None``) and its trajectories, sorted."""
    if site is None:
        frames: dict[str, int] = {}
        for e in ds.episodes:
            frames[e["site"]] = frames.get(e["site"], 0) + int(e["num_frames"])
        site = max(frames, key=frames.get)
    trajs = sorted(e["trajectory"] for e in ds.episodes if e["site"] == site)
    if not trajs:
        raise UnknownNameError(f"{ds.root}: no trajectory at site {site!r} (sites: {ds.sites})")
    return site, trajs


def _fold_record(
    ds,
    out_dir: str | Path,
    fold: int,
    site: str | None,
    conditions: dict[str, tuple[str, ...]] | None,
    horizons: dict[str, int] | None,
    stride: int,
    samples: int = 0,
) -> tuple[dict[str, Any], Path, Path, dict[str, Any]]:
    """Fold ``fold``'s record header, its result file, the file of its models done so far
    (``.partial``) and the per-model results of earlier runs of the same protocol."""
    site, trajs = fold_trajectories(ds, site)
    if not 0 <= fold < len(trajs):
        raise UnknownNameError(
            f"fold {fold} out of range: site {site} has {len(trajs)} trajectories"
        )
    held = trajs[fold]
    record: dict[str, Any] = {
        "site": site,
        "fold": fold,
        "trajectory": held,
        "stride": stride,
        "samples": samples,  # K of the calibration (evaluate_predictor), 0: none
        "conditions": sorted(conditions or CONDITIONS),
        "horizons": sorted(horizons or HORIZONS),
        "models": {},
    }
    path = Path(out_dir) / "folds" / f"{fold}-{held}.json"
    partial = path.with_name(path.name + ".partial")  # the models done so far
    earlier = {**_reusable_results(path, record), **_reusable_results(partial, record)}
    return record, path, partial, earlier


def fold_model_folder(out_dir: str | Path, fold: int, trajectory: str, name: str) -> Path:
    """The folder of learned model ``name`` (or a ``seed_key``) trained for fold ``fold``
    (held-out ``trajectory``)."""
    return Path(out_dir) / "folds" / f"{fold}-{trajectory}" / name


def model_seeds(name: str, seeds: int) -> range:
    """The seed indices entry ``name`` trains per fold: ``range(seeds)`` for an entry whose
    training draws from ``train.seed``, ``range(1)`` otherwise."""
    return range(max(seeds, 1) if get_entry(name).model.seeded else 1)


def fold_keys(models: list[str] | tuple[str, ...], seeds: int = 1) -> list[str]:
    """Every ``seed_key`` a fold of ``models`` with ``seeds`` training seeds has."""
    return [seed_key(m, k) for m in models for k in model_seeds(m, seeds)]


def seed_overrides(overrides: dict[str, Any] | None, k: int) -> dict[str, Any]:
    """The training overrides of the ``k``-th seed: ``train.seed`` = S + k, S the overrides'
    ``train.seed`` (or bare ``seed``), 0 when absent (no preset sets it); unchanged for k = 0."""
    out = dict(overrides or {})
    if k == 0:
        return out
    base = out.pop("seed", out.pop("train.seed", 0))
    out["train.seed"] = int(base) + k
    return out


def _trained(folder: Path, name: str, steps: int | None) -> bool:
    """Whether ``folder`` holds a finished model of entry ``name`` (with at least ``steps``
    steps when given, for an entry with a training loop)."""
    return get_entry(name).model.is_trained(folder, steps)


def train_fold_model(
    name: str,
    data_root: str | Path | Any,
    out_dir: str | Path,
    fold: int,
    trajectory: str,
    preset: str = "study",
    steps: int | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
    seed: int = 0,
) -> Path:
    """Train (or finish training) learned entry ``name`` without the held-out ``trajectory``
    into its fold folder (``seed``: the seed index k, ``seed_key``); a finished model there is
    kept. ``data_root``: a dataset root or a loaded ``ForestDataset``. Returns the folder."""
    from forestdata.models.train import train

    folder = fold_model_folder(out_dir, fold, trajectory, seed_key(name, seed))
    if not _trained(folder, name, steps):
        train(
            name,
            data_root,
            folder,
            preset=preset,
            exclude_trajectories=[trajectory],
            steps=steps,
            resume=True,
            overrides=seed_overrides(overrides, seed),
            progress=progress,
        )
    return folder


def run_fold(
    models: list[str],
    data_root: str | Path | Any,
    out_dir: str | Path,
    fold: int,
    site: str | None = None,
    preset: str = "study",
    steps: int | None = None,
    overrides: dict[str, Any] | None = None,
    conditions: dict[str, tuple[str, ...]] | None = None,
    horizons: dict[str, int] | None = None,
    stride: int = 1,
    progress: bool = True,
    seeds: int = 1,
    samples: int = 0,
) -> Path:
    """Leave-one-trajectory-out fold ``fold``: train each learned model (``seeds`` training
    seeds where its training draws one) without the held-out trajectory (reusing a finished
    model folder), evaluate every (model, seed) on it, and write
    ``out_dir/folds/<fold>-<trajectory>.json``. ``data_root``: a dataset root or a loaded
    ``ForestDataset`` (its decoded arrays are reused)."""
    ds = loaded_dataset(data_root)
    record, path, partial, earlier = _fold_record(
        ds, out_dir, fold, site, conditions, horizons, stride, samples
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    held = record["trajectory"]
    record["models"] = {key: earlier[key] for key in fold_keys(models, seeds) if key in earlier}
    episodes = ds.select(trajectories=[held])
    for name in models:
        for k in model_seeds(name, seeds):
            if seed_key(name, k) in record["models"]:  # evaluated before, same protocol: kept
                continue
            folder = None
            if get_entry(name).learned:
                folder = train_fold_model(
                    name, ds, out_dir, fold, held, preset, steps, overrides, progress, seed=k
                )
            res = evaluate_predictor(get_predictor(name, folder), ds, episodes, conditions,
                                     horizons, stride, progress, samples)  # fmt: skip
            record["models"][seed_key(name, k)] = res
            if folder is not None:
                _write_card(name, folder, res, f"fold {fold}: held-out trajectory `{held}`")
            partial.write_text(json.dumps(record))  # after each model: a rerun keeps it
    path.write_text(json.dumps(record))
    partial.unlink(missing_ok=True)
    return path


def _write_card(name: str, folder: Path, res: dict[str, Any], what: str) -> None:
    """A fold's results (``res``) into the model folder's card, where it has one."""
    summary = {
        c: {h: {k: v for k, v in r.items() if k not in PER_START} for h, r in hs.items()}
        for c, hs in res.items()
    }
    note = f"Leave-one-trajectory-out {what}.\n\n"
    get_entry(name).model.write_results(folder, note + summary_markdown(name, summary))


def _reusable_results(path: Path, record: dict[str, Any]) -> dict[str, Any]:
    """The per-model results of an earlier fold file ``path`` that this run would compute
    again: same site, trajectory, stride and calibration samples, and its conditions and
    horizons include this run's (cut down to them). A file that does not record them
    (written before they were) is not reused, nor a result split by terrain the old way
    (``_old_terrain_split``)."""
    if not path.is_file():
        return {}
    old = json.loads(path.read_text())
    if any(old.get(k) != record[k] for k in ("site", "trajectory", "stride")):
        return {}
    if old.get("samples", 0) != record["samples"]:  # scored with another calibration
        return {}
    if not (set(record["conditions"]) <= set(old.get("conditions", ()))):
        return {}
    if not (set(record["horizons"]) <= set(old.get("horizons", ()))):
        return {}
    keep_c, keep_h = set(record["conditions"]), set(record["horizons"])
    return {
        name: {
            c: {h: r for h, r in hs.items() if h in keep_h} for c, hs in res.items() if c in keep_c
        }
        for name, res in old["models"].items()
        if not _old_terrain_split(res)
    }


def _old_terrain_split(res: dict[str, Any]) -> bool:
    """Results split by terrain before the ``ahead`` / ``behind`` / ``steady`` windows
    (``transition`` only): scored again from the kept model folder."""
    return any("transition" in r and "terrain_window" not in r for hs in res.values()
               for r in hs.values())  # fmt: skip


#: The dataset a worker process loaded last (``_worker_dataset``): the training and fold
#: tasks that a worker runs one after another decode it once.
_WORKER_DATA: dict[str, Any] = {}


def _worker_dataset(root: str | Path):
    key = str(Path(root).resolve())
    if key not in _WORKER_DATA:
        _WORKER_DATA.clear()
        _WORKER_DATA[key] = load_episodes(root)
    return _WORKER_DATA[key]


def _train_worker(kwargs: dict[str, Any]) -> str:
    torch.set_num_threads(1)
    kwargs = {**kwargs, "data_root": _worker_dataset(kwargs["data_root"])}
    return str(train_fold_model(**kwargs))


def _run_fold_worker(kwargs: dict[str, Any]) -> str:
    torch.set_num_threads(1)
    kwargs = {**kwargs, "data_root": _worker_dataset(kwargs["data_root"])}
    return str(run_fold(**kwargs))


def training_cost(name: str) -> int:
    """Relative training cost of a zoo entry, to start the longest first
    (``Predictor.training_cost``: a training loop above a one-pass fit; -1: nothing to train)."""
    entry = get_entry(name)
    return entry.model.training_cost(entry.settings)


def fold_training_tasks(
    models: list[str],
    ds,
    out_dir: str | Path,
    folds: list[int],
    site: str | None = None,
    steps: int | None = None,
    conditions: dict[str, tuple[str, ...]] | None = None,
    horizons: dict[str, int] | None = None,
    stride: int = 1,
    seeds: int = 1,
) -> list[tuple[int, str, str]]:
    """The ``(fold, held-out trajectory, seed_key)`` trainings that ``run_fold`` would do,
    costliest first: learned (model, seed) pairs without results of this protocol and without
    a finished folder (``split_seed_key`` gives the model and the seed index of a key)."""
    tasks = []
    for k in folds:
        record, _, _, earlier = _fold_record(ds, out_dir, k, site, conditions, horizons, stride)
        held = record["trajectory"]
        for name in models:
            if training_cost(name) < 0:
                continue
            for key in fold_keys([name], seeds):
                if key not in earlier and not _trained(
                    fold_model_folder(out_dir, k, held, key), name, steps
                ):
                    tasks.append((k, held, key))
    order = {name: i for i, name in enumerate(models)}

    def rank(task: tuple[int, str, str]) -> tuple:
        name, s = split_seed_key(task[2])
        return (-training_cost(name), task[0], order[name], s)

    return sorted(tasks, key=rank)


def _as_done(futures: dict, what: str) -> Iterator[tuple[Any, Any]]:
    """``(key, result)`` of each future as it finishes; the first error cancels the tasks not
    yet started (the pool then waits only for those running) and is raised; ``what`` and the
    key name the task of a worker that died."""
    from concurrent.futures import as_completed

    from forestdata.workers import worker_result

    try:
        for fut in as_completed(futures):
            yield futures[fut], worker_result(fut, f"{what} {futures[fut]}")
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise


def run_folds(
    models: list[str],
    data_root: str | Path,
    out_dir: str | Path,
    folds: list[int],
    jobs: int = 1,
    **kwargs: Any,
) -> list[Path]:
    """``run_fold`` for each of ``folds``. With ``jobs > 1``, in that many parallel processes of
    one torch thread each (``train.threads=1``), in two phases: every (fold, learned model,
    seed) training as its own task, costliest first (so that one fold's models train side by side
    too), then each fold's evaluation. Workers show no bars, the parent one bar per phase. A
    task that fails stops the run with its error; finished models and folds keep their files
    (a rerun reuses them)."""
    base = dict(models=list(models), data_root=data_root, out_dir=out_dir, **kwargs)
    if jobs <= 1:
        return [run_fold(fold=k, **base) for k in folds]
    from tqdm import tqdm

    from forestdata.workers import worker_pool

    overrides = {**(kwargs.get("overrides") or {}), "train.threads": 1}
    base.update(overrides=overrides, progress=False)
    show = kwargs.get("progress", True)
    tasks = planned_trainings(
        models, data_root, out_dir, folds, **{**kwargs, "overrides": overrides}
    )
    paths: dict[int, Path] = {}
    with worker_pool(min(jobs, max(len(tasks), len(folds))), threads=1) as pool:
        bar = tqdm(total=len(tasks), desc="trainings", unit="model", disable=not show)
        futures = {}
        for task in tasks:
            key = seed_key(task["name"], task["seed"])
            futures[pool.submit(_train_worker, task)] = (task["fold"], key)
        for (k, name), result in _as_done(futures, "training (fold, model)"):
            bar.write(f"fold {k} {name}: {result}")
            bar.update(1)
        bar.close()
        bar = tqdm(total=len(folds), desc="folds", unit="fold", disable=not show)
        futures = {pool.submit(_run_fold_worker, {**base, "fold": k}): k for k in folds}
        for k, result in _as_done(futures, "evaluation of fold"):
            paths[k] = Path(result)
            bar.write(f"fold {k}: {paths[k]}")
            bar.update(1)
        bar.close()
    return [paths[k] for k in folds]


def planned_trainings(
    models: list[str],
    data_root: str | Path,
    out_dir: str | Path,
    folds: list[int],
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """``train_fold_model``'s keyword arguments for each training ``fold_training_tasks``
    plans (costliest first), without progress bars; ``kwargs``: ``run_fold``'s."""
    protocol = {k: kwargs[k] for k in ("site", "conditions", "horizons", "stride") if k in kwargs}
    plan = fold_training_tasks(
        list(models),
        load_episodes(data_root),
        out_dir,
        folds,
        steps=kwargs.get("steps"),
        seeds=kwargs.get("seeds", 1),
        **protocol,
    )
    common = dict(data_root=data_root, out_dir=out_dir, preset=kwargs.get("preset", "study"))
    common |= dict(steps=kwargs.get("steps"), overrides=kwargs.get("overrides"), progress=False)
    tasks = []
    for k, held, key in plan:  # key: a model, or a model and its seed index (``seed_key``)
        name, seed = split_seed_key(key)
        tasks.append({**common, "name": name, "fold": k, "trajectory": held, "seed": seed})
    return tasks
