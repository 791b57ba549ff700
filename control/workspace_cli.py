"""``waves workspace``: the connected-workspace figures of paper section 4.2."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "compute", "write_figures"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="array description TOML (default: the packaged assets/array.toml)")
    p.add_argument("--resolution", type=float, default=1e-3,
                   help="voxel edge of the workspace grid (m, default 0.001 = 1 mm)")
    p.add_argument("--stroke", type=float, default=None,
                   help="actuator stroke used for the workspace (m, default [delta].stroke "
                        "= 0.100; 0.096 reproduces the paper's figures, see README)")
    p.add_argument("--model", choices=("stroke", "prism"), default="stroke",
                   help="workspace model: 'stroke' = carriages limited to [0, stroke] "
                        "(literal mechanism), 'prism' = disc intersection extruded over the "
                        "stroke (the paper's wording)")
    p.add_argument("--eps-max", type=float, default=None,
                   help="strain limit eps_max (fraction, default [membrane].strain_limit = 0.7)")
    p.add_argument("--samples", type=float, default=1e6,
                   help="Monte Carlo configurations of a delta and its 6 neighbours "
                        "(count, default 1e6; the paper used 4e7)")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (integer)")
    p.add_argument("--slice-z", type=float, default=None,
                   help="tip height of the strain slice figure (m, delta frame; default: "
                        "the neutral tip height)")
    p.add_argument("--out", type=Path, default=Path("out/workspace"),
                   help="folder for the PNG figures (default out/workspace)")
    p.add_argument("--no-figures", action="store_true", help="skip writing the PNG figures")
    p.add_argument("--json", action="store_true",
                   help="print the figures as one JSON object (SI units, fractions) instead "
                        "of the table")


def compute(args: argparse.Namespace) -> dict:
    from control.kinematics import load_array_config
    from control.workspace import monte_carlo, span_statistics, voxelise

    cfg = load_array_config(args.config)
    eps_max = cfg.strain_limit if args.eps_max is None else float(args.eps_max)
    if not eps_max > 0:
        raise SystemExit(f"--eps-max must be a positive fraction, got {eps_max}")
    samples = int(args.samples)
    if samples <= 0:
        raise SystemExit(f"--samples must be a positive count, got {args.samples}")
    ws = voxelise(cfg, resolution=args.resolution, stroke=args.stroke, model=args.model)
    stats = span_statistics(ws, cfg.pitch, eps_max=eps_max)
    mc = monte_carlo(cfg, samples=samples, eps_max=eps_max, seed=args.seed, stroke=args.stroke,
                     model=args.model, pair_fraction=stats.admissible_fraction)
    return {"config": cfg, "workspace": ws, "stats": stats, "mc": mc, "eps_max": eps_max}


def figures_json(result: dict) -> dict:
    stats, mc = result["stats"], result["mc"]
    return {
        "voxels": stats.n_voxels,
        "pose_pairs": stats.pose_pairs,
        "admissible_fraction": stats.admissible_fraction,
        "eps_max": result["eps_max"],
        "max_height_diff_m": stats.max_height_diff_exact_m,
        "max_height_diff_grid_m": stats.max_height_diff_m,
        "max_height_diff_lateral_m": stats.max_height_diff_lateral_m,
        "max_gradient_rad": stats.max_gradient_rad,
        "mc_admissible_fraction": mc.admissible_fraction,
        "mc_independent_prediction": mc.independent_prediction,
        "mc_standard_error": mc.standard_error,
        "mc_samples": mc.samples,
        "stroke_m": result["workspace"].stroke,
        "resolution_m": result["workspace"].resolution,
        "model": result["workspace"].model,
    }


def print_table(result: dict, out=sys.stdout) -> None:
    from control.workspace import PAPER_FIGURES as P

    s, mc, ws = result["stats"], result["mc"], result["workspace"]
    eps = result["eps_max"]
    rows = [
        ("voxels N", f"{s.n_voxels:,}", "~7.0e5"),
        ("pose pairs N^2", f"{s.pose_pairs:.3g}", f"{P['pose_pairs']:.2g}"),
        (f"admissible fraction at eps_max={eps:g}", f"{100 * s.admissible_fraction:.1f} %",
         f"{100 * P['admissible_fraction']:.1f} %"),
        ("max height differential (closed form)", f"{1e3 * s.max_height_diff_exact_m:.1f} mm",
         f"{1e3 * P['max_height_diff_m']:.1f} mm"),
        ("  on the voxel grid", f"{1e3 * s.max_height_diff_m:.1f} mm", ""),
        ("  with lateral travel allowed", f"{1e3 * s.max_height_diff_lateral_m:.1f} mm", ""),
        ("max gradient", f"{s.max_gradient_rad:.2f} rad", f"{P['max_gradient_rad']:.2f} rad"),
        (f"Monte Carlo admissible ({mc.samples:.2g} samples)",
         f"{100 * mc.admissible_fraction:.3f} +/- {100 * mc.standard_error:.3f} %",
         f"{100 * P['mc_admissible_fraction']:.2f} %"),
        ("independent-spans prediction p^12", f"{100 * mc.independent_prediction:.3f} %",
         f"{100 * P['mc_independent_prediction']:.2f} %"),
    ]
    print(f"connected workspace: model={ws.model}, stroke={1e3 * ws.stroke:.1f} mm, "
          f"resolution={1e3 * ws.resolution:g} mm", file=out)
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'figure':<{w0}}  {'this project':>{w1}}  paper", file=out)
    for name, ours, paper in rows:
        print(f"{name:<{w0}}  {ours:>{w1}}  {paper}", file=out)
    print(f"(autocorrelation + statistics {s.seconds:.2f} s, Monte Carlo {mc.seconds:.2f} s)",
          file=out)


def write_figures(result: dict, out_dir: Path, slice_z: float | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from control.workspace import neighbour_strain_slice

    out_dir.mkdir(parents=True, exist_ok=True)
    s, cfg, ws = result["stats"], result["config"], result["workspace"]
    eps = result["eps_max"]
    paths = []

    fig, ax = plt.subplots(figsize=(6, 3.5))
    centres = 0.5 * (s.band_edges[:-1] + s.band_edges[1:])
    keep = s.band_fraction > 0
    ax.bar(100 * centres[keep], 100 * s.band_fraction[keep], width=9, color="tab:blue",
           edgecolor="k")
    ax.axvline(100 * eps, color="tab:red", ls="--", label=f"eps_max = {100 * eps:g} %")
    ax.set_xlabel("strain band (%)")
    ax.set_ylabel("pose pairs (%)")
    ax.set_title(f"strain over {s.pose_pairs:.2g} pose pairs (10 % bands)")
    ax.legend()
    fig.tight_layout()
    paths.append(out_dir / "strain_histogram.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(100 * s.curve_eps, 100 * s.curve_fraction, color="tab:blue")
    ax.axvline(100 * eps, color="tab:red", ls="--")
    ax.plot([100 * eps], [100 * s.admissible_fraction], "o", color="tab:red",
            label=f"{100 * s.admissible_fraction:.1f} % at {100 * eps:g} %")
    ax.set_xlabel("eps_max (%)")
    ax.set_ylabel("admissible pose pairs (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out_dir / "admissible_fraction.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    x, y, strain = neighbour_strain_slice(cfg, z=slice_z, stroke=ws.stroke, model=ws.model)
    z = ws.neutral[2] if slice_z is None else slice_z
    fig, ax = plt.subplots(figsize=(5, 4.5))
    im = ax.pcolormesh(1e3 * x, 1e3 * y, 100 * strain.T, shading="auto", cmap="viridis")
    ax.contour(1e3 * x, 1e3 * y, strain.T, levels=[eps], colors="r", linewidths=1)
    nb = 1e3 * cfg.pitch * np.stack([np.cos(np.arange(6) * np.pi / 3),
                                     np.sin(np.arange(6) * np.pi / 3)], axis=-1)
    ax.plot(nb[:, 0], nb[:, 1], "k^", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"max neighbour strain, slice z = {1e3 * z:.0f} mm")
    fig.colorbar(im, ax=ax, label="strain (%)")
    fig.tight_layout()
    paths.append(out_dir / "strain_workspace_slice.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def run(args: argparse.Namespace) -> int:
    from control.config import ConfigError

    try:
        result = compute(args)
    except (ConfigError, ValueError) as exc:
        print(f"waves workspace: {exc}", file=sys.stderr)
        return 2
    paths = [] if args.no_figures else write_figures(result, args.out, args.slice_z)
    if args.json:
        print(json.dumps(figures_json(result)))
    else:
        print_table(result)
        for p in paths:
            print(f"wrote {p}")
    return 0
