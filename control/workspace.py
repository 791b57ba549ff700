"""Connected-workspace analysis of the membrane-coupled array (paper section 4.2).

Two neighbouring tips separated by the lattice vector ``a`` (|a| = d) with displacements
``x_a, x_b`` from neutral, both in the single-delta workspace W, span
``s = |a + delta|`` with ``delta = x_b - x_a`` and strain ``eps = (s - d) / d``. The
connected workspace keeps pose pairs with ``eps <= eps_max``.

Method (paper eq. (wk)): voxelise W with occupancy A, then the multiplicity of each
relative displacement is the autocorrelation ``C(delta) = sum_x A(x) A(x + delta) =
IFFT(|FFT(A)|^2)``, computed with a zero-padded real-to-complex FFT, so the span-length
distribution over all ``N^2`` pose pairs costs ``O(M log M)`` in grid cells. Binning
``|a + delta|`` against ``C(delta)`` for one neighbour gives the distribution for all six
(``C(-delta) = C(delta)``). A Monte Carlo over a delta and its six neighbours (21 DoF, 12
spans) measures how far pairwise admissibility fails to compose.

Workspace models (``model=``):
  * ``"stroke"`` (default): the literal mechanism of ``control.kinematics``. Every carriage
    within ``[0, stroke]``, so a column at (x, y) spans
    ``z in [max_i s_i + h, stroke + min_i s_i + h]`` with ``s_i = sqrt(l^2 - rho_i^2)``.
  * ``"prism"``: the paper's description taken literally, "each lateral section is the
    intersection of three discs of radius l ..., truncated in z by the 100 mm stroke":
    the disc intersection extruded over the full stroke at every (x, y).
The README states which model and settings reproduce which figure of the paper.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.fft

from control.kinematics import ArrayConfig, DeltaKinematics

__all__ = [
    "VoxelWorkspace",
    "SpanStatistics",
    "MonteCarloResult",
    "voxelise",
    "span_statistics",
    "monte_carlo",
    "sample_workspace",
    "neighbour_strain_slice",
    "PAPER_FIGURES",
    "WORKSPACE_MODELS",
]

WORKSPACE_MODELS = ("stroke", "prism")

# Paper section 4.2, for side-by-side tables.
PAPER_FIGURES = {
    "pose_pairs": 4.9e11,
    "admissible_fraction": 0.544,
    "max_height_diff_m": 0.0591,
    "max_gradient_rad": 0.94,
    "mc_admissible_fraction": 0.0042,
    "mc_independent_prediction": 0.0007,
    "mc_samples": 4e7,
}


@dataclass(frozen=True)
class VoxelWorkspace:
    """A voxelised single-delta workspace W in the delta frame.

    occupancy: ``(nx, ny, nz)`` bool, voxel centres inside W.
    origin: ``(3,)`` m, centre of voxel [0, 0, 0]; resolution: voxel edge (m).
    neutral: ``(3,)`` m, the neutral tip (displacements are measured from it).
    """

    occupancy: np.ndarray
    origin: np.ndarray
    resolution: float
    neutral: np.ndarray
    model: str
    stroke: float

    @property
    def n_voxels(self) -> int:
        return int(np.count_nonzero(self.occupancy))

    def centres(self) -> np.ndarray:
        """``(N, 3)`` m: centres of the occupied voxels."""
        return self.origin + self.resolution * np.argwhere(self.occupancy)


def _workspace_kinematics(config: ArrayConfig, stroke: float | None) -> DeltaKinematics:
    stroke = config.stroke if stroke is None else float(stroke)
    if stroke <= 0:
        raise ValueError(f"stroke must be positive (m), got {stroke}")
    return DeltaKinematics(config, limits=(0.0, stroke))


def _column_limits(kin: DeltaKinematics, xy: np.ndarray, model: str, stroke: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Tip-height interval of W over horizontal positions ``xy (..., 2)`` m."""
    if model not in WORKSPACE_MODELS:
        raise ValueError(f"unknown workspace model {model!r}; expected one of {WORKSPACE_MODELS}")
    z_low, z_high = kin.z_range(xy)
    if model == "prism":
        reach = np.isfinite(z_low)
        offset_sq = kin.link_centres[0] @ kin.link_centres[0]
        base = kin.tip_height + np.sqrt(kin.link_length**2 - offset_sq)
        z_low = np.where(reach, base, np.nan)
        z_high = np.where(reach, base + stroke, np.nan)
    return z_low, z_high


def voxelise(config: ArrayConfig, *, resolution: float = 1e-3, stroke: float | None = None,
             model: str = "stroke") -> VoxelWorkspace:
    """Voxelise W at ``resolution`` (m, default 1 mm). Vectorised over columns."""
    if not 0 < resolution <= 0.02:
        raise ValueError(f"resolution must be in (0, 0.02] m, got {resolution}")
    kin = _workspace_kinematics(config, stroke)
    stroke = kin.q_max
    reach = kin.link_length + float(np.linalg.norm(kin.link_centres[0]))
    n_half = int(np.ceil(reach / resolution))
    axis = resolution * np.arange(-n_half, n_half + 1)
    xx, yy = np.meshgrid(axis, axis, indexing="ij")
    z_low, z_high = _column_limits(kin, np.stack([xx, yy], axis=-1), model, stroke)
    z_min, z_max = np.nanmin(z_low), np.nanmax(z_high)
    z0 = resolution * np.floor(z_min / resolution)
    z_axis = z0 + resolution * np.arange(int(np.ceil((z_max - z0) / resolution)) + 1)
    with np.errstate(invalid="ignore"):
        occ = (z_axis >= z_low[..., None]) & (z_axis <= z_high[..., None])
    # Trim empty borders so the FFT grid is as small as possible.
    idx = np.argwhere(occ)
    lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
    occ = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    origin = np.array([axis[lo[0]], axis[lo[1]], z_axis[lo[2]]])
    neutral = DeltaKinematics(config).neutral_tip
    return VoxelWorkspace(occ, origin, float(resolution), neutral, model, float(stroke))


def autocorrelation(occupancy: np.ndarray) -> np.ndarray:
    """``C(delta)`` for every integer voxel offset, as an array of shape ``2 n - 1`` per
    axis with zero offset at index ``n - 1`` (paper eq. (wk)). Zero-padded rfftn."""
    shape = np.array(occupancy.shape)
    full = 2 * shape - 1
    fast = [scipy.fft.next_fast_len(int(n), real=True) for n in full]
    spectrum = scipy.fft.rfftn(occupancy.astype(np.float32), s=fast, workers=-1)
    power = spectrum.real**2 + spectrum.imag**2
    corr = scipy.fft.irfftn(power, s=fast, workers=-1)
    # Offsets -(n-1)..(n-1) live at the wrap-around ends; roll them to the middle.
    corr = np.roll(corr, shift=tuple(int(n) - 1 for n in shape), axis=(0, 1, 2))
    corr = corr[: full[0], : full[1], : full[2]]
    return np.rint(corr).clip(min=0)


@dataclass(frozen=True)
class SpanStatistics:
    """Pairwise span statistics of one neighbour pair, from the autocorrelation."""

    n_voxels: int
    pose_pairs: float
    eps_max: float
    admissible_fraction: float
    curve_eps: np.ndarray          # eps_max values (fraction)
    curve_fraction: np.ndarray     # admissible fraction at each
    band_edges: np.ndarray         # strain band edges (fraction), 10 % bands
    band_fraction: np.ndarray      # fraction of pose pairs per band
    max_height_diff_m: float       # grid maximum |dz| for tips at lattice positions
    max_height_diff_exact_m: float  # closed form d sqrt((1+eps_max)^2 - 1)
    max_gradient_rad: float        # atan(max_height_diff / d)
    max_height_diff_lateral_m: float  # max |dz| when lateral travel is allowed too
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def span_statistics(workspace: VoxelWorkspace, pitch: float, *, eps_max: float = 0.7,
                    direction_rad: float = 0.0, band: float = 0.1) -> SpanStatistics:
    """Span/strain distribution over all ``N^2`` pose pairs of two neighbours.

    ``direction_rad`` is the lattice direction of the neighbour (any of the six gives
    the same distribution up to voxel aliasing, paper section 4.2).
    """
    t0 = time.perf_counter()
    occ = workspace.occupancy
    corr = autocorrelation(occ)
    n = workspace.n_voxels
    total = float(n) ** 2
    res = workspace.resolution
    # Span of every offset on the correlation grid, by broadcasting the three axes
    # (no gather of the ~1e7 non-zero offsets).
    axes = [res * (np.arange(m) - (k - 1)) for m, k in zip(corr.shape, occ.shape)]
    a = pitch * np.array([np.cos(direction_rad), np.sin(direction_rad), 0.0])
    span_sq = ((axes[0] + a[0])[:, None, None] ** 2 + (axes[1] + a[1])[None, :, None] ** 2
               + (axes[2] ** 2)[None, None, :])
    strain = (np.sqrt(span_sq) - pitch) / pitch
    admissible = float(corr[strain <= eps_max].sum(dtype=np.float64) / total)

    # Strain distribution on a fine grid (0.1 % bins): bands and the admissible curve.
    fine = 1e-3
    lo = np.floor(strain.min() / band) * band
    hi = np.ceil(strain.max() / band) * band
    n_fine = int(round((hi - lo) / fine))
    bins = np.clip(((strain - lo) / fine).astype(np.int64), 0, n_fine - 1)
    mass = np.bincount(bins.ravel(), weights=corr.ravel(), minlength=n_fine)
    per_band = int(round(band / fine))
    edges = lo + band * np.arange(n_fine // per_band + 1)
    band_fraction = mass.reshape(-1, per_band).sum(axis=1) / total
    cum = np.concatenate([[0.0], np.cumsum(mass)]) / total   # cum[i]: strain < lo + i*fine
    curve_eps = np.round(np.arange(0.0, max(1.5, 2 * eps_max) + fine / 2, 0.01), 6)
    curve_fraction = cum[np.clip(np.rint((curve_eps - lo) / fine).astype(int), 0, n_fine)]

    ok = (strain <= eps_max) & (corr > 0)
    ix0 = [k - 1 for k in occ.shape]
    column0 = ok[ix0[0], ix0[1], :]  # zero lateral offset: tips at their lattice positions
    dz_grid = float(np.abs(axes[2][column0]).max()) if np.any(column0) else 0.0
    dz_any = np.any(ok, axis=(0, 1))
    dz_lateral = float(np.abs(axes[2][dz_any]).max()) if np.any(dz_any) else 0.0
    # Closed form for tips at their lattice positions (0 when eps_max < 0: no pair fits).
    dz_exact = pitch * float(np.sqrt(max((1.0 + eps_max) ** 2 - 1.0, 0.0)))
    return SpanStatistics(
        n_voxels=n, pose_pairs=total, eps_max=eps_max, admissible_fraction=admissible,
        curve_eps=curve_eps, curve_fraction=curve_fraction, band_edges=edges,
        band_fraction=band_fraction, max_height_diff_m=dz_grid,
        max_height_diff_exact_m=dz_exact, max_gradient_rad=float(np.arctan2(dz_exact, pitch)),
        max_height_diff_lateral_m=dz_lateral, seconds=time.perf_counter() - t0,
    )


def sample_workspace(config: ArrayConfig, n: int, rng: np.random.Generator, *,
                     stroke: float | None = None, model: str = "stroke") -> np.ndarray:
    """``(n, 3)`` m tip displacements from neutral, uniform over the continuous W.

    Exact rejection sampling: (x, y) uniform in W's bounding square, kept with
    probability proportional to its column height, then z uniform within the column.
    """
    kin = _workspace_kinematics(config, stroke)
    stroke = kin.q_max
    neutral = DeltaKinematics(config).neutral_tip
    reach = kin.link_length + float(np.linalg.norm(kin.link_centres[0]))
    out = np.empty((n, 3))
    filled = 0
    while filled < n:
        m = max(int(1.6 * (n - filled)), 1024)
        xy = rng.uniform(-reach, reach, size=(m, 2))
        z_low, z_high = _column_limits(kin, xy, model, stroke)
        height = np.nan_to_num(z_high - z_low, nan=-1.0)
        keep = rng.uniform(0.0, stroke, size=m) < height
        xy, z_low, height = xy[keep], z_low[keep], height[keep]
        z = z_low + rng.uniform(0.0, 1.0, size=len(xy)) * height
        take = min(len(xy), n - filled)
        out[filled:filled + take, :2] = xy[:take]
        out[filled:filled + take, 2] = z[:take]
        filled += take
    return out - neutral


@dataclass(frozen=True)
class MonteCarloResult:
    samples: int
    eps_max: float
    admissible_fraction: float
    standard_error: float
    pair_fraction: float            # single-span admissible fraction in the same samples
    independent_prediction: float   # pair_fraction ** 12
    independent_standard_error: float
    seconds: float


def neighbour_vectors(pitch: float) -> np.ndarray:
    """``(6, 3)`` m: the six lattice vectors from a delta to its neighbours, ccw."""
    ang = np.arange(6) * np.pi / 3
    return pitch * np.stack([np.cos(ang), np.sin(ang), np.zeros(6)], axis=-1)


def monte_carlo(config: ArrayConfig, *, samples: int = 1_000_000, eps_max: float = 0.7,
                seed: int = 0, stroke: float | None = None, model: str = "stroke",
                chunk: int = 250_000, pair_fraction: float | None = None) -> MonteCarloResult:
    """Uniform Monte Carlo over a delta and its six neighbours (21 DoF, 12 spans).

    A configuration is admissible when all 6 centre-to-neighbour and 6
    neighbour-to-next-neighbour spans are ``<= (1 + eps_max) d``. ``pair_fraction``
    (e.g. from the autocorrelation) sets the independent-spans prediction
    ``p^12``; by default p is the single-span rate measured in the same samples.
    """
    if samples <= 0:
        raise ValueError(f"samples must be positive, got {samples}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    d = config.pitch
    s_max = (1.0 + eps_max) * d
    a = neighbour_vectors(d)
    a_next = np.roll(a, -1, axis=0) - a  # neighbour k -> k+1
    hits = 0
    pair_hits = 0
    done = 0
    while done < samples:
        m = min(chunk, samples - done)
        x = sample_workspace(config, 7 * m, rng, stroke=stroke, model=model).reshape(m, 7, 3)
        centre, ring = x[:, 0:1], x[:, 1:]
        s_centre = np.linalg.norm(a + ring - centre, axis=-1)                       # (m, 6)
        s_ring = np.linalg.norm(a_next + np.roll(ring, -1, axis=1) - ring, axis=-1)  # (m, 6)
        ok = np.all(s_centre <= s_max, axis=-1) & np.all(s_ring <= s_max, axis=-1)
        hits += int(np.count_nonzero(ok))
        pair_hits += int(np.count_nonzero(s_centre[:, 0] <= s_max))
        done += m
    p = hits / samples
    se = float(np.sqrt(max(p * (1 - p), 0.0) / samples))
    p_pair_mc = pair_hits / samples
    p_pair = p_pair_mc if pair_fraction is None else float(pair_fraction)
    # Delta method on p^12 with the MC single-span rate's error.
    se_pair = float(np.sqrt(p_pair_mc * (1 - p_pair_mc) / samples))
    return MonteCarloResult(
        samples=samples, eps_max=eps_max, admissible_fraction=p, standard_error=se,
        pair_fraction=p_pair, independent_prediction=p_pair**12,
        independent_standard_error=12 * p_pair**11 * se_pair,
        seconds=time.perf_counter() - t0,
    )


def neighbour_strain_slice(config: ArrayConfig, *, z: float | None = None,
                           resolution: float = 5e-4, stroke: float | None = None,
                           model: str = "stroke") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Max strain between one delta and its six neighbours held at neutral, over the
    horizontal slice of W at tip height ``z`` (m, delta frame; default: neutral height).

    Returns ``(x_axis, y_axis, strain)`` with strain ``(nx, ny)`` (NaN outside W), m and
    fraction (paper Fig. 'strain workspace').
    """
    kin = _workspace_kinematics(config, stroke)
    neutral = DeltaKinematics(config).neutral_tip
    z = float(neutral[2]) if z is None else float(z)
    reach = kin.link_length + float(np.linalg.norm(kin.link_centres[0]))
    axis = np.arange(-reach, reach + resolution / 2, resolution)
    xx, yy = np.meshgrid(axis, axis, indexing="ij")
    xy = np.stack([xx, yy], axis=-1)
    z_low, z_high = _column_limits(kin, xy, model, kin.q_max)
    with np.errstate(invalid="ignore"):
        inside = (z >= z_low) & (z <= z_high)
    disp = np.concatenate([xy, np.full(xx.shape + (1,), z)], axis=-1) - neutral
    a = neighbour_vectors(config.pitch)
    span = np.linalg.norm(a - disp[..., None, :], axis=-1)  # (nx, ny, 6)
    strain = ((span - config.pitch) / config.pitch).max(axis=-1)
    return axis, axis, np.where(inside, strain, np.nan)
