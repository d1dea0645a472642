"""``forestdata simulate``: write simulated forest-robot bags (heavy imports inside)."""

from __future__ import annotations

import math
from pathlib import Path

import typer


def _window(text: str, option: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError as err:
        raise typer.BadParameter(f"{option} wants START:END in seconds, got {text!r}") from err
    if b <= a:
        raise typer.BadParameter(f"{option}: END must be after START in {text!r}")
    return a, b


def _sensor_values(texts: list[str], option: str) -> dict[str, float]:
    """``SENSOR=VALUE`` options (finite numbers) as ``{sensor: value}``."""
    out = {}
    for text in texts:
        name, _, value = text.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            out[name] = math.nan
        if not math.isfinite(out[name]):
            raise typer.BadParameter(f"{option} wants SENSOR=NUMBER, got {text!r}")
    return out


def _faults(
    dropout: list[str],
    night: list[str],
    blackout: list[str],
    truncate: bool,
    corrupt: bool,
    corrupt_blocks: int,
    absurd_stamp: bool,
    nan_imu: list[str],
    clock_offset: list[str],
    clock_drift: list[str],
) -> list:
    """The fault objects of the fault options (``simulator.faults.fault_list``)."""
    from forestdata.simulator.faults import Window, fault_list

    drops: dict[str, list[Window]] = {}
    for text in dropout:
        name, _, rest = text.partition(":")
        drops.setdefault(name, []).append(Window(*_window(rest, "--dropout")))

    def windows(texts: list[str], option: str) -> list[Window]:
        return [Window(*_window(t, option)) for t in texts]

    return fault_list(
        dropouts=drops,
        night=windows(night, "--night"),
        blackout=windows(blackout, "--blackout"),
        nan_imu=windows(nan_imu, "--nan-imu"),
        corrupt=corrupt,
        absurd_stamp=absurd_stamp,
        clock_offset=_sensor_values(clock_offset, "--clock-offset"),
        clock_drift=_sensor_values(clock_drift, "--clock-drift"),
        corrupt_blocks=corrupt_blocks,
        truncate=truncate,
    )


def simulate(
    out_dir: Path = typer.Argument(..., help="Output folder for the bags and sites.yaml."),
    site: str = typer.Option("maple-grove", help="Site preset name, or a site YAML file."),
    trajectories: int = typer.Option(None, help="Number of trajectories (default: the preset's)."),
    minutes: float = typer.Option(None, help="Minutes per trajectory (default: the preset's)."),
    seed: int = typer.Option(0, help="Random seed; the output is deterministic for a seed."),
    format: str = typer.Option(
        "ros1", "--format", help="ros1 (.bag), ros2 (MCAP folder) or ros2-sqlite3 (.db3 folder)."
    ),
    lidar: str = typer.Option("packets", help="packets (VelodyneScan) or pointcloud2."),
    split_seconds: float = typer.Option(None, help="Split ROS 1 bags every S seconds."),
    dropout: list[str] = typer.Option(
        [], help="Sensor dropout MODALITY:START:END (s), modality lidar|camera|imu|odom|cmd."
    ),
    night: list[str] = typer.Option([], help="Camera night window START:END (s)."),
    blackout: list[str] = typer.Option([], help="Camera blackout window START:END (s)."),
    truncate: bool = typer.Option(
        False, help="Fault: cut the last bag file short (mid-chunk, its index lost)."
    ),
    corrupt: bool = typer.Option(False, help="Fault: one corrupted lidar and camera message."),
    corrupt_blocks: int = typer.Option(
        0, help="Fault: overwrite N 4 KiB blocks of the bag file with random bytes."
    ),
    absurd_stamp: bool = typer.Option(
        False, help="Fault: one lidar scan and one IMU message stamped far in the future."
    ),
    nan_imu: list[str] = typer.Option(
        [], help="Fault: IMU messages with NaN rate and acceleration over START:END (s)."
    ),
    clock_offset: list[str] = typer.Option(
        [],
        help="Fault: SENSOR=S, seconds added to a sensor's header stamps (its own clock); "
        "sensor lidar|camera|imu|odom.",
    ),
    clock_drift: list[str] = typer.Option(
        [], help="Fault: SENSOR=RATE, a sensor's header clock drifting by RATE s per s."
    ),
    lidar_column_step: int = typer.Option(
        1, help="Cast every k-th lidar firing column only (fast, low-resolution tests)."
    ),
    first_index: int = typer.Option(0, help="Index of the first trajectory."),
    jobs: int = typer.Option(1, help="Trajectories simulated in parallel processes."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Simulate a forest robot (Husky + HDL-32E + camera + IMU) and write one bag per trajectory."""
    from forestdata.simulator.lidar import LidarSettings
    from forestdata.simulator.simulate import SimSettings, simulate_site

    # bad settings (InputError) end in forestdata.cli.run: one line, exit status 2
    faults = _faults(
        dropout, night, blackout, truncate, corrupt, corrupt_blocks, absurd_stamp, nan_imu,
        clock_offset, clock_drift,
    )  # fmt: skip
    settings = SimSettings(
        fmt=format,
        lidar_mode=lidar,
        split_seconds=split_seconds,
        lidar=LidarSettings(column_step=lidar_column_step),
        faults=faults,
    )
    paths = simulate_site(
        out_dir,
        site,
        trajectories,
        minutes,
        seed,
        settings,
        first_index=first_index,
        jobs=jobs,
        progress=not quiet,
    )
    for p in paths:
        typer.echo(str(p))
