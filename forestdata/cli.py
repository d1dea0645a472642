"""The ``forestdata`` command line: the one place that wires the parts together.

Each part keeps its commands in its own ``cli`` module (heavy imports inside the functions, so
``forestdata --help`` stays fast); this file registers them.
"""

from __future__ import annotations

from pathlib import Path

import typer

from forestdata import __version__

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

#: Set by the global ``--debug`` option: show the traceback of a user error too.
_DEBUG = {"on": False}


def run(args: list[str] | None = None) -> None:
    """Console entry point. A user error (``forestdata.errors``: the project's error classes,
    a missing or existing path) is one line on stderr, exit status 2; any other exception is a
    bug: its traceback, exit status 1. ``--debug`` shows the traceback of a user error too."""
    import sys

    from forestdata.errors import report

    _DEBUG["on"] = False
    try:
        app(args=args, prog_name="forestdata")
    except Exception as e:  # noqa: BLE001 - sorted into user error / bug by report()
        sys.exit(report(e, debug=_DEBUG["on"]))


def _version(value: bool) -> None:
    if value:
        typer.echo(f"forestdata {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(
        False, "--debug", help="Show the traceback of an input error too (exit status 2)."
    ),
) -> None:
    """forestdata: multimodal episode datasets and a dynamics model zoo for off-road robots."""
    _DEBUG["on"] = debug


@app.command()
def info(root: Path = typer.Argument(..., help="Dataset root (a LeRobot v3.0 dataset).")) -> None:
    """Summarise a dataset: episodes, sites, duration, availability, label quality."""
    from forestdata.info import summarize

    typer.echo(summarize(root))


@app.command()
def view(
    root: Path = typer.Argument(..., help="Dataset root (a LeRobot v3.0 dataset)."),
    episode: int = typer.Argument(..., help="Episode (trajectory) index, as `info` lists them."),
    out: Path = typer.Option(
        None, "--out", help="Video file: .mp4 or .gif (default: episode-EPISODE.mp4)."
    ),
    every: int = typer.Option(1, "--every", help="Render every K-th frame (real time kept)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """One video of an episode: camera, heightmap channels, commanded vs measured velocity."""
    from forestdata.view import render_episode

    path = render_episode(
        root, episode, out or Path(f"episode-{episode}.mp4"), every=every, progress=not quiet
    )
    typer.echo(f"wrote {path}")


# --- subcommands of the other parts: one registration line each ---
from forestdata.conversion import cli as conversion_cli  # noqa: E402

app.command("inspect")(conversion_cli.inspect)
app.command("convert")(conversion_cli.convert)
app.command("map")(conversion_cli.map)
from forestdata.simulator import cli as simulator_cli  # noqa: E402

app.command("simulate")(simulator_cli.simulate)
from forestdata.models import cli as models_cli  # noqa: E402

app.command("zoo")(models_cli.zoo)
app.command("train")(models_cli.train)
app.command("eval")(models_cli.eval)
app.command("push")(models_cli.push)


@app.command()
def reproduce(
    out: Path = typer.Argument(Path("reproduce-output"), help="Work folder (resumable)."),
    scale: str = typer.Option(
        "paper", "--scale", help="Data and training sizes: paper, evidence, session or small."
    ),
    results: Path = typer.Option(
        Path("docs/results.md"), "--results", help="Markdown written at the end."
    ),
    study: list[str] = typer.Option(
        ["simulation", "forest", "faithful", "additions"],
        "--study",
        help="Studies run (repeat): simulation, forest, faithful (the faithful preset on the "
        "forest study's folds, where the scale runs it), additions (the study preset without "
        "each of the project's additions alone, the same folds).",
    ),
    jobs: int = typer.Option(
        2, "--jobs", help="Parallel processes (simulation, conversion, folds)."
    ),
    steps: int = typer.Option(
        None,
        "--steps",
        help="Training steps per learned model and fold (default: the scale's; more with CUDA).",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """The paper's two experiments (terrain transitions; the forest study) -> docs/results.md."""
    from forestdata.reproduce import run_reproduce

    run_reproduce(out, scale, jobs, results, tuple(study), progress=not quiet, steps=steps)


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Output folder (resumable)."),
    site: str = typer.Option("maple-grove", "--site", help="Simulated site preset."),
    trajectories: int = typer.Option(4, "--trajectories", help="Trajectories simulated."),
    folds: int = typer.Option(
        2, "--folds", help="LOO folds evaluated: the first N trajectories held out in turn."
    ),
    models: str = typer.Option(
        "control,constant-velocity,ridge,mrssm-newelbo",
        "--models",
        help="Zoo entries, comma-separated (forestdata eval --help lists them).",
    ),
    minutes: float = typer.Option(1.0, "--minutes", help="Minutes per trajectory."),
    preset: str = typer.Option(
        "study", "--preset", help="Model preset (tiny, study, faithful, paper)."
    ),
    steps: int = typer.Option(400, "--steps", help="Training steps per model and fold."),
    jobs: int = typer.Option(
        2, "--jobs", help="Parallel processes (simulation, conversion, folds)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """The main job on the embedded default data: simulate -> convert -> train -> evaluate."""
    from forestdata.demo import run_demo

    run_demo(
        out,
        site,
        trajectories,
        minutes,
        preset=preset,
        steps=steps,
        jobs=jobs,
        models=tuple(m.strip() for m in models.split(",") if m.strip()),
        folds=folds,
        progress=not quiet,
    )


@app.command()
def drive(
    model: str = typer.Option(
        ..., "--model", help="A trained model folder (any learned entry) or 'control'."
    ),
    site: str = typer.Option("terrain-transitions", "--site", help="Simulated site preset."),
    out: Path = typer.Option(..., "--out", help="Output folder: bag/, drive.png, metrics.json."),
    path: Path = typer.Option(
        None, "--path", help="Reference path file: rows 'x, y' in m, map frame (default: seed's)."
    ),
    seconds: float = typer.Option(60.0, "--seconds", help="Longest drive, s of simulated time."),
    seed: int = typer.Option(0, "--seed", help="Start, default path and the planner's noise."),
    condition: str = typer.Option(
        "all", "--condition", help="Modalities the model reads (all, proprioception, vision...)."
    ),
    candidates: int = typer.Option(512, "--candidates", help="MPPI candidates per step."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace OUT's files."),
) -> None:
    """Closed loop in the simulator: the model plans the robot's commands (MPPI, 3 s, 10 Hz)."""
    from forestdata.drive import drive as run_drive
    from forestdata.planning import PlannerSettings

    result = run_drive(
        model,
        site,
        out,
        path_file=path,
        seconds=seconds,
        seed=seed,
        condition=condition,
        settings=PlannerSettings(candidates=candidates),
        overwrite=overwrite,
    )
    goal = f"goal in {result.time_to_goal_s:.1f} s" if result.reached_goal else "goal not reached"
    typer.echo(
        f"{out}: {goal}; cross-track median {result.cross_track_median_m:.2f} m, "
        f"p95 {result.cross_track_p95_m:.2f} m; {result.collisions} collision(s), "
        f"{result.stalls} stall(s); planning {result.latency_median_ms:.0f} ms a step (median)"
    )
