"""A teleoperation-like driver: what a human with a joystick would command the robot.

Behaviours (each held for a few seconds, then another is drawn): cruise, curve, turn in place,
stop, short reverse; a site may change how often each is drawn (``behaviour_weights``) and how
long a stop lasts (``stop_seconds``). The stick is rate-limited (ramps), noisy and has a dead
band. Two overrides act on the true state: steer around trunks ahead, and steer back when near
the site border.

Un-sticking and escaping: too close to a trunk ahead, or without progress while pushing the
stick, the operator backs off (a short reverse, turning away). Those reactive rules alone can
loop: with a trunk between the robot and the site centre inside the border margin, the border
rule turns the robot back toward the centre (and the trunk) after every back-off or turn away,
and the robot rocks forward and back beside the trunk for minutes. An operator would not keep
trying: after ``ESCAPE_AFTER`` back-offs within ``ESCAPE_WINDOW`` s and ``ESCAPE_RADIUS`` m, or
after ``ESCAPE_TRYING`` s of trying to drive (a forward goal or a back-off) without getting
``ESCAPE_RADIUS`` m away from where that started, the driver *escapes*: it reverses further
(``ESCAPE_REVERSE`` s), turns in place to a free heading (no trunk in a corridor
``ESCAPE_CLEAR`` m long ahead; the free heading nearest to the site centre near the border, else
nearest to the way it came, and at least ``ESCAPE_MIN_TURN`` rad from the heading that failed),
and drives ``ESCAPE_DRIVE`` m along it with the border rule suspended. Deciding on an escape
draws no random numbers, so a drive that never needs one is unchanged.
Commands are produced at ``CMD_RATE`` Hz (the ``/cmd_vel`` rate).
"""

from __future__ import annotations

import math

import numpy as np
from forestdata.simulator.world import BEHAVIOURS, World, behaviour_probabilities

CMD_RATE = 20.0  # Hz
MAX_LINEAR = 1.0  # m/s, Husky top speed
MAX_ANGULAR = 1.2  # rad/s
LINEAR_RAMP = 0.8  # m/s^2, how fast the operator moves the stick
ANGULAR_RAMP = 2.0  # rad/s^2
BORDER_MARGIN = 7.0  # m: inside this of the site border, steer back toward the centre
ESCAPE_AFTER = 3  # back-offs ...
ESCAPE_WINDOW = 30.0  # s ... within this time ...
ESCAPE_RADIUS = 2.0  # m ... and this distance of the first of them start an escape
ESCAPE_TRYING = 15.0  # s of trying to drive within ESCAPE_RADIUS of one point start one too
ESCAPE_REVERSE = 2.0  # s of reversing at ESCAPE_REVERSE_SPEED
ESCAPE_REVERSE_SPEED = 0.3  # m/s
ESCAPE_CLEAR = 3.0  # m: no trunk within this ahead (and the robot's corridor) on the new heading
ESCAPE_MIN_TURN = math.radians(60.0)  # rad from the heading that failed
ESCAPE_DRIVE = 3.0  # m along the new heading
ESCAPE_SPEED = 0.5  # m/s
ESCAPE_TIMEOUT = 12.0  # s: the turn and the drive give up after this
HEADINGS = np.radians(np.arange(0.0, 360.0, 15.0))  # candidate escape headings (world, rad)


class TeleopDriver:
    """Stateful command generator; call :meth:`command` once per command period."""

    def __init__(self, world: World, rng: np.random.Generator) -> None:
        self.world = world
        self.rng = rng
        site = world.site
        self.cruise = site.cruise_speed
        self.turn = site.turn_rate
        self.behaviour_p = behaviour_probabilities(site.behaviour_weights)
        self.stop_seconds = site.stop_seconds  # (min, max) s a stop is held
        self.v = 0.0
        self.w = 0.0
        self.goal = (0.0, 0.0)
        self.until = 0.0
        self.behaviour = "stop"
        self._check = (0.0, 0.0, 0.0)  # (t, x, y) of the last progress check
        self._backoffs: list[tuple[float, float, float]] = []  # (t, x, y) of recent back-offs
        self._escape: dict | None = None  # phase, heading (rad), start time and position
        self._anchor = (math.nan, math.nan, 0.0)  # (x, y) m where trying began, s of trying
        self.escapes = 0  # escapes started so far (diagnostics)

    def _back_off(
        self, t: float, x: float, y: float, goal: tuple[float, float], dur: float
    ) -> None:
        """Start a back-off (``goal`` = (m/s, rad/s) for ``dur`` s), or an escape when it is
        the ``ESCAPE_AFTER``-th near here recently (module docstring)."""
        self._escape = None
        recent = [
            b
            for b in self._backoffs
            if t - b[0] < ESCAPE_WINDOW and math.hypot(x - b[1], y - b[2]) < ESCAPE_RADIUS
        ]
        self._backoffs = recent + [(t, x, y)]
        if len(self._backoffs) >= ESCAPE_AFTER:
            self._start_escape(t)
            return
        self.behaviour, self.goal, self.until = "reverse", goal, t + dur

    def _no_progress(self, x: float, y: float) -> bool:
        """True after ``ESCAPE_TRYING`` s of trying to drive (a forward goal or a back-off)
        without getting ``ESCAPE_RADIUS`` m from where the trying began; called once a period."""
        xa, ya, trying = self._anchor
        if not math.hypot(x - xa, y - ya) <= ESCAPE_RADIUS:  # moved on (or the first call)
            self._anchor = (x, y, 0.0)
            return False
        if self.goal[0] > 0.05 or self.behaviour == "reverse":
            trying += 1.0 / CMD_RATE
        self._anchor = (xa, ya, trying)
        return trying > ESCAPE_TRYING

    def _start_escape(self, t: float) -> None:
        self._backoffs = []
        self._anchor = (math.nan, math.nan, 0.0)
        self.escapes += 1
        self._escape = {"phase": "reverse", "t": t}
        self.behaviour, self.goal, self.until = "escape", (-ESCAPE_REVERSE_SPEED, 0.0), math.inf

    def _free_heading(self, x: float, y: float, yaw: float) -> float:
        """The escape heading (world, rad): free of trunks for ``ESCAPE_CLEAR`` m, at least
        ``ESCAPE_MIN_TURN`` from ``yaw``, the nearest to the site centre inside
        ``1.5 BORDER_MARGIN`` of the border and to ``yaw + pi`` elsewhere; ``yaw + pi`` if none."""
        size = self.world.size
        if min(x, y, size - x, size - y) < 1.5 * BORDER_MARGIN:
            wanted = math.atan2(size / 2 - y, size / 2 - x)
        else:
            wanted = yaw + math.pi
        near = self.world.trunks[self.world.trunks_near(x, y, ESCAPE_CLEAR + 1.0)]
        best, best_cost = yaw + math.pi, math.inf
        for h in HEADINGS:
            if abs(_wrap(h - yaw)) < ESCAPE_MIN_TURN:
                continue
            ex, ey = x + ESCAPE_CLEAR * math.cos(h), y + ESCAPE_CLEAR * math.sin(h)
            if min(ex, ey, size - ex, size - ey) < 1.0:
                continue  # would leave the site
            fwd = (near[:, 0] - x) * math.cos(h) + (near[:, 1] - y) * math.sin(h)
            lat = -(near[:, 0] - x) * math.sin(h) + (near[:, 1] - y) * math.cos(h)
            if np.any((fwd > -0.2) & (fwd < ESCAPE_CLEAR) & (np.abs(lat) < near[:, 2] + 0.65)):
                continue
            cost = abs(_wrap(h - wanted))
            if cost < best_cost:
                best, best_cost = float(h), cost
        return best

    def _escape_goal(self, t: float, x: float, y: float, yaw: float) -> tuple[float, float] | None:
        """The escape's goal (m/s, rad/s) at time ``t``: reverse, turn in place, drive; ``None``
        once it is over (a new behaviour is drawn)."""
        e = self._escape
        if e["phase"] == "reverse" and t - e["t"] >= ESCAPE_REVERSE:
            e.update(phase="turn", t=t, heading=self._free_heading(x, y, yaw))
        if e["phase"] == "turn":
            err = _wrap(e["heading"] - yaw)
            if abs(err) < 0.15 or t - e["t"] > ESCAPE_TIMEOUT:
                e.update(phase="drive", t=t, x=x, y=y)
            else:
                return 0.0, math.copysign(0.8 * self.turn, err)
        if e["phase"] == "drive":
            if math.hypot(x - e["x"], y - e["y"]) >= ESCAPE_DRIVE or t - e["t"] > ESCAPE_TIMEOUT:
                self._escape = None
                self._draw(t)
                return None
            err = _wrap(e["heading"] - yaw)
            return ESCAPE_SPEED, float(np.clip(1.5 * err, -0.5 * self.turn, 0.5 * self.turn))
        return self.goal

    def _stuck(self, t: float, x: float, y: float) -> bool:
        """True when the operator sees no progress for 2 s while pushing the stick."""
        t_c, x_c, y_c = self._check
        escaping = self._escape is not None and self._escape["phase"] != "drive"
        if abs(self.v) < 0.2 or self.behaviour == "reverse" or escaping:
            self._check = (t, x, y)
            return False
        if t - t_c < 2.0:
            return False
        self._check = (t, x, y)
        return math.hypot(x - x_c, y - y_c) < 0.3

    def _draw(self, t: float) -> None:
        rng = self.rng
        b = BEHAVIOURS[rng.choice(len(BEHAVIOURS), p=self.behaviour_p)]
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if b == "cruise":
            goal, dur = (rng.uniform(*self.cruise), rng.normal(0.0, 0.12 * self.turn)), (3, 10)
        elif b == "curve":
            v = rng.uniform(0.3, 0.8)
            goal, dur = (v, sign * rng.uniform(0.3, 0.8) * self.turn), (2, 5)
        elif b == "turn_in_place":
            goal, dur = (0.0, sign * rng.uniform(0.5, 1.0) * self.turn), (1.5, 4)
        elif b == "stop":
            goal, dur = (0.0, 0.0), self.stop_seconds
        else:
            goal, dur = (-rng.uniform(0.2, 0.4), 0.0), (1.0, 2.0)
        self.behaviour, self.goal = b, goal
        self.until = t + rng.uniform(*dur)

    def command(self, t: float, x: float, y: float, yaw: float) -> tuple[float, float]:
        """The command (linear m/s, angular rad/s) at time ``t`` s given the true planar pose."""
        if t >= self.until:
            self._draw(t)
        if self._stuck(t, x, y):  # back off and turn
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            self._back_off(t, x, y, (-0.3, sign * 0.5 * self.turn), 2.0)
        if self._escape is None and self._no_progress(x, y):
            self._start_escape(t)
        goal = self._escape_goal(t, x, y, yaw) if self._escape is not None else None
        v_goal, w_goal = goal if goal is not None else self._border_goal(x, y, yaw)
        if (v_goal > 0.05 or self.behaviour == "turn_in_place") and self.behaviour != "reverse":
            v_goal, w_goal = self._trunk_goal(t, x, y, yaw, v_goal, w_goal)
        return self._stick(v_goal, w_goal)

    def _border_goal(self, x: float, y: float, yaw: float) -> tuple[float, float]:
        """Near the site border: turn back toward the centre (m/s, rad/s), else ``self.goal``."""
        size = self.world.size
        if min(x, y, size - x, size - y) < BORDER_MARGIN:
            to_centre = math.atan2(size / 2 - y, size / 2 - x)
            err = _wrap(to_centre - yaw)
            if abs(err) > 0.5:
                return 0.25, math.copysign(0.8 * self.turn, err)
        return self.goal

    def _trunk_goal(
        self, t: float, x: float, y: float, yaw: float, v_goal: float, w_goal: float
    ) -> tuple[float, float]:
        """Trunks ahead: slow down and turn away (the operator sees them); too close to turn,
        back off (``_back_off``). Returns the goal (m/s, rad/s)."""
        cy, sy = math.cos(yaw), math.sin(yaw)
        for k in self.world.trunks_near(x, y, 3.0):
            tx, ty, tr = self.world.trunks[k]
            fwd = (tx - x) * cy + (ty - y) * sy
            lat = -(tx - x) * sy + (ty - y) * cy
            if -0.2 < fwd < 2.2 and abs(lat) < tr + 0.65:
                away = -1.0 if lat > 0 else 1.0
                if fwd < tr + 0.75:  # too close to turn: commit to backing off
                    self._back_off(t, x, y, (-0.25, away * 0.5 * self.turn), 1.5)
                    return self.goal
                if self.behaviour != "turn_in_place":
                    v_goal = 0.0 if fwd < 1.0 else 0.25
                return v_goal, away * 0.8 * self.turn
        return v_goal, w_goal

    def _stick(self, v_goal: float, w_goal: float) -> tuple[float, float]:
        """Stick ramps, noise and dead band: the command sent (m/s, rad/s)."""
        dt = 1.0 / CMD_RATE
        self.v += float(np.clip(v_goal - self.v, -LINEAR_RAMP * dt, LINEAR_RAMP * dt))
        self.w += float(np.clip(w_goal - self.w, -ANGULAR_RAMP * dt, ANGULAR_RAMP * dt))
        v = self.v + (self.rng.normal(0, 0.015) if abs(self.v) > 0.05 else 0.0)
        w = self.w + (self.rng.normal(0, 0.03) if abs(self.w) > 0.05 else 0.0)
        v = 0.0 if abs(v) < 0.02 else float(np.clip(v, -MAX_LINEAR, MAX_LINEAR))
        w = 0.0 if abs(w) < 0.02 else float(np.clip(w, -MAX_ANGULAR, MAX_ANGULAR))
        return v, w


def _wrap(a: float) -> float:
    """An angle (rad) wrapped to [-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))
