"""The paper's evaluation protocol: pose error at a horizon, leave-one-trajectory-out folds.

For a start frame ``t`` and horizon ``H``: filter with the posterior up to ``t`` using only the
condition's modalities, roll the prior open-loop with the commanded actions ``a_t..a_{t+H-1}``,
decode linear and angular velocity at each step and integrate them from the TRUE pose at ``t``
(``pose.*``): ``p_{k+1} = p_k + R_k v_{k+1} dt``, ``R_{k+1} = R_k q_{k+1}``. The error is the
Euclidean norm of the translation error of the pose at ``t+H`` (metres). Baselines answer the
same interface (``control`` integrates the action, ``constant-velocity`` holds the last measured
velocity).

Leave-one-trajectory-out: fold ``K`` of a site holds out its ``K``-th trajectory (sorted by
name), trains on every other trajectory of the dataset, evaluates on the held-out one
(``run_fold``); ``collect`` merges the fold files into per-fold and pooled statistics
(median, quartiles, mean, RMSE; headline = average over folds of the median), markdown
tables, ``results.json`` and violin plots.

Terrain transitions: when the dataset has ``truth.terrain`` (the simulator's terrain class under
the robot), every scored start is also marked ``transition`` (the class changes somewhere in
frames ``t..t+H``) or ``steady``, and the statistics are also given for each of the two splits
(the paper's first experiment compares the models at transitions).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from forestdata.models.config import CONDITIONS, MODALITY_NAMES
from forestdata.models.data import episode_window
from forestdata.models.distributions import integrate_poses

from forestdata.errors import InputError, UnknownNameError
from forestdata.loader import load_episodes, one_segment
from forestdata.schema import DT

HORIZONS: dict[str, int] = {"1s": 10, "3s": 30}
#: The window splits by terrain change inside the horizon (datasets with ``truth.terrain``).
SPLITS = ("transition", "steady")
#: Frames of context before the first evaluated start (the filter's warm-up), 1 s.
MIN_CONTEXT = 10


def start_frames(n_frames: int, horizon: int, stride: int = 1, min_context: int = MIN_CONTEXT):
    """Start frames ``t`` with ``t + horizon`` inside the episode."""
    return np.arange(min(min_context, max(n_frames - horizon - 1, 0)), n_frames - horizon, stride)


def scorable(window: dict, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Per start ``t``, whether its horizon can be scored: every pose in ``[t, t + horizon]``
    valid (``pose_valid``) and in one pose segment (``pose_segment``): an error measured across
    a lidar gap or a restarted map would compare poses in frames that do not line up.
    ``window``: the episode's window (``episode_window``), ``(N, ...)`` tensors."""
    n = len(window["action"])
    # a window dict without them (built by hand): every pose valid, one segment
    valid = np.asarray(window.get("pose_valid", np.ones(n, dtype=bool)), dtype=bool)
    segment = np.asarray(window.get("pose_segment", np.zeros(n, dtype=np.int64)))
    invalid_before = np.concatenate([[0], np.cumsum(~valid)])  # invalid poses in [0, k)
    stops = starts + horizon + 1
    no_invalid = invalid_before[stops] == invalid_before[starts]
    return no_invalid & one_segment(segment, starts, horizon + 1)


def terrain_transitions(terrain: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Per start ``t``, whether the terrain class changes in frames ``[t, t + horizon]``.
    ``terrain`` (N,): the class index per frame (``truth.terrain``)."""
    terrain = np.asarray(terrain).reshape(-1)
    changes = np.concatenate([[0], np.cumsum(terrain[1:] != terrain[:-1])])  # changes in [0, k]
    starts = np.asarray(starts, dtype=np.int64)
    return changes[starts + horizon] != changes[starts]


def pose_errors(
    predictor, window: dict, condition: tuple[str, ...], horizon: int, stride: int = 1
) -> dict[str, np.ndarray]:
    """Translation error (m) of the predicted pose at ``t+H`` for every start ``t``, and the
    mean linear-velocity error (m/s) over the horizon, for the starts whose horizon stays on
    valid poses of one segment (``scorable``; ``skipped``: how many others). Returns
    ``{"starts", "pose_error", "velocity_error", "skipped"}``."""
    n = len(window["action"])
    starts = start_frames(n, horizon, stride)
    keep = scorable(window, starts, horizon)
    skipped = int((~keep).sum())
    starts = starts[keep]
    if len(starts) == 0:
        out = {k: np.zeros(0) for k in ("starts", "pose_error", "velocity_error")}
        return {**out, "skipped": skipped}
    lin, rot = predictor.predict_episode(window, condition, starts, horizon)
    pos = window["pose_position"].double()
    ori = window["pose_orientation"].double()
    idx = torch.as_tensor(starts)
    pred, _ = integrate_poses(pos[idx], ori[idx], lin.double(), rot.double(), DT)
    err = (pred[:, -1] - pos[idx + horizon]).norm(dim=-1)
    future = idx[:, None] + 1 + torch.arange(horizon)[None]
    vel_true = window["linear_velocity"].double()[future]
    vel_ok = window["available"][future][..., MODALITY_NAMES.index("linear_velocity")]
    verr = ((lin.double() - vel_true).norm(dim=-1) * vel_ok).sum(1) / vel_ok.sum(1).clamp_min(1)
    return {
        "starts": starts,
        "pose_error": err.numpy(),
        "velocity_error": verr.numpy(),
        "skipped": skipped,
    }


def summarize(errors: np.ndarray) -> dict[str, float]:
    """Median, first and third quartiles, mean and RMSE of an error sample (metres)."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return {
            "n": 0,
            "median": float("nan"),
            "q1": float("nan"),
            "q3": float("nan"),
            "mean": float("nan"),
            "rmse": float("nan"),
        }
    q1, med, q3 = np.percentile(e, [25, 50, 75])
    return {
        "n": int(e.size),
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "mean": float(e.mean()),
        "rmse": float(np.sqrt((e**2).mean())),
    }


def applicable(predictor, condition: tuple[str, ...]) -> bool:
    """A predictor is evaluated under a condition if it has the modalities it requires; the
    ones without ablation support (``rssm-concat``, and the baselines, whose predictions are the
    same under every condition) only under ``all``; a learned model only under conditions that
    keep at least one of its modalities."""
    if not set(predictor.required) <= set(condition):
        return False
    known = getattr(predictor, "modalities", None)  # a learned model's modalities
    if known is not None and not set(known) & set(condition):
        return False
    return predictor.ablation or tuple(condition) == CONDITIONS["all"]


def get_predictor(name: str, folder: Path | None = None, device: str = "auto"):
    """A baseline by name, or the trained model in ``folder``."""
    from forestdata.models.zoo import REGRESSION_KINDS, baseline, get_entry, regression_class

    entry = get_entry(name)
    if not entry.learned:
        return baseline(name)
    if folder is None:
        raise InputError(f"{name} is a learned model: give its trained folder")
    if entry.kind in REGRESSION_KINDS:
        return regression_class(entry.kind).load(folder)
    from forestdata.models.predictor import load_model

    return load_model(folder, device)


def evaluate_predictor(
    predictor,
    ds,
    episodes: list[int],
    conditions: dict[str, tuple[str, ...]] | None = None,
    horizons: dict[str, int] | None = None,
    stride: int = 1,
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """Errors of one predictor on some episodes: ``{condition: {horizon: {...}}}`` with the
    pooled error lists and their summary. ``progress``: a bar on stderr, one step per
    condition, horizon and episode scored."""
    from tqdm import tqdm

    conditions = conditions or CONDITIONS
    horizons = horizons or HORIZONS
    out: dict[str, dict[str, Any]] = {}
    # a predictor that reads more than the loader's window (the gbm-truth oracle: truth.*)
    extras = getattr(predictor, "window_extras", None)
    windows = {e: {**episode_window(ds, e), **(extras(ds, e) if extras else {})} for e in episodes}
    terrain = {e: ds.arrays(e).get("truth.terrain") for e in episodes}
    split = all(t is not None for t in terrain.values())
    kept = {c: cond for c, cond in conditions.items() if applicable(predictor, cond)}
    bar = tqdm(
        total=len(kept) * len(horizons) * len(episodes),
        desc=f"scoring {getattr(predictor, 'name', '')}".rstrip(),
        unit="run",
        disable=not progress,
    )
    for cname, cond in kept.items():
        out[cname] = {}
        for hname, h in horizons.items():
            pe, ve, tr, skipped = [], [], [], 0
            for e in episodes:
                bar.set_postfix_str(f"{cname} {hname}", refresh=False)
                r = pose_errors(predictor, windows[e], cond, h, stride)
                pe.append(r["pose_error"])
                ve.append(r["velocity_error"])
                if split:
                    tr.append(terrain_transitions(terrain[e], r["starts"], h))
                skipped += r["skipped"]
                bar.update(1)
            pe_all, ve_all = np.concatenate(pe), np.concatenate(ve)
            res = {
                "pose_error": pe_all.tolist(),
                "velocity_error_mean": float(ve_all.mean()) if ve_all.size else float("nan"),
                # starts not scored: their horizon crosses a pose break or an invalid pose
                "skipped_starts": skipped,
                **summarize(pe_all),
            }
            if split:  # per scored start: does the terrain class change inside its horizon
                transition = np.concatenate(tr).astype(bool)
                res["transition"] = transition.tolist()
                res["splits"] = {
                    "transition": summarize(pe_all[transition]),
                    "steady": summarize(pe_all[~transition]),
                }
            out[cname][hname] = res
    bar.close()
    return out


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
        "conditions": sorted(conditions or CONDITIONS),
        "horizons": sorted(horizons or HORIZONS),
        "models": {},
    }
    path = Path(out_dir) / "folds" / f"{fold}-{held}.json"
    partial = path.with_name(path.name + ".partial")  # the models done so far
    earlier = {**_reusable_results(path, record), **_reusable_results(partial, record)}
    return record, path, partial, earlier


def fold_model_folder(out_dir: str | Path, fold: int, trajectory: str, name: str) -> Path:
    """The folder of learned model ``name`` trained for fold ``fold`` (held-out ``trajectory``)."""
    return Path(out_dir) / "folds" / f"{fold}-{trajectory}" / name


def _trained(folder: Path, name: str, steps: int | None) -> bool:
    """Whether ``folder`` holds a finished model (with at least ``steps`` steps when given)."""
    from forestdata.models.zoo import get_entry

    meta = folder / "meta.json"
    return meta.is_file() and (
        steps is None
        or get_entry(name).kind != "rssm"
        or json.loads(meta.read_text())["steps_done"] >= steps
    )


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
) -> Path:
    """Train (or finish training) learned entry ``name`` without the held-out ``trajectory``
    into its fold folder; a finished model there is kept. ``data_root``: a dataset root or a
    loaded ``ForestDataset``. Returns the folder."""
    from forestdata.models.train import train

    folder = fold_model_folder(out_dir, fold, trajectory, name)
    if not _trained(folder, name, steps):
        train(
            name,
            data_root,
            folder,
            preset=preset,
            exclude_trajectories=[trajectory],
            steps=steps,
            resume=True,
            overrides=overrides,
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
) -> Path:
    """Leave-one-trajectory-out fold ``fold``: train each learned model without the held-out
    trajectory (reusing a finished model folder), evaluate every model on it, and write
    ``out_dir/folds/<fold>-<trajectory>.json``. ``data_root``: a dataset root or a loaded
    ``ForestDataset`` (its decoded arrays are reused)."""
    from forestdata.models.train import _loaded
    from forestdata.models.zoo import get_entry

    ds = _loaded(data_root)
    record, path, partial, earlier = _fold_record(
        ds, out_dir, fold, site, conditions, horizons, stride
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    held = record["trajectory"]
    record["models"] = {m: earlier[m] for m in models if m in earlier}
    episodes = ds.select(trajectories=[held])
    for name in models:
        if name in record["models"]:  # evaluated before with the same protocol: kept
            continue
        folder = None
        if get_entry(name).learned:
            folder = train_fold_model(
                name, ds, out_dir, fold, held, preset, steps, overrides, progress
            )
        predictor = get_predictor(name, folder)
        res = evaluate_predictor(
            predictor, ds, episodes, conditions, horizons, stride, progress=progress
        )
        record["models"][name] = res
        if folder is not None and get_entry(name).kind == "rssm":
            from forestdata.models.train import write_model_card

            summary = {
                c: {
                    h: {k: v for k, v in r.items() if k not in ("pose_error", "transition")}
                    for h, r in hs.items()
                }
                for c, hs in res.items()
            }
            note = f"Leave-one-trajectory-out fold {fold}: held-out trajectory `{held}`.\n\n"
            write_model_card(folder, results=note + summary_markdown(name, summary))
        partial.write_text(json.dumps(record))  # after each model: a rerun keeps what is done
    path.write_text(json.dumps(record))
    partial.unlink(missing_ok=True)
    return path


def _reusable_results(path: Path, record: dict[str, Any]) -> dict[str, Any]:
    """The per-model results of an earlier fold file ``path`` that this run would compute
    again: same site, trajectory and stride, and its conditions and horizons include this
    run's (cut down to them). A file that does not record them (written before they were)
    is not reused."""
    if not path.is_file():
        return {}
    old = json.loads(path.read_text())
    if any(old.get(k) != record[k] for k in ("site", "trajectory", "stride")):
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
    }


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
    """Relative training cost of a zoo entry, to start the longest first: the MRSSM objectives
    with a sub-sampled filter (``mvae``, ``newelbo``: two filters a batch, about 0.6 s a step
    on one core with the study preset) above a single-filter RSSM (about 0.4 s), above the
    closed-form fits; baselines train nothing."""
    from forestdata.models.zoo import get_entry

    entry = get_entry(name)
    if not entry.learned:
        return -1
    if entry.kind != "rssm":
        return 0
    return 2 if entry.settings.get("model.objective") in ("mvae", "newelbo") else 1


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
) -> list[tuple[int, str, str]]:
    """The ``(fold, held-out trajectory, model)`` trainings that ``run_fold`` would do, costliest
    first: learned models without results of this protocol and without a finished folder."""
    tasks = []
    for k in folds:
        record, _, _, earlier = _fold_record(ds, out_dir, k, site, conditions, horizons, stride)
        held = record["trajectory"]
        for name in models:
            if training_cost(name) < 0 or name in earlier:
                continue
            if not _trained(fold_model_folder(out_dir, k, held, name), name, steps):
                tasks.append((k, held, name))
    order = {name: i for i, name in enumerate(models)}
    return sorted(tasks, key=lambda t: (-training_cost(t[2]), t[0], order[t[2]]))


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
    one torch thread each (``train.threads=1``), in two phases: every (fold, learned model)
    training as its own task, costliest first (so that one fold's models train side by side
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
    protocol = {k: kwargs[k] for k in ("site", "conditions", "horizons", "stride") if k in kwargs}
    tasks = fold_training_tasks(
        list(models),
        load_episodes(data_root),
        out_dir,
        folds,
        steps=kwargs.get("steps"),
        **protocol,
    )
    train_kw = dict(
        data_root=data_root,
        out_dir=out_dir,
        preset=kwargs.get("preset", "study"),
        steps=kwargs.get("steps"),
        overrides=overrides,
        progress=False,
    )
    paths: dict[int, Path] = {}
    with worker_pool(min(jobs, max(len(tasks), len(folds))), threads=1) as pool:
        bar = tqdm(total=len(tasks), desc="trainings", unit="model", disable=not show)
        futures = {}
        for k, held, name in tasks:
            task = {**train_kw, "name": name, "fold": k, "trajectory": held}
            futures[pool.submit(_train_worker, task)] = (k, name)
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


def collect(out_dir: str | Path) -> dict[str, Any]:
    """Merge the fold files of ``out_dir/folds``: per-fold and pooled statistics, the headline
    (average over folds of the median), ``results.json``, ``results.md`` and violin plots."""
    out = Path(out_dir)
    files = sorted((out / "folds").glob("*.json"), key=lambda p: int(p.stem.split("-", 1)[0]))
    if not files:
        raise FileNotFoundError(f"{out}/folds: no fold results to collect")
    folds = [json.loads(f.read_text()) for f in files]
    results: dict[str, Any] = {"site": folds[0]["site"], "folds": [], "models": {}}
    pooled: dict[tuple[str, str, str], list[float]] = {}
    per_fold: dict[tuple[str, str, str], list[dict]] = {}
    # the same, per terrain split, for fold files that have one (key + (split,))
    split_pooled: dict[tuple[str, str, str, str], list[float]] = {}
    split_folds: dict[tuple[str, str, str, str], list[dict]] = {}
    for f in folds:
        results["folds"].append({"fold": f["fold"], "trajectory": f["trajectory"]})
        fold = {"fold": f["fold"], "trajectory": f["trajectory"]}
        for model, conds in f["models"].items():
            for cname, hs in conds.items():
                for hname, r in hs.items():
                    key = (model, cname, hname)
                    pooled.setdefault(key, []).extend(r["pose_error"])
                    stats = {k: r[k] for k in ("n", "median", "q1", "q3", "mean", "rmse")}
                    stats["skipped_starts"] = r.get("skipped_starts", 0)  # older fold files: 0
                    per_fold.setdefault(key, []).append({**fold, **stats})
                    if "transition" not in r:
                        continue
                    transition = np.asarray(r["transition"], dtype=bool)
                    errors = np.asarray(r["pose_error"])
                    for name, sel in (("transition", transition), ("steady", ~transition)):
                        split_pooled.setdefault(key + (name,), []).extend(errors[sel].tolist())
                        split_folds.setdefault(key + (name,), []).append(
                            {**fold, **summarize(errors[sel])}
                        )
    for (model, cname, hname), errs in pooled.items():
        folds_stats = per_fold[(model, cname, hname)]
        skipped = sum(s["skipped_starts"] for s in folds_stats)
        entry = {
            "pooled": {**summarize(np.asarray(errs)), "skipped_starts": skipped},
            "per_fold": folds_stats,
            "headline_median": _headline(folds_stats),
        }
        splits = {
            name: {
                "pooled": summarize(np.asarray(split_pooled[(model, cname, hname, name)])),
                "per_fold": split_folds[(model, cname, hname, name)],
                "headline_median": _headline(split_folds[(model, cname, hname, name)]),
            }
            for name in SPLITS
            if (model, cname, hname, name) in split_pooled
        }
        if splits:
            entry["splits"] = splits
        results["models"].setdefault(model, {}).setdefault(cname, {})[hname] = entry
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(results_markdown(results))
    plot_violins(out, pooled)
    for name in SPLITS:
        part = {k[:3]: v for k, v in split_pooled.items() if k[3] == name}
        plot_violins(out, part, suffix=f"_{name}", title=f"windows: {name}")
    return results


def _headline(folds_stats: list[dict]) -> float:
    """The average over folds of the median (folds with no scored start left out)."""
    medians = [s["median"] for s in folds_stats if s["n"]]
    return float(np.mean(medians)) if medians else float("nan")


def results_markdown(results: dict[str, Any]) -> str:
    """Markdown tables: headline and pooled statistics per horizon, then per fold."""
    lines = [f"# Leave-one-trajectory-out results, site {results['site']}", ""]
    lines.append("Folds: " + ", ".join(f"{f['fold']}={f['trajectory']}" for f in results["folds"]))
    hnames = sorted({h for m in results["models"].values() for c in m.values() for h in c})
    for h in hnames:
        lines += [
            "",
            f"## Horizon {h}: final translation error (m)",
            "",
            "| model | condition | headline (mean of fold medians) | pooled median | q1 "
            "| q3 | mean | RMSE | n | skipped (pose break) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for model, conds in results["models"].items():
            for cname, hs in conds.items():
                if h not in hs:
                    continue
                r, p = hs[h], hs[h]["pooled"]
                lines.append(
                    f"| {model} | {cname} | {r['headline_median']:.3f} | {p['median']:.3f} | "
                    f"{p['q1']:.3f} | {p['q3']:.3f} | {p['mean']:.3f} | {p['rmse']:.3f} | "
                    f"{p['n']} | {p['skipped_starts']} |"
                )
        split_rows = [
            (model, cname, hs[h]["splits"])
            for model, conds in results["models"].items()
            for cname, hs in conds.items()
            if h in hs and "splits" in hs[h]
        ]
        if split_rows:
            lines += [
                "",
                f"### Horizon {h} by terrain transition (the class under the robot changes "
                "inside the horizon, `truth.terrain`)",
                "",
                "| model | condition | transition: headline | pooled median | n "
                "| steady: headline | pooled median | n |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for model, cname, sp in split_rows:
                cells = []
                for name in SPLITS:
                    r = sp.get(name, {"headline_median": float("nan"), "pooled": summarize([])})
                    p = r["pooled"]
                    cells.append(f"{r['headline_median']:.3f} | {p['median']:.3f} | {p['n']}")
                lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
        lines += ["", f"### Per fold, horizon {h} (median m)", ""]
        fold_names = [f"{f['fold']}:{f['trajectory']}" for f in results["folds"]]
        lines += [
            "| model | condition | " + " | ".join(fold_names) + " |",
            "|---|---|" + "---|" * len(fold_names),
        ]
        for model, conds in results["models"].items():
            for cname, hs in conds.items():
                if h not in hs:
                    continue
                by_fold = {s["fold"]: s["median"] for s in hs[h]["per_fold"]}
                cells = [
                    f"{by_fold[f['fold']]:.3f}" if f["fold"] in by_fold else "-"
                    for f in results["folds"]
                ]
                lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_violins(
    out: Path,
    pooled: dict[tuple[str, str, str], list[float]],
    suffix: str = "",
    title: str | None = None,
) -> list[Path]:
    """One violin plot per horizon (``violin_<h><suffix>.png``): error distribution per model
    and condition, quartiles dotted, the median written on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for h in sorted({k[2] for k in pooled}):
        keys = [k for k in pooled if k[2] == h and len(pooled[k]) > 1]
        if not keys:
            continue
        data = [np.asarray(pooled[k]) for k in keys]
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(keys)), 4))
        parts = ax.violinplot(data, showextrema=False)
        for body in parts["bodies"]:
            body.set_alpha(0.6)
        for i, d in enumerate(data, start=1):
            q1, med, q3 = np.percentile(d, [25, 50, 75])
            ax.hlines([q1, q3], i - 0.2, i + 0.2, linestyles="dotted", colors="k")
            ax.hlines(med, i - 0.25, i + 0.25, colors="k")
            ax.text(i, np.max(d), f"{med:.3f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(1, len(keys) + 1))
        ax.set_xticklabels([f"{m}\n{c}" for m, c, _ in keys], fontsize=7, rotation=30)
        ax.set_ylabel(f"final translation error at {h} (m)")
        if title:
            ax.set_title(title, fontsize=9)
        fig.tight_layout()
        path = out / f"violin_{h}{suffix}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def summary_markdown(model: str, summary: dict[str, dict[str, dict]]) -> str:
    """A markdown table of one model's statistics per condition and horizon."""
    lines = [
        f"Final translation error (m) of `{model}`:",
        "",
        "| condition | horizon | median | q1 | q3 | mean | RMSE | n |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cname, hs in summary.items():
        for hname, r in hs.items():
            lines.append(
                f"| {cname} | {hname} | {r['median']:.3f} | {r['q1']:.3f} | {r['q3']:.3f} "
                f"| {r['mean']:.3f} | {r['rmse']:.3f} | {r['n']} |"
            )
    return "\n".join(lines) + "\n"


def plot_velocity_predictions(
    predictor,
    window: dict,
    path: Path,
    condition: tuple[str, ...] = MODALITY_NAMES,
    horizon: int = 10,
    every: int = 20,
    frames: int = 300,
) -> Path:
    """Predicted vs measured forward velocity: the measured ``linear_velocity.x`` over the first
    ``frames`` frames, and the ``horizon``-step prediction from every ``every``-th start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(len(window["action"]), frames + horizon + 1)
    starts = np.arange(MIN_CONTEXT, n - horizon, every)
    lin, _ = predictor.predict_episode(window, condition, starts, horizon)
    t = np.arange(n) * DT
    fig, ax = plt.subplots(figsize=(9, 3))
    measured = window["linear_velocity"][:n, 0].numpy()
    ok = window["available"][:n, MODALITY_NAMES.index("linear_velocity")].numpy()
    ax.plot(t[ok], measured[ok], "k.", ms=2, label="measured")
    ax.plot(t, window["action"][:n, 0].numpy(), color="0.7", lw=1, label="command")
    for i, s in enumerate(starts):
        ax.plot(t[s + 1 : s + 1 + horizon], lin[i, :, 0].numpy(), "C1", lw=1.2,
                label="predicted" if i == 0 else None)  # fmt: skip
    ax.set_xlabel("time (s)")
    ax.set_ylabel("forward velocity (m/s)")
    ax.set_title(f"{getattr(predictor, 'name', '')}: {horizon * DT:g} s predictions")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def plot_decoded_images(
    predictor,
    window: dict,
    path: Path,
    condition: tuple[str, ...] = ("camera",),
    frames: tuple[int, ...] = (20, 80, 140, 200),
) -> Path:
    """What a filtered state holds: the camera and the heightmap (mean height) decoded from
    the posterior of a model filtering only ``condition``, beside the observed ones (pooled to
    the model's image size) at ``frames`` of ``window``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model, norm = predictor.model, predictor.normalizer
    shown = [m for m in ("camera", "lidar") if m in model.modalities]
    if not shown:
        raise InputError(f"{getattr(predictor, 'name', 'model')}: no image modality to decode")
    n = len(window["action"])
    frames = tuple(f for f in frames if f < n) or (n - 1,)
    inp = predictor.inputs(window, condition)  # targets kept; availability only ``condition``
    with torch.no_grad():
        f = model.filter(inp, sample=False)
        decoded = model.decode(f.beliefs, f.states, tuple(shown))
    fig, axes = plt.subplots(2 * len(shown), len(frames), figsize=(2 * len(frames), 4 * len(shown)),
                             squeeze=False)  # fmt: skip
    for i, m in enumerate(shown):
        for j, t in enumerate(frames):
            pair = [
                ("observed", norm.denormalize(m, inp.targets[m][0, t]).cpu().numpy()),
                ("decoded", norm.denormalize(m, decoded[m][0, t]).cpu().numpy()),
            ]
            low = min(float(img[0].min()) for _, img in pair)
            high = max(float(img[0].max()) for _, img in pair)
            for row, (label, img) in enumerate(pair):
                ax = axes[2 * i + row, j]
                if m == "camera":  # the model's camera space is RGB in [0, 1]
                    ax.imshow(img.transpose(1, 2, 0).clip(0, 1))
                else:  # heightmap channel 0: mean height (m), one colour scale per pair
                    ax.imshow(img[0], cmap="terrain", vmin=low, vmax=high)
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_title(f"{m} {label}, t={t * DT:.0f} s", fontsize=7)
    fig.suptitle(f"{getattr(predictor, 'name', '')}: decoded from a state filtered on "
                 f"{', '.join(condition)} only", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
