"""Object tracking with calibrated cameras: AprilTags, image moments, triangulation.

Paper, Materials and Methods: four cameras (1080p, 30 FPS) view the surface from
different vantage points; points of interest are tracked by an intensity-weighted image
moments tracker (OpenCV) and localised with AprilTags; poses reach the array frame via
static AprilTags at known positions, and the cameras are combined by triangulation.

Frames and conventions
----------------------
* Array frame: as ``control.kinematics`` (x along a row, y across rows, z up; m).
* Camera frame (OpenCV): x right, y down, z forward (m); a camera's pose is
  ``(R, t)`` with ``x_cam = R x_array + t``.
* Tag frame (OpenCV's ``SOLVEPNP_IPPE_SQUARE`` convention): origin at the tag centre,
  x to the right and y up in the printed tag, z out of the tag. ``size`` (m) is the side
  of the tag's black square. Corners come in the detector's order (top-left, top-right,
  bottom-right, bottom-left) at ``(-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2)``.
* Yaw (rad) of a flat-lying tag: the angle of its x axis in the array xy plane.

Pipeline
--------
1. ``TagDetector``: ``cv2.aruco.ArucoDetector`` with ``DICT_APRILTAG_36h11`` (OpenCV
   >= 4.7 / 5.x API), sub-pixel corner refinement.
2. ``locate_camera``: camera extrinsics from the static tags it sees (all their corners
   in one ``cv2.solvePnP``, initialised by the ``SOLVEPNP_IPPE_SQUARE`` pose of one tag).
3. ``tag_pose``: one object tag's pose from one camera (``SOLVEPNP_IPPE_SQUARE``).
4. ``triangulate``: the tag corners (or moment centroids) seen by two or more located
   cameras, ``cv2.triangulatePoints`` over every camera pair, averaged.
5. ``weighted_centroid``: intensity-weighted image moments (``cv2.moments`` on a
   background-subtracted patch) for tag-less points of interest, back-projected onto a
   known plane or triangulated.
6. ``ObjectTracker``: per update, a pose per object, or ``lost`` when no camera has a
   current fix (never a stale pose presented as current).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from control.config import ConfigError, Field, asset_path, load_toml, read_section

__all__ = [
    "CameraModel", "StaticTag", "ObjectSpec", "TrackingConfig", "TagDetector",
    "tag_object_points", "tag_pose", "locate_camera", "triangulate", "weighted_centroid",
    "backproject_to_plane", "ObjectPose", "ObjectTracker", "load_tracking_config",
    "make_tracker", "iter_frames", "yaw_of_rotation", "TrackerThread",
]


def _cv2():
    import cv2

    return cv2


# --- configuration ---------------------------------------------------------------------


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics: ``K (3, 3)`` px, ``dist (5,)`` OpenCV distortion, image size
    (width, height) px. ``R (3, 3)``, ``t (3,)`` m: extrinsics (array -> camera), or
    None until located."""

    name: str
    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    R: np.ndarray | None = None
    t: np.ndarray | None = None

    @property
    def located(self) -> bool:
        return self.R is not None

    def with_pose(self, R: np.ndarray, t: np.ndarray) -> "CameraModel":
        return CameraModel(self.name, self.K, self.dist, self.size, np.asarray(R, float),
                           np.asarray(t, float).reshape(3))

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the array frame (m)."""
        return -self.R.T @ self.t

    def projection(self) -> np.ndarray:
        """``(3, 4)`` normalised projection ``[R | t]`` (use with undistorted points)."""
        return np.hstack([self.R, self.t[:, None]])

    def undistort(self, points: np.ndarray) -> np.ndarray:
        """Pixel points ``(n, 2)`` -> normalised image coordinates ``(n, 2)``."""
        cv2 = _cv2()
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.K, self.dist).reshape(-1, 2)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Array-frame points ``(n, 3)`` m -> pixels ``(n, 2)``."""
        cv2 = _cv2()
        rvec, _ = cv2.Rodrigues(self.R)
        px, _ = cv2.projectPoints(np.asarray(points, dtype=np.float64).reshape(-1, 3), rvec,
                                  self.t, self.K, self.dist)
        return px.reshape(-1, 2)


@dataclass(frozen=True)
class StaticTag:
    """A tag fixed at a known place: id, centre ``(3,)`` m and yaw rad in the array frame
    (lying flat, facing +z), size m."""

    tag_id: int
    centre: np.ndarray
    yaw: float
    size: float

    def corners(self) -> np.ndarray:
        """``(4, 3)`` m: its corners in the array frame, detector order."""
        return tag_corners_in_frame(self.centre, _rot_z(self.yaw), self.size)


@dataclass(frozen=True)
class ObjectSpec:
    """A tracked object: ``name``, its tag id and tag size m (``tag_id`` -1: tracked by
    image moments only), ``height`` m of the tracked point above z = 0 (for moments,
    which need a plane to back-project onto), ``dark``: the object is darker than the
    surface (moments weight the intensity deficit instead of the excess)."""

    name: str
    tag_id: int
    tag_size: float
    height: float = 0.1
    dark: bool = True


@dataclass(frozen=True)
class TrackingConfig:
    cameras: tuple[CameraModel, ...]
    static_tags: tuple[StaticTag, ...]
    objects: tuple[ObjectSpec, ...]
    max_age: float = 0.2            # s: a fix older than this is lost
    moments_radius: float = 30.0    # px: half-size of the moments window


_CAMERA = [
    Field("name", "str", ""),
    Field("fx", "float", "px", low=1.0), Field("fy", "float", "px", low=1.0),
    Field("cx", "float", "px", low=0.0), Field("cy", "float", "px", low=0.0),
    Field("width", "int", "px", low=1), Field("height", "int", "px", low=1),
    Field("dist", "floats", "OpenCV k1 k2 p1 p2 k3", length=5, default=[0.0] * 5,
          required=False),
]
_STATIC = [
    Field("id", "int", "tag id", low=0, high=586),
    Field("x", "float", "m"), Field("y", "float", "m"), Field("z", "float", "m"),
    Field("yaw", "float", "rad", default=0.0, required=False),
    Field("size", "float", "m", low=0.0, low_open=True),
]
_OBJECT = [
    Field("name", "str", ""),
    Field("tag_id", "int", "tag id (-1: moments only)", low=-1, high=586),
    Field("tag_size", "float", "m", low=0.0, default=0.03, required=False),
    Field("height", "float", "m", default=0.1, required=False),
    Field("dark", "bool", "", default=True, required=False),
]
_TRACKER = [
    Field("max_age", "float", "s", low=0.0, low_open=True, default=0.2, required=False),
    Field("moments_radius", "float", "px", low=2.0, default=30.0, required=False),
]


def load_tracking_config(path: str | Path | None = None) -> TrackingConfig:
    """Load ``assets/hardware/tracking.toml`` (default) or another tracking file."""
    path = asset_path("hardware", "tracking.toml") if path is None else Path(path)
    table, source = load_toml(path)
    extra = sorted(set(table) - {"camera", "static_tag", "object", "tracker"})
    if extra:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(extra)}")

    def many(key: str, fields):
        entries = table.get(key, [])
        if not isinstance(entries, list):
            raise ConfigError(f"{source}: [[{key}]] must be an array of tables")
        return [read_section({f"{key} {i}": e}, f"{key} {i}", fields, source=source)
                for i, e in enumerate(entries)]

    cams = []
    for c in many("camera", _CAMERA):
        K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
        cams.append(CameraModel(c["name"], K, np.asarray(c["dist"], float),
                                (c["width"], c["height"])))
    tags = [StaticTag(s["id"], np.array([s["x"], s["y"], s["z"]]), s["yaw"], s["size"])
            for s in many("static_tag", _STATIC)]
    objs = [ObjectSpec(o["name"], o["tag_id"], o["tag_size"], o["height"], o["dark"])
            for o in many("object", _OBJECT)]
    if not cams:
        raise ConfigError(f"{source}: [[camera]]: at least one camera is needed")
    if not tags:
        raise ConfigError(f"{source}: [[static_tag]]: at least one static tag is needed "
                          f"to find the array frame")
    ids = [t.tag_id for t in tags] + [o.tag_id for o in objs if o.tag_id >= 0]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: tag ids must be unique across static tags and objects")
    tr = read_section(table, "tracker", _TRACKER, source=source)
    return TrackingConfig(tuple(cams), tuple(tags), tuple(objs), tr["max_age"],
                          tr["moments_radius"])


# --- geometry helpers -------------------------------------------------------------------


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tag_object_points(size: float) -> np.ndarray:
    """``(4, 3)`` m: tag corners in the tag frame, detector order (IPPE_SQUARE layout)."""
    h = 0.5 * size
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def tag_corners_in_frame(centre: np.ndarray, R: np.ndarray, size: float) -> np.ndarray:
    """Corners ``(4, 3)`` of a tag with centre ``(3,)`` and orientation ``R`` (tag ->
    frame), in that frame."""
    return np.asarray(centre, float) + tag_object_points(size) @ np.asarray(R, float).T


def yaw_of_rotation(R: np.ndarray) -> float:
    """Yaw (rad) of a tag -> array rotation: angle of the tag's x axis in the xy plane."""
    return float(math.atan2(R[1, 0], R[0, 0]))


# --- detection and pose -----------------------------------------------------------------


class TagDetector:
    """AprilTag 36h11 detector (``cv2.aruco.ArucoDetector``); ``detect(gray)`` returns
    ``{tag id: corners (4, 2) px}`` (sub-pixel refined, detector corner order).

    ``window`` px: adaptive-threshold window of the fast pass (one pass; OpenCV's default
    runs three, 3..23 px, about 3x slower on 1080p). ``robust=True`` uses OpenCV's
    default multi-window thresholding instead; ``ObjectTracker`` falls back to it when
    the fast pass misses the static tags while locating a camera.
    """

    def __init__(self, *, refine: str = "subpix", window: int = 15, robust: bool = False):
        cv2 = _cv2()
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = {
            "none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
            "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}[refine]
        if not robust:
            if window < 3:
                raise ValueError(f"window must be >= 3 px, got {window}")
            window = int(window) | 1                       # odd
            params.adaptiveThreshWinSizeMin = window
            params.adaptiveThreshWinSizeMax = window
            params.adaptiveThreshWinSizeStep = 10
        self.detector = cv2.aruco.ArucoDetector(dictionary, params)

    def detect(self, image: np.ndarray) -> dict[int, np.ndarray]:
        cv2 = _cv2()
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        if ids is None:
            return {}
        out: dict[int, np.ndarray] = {}
        for c, i in zip(corners, ids.reshape(-1)):
            out.setdefault(int(i), c.reshape(4, 2).astype(np.float64))
        return out


def tag_pose(corners: np.ndarray, size: float, camera: CameraModel
             ) -> tuple[np.ndarray, np.ndarray]:
    """Pose of one tag from its 4 pixel corners: ``(R (3,3), t (3,))`` tag -> camera, m
    (``cv2.solvePnP`` with ``SOLVEPNP_IPPE_SQUARE``)."""
    cv2 = _cv2()
    ok, rvec, tvec = cv2.solvePnP(tag_object_points(size), np.asarray(corners, np.float64),
                                  camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise RuntimeError("solvePnP (IPPE_SQUARE) failed")
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.reshape(3)


def locate_camera(camera: CameraModel, detections: dict[int, np.ndarray],
                  static_tags: Sequence[StaticTag]) -> CameraModel | None:
    """Camera extrinsics from the static tags it sees (None if it sees none).

    Every visible static tag contributes its 4 corners to one ``cv2.solvePnP``
    (iterative refinement, initialised from the IPPE_SQUARE pose of the largest tag)."""
    cv2 = _cv2()
    seen = [s for s in static_tags if s.tag_id in detections]
    if not seen:
        return None
    obj = np.concatenate([s.corners() for s in seen])
    img = np.concatenate([detections[s.tag_id] for s in seen])
    # Initial guess from the tag with the largest image: camera <- tag <- array.
    best = max(seen, key=lambda s: cv2.contourArea(detections[s.tag_id].astype(np.float32)))
    R_ct, t_ct = tag_pose(detections[best.tag_id], best.size, camera)
    R_at = _rot_z(best.yaw)
    R0 = R_ct @ R_at.T
    t0 = t_ct - R0 @ best.centre
    rvec0, _ = cv2.Rodrigues(R0)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, rvec0, t0.reshape(3, 1),
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return camera.with_pose(R0, t0)
    R, _ = cv2.Rodrigues(rvec)
    return camera.with_pose(R, tvec.reshape(3))


def triangulate(cameras: Sequence[CameraModel], pixels: Sequence[np.ndarray], *,
                robust: bool = False) -> np.ndarray:
    """Points seen by two or more located cameras -> array frame ``(n, 3)`` m.

    ``pixels[i]``: ``(n, 2)`` px in camera i (same points, same order). Each camera pair
    is triangulated with ``cv2.triangulatePoints`` on undistorted normalised coordinates
    and the pairs are averaged, weighted by the sine of their ray angle (a wide baseline
    counts more than a narrow one). ``robust``: take the coordinate-wise median of the
    pair estimates instead (with 3+ cameras one bad view cannot drag the result)."""
    cv2 = _cv2()
    if len(cameras) < 2:
        raise ValueError("triangulation needs at least two cameras")
    norm = [c.undistort(p) for c, p in zip(cameras, pixels)]
    total, weight, estimates = 0.0, 0.0, []
    for a in range(len(cameras)):
        for b in range(a + 1, len(cameras)):
            X = cv2.triangulatePoints(cameras[a].projection(), cameras[b].projection(),
                                      norm[a].T.astype(np.float64), norm[b].T.astype(np.float64))
            pts = (X[:3] / X[3]).T
            ca, cb = cameras[a].centre, cameras[b].centre
            ra = pts.mean(0) - ca
            rb = pts.mean(0) - cb
            sine = np.linalg.norm(np.cross(ra, rb)) / (np.linalg.norm(ra) * np.linalg.norm(rb))
            w = max(float(sine), 1e-6)
            total = total + w * pts
            weight += w
            estimates.append(pts)
    if robust and len(estimates) >= 3:
        return np.median(np.stack(estimates), axis=0)
    return total / weight


def weighted_centroid(gray: np.ndarray, centre: np.ndarray, radius: float, *,
                      dark: bool = True, iterations: int = 3
                      ) -> tuple[np.ndarray, float] | None:
    """Intensity-weighted image moments in a ``2 radius`` px window about ``centre``.

    The weight of a pixel is its intensity deficit (``dark``) or excess relative to the
    window's median (the local background), so a dark object on the lighter fabric pulls
    the centroid to itself. The window is re-centred on the centroid ``iterations``
    times (mean shift), so a guess off by a fraction of the radius converges. The window
    should be about twice the blob's image radius. Returns ``(centroid (2,) px,
    orientation rad)`` (principal axis from the central second moments, image frame),
    or None if the window holds no weight."""
    cv2 = _cv2()
    h, w = gray.shape[:2]
    r = int(math.ceil(radius))
    c = np.asarray(centre, dtype=float)
    result = None
    for _ in range(max(1, iterations)):
        x0, y0 = max(int(round(c[0])) - r, 0), max(int(round(c[1])) - r, 0)
        x1, y1 = min(int(round(c[0])) + r + 1, w), min(int(round(c[1])) + r + 1, h)
        if x1 <= x0 or y1 <= y0:
            return result
        patch = gray[y0:y1, x0:x1].astype(np.float32)
        background = float(np.median(patch))
        weights = np.clip((background - patch) if dark else (patch - background), 0.0, None)
        weights = _keep_central_blob(weights, (c[0] - x0, c[1] - y0))
        m = cv2.moments(weights, binaryImage=False)
        if m["m00"] <= 1e-9:
            return result
        c = np.array([x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]])
        result = (c, 0.5 * math.atan2(2.0 * m["mu11"], m["mu20"] - m["mu02"]))
    return result


def _keep_central_blob(weights: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    """Zero every weight outside the blob nearest ``centre`` (px, patch coordinates):
    Otsu-threshold the weights, take the connected component closest to the centre,
    grow it by 2 px (the blurred rim keeps its weight), so clutter elsewhere in the
    window does not pull the centroid."""
    cv2 = _cv2()
    peak = float(weights.max())
    if peak <= 0:
        return weights
    scaled = np.round(weights * (255.0 / peak)).astype(np.uint8)
    _, binary = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    n, labels = cv2.connectedComponents(binary)
    if n < 2:                      # nothing above the threshold
        return weights
    ys, xs = np.nonzero(labels)
    d = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    keep = labels[ys[np.argmin(d)], xs[np.argmin(d)]]
    mask = cv2.dilate((labels == keep).astype(np.uint8), np.ones((5, 5), np.uint8))
    return weights * mask


def backproject_to_plane(camera: CameraModel, pixel: np.ndarray, z: float) -> np.ndarray:
    """The array-frame point ``(3,)`` m where the ray through ``pixel`` meets z = ``z``."""
    n = camera.undistort(np.asarray(pixel, float).reshape(1, 2))[0]
    ray = camera.R.T @ np.array([n[0], n[1], 1.0])
    c = camera.centre
    if abs(ray[2]) < 1e-12:
        raise ValueError("ray parallel to the plane")
    s = (z - c[2]) / ray[2]
    return c + s * ray


# --- the tracker ------------------------------------------------------------------------


@dataclass
class ObjectPose:
    """One object's estimate. ``position (3,)`` m array frame, ``yaw`` rad, ``lost``:
    no current fix (then position/yaw are the last known, not to be acted on);
    ``source``: 'triangulated (n cams)', 'tag (camera)' or 'moments ...'; ``stamp`` s."""

    position: np.ndarray
    yaw: float
    lost: bool
    source: str = ""
    stamp: float = 0.0
    n_cameras: int = 0


@dataclass
class ObjectTracker:
    """Tracks ``config.objects`` in frames from ``config.cameras``.

    ``update(frames, stamp=None)``: one image per camera (None where a camera has no
    frame). Cameras not yet located are located from the static tags first (set
    ``relocate_every`` > 0 to redo it every that many updates). Returns
    ``{name: ObjectPose}``; ``read_objects()`` gives the same as ``ObjectStates``.
    """

    config: TrackingConfig
    detector: TagDetector = field(default_factory=TagDetector)
    relocate_every: int = 0
    cameras: list[CameraModel] = field(init=False)
    poses: dict[str, ObjectPose] = field(init=False)
    updates: int = field(init=False, default=0)

    def __post_init__(self):
        self.cameras = list(self.config.cameras)
        self.poses = {o.name: ObjectPose(np.full(3, np.nan), float("nan"), True)
                      for o in self.config.objects}

    def update(self, frames: Sequence[np.ndarray | None], stamp: float | None = None
               ) -> dict[str, ObjectPose]:
        cv2 = _cv2()
        stamp = time.monotonic() if stamp is None else float(stamp)
        if len(frames) != len(self.cameras):
            raise ValueError(f"got {len(frames)} frames for {len(self.cameras)} cameras")
        grays, dets = [], []
        relocate = self.relocate_every > 0 and self.updates % self.relocate_every == 0
        for i, frame in enumerate(frames):
            if frame is None:
                grays.append(None)
                dets.append({})
                continue
            gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            d = self.detector.detect(gray)
            if not self.cameras[i].located or relocate:
                if not all(t.tag_id in d for t in self.config.static_tags):
                    d = {**d, **self._robust_detector().detect(gray)}
                located = locate_camera(self.cameras[i], d, self.config.static_tags)
                if located is not None:
                    self.cameras[i] = located
            grays.append(gray)
            dets.append(d)
        self.updates += 1
        for obj in self.config.objects:
            pose = self._locate(obj, grays, dets, stamp)
            if pose is not None:
                self.poses[obj.name] = pose
            else:
                # No fix in this update: report lost, never the stale pose as current.
                self.poses[obj.name].lost = True
        return dict(self.poses)

    def _robust_detector(self) -> TagDetector:
        if getattr(self, "_robust", None) is None:
            self._robust = TagDetector(robust=True)
        return self._robust

    def _locate(self, obj: ObjectSpec, grays, dets, stamp) -> ObjectPose | None:
        seeing = [i for i, d in enumerate(dets)
                  if obj.tag_id >= 0 and obj.tag_id in d and self.cameras[i].located]
        if len(seeing) >= 2:
            cams = [self.cameras[i] for i in seeing]
            corners = triangulate(cams, [dets[i][obj.tag_id] for i in seeing])
            centre = corners.mean(axis=0)
            x_axis = (corners[1] - corners[0]) + (corners[2] - corners[3])
            yaw = float(math.atan2(x_axis[1], x_axis[0]))
            return ObjectPose(centre, yaw, False, f"triangulated ({len(seeing)} cams)", stamp,
                              len(seeing))
        if len(seeing) == 1:
            cam = self.cameras[seeing[0]]
            R_ct, t_ct = tag_pose(dets[seeing[0]][obj.tag_id], obj.tag_size, cam)
            R_at = cam.R.T @ R_ct
            p = cam.R.T @ (t_ct - cam.t)
            return ObjectPose(p, yaw_of_rotation(R_at), False, f"tag ({cam.name})", stamp, 1)
        if obj.tag_id < 0:
            return self._moments(obj, grays, stamp)
        return None

    def _moments(self, obj: ObjectSpec, grays, stamp) -> ObjectPose | None:
        """Refine the last known position with intensity-weighted moments per camera."""
        last = self.poses[obj.name].position
        if not np.all(np.isfinite(last)):
            return None
        pix, cams = [], []
        for cam, gray in zip(self.cameras, grays):
            if gray is None or not cam.located:
                continue
            guess = cam.project(last[None])[0]
            found = weighted_centroid(gray, guess, self.config.moments_radius, dark=obj.dark)
            if found is not None:
                pix.append(found[0][None])
                cams.append(cam)
        if not cams:
            return None
        if len(cams) >= 2:
            p = triangulate(cams, pix, robust=True)[0]
        else:
            p = backproject_to_plane(cams[0], pix[0][0], obj.height)
        yaw = self.poses[obj.name].yaw
        return ObjectPose(p, yaw, False, f"moments ({len(cams)} cams)", stamp, len(cams))

    def seed(self, name: str, position: np.ndarray, yaw: float = 0.0) -> None:
        """Give a moments-tracked object its starting position (m, array frame)."""
        self.poses[name] = ObjectPose(np.asarray(position, float), float(yaw), False, "seed",
                                      time.monotonic())

    def read_objects(self, now: float | None = None):
        """The current poses as ``control.array.ObjectStates`` (n_envs = 1); a pose older
        than ``config.max_age`` s (``now`` default: the monotonic clock) is lost too."""
        from control.array import ObjectStates

        now = time.monotonic() if now is None else float(now)
        for pose in self.poses.values():
            if now - pose.stamp > self.config.max_age:
                pose.lost = True
        names = [o.name for o in self.config.objects]
        pos = np.stack([self.poses[n].position for n in names]) if names else np.zeros((0, 3))
        yaw = np.array([self.poses[n].yaw for n in names])
        lost = np.array([self.poses[n].lost for n in names], dtype=bool)
        return ObjectStates(position=pos[None], yaw=yaw[None], lost=lost[None])


def make_tracker(config: TrackingConfig, **kw) -> ObjectTracker:
    return ObjectTracker(config, **kw)


# --- frame sources ----------------------------------------------------------------------

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)


def iter_frames(*, camera: int | None = None, images: str | Path | None = None,
                n_cameras: int = 1) -> Iterator[list[np.ndarray | None]]:
    """Frames for ``ObjectTracker.update``: one list of ``n_cameras`` images per step.

    ``camera``: an OpenCV capture index, used as the first camera (the others get None).
    ``images``: a folder of recorded frames; with sub-folders ``cam0``, ``cam1``, ... the
    i-th image of each is one step, otherwise every image is a frame of the first camera.
    """
    cv2 = _cv2()
    if camera is not None:
        cap = cv2.VideoCapture(int(camera))
        if not cap.isOpened():
            raise RuntimeError(f"cannot open camera {camera}")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, 1920)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, 1080)
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    return
                yield [frame] + [None] * (n_cameras - 1)
        finally:
            cap.release()
    if images is None:
        raise ValueError("give a camera index or an images folder")
    folder = Path(images)
    if not folder.is_dir():
        raise FileNotFoundError(f"no such folder: {folder}")
    subs = [folder / f"cam{i}" for i in range(n_cameras)]
    if any(s.is_dir() for s in subs):
        lists: list[list[Path]] = [_images_in(s) if s.is_dir() else [] for s in subs]
        n = max(len(x) for x in lists)
        for k in range(n):
            yield [cv2.imread(str(x[k]), cv2.IMREAD_GRAYSCALE) if k < len(x) else None
                   for x in lists]
        return
    for path in _images_in(folder):
        yield [cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)] + [None] * (n_cameras - 1)



class TrackerThread:
    """Runs an ``ObjectTracker`` on a frame source in a background thread, so that
    ``HardwareArray(tracker=TrackerThread(...))`` answers ``read_objects()`` with the
    latest poses while the control loop runs.

    ``frames``: an iterator of per-camera frame lists (``iter_frames``). ``read_objects``
    and ``poses`` are safe to call from any thread; a pose older than the tracker's
    ``max_age`` reads as lost. ``stop()`` ends the thread; ``frames_processed`` and
    ``error`` (an exception from the source, if any) report how it went.
    """

    def __init__(self, tracker: ObjectTracker, frames: Iterator[list[np.ndarray | None]]):
        import threading

        self.tracker = tracker
        self._frames = frames
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.frames_processed = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="tracker", daemon=True)

    def start(self) -> "TrackerThread":
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            for frames in self._frames:
                if self._stop.is_set():
                    break
                with self._lock:
                    self.tracker.update(frames)
                    self.frames_processed += 1
        except Exception as exc:  # reported, never silently lost
            self.error = exc

    def poses(self) -> dict[str, ObjectPose]:
        with self._lock:
            return {k: ObjectPose(v.position.copy(), v.yaw, v.lost, v.source, v.stamp,
                                  v.n_cameras) for k, v in self.tracker.poses.items()}

    def read_objects(self, now: float | None = None):
        with self._lock:
            return self.tracker.read_objects(now)

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
