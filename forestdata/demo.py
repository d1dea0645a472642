"""``forestdata demo``: the main job end to end on the embedded default data.

simulate a site (bags with ground truth) -> convert the bags to a LeRobot dataset -> train and
evaluate the zoo leave-one-trajectory-out -> a results table. Like the CLI, this module wires the
parts together; nothing else does. Every stage skips work whose output is already complete, so
an interrupted demo resumes where it stopped.
"""

from __future__ import annotations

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
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options
    from forestdata.info import summarize
    from forestdata.models.folds import run_folds
    from forestdata.models.report import collect, results_markdown
    from forestdata.simulator import simulate_site

    out = Path(out)
    bags, dataset, results = out / "bags", out / "dataset", out / "eval"

    t = _stage(f"simulate: site {site}, {trajectories} trajectories x {minutes} min -> {bags}")
    done = bags / "sites.yaml"
    if done.is_file():
        print(f"   {done} exists: keeping the simulated bags")
    else:
        tmp = out / "bags.partial"
        paths = simulate_site(
            tmp, site, n=trajectories, minutes=minutes, seed=seed, jobs=jobs, progress=progress
        )
        tmp.rename(bags)
        print(f"   wrote {len(paths)} bags in {time.perf_counter() - t:.0f} s")

    t = _stage(f"convert: {bags} -> {dataset} (profile simulator, {jobs} jobs)")
    if (dataset / "meta" / "info.json").is_file():
        print(f"   {dataset} exists: keeping the dataset")
    else:
        convert(
            bags,
            dataset,
            profile="simulator",
            jobs=jobs,
            resume=True,
            options=Options(progress=progress),
        )
        print(f"   converted in {time.perf_counter() - t:.0f} s")
    print(summarize(dataset))

    folds = min(folds, trajectories)
    t = _stage(
        f"evaluate leave-one-trajectory-out, folds 0-{folds - 1} of {trajectories}: "
        f"{', '.join(models)} (preset {preset}, {steps} steps)"
    )
    todo = []
    for fold in range(folds):
        if list((results / "folds").glob(f"{fold}-*.json")):
            print(f"   fold {fold} done before: kept")
        else:
            todo.append(fold)
    # folds in parallel processes, one thread each (jobs = 2 on a 2-core machine)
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
    table = results_markdown(collect(results))  # also writes results.md, .json, violins
    path = results / "results.md"
    print(f"   evaluated in {time.perf_counter() - t:.0f} s\n")
    print(table)
    print(f"\nresults: {path}; figures and per-fold JSON under {results}")
    return path
