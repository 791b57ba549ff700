"""Small helpers shared by the benchmarks: one-core setup, timing, tables, RESULT lines.

Import this module *before* numpy (or anything that imports it) and call
``limit_threads()`` first thing, so BLAS/OpenMP pools start with one thread::

    import _common                      # benchmarks/ is the script's directory
    _common.limit_threads()
    import numpy as np                  # now single-threaded

Nothing here imports numpy at module level for that reason.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def limit_threads(n: int = 1) -> None:
    """Set the usual thread-pool variables to ``n`` (before numpy/torch are imported)."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(n)
    if "torch" in sys.modules:  # already imported: set its pools directly
        import torch

        torch.set_num_threads(n)


def pin_to_one_core(core: int | None = None) -> str:
    """Pin this process to one CPU core (Linux ``sched_setaffinity``); returns a note.

    ``core`` defaults to the last core this process may run on. On systems without
    affinity control the note says so and nothing changes.
    """
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity on this OS)"
    allowed = sorted(os.sched_getaffinity(0))
    core = allowed[-1] if core is None else int(core)
    if core not in allowed:
        raise ValueError(f"core {core} not in this process's allowed cores {allowed}")
    os.sched_setaffinity(0, {core})
    return f"pinned to CPU core {core} (of {len(allowed)} allowed)"


def best_of(fn: Callable[[], object], repeat: int = 3) -> tuple[float, object]:
    """Run ``fn`` ``repeat`` times; return (fastest wall time in s, last result)."""
    best, out = math.inf, None
    for _ in range(max(1, int(repeat))):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


class Stopwatch:
    """Accumulate wall time over several ``with watch:`` blocks (s); ``laps`` keeps each
    block's time so a robust statistic (the median) can be quoted on a noisy machine."""

    def __init__(self) -> None:
        self.elapsed = 0.0
        self.laps: list[float] = []
        self._start = 0.0

    def __enter__(self) -> "Stopwatch":
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        lap = time.perf_counter() - self._start
        self.laps.append(lap)
        self.elapsed += lap

    @property
    def median(self) -> float:
        """Median block time (s); 0 before any block."""
        if not self.laps:
            return 0.0
        laps = sorted(self.laps)
        mid = len(laps) // 2
        return laps[mid] if len(laps) % 2 else 0.5 * (laps[mid - 1] + laps[mid])


def table(rows: Iterable[Sequence[object]], headers: Sequence[str]) -> str:
    """A plain fixed-width text table (numbers formatted by the caller)."""
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item"):  # numpy scalar
        return _clean(value.item())
    return value


def print_result(result: dict) -> None:
    """Print the benchmark's last line: ``RESULT {json}`` (NaN/inf become null)."""
    sys.stdout.flush()
    print("RESULT " + json.dumps(_clean(result), sort_keys=False), flush=True)


def sim_steps_per_second(dt: float = 5e-4) -> float:
    """Physics steps per simulated second at the paper's 2 kHz (or ``dt`` s)."""
    return 1.0 / dt


def travelling_wave(geometry, t: float, *, amplitude: float = 0.01, wavelength: float = 0.1,
                    heading: float = 0.0, frequency: float = 1.0, ramp: float = 0.2):
    """Tip targets ``(n_tips, 3)`` m at time ``t`` s: the standard-scene travelling wave.

    The same wave as ``waves sim`` (``membrane_sim.cli.travelling_wave``, its defaults):
    every tip runs a circle of radius ``A`` in the vertical plane containing the heading
    ``h``, ``tip_k = neutral_k + s(t) A [cos(phi_k) h + sin(phi_k) z]``,
    ``phi_k = 2 pi (u_k / wavelength - frequency t)``, ``u_k = p_k . h``; amplitude m,
    wavelength m (checked against the lattice's aliasing limit by
    ``control.fields.check_wave_vector``), heading rad from +x, frequency Hz. ``s(t)``
    ramps the amplitude in linearly over ``ramp`` s from the neutral pose.
    """
    from control.fields import check_wave_vector, wave_vector
    from membrane_sim.cli import travelling_wave as sim_wave

    check_wave_vector(wave_vector(heading, wavelength), geometry)
    scale = 1.0 if ramp <= 0 else min(1.0, t / ramp)
    return sim_wave(geometry, t, amplitude=scale * amplitude, wavelength=wavelength,
                    heading=heading, frequency=frequency)
