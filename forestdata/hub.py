"""The Hugging Face hub: datasets by repo id, and publishing a dataset (``push_dataset``).

Loading by id: wherever a dataset root is read (``forestdata.load_episodes``, ``forestdata
train / eval --data``), a string that is not an existing local folder and looks like
``owner/name`` is resolved to a local copy (``resolve_dataset``): lerobot's own copy
``HF_LEROBOT_HOME/<owner>/<name>`` when it holds a finished dataset, else the hub cache through
``huggingface_hub.snapshot_download`` (which downloads what is missing, or, with
``HF_HUB_OFFLINE=1``, reads the cache only). Models: ``forestdata.models.load_model(id)`` and
``DynamicsModel.from_pretrained(id)`` (``forestdata.models.predictor``).

Publishing: ``push_dataset`` stages the dataset for the repo id (hard links; the repo id written
into ``meta/forestdata_episodes.json`` and the card) and uploads it with lerobot's own
``LeRobotDataset.push_to_hub``, which uploads the whole folder (``meta/forestdata_episodes.json``
included) and writes lerobot's card; the forestdata card (a superset of lerobot's) then replaces
that card, and the codebase version tag is set on the last commit. Models are published by
``forestdata.models.predictor.push_model`` (huggingface_hub's ``ModelHubMixin.push_to_hub``);
``forestdata push`` (``models/cli.py``) picks one or the other. This module imports nothing of
the models (no import cycle) and nothing heavy at import time (no torch, no huggingface_hub).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

from forestdata.errors import InputError, UserError
from forestdata.schema import EPISODE_META_FILE

#: ``owner/name``: what the hub accepts as a repository id (checked again by huggingface_hub).
_REPO_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*")
#: Tags of a published dataset besides lerobot's own ``LeRobot`` (as in cards/dataset_card.md).
DATASET_TAGS = ("forestdata", "off-road", "dynamics")
DEFAULT_LICENSE = "apache-2.0"


class PushError(UserError, RuntimeError):
    """The hub refused an upload, or could not be reached (no token, no right, no network)."""


def is_repo_id(name: str | os.PathLike) -> bool:
    """Whether ``name`` has the shape of a hub repository id, ``owner/name``."""
    return _REPO_ID.fullmatch(str(name)) is not None


def is_local_id(repo_id: str) -> bool:
    """A repo id that names no hub repository: lerobot's and forestdata's ``local/...``."""
    return not is_repo_id(repo_id) or repo_id.startswith("local/")


def snapshot(repo_id: str, repo_type: str, **kwargs: Any) -> Path:
    """The local folder of hub repository ``repo_id`` (``huggingface_hub.snapshot_download``:
    downloaded into the hub cache when missing; the cache only under ``HF_HUB_OFFLINE=1``);
    a ``FileNotFoundError`` naming the repo when it can be neither found nor downloaded."""
    from huggingface_hub import constants, snapshot_download

    try:
        return Path(snapshot_download(repo_id, repo_type=repo_type, **kwargs))
    except (OSError, ValueError) as e:  # hub, network and cache errors are OSErrors
        where = "offline: the hub cache only" if constants.HF_HUB_OFFLINE else "the hub"
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FileNotFoundError(
            f"{repo_id}: no local folder of that name, and the {repo_type} repository "
            f"'{repo_id}' could not be read from {where} ({constants.HF_HUB_CACHE}): {reason}"
        ) from e


def check_repo_id(repo_id: str) -> None:
    if not is_repo_id(repo_id) or is_local_id(repo_id):
        raise InputError(f"{repo_id!r} is not a hub repository id (owner/name)")


def lerobot_home() -> Path:
    """lerobot's dataset home (``HF_LEROBOT_HOME``), where ``LeRobotDataset(repo_id)`` keeps
    its datasets."""
    from lerobot.utils import constants

    return Path(constants.HF_LEROBOT_HOME)


def _is_dataset(folder: Path) -> bool:
    return (folder / "meta" / "info.json").is_file() and (
        folder / "meta" / EPISODE_META_FILE
    ).is_file()


def resolve_dataset(root: str | os.PathLike) -> Path:
    """The local folder of a dataset given as a folder or a hub repo id (see the module)."""
    path = Path(root)
    if path.exists() or not is_repo_id(root):
        return path
    repo_id = str(root)
    home = lerobot_home() / repo_id
    if _is_dataset(home):
        return home
    try:
        folder = snapshot(repo_id, "dataset")
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{e}; nor is it in lerobot's home ({home})") from e
    if not _is_dataset(folder):
        raise FileNotFoundError(
            f"{repo_id}: the hub copy {folder} is not a forestdata dataset (no meta/info.json "
            f"or meta/{EPISODE_META_FILE})"
        )
    return folder


# --- publishing datasets ------------------------------------------------------------------------


def stage_dataset(root: str | os.PathLike, repo_id: str, stage: str | os.PathLike) -> dict:
    """Lay out in the empty folder ``stage`` what ``push_dataset`` uploads as ``repo_id``, and
    return the keyword arguments of ``LeRobotDataset.push_to_hub`` that go with it (the
    licence and tags of the card).

    The files of ``root`` are hard-linked (copied across file systems), except
    ``meta/forestdata_episodes.json`` and the card ``README.md``, written with ``repo_id`` in
    place of the dataset's own (``local/...`` until it is published).
    """
    from huggingface_hub import DatasetCard

    from forestdata.dataset import read_episode_meta

    root, stage = Path(root), Path(stage)
    check_repo_id(repo_id)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    if not (root / "README.md").is_file():
        raise FileNotFoundError(f"{root}: no dataset card README.md (written by the writer)")
    meta = read_episode_meta(root)
    renamed = {
        Path("meta", EPISODE_META_FILE): json.dumps({**meta, "repo_id": repo_id}, indent=1),
        Path("README.md"): (root / "README.md").read_text().replace(meta["repo_id"], repo_id),
    }
    for src in sorted(root.rglob("*")):
        rel = src.relative_to(root)
        if src.is_dir() or rel.parts[0] == "images":
            continue  # images/: lerobot's writer scratch, never uploaded
        dst = stage / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if rel in renamed:
            dst.write_text(renamed[rel])
            continue
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
    card = DatasetCard.load(stage / "README.md").data
    tags = [t for t in card.tags or DATASET_TAGS if t != "LeRobot"]  # lerobot adds its own
    return {"license": card.license or DEFAULT_LICENSE, "tags": tags}


def push_dataset(
    root: str | os.PathLike, repo_id: str, private: bool = False, branch: str | None = None
) -> str:
    """Upload the dataset ``root`` to the hub dataset repository ``repo_id`` (staged by
    ``stage_dataset``) with lerobot's ``LeRobotDataset.push_to_hub``, then put the forestdata
    card in place of the one ``push_to_hub`` writes (``_publish_card``); returns its address."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    try:
        stage = Path(tempfile.mkdtemp(prefix=f".{root.name}.push-", dir=root.parent))
    except OSError:  # a read-only parent (e.g. the hub cache): copies in the temp folder
        stage = Path(tempfile.mkdtemp(prefix="forestdata-push-"))
    try:
        kwargs = stage_dataset(root, repo_id, stage)
        ds = LeRobotDataset(repo_id, root=stage)
        push = ds.push_to_hub
        hub_call(repo_id, push, branch=branch, private=private, tag_version=False, **kwargs)
        hub_call(repo_id, _publish_card, repo_id, stage / "README.md", branch)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return f"https://huggingface.co/datasets/{repo_id}"


def _publish_card(repo_id: str, card: Path, branch: str | None) -> None:
    """After ``push_to_hub(tag_version=False)``: the forestdata card (which holds the sections
    of lerobot's card too) over lerobot's, then the codebase-version tag that ``push_to_hub``
    sets and lerobot's readers look for, on that last commit."""
    from huggingface_hub import DatasetCard, HfApi
    from huggingface_hub.errors import RevisionNotFoundError
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION

    DatasetCard.load(card).push_to_hub(
        repo_id, repo_type="dataset", revision=branch, commit_message="forestdata dataset card"
    )
    api = HfApi()
    with contextlib.suppress(RevisionNotFoundError):
        api.delete_tag(repo_id, tag=CODEBASE_VERSION, repo_type="dataset")
    api.create_tag(repo_id, tag=CODEBASE_VERSION, revision=branch, repo_type="dataset")


def hub_call(repo_id: str, fn, *args, **kwargs):
    """``fn(...)``, a hub or network failure (huggingface_hub's errors, requests' and offline
    mode's are all ``OSError``) raised as one line naming the repository."""
    try:
        return fn(*args, **kwargs)
    except OSError as e:
        raise PushError(f"{repo_id}: upload to the hub failed: {e}") from e
