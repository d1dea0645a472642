"""``eval --loo --executor``: the leave-one-out study's trainings and folds as datatrove tasks
(the local executor with two workers, and the SLURM executor's scripts), against ``--jobs 1``."""

import json

import pytest
from forestdata.models.executor import run_folds_on
from forestdata.models.folds import fold_training_tasks
from forestdata.models.synthetic import write_traction_dataset

from forestdata.executors import SlurmSettings
from forestdata.loader import load_episodes

MODELS = ("control", "ridge")
PROTOCOL = ("--horizon", "1s", "--condition", "all", "--stride", "20", "--quiet")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy") / "data"
    return write_traction_dataset(root, episodes=3, frames=200, image_size=32, heightmap_cells=16)


def _loo(cli, toy, out, *more):
    models = [a for m in MODELS for a in ("--model", m)]
    return cli("eval", "--loo", *models, "--data", toy, "--out", out, *PROTOCOL, *more)


def test_local_executor_gives_the_results_of_one_process_and_skips_finished(
    toy, tmp_path, forestdata_cli
):
    code, _, err = _loo(forestdata_cli, toy, tmp_path / "dt", "--executor", "local", "--jobs", "2")
    assert code == 0, err
    code, _, err = _loo(forestdata_cli, toy, tmp_path / "serial")
    assert code == 0, err
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("dt", "serial"))
    assert a == b
    fitted = sorted((tmp_path / "dt" / "folds").glob("*/ridge/ridge.npz"))
    assert len(fitted) == 3
    stamps = [p.stat().st_mtime_ns for p in fitted]
    ds = load_episodes(toy)
    assert fold_training_tasks(list(MODELS), ds, tmp_path / "dt", [0, 1, 2]) == []  # all fitted
    code, _, err = _loo(forestdata_cli, toy, tmp_path / "dt", "--executor", "local", "--jobs", "2")
    assert code == 0, err
    assert [p.stat().st_mtime_ns for p in fitted] == stamps  # nothing fitted again


def test_slurm_executor_writes_the_training_then_fold_arrays(toy, tmp_path):
    slurm = SlurmSettings(partition="gpu", cpus_per_task=4, dry_run=True)
    out = tmp_path / "study"
    submit = run_folds_on("slurm", list(MODELS), toy, out, [0, 1, 2], slurm=slurm, stride=20)
    logs = out / "executor"
    trainings = (logs / "trainings" / "launch_script.slurm").read_text()
    folds = (logs / "folds" / "launch_script.slurm").read_text()
    assert "#SBATCH --array=0-2" in trainings and "#SBATCH --partition=gpu" in trainings
    assert "#SBATCH --array=0-2" in folds and "#SBATCH --cpus-per-task=4" in folds
    text = submit.read_text()
    assert text.index(str(logs / "trainings")) < text.index(str(logs / "folds"))
    assert "--dependency=afterany:$jid" in text
    assert not (out / "folds").exists()  # nothing ran
