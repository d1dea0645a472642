"""``forestdata zoo`` / ``train`` / ``eval``: the model zoo's commands (heavy imports inside)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

DATA_HELP = "Dataset root, or a hub dataset repo id (owner/name; read through the hub cache)."


def zoo() -> None:
    """List the model zoo: one line per entry."""
    from forestdata.models.zoo import describe

    typer.echo(describe())


def train(
    model: str = typer.Option(..., "--model", help="Zoo entry (see `forestdata zoo`)."),
    data: Path = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="Output folder of the trained model."),
    preset: str = typer.Option("study", "--preset", help="tiny, study, faithful or paper."),
    exclude_trajectory: list[str] = typer.Option(
        None, "--exclude-trajectory", help="Trajectory left out of training (repeatable)."
    ),
    site: list[str] = typer.Option(None, "--site", help="Train on these sites only."),
    steps: int = typer.Option(None, "--steps", help="Gradient steps (default: the preset's)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/checkpoint.pt."),
    config: Path = typer.Option(None, "--config", help="YAML/JSON file of overrides."),
    set_: list[str] = typer.Option(
        None, "--set", help="Override a setting: model.belief_size=64, train.lr=3e-4 ..."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Train a zoo model; writes weights, config, statistics, curves and a model card."""
    from forestdata.models.config import parse_overrides
    from forestdata.models.train import train as run

    folder = run(
        model,
        data,
        out,
        preset=preset,
        exclude_trajectories=exclude_trajectory or None,
        sites=site or None,
        steps=steps,
        resume=resume,
        config_file=config,
        overrides=parse_overrides(set_),
        progress=not quiet,
    )
    typer.echo(f"trained {model}: {folder}")


def eval(  # noqa: A001 - the command's name
    model: list[str] = typer.Option(..., "--model", help="Zoo entries (repeatable)."),
    data: Path = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="Results folder."),
    loo: bool = typer.Option(False, "--loo", help="Leave-one-trajectory-out over a site."),
    fold: int = typer.Option(None, "--fold", help="Run one LOO fold only (then --collect)."),
    collect: bool = typer.Option(False, "--collect", help="Merge the fold results in OUT."),
    site: str = typer.Option(None, "--site", help="Evaluated site (default: the largest)."),
    preset: str = typer.Option("study", "--preset", help="Preset of the models trained per fold."),
    steps: int = typer.Option(None, "--steps", help="Training steps per fold."),
    seeds: int = typer.Option(
        1,
        "--seeds",
        min=1,
        help="LOO: training seeds per fold of each seeded model (train.seed = S + k, k < N; "
        "S from --set train.seed, default 0); baselines and one-pass fits once per fold.",
    ),
    compare: list[str] = typer.Option(
        None,
        "--compare",
        help="LOO results: the paired difference A - B per horizon with its 95 % interval and "
        "better|worse|tie (repeatable); A and B are MODEL or MODEL/CONDITION "
        "(e.g. mrssm-newelbo/proprioception:ridge/proprioception).",
    ),
    checkpoint: Path = typer.Option(
        None,
        "--checkpoint",
        help="Without --loo: the trained folder of a learned model, or its hub repo id.",
    ),
    trajectory: list[str] = typer.Option(
        None, "--trajectory", help="Without --loo: evaluated trajectories (default: all)."
    ),
    horizon: list[str] = typer.Option(None, "--horizon", help="1s and/or 3s (default both)."),
    condition: list[str] = typer.Option(None, "--condition", help="Conditions (default all)."),
    stride: int = typer.Option(1, "--stride", help="Evaluate every STRIDE-th start frame."),
    samples: int = typer.Option(
        0, "--samples", min=0, help="K >= 3: also the calibration of K sampled predictions."
    ),
    set_: list[str] = typer.Option(None, "--set", help="Training overrides for LOO folds."),
    jobs: int = typer.Option(
        1, "--jobs", help="LOO trainings, then folds, run as parallel processes, one thread each."
    ),
    executor: str = typer.Option(
        None,
        "--executor",
        help="With --loo: each training, then each fold, a datatrove task: "
        "'local' (--jobs workers) or 'slurm' (two job arrays).",
    ),  # fmt: skip
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Evaluate zoo models with the paper's protocol (pose error at 1 s / 3 s)."""
    from forestdata.models.config import CONDITIONS, parse_overrides
    from forestdata.models.metrics import HORIZONS

    conditions = _pick(CONDITIONS, condition, "condition")
    horizons = _pick(HORIZONS, horizon, "horizon")
    if 0 < samples < 3:  # the prediction region needs a covariance (models/calibration.py)
        raise typer.BadParameter(f"--samples {samples}: 0 (off) or at least 3")
    if loo or collect:
        protocol = dict(conditions=conditions, horizons=horizons, stride=stride)
        if samples:
            protocol["samples"] = samples
        training = dict(preset=preset, steps=steps, overrides=parse_overrides(set_), seeds=seeds)
        if executor is not None and not (collect and fold is None):  # models/executor.py
            from forestdata.models.executor import loo_on

            sent = loo_on(executor, model, data, out, fold, site, jobs, quiet, training, protocol)
            if sent is not None or (fold is not None and not collect):
                typer.echo(f"SLURM jobs: {sent}" if sent else f"fold {fold}: done")
                return
            fold, collect = None, True  # then --collect, as below
        _eval_folds(model, data, out, fold, collect, site, jobs, quiet, protocol, training,
                    compare or [])  # fmt: skip
        return
    if len(model) != 1:
        raise typer.BadParameter("without --loo, evaluate one --model (with --checkpoint)")
    _eval_checkpoint(
        model[0], data, out, checkpoint, trajectory, conditions, horizons, stride, samples
    )


def _eval_folds(
    models: list[str],
    data: Path,
    out: Path,
    fold: int | None,
    collect: bool,
    site: str | None,
    jobs: int,
    quiet: bool,
    protocol: dict,
    training: dict,
    compare: list[str],
) -> None:
    """``eval --loo`` (every fold, then ``--collect``), ``--fold K`` (that fold only, unless
    ``--collect`` too) or ``--collect`` alone (merge the fold files in ``out``, with the
    ``compare`` pairs)."""
    from forestdata.models.aggregate import parse_comparison
    from forestdata.models.folds import fold_trajectories, run_folds
    from forestdata.models.report import collect as collect_folds

    training_run = not collect or fold is not None
    for spec in compare:  # a malformed pair, or one of a model never scored, fails before training
        sides = parse_comparison(spec)
        if training_run:
            _check_compared_models(spec, sides, models, Path(out))
    if training_run:
        from forestdata.loader import load_episodes

        _, trajs = fold_trajectories(load_episodes(data), site)
        folds = [fold] if fold is not None else list(range(len(trajs)))
        paths = run_folds(
            models, data, out, folds, jobs=jobs, site=site, progress=not quiet,
            **training, **protocol,
        )  # fmt: skip
        if jobs <= 1:
            for k, path in zip(folds, paths, strict=True):
                typer.echo(f"fold {k}: {path}")
        if fold is not None and not collect:
            return
    collect_folds(out, compare)
    typer.echo((Path(out) / "results.md").read_text())
    typer.echo(f"results: {Path(out) / 'results.json'}")


def _check_compared_models(spec: str, sides, models: list[str], out: Path) -> None:
    """Each model of a ``--compare`` pair is among ``models`` or has results in ``out``'s fold
    files (an earlier run into the same folder): else an error before any training."""
    import json

    from forestdata.models.folder import split_seed_key

    scored = set(models)
    for path in (out / "folds").glob("*.json"):
        keys = json.loads(path.read_text()).get("models", {})
        scored |= {split_seed_key(k)[0] for k in keys}
    for model, _ in sides:
        if model not in scored:
            raise typer.BadParameter(
                f"--compare {spec!r}: {model!r} is neither a --model of this run nor scored in "
                f"{out}/folds (models: {', '.join(sorted(scored))})"
            )


def _eval_checkpoint(
    name: str,
    data: Path,
    out: Path,
    checkpoint: Path | None,
    trajectory: list[str] | None,
    conditions: dict,
    horizons: dict,
    stride: int,
    samples: int = 0,
) -> None:
    """``eval`` without ``--loo``: one entry (a learned one from ``checkpoint``) on the
    ``trajectory`` episodes; writes ``<name>.json``, ``<name>.md``, ``velocity_<name>.png``
    and the table into a local checkpoint's model card; with ``samples``, the calibration in
    the summary and ``reliability_<name>_<h>.png``."""
    from forestdata.models.calibration import plot_reliability
    from forestdata.models.data import episode_window
    from forestdata.models.evaluate import PER_START, evaluate_predictor, get_predictor
    from forestdata.models.report import plot_velocity_predictions, summary_markdown
    from forestdata.models.zoo import get_entry

    from forestdata.loader import load_episodes

    ds = load_episodes(data)
    episodes = ds.select(trajectories=trajectory or None)
    predictor = get_predictor(name, checkpoint)
    res = evaluate_predictor(predictor, ds, episodes, conditions, horizons, stride, False, samples)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        c: {h: {k: v for k, v in r.items() if k not in PER_START} for h, r in hs.items()}
        for c, hs in res.items()
    }
    if samples and predictor.can_sample:
        plot_reliability(out, {"models": {name: summary}}, prefix=f"reliability_{name}")
    (out / f"{name}.json").write_text(json.dumps({"summary": summary, "errors": res}))
    table = summary_markdown(name, summary)
    (out / f"{name}.md").write_text(table)
    if episodes:
        window = episode_window(ds, episodes[0])
        plot_velocity_predictions(predictor, window, out / f"velocity_{name}.png")
    if checkpoint is not None and checkpoint.is_dir():
        get_entry(name).model.write_results(checkpoint, table)
    typer.echo(table)


def push(
    path: Path = typer.Argument(..., help="Dataset root, or a trained model folder."),
    repo_id: str = typer.Argument(..., help="Hub repository id: owner/name."),
    private: bool = typer.Option(False, "--private", help="Create the repository private."),
    model: bool = typer.Option(
        False, "--model", help="PATH is a model folder (detected without this flag)."
    ),
) -> None:
    """Publish a dataset (with lerobot's push_to_hub) or a trained model to the hub."""
    from forestdata.models.predictor import is_model_folder, push_model

    from forestdata import hub

    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder")
    if model or (is_model_folder(path) and not (path / "meta" / "info.json").is_file()):
        url = push_model(path, repo_id, private=private)
    else:
        url = hub.push_dataset(path, repo_id, private=private)
    typer.echo(f"pushed {path} -> {url}")


def _pick(table: dict, names: list[str] | None, what: str) -> dict:
    if not names:
        return dict(table)
    bad = [n for n in names if n not in table]
    if bad:
        raise typer.BadParameter(f"unknown {what} {bad}; choose from {list(table)}")
    return {n: table[n] for n in names}
