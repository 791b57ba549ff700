"""Synthetic camera renders with known intrinsics and poses, for testing the tracker.

A scene is the array surface (a textured grey plane at z = 0 plus a membrane-coloured
band), static AprilTags at known array positions and object tags (or dark discs for the
moments tracker) at known poses. Each tag is drawn by warping the printed tag (OpenCV's
``generateImageMarker`` with a white quiet zone) into the frame with the homography of
its projected corners (``cv2.warpPerspective``, into the tag's bounding box only); then
the frame gets a Gaussian blur (optics, defocus) and Gaussian noise (sensor), both seeded.

Cameras: ``look_at`` builds OpenCV extrinsics (array -> camera) for a camera at a point
looking at another; ``default_cameras`` places four 1080p cameras round and above the
array as in the paper's rig (positions are ours).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.tracking import CameraModel, StaticTag, tag_corners_in_frame

__all__ = ["look_at", "default_cameras", "RenderedTag", "render_frame", "tag_rotation",
           "default_static_tags"]


def _cv2():
    import cv2

    return cv2


def look_at(eye: np.ndarray, target: np.ndarray, up_hint=(0.0, 1.0, 0.0)
            ) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV extrinsics ``(R, t)`` (array -> camera) of a camera at ``eye`` (m) looking
    at ``target`` (m); the image's 'up' is toward ``up_hint`` as far as possible."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_hint, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def default_cameras(centre: np.ndarray, *, height: float = 0.65, offset: float = 0.22,
                    size=(1920, 1080), focal: float = 1400.0, rng=None,
                    jitter: float = 0.0) -> list[CameraModel]:
    """Four located cameras round ``centre (3,)`` m: ``offset`` m out along +-x and +-y,
    ``height`` m above, all looking at the centre. ``focal`` px (1400 px at 1080p is a
    ~69 degree horizontal field of view). ``jitter`` m: random extra offset of each eye
    (``rng``: numpy Generator)."""
    w, h = size
    K = np.array([[focal, 0, (w - 1) / 2], [0, focal, (h - 1) / 2], [0, 0, 1.0]])
    cams = []
    for i, (dx, dy) in enumerate([(1, 0), (-1, 0), (0, 1), (0, -1)]):
        eye = np.asarray(centre, float) + np.array([dx * offset, dy * offset, height])
        if jitter and rng is not None:
            eye = eye + rng.normal(0.0, jitter, 3)
        R, t = look_at(eye, centre)
        cams.append(CameraModel(f"cam{i}", K, np.zeros(5), size, R, t))
    return cams


def default_static_tags(lo: np.ndarray, hi: np.ndarray, *, margin: float = 0.05,
                        size: float = 0.05, z: float = 0.0, first_id: int = 0
                        ) -> list[StaticTag]:
    """Four static tags just outside the corners of the box ``lo..hi (2,)`` m."""
    xs = (lo[0] - margin, hi[0] + margin)
    ys = (lo[1] - margin, hi[1] + margin)
    out = []
    for k, (x, y) in enumerate([(xs[0], ys[0]), (xs[1], ys[0]), (xs[0], ys[1]), (xs[1], ys[1])]):
        out.append(StaticTag(first_id + k, np.array([x, y, z]), 0.0, size))
    return out


def tag_rotation(yaw: float, tilt: float = 0.0, tilt_axis: float = 0.0) -> np.ndarray:
    """Tag -> array rotation: yaw about +z after a small tilt (rad) about the in-plane
    axis at angle ``tilt_axis``."""
    cz, sz = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    axis = np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0])
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Rt = np.eye(3) + math.sin(tilt) * Kx + (1 - math.cos(tilt)) * Kx @ Kx
    return Rt @ Rz


@dataclass(frozen=True)
class RenderedTag:
    """A tag in the scene: id, centre ``(3,)`` m, rotation ``R`` (tag -> array), size m."""

    tag_id: int
    centre: np.ndarray
    R: np.ndarray
    size: float


_MARKERS: dict[tuple[int, int], np.ndarray] = {}


def _marker(tag_id: int, px: int) -> np.ndarray:
    """The printed tag: 8-module black-bordered 36h11 code plus a 1-module white margin."""
    key = (tag_id, px)
    if key not in _MARKERS:
        cv2 = _cv2()
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        m = cv2.aruco.generateImageMarker(d, tag_id, px, borderBits=1)
        pad = px // 8
        _MARKERS[key] = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT,
                                           value=255)
    return _MARKERS[key]


def _background(size, rng) -> np.ndarray:
    cv2 = _cv2()
    w, h = size
    coarse = rng.normal(0.0, 1.0, (h // 40 + 2, w // 40 + 2)).astype(np.float32)
    texture = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    shading = 1.0 - 0.15 * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2)
    return (150.0 + 8.0 * texture) * shading


def render_frame(camera: CameraModel, tags: list[RenderedTag], *, rng: np.random.Generator,
                 blur_sigma: float = 1.0, noise_sigma: float = 3.0,
                 discs: list[tuple[np.ndarray, float]] = (),
                 background: np.ndarray | None = None, clutter: int = 40) -> np.ndarray:
    """One grey 8-bit frame from ``camera`` (located). ``tags`` are drawn where they
    project; ``discs``: dark flat discs ``(centre (3,) m, radius m)`` lying flat (for the
    moments tracker). ``blur_sigma`` px, ``noise_sigma`` grey levels. ``clutter``: that
    many random dark and light quadrilaterals (10..90 px: cables, screws, shadows) under
    the tags, so the detector has false candidates to reject."""
    cv2 = _cv2()
    w, h = camera.size
    img = (background.copy() if background is not None
           else _background(camera.size, rng)).astype(np.float32)
    for _ in range(int(clutter)):
        c = rng.uniform([0, 0], [w, h])
        size = rng.uniform(10, 90)
        quad = c + rng.uniform(-0.5, 0.5, (4, 2)) * size + np.array(
            [[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size / 2
        cv2.fillConvexPoly(img, np.round(quad).astype(np.int32),
                           float(rng.choice([rng.uniform(10, 70), rng.uniform(200, 250)])))
    for centre, radius in discs:
        angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        pts = np.asarray(centre, float) + radius * np.stack(
            [np.cos(angles), np.sin(angles), np.zeros_like(angles)], -1)
        px = camera.project(pts)
        cv2.fillPoly(img, [np.round(px * 16).astype(np.int32)], 40.0, lineType=cv2.LINE_AA,
                     shift=4)
    for tag in tags:
        corners3 = tag_corners_in_frame(tag.centre, tag.R, tag.size * 10 / 8)  # with margin
        cam_pts = (camera.R @ corners3.T).T + camera.t
        if np.any(cam_pts[:, 2] <= 0.01):
            continue
        dst = camera.project(corners3).astype(np.float32)
        x0, y0 = np.floor(dst.min(0)).astype(int) - 2
        x1, y1 = np.ceil(dst.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        side_px = int(np.clip(np.max(np.linalg.norm(np.diff(dst, axis=0, append=dst[:1]),
                                                    axis=1)) * 1.5, 80, 800)) // 8 * 8
        marker = _marker(tag.tag_id, side_px).astype(np.float32)
        n = marker.shape[0]
        src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32) - 0.5
        H = cv2.getPerspectiveTransform(src, dst - np.array([x0, y0], np.float32))
        roi = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(marker, H, roi, flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.ones_like(marker), H, roi, flags=cv2.INTER_LINEAR)
        patch = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = patch * (1 - mask) + warped * mask
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)
