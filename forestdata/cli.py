"""The ``forestdata`` command line: the one place that wires the parts together.

Each part keeps its commands in its own ``cli`` module (heavy imports inside the functions, so
``forestdata --help`` stays fast); this file registers them.
"""

from __future__ import annotations

from pathlib import Path

import typer

from forestdata import __version__

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

#: Errors that are the user's input, not a bug: shown as one line, exit status 2.
USER_ERRORS = (FileNotFoundError, FileExistsError, ValueError, KeyError, RuntimeError)


def run() -> None:
    """Console entry point: user errors become a one-line message, not a traceback."""
    import sys

    try:
        app()
    except USER_ERRORS as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        typer.echo(f"error: {msg}", err=True)
        sys.exit(2)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"forestdata {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """forestdata: multimodal episode datasets and a dynamics model zoo for off-road robots."""


@app.command()
def info(root: Path = typer.Argument(..., help="Dataset root (a LeRobot v3.0 dataset).")) -> None:
    """Summarise a dataset: episodes, sites, duration, availability, label quality."""
    from forestdata.info import summarize

    typer.echo(summarize(root))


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


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Output folder (resumable)."),
    site: str = typer.Option("maple-grove", "--site", help="Simulated site preset."),
    trajectories: int = typer.Option(4, "--trajectories", help="Trajectories (= LOO folds)."),
    minutes: float = typer.Option(1.0, "--minutes", help="Minutes per trajectory."),
    preset: str = typer.Option("study", "--preset", help="Model preset (tiny, study, paper)."),
    steps: int = typer.Option(400, "--steps", help="Training steps per model and fold."),
    jobs: int = typer.Option(
        2, "--jobs", help="Parallel processes (simulation, conversion, folds)."
    ),
) -> None:
    """The main job on the embedded default data: simulate -> convert -> train -> evaluate."""
    from forestdata.demo import run_demo

    run_demo(out, site, trajectories, minutes, preset=preset, steps=steps, jobs=jobs)
