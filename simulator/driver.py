"""A teleoperation-like driver: what a human with a joystick would command the robot.

Behaviours (each held for a few seconds, then another is drawn): cruise, curve, turn in place,
stop, short reverse; a site may change how often each is drawn (``behaviour_weights``) and how
long a stop lasts (``stop_seconds``). The stick is rate-limited (ramps), noisy and has a dead
band. Two overrides act on the true state: steer around trunks ahead, and steer back when near
the site border.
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

    def _stuck(self, t: float, x: float, y: float) -> bool:
        """True when the operator sees no progress for 2 s while pushing the stick."""
        t_c, x_c, y_c = self._check
        if abs(self.v) < 0.2 or self.behaviour == "reverse":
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
            self.behaviour, self.goal = "reverse", (-0.3, sign * 0.5 * self.turn)
            self.until = t + 2.0
        v_goal, w_goal = self.goal
        # Border: turn back toward the centre of the site.
        size = self.world.size
        margin = 7.0
        if min(x, y, size - x, size - y) < margin:
            to_centre = math.atan2(size / 2 - y, size / 2 - x)
            err = math.atan2(math.sin(to_centre - yaw), math.cos(to_centre - yaw))
            if abs(err) > 0.5:
                v_goal, w_goal = 0.25, math.copysign(0.8 * self.turn, err)
        # Trunks ahead: slow down and turn away (the operator sees them).
        if (v_goal > 0.05 or self.behaviour == "turn_in_place") and self.behaviour != "reverse":
            cy, sy = math.cos(yaw), math.sin(yaw)
            for k in self.world.trunks_near(x, y, 3.0):
                tx, ty, tr = self.world.trunks[k]
                fwd = (tx - x) * cy + (ty - y) * sy
                lat = -(tx - x) * sy + (ty - y) * cy
                if -0.2 < fwd < 2.2 and abs(lat) < tr + 0.65:
                    away = -1.0 if lat > 0 else 1.0
                    # too close to turn in place: back off first
                    if fwd < tr + 0.75:  # too close to turn: commit to backing off
                        self.behaviour, self.goal = "reverse", (-0.25, away * 0.5 * self.turn)
                        self.until = t + 1.5
                        v_goal, w_goal = self.goal
                        break
                    if self.behaviour != "turn_in_place":
                        v_goal = 0.0 if fwd < 1.0 else 0.25
                    w_goal = away * 0.8 * self.turn
                    break
        # Stick ramps, noise and dead band.
        dt = 1.0 / CMD_RATE
        self.v += float(np.clip(v_goal - self.v, -LINEAR_RAMP * dt, LINEAR_RAMP * dt))
        self.w += float(np.clip(w_goal - self.w, -ANGULAR_RAMP * dt, ANGULAR_RAMP * dt))
        v = self.v + (self.rng.normal(0, 0.015) if abs(self.v) > 0.05 else 0.0)
        w = self.w + (self.rng.normal(0, 0.03) if abs(self.w) > 0.05 else 0.0)
        v = 0.0 if abs(v) < 0.02 else float(np.clip(v, -MAX_LINEAR, MAX_LINEAR))
        w = 0.0 if abs(w) < 0.02 else float(np.clip(w, -MAX_ANGULAR, MAX_ANGULAR))
        return v, w
