"""``docs/results.md``: the reproduction's numbers beside the paper's, the paper's comparisons
decided by intervals (``forestdata/verdicts.py``), each study's data role named
(``forestdata/roles.py``); and ``docs/results-summary.md``, the README's (<= 30 lines).

Written by ``forestdata reproduce`` (``forestdata/reproduce.py``) from the collected
leave-one-trajectory-out results of its two studies. Every number is a headline: the average
over folds of the median final translation error (m; a fold's training seeds averaged), with
its 95 % interval, or its ratio to ``control``.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from forestdata.models.aggregate import fmt_interval
from forestdata.models.metrics import SPLITS
from forestdata.verdicts import (
    ANTICIPATION_GAIN,
    WORST_FOLD_TARGET,
    anticipation_met,
    anticipation_rows,
    entry,
    faithful_rows,
    forest_rows,
    worst_learned_fold,
)

#: The paper's anchors (``shared/design/method.md``, results): median final translation error.
PAPER = {
    "forest_3s_newelbo_m": 0.113,
    "forest_3s_control_m": 0.236,
    "forest_ratio": 0.48,
    "transition_gain": 0.40,
}

FIGURES = Path("figures") / "results"


def headline(results: dict, model: str, cond: str, h: str, split: str | None = None) -> float:
    """The headline of ``model`` under ``cond`` at horizon ``h`` (``split``: the ``ahead``,
    ``behind`` or ``steady`` windows only, ``models.metrics.SPLITS``); NaN when not
    evaluated."""
    try:
        r = results["models"][model][cond][h]
        return float(r["splits"][split]["headline_median"] if split else r["headline_median"])
    except KeyError:
        return math.nan


def _f(x: float, digits: int = 3) -> str:
    return "-" if math.isnan(x) else f"{x:.{digits}f}"


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**missed**")


def _lower(gain: float) -> str:
    """A relative gain (1 - ours / reference) in words: "12 % lower" or "3 % higher"."""
    if math.isnan(gain):
        return "-"
    return f"{_f(100 * gain, 0)} % lower" if gain >= 0 else f"{_f(-100 * gain, 0)} % higher"


def _interval(e: dict | None) -> str:
    """``0.087 [0.080, 0.095]`` of a results entry; ``-`` when not evaluated."""
    return "-" if e is None else fmt_interval(e)


def _estimate(est, unit: str = "mm") -> str:
    """A difference in mm (``+9.0 [+5.1, +12.3] mm``) or a ratio (``0.48x [0.44, 0.52]``)."""
    if math.isnan(est.value):
        return "-"
    if unit == "x":
        span = "" if math.isnan(est.low) else f" [{est.low:.2f}, {est.high:.2f}]"
        return f"{est.value:.2f}x{span}"
    span = "" if math.isnan(est.low) else f" [{1e3 * est.low:+.1f}, {1e3 * est.high:+.1f}]"
    return f"{1e3 * est.value:+.1f}{span} mm"


def _gain(est) -> str:
    """A ratio A / B as the gain ``1 - A / B`` in % with its interval."""
    if math.isnan(est.value):
        return "-"
    span = (
        "" if math.isnan(est.low) else f" [{100 * (1 - est.high):.0f}, {100 * (1 - est.low):.0f}]"
    )
    return f"{100 * (1 - est.value):.0f} %{span}"


#: The simulation study's rows: (model, condition, what it is).
SIM_ROWS = (
    ("mrssm-newelbo", "all", "all modalities"),
    ("mrssm-newelbo", "proprioception", "proprioception only (removed at test time)"),
    ("mrssm-newelbo-proprio", "all", "proprioception only (trained on it)"),
    ("control", "all", "the commands"),
    ("ridge", "all", "all modalities"),
    ("ridge", "proprioception", "proprioception only"),
    ("gbm", "all", "all modalities"),
    ("gbm-truth", "all", "all modalities and the true terrain ahead (an oracle)"),
)


def _anticipation_table(res: dict, h: str, split: str, target: bool) -> list[str]:
    lines = [
        f"| {split} windows | lower by [95 % interval] | difference [95 % interval] | verdict "
        + ("| target |" if target else "|"),
        "|---|---|---|---|" + ("---|" if target else ""),
    ]
    for ratio_row, diff_row in anticipation_rows(res, h, split):
        cells = [ratio_row.label, _gain(ratio_row.estimate), _estimate(diff_row.estimate),
                 f"**{diff_row.verdict}**"]  # fmt: skip
        if target:
            cells.append(_verdict(anticipation_met(ratio_row, diff_row)))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def simulation_section(res: dict) -> list[str]:
    """The terrain windows of every row, and the anticipation verdicts (issue 24 item 5)."""
    h = "1s"
    lines = [
        "| model | condition | " + " | ".join(f"{s} [95 % interval] | n" for s in SPLITS) + " |",
        "|---|---|" + "---|---|" * len(SPLITS),
    ]
    for model, cond, label in SIM_ROWS:
        if model not in res["models"] or cond not in res["models"][model]:
            continue
        cells = []
        for s in SPLITS:
            e = entry(res, model, cond, h, s)
            cells.append("- | 0" if e is None else f"{_interval(e)} | {e['pooled']['n']}")
        lines.append(f"| {model} | {label} | " + " | ".join(cells) + " |")
    gain = f"{100 * ANTICIPATION_GAIN:.0f} %"
    lines += [
        "",
        f"**Anticipation** (windows `ahead`): all modalities at least {gain} lower than "
        "proprioception, the difference's 95 % interval below 0 (issue 24 item 5; the paper: "
        f"{100 * PAPER['transition_gain']:.0f} %). Lower by: 1 - A / B over the folds; "
        "difference: A - B.",
        "",
        *_anticipation_table(res, h, "ahead", target=True),
        "",
        "Where the change already happened (windows `behind`), and on `steady` windows "
        "(target: all modalities no worse):",
        "",
        *_anticipation_table(res, h, "behind", target=False),
        "",
        *_anticipation_table(res, h, "steady", target=False),
    ]
    oracle = headline(res, "gbm-truth", "all", h, "ahead")
    proprio = headline(res, "ridge", "proprioception", h, "ahead")
    if not (math.isnan(oracle) or math.isnan(proprio)):
        lines += [
            "",
            f"The ceiling at transitions: `gbm-truth`, fed the true terrain class under the robot "
            f"and ahead, is {_f(oracle)} m on the windows ahead against {_f(proprio)} m for "
            f"`ridge` on proprioception only: {_lower(1 - oracle / proprio)}.",
        ]
    return lines


def _forest_table(res: dict, h: str, models: list[str], conds: list[str]) -> list[str]:
    control = headline(res, "control", "all", h)
    lines = [
        "",
        f"Horizon {h}: headline (m) [95 % interval], its ratio to `control` ({_f(control)} m), "
        "and the worst fold's ratio to `control` on that fold.",
        "",
        "| model | " + " | ".join(conds) + " |",
        "|---|" + "---|" * len(conds),
    ]
    for m in models:
        cells = []
        for c in conds:
            e = entry(res, m, c, h)
            if e is None:
                cells.append("")
                continue
            worst = e.get("worst_fold_ratio")
            cells.append(
                f"{_interval(e)} ({_f(e['headline_median'] / control, 2)}x"
                + ("" if worst is None else f"; worst {worst:.2f}x")
                + ")"
            )
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def forest_section(res: dict) -> list[str]:
    """The headlines with intervals per horizon, the paper's comparisons decided by their
    intervals (issue 24 item 3) and the worst fold of the learned entries (item 6)."""
    from forestdata.models.zoo import ZOO

    models = list(res["models"])
    conds = list(dict.fromkeys(c for m in res["models"].values() for c in m))
    evaluated = {h for m in res["models"].values() for c in m.values() for h in c}
    lines: list[str] = []
    for h in [h for h in ("3s", "1s") if h in evaluated]:
        lines += _forest_table(res, h, models, conds)
    h = "3s"
    if h not in evaluated:
        return [*lines, "", "The paper's targets are at 3 s, which this run did not evaluate."]
    lines += [
        "",
        "The paper's comparisons at 3 s, decided by the 95 % interval of the paired difference "
        "over folds (**better**: below 0, **worse**: above, **tie**: it holds 0; the ratio "
        "against its target the same way):",
        "",
        "| comparison (the paper's) | measured [95 % interval] | verdict |",
        "|---|---|---|",
    ]
    for row in forest_rows(res, h):
        unit = "x" if row.ratio else "mm"
        lines.append(f"| {row.label} | {_estimate(row.estimate, unit)} | **{row.verdict}** |")
    worst = worst_learned_fold(res, {n for n, e in ZOO.items() if e.learned})
    if worst is not None:
        ok = worst[0] <= WORST_FOLD_TARGET
        lines.append(
            f"| every learned entry <= {WORST_FOLD_TARGET:.1f}x `control` on every fold, "
            f"every condition | worst {worst[0]:.2f}x ({worst[1]}) | {_verdict(ok)} |"
        )
    return lines


#: What a verdict of ``study - faithful`` says of the project's additions.
FAITHFUL_VERDICTS = {
    "better": "the project's additions lower the error",
    "worse": "the project's additions raise the error",
    "tie": "no difference shown",
    "-": "no interval",
}


def faithful_section(forest: dict, faithful: dict, seeds: int) -> list[str]:
    """``mrssm-newelbo`` under the ``study`` preset beside the ``faithful`` preset on the same
    test folds and training seeds (issue 24 item 4): what the project's additions buy."""
    lines = [
        f"`mrssm-newelbo` under the `faithful` preset (the paper's 64 x 64 images inside the "
        "model and its ELBO terms only: no open-loop term, the gradient through the sub-sampled "
        "KL, lambda_i = 1, velocity decoders without the command's residual; "
        "[presets.md](presets.md)) against the `study` preset, on the forest study's folds with "
        f"the same {seeds} training seed(s) a fold (the study's first). `study - faithful` "
        "paired over folds: **better** where the interval lies below 0 (the project's "
        "additions lower the error), **worse** above, **tie** where it holds 0. Each addition "
        "alone: below.",
    ]
    for h in ("3s", "1s"):
        rows = faithful_rows(forest, faithful, h)
        if not rows:
            continue
        control = headline(forest, "control", "all", h)
        lines += [
            "",
            f"Horizon {h} (`control` {_f(control)} m):",
            "",
            "| condition | `study` (m) | `faithful` (m) | `study - faithful` | verdict |",
            "|---|---|---|---|---|",
        ]
        for cond, ours, theirs, diff in rows:
            lines.append(
                f"| {cond} | {_span(ours)} ({ours.value / control:.2f}x) | {_span(theirs)} "
                f"({theirs.value / control:.2f}x) | {_estimate(diff)} | **{diff.verdict}** |"
            )
    return lines


def additions_section(forest: dict, additions: dict[str, dict], seeds: int) -> list[str]:
    """``mrssm-newelbo`` under the ``study`` preset against the same preset without one of the
    project's additions (``models.config.ADDITIONS``; ``additions``: the results by name), on
    the same folds and training seeds: what each addition alone buys (issue 24 item 4)."""
    from forestdata.models.config import ADDITIONS

    lines = [
        "Each addition alone: `mrssm-newelbo` under the `study` preset against the same preset "
        "with one addition taken out (the settings named), the same folds and training seeds "
        f"(the study's first; at least {seeds} a fold: the column seeds), 16 x 16 images. "
        "`study - without it` "
        "paired over folds (mm): **better** where the interval lies below 0 (the addition "
        "lowers the error), **worse** above, **tie** where it holds 0.",
    ]
    for h in ("3s", "1s"):
        rows = {name: faithful_rows(forest, res, h) for name, res in additions.items()}
        conds = list(dict.fromkeys(c for r in rows.values() for c, *_ in r))
        if not conds:
            continue
        lines += [
            "",
            f"Horizon {h}:",
            "",
            "| addition (taken out with) | seeds | " + " | ".join(conds) + " |",
            "|---|---|" + "---|" * len(conds),
        ]
        for name, r in rows.items():
            cells = {c: f"{_estimate(diff)} **{diff.verdict}**" for c, _, _, diff in r}
            settings = ", ".join(f"`{k}` {_setting(v)}" for k, v in ADDITIONS[name].items())
            n = entry(additions[name], "mrssm-newelbo", "all", h) or {}
            lines.append(
                f"| {name} ({settings}) | {n.get('seeds', '-')} | "
                + " | ".join(cells.get(c, "") for c in conds)
                + " |"
            )
    return lines


def _setting(value: Any) -> str:
    """A setting's value in a table: ``all 1.0`` for a dict of one value."""
    if isinstance(value, dict) and len(set(value.values())) == 1:
        return f"all {next(iter(value.values()))}"
    return str(value).lower() if isinstance(value, bool) else str(value)


def _span(est) -> str:
    """``0.087 [0.080, 0.095]`` of an estimate in m."""
    if math.isnan(est.low):
        return _f(est.value)
    return f"{est.value:.3f} [{est.low:.3f}, {est.high:.3f}]"


def ceiling_section(res: dict) -> list[str]:
    h = "3s"
    if "gbm" not in res["models"] and "gbm-truth" not in res["models"]:
        return ["The ceiling's models (`gbm`, `gbm-truth`) were not run at this scale."]
    control = headline(res, "control", "all", h)
    rows = [
        ("ridge", "linear, commands + proprioception + heightmap and camera summaries"),
        ("gbm", "gradient boosting on the same inputs"),
        ("gbm-truth", "the same, also fed the simulator's truth (an oracle)"),
    ]
    lines = ["| model | inputs | 3 s headline | ratio to control |", "|---|---|---|---|"]
    for m, label in rows:
        v = headline(res, m, "all", h)
        lines.append(f"| {m} | {label} | {_f(v)} | {_f(v / control, 2)}x |")
    truth = headline(res, "gbm-truth", "all", h) / control
    if not math.isnan(truth):
        lines += ["", _ceiling_sentence(res, truth, control, h)]
    return lines


def _ceiling_sentence(res: dict, truth: float, control: float, h: str) -> str:
    """What the oracle's ratio says, and whether a model beat it (then the oracle is not the
    ceiling, and the best model measured bounds it instead)."""
    ratios = {m: headline(res, m, "all", h) / control for m in res["models"] if m != "control"}
    best, low = min(((m, r) for m, r in ratios.items() if not math.isnan(r)), key=lambda x: x[1])
    text = f"The oracle reaches {truth:.2f}x `control`."
    if best != "gbm-truth" and low < truth:
        text += (
            f" It is not the ceiling: `{best}` is lower, {low:.2f}x, so the data allow at "
            "least that."
        )
    if min(low, truth) <= 0.5:
        return text + " That is within the paper's 0.5x: the data allow the paper's ratio."
    return text + (
        f" No model measured here reaches the paper's 0.5x (the closest: `{best}`, "
        f"{low:.2f}x). Either the simulator's traction is not observable enough, or every "
        "model here misses part of it (issue 13, item 3)."
    )


def _copy_figure(src: Path, figures: Path, name: str) -> str | None:
    if not src.is_file():
        return None
    figures.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, figures / name)
    return str(FIGURES / name)


def _model_figures(work: Path, figures: Path) -> list[str]:
    """Predicted vs measured velocity, and images decoded from a vision-only state: fold 0's
    ``mrssm-newelbo`` on its held-out trajectory."""
    from forestdata.loader import load_episodes
    from forestdata.models.data import episode_window
    from forestdata.models.predictor import is_model_folder, load_model
    from forestdata.models.report import plot_decoded_images, plot_velocity_predictions

    folders = sorted((work / "eval" / "folds").glob("0-*/mrssm-newelbo"))
    if not folders or not is_model_folder(folders[0]):
        return []
    held = folders[0].parent.name.split("-", 1)[1]
    ds = load_episodes(work / "dataset")
    episodes = ds.select(trajectories=[held])
    window = episode_window(ds, episodes[0])
    model = load_model(folders[0], device="cpu")
    figures.mkdir(parents=True, exist_ok=True)
    out = []
    for cond, tag in ((None, "all"), (("camera",), "vision")):
        name = f"{work.name}_velocity_{tag}.png"
        kwargs = {} if cond is None else {"condition": cond}
        plot_velocity_predictions(model, window, figures / name, horizon=30, **kwargs)
        out.append(f"![{tag}: 3 s predictions]({FIGURES / name})")
    name = f"{work.name}_decoded_vision.png"
    plot_decoded_images(model, window, figures / name, condition=("camera",))
    out.append(f"![decoded from a vision-only state]({FIGURES / name})")
    return out


def roles_section(sc) -> list[str]:
    """The data roles (``forestdata/roles.py``) and the role of each study's data at this
    scale: the verdicts below stand only where the evaluated data are test data."""
    from forestdata.roles import DEVELOPMENT_SEEDS, SPENT, TEST_SEEDS, TEST_USE

    dev = f"{DEVELOPMENT_SEEDS.start}-{DEVELOPMENT_SEEDS.stop - 1}"
    lines = [
        f"- **Development data**: every simulated data set at seeds {dev}. Every preset knob "
        "was chosen on development data: the `study` preset on maple-grove seed 0 (8 x 3 min, "
        "fold 0 and 8-fold runs; `model.command_residual` on seed 40, 4 x 2 min), the "
        "terrain-transitions site on seed 0, the conversion "
        "profile on the benchmarks' bags (seeds 1, 3-6, 11, 21); the knob-by-knob list with "
        "its data is [presets.md](presets.md). The sites a study only trains on (hemlock-ridge, "
        "spruce-bog) are development data too: they never enter a verdict.",
        f"- **Test data**: seeds {TEST_SEEDS[0]}-{TEST_SEEDS[-1]}, chosen on 2026-12-24 before "
        "any run on them; no knob is chosen on them. Spent: "
        + ", ".join(f"{s} (`{sc_}` scale, {st} study)" for (sc_, st), s in TEST_USE.items())
        + "; before: "
        + ", ".join(f"{s} ({what})" for s, what in SPENT.items())
        + ".",
        "",
        "| study | evaluated site | seed | data role |",
        "|---|---|---|---|",
    ]
    for study in (sc.simulation, sc.forest):
        lines.append(f"| {study.name} | {study.eval_site} | {study.seed} | {study.role} |")
    if any(s.role != "test" for s in (sc.simulation, sc.forest)):
        lines += ["", "A study on development data shows what the code does; its targets are "
                  "not verdicts (a knob was chosen on those data)."]  # fmt: skip
    return lines


def _data_lines(out: Path, sc) -> list[str]:
    from forestdata.info import read_metadata

    lines = ["| study | site | trajectories | minutes | frames |", "|---|---|---|---|---|"]
    for study in (sc.simulation, sc.forest):
        root = out / study.name / "dataset"
        if not (root / "meta" / "info.json").is_file():
            continue
        eps = read_metadata(root)["episodes"]
        for site in study.data:
            mine = [e for e in eps if e["site"] == site]
            frames = sum(int(e["num_frames"]) for e in mine)
            trajs = len({e["trajectory"] for e in mine})
            lines.append(f"| {study.name} | {site} | {trajs} | {frames / 600:.1f} | {frames} |")
    return lines


def write_results(
    out: Path,
    scale: str,
    sc,
    found: dict[str, dict[str, Any]],
    seconds: dict[str, float],
    path: Path,
) -> Path:
    """Write ``path`` (markdown) and its figures from the studies' collected results;
    ``sc``: the ``reproduce.Scale`` named ``scale`` that produced them."""
    path = Path(path)
    figures = path.parent / FIGURES
    lines = [
        "# Results: the paper's two findings on simulated, converted data",
        "",
        f"Written by `forestdata reproduce {out} --scale {scale}` (`make reproduce` runs "
        f"`--scale paper`) at commit `{commit()}`, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, on "
        f"{machine()}. Preset `{sc.preset}`, {sc.steps or 'the preset'} training steps per "
        f"learned model and fold, a start every {sc.stride} frames scored, lidar column step "
        f"{sc.lidar_column_step}, {sc.seeds} training seed(s) per learned model and fold. "
        "Numbers are headlines: the average over leave-one-trajectory-out folds of the median "
        "final translation error (m; a fold's seeds averaged), with 95 % intervals (an "
        "expanded percentile bootstrap over folds, the seeds inside: `models/stats.py`). With "
        "F folds no bootstrap interval covers more than 1 - 2^(1-F) (4 folds: 87.5 %). The "
        "models read the causal velocities `observation.velocity.*` (the forward lidar-IMU "
        "filter: what the robot has online); the smoothed labels `label.velocity.*` are their "
        "training targets and the poses `pose.*` the scoring reference.",
        "",
        "## Data roles",
        "",
        *roles_section(sc),
        "",
        "## Data and wall time",
        "",
        *_data_lines(out, sc),
        "",
        "| stage | wall time (min) |",
        "|---|---|",
        *[f"| {k} | {v / 60:.1f} |" for k, v in seconds.items()],
        f"| total | {sum(seconds.values()) / 60:.1f} |",
    ]
    if "simulation" in found:
        res = found["simulation"]
        lines += [
            "",
            "## 1. Simulation study: terrain transitions (horizon 1 s)",
            "",
            f"Site `{sc.simulation.eval_site}`, {_role(sc.simulation)}, folds: "
            + ", ".join(f["trajectory"] for f in res["folds"])
            + ". A window is `ahead` when the terrain class under the robot (`truth.terrain`) "
            "changes inside its horizon (proprioception up to the start cannot know the class "
            "ahead), `behind` when it changed within the horizon before the start, `steady` "
            "otherwise.",
            "",
            *simulation_section(res),
        ]
        for split in SPLITS:
            ref = _copy_figure(
                out / "simulation" / "eval" / f"violin_1s_{split}.png",
                figures,
                f"simulation_violin_1s_{split}.png",
            )
            if ref:
                lines += ["", f"![1 s errors, {split} windows]({ref})"]
    else:
        lines += ["", "## 1. Simulation study", "",
                  f"Not run in this folder: `forestdata reproduce {out} --scale {scale} --study "
                  "simulation` runs it."]  # fmt: skip
    if "forest" in found:
        res = found["forest"]
        lines += [
            "",
            "## 2. Forest study (maple-grove, leave-one-trajectory-out)",
            "",
            f"{_role(sc.forest).capitalize()}. Folds: "
            + ", ".join(f["trajectory"] for f in res["folds"])
            + ".",
            *forest_section(res),
        ]
        for h in ("3s", "1s"):
            ref = _copy_figure(
                out / "forest" / "eval" / f"violin_{h}.png", figures, f"forest_violin_{h}.png"
            )
            if ref:
                lines += ["", f"![{h} errors per model and condition]({ref})"]
        lines += ["", *_model_figures(out / "forest", figures)]
        lines += ["", "## 3. The ceiling", "", *ceiling_section(res)]
        lines += ["", "## 4. The paper-faithful configuration beside the `study` preset"]
        if "faithful" not in found and "additions" not in found:
            lines += ["", f"Not run in this work folder: `forestdata reproduce {out} --scale "
                      f"{scale} --study faithful --study additions` adds it (about two hours "
                      "on 2 cores at the `evidence` scale)."]  # fmt: skip
        if "faithful" in found:
            lines += ["", *faithful_section(res, found["faithful"], sc.faithful_seeds)]
        if "additions" in found:
            lines += ["", *additions_section(res, found["additions"], sc.faithful_seeds)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    summary = path.with_name(path.stem + "-summary.md")
    summary.write_text("\n".join(summary_lines(scale, sc, found, path)) + "\n")
    return path


def _role(study) -> str:
    """``test data (seed 1000)`` or ``development data (seed 0: not a verdict)``."""
    note = "" if study.role == "test" else ": not a verdict"
    return f"{study.role} data (seed {study.seed}{note})"


#: The most lines of the README's results summary.
SUMMARY_LINES = 30


def summary_lines(scale: str, sc, found: dict[str, dict[str, Any]], path: Path) -> list[str]:
    """The README's results (at most ``SUMMARY_LINES`` lines): the forest headline with its
    interval, the paper's comparisons' verdicts, the anticipation verdict; a link to
    ``path``."""
    lines = [
        f"Results of `forestdata reproduce --scale {scale}` ({sc.seeds} training seed(s), "
        f"95 % intervals over folds); the tables: [{path.name}]({path.name}).",
    ]
    if "forest" in found:
        res, h = found["forest"], "3s"
        lines += ["", f"Forest, maple-grove, {_role(sc.forest)}, 3 s:", "",
                  "| model | all modalities (m) | ratio to `control` | worst fold |",
                  "|---|---|---|---|"]  # fmt: skip
        control = headline(res, "control", "all", h)
        for m in (
            "control",
            "ridge",
            "rssm-concat",
            "rssm-concat-matched",
            "mrssm-mvae",
            "mrssm-newelbo",
        ):
            e = entry(res, m, "all", h)
            if e is not None:
                worst = e.get("worst_fold_ratio")
                lines.append(f"| {m} | {_interval(e)} | {e['headline_median'] / control:.2f}x "
                             f"| {'-' if worst is None else f'{worst:.2f}x'} |")  # fmt: skip
        rows = forest_rows(res, h) if math.isfinite(control) else []
        if rows:
            lines += ["", "| the paper's comparison | measured | verdict |", "|---|---|---|"]
            lines += [f"| {r.label} | {_estimate(r.estimate, 'x' if r.ratio else 'mm')} "
                      f"| {r.verdict} |" for r in rows]  # fmt: skip
    if "forest" in found and "faithful" in found:
        for cond, ours, theirs, diff in faithful_rows(found["forest"], found["faithful"], "3s")[:1]:
            lines += ["", f"The paper-faithful preset (64 x 64 images, the paper's ELBO terms), "
                      f"{cond}, 3 s: {_f(theirs.value)} m against the `study` preset's "
                      f"{_f(ours.value)} m on the same seed(s): `study - faithful` "
                      f"{_estimate(diff)}, {diff.verdict} "
                      f"({FAITHFUL_VERDICTS[diff.verdict]})."]  # fmt: skip
    if "simulation" in found:
        for ratio_row, diff_row in anticipation_rows(found["simulation"], "1s", "ahead")[:1]:
            lines += ["", f"Anticipation at 1 s where the terrain changes ahead, "
                      f"{_role(sc.simulation)}: "
                      f"{ratio_row.label} lower by {_gain(ratio_row.estimate)} "
                      f"({diff_row.verdict}; target {100 * ANTICIPATION_GAIN:.0f} %: "
                      f"{_verdict(anticipation_met(ratio_row, diff_row))})."]  # fmt: skip
    if len(lines) > SUMMARY_LINES:
        lines = [*lines[: SUMMARY_LINES - 1], f"(more in [{path.name}]({path.as_posix()}))"]
    return lines


def machine() -> str:
    """The machine line of the results (CPU, cores, memory, GPU)."""
    import torch

    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{platform.machine()}, {os.cpu_count()} cores, {mem:.0f} GiB, {gpu}"


def commit() -> str:
    """The project's git commit (``unknown`` outside a checkout), ``+dirty`` when modified."""
    root = Path(__file__).resolve().parents[1]
    try:
        git = ["git", "-C", str(root)]
        run = {"capture_output": True, "text": True, "check": True}
        head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "-uno"], **run).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")
