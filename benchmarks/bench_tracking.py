"""Tracking accuracy and frame rate on synthetic 1080p renders (hardware/tracking.py).

Each scene: four 1080p cameras round and above the array (positions jittered by 2 cm,
so every scene re-locates its cameras from the four static AprilTags), one object tag
(30 mm, AprilTag 36h11) at a random array position, yaw and a small tilt (the membrane
is not flat), 40 random clutter quadrilaterals, Gaussian blur sigma 0.6..1.5 px and
noise sigma 2..5 grey levels.
Printed:

* position and yaw errors of the fused estimate (all cameras, triangulated) and, as the
  baseline, of one camera alone (IPPE_SQUARE pose from camera 0);
* the moments tracker's position error on a dark 30 mm disc (seeded 5 mm off);
* the fused errors with lens distortion (known to the tracker) and with intrinsics the
  tracker has wrong (focal length +1 %, principal point off by a few px);
* frames per second of one camera stream on 1080p images, one core
  (``cv2.setNumThreads(1)``), cameras already located; the cameras run at 30 FPS.

Usage: ``python benchmarks/bench_tracking.py [--scenes N] [--seed S]``. The last line is
``RESULT {"pos_err_mm_median", "pos_err_mm_p95", "yaw_err_deg_median", "fps_1080p"}``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None) -> None:
    import cv2

    from control.kinematics import ArrayGeometry
    from hardware.render import RenderedTag, default_cameras, render_frame, tag_rotation
    from hardware.tracking import (
        ObjectSpec, ObjectTracker, TagDetector, TrackingConfig, load_tracking_config,
    )

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=60, help="number of scenes (count)")
    parser.add_argument("--fps-frames", type=int, default=120,
                        help="frames timed for the frame rate (count)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)

    geometry = ArrayGeometry.default()
    cfg = load_tracking_config()
    obj = next(o for o in cfg.objects if o.tag_id >= 0)
    lo, hi = geometry.bounds
    z_tag = obj.height
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, geometry.z_neutral])
    static = [RenderedTag(s.tag_id, s.centre, tag_rotation(s.yaw), s.size)
              for s in cfg.static_tags]

    fused_pos, fused_yaw, single_pos, single_yaw, moments_pos = [], [], [], [], []
    disc_cfg = TrackingConfig(cfg.cameras, cfg.static_tags,
                              (ObjectSpec("disc", -1, 0.0, z_tag, True),), cfg.max_age,
                              moments_radius=60.0)   # px, ~2x the disc's image radius
    render_time = 0.0
    last_frames = None
    for _ in range(args.scenes):
        cams = default_cameras(centre, rng=rng, jitter=0.02)
        p = np.array([rng.uniform(lo[0] + 0.02, hi[0] - 0.02),
                      rng.uniform(lo[1] + 0.02, hi[1] - 0.02), z_tag])
        yaw = rng.uniform(-np.pi, np.pi)
        R = tag_rotation(yaw, rng.uniform(0.0, np.radians(4.0)), rng.uniform(0, 2 * np.pi))
        tags = static + [RenderedTag(obj.tag_id, p, R, obj.tag_size)]
        disc_p = np.array([rng.uniform(lo[0] + 0.03, hi[0] - 0.03),
                           rng.uniform(lo[1] + 0.03, hi[1] - 0.03), z_tag])
        if np.linalg.norm(disc_p[:2] - p[:2]) < 0.06:
            disc_p[:2] = p[:2] + 0.06 * (disc_p[:2] - p[:2] + 1e-9) / (
                np.linalg.norm(disc_p[:2] - p[:2]) + 1e-9)
        blur, noise = rng.uniform(0.6, 1.5), rng.uniform(2.0, 5.0)
        t0 = time.perf_counter()
        frames = [render_frame(c, tags, rng=rng, blur_sigma=blur, noise_sigma=noise,
                               discs=[(disc_p, 0.015)]) for c in cams]
        render_time += time.perf_counter() - t0
        last_frames = frames
        true_yaw = float(np.arctan2(R[1, 0], R[0, 0]))

        def yaw_err(y, true_yaw=true_yaw):
            return abs(np.degrees((y - true_yaw + np.pi) % (2 * np.pi) - np.pi))

        fused = ObjectTracker(cfg).update(frames)[obj.name]
        if not fused.lost:
            fused_pos.append(np.linalg.norm(fused.position - p) * 1e3)
            fused_yaw.append(yaw_err(fused.yaw))
        else:
            fused_pos.append(np.inf)
            fused_yaw.append(np.inf)
        single = ObjectTracker(cfg).update([frames[0]] + [None] * (len(frames) - 1))[obj.name]
        if not single.lost:
            single_pos.append(np.linalg.norm(single.position - p) * 1e3)
            single_yaw.append(yaw_err(single.yaw))
        mt = ObjectTracker(disc_cfg)
        guess = disc_p + np.append(rng.normal(0, 1, 2) / np.sqrt(2) * 0.005, 0.0)
        mt.seed("disc", guess)
        mt.poses["disc"].stamp = 0.0
        m = mt.update(frames, stamp=1.0)["disc"]
        moments_pos.append(np.linalg.norm(m.position - disc_p) * 1e3 if not m.lost else np.inf)

    fp, fy = np.array(fused_pos), np.array(fused_yaw)
    sp, sy = np.array(single_pos), np.array(single_yaw)
    mp = np.array(moments_pos)
    found = np.isfinite(fp)
    print(f"scenes: {args.scenes} (4 cameras each, 1920x1080), rendered in "
          f"{render_time:.1f} s; object tag found in {found.sum()}/{len(fp)}")
    print(f"{'estimate':<34} {'pos median':>11} {'pos p95':>9} {'yaw median':>11} "
          f"{'yaw p95':>8}")
    print(f"{'fused, triangulated (4 cams)':<34} {np.median(fp):9.3f}mm "
          f"{np.percentile(fp, 95):7.3f}mm {np.median(fy):9.3f}deg {np.percentile(fy, 95):6.3f}deg")
    print(f"{'baseline: one camera, IPPE_SQUARE':<34} {np.median(sp):9.3f}mm "
          f"{np.percentile(sp, 95):7.3f}mm {np.median(sy):9.3f}deg {np.percentile(sy, 95):6.3f}deg")
    print(f"{'moments, dark 30 mm disc':<34} {np.median(mp):9.3f}mm "
          f"{np.percentile(mp, 95):7.3f}mm {'-':>11} {'-':>8}")
    print(f"fused / one-camera median position error: {np.median(fp) / np.median(sp):.3f}")

    # Robustness: lens distortion the tracker knows, and intrinsics it has wrong.
    def scenario(n: int, *, dist, focal_error: float, pp_error, known_dist: bool):
        errs, yerrs = [], []
        for _ in range(n):
            nominal = default_cameras(centre, rng=rng, jitter=0.02)
            true = []
            for c in nominal:
                K = c.K.copy()
                K[0, 0] *= 1 + focal_error
                K[1, 1] *= 1 + focal_error
                K[:2, 2] += pp_error
                true.append(type(c)(c.name, K, np.asarray(dist, float), c.size, c.R, c.t))
            p = np.array([rng.uniform(lo[0] + 0.02, hi[0] - 0.02),
                          rng.uniform(lo[1] + 0.02, hi[1] - 0.02), z_tag])
            R = tag_rotation(rng.uniform(-np.pi, np.pi), rng.uniform(0.0, np.radians(4.0)),
                             rng.uniform(0, 2 * np.pi))
            frames = [render_frame(c, static + [RenderedTag(obj.tag_id, p, R, obj.tag_size)],
                                   rng=rng, blur_sigma=rng.uniform(0.6, 1.5),
                                   noise_sigma=rng.uniform(2.0, 5.0)) for c in true]
            cams = tuple(type(c)(c.name, c.K, np.asarray(dist if known_dist else np.zeros(5),
                                                         float), c.size)
                         for c in cfg.cameras)
            pose = ObjectTracker(TrackingConfig(cams, cfg.static_tags, cfg.objects)).update(
                frames)[obj.name]
            errs.append(np.linalg.norm(pose.position - p) * 1e3 if not pose.lost else np.inf)
            yerrs.append(abs(np.degrees((pose.yaw - np.arctan2(R[1, 0], R[0, 0]) + np.pi)
                                        % (2 * np.pi) - np.pi)) if not pose.lost else np.inf)
        return np.array(errs), np.array(yerrs)

    n_rob = max(args.scenes // 3, 5)
    for label, kw in [
        ("barrel distortion k1=-0.08 (known)", dict(dist=[-0.08, 0.02, 0, 0, 0],
                                                    focal_error=0.0, pp_error=[0, 0],
                                                    known_dist=True)),
        ("intrinsics off: f +1%, c +(3,-2) px", dict(dist=np.zeros(5), focal_error=0.01,
                                                     pp_error=[3.0, -2.0], known_dist=True)),
    ]:
        e, y = scenario(n_rob, **kw)
        print(f"{label:<34} {np.median(e):9.3f}mm {np.percentile(e, 95):7.3f}mm "
              f"{np.median(y):9.3f}deg {np.percentile(y, 95):6.3f}deg  ({n_rob} scenes)")

    # Frame rate: one camera stream, located, 1080p, one core.
    stream = ObjectTracker(TrackingConfig(cfg.cameras[:1], cfg.static_tags, cfg.objects,
                                          cfg.max_age, cfg.moments_radius))
    stream.update(last_frames[:1])
    frames_pool = last_frames
    detector_only = ObjectTracker(cfg).detector

    robust = TagDetector(robust=True)
    steps = {"full": lambda f: stream.update([f]), "det": detector_only.detect,
             "default": robust.detect}
    times: dict[str, list[float]] = {k: [] for k in steps}
    # Interleaved, so all three see the same load from other processes; the median
    # frame time is robust to what load spikes remain.
    for i in range(args.fps_frames):
        frame = frames_pool[i % len(frames_pool)]
        for key, fn in steps.items():
            t0 = time.perf_counter()
            fn(frame)
            times[key].append(time.perf_counter() - t0)
    full, det, default = (np.array(times[k]) for k in ("full", "det", "default"))
    fps, det_fps = 1.0 / np.median(full), 1.0 / np.median(det)
    print(f"frame rate, one 1080p stream on one core: {fps:.1f} FPS from the median frame "
          f"time {np.median(full) * 1e3:.1f} ms (p95 {np.percentile(full, 95) * 1e3:.1f} ms, "
          f"mean-based {1.0 / full.mean():.1f} FPS); detector alone {det_fps:.1f} FPS")
    print(f"baseline: OpenCV's default 3-window thresholding {1.0 / np.median(default):.1f} FPS"
          f" -> single-window pass is {np.median(default) / np.median(det):.2f}x faster")
    print(f"camera rate 30 FPS -> tracking runs at {fps / 30.0:.2f}x real time per camera")
    print("RESULT " + json.dumps({
        "pos_err_mm_median": round(float(np.median(fp)), 4),
        "pos_err_mm_p95": round(float(np.percentile(fp, 95)), 4),
        "yaw_err_deg_median": round(float(np.median(fy)), 4),
        "fps_1080p": round(float(fps), 1),
    }))


if __name__ == "__main__":
    main()
