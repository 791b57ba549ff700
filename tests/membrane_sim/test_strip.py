"""Physics check 2: uniaxial strip tests reproduce the fabric's input curves.

A rectangular strip (reference 40 x 10 mm) cut along the warp, the weft and at 45
degrees is pulled to engineering strain eps in homogeneous uniaxial tension: boundary
nodes follow ``x = F X`` with ``F = [[1 + eps, k], [0, l]]`` in the strip frame, where the
lateral stretch ``l`` and shear ``k`` are free global unknowns (so the sides and the grips
carry no lateral or shear traction), interior nodes are free. Forces come from the
simulator's own Warp element routines. The axial tension per unit reference width,
``T = -sum_i f_i . dx_i/deps / (L W)``, must match the model's uniaxial curve
(``FabricModel.uniaxial_tension``; along the warp and weft this is the input fibre curve
itself) within 2 % up to the 70 % strain limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from membrane_sim.fabric import load_fabric
from membrane_sim.mesh import MembraneMesh
from membrane_sim.sim import membrane_forces

LENGTH, WIDTH, NX, NY = 0.04, 0.01, 9, 3


def strip_mesh() -> MembraneMesh:
    gx, gy = np.meshgrid(np.linspace(0, LENGTH, NX), np.linspace(0, WIDTH, NY), indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    idx = np.arange(NX * NY).reshape(NX, NY)
    tris = []
    for i in range(NX - 1):
        for j in range(NY - 1):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            tris += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    return MembraneMesh.from_triangles(xy, np.array(tris))


def strip_tension(fabric, mesh, eps: float, guess: np.ndarray | None, on_axis: bool
                  ) -> tuple[float, np.ndarray]:
    X = mesh.rest_positions[:, :2]
    bnd = mesh.boundary
    inner = np.flatnonzero(~bnd)

    def positions(q):
        k, lat = q[0], q[1]
        F = np.array([[1.0 + eps, k], [0.0, lat]])
        x = X @ F.T
        x[inner] = q[2:].reshape(-1, 2)
        return np.concatenate([x, np.zeros((len(X), 1))], axis=1)

    def residual(q):
        f = membrane_forces(mesh, fabric, positions(q))[0, :, :2]
        # Generalised forces conjugate to k and l on the boundary nodes, and interior balance.
        gk = np.sum(f[bnd, 0] * X[bnd, 1])
        gl = np.sum(f[bnd, 1] * X[bnd, 1])
        return np.concatenate([[gk, gl], f[inner].ravel()]) / (WIDTH * 1.0)

    if guess is None:
        F0 = np.array([[1.0 + eps, 0.0], [0.0, 1.0]])
        guess = np.concatenate([[0.0, 1.0], (X[inner] @ F0.T).ravel()])
    # Tension-only: along a fibre the cross direction may contract at zero cost (a flat
    # valley of equilibria, all with the same axial tension); bounds keep the solver on a
    # sensible part of it.
    # Off-axis there is no such valley and the unbounded Levenberg-Marquardt converges best.
    if on_axis:
        lo = np.full(len(guess), -np.inf)
        hi = np.full(len(guess), np.inf)
        lo[:2], hi[:2] = (-1.0, 0.3), (1.0, 2.0)
        sol = least_squares(residual, np.clip(guess, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                            x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, diff_step=1e-4)
    else:
        sol = least_squares(residual, guess, method="lm", x_scale="jac", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, diff_step=1e-4)
    f = membrane_forces(mesh, fabric, positions(sol.x))[0, :, :2]
    tension = -np.sum(f[bnd, 0] * X[bnd, 0]) / (LENGTH * WIDTH)
    return tension, sol.x


@pytest.mark.parametrize("angle_deg", [0.0, 90.0, 45.0])
def test_strip_reproduces_input_curve(angle_deg):
    base = load_fabric()
    # Strip along the array x axis; the warp at -angle from it.
    fabric = base.with_changes(warp_angle=-np.radians(angle_deg))
    mesh = strip_mesh()
    strains = np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    expected = fabric.uniaxial_tension(strains, np.radians(angle_deg))
    q = None
    for eps, want in zip(strains, expected):
        got, q = strip_tension(fabric, mesh, float(eps), q, on_axis=angle_deg in (0.0, 90.0))
        assert got == pytest.approx(want, rel=0.02, abs=0.02), (
            f"{angle_deg} deg, eps={eps}: simulated {got:.3f} N/m, model {want:.3f} N/m")
    if angle_deg == 0.0:
        np.testing.assert_allclose(expected, base.warp.tension(strains), rtol=1e-6)
    if angle_deg == 90.0:
        np.testing.assert_allclose(expected, base.weft.tension(strains), rtol=1e-6)
