"""``docs/results.md``: the reproduction's numbers beside the paper's, the targets met or missed.

Written by ``forestdata reproduce`` (``forestdata/reproduce.py``) from the collected
leave-one-trajectory-out results of its two studies. Every number is a headline: the average
over folds of the median final translation error (m), or its ratio to ``control``.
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

#: The paper's anchors (``shared/design/method.md``, results): median final translation error.
PAPER = {
    "forest_3s_newelbo_m": 0.113,
    "forest_3s_control_m": 0.236,
    "forest_ratio": 0.48,
    "transition_gain": 0.40,
}

FIGURES = Path("figures") / "results"


def headline(results: dict, model: str, cond: str, h: str, split: str | None = None) -> float:
    """The headline of ``model`` under ``cond`` at horizon ``h`` (``split``: ``transition`` or
    ``steady`` windows only); NaN when not evaluated."""
    try:
        r = results["models"][model][cond][h]
        return float(r["splits"][split]["headline_median"] if split else r["headline_median"])
    except KeyError:
        return math.nan


def _f(x: float, digits: int = 3) -> str:
    return "-" if math.isnan(x) else f"{x:.{digits}f}"


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**missed**")


def _cmp(a: float, b: float, op) -> bool | None:
    return None if math.isnan(a) or math.isnan(b) else bool(op(a, b))


def _lt(a: float, b: float) -> bool | None:
    return _cmp(a, b, lambda x, y: x < y)


def _lower(gain: float) -> str:
    """A relative gain (1 - ours / reference) in words: "12 % lower" or "3 % higher"."""
    if math.isnan(gain):
        return "-"
    return f"{_f(100 * gain, 0)} % lower" if gain >= 0 else f"{_f(-100 * gain, 0)} % higher"


def simulation_section(res: dict) -> list[str]:
    h = "1s"
    rows = [
        ("mrssm-newelbo", "all", "all modalities"),
        ("mrssm-newelbo", "proprioception", "proprioception only (removed at test time)"),
        ("mrssm-newelbo-proprio", "all", "proprioception only (trained on it)"),
        ("control", "all", "the commands"),
        ("ridge", "all", "all modalities"),
        ("ridge", "proprioception", "proprioception only"),
        ("gbm", "all", "all modalities"),
        ("gbm-truth", "all", "all modalities and the true terrain ahead (an oracle)"),
    ]
    lines = [
        "| model | condition | transitions | n | steady | n |",
        "|---|---|---|---|---|---|",
    ]
    for model, cond, label in rows:
        if model not in res["models"]:
            continue
        r = res["models"][model][cond][h].get("splits", {})
        cells = [
            f"{_f(r[s]['headline_median'])} | {r[s]['pooled']['n']}" if s in r else "- | 0"
            for s in ("transition", "steady")
        ]
        lines.append(f"| {model} | {label} | " + " | ".join(cells) + " |")
    all_tr = headline(res, "mrssm-newelbo", "all", h, "transition")
    all_st = headline(res, "mrssm-newelbo", "all", h, "steady")
    lines += ["", "| target (the paper) | reference | measured | verdict |", "|---|---|---|---|"]
    for model, cond, label in rows[1:3]:
        ref_tr = headline(res, model, cond, h, "transition")
        ref_st = headline(res, model, cond, h, "steady")
        gain = 1 - all_tr / ref_tr if ref_tr else math.nan
        ok = None if math.isnan(gain) else gain >= PAPER["transition_gain"]
        lines.append(
            f"| transitions: all modalities >= 40 % below proprioception | {label} "
            f"| {_lower(gain)} | {_verdict(ok)} |"
        )
        lines.append(
            f"| steady windows: all modalities no worse | {label} | {_f(all_st)} vs "
            f"{_f(ref_st)} m | {_verdict(_cmp(all_st, ref_st, lambda a, b: a <= b))} |"
        )
    oracle = headline(res, "gbm-truth", "all", h, "transition")
    proprio = headline(res, "ridge", "proprioception", h, "transition")
    if not (math.isnan(oracle) or math.isnan(proprio)):
        gain = 1 - oracle / proprio
        lines += [
            "",
            f"The ceiling at transitions: `gbm-truth`, fed the true terrain class under the robot "
            f"and ahead, is {_f(oracle)} m against {_f(proprio)} m for `ridge` on "
            f"proprioception only: {_lower(gain)}, "
            + (
                "so the data allow the paper's 40 %."
                if gain >= PAPER["transition_gain"]
                else "short of the paper's 40 % even with the terrain known: on these data "
                "the terrain ahead does not explain enough of the motion at transitions."
            ),
        ]
    return lines


def forest_section(res: dict) -> list[str]:
    models = list(res["models"])
    conds = list(dict.fromkeys(c for m in res["models"].values() for c in m))
    evaluated = {h for m in res["models"].values() for c in m.values() for h in c}
    lines: list[str] = []
    for h in [h for h in ("3s", "1s") if h in evaluated]:
        control = headline(res, "control", "all", h)
        lines += [
            "",
            f"Horizon {h}: headline (m), and its ratio to `control` ({_f(control)} m).",
            "",
            "| model | " + " | ".join(conds) + " |",
            "|---|" + "---|" * len(conds),
        ]
        for m in models:
            cells = []
            for c in conds:
                v = headline(res, m, c, h)
                cells.append("" if math.isnan(v) else f"{_f(v)} ({_f(v / control, 2)}x)")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    h = "3s"
    if h not in evaluated:
        return [*lines, "", "The paper's targets are at 3 s, which this run did not evaluate."]
    control = headline(res, "control", "all", h)
    new_all = headline(res, "mrssm-newelbo", "all", h)
    lines += ["", "| target (the paper, 3 s) | measured | verdict |", "|---|---|---|"]
    ratio = new_all / control
    lines.append(
        f"| `mrssm-newelbo` all <= 0.5x `control` (paper {PAPER['forest_ratio']}x: "
        f"{100 * PAPER['forest_3s_newelbo_m']:.1f} vs {100 * PAPER['forest_3s_control_m']:.1f} "
        f"cm) | {_f(ratio, 2)}x ({_f(new_all)} vs {_f(control)} m) "
        f"| {_verdict(None if math.isnan(ratio) else ratio <= 0.5)} |"
    )
    for c in ("vision", "proprioception"):
        v = headline(res, "mrssm-newelbo", c, h)
        for ref, rc in (("control", "all"), ("constant-velocity", "all"), ("ridge", c)):
            r = headline(res, ref, rc, h)
            lines.append(
                f"| `mrssm-newelbo` {c} only below `{ref}` ({rc}) | {_f(v)} vs {_f(r)} m "
                f"| {_verdict(_lt(v, r))} |"
            )
    for c in conds:
        a, b = headline(res, "mrssm-newelbo", c, h), headline(res, "mrssm-mvae", c, h)
        lines.append(
            f"| {c}: `mrssm-newelbo` below `mrssm-mvae` | {_f(a)} vs {_f(b)} m "
            f"| {_verdict(_lt(a, b))} |"
        )
    concat = headline(res, "rssm-concat", "all", h)
    lines.append(
        f"| `rssm-concat` beside the MRSSM, all modalities (no target) | {_f(concat)} vs "
        f"{_f(new_all)} m | - |"
    )
    return lines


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
    from forestdata.roles import DEVELOPMENT_SEEDS, TEST_SEEDS, TEST_USE

    dev = f"{DEVELOPMENT_SEEDS.start}-{DEVELOPMENT_SEEDS.stop - 1}"
    lines = [
        f"- **Development data**: every simulated data set at seeds {dev}. Every preset knob "
        "was chosen on development data: the `study` preset on maple-grove seed 0 (8 x 3 min, "
        "fold 0 and 8-fold runs), the terrain-transitions site on seed 0, the conversion "
        "profile on the benchmarks' bags (seeds 1, 3-6, 11, 21); the knob-by-knob list with "
        "its data is [presets.md](presets.md). The sites a study only trains on (hemlock-ridge, "
        "spruce-bog) are development data too: they never enter a verdict.",
        f"- **Test data**: seeds {TEST_SEEDS[0]}-{TEST_SEEDS[-1]}, chosen on 2026-12-24 before "
        "any run on them; no knob is chosen on them. Spent: "
        + ", ".join(f"{s} (`{sc_}` scale, {st} study)" for (sc_, st), s in TEST_USE.items())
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
        f"{sc.lidar_column_step}. Numbers are headlines: the average over "
        "leave-one-trajectory-out folds of the median final translation error (m).",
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
            f"Site `{sc.simulation.eval_site}`, folds: "
            + ", ".join(f["trajectory"] for f in res["folds"])
            + ". A window is a transition when the terrain class under the robot "
            "(`truth.terrain`) changes inside its horizon.",
            "",
            *simulation_section(res),
        ]
        for split in ("transition", "steady"):
            ref = _copy_figure(
                out / "simulation" / "eval" / f"violin_1s_{split}.png",
                figures,
                f"simulation_violin_1s_{split}.png",
            )
            if ref:
                lines += ["", f"![1 s errors, {split} windows]({ref})"]
    if "forest" in found:
        res = found["forest"]
        lines += [
            "",
            "## 2. Forest study (maple-grove, leave-one-trajectory-out)",
            "",
            "Folds: " + ", ".join(f["trajectory"] for f in res["folds"]) + ".",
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
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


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
