"""Publishing and loading by hub repo id, offline: the folder ``forestdata push`` uploads and its
card, and datasets and models read by id from a hub cache laid out as huggingface_hub lays it
out (``HF_HUB_OFFLINE=1``). The upload itself is huggingface_hub's and lerobot's."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import huggingface_hub
import numpy as np
import pytest
import torch
from forestdata.models import load_model
from forestdata.models.predictor import DynamicsModel, is_model_folder
from forestdata.models.report import summary_markdown
from forestdata.models.rssm_train import write_model_card
from forestdata.models.synthetic import write_traction_dataset
from huggingface_hub import DatasetCard, ModelCard
from synthetic import make_episode
from test_models_train import FAST  # the quick training settings
from typer.testing import CliRunner

from forestdata import hub
from forestdata.cli import app
from forestdata.dataset import DatasetWriter
from forestdata.loader import load_episodes
from forestdata.schema import EPISODE_META_FILE, Schema

torch.set_num_threads(1)
#: What a published model repository holds: no legacy ``model.pt`` / ``model_card.md``, no
#: training checkpoint.
MODEL_REPO_FILES = {
    "model.safetensors",
    "config.json",
    "normalization.json",
    "meta.json",
    "README.md",
    "curves.csv",
    "curves.png",
}


def put_in_hub_cache(cache: Path, repo_type: str, repo_id: str, folder: Path) -> Path:
    """Lay ``folder`` out in the hub cache ``cache`` as ``snapshot_download`` leaves a
    repository: ``<type>s--<owner>--<name>/blobs/<hash>``, ``snapshots/<commit>/<path>`` linking
    to the blobs, ``refs/main`` naming the commit. Returns the snapshot folder."""
    repo = cache / f"{repo_type}s--{repo_id.replace('/', '--')}"
    commit = hashlib.sha1(f"{repo_type}:{repo_id}".encode()).hexdigest()
    snap = repo / "snapshots" / commit
    for src in sorted(p for p in folder.rglob("*") if p.is_file()):
        data = src.read_bytes()
        blob = repo / "blobs" / hashlib.sha256(data).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(data)
        link = snap / src.relative_to(folder)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    return snap


@pytest.fixture()
def hub_cache(tmp_path, monkeypatch):
    """An empty hub cache, offline; lerobot's home empty too."""
    from lerobot.utils import constants as lerobot_constants

    cache = tmp_path / "hub-cache"
    cache.mkdir()
    for name, value in (("HF_HUB_CACHE", str(cache)), ("HF_HUB_OFFLINE", True)):
        monkeypatch.setattr(huggingface_hub.constants, name, value)  # read at import
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))  # for subprocesses
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(lerobot_constants, "HF_LEROBOT_HOME", tmp_path / "lerobot-home")
    return cache


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    """Two short episodes of every feature, written by the dataset writer."""
    schema = Schema()
    root = tmp_path_factory.mktemp("ds") / "forest"
    with DatasetWriter(root, schema, license="cc-by-4.0", description="Two test drives.") as w:
        w.add_episode(make_episode(schema, 12, seed=0, trajectory="a"))
        w.add_episode(make_episode(schema, 9, seed=1, trajectory="b", site="other"))
    return root


@pytest.fixture(scope="module")
def staged(dataset_root, tmp_path_factory) -> tuple[Path, dict]:
    stage = tmp_path_factory.mktemp("stage")
    return stage, hub.stage_dataset(dataset_root, "user/forest", stage)


def test_repo_ids():
    assert hub.is_repo_id("user/name") and hub.is_repo_id("an-org/data.v2_1")
    for s in ("name", "a/b/c", "/abs/path", "./rel", "user/", "~/x"):
        assert not hub.is_repo_id(s), s
    assert hub.is_local_id("local/forestdata") and not hub.is_local_id("user/name")


def test_staged_dataset_is_what_lerobot_uploads(dataset_root, staged):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    stage, kwargs = staged
    files = {p.relative_to(stage).as_posix() for p in stage.rglob("*") if p.is_file()}
    assert {"README.md", "meta/info.json", f"meta/{EPISODE_META_FILE}"} <= files
    assert any(f.startswith("data/") and f.endswith(".parquet") for f in files)
    assert files == {
        p.relative_to(dataset_root).as_posix() for p in dataset_root.rglob("*") if p.is_file()
    }
    meta = json.loads((stage / "meta" / EPISODE_META_FILE).read_text())
    assert meta["repo_id"] == "user/forest"
    # the dataset itself is left as it was (its files are hard links of the staged ones)
    original = json.loads((dataset_root / "meta" / EPISODE_META_FILE).read_text())
    assert original["repo_id"] == "local/forestdata"
    assert "local/forestdata" in (dataset_root / "README.md").read_text()
    # the card: the forestdata card for the new id, with the hub's YAML
    card = DatasetCard.load(stage / "README.md")
    assert card.data.license == "cc-by-4.0"
    assert {"LeRobot", "forestdata", "off-road"} <= set(card.data.tags)
    assert card.data.task_categories == ["robotics"]
    assert card.data.configs == [{"config_name": "default", "data_files": "data/*/*.parquet"}]
    assert "Two test drives." in card.text and "## Modality availability" in card.text
    assert 'LeRobotDataset("user/forest"' in card.text and "local/forestdata" not in card.text
    # the keywords are lerobot's push_to_hub's (its interim card gets the same licence, tags)
    import inspect

    assert kwargs == {"license": "cc-by-4.0", "tags": ["forestdata", "off-road", "dynamics"]}
    inspect.signature(LeRobotDataset.push_to_hub).bind(None, private=True, **kwargs)
    # lerobot reads the staged folder under the new id
    ds = LeRobotDataset("user/forest", root=stage)
    assert ds.repo_id == "user/forest" and ds.num_episodes == 2


def test_load_episodes_by_repo_id_from_the_hub_cache(dataset_root, staged, hub_cache):
    stage, _ = staged
    snap = put_in_hub_cache(hub_cache, "dataset", "user/forest", stage)
    (info,) = huggingface_hub.scan_cache_dir(hub_cache).repos  # the layout is the hub's
    assert (info.repo_id, info.repo_type) == ("user/forest", "dataset")
    ds = load_episodes("user/forest")
    assert ds.root == snap and ds.repo_id == "user/forest"
    local = load_episodes(dataset_root)
    assert ds.trajectories == local.trajectories == ["a", "b"]
    for e in range(2):
        for key, value in local.arrays(e).items():
            np.testing.assert_array_equal(ds.arrays(e)[key], value, err_msg=key)
    assert ds.lerobot.num_frames == 21
    from forestdata.info import summarize

    assert f"dataset      {snap}" in summarize("user/forest")  # `forestdata info user/forest`


def test_repo_id_from_lerobot_home_and_local_folders_first(
    dataset_root, hub_cache, tmp_path, monkeypatch
):
    import shutil

    home = hub.lerobot_home()
    shutil.copytree(dataset_root, home / "user" / "copy")
    assert load_episodes("user/copy").root == home / "user" / "copy"
    monkeypatch.chdir(tmp_path)  # a local folder of that name wins over the hub
    shutil.copytree(dataset_root, tmp_path / "user" / "copy")
    assert hub.resolve_dataset("user/copy") == Path("user/copy")


def test_unknown_repo_id_is_a_clear_error(hub_cache):
    with pytest.raises(FileNotFoundError, match="user/missing.*hub cache"):
        load_episodes("user/missing")
    with pytest.raises(FileNotFoundError, match="no-such/folder"):
        load_episodes("no-such/folder")
    with pytest.raises(FileNotFoundError, match="user/no-model"):
        load_model("user/no-model", "cpu")


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("toy") / "data"
    return write_traction_dataset(root, episodes=2, frames=60, image_size=32, heightmap_cells=16)


def _train_by_id(toy_root, hub_cache, out: Path) -> None:
    """``forestdata train --data user/toy``: the toy dataset published and read by id."""
    stage = hub_cache.parent / "toy-stage"
    stage.mkdir()
    hub.stage_dataset(toy_root, "user/toy", stage)
    put_in_hub_cache(hub_cache, "dataset", "user/toy", stage)
    sets = [x for k, v in FAST.items() for x in ("--set", f"{k}={v}")]
    args = ["train", "--model", "mrssm-newelbo", "--data", "user/toy", "--out", str(out)]
    r = CliRunner().invoke(app, [*args, "--preset", "tiny", "--steps", "2", "--quiet", *sets])
    assert r.exit_code == 0, r.output


def test_model_folder_card_and_hub_round_trip(toy_root, hub_cache, tmp_path, monkeypatch):
    out = tmp_path / "model"
    _train_by_id(toy_root, hub_cache, out)
    from safetensors.torch import load_file

    weights = load_file(out / "model.safetensors")
    assert not (out / "model.pt").exists() and not (out / "model_card.md").exists()
    assert weights  # the filtered and decoded state's parameters
    # the card: hub YAML naming the dataset it was trained on
    card = ModelCard.load(out / "README.md")
    assert card.data.library_name == "forestdata" and card.data.license == "apache-2.0"
    assert card.data.datasets == ["user/toy"] and card.data.pipeline_tag == "robotics"
    assert {"robotics", "rssm", "forestdata", "mrssm-newelbo"} <= set(card.data.tags)
    assert card.data.eval_results is None and "Dataset: `user/toy`" in card.text
    # evaluation results become the card's metrics (model-index), and survive a re-render
    stats = {"median": 0.12, "q1": 0.1, "q3": 0.2, "mean": 0.15, "rmse": 0.2, "n": 9}
    summary = {"all": {"1s": {**stats, "median": 0.05}, "3s": stats}, "vision": {"3s": stats}}
    write_model_card(out, results=summary_markdown("mrssm-newelbo", summary))
    write_model_card(out)
    data = ModelCard.load(out / "README.md").data
    got = {(e.metric_config, e.metric_type): e.metric_value for e in data.eval_results}
    assert got == {
        ("all", "translation_error_1s"): 0.05,
        ("all", "translation_error_3s"): 0.12,
        ("vision", "translation_error_3s"): 0.12,
    }
    assert data.metrics == ["translation_error_1s", "translation_error_3s"]
    assert {e.dataset_name for e in data.eval_results} == {"user/toy"}
    # what push_to_hub uploads (ModelHubMixin: save_pretrained into a folder, then upload it)
    local = load_model(out, "cpu")
    published = tmp_path / "published"
    local.save_pretrained(published)
    assert {p.name for p in published.iterdir()} == MODEL_REPO_FILES
    assert (published / "README.md").read_text() == (out / "README.md").read_text()
    # ... and read back by repo id from the hub cache, offline
    snap = put_in_hub_cache(hub_cache, "model", "user/mrssm", published)
    for loaded in (
        DynamicsModel.from_pretrained("user/mrssm", device="cpu"),
        load_model("user/mrssm", "cpu"),
        DynamicsModel.from_pretrained(out, device="cpu"),
    ):
        assert loaded.name == "mrssm-newelbo" and loaded.folder in (snap, out)
        ds = load_episodes(toy_root)
        window = ds.windows([1], length=20)[0]
        actions = torch.zeros(3, 5, 2)
        a = local.predict(local.filter(window), actions)["linear_velocity"]
        b = loaded.predict(loaded.filter(window), actions)["linear_velocity"]
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # eval by ids: the checkpoint from the hub cache is read, not written to
    r = CliRunner().invoke(
        app,
        [
            *("eval", "--model", "mrssm-newelbo", "--checkpoint", "user/mrssm"),
            *("--data", "user/toy", "--out", str(tmp_path / "ev"), "--horizon", "1s"),
            *("--stride", "10", "--condition", "all"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "| all | 1s |" in r.output
    assert (snap / "README.md").read_text() == (published / "README.md").read_text()
    # `forestdata push` recognises the model folder and pushes it through the mixin
    calls = []
    monkeypatch.setattr(
        DynamicsModel, "push_to_hub", lambda self, repo_id, **kw: calls.append((self, repo_id, kw))
    )
    r = CliRunner().invoke(app, ["push", str(out), "user/mrssm"])
    assert r.exit_code == 0, r.output
    ((pushed, repo_id, kw),) = calls
    assert repo_id == "user/mrssm" and kw == {"private": False} and pushed.folder == out


def test_push_command_wiring(dataset_root, tmp_path, monkeypatch):
    """``forestdata push``: which library call gets which folder (the upload is not run)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    calls = []

    def fake_dataset_push(self, **kwargs):
        files = {p.relative_to(self.root).as_posix() for p in self.root.rglob("*")}
        calls.append((self.repo_id, Path(self.root), files, kwargs))

    monkeypatch.setattr(LeRobotDataset, "push_to_hub", fake_dataset_push)
    cards = []
    monkeypatch.setattr(hub, "_publish_card", lambda *args: cards.append(args))
    r = CliRunner().invoke(app, ["push", str(dataset_root), "user/forest", "--private"])
    assert r.exit_code == 0, r.output
    assert "https://huggingface.co/datasets/user/forest" in r.output
    ((repo_id, stage, files, kwargs),) = calls
    assert repo_id == "user/forest" and kwargs["private"] is True
    assert kwargs["tag_version"] is False  # the tag goes on the commit of the card, after it
    assert f"meta/{EPISODE_META_FILE}" in files and kwargs["license"] == "cc-by-4.0"
    assert cards == [("user/forest", stage / "README.md", None)]
    assert not stage.exists()  # the staged copy is removed afterwards
    r = CliRunner().invoke(app, ["push", str(dataset_root), "not-a-repo-id"])
    assert r.exit_code != 0 and "owner/name" in str(r.exception)
    # a model folder is recognised (its own files, then ModelHubMixin.push_to_hub)
    model_dir = tmp_path / "m"
    model_dir.mkdir()
    r = CliRunner().invoke(app, ["push", str(model_dir), "user/m", "--model"])
    assert r.exit_code != 0 and "not a trained model folder" in str(r.exception)
    assert not is_model_folder(dataset_root)
