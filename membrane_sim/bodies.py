"""Rigid objects: mass, inertia and surface samples for contact.

Every object is represented for contact by *surface samples*: points in the body frame
(origin at the centre of mass, axes = the shape's own axes), each the centre of a small
sphere of radius ``sample_radius``. Samples lie on the shape shrunk inward by that
radius, so the union of the sample spheres reproduces the shape's outer surface (edges
rounded by ``sample_radius``). Sample spacing is ``clamp(S_e / 5, 2 mm, 8 mm)`` with
``S_e`` the bounding-box edge, fine enough for the smallest (15 mm) objects and for the
membrane's features (21.65 mm triangles, 6-9 mm domes); ``sample_radius`` = 0.6 x the
spacing so neighbouring spheres overlap. Against a flat or gently curved surface (the
fabric) the union of spheres acts as the true face; a convex feature (a 9 mm dome cap,
another object's samples) can settle up to ~0.15 x spacing (about 1.2 mm at 8 mm) into
the ripple between samples. A sphere is one sample of its own radius (exact).

Units: m, kg, kg m^2. Inertia is about the centre of mass, body frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["RigidObject", "sample_spacing"]

MIN_EDGE = 0.005  # m, smallest bounding-box edge accepted
MAX_EDGE = 0.5    # m, largest accepted


def sample_spacing(edge: float) -> float:
    """Surface-sample spacing (m) for an object of bounding-box edge ``edge`` (m)."""
    return float(np.clip(edge / 5.0, 0.002, 0.008))


def _check_edge(name: str, value: float) -> float:
    value = float(value)
    if not (MIN_EDGE <= value <= MAX_EDGE) or not math.isfinite(value):
        raise ValueError(f"{name} must be between {MIN_EDGE * 1e3:g} and {MAX_EDGE * 1e3:g} mm "
                         f"(given in m), got {value!r} m")
    return value


def _mass(volume: float, mass_kg: float | None, density: float | None) -> float:
    if (mass_kg is None) == (density is None):
        raise ValueError("give exactly one of mass_kg (kg) or density (kg/m^3)")
    mass = float(mass_kg) if mass_kg is not None else float(density) * volume
    if not mass > 0 or not math.isfinite(mass):
        raise ValueError(f"object mass must be > 0 kg, got {mass!r}")
    return mass


@dataclass(frozen=True, eq=False)
class RigidObject:
    """A rigid object (SI units, body frame at the centre of mass).

    name: label. kind: "box", "cylinder", "sphere" or "mesh".
    mass: kg. inertia: ``(3, 3)`` kg m^2 about the centre of mass, body frame.
    samples: ``(n_samples, 3)`` m, sample-sphere centres, body frame.
    sample_radius: m. bounding_radius: m, max |sample| + sample_radius.
    size: m, bounding-box edge S_e. half_height: m, lowest point below the centre when
        resting in its default orientation (for placing it on the membrane).
    """

    name: str
    kind: str
    mass: float
    inertia: np.ndarray
    samples: np.ndarray
    sample_radius: float
    size: float
    half_height: float
    extents: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def sample_area(self) -> float:
        """Surface area each sample stands for (m^2): spacing^2; the contact stiffness per
        sample is the pressure stiffness times this, so it does not depend on sampling."""
        return sample_spacing(self.size) ** 2

    @property
    def n_samples(self) -> int:
        return len(self.samples)

    @property
    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.samples, axis=1).max() + self.sample_radius)

    # --- primitives -----------------------------------------------------------------
    @classmethod
    def box(cls, edge_m: float | tuple[float, float, float], *, mass_kg: float | None = None,
            density: float | None = None, name: str = "box") -> "RigidObject":
        """A box of edge ``edge_m`` (m; a cube, or (ex, ey, ez)); mass in kg or density kg/m^3."""
        ext = np.broadcast_to(np.asarray(edge_m, dtype=float), (3,)).copy()
        for e in ext:
            _check_edge("box edge", e)
        mass = _mass(float(np.prod(ext)), mass_kg, density)
        inertia = mass / 12.0 * np.diag([ext[1] ** 2 + ext[2] ** 2, ext[0] ** 2 + ext[2] ** 2,
                                         ext[0] ** 2 + ext[1] ** 2])
        spacing = sample_spacing(float(ext.max()))
        radius = min(0.6 * spacing, 0.45 * float(ext.min()))
        inner = ext / 2.0 - radius
        pts = []
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            nu = max(2, int(math.ceil(2 * inner[u] / spacing)) + 1)
            nv = max(2, int(math.ceil(2 * inner[v] / spacing)) + 1)
            gu, gv = np.meshgrid(np.linspace(-inner[u], inner[u], nu),
                                 np.linspace(-inner[v], inner[v], nv), indexing="ij")
            for sign in (-1.0, 1.0):
                p = np.zeros((gu.size, 3))
                p[:, axis] = sign * inner[axis]
                p[:, u], p[:, v] = gu.ravel(), gv.ravel()
                pts.append(p)
        samples = np.unique(np.round(np.concatenate(pts), 12), axis=0)
        return cls(name=name, kind="box", mass=mass, inertia=inertia, samples=samples,
                   sample_radius=radius, size=float(ext.max()), half_height=float(ext[2] / 2),
                   extents=ext)

    @classmethod
    def cylinder(cls, diameter: float, height: float, *, mass_kg: float | None = None,
                 density: float | None = None, name: str = "cylinder") -> "RigidObject":
        """A cylinder (or disc) with its axis along body z. diameter, height in m."""
        _check_edge("cylinder diameter", diameter)
        if not 0.001 <= height <= MAX_EDGE:
            raise ValueError(f"cylinder height must be between 1 and 500 mm (in m), got {height}")
        R, H = diameter / 2.0, float(height)
        mass = _mass(math.pi * R * R * H, mass_kg, density)
        ixx = mass * (3 * R * R + H * H) / 12.0
        inertia = np.diag([ixx, ixx, 0.5 * mass * R * R])
        spacing = sample_spacing(max(diameter, H))
        radius = min(0.6 * spacing, 0.45 * H, 0.45 * R)
        r_in, h_in = R - radius, H / 2.0 - radius
        pts = [np.array([[0.0, 0.0, h_in], [0.0, 0.0, -h_in]])]
        n_rings = max(1, int(math.ceil(r_in / spacing)))
        for k in range(1, n_rings + 1):
            rr = r_in * k / n_rings
            n = max(6, int(math.ceil(2 * math.pi * rr / spacing)))
            a = 2 * math.pi * np.arange(n) / n
            ring = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=-1)
            for z in (h_in, -h_in):
                pts.append(np.concatenate([ring, np.full((n, 1), z)], axis=1))
        n_side = max(6, int(math.ceil(2 * math.pi * r_in / spacing)))
        n_z = max(2, int(math.ceil(2 * h_in / spacing)) + 1) if h_in > 0 else 1
        a = 2 * math.pi * np.arange(n_side) / n_side
        for z in np.linspace(-h_in, h_in, n_z):
            pts.append(np.stack([r_in * np.cos(a), r_in * np.sin(a), np.full(n_side, z)], -1))
        samples = np.unique(np.round(np.concatenate(pts), 12), axis=0)
        return cls(name=name, kind="cylinder", mass=mass, inertia=inertia, samples=samples,
                   sample_radius=radius, size=float(max(diameter, H)), half_height=H / 2.0,
                   extents=np.array([diameter, diameter, H]))

    @classmethod
    def sphere(cls, diameter: float, *, mass_kg: float | None = None,
               density: float | None = None, name: str = "sphere") -> "RigidObject":
        """A solid sphere of ``diameter`` m: one sample of its own radius (exact contact)."""
        _check_edge("sphere diameter", diameter)
        R = diameter / 2.0
        mass = _mass(4.0 / 3.0 * math.pi * R ** 3, mass_kg, density)
        return cls(name=name, kind="sphere", mass=mass, inertia=np.eye(3) * 0.4 * mass * R * R,
                   samples=np.zeros((1, 3)), sample_radius=R, size=float(diameter),
                   half_height=R, extents=np.full(3, diameter))

    @classmethod
    def from_mesh(cls, mesh, size_m: float, density: float, *, name: str | None = None,
                  seed: int = 0) -> "RigidObject":
        """Any triangle mesh (path to OBJ/STL/PLY or a ``trimesh.Trimesh``), scaled so its
        bounding box's largest edge is ``size_m`` (m), with uniform ``density`` (kg/m^3).

        Non-watertight meshes use their convex hull for volume and inertia. Samples are
        drawn evenly over the surface (``seed`` fixes them) and pushed inward along the
        face normals by the sample radius.
        """
        import trimesh

        if isinstance(mesh, (str, Path)):
            label = Path(mesh).stem
            loaded = trimesh.load(str(mesh), force="mesh")
        else:
            label, loaded = "mesh", mesh.copy()
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise ValueError(f"could not read a triangle mesh from {mesh!r}")
        _check_edge("mesh size", size_m)
        if not density > 0:
            raise ValueError(f"density must be > 0 kg/m^3, got {density!r}")
        extent = float(np.max(loaded.extents))
        loaded.apply_scale(size_m / extent)
        solid = loaded if loaded.is_watertight else loaded.convex_hull
        solid.density = float(density)
        com = np.asarray(solid.center_mass)
        loaded.apply_translation(-com)
        solid.apply_translation(-com)
        mass = float(solid.mass)
        inertia = np.asarray(solid.moment_inertia)
        spacing = sample_spacing(size_m)
        radius = 0.6 * spacing
        count = int(max(32, math.ceil(loaded.area / spacing ** 2)))
        pts, faces = trimesh.sample.sample_surface_even(loaded, count, seed=seed)
        samples = pts - radius * loaded.face_normals[faces]
        # Keep the sampled shape's centre of mass at the origin; clip inward overshoot.
        return cls(name=name or label, kind="mesh", mass=mass, inertia=inertia,
                   samples=np.asarray(samples, dtype=float), sample_radius=radius,
                   size=float(size_m), half_height=float(-loaded.bounds[0, 2]),
                   extents=np.asarray(loaded.extents, dtype=float))
