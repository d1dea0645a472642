"""``forestdata reproduce`` at the test suite's scale: the simulation study end to end
(simulate -> convert -> leave-one-trajectory-out -> docs/results.md), resumed, and the direction
of its main effect."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from forestdata.models.data import episode_window
from forestdata.models.predictor import load_model
from forestdata.models.report import plot_decoded_images

from forestdata.errors import InputError, UnknownNameError
from forestdata.loader import load_episodes
from forestdata.reproduce import (
    SCALES,
    Timings,
    run_additions,
    run_faithful,
    run_reproduce,
    simulate_study,
)
from forestdata.results import ceiling_section, headline, write_results


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    path = run_reproduce(out, "small", jobs=2, results_path=out / "docs" / "results.md",
                         studies=("simulation",), progress=False)  # fmt: skip
    return out, path


def test_simulation_study_writes_results(small_run):
    out, path = small_run
    text = path.read_text()
    assert "## 1. Simulation study: terrain transitions" in text
    assert "proprioception only (trained on it)" in text
    assert "--scale small" in text and "| simulation | terrain-transitions | 2 |" in text
    for split in ("ahead", "behind", "steady"):
        assert (path.parent / "figures" / "results" / f"simulation_violin_1s_{split}.png").is_file()
    timings = json.loads((out / "timings.json").read_text())
    assert {"simulation.simulate", "simulation.convert", "simulation.evaluate"} <= set(timings)
    res = json.loads((out / "simulation" / "eval" / "results.json").read_text())
    expected = ["control", "gbm", "gbm-truth", "mrssm-newelbo", "mrssm-newelbo-proprio", "ridge"]
    assert sorted(res["models"]) == expected
    assert "The ceiling at transitions: `gbm-truth`" in text
    # windows are split by a terrain change inside the horizon
    assert "splits" in res["models"]["mrssm-newelbo"]["all"]["1s"]


def test_simulation_study_main_effect(small_run):
    """On this seed the effect is large: removing the exteroception at test time raises the
    1 s error of the MRSSM (pooled over every window)."""
    out, _ = small_run
    res = json.loads((out / "simulation" / "eval" / "results.json").read_text())
    pooled = {c: res["models"]["mrssm-newelbo"][c]["1s"]["pooled"]["median"]
              for c in ("all", "proprioception")}  # fmt: skip
    assert pooled["all"] < 0.9 * pooled["proprioception"], pooled
    assert headline(res, "mrssm-newelbo", "all", "1s") < headline(
        res, "mrssm-newelbo", "proprioception", "1s"
    )


def test_rerun_keeps_finished_work(small_run):
    out, _ = small_run
    folds = sorted((out / "simulation" / "eval" / "folds").glob("*.json"))
    stamps = [p.stat().st_mtime_ns for p in folds]
    dataset = (out / "simulation" / "dataset" / "meta" / "info.json").stat().st_mtime_ns
    run_reproduce(out, "small", jobs=1, results_path=out / "docs" / "again.md",
                  studies=("simulation",), progress=False)  # fmt: skip
    assert [p.stat().st_mtime_ns for p in folds] == stamps
    assert (out / "simulation" / "dataset" / "meta" / "info.json").stat().st_mtime_ns == dataset
    with pytest.raises(InputError, match="scale 'small'"):
        run_reproduce(out, "session", results_path=out / "x.md", studies=(), progress=False)


def test_the_faithful_run_trains_the_papers_configuration_on_the_studys_folds(small_run):
    """Item 4: ``run_faithful`` trains ``mrssm-newelbo`` with the paper's image size and ELBO
    terms on the folds of the study it stands beside (here the small scale's simulation
    study, one fold), into its own folder, resumably; results.md gets its section."""
    from dataclasses import replace

    out, _ = small_run
    sc = SCALES["small"]
    sc = replace(sc, faithful_seeds=1, forest=replace(sc.simulation, folds=1))
    timings = Timings.load(out / "faithful-timings.json")
    res = run_faithful(out, sc, jobs=1, timings=timings, progress=False)
    assert list(res["models"]) == ["mrssm-newelbo"] and len(res["folds"]) == 1
    folder = next((out / "simulation" / "faithful" / "folds").glob("0-*/mrssm-newelbo"))
    model = json.loads((folder / "config.json").read_text())["model"]
    assert model["image_size"] == 64 and model["openloop_steps"] == 0
    assert model["sub_kl_posterior_grad"] and not model["command_residual"]
    assert set(model["loss_weights"].values()) == {1.0}
    assert model["belief_size"] == 32  # the scale's preset (tiny) otherwise
    stamp = (folder / "model.safetensors").stat().st_mtime_ns
    run_faithful(out, sc, jobs=1, timings=timings, progress=False)  # finished work kept
    assert (folder / "model.safetensors").stat().st_mtime_ns == stamp
    study = json.loads((out / "simulation" / "eval" / "results.json").read_text())
    found = {"forest": study, "faithful": res}
    text = write_results(out, "small", sc, found, {}, out / "docs" / "faithful.md").read_text()
    assert "## 4. The paper-faithful configuration beside the `study` preset" in text
    assert "| all | " in text and "| proprioception | " in text
    with pytest.raises(UnknownNameError, match="unknown study"):
        run_reproduce(out, "small", results_path=out / "x.md", studies=("fores",), progress=False)


def test_the_additions_run_takes_one_addition_out_at_a_time(small_run):
    """Item 4, each addition alone: ``run_additions`` trains ``mrssm-newelbo`` under the
    scale's preset with one addition's settings taken out, on the study's folds, into
    ``additions/<name>``, resumably; results.md gets its table."""
    from dataclasses import replace

    out, _ = small_run
    sc = SCALES["small"]
    sc = replace(sc, faithful_seeds=1, forest=replace(sc.simulation, folds=1))
    timings = Timings.load(out / "additions-timings.json")
    found = run_additions(out, sc, 1, timings, False, names=("open-loop-term",))
    assert list(found) == ["open-loop-term"]
    res = found["open-loop-term"]
    assert list(res["models"]) == ["mrssm-newelbo"] and len(res["folds"]) == 1
    folder = next((out / "simulation" / "additions" / "open-loop-term" / "folds").glob("0-*/*"))
    model = json.loads((folder / "config.json").read_text())["model"]
    assert model["openloop_steps"] == 0  # taken out; the rest is the preset's (tiny)
    assert model["image_size"] == 16 and model["belief_size"] == 32
    stamp = (folder / "model.safetensors").stat().st_mtime_ns
    run_additions(out, sc, 1, timings, False, names=("open-loop-term",))  # finished work kept
    assert (folder / "model.safetensors").stat().st_mtime_ns == stamp
    study = json.loads((out / "simulation" / "eval" / "results.json").read_text())
    text = write_results(out, "small", sc, {"forest": study, "additions": found}, {},
                         out / "docs" / "additions.md").read_text()  # fmt: skip
    assert "| open-loop-term (`openloop_steps` 0) | " in text


def test_a_cuda_machine_trains_longer_and_a_folder_keeps_its_steps(tmp_path):
    """Where a CUDA device trains, the paper scale trains 1600 steps a model (800 on the CPU);
    a work folder started with other steps is refused (its folds would mix two trainings)
    unless ``--steps`` matches it."""
    assert SCALES["paper"].on(False).steps == 800 and SCALES["paper"].on(True).steps == 1600
    assert SCALES["small"].on(True) == SCALES["small"]
    (tmp_path / "scale.json").write_text(json.dumps({"scale": "paper", "steps": 800}))
    match = r"trained 800 steps a model, not 1600 \(a CUDA device trains here\): pass --steps 800"
    results = tmp_path / "results.md"
    with pytest.raises(InputError, match=match):
        run_reproduce(
            tmp_path, "paper", results_path=results, studies=(), progress=False, cuda=True
        )
    run_reproduce(
        tmp_path, "paper", results_path=results, studies=(), progress=False, steps=800, cuda=True
    )
    assert json.loads((tmp_path / "scale.json").read_text())["steps"] == 800
    assert "800 training steps" in results.read_text()


def test_forest_tables_and_decoded_images(small_run, tmp_path):
    """The forest section's tables from collected results, and the decoded-image figure."""
    out, _ = small_run
    res = json.loads((out / "simulation" / "eval" / "results.json").read_text())
    path = write_results(out, "small", SCALES["small"], {"forest": res}, {}, tmp_path / "r.md")
    text = path.read_text()
    assert "## 2. Forest study" in text and "| mrssm-newelbo | " in text
    assert "did not evaluate" in text  # the small scale has no 3 s horizon
    folder = next((out / "simulation" / "eval" / "folds").glob("0-*/mrssm-newelbo"))
    ds = load_episodes(out / "simulation" / "dataset")
    held = folder.parent.name.split("-", 1)[1]
    window = episode_window(ds, ds.select(trajectories=[held])[0])
    png = plot_decoded_images(load_model(folder, device="cpu"), window, tmp_path / "d.png")
    assert png.stat().st_size > 10_000


def test_a_site_simulated_again_replaces_its_bag_links(small_run, tmp_path):
    """``work/bags`` follows ``work/sim``: a bag simulated again (a new file of the same name)
    is linked in place of the old one, and a bag no longer simulated is removed; each time
    ``simulate_study`` says the bags changed, so that the dataset made from them is rebuilt."""
    out, _ = small_run
    study = SCALES["small"].simulation
    work = tmp_path / "simulation"
    shutil.copytree(out / "simulation" / "sim", work / "sim")  # simulated: nothing to run
    site = work / "sim" / next(iter(study.data))
    first, second = sorted(p for p in site.iterdir() if p.name != "sites.yaml")
    bags, changed = simulate_study(work, study, SCALES["small"], jobs=1, progress=False)
    assert changed and os.path.samefile(bags / first.name, first)
    assert simulate_study(work, study, SCALES["small"], 1, False)[1] is False
    # `first` simulated again: a new file under the same name (the old link keeps the old one)
    new = first.with_name("new.tmp")
    shutil.copyfile(second, new)
    os.replace(new, first)
    assert not os.path.samefile(bags / first.name, first)
    assert simulate_study(work, study, SCALES["small"], 1, False)[1] is True
    assert os.path.samefile(bags / first.name, first)
    # the site simulated again with one trajectory fewer
    second.unlink()
    assert simulate_study(work, study, SCALES["small"], 1, False)[1] is True
    assert not (bags / second.name).exists() and (bags / first.name).exists()


def test_the_ceiling_sentence_names_a_model_below_the_oracle():
    """A learned model under the oracle ``gbm-truth`` bounds the ceiling instead, and the
    verdict on the paper's 0.5x follows the lower of the two."""

    def results(**medians: float) -> dict:
        return {"models": {m: {"all": {"3s": {"headline_median": v}}} for m, v in medians.items()}}

    res = results(**{"control": 0.2, "ridge": 0.14, "gbm": 0.13, "gbm-truth": 0.12})
    text = ceiling_section(res)[-1]
    assert "0.60x" in text and "not the ceiling" not in text and "(the closest: `gbm-truth`" in text
    res = results(**{"control": 0.2, "ridge": 0.14, "gbm-truth": 0.12, "rssm-concat": 0.102})
    text = ceiling_section(res)[-1]
    assert "It is not the ceiling: `rssm-concat` is lower, 0.51x" in text
    assert "No model measured here reaches the paper's 0.5x" in text
    res["models"]["rssm-concat"]["all"]["3s"]["headline_median"] = 0.09
    assert "the data allow the paper's ratio" in ceiling_section(res)[-1]
