"""Cell-primitive transfer success (paper Table II): a 15 mm cube from C_0 into its target.

For at least 10 interior start cells (both orientations, seeded choice) every primitive is
run at every heading available there: P0 across each of the 3 edges, P1 over each of the
3 vertices, P2 about each vertex in both mirror variants (6), i.e. 12 transfers per cell.
Each trial places the cube at C_0's centroid, commands the primitive's single target pose
and holds it until the cube's centre is in the target cell (success) or the timeout. The
baseline, measured in the same run, holds the neutral pose instead (one env per start
cell: how often the cube drifts into a given neighbour on its own). ``--literal`` runs
paper Table II as printed (the span projection then scales it, rho = 0.77 / 0.94 / 0.60)
instead of the default nearest span-admissible poses. ``--sizes`` repeats the sweep for
other cube edges (the paper: reliable up to about 40 mm). All trials of a size run as
environments of one batched simulator. Last line: RESULT {"success_P0", "success_P1", "success_P2",
"trials", ...} (fractions; trials = transfers of all three primitives at 15 mm).

Two primitive tables run in the same sweep (``--tables``): "sim", the table the simulator
uses (P2 retuned for it by ``waves tune-primitive``, on other start cells than these; P0
and P1 are Table II's), and "paper", Table II as printed (only its P2 differs, so only P2
runs again). The headline figures are the first table's; the paper's P2 is reported
beside them under "paper".

``--friction`` overrides the simulator's (assumed) Coulomb coefficient for a sensitivity
run; P2 depends on it (see ``control.primitives``). The P2 failures are also broken down
by where the cube ended (still in C_0, in the intermediate cell between C_0 and C_3, or
elsewhere).

    python benchmarks/bench_cell_primitives.py [--cells 10] [--timeout 2.5] [--sizes 0.015]
        [--friction MU] [--literal] [--tables sim paper]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from control.field_cli import build_scene, make_object
from control.kinematics import ArrayGeometry
from control.primitives import CellPrimitives, hold_until


def run_size(geometry, prims, cells, size, *, timeout, poll, device, friction=None,
             divisor=2, keys=("P0", "P1", "P2")):
    """Success per primitive (of ``keys``) for a cube of edge ``size`` (m); the baseline
    holds the neutral pose with one env per start cell and counts a transfer when that
    cube visits the trial's target cell."""
    trials = [(key, int(c), slot, variant, target) for c in cells
              for key, slot, variant, target in prims.moves(int(c)) if key in keys]
    n, n_base = len(trials), len(cells)
    disp = np.concatenate([
        np.stack([prims.get(k, c, s, v).displacement(geometry) for k, c, s, v, _ in trials]),
        np.zeros((n_base, geometry.n_tips, 3))])
    targets = np.array([t for *_, t in trials])
    sources = np.concatenate([[c for _, c, _, _, _ in trials], cells])
    starts = geometry.cell_centroids[sources][:, None, :]
    visited = [set() for _ in range(n_base)]

    def done(objects):
        cell = geometry.cell_at(objects.position[:, 0, :2])
        alive = ~objects.lost[:, 0]
        for b in range(n_base):
            if alive[n + b]:
                visited[b].add(int(cell[n + b]))
        return np.concatenate([(cell[:n] == targets) & alive[:n], np.ones(n_base, bool)])

    cube = make_object("cube", size)
    config = None
    if friction is not None:
        from membrane_sim.sim import SimConfig

        config = SimConfig(friction=friction)
    sim = build_scene(geometry, [cube], starts, n_envs=n + n_base, device=device,
                      config=config, divisor=divisor)
    ok, elapsed = hold_until(sim, sim.neutral_targets() + disp, done, timeout=timeout,
                             poll=poll)
    final = geometry.cell_at(sim.read_objects().position[:n, 0, :2])
    lost = sim.read_objects().lost[:n, 0]
    ok = ok[:n]
    base_index = {int(c): b for b, c in enumerate(cells)}
    base = np.array([t in visited[base_index[c]] for _, c, _, _, t in trials])
    names = np.array([k for k, *_ in trials])
    out = {key: (float(ok[names == key].mean()), float(base[names == key].mean()),
                 int(np.sum(names == key))) for key in keys}
    # Where the failed P2 transfers ended (held pose, cells of the neutral lattice): still
    # in C_0, in the intermediate cell (Delta_0, Delta_3, Delta_5) between C_0 and C_3,
    # or elsewhere (past the corridor edge Delta_3-Delta_5, or lost).
    cell_of = {frozenset(int(t) for t in tips): c for c, tips in enumerate(geometry.cells)}
    where = {"source": 0, "intermediate": 0, "elsewhere": 0}
    for i, (key, c, slot, variant, _target) in enumerate(trials):
        if key != "P2" or ok[i]:
            continue
        tip = dict(zip(prims.specs["P2"].labels, prims.get(key, c, slot, variant).tips,
                       strict=True))
        via = cell_of[frozenset(int(tip[k]) for k in ("Delta_0", "Delta_3", "Delta_5"))]
        kind = ("source" if final[i] == c and not lost[i] else
                "intermediate" if final[i] == via and not lost[i] else "elsewhere")
        where[kind] += 1
    return out, where


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", type=int, default=10, help="start cells (count, >= 10)")
    p.add_argument("--timeout", type=float, default=2.5, help="hold time per transfer (s)")
    p.add_argument("--poll", type=float, default=0.1, help="tracker check interval (s)")
    p.add_argument("--sizes", type=float, nargs="+", default=[0.015],
                   help="cube edges to test (m); the first is the RESULT's")
    p.add_argument("--seed", type=int, default=0, help="seed of the cell choice (integer)")
    p.add_argument("--device", default="cpu", help="Warp device (cpu or cuda)")
    p.add_argument("--friction", type=float, default=None,
                   help="Coulomb coefficient object-membrane (dimensionless) for a "
                        "sensitivity run; default: the simulator's SimConfig value (0.4, assumed)")
    p.add_argument("--divisor", type=int, default=2,
                   help="membrane mesh: nodes per lattice pitch d (integer; 2 = d/2 = 21.65 mm, "
                        "the production mesh)")
    p.add_argument("--tables", nargs="+", choices=("sim", "paper"), default=["sim", "paper"],
                   help="primitive tables to run; the first gives the RESULT's headline "
                        "figures, later ones run only the primitives that differ from it "
                        "(default: sim, then paper)")
    p.add_argument("--literal", action="store_true",
                   help="use Table II as printed (projected by rho) instead of the nearest "
                        "span-admissible poses")
    args = p.parse_args(argv)

    geometry = ArrayGeometry.default()
    tables = list(dict.fromkeys(args.tables))
    prims = {t: CellPrimitives(geometry, table=t, admissible=not args.literal) for t in tables}
    pool = prims[tables[0]].interior_cells()
    rng = np.random.default_rng(args.seed)
    n_cells = min(max(args.cells, 1), len(pool))
    cells = np.sort(rng.choice(pool, size=n_cells, replace=False))
    print(f"{n_cells} start cells {cells.tolist()} of {len(pool)} interior; "
          f"12 transfers each; timeout {args.timeout:g} s")
    all_keys = ("P0", "P1", "P2")
    results, failed_where = {}, {}
    for table in tables:
        # Later tables run only the primitives whose offsets differ from the first's.
        keys = [k for k in all_keys if table == tables[0] or not np.array_equal(
            prims[table].table_specs[k].offsets, prims[tables[0]].table_specs[k].offsets)]
        if not keys:
            continue
        for size in args.sizes:
            t0 = time.perf_counter()
            res, where = run_size(geometry, prims[table], cells, size, timeout=args.timeout,
                                  poll=args.poll, device=args.device, friction=args.friction,
                                  divisor=args.divisor, keys=keys)
            results[table, size] = res
            failed_where[table, size] = where
            print(f"{table} table, cube {size * 1e3:.0f} mm "
                  f"({time.perf_counter() - t0:.1f} s wall):")
            for key, (rate, base, count) in res.items():
                print(f"  {key}: success {rate:.2f} over {count} trials; neutral-pose "
                      f"baseline {base:.2f}; gain {rate - base:+.2f}")
            if "P2" in res:
                print(f"  P2 failures ended in: {where}")
    first = results[tables[0], args.sizes[0]]
    result = {f"success_{k}": round(first[k][0], 3) for k in all_keys}
    result["trials"] = int(sum(first[k][2] for k in all_keys))
    result["trials_per_primitive"] = {k: first[k][2] for k in all_keys}
    result["baseline_neutral"] = {k: round(first[k][1], 3) for k in all_keys}
    result["P2_failures_end_in"] = failed_where[tables[0], args.sizes[0]]
    result["table"] = tables[0]
    for table in tables[1:]:
        if (table, args.sizes[0]) in results:
            other = results[table, args.sizes[0]]
            result[table] = {f"success_{k}": round(v[0], 3) for k, v in other.items()}
            result[table]["P2_failures_end_in"] = failed_where[table, args.sizes[0]]
    result["mesh_divisor"] = args.divisor
    if args.friction is not None:
        result["friction"] = args.friction
    result["cube_mm"] = round(args.sizes[0] * 1e3, 1)
    result["poses"] = "literal" if args.literal else "admissible"
    result["start_cells"] = int(n_cells)
    if len(args.sizes) > 1:
        result["by_size_mm"] = {
            table: {f"{s * 1e3:.0f}": {k: round(v[0], 3) for k, v in results[table, s].items()}
                    for s in args.sizes if (table, s) in results}
            for table in tables}
    print("RESULT " + json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
