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


def simulate_motion(
    world: World,
    duration: float,
    start: tuple[float, float, float],
    commands: CommandSource,
    rng: np.random.Generator,
    params: RobotParams | None = None,
) -> Trajectory:
    """Integrate the robot for ``duration`` s from planar pose ``start = (x, y, yaw)``.

    ``commands(t, x, y, yaw)`` is polled at ``CMD_RATE`` Hz; the controller applies each
    command one control period later (``0.05 s`` latency).
    """
    p = params or RobotParams()
    dt = 1.0 / RATE
    n = int(round(duration * RATE)) + 1
    cmd_every = int(round(RATE / CMD_RATE))
    h = world.height
    hn = h.shape[0]
    res = world.res
    ter = world.terrain
    obs = world.obstacle
    fric_tab = T.FRICTION.tolist()
    s0_tab = T.SLIP_VELOCITY.tolist()
    crr_tab = T.ROLLING_RESISTANCE.tolist()
    lat_tab = T.LATERAL_RATIO.tolist()
    ofric_tab = T.OBSTACLE_FRICTION.tolist()

    def height(x: float, y: float) -> float:
        gx = min(max(x / res - 0.5, 0.0), hn - 1.001)
        gy = min(max(y / res - 0.5, 0.0), hn - 1.001)
        ix, iy = int(gx), int(gy)
        fx, fy = gx - ix, gy - iy
        h00, h01 = h[iy, ix], h[iy, ix + 1]
        h10, h11 = h[iy + 1, ix], h[iy + 1, ix + 1]
        return float((h00 + fx * (h01 - h00)) * (1 - fy) + (h10 + fx * (h11 - h10)) * fy)

    def cell(x: float, y: float) -> tuple[int, int]:
        ix = min(max(int(x / res), 0), hn - 1)
        iy = min(max(int(y / res), 0), hn - 1)
        return int(ter[iy, ix]), int(obs[iy, ix])

    hl, hw = p.wheelbase / 2, p.track / 2
    wheels = ((hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw))  # FL, FR, RL, RR in base_link
    b_eff = p.b_eff

    out = {k: np.empty(n) for k in ("x", "y", "z", "roll", "pitch", "yaw", "wl", "wr")}
    terr = np.empty(n, dtype=np.uint8)
    contact_log = np.zeros(n, dtype=bool)
    cmd_t, cmd_v, cmd_w = [], [], []

    x, y, yaw = start
    vx = vy = wz = 0.0
    wl = wr = 0.0
    z = height(x, y) + p.wheel_radius
    zd = 0.0
    roll = pitch = rolld = pitchd = 0.0
    pending = (0.0, 0.0)  # command received, applied at the next control tick
    active = (0.0, 0.0)
    active_age = 0.0
    near: np.ndarray = np.zeros(0, dtype=int)
    wn, zeta = p.bounce_omega, p.bounce_zeta
    first = True

    for k in range(n):
        t = k * dt
        if k % cmd_every == 0:
            active, active_age = pending, 0.0
            c = commands(t, x, y, yaw)
            cmd_t.append(t)
            cmd_v.append(c[0])
            cmd_w.append(c[1])
            pending = c
        if k % 40 == 0:
            near = world.trunks_near(x, y, 3.0)
        active_age += dt
        v_c, w_c = active if active_age <= p.cmd_timeout + 1e-9 else (0.0, 0.0)

        # Terrain plane under the wheels -> targets for height, roll, pitch.
        cy, sy = math.cos(yaw), math.sin(yaw)
        hs = []
        cells = []
        for wx_b, wy_b in wheels:
            px = x + cy * wx_b - sy * wy_b
            py = y + sy * wx_b + cy * wy_b
            hs.append(height(px, py))
            cells.append(cell(px, py))
        z_t = 0.25 * sum(hs) + p.wheel_radius
        pitch_t = math.atan2(0.5 * (hs[2] + hs[3] - hs[0] - hs[1]), p.wheelbase)
        roll_t = math.atan2(0.5 * (hs[0] + hs[2] - hs[1] - hs[3]), p.track)
        if first:
            z, pitch, roll, first = z_t, pitch_t, roll_t, False
        zdd = wn * wn * (z_t - z) - 2 * zeta * wn * zd
        zd += zdd * dt
        z += zd * dt
        pitchd += (wn * wn * (pitch_t - pitch) - 2 * zeta * wn * pitchd) * dt
        pitch += pitchd * dt
        rolld += (wn * wn * (roll_t - roll) - 2 * zeta * wn * rolld) * dt
        roll += rolld * dt

        # Velocity controller (per side): first-order lag with acceleration limit.
        tl = min(max(v_c - w_c * b_eff / 2, -p.max_wheel_speed), p.max_wheel_speed)
        tr = min(max(v_c + w_c * b_eff / 2, -p.max_wheel_speed), p.max_wheel_speed)
        a_max = p.max_accel * dt
        wl += min(max((tl - wl) * dt / p.tau, -a_max), a_max)
        wr += min(max((tr - wr) * dt / p.tau, -a_max), a_max)

        # Gravity in the body frame, normal load.
        sp, cp = math.sin(pitch), math.cos(pitch)
        sr, cr = math.sin(roll), math.cos(roll)
        gbx, gby, gbz = G * sp, -G * cp * sr, G * cp * cr
        n_total = max(p.mass * (gbz + zdd), 0.0)
        n_w = n_total / 4.0

        fx = fy = mz = 0.0
        for (wx_b, wy_b), (cls, ob) in zip(wheels, cells, strict=True):
            mu = fric_tab[cls] * ofric_tab[ob]
            s0 = s0_tab[cls]
            vcx = vx - wz * wy_b
            vcy = vy + wz * wx_b
            vw = wl if wy_b > 0 else wr
            f_long = mu * n_w * math.tanh((vw - vcx) / s0) - crr_tab[cls] * n_w * math.tanh(
                vcx / 0.05
            )
            f_lat = -mu * lat_tab[cls] * n_w * math.tanh(vcy / s0)
            fx += f_long
            fy += f_lat
            mz += wx_b * f_lat - wy_b * f_long
        ax = fx / p.mass + gbx + wz * vy
        ay = fy / p.mass + gby - wz * vx
        vx += ax * dt
        vy += ay * dt
        wz += mz / p.yaw_inertia * dt
        x += (cy * vx - sy * vy) * dt
        y += (sy * vx + cy * vy) * dt
        yaw += wz * dt

        # Trunks: push the footprint out and cancel the velocity into the trunk.
        touching = False
        for j in near:
            tx, ty, trr = world.trunks[j]
            dx, dy = x - tx, y - ty
            d = math.hypot(dx, dy)
            lim = trr + p.footprint_radius
            if d < lim:
                touching = True
                nx, ny = dx / max(d, 1e-9), dy / max(d, 1e-9)
                x, y = tx + nx * lim, ty + ny * lim
                vwx, vwy = cy * vx - sy * vy, sy * vx + cy * vy
                into = vwx * nx + vwy * ny
                if into < 0:
                    vwx -= into * nx
                    vwy -= into * ny
                    # rubbing against bark: tangential friction
                    vwx *= 0.7
                    vwy *= 0.7
                vx, vy = cy * vwx + sy * vwy, -sy * vwx + cy * vwy
                wz *= 0.8

        out["x"][k], out["y"][k], out["z"][k] = x, y, z
        out["roll"][k], out["pitch"][k], out["yaw"][k] = roll, pitch, yaw
        out["wl"][k], out["wr"][k] = wl, wr
        terr[k] = cell(x, y)[0]
        contact_log[k] = touching

    return Trajectory(
        t=np.arange(n) * dt,
        x=out["x"],
        y=out["y"],
        z=out["z"],
        roll=out["roll"],
        pitch=out["pitch"],
        yaw=out["yaw"],
        wheel_left=out["wl"],
        wheel_right=out["wr"],
        terrain=terr,
        contact=contact_log,
        cmd_t=np.asarray(cmd_t),
        cmd_v=np.asarray(cmd_v),
        cmd_w=np.asarray(cmd_w),
        params=p,
    )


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
