"""The ``faithful`` preset (issue 24, item 4): the ``study`` preset with the paper's 64 x 64
images inside the model and the paper's ELBO terms only, trained for a few steps on small
generated data with 64 x 64 camera frames and heightmaps."""

from __future__ import annotations

import csv
import dataclasses
import json

import torch
from forestdata.models.config import FAITHFUL_CHANGES, MODALITY_NAMES, make_config
from forestdata.models.synthetic import write_traction_dataset
from forestdata.models.train import train
from safetensors.torch import load_file

torch.set_num_threads(1)


def test_faithful_differs_from_study_only_by_the_paper_settings():
    study, faithful = make_config("study"), make_config("faithful")
    assert faithful.train == study.train  # the same steps, batch, windows and schedule
    a, b = dataclasses.asdict(study.model), dataclasses.asdict(faithful.model)
    changed = {k for k in a if a[k] != b[k]}
    # openloop_weight: back at its default, unused without the open-loop term
    assert changed == set(FAITHFUL_CHANGES) | {"openloop_weight"}
    m = faithful.model
    assert m.image_size == 64 and m.openloop_steps == 0 and m.sub_kl_posterior_grad
    assert m.loss_weights == dict.fromkeys(MODALITY_NAMES, 1.0)
    assert m.objective == "newelbo" and m.fusion == "poe"


def test_faithful_trains_with_the_paper_elbo_terms_only(tmp_path):
    root = write_traction_dataset(
        tmp_path / "data", episodes=2, frames=60, image_size=64, heightmap_cells=64
    )
    out = tmp_path / "faithful"
    fast = {"train.batch_size": 2, "train.seq_len": 8, "train.log_every": 1, "train.threads": 1}
    train("mrssm-newelbo", root, out, preset="faithful", steps=3, overrides=fast, progress=False)
    cfg = json.loads((out / "config.json").read_text())["model"]
    assert cfg["image_size"] == 64 and cfg["openloop_steps"] == 0
    rows = list(csv.DictReader(open(out / "curves.csv")))
    assert len(rows) == 3
    terms = {k for k in rows[0] if k.startswith(("recon_", "kl_", "openloop_"))}
    # the paper's ELBO(O) and ELBO(O | O~): a reconstruction per modality and a KL per filter
    paper = {f"recon_{f}_{m}" for f in ("full", "sub") for m in MODALITY_NAMES}
    assert paper | {"kl_full", "kl_sub"} <= terms
    assert not any(k.startswith("openloop_") for k in terms)
    assert all(float(r["loss"]) == float(r["loss"]) for r in rows)  # finite, not NaN
    assert cfg["sub_kl_posterior_grad"] and cfg["loss_weights"] == dict.fromkeys(MODALITY_NAMES, 1)
    # 64 x 64 inside the model: PlaNet's four stride-2 conv layers per image encoder (16 x 16,
    # the study preset's, has two)
    weights = load_file(str(out / "model.safetensors"))
    for m in ("camera", "lidar"):
        convs = [k for k in weights if k.startswith(f"encoders.{m}.conv.") and k.endswith("weight")]
        assert len(convs) == 4, convs
