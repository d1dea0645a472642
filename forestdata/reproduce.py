"""``forestdata reproduce`` (``make reproduce``): the paper's two experiments, results.md.

Both studies run on simulated bags converted through the whole pipeline (packets -> lidar
odometry labels, never the simulator's truth as labels), each stage resumable:

    simulate each site (OUT/<study>/sim/<site>, renamed from .partial when complete)
      -> link the bags into OUT/<study>/bags (a site simulated again replaces its links, and
         the dataset and folds made from the old bags are removed)
      -> convert to OUT/<study>/dataset (per-bag resume)
      -> leave-one-trajectory-out over the evaluated site (finished folds and models kept)
      -> OUT/<study>/eval (results.json, violins) -> docs/results.md

1. ``simulation``: the ``terrain-transitions`` site, horizon 1 s, ``mrssm-newelbo`` with all
   modalities against proprioception only (the same model with the others removed at test
   time, and ``mrssm-newelbo-proprio`` trained on proprioception alone), on windows with and
   without a change of terrain class inside the horizon (``truth.terrain``). The paper: at
   transitions all modalities give >= 40 % lower median error, and no worse elsewhere.
   ``ridge``, ``gbm`` and the oracle ``gbm-truth`` (told the true terrain ahead) give the
   ceiling there.
2. ``forest``: maple-grove (the evaluated site) plus other forest sites for training, the
   zoo, horizons 1 s and 3 s, the paper's conditions. The paper: ``mrssm-newelbo`` 0.48x
   ``control`` at 3 s (11.3 against 23.6 cm). ``gbm`` and ``gbm-truth`` give the ceiling.
3. ``faithful`` (scales with ``faithful_seeds``): ``mrssm-newelbo`` with the paper's 64 x 64
   images and ELBO terms (``FAITHFUL_CHANGES`` on the scale's preset: the ``faithful``
   preset) on the forest study's folds and first seeds, beside the study preset's model
   (``run_faithful``, issue 24 item 4).
4. ``additions`` (the same seeds): ``mrssm-newelbo`` under the scale's preset without one of
   the project's additions at a time (``ADDITIONS``) on the same folds: what each buys
   (``run_additions``).

``SCALES`` sizes the runs: ``paper`` is the issue's (60 minutes of maple-grove), ``evidence``
the verdicts with two training seeds in about 75 minutes on 2 cores, ``session`` what fits
beside other work in an afternoon on 2 cores, ``small`` the test suite's.

Data roles (``forestdata/roles.py``): a study's evaluated site is simulated at its ``seed``,
the sites it only trains on at ``train_seed`` (development data). ``paper`` and ``evidence``
evaluate on test seeds (never tuned on: their verdicts go to docs/results.md); ``session`` and
``small`` on development seed 0 (their tables are not verdicts).

The ``evidence`` scale's wall time on 2 cores, estimated from BENCHMARKS.md (a ``study`` step
0.47 s per process with two side by side: ``mrssm-newelbo`` 374 s and ``rssm-concat`` 274 s per
800 steps with ``--jobs 2``): per fold and seed at 400 steps ``mrssm-newelbo`` and
``mrssm-mvae`` about 185 s, ``rssm-concat`` 137 s, ``mrssm-newelbo-proprio`` about 90 s (no
image networks); forest 4 folds x 2 seeds = 4,800 process-seconds, 40 min on two processes,
plus simulation and conversion of 8 minutes (about 4 min) and scoring (about 3 min): about
47 min. Simulation study: ``mrssm-newelbo`` and ``-proprio`` 2 seeds x 4 folds, ``gbm`` and
``gbm-truth`` once a fold: about 21 min, plus 4 min simulation and conversion and 2 min scoring:
about 27 min. In all about 75 min (65-85). The ``faithful`` run: a 64 x 64 step is about
6.9 s a process, so 4 folds x 1 seed x 400 steps on two processes: measured 113 min more. The
``additions``: four runs of ``study``-sized trainings, 4 folds x 1 seed each, measured 4-7 min
each for the three timed (BENCHMARKS.md "The `faithful` preset on the evidence test folds").
``--study forest`` alone: about 47 min; with
``rssm-concat-matched`` (about 250 s a fold and seed) measured 46 min of training and scoring,
54 min with simulation and conversion (BENCHMARKS.md "The paper's two studies"). Where a
CUDA device trains the learned models, a scale trains them for ``gpu_steps`` (``paper``: 1600,
twice the CPU's 800: at 1600 steps ``mrssm-newelbo`` was 0.52x ``control`` against 0.58x on
the 24-minute study, BENCHMARKS.md "Training twice as long"); the data are the same, since
simulation and conversion run on the CPU. A work folder keeps the steps it was started with.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from forestdata.errors import InputError, UnknownNameError
from forestdata.loader import written_before_causal_inputs
from forestdata.models.zoo import ZOO
from forestdata.results import write_results
from forestdata.roles import TEST_USE, TRAINING_SITES_SEED, role_of


@dataclass(frozen=True)
class Study:
    """One experiment: what is simulated, what is evaluated, leave-one-trajectory-out."""

    name: str
    data: dict[str, tuple[int, float]]  # site -> (trajectories, minutes each)
    eval_site: str
    models: tuple[str, ...]
    conditions: tuple[str, ...]
    horizons: tuple[str, ...]
    folds: int | None = None  # the first N trajectories of eval_site held out; None: all
    seed: int = 0  # simulation seed of eval_site (forestdata/roles.py: its data role)
    train_seed: int = TRAINING_SITES_SEED  # simulation seed of the other sites (training only)

    @property
    def minutes(self) -> float:
        return sum(n * m for n, m in self.data.values())

    def seed_of(self, site: str) -> int:
        """The simulation seed of ``site``: ``seed`` for the evaluated site, ``train_seed``
        for a site the folds only train on."""
        return self.seed if site == self.eval_site else self.train_seed

    @property
    def role(self) -> str:
        """The data role of what the study is scored on (``roles.role_of`` of ``seed``)."""
        return role_of(self.seed)


@dataclass(frozen=True)
class Scale:
    simulation: Study
    forest: Study
    preset: str = "study"
    steps: int | None = 800  # training steps per learned model and fold (None: the preset's)
    stride: int = 5  # evaluated start frames: every k-th
    lidar_column_step: int = 2  # HDL-32E columns cast (2: half the azimuth resolution)
    gpu_steps: int | None = None  # training steps where a CUDA device trains (None: steps)
    seeds: int = 1  # training seeds per fold of each seeded model (models/folds.py)
    # training seeds of FAITHFUL_MODEL under the `faithful` preset, and under the preset without
    # each of the ADDITIONS, beside the forest study (issue 24 item 4; 0: not run at this scale)
    faithful_seeds: int = 0

    def on(self, cuda: bool) -> Scale:
        """This scale as run on a machine with (``cuda``) or without a CUDA device."""
        return replace(self, steps=self.gpu_steps) if cuda and self.gpu_steps else self


#: ``ridge`` and ``gbm`` (regressions on the same inputs) and the oracle ``gbm-truth`` (also fed
#: the true terrain ahead): what the data allow at transitions, beside the MRSSM
SIM_MODELS = ("control", "mrssm-newelbo", "mrssm-newelbo-proprio", "ridge", "gbm", "gbm-truth")
SIM_CONDITIONS = ("all", "proprioception")
#: every zoo entry but the simulation study's proprioception-trained reference and the
#: compute-matched concatenation (the evidence scale's)
FOREST_MODELS = tuple(n for n in ZOO if n not in ("mrssm-newelbo-proprio", "rssm-concat-matched"))
FOREST_CONDITIONS = ("all", "vision", "proprioception", "lidar", "no-camera")


#: The evidence scale's forest models (issue 24): the paper's comparisons and their references
# the forest study's comparisons (issue 24 item 3); the model trained on proprioception alone
# is the simulation study's anticipation baseline, not a forest comparison
EVIDENCE_MODELS = ("control", "constant-velocity", "ridge", "rssm-concat",
                   "rssm-concat-matched", "mrssm-mvae", "mrssm-newelbo")  # fmt: skip
EVIDENCE_CONDITIONS = ("all", "vision", "proprioception", "lidar")
#: What ``run_reproduce`` can run (``--study``).
STUDIES = ("simulation", "forest", "faithful", "additions")
#: The model the ``faithful`` preset trains beside the forest study (``run_faithful``).
FAITHFUL_MODEL = "mrssm-newelbo"


def simulation_study(
    data: dict[str, tuple[int, float]], folds: int | None = None, seed: int = 0
) -> Study:
    """The terrain-transitions study on ``data`` (site -> trajectories, minutes), the
    evaluated site simulated at ``seed``."""
    return Study("simulation", data, "terrain-transitions", SIM_MODELS, SIM_CONDITIONS, ("1s",),
                 folds, seed)  # fmt: skip


def _studies(scale: str, sim: dict, forest: dict) -> tuple:
    """The two studies of a test-data ``scale``: every trajectory a fold, the test seeds of
    ``roles.TEST_USE``."""
    return (
        simulation_study(sim, None, TEST_USE[(scale, "simulation")]),
        Study("forest", forest, "maple-grove", FOREST_MODELS, FOREST_CONDITIONS, ("1s", "3s"),
              None, TEST_USE[(scale, "forest")]),
    )  # fmt: skip


SCALES: dict[str, Scale] = {
    # the sizes: 8 x 7.5 min of maple-grove (60 min), two other forest sites for
    # training, 6 x 4 min of terrain-transitions
    "paper": Scale(
        *_studies(
            "paper",
            {"terrain-transitions": (6, 4.0)},
            {"maple-grove": (8, 7.5), "hemlock-ridge": (2, 5.0), "spruce-bog": (2, 5.0)},
        ),
        gpu_steps=1600,
    ),
    # the verdicts with intervals in about 75 min on 2 cores (the estimate: the module
    # docstring): 4 folds of 4 x 2 min on test seeds, 2 training seeds, 400 steps
    "evidence": Scale(
        simulation_study(
            {"terrain-transitions": (4, 2.0)}, 4, TEST_USE[("evidence", "simulation")]
        ),
        Study(
            "forest",
            {"maple-grove": (4, 2.0)},
            "maple-grove",
            EVIDENCE_MODELS,
            EVIDENCE_CONDITIONS,
            ("1s", "3s"),
            4,
            TEST_USE[("evidence", "forest")],
        ),
        steps=400,
        seeds=2,
        faithful_seeds=1,
    ),  # fmt: skip
    # about an hour on 2 cores: 4 x 1.5 min of terrain-transitions (4 folds), 6 x 1.5 min of
    # maple-grove (2 folds, without the oracle and rssm-concat), 400 steps
    "session": Scale(
        simulation_study({"terrain-transitions": (4, 1.5)}, 4),
        Study(
            "forest",
            {"maple-grove": (6, 1.5)},
            "maple-grove",
            tuple(m for m in FOREST_MODELS if m not in ("gbm-truth", "rssm-concat")),
            FOREST_CONDITIONS,
            ("1s", "3s"),
            2,
        ),
        steps=400,
    ),  # fmt: skip
    # the test suite's: seconds of data, the tiny preset
    "small": Scale(
        simulation_study({"terrain-transitions": (2, 0.5)}),
        Study(
            "forest",
            {"maple-grove": (2, 0.4)},
            "maple-grove",
            ("control", "ridge", "mrssm-newelbo"),
            ("all", "vision"),
            ("1s",),
        ),
        preset="tiny",
        steps=60,
        stride=10,
        lidar_column_step=8,
    ),  # fmt: skip
}


def _stage(name: str) -> float:
    print(f"\n== {name}", flush=True)
    return time.perf_counter()


@dataclass
class Timings:
    """Wall seconds per stage, kept across resumed runs in ``OUT/timings.json``."""

    path: Path
    seconds: dict[str, float] = field(default_factory=dict)

    @classmethod
    def load(cls, path: Path) -> Timings:
        return cls(path, json.loads(path.read_text()) if path.is_file() else {})

    def add(self, stage: str, seconds: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds
        self.path.write_text(json.dumps(self.seconds, indent=1))


def simulate_study(
    work: Path, study: Study, scale: Scale, jobs: int, progress: bool
) -> tuple[Path, bool]:
    """Bags of every site of ``study`` in ``work/bags`` (hard links to ``work/sim/<site>``,
    one ``sites.yaml``); a site simulated before is kept. Returns the folder and whether its
    bags changed: a link added, replaced (the site was simulated again) or removed."""
    from forestdata.simulator import simulate_site
    from forestdata.simulator.lidar import LidarSettings
    from forestdata.simulator.simulate import SimSettings

    bags = work / "bags"
    index: dict[str, Any] = {}
    wanted: dict[str, Path] = {}  # bag name in work/bags -> its source in work/sim/<site>
    for site, (n, minutes) in study.data.items():
        done = work / "sim" / site
        if not (done / "sites.yaml").is_file():
            tmp = done.with_name(site + ".partial")
            shutil.rmtree(tmp, ignore_errors=True)
            settings = SimSettings(lidar=LidarSettings(column_step=scale.lidar_column_step))
            t = time.perf_counter()
            simulate_site(tmp, site, n=n, minutes=minutes, seed=study.seed_of(site),
                          settings=settings, jobs=jobs, progress=progress)  # fmt: skip
            tmp.rename(done)
            print(f"   {site}: {n} x {minutes} min in {time.perf_counter() - t:.0f} s")
        else:
            print(f"   {site}: simulated before, kept ({done})")
        index.update(yaml.safe_load((done / "sites.yaml").read_text()) or {})
        wanted.update({p.name: p for p in done.iterdir() if p.name != "sites.yaml"})
    bags.mkdir(parents=True, exist_ok=True)
    changed = False
    for path in bags.iterdir():  # bags of a site simulated since with fewer trajectories
        if path.name != "sites.yaml" and path.name not in wanted:
            _remove(path)
            changed = True
    for name, src in wanted.items():
        changed |= _link_tree(src, bags / name)
    (bags / "sites.yaml").write_text(yaml.safe_dump(index, sort_keys=True))
    return bags, changed


def _same_file(a: Path, b: Path) -> bool:
    """``b`` is a hard link to ``a``, or a copy of it (same size and modification time)."""
    sa, sb = a.stat(), b.stat()
    return os.path.samefile(a, b) or (sa.st_size, sa.st_mtime) == (sb.st_size, sb.st_mtime)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def _link_tree(src: Path, dst: Path) -> bool:
    """Hard-link a bag file (ROS 1) or a bag folder's files (ROS 2) to ``dst``, replacing what
    ``dst`` holds where it is not that file. Returns whether anything was linked."""
    if src.is_dir():
        if dst.exists() and not dst.is_dir():
            dst.unlink()
        dst.mkdir(exist_ok=True)
        names = {p.name for p in src.iterdir()}
        stale = [p for p in dst.iterdir() if p.name not in names]
        for p in stale:
            _remove(p)
        linked = [_link_tree(p, dst / p.name) for p in src.iterdir()]
        return bool(stale) or any(linked)
    if dst.exists() or dst.is_symlink():
        if dst.is_file() and _same_file(src, dst):
            return False
        _remove(dst)
    try:
        os.link(src, dst)
    except OSError:  # another file system
        shutil.copy2(src, dst)
    return True


def run_study(
    out: Path, study: Study, scale: Scale, jobs: int, timings: Timings, progress: bool
) -> dict[str, Any]:
    """Simulate, convert and evaluate one study under ``out/<study.name>``; the collected
    results (``models.report.collect``)."""
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options
    from forestdata.models.report import collect

    work = out / study.name
    dataset, results = work / "dataset", work / "eval"
    t = _stage(f"{study.name}: simulate {study.data} -> {work / 'bags'}")
    bags, changed = simulate_study(work, study, scale, jobs, progress)
    timings.add(f"{study.name}.simulate", time.perf_counter() - t)
    old_inputs = written_before_causal_inputs(dataset)
    if changed or old_inputs:  # what was converted and trained before is out of date
        why = "the bags changed since" if changed else "the smoothed labels were the inputs of"
        for stale in (dataset, results):
            if stale.exists():
                print(f"   {why} {stale}: removed")
                shutil.rmtree(stale)

    t = _stage(f"{study.name}: convert {bags} -> {dataset}")
    if (dataset / "meta" / "info.json").is_file():
        print(f"   {dataset} exists: kept")
    else:
        convert(bags, dataset, profile="simulator", jobs=jobs, resume=True,
                options=Options(progress=progress))  # fmt: skip
        timings.add(f"{study.name}.convert", time.perf_counter() - t)

    _leave_one_out(dataset, results, study, study.models, scale.seeds, scale, jobs, timings,
                   study.name, progress)  # fmt: skip
    return collect(results)


def run_faithful(
    out: Path, scale: Scale, jobs: int, timings: Timings, progress: bool
) -> dict[str, Any]:
    """``FAITHFUL_MODEL`` under the scale's preset with the paper's 64 x 64 images and ELBO
    terms (``FAITHFUL_CHANGES``: ``study`` becomes the ``faithful`` preset, docs/presets.md) on
    the forest study's dataset and folds, with the first ``scale.faithful_seeds`` of its
    training seeds, into ``out/forest/faithful``: beside the forest study's, what the
    project's additions buy (issue 24 item 4). The collected results."""
    from forestdata.models.config import FAITHFUL_CHANGES
    from forestdata.models.report import collect

    results = out / scale.forest.name / "faithful"
    _beside_the_forest_study(out, results, scale, FAITHFUL_CHANGES, jobs, timings, "faithful",
                             progress)  # fmt: skip
    return collect(results)


def run_additions(
    out: Path,
    scale: Scale,
    jobs: int,
    timings: Timings,
    progress: bool,
    names: tuple[str, ...] | None = None,
) -> dict[str, dict[str, Any]]:
    """``FAITHFUL_MODEL`` under the scale's preset without each of the project's ``ADDITIONS``
    alone (``names``: default all), on the forest study's dataset and folds with its first
    ``scale.faithful_seeds`` training seeds, into ``out/forest/additions/<name>``: beside the
    forest study's, what each addition buys (issue 24 item 4). The collected results by
    name."""
    from forestdata.models.config import ADDITIONS
    from forestdata.models.report import collect

    found = {}
    for name in ADDITIONS if names is None else names:
        results = out / scale.forest.name / "additions" / name
        _beside_the_forest_study(out, results, scale, ADDITIONS[name], jobs, timings,
                                 f"additions.{name}", progress)  # fmt: skip
        found[name] = collect(results)
    return found


def _beside_the_forest_study(
    out: Path,
    results: Path,
    scale: Scale,
    changes: dict[str, Any],
    jobs: int,
    timings: Timings,
    stage: str,
    progress: bool,
) -> None:
    """``FAITHFUL_MODEL`` under the scale's preset and the model settings ``changes`` on the
    forest study's dataset and folds, ``scale.faithful_seeds`` training seeds, into
    ``results`` (resumable)."""
    study = scale.forest
    dataset = out / study.name / "dataset"
    if not (dataset / "meta" / "info.json").is_file():
        raise InputError(f"{dataset}: no forest dataset; the {stage.split('.')[0]} run needs "
                         "the forest study first (--study forest)")  # fmt: skip
    overrides = {f"model.{k}": v for k, v in changes.items()}
    _leave_one_out(dataset, results, study, (FAITHFUL_MODEL,), scale.faithful_seeds, scale,
                   jobs, timings, stage, progress, overrides=overrides)  # fmt: skip


def _leave_one_out(
    dataset: Path,
    results: Path,
    study: Study,
    models: tuple[str, ...],
    seeds: int,
    scale: Scale,
    jobs: int,
    timings: Timings,
    stage: str,
    progress: bool,
    overrides: dict[str, Any] | None = None,
) -> None:
    """The folds of ``study`` not finished in ``results`` for ``models`` trained under the
    scale's preset and ``overrides`` with ``seeds`` training seeds (finished models and folds
    kept)."""
    from forestdata.loader import load_episodes
    from forestdata.models.config import CONDITIONS
    from forestdata.models.folds import fold_keys, fold_trajectories, run_folds
    from forestdata.models.metrics import HORIZONS

    _, trajs = fold_trajectories(load_episodes(dataset), study.eval_site)
    n_folds = len(trajs) if study.folds is None else min(study.folds, len(trajs))
    keys = fold_keys(models, seeds)
    todo = [k for k in range(n_folds) if not _fold_done(results / "folds", k, keys)]
    t = _stage(
        f"{stage}: leave-one-trajectory-out over {study.eval_site} ({study.role} data, "
        f"seed {study.seed}), folds 0-{n_folds - 1} of {len(trajs)} ({len(todo)} to run), "
        f"preset {scale.preset}{' + ' + str(overrides) if overrides else ''}, {seeds} "
        f"training seed(s): {', '.join(models)}"
    )
    if todo:
        run_folds(
            list(models), dataset, results, todo, jobs=jobs, site=study.eval_site,
            preset=scale.preset, steps=scale.steps, stride=scale.stride, progress=progress,
            seeds=seeds, overrides=overrides,
            conditions={c: CONDITIONS[c] for c in study.conditions},
            horizons={h: HORIZONS[h] for h in study.horizons},
        )  # fmt: skip
        timings.add(f"{stage}.evaluate", time.perf_counter() - t)


def _fold_done(folds: Path, k: int, keys: list[str]) -> bool:
    """Fold ``k`` has a results file with every one of ``keys`` (``folds.fold_keys``: the
    models and their training seeds; a study that gained one runs its folds again:
    ``run_fold`` keeps the trained models and the results it has)."""
    files = list(folds.glob(f"{k}-*.json"))
    return bool(files) and set(keys) <= set(json.loads(files[0].read_text())["models"])


def _check_seeds(out: Path, before: dict[str, Any], sc: Scale) -> None:
    """A work folder holds the data of the seeds it was started with (a scale whose seeds
    changed since, such as ``paper`` moved to test seeds, needs another folder). A plan
    without a study's record says nothing about its seeds."""
    for study in (sc.simulation, sc.forest):
        old = before.get(study.name)
        if old is None:
            continue
        was = (old.get("seed", 0), old.get("train_seed", TRAINING_SITES_SEED))
        if was != (study.seed, study.train_seed):
            raise InputError(
                f"{out} holds {study.name} data simulated at seed {was[0]} ({role_of(was[0])} "
                f"data), and this scale's is seed {study.seed} ({study.role} data): use "
                "another folder"
            )


def run_reproduce(
    out: str | Path,
    scale: str = "paper",
    jobs: int = 2,
    results_path: str | Path = Path("docs/results.md"),
    studies: tuple[str, ...] = STUDIES,
    progress: bool = True,
    steps: int | None = None,
    cuda: bool | None = None,
) -> Path:
    """Run the studies of ``scale`` into ``out`` (resumable) and write ``results_path`` with its
    figures in ``<results_path's folder>/figures/results``. ``steps``: the training steps per
    learned model and fold (None: the scale's, ``gpu_steps`` where ``cuda``); ``cuda``: whether
    a CUDA device trains (None: ``torch.cuda.is_available()``). A folder is resumed only with
    the scale and the steps it was started with."""
    if scale not in SCALES:
        raise UnknownNameError(f"unknown scale {scale!r}; scales: {sorted(SCALES)}")
    unknown = set(studies) - set(STUDIES)
    if unknown:
        raise UnknownNameError(f"unknown study {sorted(unknown)}; studies: {', '.join(STUDIES)}")
    if cuda is None:
        import torch

        cuda = torch.cuda.is_available()
    sc = SCALES[scale].on(cuda)
    if steps is not None:
        sc = replace(sc, steps=steps)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "scale.json"
    if plan.is_file():
        before = json.loads(plan.read_text())
        if before["scale"] != scale:
            raise InputError(
                f"{out} holds a run of scale {before['scale']!r}, not {scale!r}: use another folder"
            )
        _check_seeds(out, before, sc)
        if before.get("steps") != sc.steps:
            raise InputError(
                f"{out} holds a run trained {before.get('steps')} steps a model, not {sc.steps}"
                f"{' (a CUDA device trains here)' if cuda and steps is None else ''}: pass "
                f"--steps {before.get('steps')} to resume it, or use another folder"
            )
    plan.write_text(json.dumps({"scale": scale, **asdict(sc)}, indent=1))
    timings = Timings.load(out / "timings.json")
    found = {}
    for study in (sc.simulation, sc.forest):
        if study.name in studies:
            found[study.name] = run_study(out, study, sc, jobs, timings, progress)
    for name, run in (("faithful", run_faithful), ("additions", run_additions)):
        if name not in studies:
            continue
        if sc.faithful_seeds:
            found[name] = run(out, sc, jobs, timings, progress)
        else:
            print(f"\n== {name}: the {scale} scale runs none (faithful_seeds 0)")
    path = write_results(out, scale, sc, found, timings.seconds, Path(results_path))
    print(f"\nresults: {path}")
    return path
