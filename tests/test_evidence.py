"""Evidence a reviewer accepts (issue 24): data roles declared in code, the reproduction's
verdicts on test seeds only, and training seeds as their own fold tasks and folders."""

from __future__ import annotations

import json

import pytest
import torch
from forestdata.models.config import CONDITIONS
from forestdata.models.folds import fold_keys, fold_model_folder, fold_training_tasks, run_folds
from forestdata.models.synthetic import write_traction_dataset

from forestdata.errors import InputError
from forestdata.loader import load_episodes
from forestdata.reproduce import SCALES, run_reproduce
from forestdata.roles import DEVELOPMENT_SEEDS, TEST_SEEDS, TEST_USE, role_of

torch.set_num_threads(1)
FAST = {"train.batch_size": 4, "train.seq_len": 8, "train.log_every": 1, "train.threads": 1}
ALL = {"all": CONDITIONS["all"]}


def test_test_seeds_never_overlap_the_development_seeds():
    assert not set(TEST_SEEDS) & set(DEVELOPMENT_SEEDS)
    used = list(TEST_USE.values())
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
    assert {"rssm-concat", "mrssm-mvae", "mrssm-newelbo-proprio", "ridge"} <= set(sc.forest.models)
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
