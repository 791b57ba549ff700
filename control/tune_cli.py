"""``waves tune-primitive``: retune a cell primitive's offset table in the simulator.

The paper tuned each cell primitive once on the hardware ("a set of commanded offsets for
the deltas around the source cell, tuned once and applied by symmetry to every cell and
heading", section 'Cell and Ring Local Primitives'). This command repeats that step for
another platform, the Warp simulator: a compass (pattern) search over the table's offsets,
started from the paper's values, scoring each candidate by the transfers it achieves.

* Trials: a cube at the centroid of each of ``--cells`` interior source cells (seeded
  choice, by default other cells than the benchmark's), every heading of the primitive
  there (P0/P1: 3, P2: 6), the pose held until the cube is in the target cell or the
  timeout, as ``benchmarks/bench_cell_primitives.py`` does. Every candidate of a round runs
  as environments of one batched simulator.
* Score: success rate, averaged over cube sizes (``--size``, default 15 and 25 mm) and
  friction coefficients (``--friction``, default 0.3 and 0.5 either side of the
  simulator's assumed 0.4, so the table does not hinge on an uncalibrated coefficient),
  minus ``0.1 x`` the mean distance by which failed trials missed the target cell's
  centroid (capped at 2 d, as a fraction of 2 d: this ranks candidates that all fail),
  minus ``--time-weight`` (0.05) x the mean time to the transfer as a fraction of the
  timeout (of tables that all succeed, the quicker, i.e. steeper and less marginal, one
  wins), minus ``--change-weight`` (1e-5 per mm^2) x the squared change from Table II
  (which keeps the table near the paper's: a 20 mm change costs as much as transfers
  0.2 s slower).
* Search: each round tries every free coordinate +- ``step``, keeps the best candidate
  if it beats the current table, otherwise halves the step; it stops below
  ``--min-step``. Candidates go through the same span-admissible mapping as the
  production tables (``CellPrimitives(admissible=True)``).

The result is written as a table that ``extends`` the paper's and overrides only the
tuned primitive (merged into an existing output file), with the search's provenance in
comments. ``assets/primitives_sim.toml`` was written by this command.

    waves tune-primitive --primitive P2 --max-rounds 8 --out assets/primitives_sim.toml

The simulator is imported only inside ``evaluate_tables`` and ``run``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path

import numpy as np

from control.config import load_toml
from control.kinematics import ArrayGeometry
from control.primitives import (
    CellPrimitives,
    CellPrimitiveSpec,
    PrimitiveRow,
    hold_times,
    load_cell_primitives,
    primitive_table_path,
)

__all__ = ["SearchResult", "add_arguments", "evaluate_tables", "pattern_search", "run",
           "table_toml"]

AXES = "acz"


# --- the search (pure) ---------------------------------------------------------------
@dataclass
class SearchResult:
    """x: best point; score: its score; evaluations: points scored; history: one line per
    round (step, best score, what changed)."""

    x: np.ndarray
    score: float
    evaluations: int
    history: list[str] = field(default_factory=list)


def pattern_search(score: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, *,
                   step: float, min_step: float, free: np.ndarray | None = None,
                   bound: float | None = None, max_rounds: int = 50,
                   tol: float = 1e-9, names: list[str] | None = None,
                   log: Callable[[str], None] | None = None) -> SearchResult:
    """Maximise ``score`` by compass search from ``x0``.

    score: maps candidates ``(m, n)`` to scores ``(m,)`` (one call per round, so a
    batched evaluator runs a whole round at once). free ``(n,)`` bool: coordinates the
    search may change (default all). bound: ``|x_i| <= bound`` for every free
    coordinate. A round tries ``x +- step e_i`` for each free i; the best candidate
    replaces ``x`` if it beats it by more than ``tol``, otherwise the step halves. Stops
    when the step falls below ``min_step`` or after ``max_rounds`` rounds. names: a label
    per coordinate for the history (default its index).
    """
    x = np.asarray(x0, dtype=float).ravel().copy()
    free = np.ones(x.shape, bool) if free is None else np.asarray(free, bool).ravel()
    if free.shape != x.shape:
        raise ValueError(f"free must have {x.size} entries, got {free.size}")
    if not (np.isfinite(step) and np.isfinite(min_step) and step > 0 and 0 < min_step <= step):
        raise ValueError(f"need 0 < min_step <= step, got step={step}, min_step={min_step}")
    if not np.any(free):
        raise ValueError("no free coordinate to search")
    log = log or (lambda _line: None)
    names = [str(i) for i in range(x.size)] if names is None else list(names)
    if len(names) != x.size:
        raise ValueError(f"names must have {x.size} entries, got {len(names)}")
    best = float(np.asarray(score(x[None]))[0])
    evaluations, history = 1, []
    for round_ in range(max_rounds):
        if step < min_step:
            break
        cands, moves = [], []
        for i in np.flatnonzero(free):
            for sign in (1.0, -1.0):
                c = x.copy()
                c[i] += sign * step
                if bound is not None and abs(c[i]) > bound + 1e-12:
                    continue
                cands.append(c)
                moves.append((int(i), sign * step))
        if not cands:
            step *= 0.5
            continue
        scores = np.asarray(score(np.stack(cands)), dtype=float)
        evaluations += len(cands)
        k = int(np.argmax(scores))
        if scores[k] > best + tol:
            x, best = cands[k], float(scores[k])
            line = (f"round {round_ + 1}: step {step:g}, {names[moves[k][0]]} "
                    f"{moves[k][1]:+g} -> score {best:.4f}")
        else:
            line = f"round {round_ + 1}: step {step:g}, no improvement (best {best:.4f}); halve"
            step *= 0.5
        history.append(line)
        log(line)
    return SearchResult(x=x, score=best, evaluations=evaluations, history=history)


# --- scoring transfers in the simulator ----------------------------------------------
def _with_offsets(specs: dict[str, CellPrimitiveSpec], key: str, offsets: np.ndarray
                  ) -> dict[str, CellPrimitiveSpec]:
    spec = specs[key]
    rows = tuple(PrimitiveRow(r.label, r.position, np.asarray(o, dtype=float))
                 for r, o in zip(spec.rows, offsets, strict=True))
    out = dict(specs)
    out[key] = CellPrimitiveSpec(spec.key, spec.name, spec.target, rows)
    return out


def evaluate_tables(geometry: ArrayGeometry, specs: dict[str, CellPrimitiveSpec], key: str,
                    tables: np.ndarray, cells, *, size: float = 0.015, timeout: float = 2.5,
                    poll: float = 0.1, friction: float | None = None, divisor: int = 2,
                    device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run primitive ``key`` with each offset table ``tables (m, k, 3)`` m (primitive
    frame, rows as ``specs[key]``) from every cell of ``cells``, at every heading, with a
    cube of edge ``size`` m; all in one batched simulator.

    Returns ``(success, miss, slowness)``, each ``(m,)``: the fraction of trials whose
    cube reached the target cell; the mean over trials of the failed cubes' final
    distance from the target cell's centroid (0 for successes; capped at 2 d, in units of
    2 d); the mean time until the tracker (polled every ``poll`` s) saw the cube in the
    target cell, as a fraction of ``timeout`` (1 for failures).
    """
    from control.field_cli import build_scene, make_object

    tables = np.asarray(tables, dtype=float)
    disp, targets, starts, owner = [], [], [], []
    for m, table in enumerate(tables):
        prims = CellPrimitives(geometry, _with_offsets(specs, key, table))
        for c in cells:
            for k, slot, variant, target in prims.moves(int(c)):
                if k != key:
                    continue
                disp.append(prims.get(k, int(c), slot, variant).displacement(geometry))
                targets.append(target)
                starts.append(geometry.cell_centroids[int(c)])
                owner.append(m)
    if not disp:
        raise ValueError(f"{key} has no transfer from cells {list(cells)}")
    disp, targets, owner = np.stack(disp), np.array(targets), np.array(owner)
    config = None
    if friction is not None:
        from membrane_sim.sim import SimConfig

        config = SimConfig(friction=friction)
    sim = build_scene(geometry, [make_object("cube", size)], np.array(starts)[:, None, :],
                      n_envs=len(disp), device=device, divisor=divisor, config=config)

    def done(objects):
        return (geometry.cell_at(objects.position[:, 0, :2]) == targets) & ~objects.lost[:, 0]

    reached, _ = hold_times(sim, sim.neutral_targets() + disp, done, timeout=timeout,
                            poll=poll)
    ok = np.isfinite(reached)
    slowness = np.where(ok, reached / timeout, 1.0)
    final = sim.read_objects().position[:, 0, :2]
    reach = 2.0 * geometry.pitch
    miss = np.minimum(np.linalg.norm(final - geometry.cell_centroids[targets], axis=-1), reach)
    miss = np.where(ok, 0.0, miss / reach)
    n = len(tables)
    success = np.array([ok[owner == m].mean() for m in range(n)])
    return (success, np.array([miss[owner == m].mean() for m in range(n)]),
            np.array([slowness[owner == m].mean() for m in range(n)]))


# --- writing the table -----------------------------------------------------------------
def _fmt(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") if v != 0 else "0.0"


def table_toml(specs: dict[str, CellPrimitiveSpec], keys, *, extends: str,
               header: list[str]) -> str:
    """TOML text of the primitives ``keys`` of ``specs``, extending the file ``extends``."""
    out = ["# " + line if line else "#" for line in header]
    out += ["", f'extends = "{extends}"', ""]
    for key in keys:
        spec = specs[key]
        out += [f"[{key}]", f'name = "{spec.name}"', f'target = "{spec.target}"', ""]
        for row in spec.rows:
            mm = ", ".join(f"{1e3 * v:+.1f}" for v in row.offset)
            out += [f"[[{key}.delta]]", f'label = "{row.label}"',
                    f"position = [{', '.join(f'{v:.10f}' for v in row.position)}]",
                    f"offset = [{', '.join(_fmt(v) for v in row.offset)}]   # ({mm}) mm", ""]
    return "\n".join(out)


# --- CLI -------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--primitive", choices=("P0", "P1", "P2"), default="P2",
                   help="which cell primitive to retune (default P2)")
    p.add_argument("--start", choices=("paper", "sim"), default="paper",
                   help="table to start from: the paper's Table II or the current sim table")
    p.add_argument("--axes", default="z",
                   help="offset components the search may change, any of 'a', 'c', 'z' "
                        "(primitive frame; default z: the heights)")
    p.add_argument("--rows", nargs="+", default=None, metavar="LABEL",
                   help="table rows the search may change (default all), e.g. Delta_3")
    p.add_argument("--step", type=float, default=0.01, help="initial search step (m)")
    p.add_argument("--min-step", type=float, default=0.005,
                   help="stop once the step falls below this (m)")
    p.add_argument("--max-offset", type=float, default=0.04,
                   help="bound on every tuned offset component (m)")
    p.add_argument("--max-rounds", type=int, default=20, help="search rounds at most (count)")
    p.add_argument("--time-weight", type=float, default=0.05,
                   help="score weight of the mean time to the transfer (per timeout)")
    p.add_argument("--change-weight", type=float, default=1e-5,
                   help="score weight of the squared change from Table II (per mm^2)")
    p.add_argument("--cells", type=int, default=2,
                   help="interior source cells per evaluation (count)")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the cell choice (integer; the benchmark uses 0, so the "
                        "default tunes on other cells)")
    p.add_argument("--size", type=float, nargs="+", default=[0.015, 0.025],
                   help="cube edges to tune across (m; the score averages them; default "
                        "0.015 0.025: the smallest object and the cell's inscribed circle)")
    p.add_argument("--timeout", type=float, default=2.5, help="hold time per transfer (s)")
    p.add_argument("--poll", type=float, default=0.1, help="tracker check interval (s)")
    p.add_argument("--friction", type=float, nargs="+", default=[0.3, 0.5],
                   help="Coulomb coefficients to tune across (dimensionless; the score "
                        "averages them; default 0.3 0.5, either side of the simulator's "
                        "assumed 0.4)")
    p.add_argument("--divisor", type=int, default=2,
                   help="membrane mesh: nodes per lattice pitch d (integer)")
    p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda")
    p.add_argument("--out", default="primitives_tuned.toml",
                   help="TOML file to write (merged if it exists); "
                        "assets/primitives_sim.toml is the shipped sim table")


def run(args: argparse.Namespace) -> int:
    geometry = ArrayGeometry.default()
    key = args.primitive
    paper = load_cell_primitives(table="paper")
    start = load_cell_primitives(table=args.start) if args.start != "paper" else paper
    spec = start[key]
    x0 = spec.offsets  # (k, 3) m
    axes = sorted(set(args.axes))
    if not axes or any(a not in AXES for a in axes):
        raise SystemExit(f"--axes must be letters of {AXES!r}, got {args.axes!r}")
    rows = list(spec.labels) if args.rows is None else list(args.rows)
    unknown = set(rows) - set(spec.labels)
    if unknown:
        raise SystemExit(f"--rows: {sorted(unknown)} not in {key}'s table {list(spec.labels)}")
    frictions = [float(f) for f in args.friction]
    if not frictions or any(not (np.isfinite(f) and f >= 0) for f in frictions):
        raise SystemExit(f"--friction values must be >= 0, got {args.friction}")

    sizes = [float(v) for v in args.size]
    if not sizes or any(not (np.isfinite(v) and v > 0) for v in sizes):
        raise SystemExit(f"--size values must be > 0 (m), got {args.size}")

    free = np.zeros(x0.shape, bool)
    for r, label in enumerate(spec.labels):
        if label in rows:
            free[r, [AXES.index(a) for a in axes]] = True
    pool = CellPrimitives(geometry, start).interior_cells()
    rng = np.random.default_rng(args.seed)
    cells = np.sort(rng.choice(pool, size=min(max(args.cells, 1), len(pool)), replace=False))
    print(f"tuning {key} ({spec.name}) from the {args.start} table on cells {cells.tolist()}, "
          f"cubes {[round(v * 1e3, 1) for v in args.size]} mm, friction {args.friction}; "
          f"free: rows {rows}, axes {''.join(axes)}")
    t0 = time.perf_counter()

    def evaluate(tables: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        runs = [evaluate_tables(geometry, start, key, tables, cells, size=size,
                                timeout=args.timeout, poll=args.poll, friction=f,
                                divisor=args.divisor, device=args.device)
                for f in frictions for size in sizes]
        return tuple(np.mean([r[i] for r in runs], axis=0) for i in range(3))

    measured: dict[bytes, tuple[float, float]] = {}  # table -> (success, slowness)

    def score(flat: np.ndarray) -> np.ndarray:
        tables = flat.reshape(-1, *x0.shape)
        success, miss, slowness = evaluate(tables)
        for row, s_, w in zip(flat, success, slowness, strict=True):
            measured[row.tobytes()] = (float(s_), float(w))
        change_mm2 = np.sum(((tables - paper[key].offsets) * 1e3) ** 2, axis=(1, 2))
        for t, s, w in zip(tables, success, slowness, strict=True):
            print(f"  {s:.2f} success, {w * args.timeout:.2f} s mean time  "
                  f"z mm {np.round(t[:, 2] * 1e3, 1).tolist()}")
        return (success - 0.1 * miss - args.time_weight * slowness
                - args.change_weight * change_mm2)

    result = pattern_search(score, x0.ravel(), step=args.step, min_step=args.min_step,
                            free=free.ravel(), bound=args.max_offset,
                            max_rounds=args.max_rounds, log=print,
                            names=[f"{label} {a}" for label in spec.labels for a in AXES])
    tuned = result.x.reshape(x0.shape)
    best = _with_offsets(start, key, np.round(tuned, 6))
    success, slowness = measured[result.x.tobytes()]
    wall = time.perf_counter() - t0
    changes = [f"{label} {AXES[j]} {1e3 * paper[key].offsets[r, j]:+.1f} -> "
               f"{1e3 * tuned[r, j]:+.1f} mm"
               for r, label in enumerate(spec.labels) for j in range(3)
               if abs(tuned[r, j] - paper[key].offsets[r, j]) > 1e-9]
    print(f"tuned {key}: success {success:.2f} (mean time "
          f"{slowness * args.timeout:.2f} s) on the tuning cells after "
          f"{result.evaluations} evaluations ({wall:.0f} s); changes from Table II: "
          f"{changes or 'none'}")

    out = Path(args.out)
    keys = [key]
    if out.exists():  # keep the other primitives this file already overrides
        raw, _ = load_toml(out)
        existing = load_cell_primitives(out)
        for k in raw:
            if k not in ("extends", key) and k in existing:
                best[k] = existing[k]
                keys.append(k)
    header = [
        "making-waves: cell primitives retuned for the Warp simulator (membrane_sim).",
        "Written by `waves tune-primitive` (control/tune_cli.py); do not edit by hand.",
        "It extends the paper's Table II (primitives.toml) and overrides only the",
        "primitives below; units and frames as there (offsets m, positions in d).",
        "",
        f"{key}: tuned {date.today().isoformat()} from the {args.start} table: compass search "
        f"over rows {rows}, axes {''.join(axes)},",
        f"  step {args.step:g} -> {args.min_step:g} m, weights time {args.time_weight:g} "
        f"change {args.change_weight:g}/mm^2, cells {cells.tolist()} "
        f"(seed {args.seed}), mesh d/{args.divisor}; score averaged over cubes "
        f"{[round(v * 1e3, 1) for v in sizes]} mm x friction {frictions}.",
        f"  Success on the tuning cells {success:.2f}, mean time to the transfer "
        f"{slowness * args.timeout:.2f} s; changes from Table II: "
        f"{'; '.join(changes) or 'none'}.",
    ]
    for line in result.history:
        header.append("  " + line)
    extends = os.path.relpath(primitive_table_path("paper"), out.resolve().parent)
    out.write_text(table_toml(best, keys, extends=extends, header=header) + "\n")
    print(f"wrote {out}")
    return 0
