"""Tracking on synthetic renders with known intrinsics and poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from control.config import ConfigError  # noqa: E402
from hardware.render import (  # noqa: E402
    RenderedTag, default_cameras, look_at, render_frame, tag_rotation,
)
from hardware.tracking import (  # noqa: E402
    ObjectSpec, ObjectTracker, TagDetector, TrackingConfig, backproject_to_plane,
    load_tracking_config, locate_camera, tag_pose, triangulate, weighted_centroid,
    yaw_of_rotation,
)


@pytest.fixture(scope="module")
def cfg():
    return load_tracking_config()


@pytest.fixture(scope="module")
def centre(geometry):
    lo, hi = geometry.bounds
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, geometry.z_neutral])


def _static(cfg):
    return [RenderedTag(s.tag_id, s.centre, tag_rotation(s.yaw), s.size) for s in cfg.static_tags]


def _wrap_deg(a):
    return abs(math.degrees((a + math.pi) % (2 * math.pi) - math.pi))


def test_look_at_and_projection_known_answer():
    R, t = look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert np.allclose(R @ [0, 0, -1.0], [0, 0, 1.0])              # looking down -z
    assert np.allclose(R @ np.zeros(3) + t, [0, 0, 1.0])            # origin 1 m ahead
    cam = default_cameras(np.zeros(3))[0]
    px = cam.project(np.zeros((1, 3)))[0]
    assert np.allclose(px, [959.5, 539.5], atol=1e-6)               # looked-at point: centre


def test_triangulation_known_answer(centre):
    cams = default_cameras(centre)
    pts = centre + np.array([[0.01, -0.02, 0.03], [-0.05, 0.04, 0.0], [0.1, 0.1, -0.02]])
    est = triangulate(cams, [c.project(pts) for c in cams])
    assert np.abs(est - pts).max() < 1e-9


def test_backprojection_known_answer(centre):
    cam = default_cameras(centre)[2]
    p = centre + [0.03, -0.04, 0.02]
    assert np.allclose(backproject_to_plane(cam, cam.project(p[None])[0], p[2]), p, atol=1e-9)


def test_detector_finds_36h11_tags_and_pnp_recovers_pose(cfg, centre):
    rng = np.random.default_rng(1)
    cam = default_cameras(centre)[0]
    R = tag_rotation(0.7, 0.05, 1.0)
    p = centre + [0.02, 0.03, 0.03]
    img = render_frame(cam, _static(cfg) + [RenderedTag(10, p, R, 0.03)], rng=rng)
    det = TagDetector().detect(img)
    assert set(det) == {0, 1, 2, 3, 10}
    # Corners land where the known camera projects them (sub-pixel).
    from hardware.tracking import tag_corners_in_frame
    truth = cam.project(tag_corners_in_frame(p, R, 0.03))
    assert np.abs(det[10] - truth).max() < 0.5
    R_ct, t_ct = tag_pose(det[10], 0.03, cam)
    assert np.linalg.norm(cam.R.T @ (t_ct - cam.t) - p) < 0.015     # one camera: depth-limited
    assert _wrap_deg(yaw_of_rotation(cam.R.T @ R_ct) - 0.7) < 1.0
    located = locate_camera(type(cam)(cam.name, cam.K, cam.dist, cam.size), det,
                            cfg.static_tags)
    assert np.linalg.norm(located.centre - cam.centre) < 0.002       # 2 mm camera position


def test_fused_tracking_accuracy_over_renders(cfg, centre, geometry, capsys):
    rng = np.random.default_rng(7)
    lo, hi = geometry.bounds
    pos_err, yaw_err = [], []
    for _ in range(6):
        cams = default_cameras(centre, rng=rng, jitter=0.02)
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), 0.16])
        yaw = rng.uniform(-math.pi, math.pi)
        R = tag_rotation(yaw, rng.uniform(0, 0.05), rng.uniform(0, 6.28))
        frames = [render_frame(c, _static(cfg) + [RenderedTag(10, p, R, 0.03)], rng=rng,
                               blur_sigma=rng.uniform(0.6, 1.5), noise_sigma=rng.uniform(2, 5))
                  for c in cams]
        pose = ObjectTracker(cfg).update(frames, stamp=0.0)["puck"]
        assert not pose.lost and pose.n_cameras == 4 and pose.source.startswith("triangulated")
        pos_err.append(np.linalg.norm(pose.position - p) * 1e3)
        yaw_err.append(_wrap_deg(pose.yaw - yaw_of_rotation(R)))
    with capsys.disabled():
        print(f"\ntracking, 6 renders x 4 cameras: position error median "
              f"{np.median(pos_err):.3f} mm, max {max(pos_err):.3f} mm; yaw median "
              f"{np.median(yaw_err):.3f} deg, max {max(yaw_err):.3f} deg")
    assert max(pos_err) < 1.0 and max(yaw_err) < 1.0


def test_tracker_reports_lost_not_stale(cfg, centre):
    rng = np.random.default_rng(3)
    cams = default_cameras(centre)
    p = centre + [0.02, 0.0, 0.03]
    with_obj = [render_frame(c, _static(cfg) + [RenderedTag(10, p, np.eye(3), 0.03)], rng=rng)
                for c in cams]
    without = [render_frame(c, _static(cfg), rng=rng) for c in cams]
    tracker = ObjectTracker(cfg)
    assert not tracker.update(with_obj, stamp=0.0)["puck"].lost
    pose = tracker.update(without, stamp=0.033)["puck"]
    assert pose.lost                                     # gone from view: lost at once
    states = tracker.read_objects(now=0.033)
    assert states.lost.tolist() == [[True]] and states.position.shape == (1, 1, 3)
    assert not tracker.update(with_obj, stamp=0.066)["puck"].lost
    assert tracker.read_objects(now=0.066 + cfg.max_age + 0.01).lost[0, 0]   # too old


def test_moments_tracker_follows_a_dark_disc(cfg, centre):
    rng = np.random.default_rng(5)
    cams = default_cameras(centre)
    disc = centre + [0.03, -0.02, 0.03]
    frames = [render_frame(c, _static(cfg), rng=rng, discs=[(disc, 0.015)]) for c in cams]
    dcfg = TrackingConfig(cfg.cameras, cfg.static_tags, (ObjectSpec("disc", -1, 0, disc[2]),),
                          moments_radius=60.0)
    tracker = ObjectTracker(dcfg)
    tracker.seed("disc", disc + [0.004, -0.003, 0.0])
    tracker.poses["disc"].stamp = 0.0
    pose = tracker.update(frames, stamp=0.01)["disc"]
    assert not pose.lost and pose.source == "moments (4 cams)"
    assert np.linalg.norm(pose.position - disc) < 2e-3
    # weighted_centroid alone: a synthetic Gaussian blob, known centre.
    yy, xx = np.mgrid[0:100, 0:120]
    img = (200 - 120 * np.exp(-((xx - 61.3) ** 2 / 50 + (yy - 40.7) ** 2 / 18))).astype(np.uint8)
    c, angle = weighted_centroid(img, np.array([55.0, 45.0]), 30)
    assert np.allclose(c, [61.3, 40.7], atol=0.15) and abs(angle) < 0.05


def test_tracking_config_errors(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("[[camera]]\nname='c'\nfx=1000.0\nfy=1000.0\ncx=1.0\ncy=1.0\nwidth=10\n"
                 "height=10\n")
    with pytest.raises(ConfigError, match="static_tag"):
        load_tracking_config(p)
    p.write_text("[[camera]]\nname='c'\nfx=-1.0\nfy=1000.0\ncx=1.0\ncy=1.0\nwidth=10\n"
                 "height=10\n")
    with pytest.raises(ConfigError, match=r"\[camera 0\].fx: expected a number in px"):
        load_tracking_config(p)


def test_waves_hardware_track_images(tmp_path, cfg, centre, capsys):
    from control.cli import main as waves

    rng = np.random.default_rng(11)
    cams = default_cameras(centre)
    p = centre + [-0.03, 0.02, 0.03]
    for i, c in enumerate(cams):
        (tmp_path / f"cam{i}").mkdir()
        for k in range(2):
            tags = _static(cfg) + ([RenderedTag(10, p, tag_rotation(0.5), 0.03)] if k == 0 else [])
            cv2.imwrite(str(tmp_path / f"cam{i}" / f"{k:04d}.png"), render_frame(c, tags, rng=rng))
    assert waves(["hardware", "track", "--images", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    first = lines[1].split()
    assert first[:2] == ["0", "puck"] and "triangulated" in lines[1]
    assert abs(float(first[2]) - p[0] * 1e3) < 1.0 and abs(float(first[3]) - p[1] * 1e3) < 1.0
    assert abs(float(first[5]) - math.degrees(0.5)) < 1.0
    assert lines[2].split()[:2] == ["1", "puck"] and lines[2].endswith("lost")


def test_lens_distortion_is_undistorted(cfg, centre):
    """Cameras with barrel distortion (known to the tracker): still sub-millimetre."""
    rng = np.random.default_rng(21)
    dist = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    cams = [type(c)(c.name, c.K, dist, c.size, c.R, c.t) for c in default_cameras(centre)]
    p = centre + [-0.06, 0.05, 0.03]
    frames = [render_frame(c, _static(cfg) + [RenderedTag(10, p, tag_rotation(1.2), 0.03)],
                           rng=rng) for c in cams]
    tracker_cams = tuple(type(c)(c.name, c.K, dist, c.size) for c in cfg.cameras)
    pose = ObjectTracker(TrackingConfig(tracker_cams, cfg.static_tags, cfg.objects)).update(
        frames)["puck"]
    assert np.linalg.norm(pose.position - p) < 5e-4 and _wrap_deg(pose.yaw - 1.2) < 0.5
    # Ignoring the distortion costs accuracy: the test can fail.
    naive = tuple(type(c)(c.name, c.K, np.zeros(5), c.size) for c in cfg.cameras)
    bad = ObjectTracker(TrackingConfig(naive, cfg.static_tags, cfg.objects)).update(
        frames)["puck"]
    assert np.linalg.norm(bad.position - p) > np.linalg.norm(pose.position - p)


def test_tracker_thread_feeds_the_hardware_array(cfg, centre, bank, board_map, geometry):
    """A background tracker answers HardwareArray.read_objects with a fresh pose."""
    import time

    from hardware.array import HardwareArray
    from hardware.tracking import TrackerThread

    rng = np.random.default_rng(2)
    cams = default_cameras(centre)
    p = centre + [0.04, 0.01, 0.03]
    frames = [render_frame(c, _static(cfg) + [RenderedTag(10, p, tag_rotation(-0.4), 0.03)],
                           rng=rng) for c in cams]
    thread = TrackerThread(ObjectTracker(cfg), iter([frames, frames, frames])).start()
    thread.join(timeout=20)
    assert thread.error is None and thread.frames_processed == 3
    arr = HardwareArray.connect(geometry, board_map, paths=list(bank.devices.values()),
                                tracker=thread, push_calibration=False)
    try:
        states = thread.read_objects(now=thread.poses()["puck"].stamp)
        assert states.position.shape == (1, 1, 3) and not states.lost[0, 0]
        assert np.linalg.norm(states.position[0, 0] - p) < 1e-3
        assert _wrap_deg(states.yaw[0, 0] + 0.4) < 0.5
        assert thread.read_objects(now=time.monotonic() + 1.0).lost[0, 0]   # stale -> lost
        assert arr.read_objects().n_objects == 1
    finally:
        arr.close()
        thread.stop()
