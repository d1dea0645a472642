"""The failure detector's speed and rate limits (``odometry.scan_failures``' ``jump`` rule).

A scan interval whose lidar-odometry motion is faster than ``max_speed`` (m/s) or turns faster
than ``max_rate`` (rad/s) is a jump: a registration that slid or locked onto the wrong
structure. The limits have to fit the robot: a Husky drives 1 m/s, a Warthog-class forest
robot 2-5 m/s, a car more; a limit below the robot's speed throws away every label of the
drive (issue 28: a 4 m/s car against 3 m/s lost all of them).

``detector_limits`` takes each limit, in this order:

1. from the profile, where it sets one (``odometry.max_speed`` / ``max_rate``; ``null``, the
   default, leaves it to the next two);
2. from the bag, where it can tell: ``MARGIN`` (1.5) times the fastest the robot was commanded
   or measured to move, never below the default. Speed: the commands' forward speed and the
   wheel odometry's (``SPEED_QUANTILE`` of ``|v|``, each stream on its own: a few glitched
   samples do not raise it); rate: the commands' yaw rate and the gyro's rate (norm, base
   frame);
3. else the defaults, ``DEFAULT_MAX_SPEED`` 3 m/s and ``DEFAULT_MAX_RATE`` 3 rad/s (a Husky's
   1 m/s and 1 rad/s with room for the registration's noise).

The floor at the defaults keeps a slow robot's detector as it was (never stricter than 3 m/s,
3 rad/s). A lidar-only bag (no command, wheel odometry or IMU) has nothing to tell the
robot's speed by: the default holds, and a faster robot loses its labels to ``jump``, which
``convert``'s label summary then says (``summary``) with the setting to change.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: m/s and rad/s: the limits where neither the profile nor the bag gives one
DEFAULT_MAX_SPEED = 3.0
DEFAULT_MAX_RATE = 3.0
#: a bag-derived limit is this times the fastest commanded or measured motion
MARGIN = 1.5
#: the quantile of a stream's |speed| or |rate| taken as its fastest (robust to a few glitches)
SPEED_QUANTILE = 0.995


@dataclass(frozen=True)
class DetectorLimits:
    """The ``jump`` rule's limits, where each came from and what the bag measured."""

    max_speed: float  # m/s, faster lidar-odometry motion between scans is a jump
    max_rate: float  # rad/s, so is faster rotation
    max_speed_from: str  # "profile", "bag" or "default"
    max_rate_from: str
    # m/s, the fastest commanded or wheel-odometry forward speed (None: no such stream)
    measured_speed: float | None = None
    measured_speed_by: tuple[str, ...] = ()  # the streams measured
    # rad/s, the fastest commanded yaw rate or gyro rate (None: no such stream)
    measured_rate: float | None = None
    measured_rate_by: tuple[str, ...] = ()

    def record(self) -> dict:
        """Plain data for ``episode.json``'s ``settings.failure_detector``."""
        out = asdict(self)
        out["measured_speed_by"] = list(self.measured_speed_by)
        out["measured_rate_by"] = list(self.measured_rate_by)
        out["margin"] = MARGIN
        return out


def fastest(samples: dict[str, np.ndarray]) -> tuple[float | None, tuple[str, ...]]:
    """The fastest of the streams ``name -> (K,) |value|`` that hold finite samples (their
    ``SPEED_QUANTILE``), and which streams those were; ``(None, ())`` without any."""
    found = {}
    for name, values in samples.items():
        values = np.abs(np.asarray(values, dtype=np.float64))
        values = values[np.isfinite(values)]
        if len(values):
            found[name] = float(np.quantile(values, SPEED_QUANTILE))
    if not found:
        return None, ()
    return max(found.values()), tuple(found)


def _limit(given: float | None, measured: float | None, default: float) -> tuple[float, str]:
    """``(limit, where from)``: the profile's value, else ``MARGIN`` x the measured one (at
    least the default), else the default."""
    if given is not None:
        return float(given), "profile"
    if measured is not None and MARGIN * measured > default:
        return MARGIN * measured, "bag"
    return default, "default"


def detector_limits(
    max_speed: float | None,
    max_rate: float | None,
    command: np.ndarray | None = None,
    wheel_odometry: np.ndarray | None = None,
    gyro: np.ndarray | None = None,
) -> DetectorLimits:
    """The limits for a trajectory: the profile's ``max_speed`` (m/s) and ``max_rate``
    (rad/s) where not ``None``, else from the bag's streams (``command`` (K, 3) t, linear x
    m/s, angular z rad/s; ``wheel_odometry`` (K, 2) t, forward speed m/s; ``gyro`` (M, 3)
    rad/s, base frame; ``None``: not in the bag), else the defaults (the module's docstring)."""
    command = np.zeros((0, 3)) if command is None else command
    wheel_odometry = np.zeros((0, 2)) if wheel_odometry is None else wheel_odometry
    gyro = np.zeros((0, 3)) if gyro is None else gyro
    speed, speed_by = fastest({"command": command[:, 1], "wheel_odometry": wheel_odometry[:, 1]})
    rate, rate_by = fastest({"command": command[:, 2], "gyro": np.linalg.norm(gyro, axis=1)})
    speed_limit, speed_from = _limit(max_speed, speed, DEFAULT_MAX_SPEED)
    rate_limit, rate_from = _limit(max_rate, rate, DEFAULT_MAX_RATE)
    return DetectorLimits(
        speed_limit, rate_limit, speed_from, rate_from, speed, speed_by, rate, rate_by
    )
