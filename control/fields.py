"""Surface fields: quasi-static shape modes, cyclic fields and travelling waves.

Paper section 5 ('Surface Fields and Local Primitives'). The surface is commanded through a
displacement field ``u(p_i, t) = (v, w)`` sampled at every delta's lattice position
``p_i``: ``v`` the in-plane and ``w`` the out-of-plane displacement of tip ``i`` from its
neutral pose. Every function here returns such displacements, shape ``(..., n_tips, 3)``
(m, array frame); add them to ``ArrayGeometry.neutral_tips`` for tip targets and pass
those through ``control.projection.SpanProjection`` before executing them.

Field frame
-----------
A field is oriented by an in-plane unit direction ``d_hat`` and, where it has one, placed
by a centre ``p_c``. With ``r = p_i - p_c`` the field coordinates are ``X = r . d_hat``
and ``Y = r . (z_hat x d_hat)``; in-plane vectors given as ``(v_X, v_Y)`` are rotated back
to the array frame. ``d_hat = (1, 0)`` makes the field frame the array frame.

Quasi-static modes (paper Table I)
----------------------------------
Twelve modes, amplitudes in the paper's units:

=============  =========================================  =================
mode           displacement                               amplitude (unit)
=============  =========================================  =================
heave          w = h                                      h (m)
tilt_x         w = g X                                    g (m/m)
tilt_y         w = g Y                                    g (m/m)
parabola       w = kappa (X^2 + Y^2) / 2                  kappa (1/m)
saddle         w = kappa (X^2 - Y^2) / 2                  kappa (1/m)
saddle_xy      w = kappa X Y                              kappa (1/m)
translation_x  v = c (1, 0)                               c (m)
translation_y  v = c (0, 1)                               c (m)
dilation       v = beta (X, Y)                            beta (m/m)
rotation       v = Omega (-Y, X)                          Omega (rad, small)
shear          v = gamma (X, -Y)                          gamma (m/m)
shear_xy       v = gamma (Y, X)                           gamma (m/m)
=============  =========================================  =================

Any linear combination is a 12-vector of amplitudes (``QuasiStaticField``).

Cyclic fields (paper 'Cyclic fields')
-------------------------------------
Delta ``i`` executes a closed stroke ``sigma(omega t + phi(p_i))`` (``Stroke``) in its own
stroke frame (a along the local direction ``d_hat(p_i)``, c = z_hat x d_hat, z up), where
the direction field ``d_hat(r)`` is drawn from the in-plane basis (``DirectionField``:
uniform, radial, tangential, shear) and the phase field ``phi`` sequences the strokes
(``PhaseField``: travelling waves ``phi = k . r mod 2 pi``, N-phase gaits, or any
per-tip array).

Sign convention: with ``omega > 0`` and ``phi = k . r`` a surface feature of constant
phase satisfies ``omega t + k . r = const``, so the crests travel along ``-k_hat`` at
speed ``omega / |k|``; the object, carried by the loaded top of each stroke, moves along
``d_hat`` (the stroke, not the wave, sets the transport direction: paper section 5).

Minimum wavelength and aliasing (paper eq. lambda_min)
------------------------------------------------------
The deltas sample the wave on the lattice, so wave vectors are only meaningful inside the
first Brillouin zone of the lattice (the reciprocal-lattice hexagon). Its boundary gives

    lambda_min(theta) = sqrt(3) d max_i |cos(theta - theta_0 - i pi/3)|  in [1.5 d, sqrt(3) d],

with ``theta_0`` the direction of a shortest reciprocal-lattice vector. The paper writes
the equation with ``theta_0 = 0``: its x axis runs *across* the rows (its "x axis span of
the array, 263 mm" is this project's y span). In this project's array frame the rows run
along x, the shortest reciprocal vectors point at 30, 90 and 150 degrees and
``theta_0 = pi/6``: ``lambda_min(0) = 1.5 d`` (along a row) and
``lambda_min(pi/2) = sqrt(3) d``. ``lambda_min`` and ``check_wave_vector`` compute the
zone from the geometry's own lattice vectors, so they hold for any lattice.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from collections.abc import Mapping, Sequence

import numpy as np

from control.kinematics import ArrayGeometry

__all__ = [
    "MODES",
    "MODE_UNITS",
    "AliasingError",
    "CyclicField",
    "DirectionField",
    "DirectionKind",
    "EllipticalStroke",
    "FourPhaseStroke",
    "PhaseField",
    "QuasiStaticField",
    "Stroke",
    "check_wave_vector",
    "field_coordinates",
    "fold_wave_vector",
    "lambda_min",
    "mode_basis",
    "reciprocal_vectors",
    "tip_mask",
    "wave_vector",
]

TWO_PI = 2.0 * np.pi

#: The twelve quasi-static modes of paper Table I, in amplitude-vector order.
MODES: tuple[str, ...] = (
    "heave", "tilt_x", "tilt_y", "parabola", "saddle", "saddle_xy",
    "translation_x", "translation_y", "dilation", "rotation", "shear", "shear_xy",
)
#: Unit of each mode's amplitude (paper Table I).
MODE_UNITS: dict[str, str] = {
    "heave": "m", "tilt_x": "m/m", "tilt_y": "m/m", "parabola": "1/m", "saddle": "1/m",
    "saddle_xy": "1/m", "translation_x": "m", "translation_y": "m", "dilation": "m/m",
    "rotation": "rad", "shear": "m/m", "shear_xy": "m/m",
}


# --- helpers ----------------------------------------------------------------------
def _lattice_xy(where: ArrayGeometry | np.ndarray) -> np.ndarray:
    if isinstance(where, ArrayGeometry):
        return where.lattice_xy
    xy = np.asarray(where, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"lattice positions must be (n_tips, 2) m, got shape {xy.shape}")
    return xy


def _unit(direction: np.ndarray, name: str = "direction") -> np.ndarray:
    d = np.asarray(direction, dtype=float)
    if d.shape[-1:] != (2,):
        raise ValueError(f"{name} must be an in-plane vector (..., 2), got shape {d.shape}")
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if not np.all(np.isfinite(d)) or np.any(norm < 1e-12):
        raise ValueError(f"{name} must be a finite, non-zero in-plane vector, got {d}")
    return d / norm


def tip_mask(tips: np.ndarray | Sequence[int] | None, n_tips: int) -> np.ndarray | None:
    """Normalise a tip subset (bool mask ``(n_tips,)`` or indices) to a bool mask, or None
    for "every tip"."""
    if tips is None:
        return None
    t = np.asarray(tips)
    if t.dtype == bool:
        if t.shape != (n_tips,):
            raise ValueError(f"tip mask must have shape ({n_tips},), got {t.shape}")
        return t
    t = t.astype(int).reshape(-1)
    if t.size and (t.min() < 0 or t.max() >= n_tips):
        raise ValueError(f"tip indices must lie in [0, {n_tips}), got {t}")
    mask = np.zeros(n_tips, dtype=bool)
    mask[t] = True
    return mask


def _confine(disp: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return disp
    return np.where(mask[:, None], disp, 0.0)


def field_coordinates(lattice_xy: np.ndarray, centre: np.ndarray, direction: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Field-frame coordinates of each lattice point.

    lattice_xy ``(n_tips, 2)`` m; centre ``(..., 2)`` m; direction ``(..., 2)`` (any
    length, normalised here). Returns ``(X, Y, d_hat)``: ``X, Y (..., n_tips)`` m and the
    unit direction ``(..., 2)``.
    """
    d_hat = _unit(direction)
    centre = np.asarray(centre, dtype=float)
    r = lattice_xy - centre[..., None, :]  # (..., n, 2)
    X = np.einsum("...nk,...k->...n", r, d_hat)
    Y = r[..., 1] * d_hat[..., None, 0] - r[..., 0] * d_hat[..., None, 1]
    return X, Y, d_hat


def _to_array_frame(v_x: np.ndarray, v_y: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
    """In-plane field-frame components ``(..., n)`` -> array-frame vectors ``(..., n, 2)``."""
    cx, cy = d_hat[..., None, 0], d_hat[..., None, 1]
    return np.stack([v_x * cx - v_y * cy, v_x * cy + v_y * cx], axis=-1)


# --- quasi-static modes ------------------------------------------------------------
def mode_basis(where: ArrayGeometry | np.ndarray, *, centre=(0.0, 0.0), direction=(1.0, 0.0)
               ) -> np.ndarray:
    """Displacement of every tip for a unit amplitude of each mode (paper Table I).

    where: an ``ArrayGeometry`` or lattice positions ``(n_tips, 2)`` m.
    centre: ``(..., 2)`` m, array frame; direction: ``(..., 2)`` in-plane (normalised).
    Returns ``(..., 12, n_tips, 3)`` m per unit amplitude, mode order ``MODES``.
    """
    xy = _lattice_xy(where)
    X, Y, d_hat = field_coordinates(xy, centre, direction)
    zero, one = np.zeros_like(X), np.ones_like(X)
    w_modes = [one, X, Y, 0.5 * (X**2 + Y**2), 0.5 * (X**2 - Y**2), X * Y]
    v_modes = [(one, zero), (zero, one), (X, Y), (-Y, X), (X, -Y), (Y, X)]
    out = []
    for w in w_modes:
        out.append(np.concatenate([np.zeros(X.shape + (2,)), w[..., None]], axis=-1))
    for vx, vy in v_modes:
        out.append(np.concatenate([_to_array_frame(vx, vy, d_hat), zero[..., None]], axis=-1))
    return np.stack(out, axis=-3)


@dataclass(frozen=True)
class QuasiStaticField:
    """A linear combination of the twelve quasi-static modes (paper Table I).

    amplitudes: ``(..., 12)`` in ``MODE_UNITS`` (order ``MODES``); leading dimensions batch
        fields (e.g. one per environment) and broadcast with centre and direction.
    centre: ``(..., 2)`` m, array frame (p_c). direction: ``(..., 2)`` in-plane (d_hat).
    tips: optional subset (bool mask or indices): a *local* field, zero elsewhere.
    """

    amplitudes: np.ndarray
    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))
    direction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    tips: np.ndarray | None = None

    def __post_init__(self):
        amp = np.asarray(self.amplitudes, dtype=float)
        if amp.shape[-1:] != (len(MODES),):
            raise ValueError(f"amplitudes must be (..., {len(MODES)}) in the order {MODES}, "
                             f"got shape {amp.shape}")
        if not np.all(np.isfinite(amp)):
            raise ValueError("amplitudes must be finite")
        centre = np.asarray(self.centre, dtype=float)
        if centre.shape[-1:] != (2,) or not np.all(np.isfinite(centre)):
            raise ValueError(f"centre must be finite (..., 2) m, got {centre}")
        object.__setattr__(self, "amplitudes", amp)
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "direction", _unit(self.direction))

    @classmethod
    def from_modes(cls, modes: Mapping[str, float] | None = None, *, centre=(0.0, 0.0),
                   direction=(1.0, 0.0), tips=None, **amplitudes: float) -> "QuasiStaticField":
        """Build from named amplitudes, e.g. ``from_modes(tilt_x=0.1, heave=0.005)``
        (units ``MODE_UNITS``)."""
        named = dict(modes or {})
        named.update(amplitudes)
        unknown = sorted(set(named) - set(MODES))
        if unknown:
            raise ValueError(f"unknown mode(s) {unknown}; expected some of {MODES}")
        amp = np.zeros(len(MODES))
        for i, name in enumerate(MODES):
            amp[i] = float(named.get(name, 0.0))
        return cls(amp, centre=centre, direction=direction, tips=tips)

    def with_amplitudes(self, amplitudes) -> "QuasiStaticField":
        return QuasiStaticField(amplitudes, self.centre, self.direction, self.tips)

    def __add__(self, other: "QuasiStaticField") -> "QuasiStaticField":
        """Sum of two fields with the same centre, direction and tip subset."""
        if not isinstance(other, QuasiStaticField):
            return NotImplemented
        same_tips = (self.tips is None and other.tips is None) or (
            self.tips is not None and other.tips is not None
            and np.array_equal(np.asarray(self.tips), np.asarray(other.tips)))
        if not (np.allclose(self.centre, other.centre)
                and np.allclose(self.direction, other.direction) and same_tips):
            raise ValueError("fields with different centres, directions or tip subsets do not "
                             "combine into one amplitude vector; add their displacements")
        return self.with_amplitudes(self.amplitudes + other.amplitudes)

    def __mul__(self, scale: float) -> "QuasiStaticField":
        return self.with_amplitudes(self.amplitudes * float(scale))

    __rmul__ = __mul__

    def displacement(self, where: ArrayGeometry | np.ndarray) -> np.ndarray:
        """Per-tip displacement ``(..., n_tips, 3)`` m, array frame."""
        basis = mode_basis(where, centre=self.centre, direction=self.direction)
        disp = np.einsum("...m,...mnk->...nk", self.amplitudes, basis)
        return _confine(disp, tip_mask(self.tips, disp.shape[-2]))


# --- strokes ----------------------------------------------------------------------
class Stroke:
    """A closed tip stroke sigma(psi), psi the phase (rad), in the stroke frame.

    ``__call__(psi)`` takes any array of phases and returns ``(..., 3)`` m: components
    along a (the local direction d_hat), c (= z_hat x d_hat) and z, relative to neutral.
    sigma is 2 pi periodic and returns to its start each cycle. ``per_cycle_displacement``
    (m) is the stroke's extent along a; ``duty`` the fraction of the cycle it spends on the
    loaded (upper, forward-moving) part.
    """

    per_cycle_displacement: float
    duty: float

    def __call__(self, psi: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


def _check_stroke(length: float, height: float, duty: float) -> None:
    for name, value in (("per_cycle_displacement", length), ("height", height)):
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite length >= 0 (m), got {value}")
    if not 0.0 < duty < 1.0:
        raise ValueError(f"duty must be a fraction in (0, 1), got {duty}")


@dataclass(frozen=True)
class EllipticalStroke(Stroke):
    """Elliptical stroke in the a-z plane: forward (+a) along the upper half, back along
    the lower half.

    per_cycle_displacement: peak-to-peak extent along a (m). height: peak-to-peak extent
    along z (m). duty: fraction of the cycle on the upper (loaded) half; 0.5 gives a
    uniform-speed ellipse. At psi = 0 the tip is at the rear (-a) end, z = 0.
    """

    per_cycle_displacement: float
    height: float
    duty: float = 0.5

    def __post_init__(self):
        _check_stroke(self.per_cycle_displacement, self.height, self.duty)

    def __call__(self, psi):
        u = np.mod(np.asarray(psi, dtype=float), TWO_PI) / TWO_PI  # [0, 1)
        upper = u < self.duty
        s_up = u / self.duty
        s_down = (u - self.duty) / (1.0 - self.duty)
        angle = np.where(upper, np.pi * (1.0 - s_up), -np.pi * s_down)
        a = 0.5 * self.per_cycle_displacement * np.cos(angle)
        z = 0.5 * self.height * np.sin(angle)
        return np.stack([a, np.zeros_like(a), z], axis=-1)


@dataclass(frozen=True)
class FourPhaseStroke(Stroke):
    """Four-phase lift-push-drop-return gait: a rectangle in the a-z plane.

    Lift at the rear (z: -h/2 -> +h/2), push forward (+a) at the top, drop at the front,
    return (-a) at the bottom. per_cycle_displacement: push length (m). height:
    lift height (m). duty: fraction of the cycle spent pushing. transition: fraction of
    the cycle for each of lift and drop (default: a quarter of what push leaves); return
    takes the rest. At psi = 0 the tip is at the rear, bottom, starting to lift.
    """

    per_cycle_displacement: float
    height: float
    duty: float = 0.5
    transition: float | None = None

    def __post_init__(self):
        _check_stroke(self.per_cycle_displacement, self.height, self.duty)
        trans = 0.25 * (1.0 - self.duty) if self.transition is None else float(self.transition)
        if not 0.0 < trans or 2.0 * trans + self.duty >= 1.0:
            raise ValueError(f"transition must be > 0 with duty + 2 transition < 1, got "
                             f"transition={trans}, duty={self.duty}")
        object.__setattr__(self, "transition", trans)

    def __call__(self, psi):
        u = np.mod(np.asarray(psi, dtype=float), TWO_PI) / TWO_PI
        half_l, half_h = 0.5 * self.per_cycle_displacement, 0.5 * self.height
        t1 = self.transition
        t2 = t1 + self.duty
        t3 = t2 + self.transition
        lift = u < t1
        push = (u >= t1) & (u < t2)
        drop = (u >= t2) & (u < t3)
        a = np.select([lift, push, drop],
                      [-half_l, -half_l + 2 * half_l * (u - t1) / self.duty, half_l],
                      half_l - 2 * half_l * (u - t3) / (1.0 - t3))
        z = np.select([lift, push, drop],
                      [-half_h + 2 * half_h * u / t1, half_h,
                       half_h - 2 * half_h * (u - t2) / self.transition],
                      -half_h)
        return np.stack([a, np.zeros_like(a), z], axis=-1)


# --- direction fields ---------------------------------------------------------------
class DirectionKind(str, enum.Enum):
    """The in-plane basis a direction field is drawn from (paper 'Cyclic fields')."""

    UNIFORM = "uniform"        # d_hat everywhere (translation)
    RADIAL = "radial"          # (X, Y)/|r| (dilation): outward from p_c
    TANGENTIAL = "tangential"  # (-Y, X)/|r| (rotation): counter-clockwise about p_c
    SHEAR = "shear"            # (X, -Y)/|r| in the d_hat frame (shear)


@dataclass(frozen=True)
class DirectionField:
    """Per-tip stroke directions d_hat(r).

    kind: ``DirectionKind`` (or its name). centre ``(2,)`` m (for radial, tangential and
    shear). direction ``(2,)``: d_hat for uniform, the field-frame X axis otherwise.
    sense: +1 or -1 (e.g. -1 with radial points inward, with tangential clockwise).
    A tip exactly at the centre of a non-uniform field gets a zero in-plane direction
    (its stroke keeps only its vertical part).
    """

    kind: DirectionKind | str = DirectionKind.UNIFORM
    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))
    direction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    sense: float = 1.0

    def __post_init__(self):
        try:
            kind = DirectionKind(self.kind)
        except ValueError:
            raise ValueError(f"unknown direction field {self.kind!r}; expected one of "
                             f"{[k.value for k in DirectionKind]}") from None
        if self.sense not in (1, -1, 1.0, -1.0):
            raise ValueError(f"sense must be +1 or -1, got {self.sense}")
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "centre", np.asarray(self.centre, dtype=float))
        object.__setattr__(self, "direction", _unit(self.direction))

    def __call__(self, where: ArrayGeometry | np.ndarray) -> np.ndarray:
        """Unit in-plane directions ``(n_tips, 2)``, array frame (zero where undefined)."""
        xy = _lattice_xy(where)
        X, Y, d_hat = field_coordinates(xy, self.centre, self.direction)
        if self.kind is DirectionKind.UNIFORM:
            vx, vy = np.ones_like(X), np.zeros_like(X)
        elif self.kind is DirectionKind.RADIAL:
            vx, vy = X, Y
        elif self.kind is DirectionKind.TANGENTIAL:
            vx, vy = -Y, X
        else:
            vx, vy = X, -Y
        v = _to_array_frame(vx, vy, d_hat)
        norm = np.linalg.norm(v, axis=-1, keepdims=True)
        safe = norm > 1e-9 * max(1.0, float(np.max(np.abs(xy))))
        return self.sense * np.where(safe, v / np.where(safe, norm, 1.0), 0.0)


# --- lattice reciprocal space -------------------------------------------------------
def _primitive_vectors(geometry: ArrayGeometry) -> np.ndarray:
    """``(2, 2)`` m: the lattice's primitive vectors (along a row, and to the next row)."""
    d = geometry.pitch
    return np.array([[d, 0.0], [geometry.config.odd_row_offset * d, d * np.sqrt(3.0) / 2.0]])


def reciprocal_vectors(geometry: ArrayGeometry) -> np.ndarray:
    """``(2, 2)`` rad/m: reciprocal basis b_j with a_i . b_j = 2 pi delta_ij."""
    a = _primitive_vectors(geometry)
    return TWO_PI * np.linalg.inv(a).T


def _zone_vectors(geometry: ArrayGeometry) -> np.ndarray:
    """Reciprocal-lattice vectors whose bisectors bound the first Brillouin zone
    (the 6 shortest for a triangular lattice); small integer combinations suffice."""
    b = reciprocal_vectors(geometry)
    m = np.array([(i, j) for i in range(-2, 3) for j in range(-2, 3) if (i, j) != (0, 0)])
    g = m @ b
    # Keep G only if its bisector plane is not shadowed by a shorter one: G/2 must be in
    # the zone defined by all others.
    keep = []
    for k, gk in enumerate(g):
        half = 0.5 * gk
        others = np.delete(g, k, axis=0)
        if np.all(others @ half <= 0.5 * np.sum(others**2, axis=1) + 1e-12):
            keep.append(gk)
    return np.array(keep)


def _k_boundary(geometry: ArrayGeometry, heading: np.ndarray) -> np.ndarray:
    """|k| (rad/m) where a ray at ``heading`` (rad) leaves the first Brillouin zone."""
    g = _zone_vectors(geometry)  # (m, 2)
    u = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # (..., 2)
    proj = u @ g.T  # (..., m)
    with np.errstate(divide="ignore", over="ignore"):
        limit = np.where(proj > 1e-12, 0.5 * np.sum(g**2, axis=1) / proj, np.inf)
    return limit.min(axis=-1)


def lambda_min(heading, geometry: ArrayGeometry) -> np.ndarray:
    """Shortest unaliased wavelength (m) of a travelling wave at ``heading`` (rad, array
    frame), paper eq. (lambda_min).

    For a triangular lattice of pitch d this equals
    ``sqrt(3) d max_i |cos(heading - theta_0 - i pi/3)|`` in [1.5 d, sqrt(3) d], with
    theta_0 = pi/6 in this project's frame (rows along x; the paper's frame has its x
    axis across the rows and theta_0 = 0). See the module docstring.
    """
    heading = np.asarray(heading, dtype=float)
    return TWO_PI / _k_boundary(geometry, heading)


def wave_vector(heading, wavelength) -> np.ndarray:
    """k = (2 pi / lambda) (cos theta, sin theta): ``(..., 2)`` rad/m, for heading (rad)
    and wavelength (m)."""
    heading = np.asarray(heading, dtype=float)
    wavelength = np.asarray(wavelength, dtype=float)
    if np.any(~np.isfinite(wavelength)) or np.any(wavelength <= 0):
        raise ValueError(f"wavelength must be finite and > 0 (m), got {wavelength}")
    mag = TWO_PI / wavelength
    return np.stack([mag * np.cos(heading), mag * np.sin(heading)], axis=-1)


class AliasingError(ValueError):
    """A wave vector outside the reciprocal-lattice hexagon: the lattice would render a
    longer wave at another heading (paper, 'The C2C, d, still bounds ...')."""


def fold_wave_vector(k, geometry: ArrayGeometry) -> np.ndarray:
    """The alias of ``k (..., 2)`` rad/m inside the first Brillouin zone: ``k - G`` for
    the reciprocal-lattice vector G that makes it shortest. Identical phases at every
    lattice site (``exp(i k.p) = exp(i (k - G).p)``)."""
    k = np.array(k, dtype=float)
    b = reciprocal_vectors(geometry)
    a = _primitive_vectors(geometry)
    # Fractional coordinates in the reciprocal basis; test nearby integer shifts.
    frac = k @ a.T / TWO_PI  # k = frac @ b
    base = np.floor(frac)
    best = k.copy()
    best_len = np.full(k.shape[:-1], np.inf)
    for i in range(-1, 3):
        for j in range(-1, 3):
            shift = (base + np.array([i, j])) @ b
            cand = k - shift
            length = np.linalg.norm(cand, axis=-1)
            better = length < best_len - 1e-12
            best = np.where(better[..., None], cand, best)
            best_len = np.where(better, length, best_len)
    return best


def check_wave_vector(k, geometry: ArrayGeometry, *, fold: bool = False,
                      rtol: float = 1e-9) -> np.ndarray:
    """Refuse (or fold) wave vectors the lattice cannot render.

    k: ``(..., 2)`` rad/m. A k on the hexagon's boundary (neighbours in antiphase) is
    accepted. Outside it, raises ``AliasingError`` naming the wavelength, heading and
    lambda_min there, unless ``fold`` is true: then returns the alias inside the zone.
    """
    k = np.asarray(k, dtype=float)
    if not np.all(np.isfinite(k)):
        raise ValueError(f"wave vector must be finite (rad/m), got {k}")
    mag = np.linalg.norm(k, axis=-1)
    heading = np.arctan2(k[..., 1], k[..., 0])
    limit = _k_boundary(geometry, heading)
    outside = mag > limit * (1.0 + rtol)
    if not np.any(outside):
        return k
    if fold:
        return np.where(outside[..., None], fold_wave_vector(k, geometry), k)
    idx = np.flatnonzero(np.atleast_1d(outside))[0]
    m, h, lim = (np.atleast_1d(mag)[idx], np.atleast_1d(heading)[idx],
                 np.atleast_1d(limit)[idx])
    alias = fold_wave_vector(np.atleast_2d(k.reshape(-1, 2)[idx]), geometry)[0]
    raise AliasingError(
        f"wave vector aliases: wavelength {TWO_PI / m * 1e3:.2f} mm at heading "
        f"{np.degrees(h):.1f} deg is shorter than lambda_min = {TWO_PI / lim * 1e3:.2f} mm "
        f"there; the lattice would render wavelength "
        f"{TWO_PI / max(np.linalg.norm(alias), 1e-300) * 1e3:.2f} mm at heading "
        f"{np.degrees(np.arctan2(alias[1], alias[0])):.1f} deg (pass fold=True to accept "
        f"the alias)")


# --- phase fields -------------------------------------------------------------------
@dataclass(frozen=True)
class PhaseField:
    """Per-tip phase offsets phi(p_i) (rad) in [0, 2 pi).

    Build with ``travelling_wave``, ``n_phase_gait``, ``uniform`` or directly from an
    array ``values (n_tips,)`` rad.
    """

    values: np.ndarray

    def __post_init__(self):
        v = np.asarray(self.values, dtype=float)
        if v.ndim != 1 or not np.all(np.isfinite(v)):
            raise ValueError(f"phase values must be a finite (n_tips,) array (rad), "
                             f"got shape {v.shape}")
        object.__setattr__(self, "values", np.mod(v, TWO_PI))

    @classmethod
    def uniform(cls, geometry: ArrayGeometry, phase: float = 0.0) -> "PhaseField":
        """All tips in phase (a standing, in-unison stroke)."""
        return cls(np.full(geometry.n_tips, float(phase)))

    @classmethod
    def travelling_wave(cls, geometry: ArrayGeometry, *, heading: float, wavelength: float,
                        origin=(0.0, 0.0), fold: bool = False) -> "PhaseField":
        """phi = k . (p - origin) mod 2 pi (paper 'Cyclic fields').

        heading (rad, array frame) and wavelength (m) set k; a wavelength below
        ``lambda_min(heading)`` raises ``AliasingError`` unless ``fold``.
        """
        k = check_wave_vector(wave_vector(heading, wavelength), geometry, fold=fold)
        r = geometry.lattice_xy - np.asarray(origin, dtype=float)
        return cls(r @ k)

    @classmethod
    def n_phase_gait(cls, geometry: ArrayGeometry, *, n_phases: int, heading: float,
                     wavelength: float, origin=(0.0, 0.0)) -> "PhaseField":
        """A travelling wave quantised to ``n_phases`` discrete phases (multiples of
        2 pi / N), as in the N-phase gaits of Patil et al. Exact only where the phase
        advance between neighbours is a multiple of 2 pi / N (``is_exact_gait``)."""
        if int(n_phases) < 2:
            raise ValueError(f"n_phases must be >= 2, got {n_phases}")
        wave = cls.travelling_wave(geometry, heading=heading, wavelength=wavelength,
                                   origin=origin)
        step = TWO_PI / int(n_phases)
        return cls(np.round(wave.values / step) * step)

    @staticmethod
    def is_exact_gait(geometry: ArrayGeometry, *, n_phases: int, heading: float,
                      wavelength: float, tol: float = 1e-9) -> bool:
        """Whether the N-phase gait reproduces the continuous wave exactly: every
        neighbour phase advance k . a is a multiple of 2 pi / N."""
        k = wave_vector(heading, wavelength)
        adv = geometry.edge_vectors[:, :2] @ k
        step = TWO_PI / int(n_phases)
        return bool(np.all(np.abs(adv / step - np.round(adv / step)) < tol))


# --- cyclic fields ------------------------------------------------------------------
@dataclass(frozen=True)
class CyclicField:
    """Delta i executes sigma(omega t + phi(p_i)) along d_hat(p_i) (paper 'Cyclic fields').

    stroke: a ``Stroke``. directions: a ``DirectionField`` or per-tip unit vectors
    ``(n_tips, 2)``. phase: a ``PhaseField`` (or ``(n_tips,)`` rad). frequency: stroke
    cycles per second (Hz), omega = 2 pi frequency. tips: optional subset (local field).
    ramp: seconds over which the amplitude grows linearly from 0 (avoids a jump from the
    neutral pose at t = 0); 0 for none.
    """

    stroke: Stroke
    directions: DirectionField | np.ndarray
    phase: PhaseField | np.ndarray
    frequency: float
    tips: np.ndarray | None = None
    ramp: float = 0.0

    def __post_init__(self):
        if not np.isfinite(self.frequency) or self.frequency <= 0:
            raise ValueError(f"frequency must be > 0 (Hz), got {self.frequency}")
        if not np.isfinite(self.ramp) or self.ramp < 0:
            raise ValueError(f"ramp must be >= 0 (s), got {self.ramp}")
        if not isinstance(self.phase, PhaseField):
            object.__setattr__(self, "phase", PhaseField(self.phase))

    @property
    def omega(self) -> float:
        """Angular frequency (rad/s)."""
        return TWO_PI * self.frequency

    @property
    def period(self) -> float:
        """Stroke period (s)."""
        return 1.0 / self.frequency

    def _directions(self, geometry: ArrayGeometry) -> np.ndarray:
        if isinstance(self.directions, DirectionField):
            return self.directions(geometry)
        d = np.asarray(self.directions, dtype=float)
        if d.shape != (geometry.n_tips, 2):
            raise ValueError(f"directions must be (n_tips, 2), got {d.shape}")
        return d

    def displacement(self, geometry: ArrayGeometry, t) -> np.ndarray:
        """Per-tip displacement at time(s) ``t`` (s, any shape ``(...)``):
        ``(..., n_tips, 3)`` m, array frame."""
        t = np.asarray(t, dtype=float)
        phi = self.phase.values
        if phi.shape != (geometry.n_tips,):
            raise ValueError(f"phase field has {phi.shape[0]} tips, geometry {geometry.n_tips}")
        psi = self.omega * t[..., None] + phi  # (..., n)
        local = self.stroke(psi)  # (..., n, 3): a, c, z
        d = self._directions(geometry)  # (n, 2)
        c = np.stack([-d[:, 1], d[:, 0]], axis=-1)
        xy = local[..., 0:1] * d + local[..., 1:2] * c
        disp = np.concatenate([xy, local[..., 2:3]], axis=-1)
        if self.ramp > 0:
            disp = disp * np.clip(t / self.ramp, 0.0, 1.0)[..., None, None]
        return _confine(disp, tip_mask(self.tips, geometry.n_tips))
