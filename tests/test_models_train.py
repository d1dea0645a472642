"""Training, the model folder, resume, the inference API and the CLI, on a small generated
dataset where the achieved velocity depends on the terrain seen by the camera."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from forestdata.models import load_model
from forestdata.models.config import CONDITIONS, make_config
from forestdata.models.data import episode_window
from forestdata.models.evaluate import evaluate_predictor
from forestdata.models.folds import fold_training_tasks, run_folds
from forestdata.models.metrics import pose_errors
from forestdata.models.synthetic import write_traction_dataset
from forestdata.models.train import train
from forestdata.models.zoo import ZOO, baseline
from safetensors.torch import load_file
from typer.testing import CliRunner

from forestdata.cli import app
from forestdata.loader import load_episodes

torch.set_num_threads(1)
FAST = {
    "train.batch_size": 4,
    "train.seq_len": 8,
    "train.log_every": 1,
    "train.checkpoint_every": 3,
    "train.threads": 1,
}


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy") / "data"
    return write_traction_dataset(
        root, episodes=4, frames=250, image_size=32, heightmap_cells=16, with_truth=True
    )


@pytest.fixture(scope="module")
def fast_model(toy_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "fast"
    train(
        "mrssm-newelbo",
        toy_root,
        out,
        preset="tiny",
        exclude_trajectories=["toy-3"],
        steps=6,
        overrides=FAST,
        progress=False,
    )
    return out


@pytest.fixture(scope="module")
def learned(toy_root, tmp_path_factory):
    """``mrssm-newelbo`` after 300 ``tiny`` steps on toy-0..2 (toy-3 held out)."""
    return train(
        "mrssm-newelbo",
        toy_root,
        tmp_path_factory.mktemp("runs") / "learned",
        preset="tiny",
        steps=300,
        exclude_trajectories=["toy-3"],
        overrides={"train.threads": 1},
        progress=False,
    )


def test_learning_reduces_the_likelihood_terms_and_keeps_the_kl(learned):
    rows = list(csv.DictReader(open(learned / "curves.csv")))
    assert len([k for k in rows[0] if k.startswith(("recon_", "openloop_"))]) == 14
    for r in rows:  # the sub-sampled filter's terms depend on the subset drawn: sum them
        for part in ("recon_full", "recon_sub"):
            r[part] = sum(float(v) for k, v in r.items() if k.startswith(f"{part}_"))
    # what the evaluator scores (the velocities, filtered and open-loop) and the totals; a
    # single noisy term such as the accelerometer's may trade against the others
    velocity = [k for k in rows[0] if k.startswith(("recon_full_", "openloop_")) and "vel" in k]
    assert len(velocity) == 6
    for k in [*velocity, "recon_full", "recon_sub", "loss"]:
        first = np.mean([float(r[k]) for r in rows[:2]])
        last = np.mean([float(r[k]) for r in rows[-3:]])
        assert last < first, f"{k} did not decrease: {first:.4f} -> {last:.4f}"
    # no posterior collapse: the raw KL (before free nats) stays well above zero, spread over
    # several state dimensions (a collapsed model ends under 0.001 nats)
    kl_raw = np.mean([float(r["kl_full_raw"]) for r in rows[-5:]])
    assert kl_raw > 1.0, kl_raw
    assert float(rows[-1]["kl_active_dims"]) >= 2
    assert float(rows[-1]["share_prior"]) < 0.9  # the experts hold part of the precision


def test_learned_model_beats_control_and_uses_what_it_sees(learned, toy_root):
    ds = load_episodes(toy_root)
    window = episode_window(ds, ds.select(trajectories=["toy-3"])[0])
    model = load_model(learned, "cpu")
    control = baseline("control")

    def errors(predictor, condition, horizon=10):
        r = pose_errors(predictor, window, condition, horizon, stride=2)
        return float(np.median(r["pose_error"])), float(r["velocity_error"].mean())

    ctrl_pose, ctrl_vel = errors(control, CONDITIONS["all"])
    for c in ("all", "vision"):
        pose, vel = errors(model, CONDITIONS[c])
        assert pose < 0.8 * ctrl_pose, (c, pose, ctrl_pose)
        assert vel < 0.5 * ctrl_vel, (c, vel, ctrl_vel)
    # the camera tells the terrain, hence the traction: without it the model is blind. Judged
    # on the velocity error over the horizon: the median 1 s pose error of the blind model is
    # seed-fragile (3 seeds x 2 decoder kinds: 2 of 6 blind runs under their vision run's pose
    # error, every one at 3.1-8.9x its velocity error)
    vision = errors(model, CONDITIONS["vision"])
    blind = errors(model, ())
    assert vision[1] < 0.6 * blind[1], (vision, blind)
    # ... and the filtered state moves when the informative modality is removed
    seen = model.filter_sequence(window, CONDITIONS["vision"]).post_mean
    unseen = model.filter_sequence(window, ()).post_mean
    assert (seen - unseen).norm(dim=-1).mean() > 0.2 * seen.norm(dim=-1).mean()


def test_model_folder_contents(fast_model, toy_root):
    for f in (
        "model.safetensors",
        "config.json",
        "normalization.json",
        "meta.json",
        "checkpoint.pt",
        "curves.csv",
        "curves.png",
        "README.md",
    ):
        assert (fast_model / f).is_file(), f
    ds = load_episodes(toy_root)
    stats = json.loads((fast_model / "normalization.json").read_text())
    train_stats = ds.stats(ds.select(exclude_trajectories=["toy-3"]))
    all_stats = ds.stats(ds.select())
    np.testing.assert_allclose(stats["action"]["mean"], train_stats["action"]["mean"], rtol=1e-6)
    assert not np.allclose(stats["action"]["mean"], all_stats["action"]["mean"], rtol=1e-6)
    cfg = json.loads((fast_model / "config.json").read_text())
    assert cfg["model"]["objective"] == "newelbo" and cfg["model"]["fusion"] == "poe"
    assert cfg["train"]["batch_size"] == 4
    card = (fast_model / "README.md").read_text()
    assert "mrssm-newelbo" in card and "toy-0, toy-1, toy-2" in card and "toy-3" in card
    assert "## Intended use" in card and "Not evaluated yet" in card and "${" not in card


def test_resume_and_seed_are_deterministic(toy_root, tmp_path, fast_model):
    kw = dict(preset="tiny", exclude_trajectories=["toy-3"], overrides=FAST, progress=False)
    train("mrssm-newelbo", toy_root, tmp_path / "b", steps=3, **kw)
    train("mrssm-newelbo", toy_root, tmp_path / "b", steps=6, resume=True, **kw)
    a = load_file(fast_model / "model.safetensors")
    b = load_file(tmp_path / "b" / "model.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows = list(csv.DictReader(open(tmp_path / "b" / "curves.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    # interrupted after a checkpoint, before meta.json (written at the end): the same again
    train("mrssm-newelbo", toy_root, tmp_path / "c", steps=3, **kw)
    (tmp_path / "c" / "meta.json").unlink()
    train("mrssm-newelbo", toy_root, tmp_path / "c", steps=6, resume=True, **kw)
    c = load_file(tmp_path / "c" / "model.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], c[k], rtol=0, atol=0, msg=k)
    meta = json.loads((tmp_path / "c" / "meta.json").read_text())
    assert meta["excluded_trajectories"] == ["toy-3"] and meta["steps_done"] == 6


def test_train_given_a_loaded_dataset_equals_train_given_its_root(
    toy_root, tmp_path, fast_model, monkeypatch
):
    """``train`` reuses a loaded ``ForestDataset`` (``run_fold`` passes its own): no reload,
    and the same model folder as from the root (``fast_model``)."""
    import forestdata.models.fitting as fitting_module  # where every entry loads its data
    from forestdata.models.ridge import RidgeModel

    ds = load_episodes(toy_root)

    def no_reload(root):
        raise AssertionError(f"train reloaded {root}")

    monkeypatch.setattr(fitting_module, "load_episodes", no_reload)
    kw = dict(preset="tiny", exclude_trajectories=["toy-3"], overrides=FAST, progress=False)
    out = train("mrssm-newelbo", ds, tmp_path / "loaded", steps=6, **kw)
    a = load_file(fast_model / "model.safetensors")
    b = load_file(out / "model.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    meta_a, meta_b = (json.loads((f / "meta.json").read_text()) for f in (fast_model, out))
    for key in ("data_root", "train_trajectories", "excluded_trajectories", "train_frames"):
        assert meta_a[key] == meta_b[key], key
    assert (fast_model / "normalization.json").read_text() == (
        out / "normalization.json"
    ).read_text()
    # ridge (closed form): the same coefficients from the loaded dataset as from the root
    ridge_ds = train("ridge", ds, tmp_path / "ridge-ds", exclude_trajectories=["toy-3"])
    monkeypatch.undo()
    ridge_root = train("ridge", toy_root, tmp_path / "ridge-root", exclude_trajectories=["toy-3"])
    fa, fb = RidgeModel.load(ridge_ds).fits, RidgeModel.load(ridge_root).fits
    assert sorted(fa) == sorted(fb)
    for key in fa:
        for name in fa[key]:
            np.testing.assert_array_equal(fa[key][name], fb[key][name], err_msg=f"{key} {name}")


def test_inference_api(fast_model, toy_root):
    model = load_model(fast_model, "cpu")
    ds = load_episodes(toy_root)
    window = ds.windows(ds.select(trajectories=["toy-3"]), length=20)[0]
    state = model.filter(window, modalities=("camera",))
    assert state.belief.shape == (1, 32) and state.state.shape == (1, 8)
    actions = torch.zeros(7, 5, 2)
    actions[:, :, 0] = torch.linspace(0.0, 1.5, 7)[:, None]
    out = model.predict(state, actions, images=True)
    assert out["linear_velocity"].shape == (7, 5, 3)
    assert out["angular_velocity"].shape == (7, 5, 4)
    assert out["camera"].shape == (7, 5, 3, 16, 16) and out["lidar"].shape == (7, 5, 3, 16, 16)
    torch.testing.assert_close(out["angular_velocity"].norm(dim=-1), torch.ones(7, 5))
    one = model.predict(state, actions[3])  # a single sequence = the batched row
    torch.testing.assert_close(one["linear_velocity"][0], out["linear_velocity"][3])
    assert not torch.allclose(out["linear_velocity"][0], out["linear_velocity"][-1])
    # the modality subset matters
    other = model.filter(window, modalities=("linear_velocity", "angular_velocity"))
    assert not torch.allclose(other.state, state.state)
    pos, ori = model.predict_poses(
        state, actions, window["pose_position"][-1], window["pose_orientation"][-1]
    )
    assert pos.shape == (7, 5, 3) and ori.shape == (7, 5, 4)


def test_baseline_and_concat_entries(toy_root, tmp_path):
    with pytest.raises(ValueError, match="baseline"):
        train("control", toy_root, tmp_path / "c", preset="tiny", steps=1, progress=False)
    out = train(
        "rssm-concat",
        toy_root,
        tmp_path / "concat",
        preset="tiny",
        steps=2,
        overrides=FAST,
        progress=False,
    )
    m = load_model(out, "cpu")
    assert m.config.model.fusion == "concat" and not m.ablation
    ds = load_episodes(toy_root)
    res = evaluate_predictor(m, ds, [0], None, {"1s": 10}, stride=20)
    assert list(res) == ["all"]  # no ablation for the concatenation baseline
    assert set(ZOO) == {
        "control",
        "constant-velocity",
        "ridge",
        "gbm",
        "gbm-truth",
        "rssm-concat",
        "rssm-concat-matched",
        "mrssm-mvae",
        "mrssm-newelbo",
        "mrssm-newelbo-proprio",
    }
    proprio = make_config("tiny", ZOO["mrssm-newelbo-proprio"].settings).model
    assert proprio.modalities == ("linear_velocity", "angular_velocity", "accelerometer")


def test_cli_zoo_train_eval_loo(toy_root, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["zoo"])
    assert r.exit_code == 0 and all(name in r.output for name in ZOO)
    sets = [x for k, v in FAST.items() for x in ("--set", f"{k}={v}")]
    r = runner.invoke(
        app,
        [
            "train",
            "--model",
            "mrssm-mvae",
            "--data",
            str(toy_root),
            "--out",
            str(tmp_path / "mvae"),
            "--preset",
            "tiny",
            "--steps",
            "2",
            "--exclude-trajectory",
            "toy-0",
            "--quiet",
            *sets,
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "mvae" / "meta.json").read_text())["steps_done"] == 2
    r = runner.invoke(
        app,
        [
            "eval",
            "--model",
            "mrssm-mvae",
            "--checkpoint",
            str(tmp_path / "mvae"),
            "--data",
            str(toy_root),
            "--out",
            str(tmp_path / "ev"),
            "--trajectory",
            "toy-0",
            "--horizon",
            "1s",
            "--stride",
            "10",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "| vision | 1s |" in r.output
    assert (tmp_path / "ev" / "velocity_mrssm-mvae.png").is_file()
    assert (tmp_path / "ev" / "mrssm-mvae.json").is_file()
    assert "| vision | 1s |" in (tmp_path / "mvae" / "README.md").read_text()
    loo = [
        "eval",
        "--model",
        "control",
        "--model",
        "mrssm-newelbo",
        "--data",
        str(toy_root),
        "--out",
        str(tmp_path / "loo"),
        "--loo",
        "--preset",
        "tiny",
        "--steps",
        "2",
        "--horizon",
        "1s",
        "--horizon",
        "3s",
        "--stride",
        "10",
        "--quiet",
        *sets,
    ]
    for k in (0, 1):
        r = runner.invoke(app, [*loo, "--fold", str(k)])
        assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*loo[:9], "--collect"])
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "loo" / "results.json").read_text())
    assert [f["trajectory"] for f in res["folds"]] == ["toy-0", "toy-1"]
    entry = res["models"]["mrssm-newelbo"]["vision"]["3s"]
    medians = [f["median"] for f in entry["per_fold"]]
    assert entry["headline_median"] == pytest.approx(np.mean(medians))
    assert set(res["models"]["control"]) == {"all"}
    assert (tmp_path / "loo" / "violin_1s.png").is_file()
    assert "mrssm-newelbo | vision" in (tmp_path / "loo" / "results.md").read_text()
    fold_card = tmp_path / "loo" / "folds" / "0-toy-0" / "mrssm-newelbo" / "README.md"
    assert "held-out trajectory `toy-0`" in fold_card.read_text()
    # the dataset has truth.terrain: every scored start is marked ahead (the class changes
    # inside the horizon), behind (it changed in the horizon before) or steady
    fold = json.loads((tmp_path / "loo" / "folds" / "1-toy-1.json").read_text())
    r = fold["models"]["control"]["all"]["3s"]
    terrain = load_episodes(toy_root).arrays(1)["truth.terrain"][:, 0]
    starts = np.arange(10, 250 - 30, 10)
    ahead = np.array([len(set(terrain[t : t + 31])) > 1 for t in starts])
    behind = ~ahead & np.array([len(set(terrain[max(t - 30, 0) : t + 1])) > 1 for t in starts])
    window = np.asarray(r["terrain_window"])
    assert (window == 0).tolist() == ahead.tolist() and 0 < ahead.sum() < len(ahead)
    assert (window == 1).tolist() == behind.tolist()
    errors = np.asarray(r["pose_error"])
    assert r["splits"]["ahead"]["median"] == pytest.approx(np.median(errors[ahead]))
    assert sum(r["splits"][s]["n"] for s in ("ahead", "behind", "steady")) == r["n"]
    split = res["models"]["mrssm-newelbo"]["vision"]["3s"]["splits"]
    medians = [f["median"] for f in split["steady"]["per_fold"]]
    assert split["steady"]["headline_median"] == pytest.approx(np.mean(medians))
    assert "by terrain window" in (tmp_path / "loo" / "results.md").read_text()
    assert (tmp_path / "loo" / "violin_3s_ahead.png").is_file()


def test_episode_window_is_whole_episode(toy_root):
    ds = load_episodes(toy_root)
    w = episode_window(ds, 1)
    assert w["action"].shape == (250, 2) and w["start"] == 0


def test_parallel_folds_match_serial_ones(toy_root, tmp_path):
    """``run_folds`` with 2 processes writes the same fold results as one process."""
    kw = dict(
        preset="tiny",
        steps=2,
        overrides=FAST,
        horizons={"1s": 10},
        conditions={"all": CONDITIONS["all"], "vision": CONDITIONS["vision"]},
        stride=20,
        progress=False,
    )
    models = ["control", "ridge", "mrssm-newelbo"]
    par = run_folds(models, toy_root, tmp_path / "par", [2, 3], jobs=2, **kw)
    ser = run_folds(models, toy_root, tmp_path / "ser", [2, 3], jobs=1, **kw)
    for a, b in zip(par, ser, strict=True):
        ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
        assert ra["trajectory"] == rb["trajectory"]
        for m in models:
            for c in ra["models"][m]:
                np.testing.assert_allclose(
                    ra["models"][m][c]["1s"]["pose_error"],
                    rb["models"][m][c]["1s"]["pose_error"],
                    rtol=1e-4,
                    atol=1e-5,
                )
    assert (tmp_path / "par" / "folds" / "3-toy-3" / "ridge" / "ridge.npz").is_file()


def test_fold_trainings_are_tasks_costliest_first(toy_root, tmp_path):
    """``run_folds --jobs`` trains each (fold, learned model) as its own task, the two-filter
    MRSSMs first; a model with results of the same protocol, or a finished folder, is not
    trained again."""
    ds = load_episodes(toy_root)
    models = ["control", "ridge", "rssm-concat", "mrssm-newelbo"]
    kw = dict(horizons={"1s": 10}, conditions={"all": CONDITIONS["all"]}, stride=20)
    tasks = fold_training_tasks(models, ds, tmp_path, [0, 1], **kw)
    assert [(k, m) for k, _, m in tasks] == [
        (0, "mrssm-newelbo"),
        (1, "mrssm-newelbo"),
        (0, "rssm-concat"),
        (1, "rssm-concat"),
        (0, "ridge"),
        (1, "ridge"),
    ]
    assert {held for _, held, _ in tasks} == set(sorted(e["trajectory"] for e in ds.episodes)[:2])
    (path,) = run_folds(["control", "ridge"], toy_root, tmp_path, [0], progress=False, **kw)
    left = [(k, m) for k, _, m in fold_training_tasks(models, ds, tmp_path, [0, 1], **kw)]
    assert (0, "ridge") not in left and (1, "ridge") in left
    path.unlink()  # results gone, the fitted folder kept: still not fitted again
    left = [(k, m) for k, _, m in fold_training_tasks(models, ds, tmp_path, [0, 1], **kw)]
    assert (0, "ridge") not in left and (0, "mrssm-newelbo") in left
    other = dict(kw, stride=10)  # another protocol: results not reusable, the folder still is
    left = [(k, m) for k, _, m in fold_training_tasks(models, ds, tmp_path, [0], **other)]
    assert left == [(0, "mrssm-newelbo"), (0, "rssm-concat")]


def test_rerun_fold_keeps_results_of_the_same_protocol(toy_root, tmp_path):
    """A fold run again with one more model keeps the results it has (same stride, conditions
    and horizons) and adds the new model; another stride computes everything again."""
    kw = dict(horizons={"1s": 10}, conditions={"all": CONDITIONS["all"]}, progress=False)
    (path,) = run_folds(["control"], toy_root, tmp_path, [1], stride=20, **kw)
    record = json.loads(path.read_text())
    assert record["stride"] == 20 and record["conditions"] == ["all"]
    record["models"]["control"]["all"]["1s"]["marker"] = "kept"  # computed runs lack it
    path.write_text(json.dumps(record))
    (path,) = run_folds(["control", "ridge"], toy_root, tmp_path, [1], stride=20, **kw)
    again = json.loads(path.read_text())["models"]
    assert set(again) == {"control", "ridge"}
    assert again["control"]["all"]["1s"]["marker"] == "kept"
    assert not path.with_name(path.name + ".partial").exists()
    (path,) = run_folds(["control"], toy_root, tmp_path, [1], stride=10, **kw)
    redone = json.loads(path.read_text())["models"]
    assert "marker" not in redone["control"]["all"]["1s"] and set(redone) == {"control"}
    assert len(redone["control"]["all"]["1s"]["pose_error"]) > len(
        again["control"]["all"]["1s"]["pose_error"]
    )


def test_a_model_of_the_commands_residual_trains_saves_and_predicts(toy_root, tmp_path):
    """``model.command_residual`` and ``model.expert_belief`` through training, the folder
    (the statistics buffers) and prediction: after 0 steps' worth of a zeroed residual the
    prediction is the command's."""
    settings = {**FAST, "model.command_residual": True, "model.expert_belief": True}
    out = train("mrssm-newelbo", toy_root, tmp_path / "m", preset="tiny", steps=2,
                overrides=settings, progress=False)  # fmt: skip
    m = load_model(out, "cpu")
    assert m.model.cfg.command_residual and m.model.cfg.expert_belief
    stats = json.loads((out / "normalization.json").read_text())
    torch.testing.assert_close(m.model.action_std, torch.tensor(stats["action"]["std"]))
    for name in ("linear_velocity", "angular_velocity"):
        last = m.model.decoders[name][-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)
    ds = load_episodes(toy_root)
    control = evaluate_predictor(baseline("control"), ds, [3], None, {"1s": 10}, stride=25)
    res = evaluate_predictor(m, ds, [3], {"all": CONDITIONS["all"]}, {"1s": 10}, stride=25)
    np.testing.assert_allclose(
        res["all"]["1s"]["pose_error"], control["all"]["1s"]["pose_error"], atol=1e-5
    )
