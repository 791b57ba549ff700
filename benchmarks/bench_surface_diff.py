"""Where our membrane and MuJoCo flex settle differently under the same tip command.

The same static tip field - a tilt plus a bowl, ``dz = 6 mm u + 10 mm (u^2 + v^2) - 10 mm``
with ``u, v`` the tip coordinates scaled to [-1, 1] across the array (from -10 mm at the
centre to +16 mm at the corners; every span inside the connected workspace) - is held in
both models, without an object, for ``--settle`` s from rest. Each settled surface is then
sampled on a common (x, y) grid (``--grid`` m spacing) inside the convex hull of the tips,
inset by 2 mm, by linear interpolation over that model's nodes (the free corner flaps
outside the tip hull are left out: without bending stiffness they hang, and their height
is not a function of (x, y)).

Models compared (same run):
  * ours, full default model (``load_fabric()``: orthotropic, nonlinear, tension-only,
    locks and domes), vs MuJoCo flex (isotropic linear equivalent of the same file, see
    ``membrane_sim.mujoco_flex.FlexMaterial.from_fabric``): the RESULT figures;
  * ours with the *same* isotropic linear material as MuJoCo
    (``FlexMaterial.to_fabric()``) vs MuJoCo: separates solver/discretisation differences
    from the fabric model's (printed, and ``*_iso_mm`` in RESULT).
Also printed: how far each compared surface (nodes inside the tip hull) still moved over
the last 10 % of the settle (mm), so an unsettled model shows.

Writes ``surface_diff.png`` to ``--out`` (default ./out): MuJoCo's height, ours, and the
difference (ours - MuJoCo), in mm relative to the neutral tip plane.

Run: python benchmarks/bench_surface_diff.py [--settle 5] [--grid 0.002] [--out out]
Last line: RESULT {"max_height_diff_mm": ..., "rms_height_diff_mm": ...,
"max_height_diff_iso_mm": ..., "rms_height_diff_iso_mm": ...}
"""

from __future__ import annotations

import _common

_common.limit_threads(1)

import argparse  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from control.kinematics import ArrayGeometry  # noqa: E402


def tip_command(geometry: ArrayGeometry) -> np.ndarray:
    """The static test field: tips ``(n_tips, 3)`` m (tilt + bowl, see module docstring)."""
    xy = geometry.lattice_xy
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    u, v = ((2.0 * (xy - lo) / (hi - lo)) - 1.0).T
    tips = geometry.neutral_tips.copy()
    tips[:, 2] += 0.006 * u + 0.010 * (u * u + v * v) - 0.010
    return tips


def settle(step, read, settle_time: float, chunk: float, compared: np.ndarray
           ) -> tuple[np.ndarray, float]:
    """Run ``step(chunk)`` until ``settle_time``; return (final nodes, max motion of the
    ``compared`` nodes (bool mask) over the last 10 % of the time, m)."""
    n = max(10, int(round(settle_time / chunk)))
    tail = max(1, n // 10)
    before = None
    for i in range(n):
        if i == n - tail:
            before = read()
        step(chunk)
    nodes = read()
    return nodes, float(np.linalg.norm(nodes - before, axis=-1)[compared].max())


def mujoco_surface(geometry, targets, settle_time, material=None):
    from membrane_sim.mujoco_flex import MujocoFlexScene

    scene = MujocoFlexScene(geometry, with_object=False, material=material)
    scene.reset(tip_positions=targets)
    chunk = scene.timestep * max(1, int(round(settle_time / 40 / scene.timestep)))
    inside = _in_tip_hull(geometry, scene.mesh.rest_xy, pad=1e-6)
    nodes, motion = settle(lambda dt: scene.step(targets, dt), scene.surface_nodes,
                           settle_time, chunk, inside)
    return nodes[inside], motion, scene


def ours_surface(geometry, targets, settle_time, fabric):
    from membrane_sim.sim import MembraneArraySim

    sim = MembraneArraySim(geometry, fabric, objects=[], n_envs=1, device="cpu")
    mesh = getattr(sim, "mesh", None)
    if mesh is None:
        from membrane_sim.mesh import MembraneMesh

        mesh = MembraneMesh.build(geometry, 2)
    rest_xy = np.asarray(mesh.rest_positions)[:, :2]
    sim.reset(tip_positions=targets[None])
    dt = float(sim.physics_dt)
    control = 0.05
    chunk = dt * max(1, int(round(control / dt)))
    inside = _in_tip_hull(geometry, rest_xy, pad=1e-6)
    nodes, motion = settle(lambda d: sim.step(targets[None], d),
                           lambda: np.asarray(sim.state().nodes)[0].copy(), settle_time, chunk,
                           inside)
    return nodes[inside], motion


def _in_tip_hull(geometry, xy, *, pad=0.0):
    """Bool mask: points ``(n, 2)`` m inside the tips' convex hull (grown by ``pad`` m)."""
    from scipy.spatial import Delaunay

    hull = Delaunay(geometry.lattice_xy)
    if pad == 0.0:
        return hull.find_simplex(xy) >= 0
    # Grow by testing the point pulled toward the lattice centre by pad.
    centre = geometry.lattice_xy.mean(axis=0)
    d = centre - xy
    n = np.linalg.norm(d, axis=1, keepdims=True)
    pulled = xy + pad * d / np.maximum(n, 1e-12)
    return hull.find_simplex(pulled) >= 0


def grid_points(geometry, spacing, inset=0.002):
    """(gx, gy, mask): a regular grid over the tips' bounding box, ``mask`` true inside
    the tip hull shrunk by ``inset`` m."""
    lo, hi = geometry.lattice_xy.min(axis=0), geometry.lattice_xy.max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1e-12, spacing),
                         np.arange(lo[1], hi[1] + 1e-12, spacing))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    centre = geometry.lattice_xy.mean(axis=0)
    d = pts - centre
    n = np.linalg.norm(d, axis=1, keepdims=True)
    pushed = pts + inset * d / np.maximum(n, 1e-12)  # inside only if inset mm further is
    mask = _in_tip_hull(geometry, pushed)
    return gx, gy, mask.reshape(gx.shape)


def height_on_grid(nodes, gx, gy):
    """Linear interpolation of node heights ``nodes (n, 3)`` at the grid (NaN outside)."""
    from scipy.interpolate import LinearNDInterpolator

    f = LinearNDInterpolator(nodes[:, :2], nodes[:, 2])
    return f(gx, gy)


def compare(h_a, h_b, mask):
    ok = mask & np.isfinite(h_a) & np.isfinite(h_b)
    diff = np.where(ok, h_a - h_b, np.nan)
    vals = diff[ok]
    return diff, float(np.abs(vals).max()), float(np.sqrt(np.mean(vals ** 2))), int(ok.sum())


def plot(path, gx, gy, z0, h_mj, h_ours, diff, geometry, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    extent = (gx.min() * 1e3, gx.max() * 1e3, gy.min() * 1e3, gy.max() * 1e3)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6), constrained_layout=True)
    hmin = np.nanmin([np.nanmin(h_mj), np.nanmin(h_ours)])
    hmax = np.nanmax([np.nanmax(h_mj), np.nanmax(h_ours)])
    vmin, vmax = (hmin - z0) * 1e3, (hmax - z0) * 1e3
    for ax, h, name in ((axes[0], h_mj, "MuJoCo flex"), (axes[1], h_ours, "ours")):
        im = ax.imshow((h - z0) * 1e3, origin="lower", extent=extent, vmin=vmin, vmax=vmax,
                       cmap="viridis")
        ax.set_title(f"{name}: height (mm above neutral)")
        fig.colorbar(im, ax=ax, shrink=0.85)
    lim = np.nanmax(np.abs(diff)) * 1e3 or 1.0
    im = axes[2].imshow(diff * 1e3, origin="lower", extent=extent, vmin=-lim, vmax=lim,
                        cmap="RdBu_r")
    axes[2].set_title("ours - MuJoCo (mm)")
    fig.colorbar(im, ax=axes[2], shrink=0.85)
    for ax in axes:
        ax.plot(geometry.lattice_xy[:, 0] * 1e3, geometry.lattice_xy[:, 1] * 1e3, "k.", ms=3)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settle", type=float, default=5.0,
                    help="simulated settling time for each model (s)")
    ap.add_argument("--grid", type=float, default=0.002, help="comparison grid spacing (m)")
    ap.add_argument("--out", type=Path, default=Path("out"), help="folder for the PNG (path)")
    ap.add_argument("--skip-iso", action="store_true",
                    help="skip the like-for-like run of ours with MuJoCo's isotropic material")
    args = ap.parse_args()
    if args.settle <= 0 or args.grid <= 0:
        ap.error("--settle (s) and --grid (m) must be > 0")
    print(_common.pin_to_one_core() + "; thread pools set to 1")

    geometry = ArrayGeometry.default()
    targets = tip_command(geometry)
    dz = (targets[:, 2] - geometry.z_neutral) * 1e3
    spans = geometry.spans(targets)
    reachable = geometry.kinematics.in_workspace(geometry.to_delta_frame(targets))
    print(f"tip command: tilt + bowl, dz from {dz.min():.1f} to {dz.max():.1f} mm; "
          f"max span {spans.max() * 1e3:.1f} mm (limit {geometry.config.span_limit * 1e3:.2f}); "
          f"all tips reachable: {bool(np.all(reachable))}")
    if spans.max() > geometry.config.span_limit or not np.all(reachable):
        raise SystemExit("the test field leaves the connected workspace; fix tip_command")

    gx, gy, mask = grid_points(geometry, args.grid)
    z0 = geometry.z_neutral

    nodes_mj, motion_mj, scene = mujoco_surface(geometry, targets, args.settle)
    h_mj = height_on_grid(nodes_mj, gx, gy)
    print(f"MuJoCo flex: settled {args.settle:g} s, last-10 % motion {motion_mj * 1e3:.3f} mm; "
          f"material {scene.material}")

    result = {"max_height_diff_mm": None, "rms_height_diff_mm": None,
              "max_height_diff_iso_mm": None, "rms_height_diff_iso_mm": None}
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        from membrane_sim.fabric import load_fabric

        nodes_ours, motion_ours = ours_surface(geometry, targets, args.settle, load_fabric())
    except Exception as exc:
        print(f"ours: could not run ({type(exc).__name__}: {exc})")
        traceback.print_exc(limit=3)
        print(f"MuJoCo alone: surface height on the grid from "
              f"{(np.nanmin(h_mj) - z0) * 1e3:.2f} to {(np.nanmax(h_mj) - z0) * 1e3:.2f} mm")
        _common.print_result(result)
        return
    h_ours = height_on_grid(nodes_ours, gx, gy)
    diff, dmax, drms, n_pts = compare(h_ours, h_mj, mask)
    print(f"ours (default fabric): last-10 % motion {motion_ours * 1e3:.3f} mm")
    print(f"ours (default fabric) - MuJoCo flex on {n_pts} grid points ({args.grid * 1e3:g} mm): "
          f"max |dz| {dmax * 1e3:.2f} mm, rms {drms * 1e3:.2f} mm, mean "
          f"{np.nanmean(diff) * 1e3:+.2f} mm")
    result["max_height_diff_mm"] = dmax * 1e3
    result["rms_height_diff_mm"] = drms * 1e3
    png = args.out / "surface_diff.png"
    plot(png, gx, gy, z0, np.where(mask, h_mj, np.nan), np.where(mask, h_ours, np.nan), diff,
         geometry, f"settled surfaces, tilt + bowl command, {args.settle:g} s; ours = default "
         f"fabric; max |diff| {dmax * 1e3:.2f} mm, rms {drms * 1e3:.2f} mm")
    print(f"wrote {png}")

    if not args.skip_iso:
        try:
            iso = scene.material.to_fabric()
            nodes_iso, motion_iso = ours_surface(geometry, targets, args.settle, iso)
            h_iso = height_on_grid(nodes_iso, gx, gy)
            diff_i, imax, irms, n_i = compare(h_iso, h_mj, mask)
            print(f"ours (MuJoCo's isotropic material, last-10 % motion "
                  f"{motion_iso * 1e3:.3f} mm) - MuJoCo flex on {n_i} points: max |dz| "
                  f"{imax * 1e3:.2f} mm, rms {irms * 1e3:.2f} mm")
            result["max_height_diff_iso_mm"] = imax * 1e3
            result["rms_height_diff_iso_mm"] = irms * 1e3
            png = args.out / "surface_diff_isotropic.png"
            plot(png, gx, gy, z0, np.where(mask, h_mj, np.nan), np.where(mask, h_iso, np.nan),
                 diff_i, geometry, f"same, ours with MuJoCo's isotropic linear material; max "
                 f"|diff| {imax * 1e3:.2f} mm, rms {irms * 1e3:.2f} mm")
            print(f"wrote {png}")
        except Exception as exc:
            print(f"ours (isotropic): could not run ({type(exc).__name__}: {exc})")
    _common.print_result(result)


if __name__ == "__main__":
    main()
