"""The span constraint: keep every commanded pose inside the connected workspace.

Paper section 7 ('Training Environment', closed-form span constraint) and section 4.2
(connected workspace): two neighbouring tips separated at neutral by the lattice vector
``a_e`` (|a_e| = d) and commanded to relative displacement ``delta_e = x_b - x_a`` span

    s_e = |a_e + delta_e| ,

and the membrane between them is admissible when ``s_e <= eta * s_max`` with
``s_max = (1 + eps_max) d`` (66.25 mm for the paper's array, ``ArrayConfig.span_limit``).

Scaling the whole displacement field by ``rho`` scales every ``delta_e`` by ``rho``, so

    s_e(rho)^2 = |a_e|^2 + 2 rho a_e . delta_e + rho^2 |delta_e|^2

is a quadratic in ``rho``. With ``A = |delta_e|^2``, ``B = 2 a_e . delta_e`` and
``C = |a_e|^2 - L^2 < 0`` (``L`` the span limit, which must exceed the pitch so that the
neutral pose is admissible), the admissible set ``{rho : s_e(rho) <= L}`` is an interval
around 0 whose upper end is the largest root

    rho_e = (-B + sqrt(B^2 - 4 A C)) / (2 A)  =  -2 C / (B + sqrt(B^2 - 4 A C)),

(the two forms are used where each is free of cancellation; ``A = 0`` gives no limit). The
field is scaled by ``rho = min(1, min_e rho_e)``: the largest scale in [0, 1] at which no
span exceeds ``L``. This is exact, batched over any leading dimensions and has no
iteration.

Before the span scaling every tip is clamped into its own delta's workspace
(``DeltaKinematics.project``: along the ray toward the neutral tip). The workspace is
star-shaped about the neutral tip, so scaling the clamped displacement by ``rho <= 1``
keeps every tip inside it: the output is safe to execute on both counts.

Non-finite input never passes through: a NaN or infinite tip is replaced by its neutral
position and reported in ``ProjectionResult.clamped``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.kinematics import ArrayGeometry

__all__ = ["ProjectionResult", "SpanProjection"]


@dataclass(frozen=True)
class ProjectionResult:
    """What ``SpanProjection`` sends onward.

    tips: ``(..., n_tips, 3)`` m, array frame: safe to execute (every tip in its delta's
        workspace, every neighbouring span <= the span limit).
    rho: ``(...,)`` in [0, 1]: the displacement scale applied after the workspace clamp
        (1 = unchanged; ``1 - rho`` is the projection deficit).
    clamped: ``(..., n_tips)`` bool: the tip was clamped into its delta's workspace, or
        was non-finite and replaced by its neutral position.
    """

    tips: np.ndarray
    rho: np.ndarray
    clamped: np.ndarray


class SpanProjection:
    """Project commanded tip fields into the connected workspace (paper section 7).

    ``geometry``: the array (``ArrayGeometry``). ``span_limit`` (m): the largest span
    allowed between neighbouring tips; default ``geometry.config.span_limit`` =
    eta * s_max (66.25 mm for the paper). It must exceed the pitch (the neutral span).
    """

    def __init__(self, geometry: ArrayGeometry, *, span_limit: float | None = None):
        self.geometry = geometry
        limit = geometry.config.span_limit if span_limit is None else float(span_limit)
        if not np.isfinite(limit) or limit <= geometry.pitch * (1.0 + 1e-9):
            raise ValueError(
                f"span_limit must exceed the pitch {geometry.pitch * 1e3:.2f} mm (the neutral "
                f"span), got {limit * 1e3 if np.isfinite(limit) else limit} mm"
            )
        self.span_limit = limit
        self._edges = geometry.edges
        self._a = geometry.edge_vectors  # (E, 3) m
        self._neutral = geometry.neutral_tips  # (n_tips, 3) m

    def _check_shape(self, array: np.ndarray, name: str) -> np.ndarray:
        array = np.asarray(array, dtype=float)
        n = self.geometry.n_tips
        if array.ndim < 2 or array.shape[-2:] != (n, 3):
            raise ValueError(f"{name} must have shape (..., {n}, 3) (m, array frame), "
                             f"got {array.shape}")
        return array

    def rho_for(self, displacement: np.ndarray) -> np.ndarray:
        """Largest scale in [0, 1] keeping every span of ``displacement`` within the limit.

        displacement: ``(..., n_tips, 3)`` m, tip displacements from neutral (array frame),
            finite. Returns ``rho (...,)``; exactly 1.0 when the unscaled field is already
            admissible, else the closed-form root of module docstring (< 1).
        """
        disp = self._check_shape(displacement, "displacement")
        if not np.all(np.isfinite(disp)):
            raise ValueError("displacement contains NaN or infinite values")
        lead = disp.shape[:-2]
        if len(self._edges) == 0:
            return np.ones(lead)
        delta = disp[..., self._edges[:, 1], :] - disp[..., self._edges[:, 0], :]  # (..., E, 3)
        a = self._a
        limit_sq = self.span_limit**2
        span_sq = np.sum((a + delta) ** 2, axis=-1)
        admissible = np.all(span_sq <= limit_sq, axis=-1)
        quad_a = np.sum(delta * delta, axis=-1)
        quad_b = 2.0 * np.sum(a * delta, axis=-1)
        quad_c = np.sum(a * a, axis=-1) - limit_sq  # < 0
        root = np.sqrt(quad_b * quad_b - 4.0 * quad_a * quad_c)
        # the branch np.where does not pick may divide by ~0 (inf/overflow): discarded below
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            stable_pos = -2.0 * quad_c / (quad_b + root)  # for B >= 0 (no cancellation)
            stable_neg = (root - quad_b) / (2.0 * quad_a)  # for B < 0
        edge_rho = np.where(quad_b >= 0.0, stable_pos, stable_neg)
        edge_rho = np.where(quad_a > 0.0, edge_rho, np.inf)
        rho = np.clip(np.min(edge_rho, axis=-1), 0.0, 1.0)
        # Guard the last ulp: a rounded root must never let a span exceed the limit, and an
        # inadmissible field must report rho < 1.
        rho = np.where(admissible, 1.0, np.minimum(rho * (1.0 - 8.0 * np.finfo(float).eps),
                                                    np.nextafter(1.0, 0.0)))
        return np.asarray(rho, dtype=float)

    def __call__(self, tips: np.ndarray) -> ProjectionResult:
        """Clamp to the delta workspaces, then scale displacements by rho.

        tips: ``(..., n_tips, 3)`` m, array frame, commanded tip positions.
        """
        tips = self._check_shape(tips, "tips")
        local = self.geometry.to_delta_frame(tips)
        projected, clamped = self.geometry.kinematics.project(local)
        displacement = projected + self.geometry.bases - self._neutral
        rho = self.rho_for(displacement)
        out = self._neutral + rho[..., None, None] * displacement
        return ProjectionResult(tips=out, rho=rho, clamped=np.asarray(clamped, dtype=bool))
