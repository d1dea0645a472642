"""Evidence a reviewer accepts (issue 24): data roles declared in code, the reproduction's
verdicts on test seeds only, and training seeds as their own fold tasks and folders."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from forestdata.models.config import CONDITIONS
from forestdata.models.folds import fold_keys, fold_model_folder, fold_training_tasks, run_folds
from forestdata.models.report import collect
from forestdata.models.synthetic import write_traction_dataset
from typer.testing import CliRunner

from forestdata.cli import app
from forestdata.errors import InputError
from forestdata.loader import load_episodes
from forestdata.reproduce import SCALES, run_reproduce
from forestdata.results import (
    additions_section,
    faithful_section,
    forest_section,
    summary_lines,
    write_results,
)
from forestdata.roles import DEVELOPMENT_SEEDS, SPENT, TEST_SEEDS, TEST_USE, role_of
from forestdata.verdicts import faithful_rows, forest_rows

torch.set_num_threads(1)
FAST = {"train.batch_size": 4, "train.seq_len": 8, "train.log_every": 1, "train.threads": 1}
ALL = {"all": CONDITIONS["all"]}


def test_test_seeds_never_overlap_the_development_seeds():
    assert not set(TEST_SEEDS) & set(DEVELOPMENT_SEEDS)
    used = list(TEST_USE.values()) + list(SPENT)
    assert len(used) == len(set(used)), "a test seed is spent by one study only"
    assert set(used) <= set(TEST_SEEDS)
    with pytest.raises(InputError, match="no data role"):
        role_of(TEST_SEEDS[-1] + 1)


def test_every_seed_a_scale_simulates_has_a_role_and_verdicts_use_test_data():
    for name, scale in SCALES.items():
        for study in (scale.simulation, scale.forest):
            for site in study.data:
                role_of(study.seed_of(site))  # raises for an undeclared seed
            for site in set(study.data) - {study.eval_site}:  # training only: development
                assert role_of(study.seed_of(site)) == "development", (name, site)
            if (name, study.name) in TEST_USE:
                assert study.seed == TEST_USE[(name, study.name)]
                assert study.role == "test" and study.seed not in DEVELOPMENT_SEEDS
            else:
                assert study.role == "development", (name, study.name)
    # the reproduction's verdict scales evaluate on test data; every declared use is a scale's
    assert {scale for scale, _ in TEST_USE} == {"paper", "evidence"}


def test_a_work_folder_of_other_seeds_is_refused(tmp_path):
    """A folder whose data were simulated at the development seed (the paper scale before it
    moved to test seeds) is not resumed with the test seeds."""
    old = {"scale": "paper", "steps": 800, "simulation": {"seed": 0}, "forest": {"seed": 0}}
    (tmp_path / "scale.json").write_text(json.dumps(old))
    with pytest.raises(InputError, match=r"seed 0 \(development data\).*seed 1003 \(test data\)"):
        run_reproduce(tmp_path, "paper", results_path=tmp_path / "r.md", studies=(),
                      progress=False, cuda=False)  # fmt: skip


def test_the_evidence_scale():
    sc = SCALES["evidence"]
    assert sc.seeds == 2 and sc.steps == 400 and sc.preset == "study"
    assert sc.forest.data == {"maple-grove": (4, 2.0)} and sc.forest.folds == 4
    assert sc.forest.conditions == ("all", "vision", "proprioception", "lidar")
    assert {"rssm-concat", "mrssm-mvae", "mrssm-newelbo", "ridge"} <= set(sc.forest.models)
    assert "mrssm-newelbo-proprio" in sc.simulation.models  # the anticipation baseline
    assert sc.simulation.folds == 4 and "gbm-truth" in sc.simulation.models


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("seeds") / "data"
    return write_traction_dataset(root, episodes=3, frames=120, image_size=16, heightmap_cells=8)


def test_seeds_are_their_own_tasks_folders_and_results(toy_root, tmp_path):
    """``seeds=2``: the MRSSM trains twice per fold (``train.seed`` 0 and 1, folders
    ``mrssm-newelbo`` and ``mrssm-newelbo.seed1``), each a task of the scheduler; ``ridge``
    (no seed drawn) and ``control`` once; a rerun with one seed keeps the first seed's work."""
    models = ["control", "ridge", "mrssm-newelbo"]
    kw = dict(horizons={"1s": 10}, conditions=ALL, stride=20)
    ds = load_episodes(toy_root)
    tasks = fold_training_tasks(models, ds, tmp_path, [0], seeds=2, **kw)
    assert [key for _, _, key in tasks] == ["mrssm-newelbo", "mrssm-newelbo.seed1", "ridge"]
    assert fold_keys(models, 2) == ["control", "ridge", "mrssm-newelbo", "mrssm-newelbo.seed1"]
    (path,) = run_folds(models, toy_root, tmp_path, [0], preset="tiny", steps=2, progress=False,
                        overrides={**FAST, "train.seed": 5}, seeds=2, **kw)  # fmt: skip
    record = json.loads(path.read_text())
    assert set(record["models"]) == set(fold_keys(models, 2))
    held = record["trajectory"]
    seeds = []
    for key in ("mrssm-newelbo", "mrssm-newelbo.seed1"):
        cfg = json.loads((fold_model_folder(tmp_path, 0, held, key) / "config.json").read_text())
        seeds.append(cfg["train"]["seed"])
    assert seeds == [5, 6]  # train.seed = S + k
    errors = [record["models"][k]["all"]["1s"]["pose_error"] for k in fold_keys(models[2:], 2)]
    assert errors[0] != errors[1]
    assert not (path.parent / f"0-{held}" / "ridge.seed1").exists()
    stamp = path.stat().st_mtime_ns
    assert fold_training_tasks(models, ds, tmp_path, [0], seeds=2, **kw) == []
    (again,) = run_folds(models, toy_root, tmp_path, [0], preset="tiny", steps=2, progress=False,
                         overrides={**FAST, "train.seed": 5}, **kw)  # fmt: skip
    kept = json.loads(again.read_text())["models"]
    assert set(kept) == set(models) and again.stat().st_mtime_ns > stamp
    assert kept["mrssm-newelbo"] == record["models"]["mrssm-newelbo"]


def _fold_file(folds: Path, k: int, models: dict[str, list[float]], windows: list[int]) -> None:
    record = {"site": "toy-site", "fold": k, "trajectory": f"toy-{k}", "stride": 1,
              "conditions": ["all"], "horizons": ["3s"], "models": {}}  # fmt: skip
    for key, errors in models.items():
        record["models"][key] = {"all": {"3s": {"pose_error": errors, "skipped_starts": 1,
                                                "terrain_window": windows}}}  # fmt: skip
    folds.mkdir(parents=True, exist_ok=True)
    (folds / f"{k}-toy-{k}.json").write_text(json.dumps(record))


@pytest.fixture
def constructed(tmp_path):
    """Four folds with known errors: ``control`` c_f on every start; ``model`` (two seeds,
    ``model`` and ``model.seed1``) 0.5 c_f and 0.7 c_f, except 2 c_f on the starts ahead of
    a terrain change in fold 3; starts 0-1 ahead, 2 behind, 3-4 steady."""
    windows = [0, 0, 1, 2, 2]
    for k, c in enumerate([0.1, 0.2, 0.15, 0.25]):
        ahead = 2.0 if k == 3 else 0.5
        _fold_file(tmp_path / "folds", k, {
            "control": [c] * 5,
            "model": [ahead * c] * 2 + [0.5 * c] * 3,
            "model.seed1": [ahead * c if k == 3 else 0.7 * c] * 2 + [0.7 * c] * 3,
        }, windows)  # fmt: skip
    return tmp_path


def test_collect_averages_seeds_and_gives_intervals_worst_folds_and_comparisons(constructed):
    res = collect(constructed, compare=["model:control", "model/all:model"])
    m = res["models"]["model"]["all"]["3s"]
    assert m["seeds"] == 2 and m["per_fold"][0]["seed_medians"] == pytest.approx([0.05, 0.07])
    assert m["per_fold"][0]["median"] == pytest.approx(0.06)
    assert m["headline_median"] == pytest.approx(0.6 * 0.175)
    lo, hi = m["interval"]
    assert lo < m["headline_median"] < hi and m["pooled"]["n"] == 40
    assert m["pooled"]["skipped_starts"] == 4  # the first seed's, summed over folds
    assert m["worst_fold_ratio"] == pytest.approx(0.6) and m["worst_fold"] in (0, 1, 2, 3)
    ahead = m["splits"]["ahead"]
    assert ahead["worst_fold_ratio"] == pytest.approx(2.0) and ahead["worst_fold"] == 3
    assert m["splits"]["behind"]["pooled"]["n"] == 8 and m["splits"]["steady"]["pooled"]["n"] == 16
    first, same = res["comparisons"]
    assert first["a"] == "model/all" and first["b"] == "control/all" and first["horizon"] == "3s"
    assert first["value"] == pytest.approx(-0.4 * 0.175) and first["verdict"] == "better"
    assert same["value"] == 0 and same["verdict"] == "tie"
    md = (constructed / "results.md").read_text()
    assert "0.60x (fold" in md and "| model/all | control/all | 3s |" in md
    assert "by terrain window" in md and (constructed / "violin_3s_ahead.png").is_file()
    with pytest.raises(InputError, match="no results for ridge/all"):
        collect(constructed, compare=["model:ridge"])


def test_the_verdicts_and_the_summary_from_constructed_results(constructed, tmp_path):
    """The forest verdicts of results.md and the README summary from known numbers: a model
    0.6x ``control`` on every fold is ``worse`` than the 0.45x target."""
    res = collect(constructed)
    res["models"]["mrssm-newelbo"] = res["models"].pop("model")
    rows = forest_rows(res, "3s")
    assert rows[0].ratio and rows[0].estimate.value == pytest.approx(0.6)
    assert rows[0].verdict == "worse"  # 0.6x on every fold: the interval above 0.45
    text = "\n".join(forest_section(res))
    assert "| all: `mrssm-newelbo` <= 0.45x `control` | 0.60x [0.60, 0.60] | **worse** |" in text
    # every fold 0.6x under every condition (the 2.0x of fold 3 is a terrain window, not one)
    worst = "| every learned entry <= 1.0x `control` on every fold, every condition | worst 0.60x"
    assert worst in text
    sc = SCALES["evidence"]
    summary = summary_lines("evidence", sc, {"forest": res}, tmp_path / "results.md")
    assert len(summary) <= 30 and "test data (seed 1006)" in "\n".join(summary)
    assert any("| mrssm-newelbo | 0.105 [" in line for line in summary)


def test_the_faithful_preset_beside_the_study_on_the_same_seeds(constructed, tmp_path):
    """Item 4 from known numbers: the study preset's model 0.5 c_f (seed 0) and 0.7 c_f (seed
    1), the faithful preset's 0.8 c_f with one seed: paired with the study's seed 0 only, the
    difference is -0.3 x mean c_f (not the two seeds' -0.2 x), **better**, in the section and
    the README summary."""
    study = collect(constructed)
    study["models"]["mrssm-newelbo"] = study["models"].pop("model")
    for k, c in enumerate([0.1, 0.2, 0.15, 0.25]):
        _fold_file(tmp_path / "faithful" / "folds", k, {"mrssm-newelbo": [0.8 * c] * 5}, [2] * 5)
    faithful = collect(tmp_path / "faithful")
    ((cond, ours, theirs, diff),) = faithful_rows(study, faithful, "3s")
    assert cond == "all" and ours.value == pytest.approx(0.5 * 0.175)
    assert theirs.value == pytest.approx(0.8 * 0.175)
    assert diff.value == pytest.approx(-0.3 * 0.175) and diff.verdict == "better"
    assert faithful_rows(study, faithful, "1s") == []  # no 1 s results
    text = "\n".join(faithful_section(study, faithful, 1))
    assert "| all | 0.088 [0.050, 0.125] (0.50x) | 0.140 [0.080, 0.200] (0.80x) | -52.5 [" in text
    sc = SCALES["evidence"]
    found = {"forest": study, "faithful": faithful}
    summary = "\n".join(summary_lines("evidence", sc, found, tmp_path / "results.md"))
    assert "0.140 m against the `study` preset's 0.088 m" in summary and "better" in summary


def test_each_addition_alone_beside_the_study_on_the_same_seeds(constructed, tmp_path):
    """Item 4, one addition at a time, from known numbers: the study preset's model 0.5 c_f
    (seed 0); without the open-loop term 0.6 c_f (the addition lowers the error: better),
    without the loss weights 0.4 c_f (worse): each paired with the study's seed 0, one row per
    addition with the settings that take it out."""
    study = collect(constructed)
    study["models"]["mrssm-newelbo"] = study["models"].pop("model")
    additions = {}
    for name, factor in (("open-loop-term", 0.6), ("loss-weights", 0.4)):
        for k, c in enumerate([0.1, 0.2, 0.15, 0.25]):
            folds = tmp_path / name / "folds"
            _fold_file(folds, k, {"mrssm-newelbo": [factor * c] * 5}, [2] * 5)
        additions[name] = collect(tmp_path / name)
    text = "\n".join(additions_section(study, additions, 1))
    assert "| addition (taken out with) | seeds | all |" in text and "Horizon 1s" not in text
    assert "| open-loop-term (`openloop_steps` 0) | 1 | -17.5 [" in text
    assert "| loss-weights (`loss_weights` all 1.0) | 1 | +17.5 [" in text
    rows = text.splitlines()
    assert "**better**" in rows[-2] and "**worse**" in rows[-1]
    found = {"forest": study, "additions": additions}
    sc = SCALES["evidence"]
    written = write_results(tmp_path, "evidence", sc, found, {}, tmp_path / "r.md").read_text()
    assert "Each addition alone" in written and "| open-loop-term (" in written


def test_eval_collect_compare_through_the_cli(constructed, toy_root):
    runner = CliRunner()
    base = ["eval", "--model", "control", "--data", str(toy_root), "--out", str(constructed)]
    r = runner.invoke(app, [*base, "--collect", "--compare", "model:control"])
    assert r.exit_code == 0, r.output
    assert "## Comparisons (`--compare A:B`)" in r.output and "| better |" in r.output
    r = runner.invoke(app, [*base, "--collect", "--compare", "model-control"])
    assert r.exit_code != 0 and "expected A:B" in str(r.exception)
    # a pair naming a model neither trained here nor scored in the folder: refused before
    # any training (the folder's `model` is scored, so `model:control` would pass)
    stamps = [p.stat().st_mtime_ns for p in sorted((constructed / "folds").glob("*.json"))]
    r = runner.invoke(app, [*base, "--loo", "--compare", "control:ridge"])
    assert r.exit_code != 0 and "'ridge' is neither a --model" in r.output, r.output
    assert [p.stat().st_mtime_ns for p in sorted((constructed / "folds").glob("*.json"))] == stamps
