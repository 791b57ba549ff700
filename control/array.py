"""The ``Array`` interface: what the controller needs from an array, simulated or real.

The controller (``control.controller``) and every CLI that drives an array talk only to
this interface. ``membrane_sim.sim.MembraneArraySim`` implements it over the Warp
simulator (``n_envs`` batched scenes); ``hardware.array.HardwareArray`` implements it
over the 16 unit controllers (``n_envs == 1``). One kinematics, one projection and one
set of primitives therefore serve simulation and hardware alike.

Conventions: array frame, SI units; tip fields are ``(n_envs, n_tips, 3)`` m.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from control.kinematics import ArrayGeometry

__all__ = ["Array", "ObjectStates"]


@dataclass(frozen=True)
class ObjectStates:
    """Poses of the tracked (or simulated) objects, array frame.

    position: ``(n_envs, n_objects, 3)`` m, object reference point (centre of mass in
        simulation, tag/blob centre on hardware).
    yaw: ``(n_envs, n_objects)`` rad, rotation about +z.
    lost: ``(n_envs, n_objects)`` bool: the object left the array (simulation) or the
        tracker has no current fix (hardware). A lost object's pose is the last one
        known and must not be acted on.
    """

    position: np.ndarray
    yaw: np.ndarray
    lost: np.ndarray

    @property
    def n_objects(self) -> int:
        return int(self.position.shape[1])


class Array(abc.ABC):
    """A membrane-coupled delta array that accepts tip targets and reports objects."""

    geometry: ArrayGeometry

    @property
    @abc.abstractmethod
    def n_envs(self) -> int:
        """Number of independent arrays driven together (1 for hardware)."""

    @abc.abstractmethod
    def command(self, tip_targets: np.ndarray) -> np.ndarray:
        """Send tip targets ``(n_envs, n_tips, 3)`` m, array frame.

        Implementations pass the targets through the span projection and the workspace
        clamp before anything moves (nothing outside the connected workspace is ever
        executed). Returns rho ``(n_envs,)``, the projection scale actually applied
        (1 = sent as commanded).
        """

    @abc.abstractmethod
    def wait(self, duration: float) -> None:
        """Let ``duration`` s pass with the current targets held (the simulator
        integrates; the hardware waits in real time)."""

    @abc.abstractmethod
    def read_tips(self) -> np.ndarray:
        """Measured tip positions ``(n_envs, n_tips, 3)`` m, array frame."""

    @abc.abstractmethod
    def read_objects(self) -> ObjectStates:
        """Current object poses (see ``ObjectStates``)."""

    def stop(self) -> None:  # noqa: B027 - optional hook
        """Stop all motion and hold (hardware: StopCommand to every board)."""

    def neutral_targets(self) -> np.ndarray:
        """``(n_envs, n_tips, 3)`` m: every tip at its neutral pose."""
        return np.broadcast_to(self.geometry.neutral_tips,
                               (self.n_envs,) + self.geometry.neutral_tips.shape).copy()
