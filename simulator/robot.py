"""Husky-like skid-steer robot dynamics on the simulated terrain.

Model (integrated at ``RATE`` = 200 Hz, semi-implicit Euler):

- Velocity controller: the command ``(v, w)`` maps to left/right wheel surface speeds
  ``v -/+ w * B_eff / 2`` (Husky's ``wheel_separation_multiplier``); each side tracks its target
  with a first-order lag (``tau``) and an acceleration limit; commands older than 0.25 s are
  replaced by zero (Husky's command timeout).
- Wheel forces (4 wheels): longitudinal traction ``mu N tanh(slip / s0)`` saturating at the
  terrain's friction (traction-limited), rolling resistance, lateral skid friction (what
  resists turning a skid-steer), all from the terrain class and obstacle under each wheel.
- Gravity on slopes through the body's roll and pitch; normal load from gravity and the
  vertical acceleration (bouncing over rocks and branches lowers traction).
- Height, roll and pitch follow the terrain plane under the four wheels through a stiff,
  lightly damped second-order response (tyre compliance), so rough ground shakes the body.
- Trunks are rigid: the robot's footprint (a circle) cannot enter them; the wheels spin.

Frames: ``world`` (z up); ``base_link`` x forward, y left, z up, origin at axle height above the
centre of the wheel contact patch. Euler angles are ZYX: ``R = Rz(yaw) Ry(pitch) Rx(roll)``
(positive pitch = nose down, positive roll = left side up).

Rotations: the body's state is its Euler angles, so ``euler_to_matrix`` is the simulator's own
(``forestdata.geometry`` has no Euler angles); every other rotation function (rotation logs,
quaternions) is ``forestdata.geometry``'s, with its conventions (``(w, x, y, z)``, ``R`` maps
``base_link`` vectors to ``world``). Why sharing them keeps the conversion tests an independent
check: ``simulator/README.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from forestdata.simulator import terrain as T
from forestdata.simulator.driver import CMD_RATE, TeleopDriver
from forestdata.simulator.world import World

from forestdata.geometry import so3_log

RATE = 200.0  # Hz, integration rate and rate of the stored trajectory
G = 9.81


@dataclass(frozen=True)
class RobotParams:
    """Husky A200-like parameters (SI)."""

    mass: float = 50.0
    yaw_inertia: float = 6.0  # kg m^2
    wheelbase: float = 0.512  # front-rear axle distance
    track: float = 0.555  # left-right wheel distance
    wheel_radius: float = 0.165
    separation_multiplier: float = 1.875  # B_eff = track * multiplier (commands and odometry)
    max_wheel_speed: float = 1.1  # m/s
    tau: float = 0.12  # s, velocity controller lag
    max_accel: float = 2.5  # m/s^2 per wheel side
    cmd_timeout: float = 0.25  # s
    footprint_radius: float = 0.5  # m, collision circle against trunks
    bounce_omega: float = 30.0  # rad/s, natural frequency of height/roll/pitch response
    bounce_zeta: float = 0.35

    @property
    def b_eff(self) -> float:
        return self.track * self.separation_multiplier


@dataclass
class Trajectory:
    """The true motion at ``RATE`` Hz plus the commands and wheel speeds.

    Arrays of shape (N,): ``t`` (s from trajectory start), ``x, y, z`` (world, m, base_link
    origin), ``roll, pitch, yaw`` (rad, ZYX; yaw unwrapped), ``wheel_left, wheel_right``
    (wheel surface speeds, m/s), ``terrain`` (class index under the base origin),
    ``contact`` (bool, pressed against a trunk). Commands: ``cmd_t`` (s), ``cmd_v`` (m/s),
    ``cmd_w`` (rad/s), shape (M,), at ``CMD_RATE`` Hz.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    wheel_left: np.ndarray
    wheel_right: np.ndarray
    terrain: np.ndarray
    contact: np.ndarray
    cmd_t: np.ndarray
    cmd_v: np.ndarray
    cmd_w: np.ndarray
    params: RobotParams

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def position(self) -> np.ndarray:
        """(N, 3) world positions."""
        return np.stack([self.x, self.y, self.z], axis=1)

    def interp(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose at times ``t`` (s, any shape ``S``): positions ``S + (3,)`` and rotation
        matrices ``S + (3, 3)`` (base_link -> world), linearly interpolated."""
        t = np.asarray(t, dtype=np.float64)
        p = np.stack([np.interp(t, self.t, a) for a in (self.x, self.y, self.z)], axis=-1)
        rpy = [np.interp(t, self.t, a) for a in (self.roll, self.pitch, self.yaw)]
        return p, euler_to_matrix(*rpy)

    def velocity_world(self) -> np.ndarray:
        """(N, 3) world-frame velocity of base_link (central differences of the positions)."""
        return np.gradient(self.position(), self.t, axis=0)

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices base_link -> world."""
        return euler_to_matrix(self.roll, self.pitch, self.yaw)

    def body_rates(self) -> np.ndarray:
        """(N, 3) angular velocity in base_link (rad/s), from consecutive rotations."""
        r = self.rotations()
        rel = np.einsum("nji,njk->nik", r[:-1], r[1:])  # R_k^T R_{k+1}
        w = so3_log(rel) / np.diff(self.t)[:, None]
        mid = np.concatenate([w[:1], 0.5 * (w[1:] + w[:-1]), w[-1:]], axis=0)
        return mid


def euler_to_matrix(roll, pitch, yaw) -> np.ndarray:
    """Rotation matrices ``Rz(yaw) Ry(pitch) Rx(roll)``, shape ``S + (3, 3)``."""
    roll, pitch, yaw = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    )
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty(roll.shape + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


class CommandSource:
    """Where commands come from: a driver (closed loop) or a fixed function of time."""

    def __init__(self, driver: TeleopDriver | None = None, fixed=None) -> None:
        self.driver = driver
        self.fixed = fixed

    def __call__(self, t: float, x: float, y: float, yaw: float) -> tuple[float, float]:
        if self.fixed is not None:
            return self.fixed(t)
        return self.driver.command(t, x, y, yaw)


class _Ground:
    """Scalar lookups on the world grid for the 200 Hz loop: ``height`` (m, bilinear, clamped at
    the border) and ``cell`` (terrain class, obstacle class) at a world point (m)."""

    def __init__(self, world: World) -> None:
        self.h = world.height
        self.hn = world.height.shape[0]
        self.res = world.res
        self.ter = world.terrain
        self.obs = world.obstacle

    def height(self, x: float, y: float) -> float:
        h, hn, res = self.h, self.hn, self.res
        gx = min(max(x / res - 0.5, 0.0), hn - 1.001)
        gy = min(max(y / res - 0.5, 0.0), hn - 1.001)
        ix, iy = int(gx), int(gy)
        fx, fy = gx - ix, gy - iy
        h00, h01 = h[iy, ix], h[iy, ix + 1]
        h10, h11 = h[iy + 1, ix], h[iy + 1, ix + 1]
        return float((h00 + fx * (h01 - h00)) * (1 - fy) + (h10 + fx * (h11 - h10)) * fy)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        ix = min(max(int(x / self.res), 0), self.hn - 1)
        iy = min(max(int(y / self.res), 0), self.hn - 1)
        return int(self.ter[iy, ix]), int(self.obs[iy, ix])


@dataclass(slots=True)
class _Body:
    """The robot's state: planar pose ``x, y`` (world, m), ``yaw`` (rad); body velocity
    ``vx, vy`` (base_link, m/s), ``wz`` (rad/s); height ``z`` (m) and ``zd`` (m/s), ``roll``,
    ``pitch`` (rad) and their rates (rad/s); wheel surface speeds ``wl, wr`` (m/s)."""

    x: float
    y: float
    yaw: float
    z: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    zd: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    rolld: float = 0.0
    pitchd: float = 0.0
    wl: float = 0.0
    wr: float = 0.0


class _Controller:
    """The command path: polls ``commands`` every ``every`` steps, applies each command one
    control period later and replaces it by zero once older than ``timeout`` s; logs the
    polled commands (``t`` s, ``v`` m/s, ``w`` rad/s)."""

    def __init__(self, commands: CommandSource, every: int, timeout: float) -> None:
        self.commands, self.every, self.timeout = commands, every, timeout
        self.pending = (0.0, 0.0)  # command received, applied at the next control tick
        self.active = (0.0, 0.0)
        self.age = 0.0  # s since ``active`` was applied
        self.t: list[float] = []
        self.v: list[float] = []
        self.w: list[float] = []

    def step(self, k: int, t: float, dt: float, body: _Body) -> tuple[float, float]:
        """The command ``(v m/s, w rad/s)`` the wheels track at step ``k`` (time ``t`` s)."""
        if k % self.every == 0:
            self.active, self.age = self.pending, 0.0
            c = self.commands(t, body.x, body.y, body.yaw)
            self.t.append(t)
            self.v.append(c[0])
            self.w.append(c[1])
            self.pending = c
        self.age += dt
        return self.active if self.age <= self.timeout + 1e-9 else (0.0, 0.0)


def _wheel_points(p: RobotParams) -> tuple[tuple[float, float], ...]:
    """The wheel contact points (m) in base_link: front-left, front-right, rear-left, rear-right."""
    hl, hw = p.wheelbase / 2, p.track / 2
    return ((hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw))


def _under_wheels(
    body: _Body, cs: tuple[float, float], wheels, ground: _Ground
) -> tuple[list[float], list[tuple[int, int]]]:
    """Ground height (m) and (terrain, obstacle) class under each of the base_link points
    ``wheels`` with the heading ``cs`` = (cos yaw, sin yaw)."""
    cy, sy = cs
    x, y = body.x, body.y
    hs, cells = [], []
    for wx_b, wy_b in wheels:
        px = x + cy * wx_b - sy * wy_b
        py = y + sy * wx_b + cy * wy_b
        hs.append(ground.height(px, py))
        cells.append(ground.cell(px, py))
    return hs, cells


def _follow_terrain(body: _Body, hs: list[float], p: RobotParams, dt: float, first: bool) -> float:
    """Move height, pitch and roll towards the plane through the wheel heights ``hs`` (m, in
    ``_wheel_points`` order; second-order response, snapped on the ``first`` step); returns the
    vertical acceleration (m/s^2)."""
    z_t = 0.25 * sum(hs) + p.wheel_radius
    pitch_t = math.atan2(0.5 * (hs[2] + hs[3] - hs[0] - hs[1]), p.wheelbase)
    roll_t = math.atan2(0.5 * (hs[0] + hs[2] - hs[1] - hs[3]), p.track)
    if first:
        body.z, body.pitch, body.roll = z_t, pitch_t, roll_t
    wn, zeta = p.bounce_omega, p.bounce_zeta
    zdd = wn * wn * (z_t - body.z) - 2 * zeta * wn * body.zd
    body.zd += zdd * dt
    body.z += body.zd * dt
    body.pitchd += (wn * wn * (pitch_t - body.pitch) - 2 * zeta * wn * body.pitchd) * dt
    body.pitch += body.pitchd * dt
    body.rolld += (wn * wn * (roll_t - body.roll) - 2 * zeta * wn * body.rolld) * dt
    body.roll += body.rolld * dt
    return zdd


def _track_command(body: _Body, v_c: float, w_c: float, p: RobotParams, dt: float) -> None:
    """The velocity controller, per side: the wheel speed (m/s) follows the command's
    ``v -/+ w B_eff / 2`` with a first-order lag and an acceleration limit."""
    b_eff = p.b_eff
    tl = min(max(v_c - w_c * b_eff / 2, -p.max_wheel_speed), p.max_wheel_speed)
    tr = min(max(v_c + w_c * b_eff / 2, -p.max_wheel_speed), p.max_wheel_speed)
    a_max = p.max_accel * dt
    body.wl += min(max((tl - body.wl) * dt / p.tau, -a_max), a_max)
    body.wr += min(max((tr - body.wr) * dt / p.tau, -a_max), a_max)


class _WheelForces:
    """Traction, rolling resistance and lateral skid friction of the four wheels from the
    terrain and obstacle class under each (``terrain``'s tables)."""

    def __init__(self, p: RobotParams) -> None:
        self.wheels = _wheel_points(p)
        self.fric = T.FRICTION.tolist()
        self.s0 = T.SLIP_VELOCITY.tolist()
        self.crr = T.ROLLING_RESISTANCE.tolist()
        self.lat = T.LATERAL_RATIO.tolist()
        self.ofric = T.OBSTACLE_FRICTION.tolist()

    def __call__(
        self, body: _Body, cells: list[tuple[int, int]], n_w: float
    ) -> tuple[float, float, float]:
        """Total force ``(fx, fy)`` (N, base_link) and yaw moment ``mz`` (N m) with normal
        load ``n_w`` (N) on each wheel; ``cells``: (terrain, obstacle) under each wheel."""
        vx, vy, wz = body.vx, body.vy, body.wz
        fx = fy = mz = 0.0
        for (wx_b, wy_b), (cls, ob) in zip(self.wheels, cells, strict=True):
            mu = self.fric[cls] * self.ofric[ob]
            s0 = self.s0[cls]
            vcx = vx - wz * wy_b
            vcy = vy + wz * wx_b
            vw = body.wl if wy_b > 0 else body.wr
            f_long = mu * n_w * math.tanh((vw - vcx) / s0) - self.crr[cls] * n_w * math.tanh(
                vcx / 0.05
            )
            f_lat = -mu * self.lat[cls] * n_w * math.tanh(vcy / s0)
            fx += f_long
            fy += f_lat
            mz += wx_b * f_lat - wy_b * f_long
        return fx, fy, mz


def _gravity(body: _Body) -> tuple[float, float, float]:
    """Gravity's acceleration (m/s^2) in base_link (z: its normal component)."""
    sp, cp = math.sin(body.pitch), math.cos(body.pitch)
    sr, cr = math.sin(body.roll), math.cos(body.roll)
    return G * sp, -G * cp * sr, G * cp * cr


def _integrate_planar(
    body: _Body,
    force: tuple[float, float, float],
    g_xy: tuple[float, float],
    cs: tuple[float, float],
    p: RobotParams,
    dt: float,
) -> None:
    """One semi-implicit Euler step of the planar motion under the wheel ``force`` (fx, fy N;
    mz N m, base_link), gravity ``g_xy`` (m/s^2, base_link) and the start-of-step heading
    ``cs`` = (cos yaw, sin yaw)."""
    fx, fy, mz = force
    cy, sy = cs
    ax = fx / p.mass + g_xy[0] + body.wz * body.vy
    ay = fy / p.mass + g_xy[1] - body.wz * body.vx
    body.vx += ax * dt
    body.vy += ay * dt
    body.wz += mz / p.yaw_inertia * dt
    body.x += (cy * body.vx - sy * body.vy) * dt
    body.y += (sy * body.vx + cy * body.vy) * dt
    body.yaw += body.wz * dt


def _push_out_of_trunks(
    body: _Body, world: World, near: np.ndarray, p: RobotParams, cs: tuple[float, float]
) -> bool:
    """Push the footprint out of the trunks ``near`` (indices), cancel the velocity into them
    and rub off some along them (``cs``: the start-of-step heading); whether one touched."""
    cy, sy = cs
    touching = False
    for j in near:
        tx, ty, trr = world.trunks[j]
        dx, dy = body.x - tx, body.y - ty
        d = math.hypot(dx, dy)
        lim = trr + p.footprint_radius
        if d < lim:
            touching = True
            nx, ny = dx / max(d, 1e-9), dy / max(d, 1e-9)
            body.x, body.y = tx + nx * lim, ty + ny * lim
            vx, vy = body.vx, body.vy
            vwx, vwy = cy * vx - sy * vy, sy * vx + cy * vy  # world frame
            into = vwx * nx + vwy * ny
            if into < 0:
                vwx -= into * nx
                vwy -= into * ny
                # rubbing against bark: tangential friction
                vwx *= 0.7
                vwy *= 0.7
            body.vx, body.vy = cy * vwx + sy * vwy, -sy * vwx + cy * vwy
            body.wz *= 0.8
    return touching


class _Log:
    """The stored trajectory, one row per step; grows as steps are recorded."""

    def __init__(self, n: int) -> None:
        n = max(n, 1)
        self.a = {k: np.empty(n) for k in ("x", "y", "z", "roll", "pitch", "yaw", "wl", "wr")}
        self.terrain = np.empty(n, dtype=np.uint8)
        self.contact = np.zeros(n, dtype=bool)

    def _grow(self) -> None:
        self.a = {k: np.concatenate([v, np.empty(len(v))]) for k, v in self.a.items()}
        self.terrain = np.concatenate([self.terrain, np.empty(len(self.terrain), np.uint8)])
        self.contact = np.concatenate([self.contact, np.zeros(len(self.contact), bool)])

    def record(self, k: int, body: _Body, terrain: int, touching: bool) -> None:
        if k >= len(self.terrain):
            self._grow()
        a = self.a
        a["x"][k], a["y"][k], a["z"][k] = body.x, body.y, body.z
        a["roll"][k], a["pitch"][k], a["yaw"][k] = body.roll, body.pitch, body.yaw
        a["wl"][k], a["wr"][k] = body.wl, body.wr
        self.terrain[k] = terrain
        self.contact[k] = touching

    def trajectory(self, rows: slice, dt: float, ctl: _Controller, p: RobotParams) -> Trajectory:
        """Rows ``rows`` (``start:stop`` of the recorded ones) with their trajectory times, and
        every command polled so far."""
        a = self.a
        return Trajectory(
            t=np.arange(rows.start, rows.stop) * dt,
            x=a["x"][rows],
            y=a["y"][rows],
            z=a["z"][rows],
            roll=a["roll"][rows],
            pitch=a["pitch"][rows],
            yaw=a["yaw"][rows],
            wheel_left=a["wl"][rows],
            wheel_right=a["wr"][rows],
            terrain=self.terrain[rows],
            contact=self.contact[rows],
            cmd_t=np.asarray(ctl.t),
            cmd_v=np.asarray(ctl.v),
            cmd_w=np.asarray(ctl.w),
            params=p,
        )


class Motion:
    """The robot integrated one step (``1 / RATE`` s) at a time from planar pose
    ``start = (x, y, yaw)`` (world m, rad): the physics of ``simulate_motion``, whose step ``k``
    is trajectory time ``k / RATE`` s. ``commands(t, x, y, yaw)`` is polled at ``CMD_RATE``
    Hz; the controller applies each command one control period later (``0.05 s`` latency).
    ``capacity``: rows to reserve (the log grows past it)."""

    def __init__(
        self,
        world: World,
        start: tuple[float, float, float],
        commands: CommandSource,
        params: RobotParams | None = None,
        capacity: int = 0,
    ) -> None:
        self.world = world
        self.p = p = params or RobotParams()
        self.dt = 1.0 / RATE
        self.ground = _Ground(world)
        self.ctl = _Controller(commands, int(round(RATE / CMD_RATE)), p.cmd_timeout)
        self.wheels = _wheel_points(p)
        self.forces = _WheelForces(p)
        self.log = _Log(capacity)
        x, y, yaw = start
        self.body = _Body(x=x, y=y, yaw=yaw, z=self.ground.height(x, y) + p.wheel_radius)
        self.near: np.ndarray = np.zeros(0, dtype=int)
        self.k = 0  # steps integrated (= rows recorded)

    def advance(self, n: int) -> None:
        """Integrate ``n`` steps. Each step: the command, the body following the terrain plane
        under the wheels, the wheel speeds, the wheel forces and gravity moving the body in
        the plane, the trunks stopping it."""
        p, dt, body, ground, world = self.p, self.dt, self.body, self.ground, self.world
        for k in range(self.k, self.k + n):
            v_c, w_c = self.ctl.step(k, k * dt, dt, body)
            if k % 40 == 0:
                self.near = world.trunks_near(body.x, body.y, 3.0)
            cs = (math.cos(body.yaw), math.sin(body.yaw))  # the heading at the start of the step
            hs, cells = _under_wheels(body, cs, self.wheels, ground)
            zdd = _follow_terrain(body, hs, p, dt, first=k == 0)
            _track_command(body, v_c, w_c, p, dt)
            gbx, gby, gbz = _gravity(body)
            n_w = max(p.mass * (gbz + zdd), 0.0) / 4.0  # normal load of each wheel (N)
            _integrate_planar(body, self.forces(body, cells, n_w), (gbx, gby), cs, p, dt)
            touching = _push_out_of_trunks(body, world, self.near, p, cs)
            self.log.record(k, body, ground.cell(body.x, body.y)[0], touching)
        self.k += n

    def look_ahead(self, n: int) -> int:
        """Integrate ``n`` steps, then return to the state before them; their rows stay
        recorded past ``k`` (until overwritten) and are exact while ``n`` is under a control
        period: the commands they use were all polled already. Returns the rows recorded."""
        ctl = self.ctl
        saved = (
            dataclasses.replace(self.body),
            (ctl.pending, ctl.active, ctl.age, len(ctl.t)),
            self.near,
            self.k,
        )
        self.advance(n)
        end = self.k
        body, (ctl.pending, ctl.active, ctl.age, n_cmd), self.near, self.k = saved
        self.body = body
        del ctl.t[n_cmd:], ctl.v[n_cmd:], ctl.w[n_cmd:]
        return end

    def trajectory(self, start: int = 0, stop: int | None = None) -> Trajectory:
        """Recorded rows ``start`` to ``stop`` (default: the integrated ones) as a trajectory
        (times ``row / RATE`` s) with every command polled so far."""
        rows = slice(start, self.k if stop is None else stop)
        return self.log.trajectory(rows, self.dt, self.ctl, self.p)


def simulate_motion(
    world: World,
    duration: float,
    start: tuple[float, float, float],
    commands: CommandSource,
    rng: np.random.Generator,
    params: RobotParams | None = None,
) -> Trajectory:
    """Integrate the robot for ``duration`` s from planar pose ``start = (x, y, yaw)``
    (``Motion``: the steps, the command latency)."""
    n = int(round(duration * RATE)) + 1
    motion = Motion(world, start, commands, params, capacity=n)
    motion.advance(n)
    return motion.trajectory()


def free_start(world: World, rng: np.random.Generator, clearance: float = 1.5) -> tuple:
    """A random start pose ``(x, y, yaw)`` at least ``clearance`` m from any trunk and 10 m
    from the border."""
    for _ in range(1000):
        x, y = rng.uniform(10.0, world.size - 10.0, 2)
        if len(world.trunks) == 0:
            break
        d = np.hypot(world.trunks[:, 0] - x, world.trunks[:, 1] - y) - world.trunks[:, 2]
        if d.min() > clearance:
            break
    return float(x), float(y), float(rng.uniform(-np.pi, np.pi))
