"""``forestdata demo``: the main job end to end on the embedded default data.

simulate a site (bags with ground truth) -> convert the bags to a LeRobot dataset -> train and
evaluate the zoo leave-one-trajectory-out -> a results table. Like the CLI, this module wires the
parts together; nothing else does. Every stage skips work whose output is already complete, so
an interrupted demo resumes where it stopped.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

# The demo's budget is 15 minutes on a 2-core CPU machine: one learned model (the paper's), on
# the first two of the four leave-one-trajectory-out folds, one fold per core. Each model
# trains 400 steps in about 6-7 minutes there; all five models on all four folds take about
# 45 minutes (README "Results"). ``forestdata eval`` runs the whole zoo.
DEMO_MODELS = ("control", "constant-velocity", "ridge", "mrssm-newelbo")
DEMO_FOLDS = 2


def _stage(name: str) -> float:
    print(f"\n== {name}", flush=True)
    return time.perf_counter()


def run_demo(
    out: Path,
    site: str = "maple-grove",
    trajectories: int = 4,
    minutes: float = 1.0,
    seed: int = 0,
    preset: str = "study",
    steps: int = 400,
    jobs: int = 2,
    models: tuple[str, ...] = DEMO_MODELS,
    folds: int = DEMO_FOLDS,
    stride: int = 5,
    progress: bool = True,
) -> Path:
    """Run the demo into ``out``; returns the path of the results table (markdown).
    ``folds``: the first ``folds`` trajectories are held out in turn (leave-one-trajectory-out
    over all ``trajectories``, each fold trained on the others). ``progress``: progress bars on
    stderr (simulation, conversion, training and scoring; with ``jobs`` > 1 the folds report
    when they finish)."""
    from forestdata.loader import written_before_causal_inputs

    out = Path(out)
    bags, dataset, results = out / "bags", out / "dataset", out / "eval"
    _simulate(bags, site, trajectories, minutes, seed, jobs, progress)
    if written_before_causal_inputs(dataset):
        for stale in (dataset, results):  # its models read the smoothed labels as inputs
            if stale.exists():
                print(f"   {stale} was written before the causal velocity inputs: removed")
                shutil.rmtree(stale)
    _convert(bags, dataset, jobs, progress)
    folds = min(folds, trajectories)
    t = _stage(
        f"evaluate leave-one-trajectory-out, folds 0-{folds - 1} of {trajectories}: "
        f"{', '.join(models)} (preset {preset}, {steps} steps)"
    )
    todo = _folds_to_run(results, folds)
    # folds in parallel processes, one thread each (jobs = 2 on a 2-core machine)
    table = _evaluate(models, dataset, results, todo, jobs, site, preset, steps, stride, progress)
    path = results / "results.md"
    print(f"   evaluated in {time.perf_counter() - t:.0f} s\n")
    print(table)
    print(f"\nresults: {path}; figures and per-fold JSON under {results}")
    return path


def _simulate(
    bags: Path, site: str, trajectories: int, minutes: float, seed: int, jobs: int, progress: bool
) -> None:
    """Stage 1: the simulated bags in ``bags`` (kept if its ``sites.yaml`` exists; written to
    ``bags.partial`` first, so an interrupted run starts the stage again)."""
    from forestdata.simulator import simulate_site

    t = _stage(f"simulate: site {site}, {trajectories} trajectories x {minutes} min -> {bags}")
    done = bags / "sites.yaml"
    if done.is_file():
        print(f"   {done} exists: keeping the simulated bags")
        return
    tmp = bags.parent / "bags.partial"
    paths = simulate_site(
        tmp, site, n=trajectories, minutes=minutes, seed=seed, jobs=jobs, progress=progress
    )
    tmp.rename(bags)
    print(f"   wrote {len(paths)} bags in {time.perf_counter() - t:.0f} s")


def _convert(bags: Path, dataset: Path, jobs: int, progress: bool) -> None:
    """Stage 2: the LeRobot dataset of ``bags`` (profile ``simulator``; kept if complete,
    resumed otherwise); prints its summary."""
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options
    from forestdata.info import summarize

    t = _stage(f"convert: {bags} -> {dataset} (profile simulator, {jobs} jobs)")
    if (dataset / "meta" / "info.json").is_file():
        print(f"   {dataset} exists: keeping the dataset")
    else:
        options = Options(progress=progress)
        convert(bags, dataset, profile="simulator", jobs=jobs, resume=True, options=options)
        print(f"   converted in {time.perf_counter() - t:.0f} s")
    print(summarize(dataset))


def _folds_to_run(results: Path, folds: int) -> list[int]:
    """The folds of ``0 .. folds - 1`` without a result under ``results/folds``."""
    todo = []
    for fold in range(folds):
        if list((results / "folds").glob(f"{fold}-*.json")):
            print(f"   fold {fold} done before: kept")
        else:
            todo.append(fold)
    return todo


def _evaluate(
    models: tuple[str, ...],
    dataset: Path,
    results: Path,
    todo: list[int],
    jobs: int,
    site: str,
    preset: str,
    steps: int,
    stride: int,
    progress: bool,
) -> str:
    """Stage 3: train and score ``models`` on the folds ``todo`` (the others kept), then the
    results table of all folds (markdown; also written with the JSON and violins)."""
    from forestdata.models.folds import run_folds
    from forestdata.models.report import collect, results_markdown

    run_folds(
        list(models),
        dataset,
        results,
        todo,
        jobs=jobs,
        site=site,
        preset=preset,
        steps=steps,
        stride=stride,
        progress=progress,
    )
    return results_markdown(collect(results))  # also writes results.md, .json, violins
