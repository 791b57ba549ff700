"""Fabric constitutive models for the membrane: orthotropic nonlinear tension-only, or
isotropic linear (the special case used to compare with MuJoCo flex).

All quantities are per unit *reference* (unstretched) area of the sheet, so moduli and
tensions are in N/m (force per unit width of fabric), energies in J/m^2 = N/m.
The sheet is mounted flat at its unstretched length (paper section 'Connected
workspace': "mounted flat at its unstretched length, epsilon = 0").

Orthotropic model (``kind == "orthotropic"``, the default nylon-spandex fabric)
---------------------------------------------------------------------------
Per triangle with deformation gradient ``F`` (3 x 2, current 3-D positions against the
flat 2-D reference), warp direction ``a = (cos phi, sin phi)`` and weft direction
``b = (-sin phi, cos phi)`` in the reference plane (``phi`` = ``warp_angle``, rad, from
the array's +x axis):

* fibre strains (engineering):  ``eps_w = |F a| - 1``,  ``eps_f = |F b| - 1``
* shear: ``gamma = (F a . F b) / (|F a| |F b|)`` (the sine of the change of the
  warp-weft angle from 90 degrees; 0 at rest)
* largest principal strain ``eps_1 = sqrt(lambda_max(F^T F)) - 1``
* strain energy density ``W = Psi_w(eps_w) + Psi_f(eps_f) + g(eps_1) Psi_s(gamma)``.

Fibre tension curves (N/m), tension-only (zero for ``eps <= 0``)::

    T(eps) = E0 eps + (T_lim - E0 eps_lim) (eps / eps_lim)^3,   eps > 0

``E0`` (N/m) is the initial (small-strain) modulus and ``T_lim`` (N/m) the tension at
the strain limit ``eps_lim`` (0.7, paper section 'Materials and Methods'), so the curve
is soft at first and stiffens towards the limit (``T_lim > E0 eps_lim``).
``Psi(eps) = E0 eps^2/2 + (T_lim - E0 eps_lim) eps^4 / (4 eps_lim^3)``.

Shear (bias) response: ``tau(gamma) = G0 gamma + G3 gamma^3`` (N/m), ``Psi_s =
G0 gamma^2/2 + G3 gamma^4/4``. The tension-only rule gates it with
``g(eps_1)``, a C1 smoothstep from 0 at ``eps_1 <= 0`` to 1 at ``eps_1 >=
shear_gate_strain``: a region compressed in every direction (``eps_1 <= 0``, e.g. where
the tips move together) carries no stress at all and is free to wrinkle and sag. The
gate's derivative only ever adds *tension*, along the current principal direction of
stretch (``dg/deps_1 >= 0``; by the envelope theorem ``d eps_1/dF = F n n^T / (1+eps_1)``
with ``n`` the principal direction in the reference plane). A triangle with one fibre
taut, the other slack and a nonzero shear has a small negative principal stress of
order ``tau^2 / T``; this is the only place the model departs from strict tension-field theory.

Isotropic linear model (``kind == "isotropic"``)
-----------------------------------------------
Saint Venant-Kirchhoff in plane stress with Green strain ``E = (F^T F - I)/2``:
``S = T0 I + lam tr(E) I + 2 mu E`` (second Piola-Kirchhoff, N/m), ``W = T0 tr E +
lam (tr E)^2 / 2 + mu E:E``, with ``mu = Et / (2 (1 + nu))``, ``lam = Et nu / (1 - nu^2)``
(``Et``: Young's modulus times thickness, N/m). ``T0`` (N/m) is an optional uniform
pretension. It carries compression (no tension-only rule), like MuJoCo's flex.

Damping and bending (both kinds)
--------------------------------
* Fibre strain-rate damping: the warp and weft tensions gain ``c_d d(eps)/dt``,
  ``c_d`` = ``strain_rate_damping`` in N s/m (viscous, both signs).
* Air/structural drag on every free node: ``-c_air A_node v`` with ``c_air`` =
  ``air_damping`` in N s/m^3 (force per unit area per unit speed).
* Bending: discrete isometric bending (Bergou et al. 2006) on every interior edge with
  bending rigidity ``B`` = ``bending_stiffness`` in N m; constant per-edge stencils,
  linear forces, zero for any flat or affine state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from control.config import ConfigError, Field, asset_path, load_toml, read_section

__all__ = ["FabricModel", "load_fabric", "DEFAULT_FABRIC_FILE", "FiberCurve"]

DEFAULT_FABRIC_FILE = "nylon_spandex_80_20.toml"


@dataclass(frozen=True)
class FiberCurve:
    """One tension-only fibre curve ``T(eps)`` (see module docstring). SI units.

    initial_modulus: E0, N/m. tension_at_limit: T_lim, N/m at ``strain_limit``.
    """

    initial_modulus: float
    tension_at_limit: float
    strain_limit: float

    @property
    def cubic(self) -> float:
        """Coefficient ``k3`` (N/m) of ``k3 eps^3``: ``(T_lim - E0 eps_lim) / eps_lim^3``."""
        return (self.tension_at_limit - self.initial_modulus * self.strain_limit) / (
            self.strain_limit ** 3)

    def tension(self, strain: np.ndarray) -> np.ndarray:
        """T(eps) in N/m; zero where ``strain <= 0`` (tension-only)."""
        e = np.maximum(np.asarray(strain, dtype=float), 0.0)
        return self.initial_modulus * e + self.cubic * e ** 3

    def energy(self, strain: np.ndarray) -> np.ndarray:
        """Psi(eps) in J/m^2 (per unit reference area)."""
        e = np.maximum(np.asarray(strain, dtype=float), 0.0)
        return 0.5 * self.initial_modulus * e ** 2 + 0.25 * self.cubic * e ** 4

    def tangent(self, strain: np.ndarray) -> np.ndarray:
        """dT/deps in N/m."""
        e = np.maximum(np.asarray(strain, dtype=float), 0.0)
        return np.where(np.asarray(strain) > 0, self.initial_modulus + 3 * self.cubic * e ** 2,
                        0.0)


@dataclass(frozen=True)
class FabricModel:
    """A membrane fabric: constitutive law, areal density, damping, bending (SI).

    kind: "orthotropic" (nonlinear, tension-only; the default fabric) or "isotropic"
        (linear Saint Venant-Kirchhoff, carries compression).
    thickness: m (0.4 mm for the paper's fabric; used for the contact skin).
    areal_density: kg/m^2 (0.2 for 200 g/m^2).
    strain_limit: eps_max, fraction (0.7).
    warp_angle: rad, warp direction measured from the array's +x axis.
    warp, weft: FiberCurve (orthotropic only).
    shear_modulus: G0, N/m; shear_cubic: G3, N/m; shear_gate_strain: fraction.
    youngs_modulus_times_thickness: Et, N/m; poisson_ratio: nu; pretension: T0, N/m
        (isotropic only).
    strain_rate_damping: c_d, N s/m. air_damping: c_air, N s/m^3.
    bending_stiffness: B, N m.
    """

    kind: str = "orthotropic"
    thickness: float = 0.0004
    areal_density: float = 0.2
    strain_limit: float = 0.7
    warp_angle: float = 0.0
    warp: FiberCurve = FiberCurve(60.0, 250.0, 0.7)
    weft: FiberCurve = FiberCurve(40.0, 170.0, 0.7)
    shear_modulus: float = 8.0
    shear_cubic: float = 40.0
    shear_gate_strain: float = 0.01
    youngs_modulus_times_thickness: float = 0.0
    poisson_ratio: float = 0.3
    pretension: float = 0.0
    strain_rate_damping: float = 0.02
    air_damping: float = 20.0
    bending_stiffness: float = 5e-6
    source: str = "built-in defaults"

    def __post_init__(self) -> None:
        if self.kind not in ("orthotropic", "isotropic"):
            raise ValueError(f"fabric kind must be 'orthotropic' or 'isotropic', got {self.kind!r}")
        for name in ("thickness", "areal_density", "strain_limit"):
            if not getattr(self, name) > 0:
                raise ValueError(f"fabric {name} must be > 0 (SI), got {getattr(self, name)}")
        for name in ("shear_modulus", "shear_cubic", "strain_rate_damping", "air_damping",
                     "bending_stiffness", "pretension", "youngs_modulus_times_thickness"):
            if getattr(self, name) < 0:
                raise ValueError(f"fabric {name} must be >= 0 (SI), got {getattr(self, name)}")
        if self.kind == "isotropic" and not self.youngs_modulus_times_thickness > 0:
            raise ValueError("isotropic fabric needs youngs_modulus_times_thickness > 0 (N/m)")
        if not -1.0 < self.poisson_ratio < 1.0:
            raise ValueError(f"poisson_ratio must be in (-1, 1), got {self.poisson_ratio}")

    # --- constructors -------------------------------------------------------------
    @classmethod
    def isotropic_linear(cls, youngs_modulus_times_thickness: float, *,
                         poisson_ratio: float = 0.3, pretension: float = 0.0,
                         areal_density: float = 0.2, thickness: float = 0.0004,
                         strain_limit: float = 0.7, strain_rate_damping: float = 0.02,
                         air_damping: float = 20.0, bending_stiffness: float = 0.0
                         ) -> "FabricModel":
        """The isotropic linear (SVK) special case. Et in N/m, T0 in N/m, density kg/m^2."""
        return cls(kind="isotropic", youngs_modulus_times_thickness=youngs_modulus_times_thickness,
                   poisson_ratio=poisson_ratio, pretension=pretension,
                   areal_density=areal_density, thickness=thickness, strain_limit=strain_limit,
                   strain_rate_damping=strain_rate_damping, air_damping=air_damping,
                   bending_stiffness=bending_stiffness, shear_modulus=0.0, shear_cubic=0.0,
                   source="FabricModel.isotropic_linear")

    def with_changes(self, **changes) -> "FabricModel":
        """A copy with some parameters changed (validated again)."""
        return replace(self, **changes)

    def undamped(self) -> "FabricModel":
        """The same fabric with every damping term off (energy-conservation checks)."""
        return replace(self, strain_rate_damping=0.0, air_damping=0.0)

    # --- derived ------------------------------------------------------------------
    @property
    def lame(self) -> tuple[float, float]:
        """(lam, mu) in N/m for the isotropic model (plane stress)."""
        et, nu = self.youngs_modulus_times_thickness, self.poisson_ratio
        return et * nu / (1.0 - nu * nu), et / (2.0 * (1.0 + nu))

    def max_tangent_stiffness(self) -> float:
        """Largest tangent modulus (N/m) the fabric reaches up to 1.1 x the strain limit
        (used for the explicit integrator's stability bound)."""
        e = 1.1 * self.strain_limit
        if self.kind == "isotropic":
            lam, mu = self.lame
            stretch = 1.0 + e
            return (lam + 2 * mu) * (3 * stretch ** 2 - 1) / 2 + self.pretension
        return float(max(self.warp.tangent(e), self.weft.tangent(e)))

    def max_shear_tangent(self) -> float:
        """Shear tangent (N/m) at gamma = 1 (upper bound used for stability)."""
        return self.shear_modulus + 3 * self.shear_cubic

    # --- reference (numpy) evaluation of the constitutive law -----------------------
    def energy_density(self, F: np.ndarray) -> np.ndarray:
        """W (J/m^2) for deformation gradients ``F (..., 3 or 2, 2)`` (reference frame: the
        array's xy axes)."""
        F = np.asarray(F, dtype=float)
        if self.kind == "isotropic":
            C = np.einsum("...ki,...kj->...ij", F, F)
            E = 0.5 * (C - np.eye(2))
            tr = E[..., 0, 0] + E[..., 1, 1]
            lam, mu = self.lame
            return self.pretension * tr + 0.5 * lam * tr ** 2 + mu * np.sum(E * E, axis=(-1, -2))
        a = np.array([math.cos(self.warp_angle), math.sin(self.warp_angle)])
        b = np.array([-math.sin(self.warp_angle), math.cos(self.warp_angle)])
        fa, fb = F @ a, F @ b
        la, lb = np.linalg.norm(fa, axis=-1), np.linalg.norm(fb, axis=-1)
        ea, eb = la - 1.0, lb - 1.0
        gamma = np.sum(fa * fb, axis=-1) / (la * lb)
        C = np.einsum("...ki,...kj->...ij", F, F)
        tr, det = C[..., 0, 0] + C[..., 1, 1], C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] ** 2
        lam_max = 0.5 * (tr + np.sqrt(np.maximum(tr * tr - 4 * det, 0.0)))
        gate = smoothstep((np.sqrt(lam_max) - 1.0) / self.shear_gate_strain)
        psi_s = 0.5 * self.shear_modulus * gamma ** 2 + 0.25 * self.shear_cubic * gamma ** 4
        return self.warp.energy(ea) + self.weft.energy(eb) + gate * psi_s

    def uniaxial_tension(self, strain: np.ndarray, angle: float) -> np.ndarray:
        """Homogeneous uniaxial response (N/m) of a strip cut at ``angle`` (rad, from the
        warp axis) pulled to engineering strain ``strain``, free to contract and shear
        laterally: ``T = dW/d(eps)`` at the lateral state minimising ``W``.

        This is what a tensile tester measures on a strip; along the warp and the weft it
        equals the input fibre curve exactly (the slack cross fibres carry nothing).
        """
        from scipy.optimize import minimize

        strain = np.atleast_1d(np.asarray(strain, dtype=float))
        c, s = math.cos(angle + self.warp_angle), math.sin(angle + self.warp_angle)
        R = np.array([[c, -s], [s, c]])  # strip frame -> array frame

        def w_of(e: float, lateral: np.ndarray) -> float:
            # Strip-frame gradient [[1+e, k], [0, l]] (shear k, lateral stretch l).
            Fs = np.array([[1.0 + e, lateral[1]], [0.0, lateral[0]]])
            Fa = R @ Fs @ R.T  # same map expressed in array-frame coordinates
            return float(self.energy_density(Fa))

        out = np.empty_like(strain)
        guess = np.array([1.0, 0.0])
        for i, e in enumerate(strain):
            res = minimize(lambda q, e=e: w_of(e, q), guess, method="Nelder-Mead",
                           options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000})
            guess = res.x
            h = 1e-6
            out[i] = (w_of(e + h, res.x) - w_of(e - h, res.x)) / (2 * h)
        return out


def smoothstep(u: np.ndarray) -> np.ndarray:
    """C1 ramp: 0 for u <= 0, 3u^2 - 2u^3 on (0, 1), 1 for u >= 1."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


# --- TOML ------------------------------------------------------------------------
_FABRIC = [
    Field("name", "str", "", required=False, default="fabric"),
    Field("kind", "str", "", required=False, default="orthotropic"),
    Field("thickness", "float", "m", low=0.0, high=0.01, low_open=True),
    Field("areal_density", "float", "kg/m^2", low=0.0, high=10.0, low_open=True),
    Field("strain_limit", "float", "fraction", low=0.0, high=10.0, low_open=True),
    Field("warp_angle", "float", "rad", low=-7.0, high=7.0, default=0.0, required=False),
]
_CURVE = [
    Field("initial_modulus", "float", "N/m", low=0.0, high=1e6, low_open=True),
    Field("tension_at_limit", "float", "N/m", low=0.0, high=1e7, low_open=True),
]
_SHEAR = [
    Field("modulus", "float", "N/m", low=0.0, high=1e6),
    Field("cubic", "float", "N/m", low=0.0, high=1e7, default=0.0, required=False),
    Field("gate_strain", "float", "fraction", low=0.0, high=1.0, low_open=True, default=0.01,
          required=False),
]
_ISO = [
    Field("youngs_modulus_times_thickness", "float", "N/m", low=0.0, high=1e7, low_open=True),
    Field("poisson_ratio", "float", "fraction", low=-0.99, high=0.99, default=0.3,
          required=False),
    Field("pretension", "float", "N/m", low=0.0, high=1e6, default=0.0, required=False),
]
_DAMPING = [
    Field("strain_rate", "float", "N s/m", low=0.0, high=1e3),
    Field("air", "float", "N s/m^3", low=0.0, high=1e5),
]
_BENDING = [Field("stiffness", "float", "N m", low=0.0, high=1.0)]


def load_fabric(path: str | Path | None = None) -> FabricModel:
    """Load a fabric TOML (default: ``assets/fabric/nylon_spandex_80_20.toml``).

    Errors name the file, the key and the expected unit (``control.config.ConfigError``).
    """
    table, source = load_toml(asset_path("fabric", DEFAULT_FABRIC_FILE) if path is None
                              else path)
    known = {"fabric", "warp", "weft", "shear", "isotropic", "damping", "bending"}
    extra = sorted(set(table) - known)
    if extra:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(extra)}; expected some of "
                          f"{', '.join(sorted(known))}")
    fab = read_section(table, "fabric", _FABRIC, source=source)
    damp = read_section(table, "damping", _DAMPING, source=source)
    bend = read_section(table, "bending", _BENDING, source=source)
    common = dict(thickness=fab["thickness"], areal_density=fab["areal_density"],
                  strain_limit=fab["strain_limit"], warp_angle=fab["warp_angle"],
                  strain_rate_damping=damp["strain_rate"], air_damping=damp["air"],
                  bending_stiffness=bend["stiffness"], source=source)
    kind = fab["kind"]
    if kind == "isotropic":
        iso = read_section(table, "isotropic", _ISO, source=source)
        return FabricModel(kind="isotropic", shear_modulus=0.0, shear_cubic=0.0, **iso, **common)
    if kind != "orthotropic":
        raise ConfigError(f"{source}: [fabric].kind: expected 'orthotropic' or 'isotropic', "
                          f"got {kind!r}")
    curves = {}
    for name in ("warp", "weft"):
        c = read_section(table, name, _CURVE, source=source)
        lim = fab["strain_limit"]
        if c["tension_at_limit"] < c["initial_modulus"] * lim:
            raise ConfigError(
                f"{source}: [{name}].tension_at_limit: must be >= initial_modulus * "
                f"strain_limit = {c['initial_modulus'] * lim:g} N/m (the curve stiffens)")
        curves[name] = FiberCurve(c["initial_modulus"], c["tension_at_limit"], lim)
    sh = read_section(table, "shear", _SHEAR, source=source)
    return FabricModel(kind="orthotropic", warp=curves["warp"], weft=curves["weft"],
                       shear_modulus=sh["modulus"], shear_cubic=sh["cubic"],
                       shear_gate_strain=sh["gate_strain"], **common)
