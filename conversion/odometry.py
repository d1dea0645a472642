"""Lidar odometry: scan-to-local-map point-to-plane registration, seeded by constant velocity
(or by kiss-icp).

Frames: ``lidar0`` is the lidar frame at the first scan; ``LidarOdometry.register`` returns the
pose ``T_lidar0_lidar`` of the lidar at the scan's ``stamp`` (its latest point: scans are
deskewed to the end of the scan); ``deskew_points`` moves any of the scan's points into the
lidar frame at that time.

Refinement (``refine``): each scan is registered by Open3D ``registration_icp`` with
``TransformationEstimationPointToPlane`` against a local map of the last ``map_scans``
refined keyframes (a scan is a keyframe when the lidar moved ``keyframe_m`` or turned
``keyframe_deg`` since the last one; normals estimated on the accumulated map, where the rings
are dense). Keyframes make the map span metres rather than the last second, so the odometry
drifts less (measured: end-point drift 1.7 % -> 0.24 % on a 2-minute simulated bag, mostly
height) and the map and its normals are rebuilt less often. Its seed (``refinement.seed``):

- ``constant_velocity`` (default): the motion of the last scan interval deskews the scan and
  predicts its pose (as kiss-icp itself does, but with the refined motion). No kiss-icp: it
  cost half the odometry time, and its relative motions (point-to-point ICP that locks onto
  ring lines on smooth, pitching ground, kiss-icp issue 151) were a worse seed than the
  refined trajectory's own (measured: lower drift and heightmap error).
- ``kiss_icp``: kiss-icp deskews and registers the scan first; the refinement starts from
  the previous refined pose times kiss-icp's relative motion.

Without refinement (``--no-refine``) the poses are kiss-icp's.

Gyro prior (``odometry.gyro_prior``, on): where the IMU covers the scan interval, the rotation
of that motion (the deskew's and the prediction's, and kiss-icp's ``last_delta``) is the gyro's
over the interval (``gaps.gyro_rotation``, passed in as ``rotation``); the translation stays
the last interval's. A turn that starts or stops within a scan no longer starts the
registration degrees off (measured: a 0.9 rad/s turn at the site border of a 20-minute
maple-grove drive had locked the map 22 degrees off in heading; BENCHMARKS.md "Field classes").
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from forestdata.conversion.lidar import Scan
from forestdata.conversion.limits import DetectorLimits, detector_limits
from forestdata.conversion.profile import OdometryConfig, RefinementConfig

from forestdata.errors import UserError
from forestdata.geometry import make_transform


class OdometryError(UserError, RuntimeError):
    """The lidar odometry cannot register a scan (too few points in range, no convergence)."""


def _kiss_icp(odometry: OdometryConfig, min_range: float, max_range: float):
    import os

    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    cfg = load_config(None)
    # kiss-icp filters ranges itself: give it a slightly wider band so that the frame it
    # returns keeps every point we pass
    cfg.data.max_range = max_range + 1.0
    cfg.data.min_range = max(0.0, min_range - 0.5)
    cfg.data.deskew = odometry.deskew
    cfg.mapping.voxel_size = odometry.voxel_size
    cfg.mapping.max_points_per_voxel = odometry.max_points_per_voxel
    # a worker of `convert --jobs N` gets its share of the cores (0: all)
    cfg.registration.max_num_threads = int(os.environ.get("FORESTDATA_THREADS", "0"))
    return KissICP(cfg)


def _open3d():
    try:
        import open3d as o3d
    except Exception as e:  # ImportError, or OSError for a missing libusb-1.0
        raise OdometryError(
            f"the refinement stage needs Open3D (a dependency of forestdata), which cannot be "
            f"imported ({e}). Reinstall it (pip install 'open3d>=0.18'; on Debian/Ubuntu its "
            "system library too: apt-get install libusb-1.0-0), or pass --no-refine to convert "
            "with kiss-icp alone (less accurate labels)."
        ) from e
    return o3d


@dataclass
class GapPrediction:
    """The lidar's motion across a lidar gap, predicted from the other streams
    (``gaps.predict_motion``), in the lidar frame."""

    motion: np.ndarray  # (4, 4) T_lidar(last scan)_lidar(this scan)
    scan_motion: np.ndarray  # (4, 4) the lidar's motion over the last 0.1 s (deskews the scan)
    seconds: float  # s, the gap


@dataclass
class Fit:
    """How well a registered scan matches the local map."""

    fitness: float  # fraction of the scan's points within the correspondence distance
    rmse: float  # m, RMS distance of those points


#: m, the correspondence distance of the fit check in kiss-icp mode (its map keeps points on a
#: 0.5 m voxel grid: ``odometry.voxel_size`` x 0.5)
KISS_FIT_DISTANCE = 0.5


def _check_priors(scan: Scan, gap: GapPrediction | None, rotation: np.ndarray | None) -> None:
    """A motion prior (the gap's predictions, the gyro's rotation) that is not finite (a NaN
    IMU sample got through) makes the scan a failed one: ``OdometryError``."""
    priors = [] if gap is None else [gap.motion, gap.scan_motion]
    if rotation is not None:
        priors.append(rotation)
    if not all(np.isfinite(m).all() for m in priors):
        raise OdometryError(f"scan at {scan.stamp:.3f} s: its motion prior is not finite")


class LidarOdometry:
    """Point-to-plane refinement seeded by constant velocity or kiss-icp, or kiss-icp alone;
    one scan at a time."""

    def __init__(self, odometry: OdometryConfig, refinement: RefinementConfig | None) -> None:
        self.min_range = odometry.min_range
        self.max_range = odometry.max_range
        self.deskew = odometry.deskew
        self.subsample = max(1, odometry.subsample)
        self.settings = odometry
        self.refinement = refinement if refinement and refinement.enabled else None
        seed = self.refinement.seed if self.refinement else "kiss_icp"
        if seed not in ("constant_velocity", "kiss_icp"):
            raise OdometryError(
                f"refinement.seed '{seed}' is not one of constant_velocity, kiss_icp"
            )
        self.kiss = (
            _kiss_icp(odometry, self.min_range, self.max_range) if seed == "kiss_icp" else None
        )
        self.o3d = _open3d() if self.refinement else None
        self._map: deque = deque(maxlen=self.refinement.map_scans if self.refinement else 1)
        self._target = None
        self._since_target = 0
        self._key_pose = np.eye(4)  # pose of the last scan added to the local map
        self._kiss_prev: np.ndarray | None = None
        self.pose = np.eye(4)  # refined (or kiss-icp) pose of the last scan, T_lidar0_lidar
        self._prev_pose = np.eye(4)
        self._skewed = False
        self._t_range = (0.0, 0.0)
        self.equal_time_scans = 0
        self.segment = 0  # the map segment: +1 each time the map restarts after a gap
        self.reacquisitions = {"registered": 0, "relocalized": 0, "new_segment": 0}
        self.last_fit: Fit | None = None  # of the last scan registered after a gap
        self.last_reacquisition: str | None = None  # how it was placed: a reacquisitions key

    def register(
        self, scan: Scan, gap: GapPrediction | None = None, rotation: np.ndarray | None = None
    ) -> np.ndarray:
        """Register one scan; returns its pose ``T_lidar0_lidar`` at ``scan.stamp``.

        The odometry gets every ``subsample``-th point in range (the registration voxelizes
        anyway): up to ``refinement.max_range`` when seeded by constant velocity, up to
        ``odometry.max_range`` for kiss-icp. ``deskew_points`` deskews any subset of the scan
        with the final motion.

        ``gap``: the first scan after a lidar gap, with the motion predicted across it. The
        scan is deskewed by the predicted motion of its sweep and registered from the
        predicted pose; if that fails the checks (``_reacquire``), the map restarts from the
        predicted pose and ``segment`` goes up by one.

        ``rotation``: the lidar's rotation ``R_lidar(last scan)_lidar(this scan)`` over the
        interval, from the gyro (``odometry.gyro_prior``). It replaces the rotation of the
        constant-velocity motion (the last interval's) that deskews the scan and predicts its
        pose; the translation stays the last interval's.
        """
        _check_priors(scan, gap, rotation)
        pts, t = self._points_in_range(scan)
        # all-equal per-point times cannot be deskewed (and abort the whole process inside
        # kiss-icp, SOPHUS_ENSURE): that scan is registered as is
        self._skewed = bool(self.deskew and np.ptp(scan.times) > 0)
        if self.deskew and not self._skewed:
            self.equal_time_scans += 1
        t_range = (float(scan.times.min()), float(scan.times.max()))  # s
        sweep_motion, predicted = self._prediction(gap, rotation)
        if self.kiss is None:
            frame = self._deskew(pts, t, t_range, sweep_motion) if self._skewed else pts
            pose, fit = self._refine(frame, predicted, wide=gap is not None)
        else:
            frame, pose, fit = self._register_kiss(pts, t, t_range, gap, rotation)
        if gap is not None:
            pose = self._reacquire(frame, predicted, pose, fit, gap)
        if not np.isfinite(pose).all():  # kept from the map and the state (the last scan's)
            raise OdometryError(f"scan at {scan.stamp:.3f} s registered to a non-finite pose")
        self._accept(frame, pose, t_range, gap)
        return pose

    def _points_in_range(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """``(points (P, 3) m lidar frame, times (P,) s)``: every ``subsample``-th point of
        the scan between ``min_range`` and the registration's maximum range (refinement's
        when seeded by constant velocity, else ``odometry.max_range``); fewer than 10 is an
        ``OdometryError``."""
        hi = self.max_range if self.kiss else self.refinement.max_range
        r2 = np.einsum("ij,ij->i", scan.points, scan.points)
        keep = np.flatnonzero((r2 >= self.min_range**2) & (r2 <= hi**2))[:: self.subsample]
        pts = np.ascontiguousarray(scan.points[keep], dtype=np.float64)
        if pts.shape[0] < 10:
            raise OdometryError(f"scan at {scan.stamp:.3f} s has {pts.shape[0]} points in range")
        return pts, scan.times[keep]

    def _prediction(
        self, gap: GapPrediction | None, rotation: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(sweep motion, predicted pose)``, 4x4 in the lidar frame: the motion that deskews
        the scan and the pose ``T_lidar0_lidar`` its registration starts from. Constant
        velocity: the last interval's motion (its rotation the gyro's, ``rotation``, where
        given); after a gap, the motion predicted across it and over its sweep."""
        motion = np.linalg.inv(self._prev_pose) @ self.pose
        if rotation is not None and gap is None:
            motion = make_transform(rotation, motion[:3, 3])
        sweep_motion = motion if gap is None else gap.scan_motion
        predicted = self.pose @ (motion if gap is None else gap.motion)
        return sweep_motion, predicted

    def _register_kiss(self, pts, t, t_range, gap: GapPrediction | None, rotation):
        """Kiss-icp seeding (or kiss-icp alone): ``(frame, pose, fit)``, the deskewed frame
        (lidar, within the refinement's range when refining), the pose ``T_lidar0_lidar``:
        the refined one started from the previous refined pose times kiss-icp's relative
        motion, or kiss-icp's own without refinement; the fit only where it was measured
        (refinement, or kiss-icp alone after a gap, against its map)."""
        kiss_map = self._kiss_map_points() if gap is not None and not self.refinement else None
        if rotation is not None and gap is None:  # kiss-icp predicts with last_delta
            self.kiss.last_delta = make_transform(rotation, self.kiss.last_delta[:3, 3])
        frame, kiss_pose = self._kiss_register(pts, t, t_range, gap)
        if self.refinement:
            r2 = np.einsum("ij,ij->i", frame, frame)
            frame = frame[r2 <= self.refinement.max_range**2]
        fit = None
        if self._kiss_prev is None:
            pose = kiss_pose
        else:
            guess = self.pose @ np.linalg.inv(self._kiss_prev) @ kiss_pose
            if self.refinement:
                pose, fit = self._refine(frame, guess, wide=gap is not None)
            else:
                pose = guess
                if kiss_map is not None:
                    fit = _fit(frame @ pose[:3, :3].T + pose[:3, 3], kiss_map)
        self._kiss_prev = kiss_pose
        return frame, pose, fit

    def _accept(self, frame, pose, t_range, gap: GapPrediction | None) -> None:
        """The scan's pose becomes the state (the next scan's constant-velocity motion: this
        interval's, or after a gap the predicted motion of this sweep); the scan joins the
        local map when refining."""
        if gap is not None:
            self._prev_pose, self.pose = pose @ np.linalg.inv(gap.scan_motion), pose
        else:
            self._prev_pose, self.pose = self.pose, pose
        self._t_range = t_range
        if self.refinement:
            self._add_to_map(frame, pose)

    def _kiss_register(self, pts, t, t_range, gap: GapPrediction | None):
        """kiss-icp's deskewed frame and pose for a scan. After a gap its own prediction (the
        last scan interval's motion) is replaced by the predicted one: the scan deskewed here
        by the predicted sweep motion, registered from the predicted pose, and the motion it
        carries on with set to the predicted motion of one sweep."""
        if gap is None:
            stamps = np.ascontiguousarray(t - t.min()) if self._skewed else np.array([])
            frame, _ = self.kiss.register_frame(pts, stamps)
            return np.asarray(frame), np.array(self.kiss.last_pose, copy=True)
        if self._skewed:
            pts = np.ascontiguousarray(self._deskew(pts, t, t_range, gap.scan_motion))
        self.kiss.last_delta = gap.motion
        frame, _ = self.kiss.register_frame(pts, np.array([]))
        self.kiss.last_delta = gap.scan_motion
        return np.asarray(frame), np.array(self.kiss.last_pose, copy=True)

    def _kiss_map_points(self) -> np.ndarray:
        """kiss-icp's local map (its own frame, the lidar at the first scan)."""
        return np.asarray(self.kiss.local_map.point_cloud())

    def _reacquire(self, frame, predicted, pose, fit: Fit | None, gap: GapPrediction):
        """The pose of the first scan after a lidar gap: the registration from the predicted
        pose where it passes the checks (``odometry.reacquire_*``: fitness, RMSE, correction of
        the prediction), else a global registration against the local map (``relocalize``),
        else the predicted pose in a restarted map (a new segment)."""
        s = self.settings
        self.last_fit = fit if gap.seconds <= s.reacquire_max_gap_s else None  # None: not tried
        if gap.seconds <= s.reacquire_max_gap_s:
            if self._accepted(fit) and self._small_correction(predicted, pose):
                self._reacquired("registered")
                return pose
            if s.relocalize and self.refinement and self._target is not None:
                # RANSAC draws at random (and Open3D's is not reproducible even seeded): every
                # draw is made and the best-fitting one kept: a wrong draw metres off can pass
                # the checks too (the ground matches from anywhere), with a lower fitness
                draws = [self._relocalize(frame, predicted) for _ in range(s.relocalize_attempts)]
                pose, fit = max(draws, key=lambda d: (d[1].fitness, -d[1].rmse))
                self.last_fit = fit
                if self._accepted(fit):
                    self._reacquired("relocalized")
                    return pose
        self._restart(frame, predicted)
        self._reacquired("new_segment")
        return predicted

    def _reacquired(self, how: str) -> None:
        """Count how the first scan after a gap was placed (a key of ``reacquisitions``)."""
        self.reacquisitions[how] += 1
        self.last_reacquisition = how

    def _accepted(self, fit: Fit | None) -> bool:
        s = self.settings
        return (
            fit is not None
            and fit.fitness >= s.reacquire_min_fitness
            and fit.rmse <= s.reacquire_max_rmse
        )

    def _small_correction(self, predicted: np.ndarray, pose: np.ndarray) -> bool:
        """The registration moved the predicted pose by at most the allowed correction."""
        s = self.settings
        rel = np.linalg.inv(predicted) @ pose
        turned = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
        return bool(
            np.linalg.norm(rel[:3, 3]) <= s.reacquire_max_correction_m
            and turned <= s.reacquire_max_correction_deg
        )

    def _restart(self, frame: np.ndarray, predicted: np.ndarray) -> None:
        """A new map from the scan at its predicted pose (``T_lidar0_lidar``): the old map's
        frame and the new one's differ by the prediction's error, hence a new segment."""
        self.segment += 1
        self._map.clear()
        self._target = None
        self._since_target = 0
        if self.kiss is not None:
            motion = np.array(self.kiss.last_delta, copy=True)
            self.kiss = _kiss_icp(self.settings, self.min_range, self.max_range)
            self.kiss.last_pose = predicted.copy()
            self.kiss.register_frame(np.ascontiguousarray(frame), np.array([]))  # the first scan
            self.kiss.last_delta = motion
            self._kiss_prev = np.array(self.kiss.last_pose, copy=True)

    def deskew_points(self, points: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Points of the last registered scan (lidar frame at their own times) moved into the
        lidar frame at the scan's stamp, assuming constant motion over the scan (the motion
        of the last scan interval, as kiss-icp does)."""
        if not self._skewed or len(points) == 0:
            return points
        return self._deskew(
            points, times, self._t_range, np.linalg.inv(self._prev_pose) @ self.pose
        )

    @staticmethod
    def _deskew(points, times, t_range, motion) -> np.ndarray:
        """``points`` at ``times`` in ``t_range`` moved to the lidar frame at its end, for a
        constant ``motion`` (4x4) of the lidar over the scan."""
        from forestdata.geometry import se3_log

        lo, hi = t_range
        if hi <= lo:
            return points
        xi = se3_log(motion)
        rho, w = xi[:3], xi[3:]
        s = ((times - lo) / (hi - lo) - 1.0)[:, None]  # in [-1, 0]: 0 at the stamp
        # rotation by s * w (Rodrigues, per point: R p = p + sin(a) K p + (1 - cos(a)) K^2 p with
        # K the cross-product matrix of the unit axis) plus translation s * rho (first order:
        # the translation's rotation coupling is below a millimetre over one 0.1 s scan)
        th = np.linalg.norm(w)
        if th < 1e-12:
            return points + s * rho
        k = w / th
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        a = s * th
        kp = points @ K.T
        return points + np.sin(a) * kp + (1.0 - np.cos(a)) * (kp @ K.T) + s * rho

    # --- refinement -------------------------------------------------------------------------

    def _cloud(self, pts: np.ndarray):
        o3d = self.o3d
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(pts)
        return pc

    def _add_to_map(self, frame: np.ndarray, pose: np.ndarray) -> None:
        """Add the scan (lidar frame, within ``max_range``) at ``pose`` to the local map if it
        is a keyframe: ``keyframe_m`` (m) or ``keyframe_deg`` (degrees) away from the last
        one (0: every scan). A map of keyframes spans metres, not the last second: the
        odometry drifts only while the robot moves, and less."""
        s = self.refinement
        step_m, step_deg = s.keyframe_m, s.keyframe_deg
        if self._map and (step_m > 0 or step_deg > 0):
            rel = np.linalg.inv(self._key_pose) @ pose
            moved = np.linalg.norm(rel[:3, 3])
            turned = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
            if moved < step_m and turned < step_deg:
                return
        self._key_pose = pose
        pc = self._cloud(frame).voxel_down_sample(s.map_voxel_size)
        pc.transform(pose)
        self._map.append(np.asarray(pc.points))
        self._since_target += 1
        # rebuild the target (downsampled map + normals) every few scans: normals need density
        if self._target is None or self._since_target >= s.rebuild_every:
            o3d = self.o3d
            target = self._cloud(np.concatenate(list(self._map))).voxel_down_sample(
                s.map_voxel_size
            )
            target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.8, max_nn=15))
            self._target = target
            self._since_target = 0

    def _refine(
        self, frame: np.ndarray, guess: np.ndarray, wide: bool = False
    ) -> tuple[np.ndarray, Fit | None]:
        """The pose of the scan (lidar frame, within ``max_range``) registered to the local
        map from ``guess``, and its fit (``None`` without a map). ``wide``: a first pass at
        twice the correspondence distance (a guess predicted across a lidar gap)."""
        s = self.refinement
        if self._target is None:
            return guess, None
        src = self._cloud(frame).voxel_down_sample(s.voxel_size)
        if wide:
            guess = self._icp(src, guess, 2.0 * s.max_correspondence).transformation
        result = self._icp(src, guess, s.max_correspondence)
        fit = Fit(float(result.fitness), float(result.inlier_rmse))
        if not np.isfinite(result.transformation).all():  # a degenerate solve: no match
            return np.array(guess), Fit(0.0, float("inf"))
        if result.fitness < 0.2:  # too few matches: keep the seed's motion
            return np.array(guess), fit
        return np.array(result.transformation), fit

    def _icp(self, src, guess: np.ndarray, distance: float):
        """Open3D point-to-plane ICP of ``src`` to the local map from ``guess`` (Tukey
        kernel as wide as the correspondence ``distance``, m)."""
        reg = self.o3d.pipelines.registration
        return reg.registration_icp(
            src,
            self._target,
            distance,
            guess,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=distance)),
            reg.ICPConvergenceCriteria(max_iteration=self.refinement.max_iterations),
        )

    def _relocalize(self, frame: np.ndarray, predicted: np.ndarray) -> tuple[np.ndarray, Fit]:
        """A global registration of the scan to the local map, for a scan whose predicted
        registration failed: RANSAC on FPFH feature matches (Open3D), then the ICP of
        ``_refine`` from its result. The scan's points are moved to the predicted pose first,
        so the features are matched in one frame."""
        o3d, s = self.o3d, self.refinement
        reg = o3d.pipelines.registration
        voxel = 2.0 * s.voxel_size  # m: features on a coarser grid
        src = self._cloud(frame).voxel_down_sample(voxel)
        src.transform(predicted)
        tgt = self._target.voxel_down_sample(voxel)
        feats = []
        for pc in (src, tgt):
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
            feats.append(
                reg.compute_fpfh_feature(
                    pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
                )
            )
        dist = 1.5 * voxel
        result = reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            feats[0],
            feats[1],
            True,  # mutual filter
            dist,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(dist),
            ],
            reg.RANSACConvergenceCriteria(100000, 0.999),
        )
        if not np.isfinite(result.transformation).all():  # no consistent match drawn
            return predicted, Fit(0.0, float("inf"))
        guess = np.array(result.transformation) @ predicted
        return self._refine(frame, guess, wide=True)


def _fit(points: np.ndarray, target: np.ndarray, distance: float = KISS_FIT_DISTANCE) -> Fit:
    """Fitness and RMSE (m) of ``points`` against the points ``target`` (one frame): the
    fraction of points with a target point within ``distance`` m, and their RMS distance."""
    from scipy.spatial import cKDTree

    if len(target) == 0 or len(points) == 0:
        return Fit(0.0, float("inf"))
    d, _ = cKDTree(target).query(points, distance_upper_bound=distance)
    inside = np.isfinite(d)
    rmse = float(np.sqrt(np.mean(d[inside] ** 2))) if inside.any() else float("inf")
    return Fit(float(inside.mean()), rmse)


# --- gravity -------------------------------------------------------------------------------------


def gravity_rotation(
    t: np.ndarray,
    acc_base: np.ndarray,
    gyro_base: np.ndarray,
    t_start: float,
    still_seconds: float,
    gyro_still: float,
    orientation: np.ndarray | None = None,
    R_base_imu: np.ndarray | None = None,
) -> tuple[np.ndarray, str]:
    """Rotation ``R_map_base0`` that levels the base at ``t_start`` (zero yaw), and the method.

    From the mean specific force over the first window of ``still_seconds`` near ``t_start``
    (within 2 s before or after) in which the gyro stays below ``gyro_still`` (rad/s) and the
    force norm is within 0.5 m/s^2 of 9.81 (the robot stands still: the force is -gravity).
    Without such a window: the IMU's own orientation estimate at ``t_start`` when the messages
    carry one (``orientation`` (K, 4) w, x, y, z of the IMU in a gravity-aligned frame, with
    ``R_base_imu`` the IMU's mounting; method ``imu_orientation``), else the mean force over
    the 0.5 s around ``t_start`` (method ``mean_force_moving``: tilted by accelerations).
    ``acc_base``, ``gyro_base`` (K, 3) in the base frame, at times ``t`` (K,) s.
    """
    from forestdata.geometry import quat_to_matrix, rot_z, rotation_between, yaw_of

    if len(t) == 0:
        return np.eye(3), "none (no IMU)"
    w = np.linalg.norm(gyro_base, axis=1)
    sel = (t >= t_start - 2.0) & (t <= t_start + 2.0 + still_seconds)
    idx = np.flatnonzero(sel)
    if idx.size:
        hz = max(1, int(round(still_seconds * len(t) / max(t[-1] - t[0], 1e-9))))
        force = np.linalg.norm(acc_base[idx], axis=1)
        still = (w[idx] < gyro_still) & (np.abs(force - 9.81) < 0.5)
        run = np.convolve(still.astype(float), np.ones(hz), "valid")
        ok = np.flatnonzero(run >= hz)
        if ok.size:
            j = idx[ok[0]]
            g = acc_base[j : j + hz].mean(axis=0)
            return rotation_between(g, [0.0, 0.0, 1.0]), "still_imu"
    if orientation is not None and len(orientation) and R_base_imu is not None:
        q = orientation[int(np.argmin(np.abs(t - t_start)))]
        if np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 0.01:
            R_world_base = quat_to_matrix(q) @ R_base_imu.T
            return rot_z(-yaw_of(R_world_base)) @ R_world_base, "imu_orientation"
    sel = np.abs(t - t_start) <= 0.25
    g = acc_base[sel].mean(axis=0) if sel.any() else acc_base[:10].mean(axis=0)
    return rotation_between(g, [0.0, 0.0, 1.0]), "mean_force_moving"


def scan_failures(
    stamps: np.ndarray,
    base_poses: np.ndarray,
    gyro_t: np.ndarray,
    gyro_base: np.ndarray,
    wheel_t: np.ndarray,
    wheel_v: np.ndarray,
    settings: OdometryConfig,
    limits: DetectorLimits | None = None,
) -> dict[str, np.ndarray]:
    """The failed scan intervals ``(stamps[k-1], stamps[k]]`` per reason, each a bool array
    (K,) (entry 0 False).

    ``jump``: speed above ``limits.max_speed`` or rotation rate above ``limits.max_rate``
    (``conversion.limits``; ``None``: the profile's limits, else the defaults); ``gyro``: mean
    disagreement between the odometry yaw rate (about base z) and the gyro's above
    ``max_gyro_disagreement`` rad/s; ``wheel``: odometry forward speed above the wheel
    odometry's by more than ``max_wheel_disagreement`` m/s (when wheel odometry exists;
    one-sided, since wheels that slip read high, which is no odometry failure).
    """
    from forestdata.geometry import invert_transform, so3_log

    k = len(stamps)
    reasons = {name: np.zeros(k, dtype=bool) for name in ("jump", "gyro", "wheel")}
    if k < 2:
        return reasons
    dt = np.diff(stamps)
    rel = invert_transform(base_poses[:-1]) @ base_poses[1:]
    speed = np.linalg.norm(rel[:, :3, 3], axis=1) / dt
    rotvec = so3_log(rel[:, :3, :3])
    rate = np.linalg.norm(rotvec, axis=1) / dt
    if limits is None:  # no bag to measure: the profile's limits, else the defaults
        limits = detector_limits(settings.max_speed, settings.max_rate)
    reasons["jump"][1:] = (speed > limits.max_speed) | (rate > limits.max_rate)
    if len(gyro_t) > 1:
        inc = 0.5 * (gyro_base[1:] + gyro_base[:-1]) * np.diff(gyro_t)[:, None]
        c = np.concatenate([np.zeros((1, 3)), np.cumsum(inc, axis=0)])
        lo = np.stack([np.interp(stamps[:-1], gyro_t, c[:, i]) for i in range(3)], 1)
        hi = np.stack([np.interp(stamps[1:], gyro_t, c[:, i]) for i in range(3)], 1)
        covered = (stamps[:-1] >= gyro_t[0]) & (stamps[1:] <= gyro_t[-1])
        # about base z only: on rough ground the registration's roll and pitch disagree with
        # the gyro by up to 1.3 rad/s while the labels stay within target (the label attitude
        # comes from the gyro; BENCHMARKS.md, "Failure detector")
        diff = np.abs(rotvec[:, 2] - (hi - lo)[:, 2]) / dt
        reasons["gyro"][1:] = covered & (diff > settings.max_gyro_disagreement)
    if len(wheel_t) > 1:
        mid = 0.5 * (stamps[:-1] + stamps[1:])
        vw = np.interp(mid, wheel_t, wheel_v)
        covered = (mid >= wheel_t[0]) & (mid <= wheel_t[-1])
        # one-sided: wheels that slip turn faster than the robot moves, which is no lidar
        # failure; lidar motion well beyond the wheels' is
        v_lidar = np.abs(rel[:, 0, 3] / dt)
        reasons["wheel"][1:] = covered & (v_lidar - np.abs(vw) > settings.max_wheel_disagreement)
    return reasons
