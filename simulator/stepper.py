"""The simulated robot advanced one control period at a time under an external command (a
controller in the loop), with the sensor messages of each period.

The physics is ``robot.Motion`` (the steps of ``simulate_motion``) and the messages are
``simulate.MessageWriter``'s, sampled by the functions ``simulate_trajectory`` uses, so a bag
written here is what ``forestdata simulate`` would write for this motion (same topics, faults,
truth and terrain). What differs is only when things are computed:

- The random terms of the IMU and odometry messages and the fault plans are drawn up front for
  ``duration`` s, as ``simulate --minutes`` draws them for its duration; stepping past it is an
  error.
- A period's messages are those *logged* in ``[t, t + period)`` (the bag's log times: a lidar
  scan is logged at its end, so the scan that ends in the period; every other message at its
  own time). The sensors at the end of the period need the motion a few samples past it
  (central differences): it is integrated ``LOOKAHEAD`` steps ahead and taken back. That motion
  is already fixed by the commands given, as the controller applies a command one poll
  (``1 / CMD_RATE`` = 0.05 s) after it receives it.

Command timing: a ``step`` command is what the controller receives at its two polls in
``[t, t + period)`` (``t`` and ``t + 0.05`` s); the wheels follow it from ``t + 0.05`` s to
``t + period + 0.05`` s. The ``/cmd_vel`` messages are those polls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from forestdata.simulator import simulate as sim
from forestdata.simulator.bag import BagWriter, MessageEncoder
from forestdata.simulator.driver import CMD_RATE
from forestdata.simulator.robot import RATE, CommandSource, Motion, euler_to_matrix, free_start
from forestdata.simulator.terrain import TERRAIN_NAMES
from forestdata.simulator.world import SiteConfig, World, build_world, load_site

from forestdata.errors import InputError
from forestdata.geometry import matrix_to_quat
from forestdata.messages import RawMessage

PERIOD = 0.1  # s, the control period (the dataset's grid)
ROWS = int(round(PERIOD * RATE))  # physics steps per period
LOOKAHEAD = 8  # steps integrated past a period (the sensors need 3; exact under 10, one poll)
MARGIN = 24  # steps before a period the sensors' window keeps (a lidar scan ending in it)
STALL_WHEELS = 0.1  # m/s: wheels turning at least this ...
STALL_RATIO = 0.25  # ... and the body moving under this fraction of it: stalled


@dataclass
class Step:
    """What one control period produced. ``messages``: the sensor messages logged in the period
    in log order; truth at the end of the period: ``position`` (3,) m and ``orientation`` (4,)
    w,x,y,z of base_link in the map (world) frame, ``linear_velocity`` (3,) m/s and
    ``angular_velocity`` (3,) rad/s in base_link; ``terrain``: the class under the robot;
    ``collided``: the footprint touched a trunk in the period; ``stalled``: commanded to move,
    the wheels turning (>= ``STALL_WHEELS`` m/s) and the body moving under ``STALL_RATIO`` of
    what they say (against a trunk, spinning on a slope)."""

    messages: list[RawMessage]
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    terrain: str
    collided: bool
    stalled: bool


class _KeptMessages(MessageEncoder):
    """The writer ``MessageWriter`` writes to here: it keeps ``(topic, log time s, latched,
    bytes)`` of each message instead of writing a bag."""

    def __init__(self, fmt: str, topics: dict[str, str]) -> None:
        super().__init__(fmt, topics)
        self.kept: list[tuple[str, float, bool, bytes]] = []

    def write(
        self, topic: str, t: float, msg, latched: bool = False, raw: bytes | None = None
    ) -> int:
        data = raw if raw is not None else self.serialize(topic, msg)
        self.kept.append((topic, t, latched, data))
        return len(data)


def _check_start(world: World, start: tuple[float, float, float], radius: float) -> None:
    """An ``InputError`` unless ``start`` (x, y m, yaw rad) is finite, on the map and clear of
    the trunks by the footprint ``radius`` (m)."""
    x, y, yaw = (float(v) for v in start)
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise InputError(f"start pose {start} is not finite")
    size = world.size
    if not (0.0 <= x < size and 0.0 <= y < size):
        raise InputError(
            f"start position ({x:g}, {y:g}) m is off the map of site {world.site.name!r}: "
            f"x and y must be in [0, {size:g}) m"
        )
    near = world.trunks_near(x, y, radius + 2.0)
    for tx, ty, tr in world.trunks[near]:
        if math.hypot(x - tx, y - ty) < tr + radius:
            raise InputError(
                f"start position ({x:g}, {y:g}) m is inside the trunk at ({tx:.2f}, {ty:.2f}) m "
                f"(radius {tr:.2f} m, robot footprint {radius:g} m)"
            )


class SteppedSimulation:
    """The simulated robot at a site, advanced one control period at a time under an external
    command.

    ``site``: a preset name, a site YAML path or a ``SiteConfig``; ``seed``, ``index``: the
    random streams of trajectory ``index`` of ``forestdata simulate --seed`` (its start pose
    when ``start`` is None, its sensor noise, its bag stamps); ``start``: x, y (m, map frame),
    yaw (rad); ``settings``: formats, sensors and faults as for ``simulate`` (default:
    ``SimSettings(fmt=fmt)``); ``duration``: the most seconds that can be stepped (the noise
    and the fault plans are drawn for it)."""

    period: float = PERIOD

    def __init__(
        self,
        site: str | SiteConfig,
        seed: int = 0,
        start: tuple[float, float, float] | None = None,
        settings: sim.SimSettings | None = None,
        fmt: str = "ros1",
        *,
        index: int = 0,
        duration: float = 600.0,
    ) -> None:
        if settings is not None and fmt not in ("ros1", settings.fmt):
            raise InputError(f"format {fmt!r} differs from the settings' {settings.fmt!r}")
        s = settings or sim.SimSettings(fmt=fmt)
        if not (math.isfinite(duration) and duration >= PERIOD):
            raise InputError(f"duration must be at least one period ({PERIOD} s), not {duration}")
        cfg = site if isinstance(site, SiteConfig) else load_site(site)
        self._world = world = build_world(cfg)
        self._rngs = rngs = sim.trajectory_rngs(seed, cfg.name, index)
        motion_start = free_start(world, rngs["start"]) if start is None else tuple(start)
        self._motion = Motion(world, motion_start, CommandSource(fixed=self._held), capacity=0)
        _check_start(world, motion_start, self._motion.p.footprint_radius)
        self._start = np.asarray(motion_start, dtype=np.float64)
        self._n_steps = int(round(duration / PERIOD))
        duration = self._n_steps * PERIOD
        n_rows = int(round(duration * RATE)) + 1  # as simulate_motion
        every = int(round(RATE / CMD_RATE))
        polls = np.arange(0, n_rows, every) * (1.0 / RATE)  # the controller's poll times (s)
        times = sim.stream_times(duration, polls, s)
        self._times = times
        self._faults = sim.plan_faults(s.faults, times)
        self._noise = sim.draw_noise(times, rngs)
        self._events: list[list[tuple[float, int, str, int]]] = [[] for _ in range(self._n_steps)]
        for ev in sim.event_schedule(times):  # grouped by the period of their log time
            k = int(math.floor(ev[0] / PERIOD + 1e-6))
            if k < self._n_steps:
                self._events[k].append(ev)
        self._settings, self._stem = s, f"{cfg.name}_{index:02d}"
        self._kept = _KeptMessages(s.fmt, sim.bag_topics(s))
        t0 = sim.start_time(seed, index)
        self._out = sim.MessageWriter(self._kept, world, None, None, rngs, s, self._faults, t0)
        self._command = (0.0, 0.0)
        self._k = 0  # periods stepped
        self._track = np.zeros((n_rows + LOOKAHEAD, 3))  # wheel odometry's dead reckoning

    def _held(self, t: float) -> tuple[float, float]:
        return self._command

    @property
    def world(self) -> World:
        """The site's world: terrain classes, height, trunks (x, y, radius m)."""
        return self._world

    @property
    def name(self) -> str:
        """The trajectory's name, the stem of its bag (``SITE_INDEX``, as ``simulate``)."""
        return self._stem

    @property
    def clock_start(self) -> float:
        """The bag time (unix s) of time 0: a message stamped ``clock_start + t`` is of ``t``."""
        return float(self._out.t0)

    @property
    def start(self) -> np.ndarray:
        """The start pose: x, y (m, map frame), yaw (rad)."""
        return self._start.copy()

    @property
    def time(self) -> float:
        """Seconds since the start (``period`` times the steps taken)."""
        return self._k * PERIOD

    def step(self, command: tuple[float, float]) -> Step:
        """Advance one period under ``command`` = (linear m/s, angular rad/s), received by the
        controller over ``[t, t + period)`` (module docstring: its timing)."""
        v, w = _check_command(command)
        if self._k >= self._n_steps:
            raise InputError(
                f"the simulation lasts {self._n_steps * PERIOD:g} s; give SteppedSimulation a "
                "longer duration"
            )
        self._command = (v, w)
        motion, r_start = self._motion, self._k * ROWS
        motion.advance(ROWS)
        end = motion.look_ahead(LOOKAHEAD)
        r0 = max(0, r_start - MARGIN)
        traj = motion.trajectory(r0, end)
        track = self._dead_reckoning(r_start, end)
        events = self._events[self._k]
        self._out.traj = traj
        self._out.sig = self._signals(traj, track[r0:], events)
        n_kept = len(self._kept.kept)
        for t, _, kind, i in events:
            getattr(self._out, kind)(t, i)
        self._k += 1
        messages = [self._raw(m) for m in self._kept.kept[n_kept:]]
        return self._truth(traj, r0, r_start, messages)

    def _dead_reckoning(self, r_start: int, end: int) -> np.ndarray:
        """The odometry's dead reckoning (x, y, yaw) at rows ``0 .. end``: those from
        ``r_start`` on continue the stepped ones (the look-ahead rows are redone next period)."""
        before = None
        if r_start > 0:
            before = np.array([(r_start - 1) * (1.0 / RATE), *self._track[r_start - 1]])
        new_rows = self._motion.trajectory(r_start, end)
        self._track[r_start:end] = sim.dead_reckoning(new_rows, self._noise.odom.scale, before)
        return self._track[:end]

    def _signals(self, traj, track: np.ndarray, events) -> sim.Signals:
        """The sampled sensor values of the messages ``events`` over the window ``traj``."""
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        for _, _, kind, i in events:
            first.setdefault(kind, i)
            last[kind] = i
        rows = {k: slice(first.get(k, 0), last.get(k, -1) + 1) for k in sim.STREAMS}
        times = {k: v[rows[k]] for k, v in self._times.items()}
        noise = sim.Noise(self._noise.imu.rows(rows["imu"]), self._noise.odom.rows(rows["odom"]))
        signals = sim.sample_signals(traj, self._world, times, noise, track)
        signals.first = {k: r.start for k, r in rows.items()}
        return signals

    def _raw(self, kept: tuple[str, float, bool, bytes]) -> RawMessage:
        topic, t, _, data = kept
        stamp_ns = int(round((self._out.t0 + t) * 1e9))  # as BagWriter.write stores it
        return RawMessage(topic, stamp_ns, self._kept.topics[topic], bytes(data))

    def _truth(self, traj, r0: int, r_start: int, messages: list[RawMessage]) -> Step:
        """The step's truth at the end of the period (row ``r_start + ROWS`` of ``traj``, whose
        first row is ``r0``), from the trajectory as the truth messages are."""
        e = r_start + ROWS - r0
        rot = euler_to_matrix(traj.roll[e], traj.pitch[e], traj.yaw[e])
        lin = rot.T @ traj.velocity_world()[e]
        ang = traj.body_rates()[e]
        wl, wr, b_eff = traj.wheel_left[e], traj.wheel_right[e], traj.params.b_eff
        wheels = math.hypot(0.5 * (wl + wr), 0.5 * (wr - wl))  # m/s, wheel-implied
        body = math.hypot(lin[0], ang[2] * b_eff / 2)
        moving = self._command != (0.0, 0.0)
        return Step(
            messages=messages,
            position=traj.position()[e].copy(),
            orientation=matrix_to_quat(rot),
            linear_velocity=lin,
            angular_velocity=ang,
            terrain=TERRAIN_NAMES[int(traj.terrain[e])],
            collided=bool(traj.contact[r_start - r0 : e].any()),
            stalled=bool(moving and wheels >= STALL_WHEELS and body < STALL_RATIO * wheels),
        )

    def write_bag(self, out: Path) -> list[Path]:
        """Everything stepped so far as the bag(s) ``forestdata simulate`` writes into the
        folder ``out`` (same writer, topics, split and disk faults); returns their paths."""
        s = self._settings
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        writer = BagWriter(out, self._stem, s.fmt, self._kept.topics, s.split_seconds)
        for topic, t, latched, data in self._kept.kept:
            writer.write(topic, self._out.t0 + t, None, latched=latched, raw=data)
        paths = writer.close()
        for f in self._faults:
            f.finish(paths, self._rngs["lidar"])
        return paths


def _check_command(command) -> tuple[float, float]:
    """``command`` as (linear m/s, angular rad/s) floats, or an ``InputError``."""
    try:
        v, w = (float(c) for c in command)
    except (TypeError, ValueError) as err:
        raise InputError(f"a command is (linear m/s, angular rad/s), not {command!r}") from err
    if not (math.isfinite(v) and math.isfinite(w)):
        raise InputError(f"command {command!r} is not finite")
    return v, w
