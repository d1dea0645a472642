"""The label summary at the end of ``convert``: what each trajectory kept, and why it lost the rest.

Per trajectory (from its cache's ``episode.json``): the fraction of frames holding each
modality (``quality.available_fraction``; velocity: linear and angular share their flag), of
valid poses, and the frames that lost their velocity label per reason
(``quality.velocity_lost``, ``labels.velocity_lost``):

- ``jump``: the lidar odometry moved faster than ``odometry.max_speed`` or turned faster than
  ``odometry.max_rate`` between two scans (the limits used: ``settings.failure_detector``);
- ``gyro``: its yaw rate disagreed with the gyro's by more than
  ``odometry.max_gyro_disagreement``;
- ``wheel``: its forward speed exceeded the wheel odometry's by more than
  ``odometry.max_wheel_disagreement``;
- ``gate``: the label smoother's innovation gate (``labels.gate``) rejected the scan's position;
- ``gap``: scans further apart than ``lidar_timeout`` (a lidar dropout).

A trajectory that keeps under ``MIN_VELOCITY_KEPT`` (90 %) of its velocity labels (of the
frames that can hold one: all but the first) is a ``LabelLossWarning`` naming its bag, the
reason that took the most and the setting to change; ``convert --strict`` makes it a
``LabelLossError`` before anything is written.

Below the table, a line per trajectory whose measured motion is mostly standstill or
back-and-forth manoeuvres (``quality.motion``, ``forestdata.motion.motion_warnings``): data a
model learns little driving from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from forestdata.conversion.profile import Profile

from forestdata.errors import UserError
from forestdata.motion import motion_warnings

#: fraction of a trajectory's velocity labels under which ``convert`` warns
MIN_VELOCITY_KEPT = 0.9
#: the reasons a frame loses its velocity label, in the summary's order
REASONS = ("jump", "gyro", "wheel", "gate", "gap")


class LabelLossWarning(UserWarning):
    """A trajectory kept under 90 % of its velocity labels; says why and what to change."""


class LabelLossError(UserError, RuntimeError):
    """``convert --strict``: a trajectory kept under 90 % of its velocity labels."""


@dataclass
class TrajectoryLabels:
    """What one trajectory's episode holds (fractions of its frames)."""

    trajectory: str
    source: str  # the trajectory's first bag (path)
    frames: int
    available: dict[str, float]  # modality -> fraction of frames
    pose_valid: float  # fraction of frames
    velocity_kept: float  # fraction of the frames that can hold a velocity label
    lost: dict[str, int] = field(default_factory=dict)  # reason -> frames
    limits: dict = field(default_factory=dict)  # ``settings.failure_detector``
    speed: dict = field(default_factory=dict)  # ``quality.speed_m_s``: median, p95
    motion: dict = field(default_factory=dict)  # ``quality.motion`` (``forestdata.motion``)

    @property
    def short(self) -> bool:
        return self.velocity_kept < MIN_VELOCITY_KEPT


def trajectory_labels(meta: dict, bag_dir: Path | None = None) -> TrajectoryLabels:
    """The summary of one episode from its ``episode.json`` content; ``bag_dir``: the folder
    its ``source_paths`` (relative to BAG_DIR) are in, to name the bag by its path."""
    q, settings = meta["quality"], meta["settings"]
    available = q.get("available_fraction", {})
    source = (settings.get("source_paths") or [meta["sources"][0]["file"]])[0]
    return TrajectoryLabels(
        trajectory=meta["trajectory"],
        source=str(bag_dir.absolute() / source) if bag_dir is not None else source,
        frames=int(meta["num_frames"]),
        available=available,
        pose_valid=float(q["pose_valid_fraction"]),
        velocity_kept=float(q.get("velocity_kept_fraction", available.get("velocity_linear", 0))),
        lost=dict(q.get("velocity_lost", {})),
        limits=dict(settings.get("failure_detector", {})),
        speed=dict(q.get("speed_m_s", {})),
        motion=dict(q.get("motion", {})),
    )


def format_summary(summaries: list[TrajectoryLabels]) -> str:
    """The table ``convert`` prints: per trajectory the fraction of frames with each
    modality and a valid pose, and the frames whose velocity label was lost, per reason."""
    lines = [
        "labels: fraction of frames with each (velocity: of the frames after the first); "
        "frames that lost their velocity label, by reason",
        f"  {'trajectory':24s} {'frames':>6s} {'velocity':>8s} {'imu':>6s} {'lidar':>6s} "
        f"{'camera':>6s} {'pose':>6s}  lost",
    ]
    for s in summaries:
        lost = ", ".join(f"{r} {s.lost[r]}" for r in REASONS if s.lost.get(r)) or "none"
        a = s.available
        lines.append(
            f"  {s.trajectory:24s} {s.frames:6d} {s.velocity_kept:8.3f} {a.get('imu', 0):6.3f} "
            f"{a.get('lidar', 0):6.3f} {a.get('camera', 0):6.3f} {s.pose_valid:6.3f}  {lost}"
            + ("  << under 90 %" if s.short else "")
        )
    for s in summaries:
        lines += [f"  motion: {s.trajectory}: {w}" for w in motion_warnings(s.motion)]
    return "\n".join(lines)


def _limit_origin(limits: dict, key: str, by_key: str, unit: str) -> str:
    """Where a detector limit came from, in words."""
    origin = limits.get(f"{key}_from")
    if origin == "profile":
        return "set in the profile"
    if origin == "bag":
        by = " and ".join(limits.get(by_key, []))
        return f"1.5 x the bag's {by}"
    measured = limits.get(key.replace("max_", "measured_"))
    if measured is None:
        what = "command or wheel odometry" if key == "max_speed" else "command or IMU"
        return f"the default: the bag has no {what} to measure the robot by"
    return f"the default: the bag's fastest is {measured:.2g} {unit}"


def loss_explanation(s: TrajectoryLabels, profile: Profile) -> str:
    """Why ``s`` lost its velocity labels and what to change: the reason that took the most
    frames, with its setting."""
    reason = max(REASONS, key=lambda r: s.lost.get(r, 0))
    n = s.lost.get(reason, 0)
    head = (
        f"{s.source}: kept {100 * s.velocity_kept:.0f} % of its velocity labels "
        f"({n} of {max(s.frames - 1, 0)} frames lost to '{reason}')"
    )
    o = profile.odometry
    if reason == "jump":
        lim = s.limits
        speed = lim.get("max_speed", o.max_speed)
        rate = lim.get("max_rate", o.max_rate)
        seen = (
            f"; the robot moved at {s.speed['median']:.2g} m/s median, {s.speed['p95']:.2g} m/s "
            "at the 95th percentile"
            if s.speed
            else ""
        )
        why = (
            f": the lidar odometry moved faster than odometry.max_speed = {speed:g} m/s "
            f"({_limit_origin(lim, 'max_speed', 'measured_speed_by', 'm/s')}) or turned faster "
            f"than odometry.max_rate = {rate:g} rad/s "
            f"({_limit_origin(lim, 'max_rate', 'measured_rate_by', 'rad/s')}) between scans"
            f"{seen}; if the robot drives that fast, set odometry.max_speed (m/s) and "
            "odometry.max_rate (rad/s) in the profile to about 1.5 x its top speed and turn rate"
        )
    elif reason == "gyro":
        why = (
            ": the lidar odometry's yaw rate disagreed with the gyro's by more than "
            f"odometry.max_gyro_disagreement = {o.max_gyro_disagreement:g} rad/s; check the "
            "IMU's extrinsics (extrinsics.imu), or raise that setting"
        )
    elif reason == "wheel":
        why = (
            ": the lidar odometry's forward speed exceeded the wheel odometry's by more than "
            f"odometry.max_wheel_disagreement = {o.max_wheel_disagreement:g} m/s; check the "
            "wheel_odometry topic (its speed and sign), or raise that setting"
        )
    elif reason == "gate":
        why = (
            ": the label smoother's innovation gate rejected the scans' positions "
            f"(labels.gate = {profile.labels.gate:g} sigmas): the lidar odometry and the IMU "
            "disagree; check extrinsics.imu, or raise labels.gate"
        )
    else:
        why = (
            f": scans more than lidar_timeout = {profile.lidar_timeout:g} s apart (lidar "
            "dropouts; for a lidar slower than 4 Hz raise lidar_timeout)"
        )
    return head + why


def check_labels(summaries: list[TrajectoryLabels], profile: Profile, strict: bool) -> None:
    """A ``LabelLossWarning`` per trajectory under ``MIN_VELOCITY_KEPT``; with ``strict`` one
    ``LabelLossError`` naming them all instead."""
    import warnings

    short = [loss_explanation(s, profile) for s in summaries if s.short]
    if short and strict:
        raise LabelLossError(
            " | ".join(short) + f" (--strict: under {100 * MIN_VELOCITY_KEPT:.0f} % of the "
            "velocity labels is an error; nothing written)"
        )
    for text in short:
        warnings.warn(text, LabelLossWarning, stacklevel=3)
