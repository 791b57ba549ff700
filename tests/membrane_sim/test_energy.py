"""Physics check 5: energy. With damping off the total energy of a free vibration stays
within a bound set by the integrator (and the bound shrinks with the time step); with
damping on it decreases monotonically."""

from __future__ import annotations

import numpy as np

from membrane_sim.fabric import load_fabric
from membrane_sim.sim import MembraneArraySim, SimConfig

SAMPLE = 0.005   # s between energy samples
DURATION = 0.5   # s


def free_vibration(geometry, fabric, substeps=None) -> np.ndarray:
    c = geometry.neutral_tips.mean(axis=0)
    tips = c + (geometry.neutral_tips - c) * np.array([1.15, 1.15, 1.0])
    xy = geometry.lattice_xy
    tips[:, 2] += 0.008 * np.sin(2 * np.pi * xy[:, 0] / 0.3) * np.sin(2 * np.pi * xy[:, 1] / 0.25)
    sim = MembraneArraySim(geometry, fabric, config=SimConfig(substeps=substeps))
    # The sheet is laid through the tips, not at equilibrium: it vibrates (tips held).
    sim.reset(tip_positions=tips)
    energy = []
    for _ in range(int(round(DURATION / SAMPLE))):
        energy.append(sim.energy()[0].sum())
        sim.step(tips[None], SAMPLE)
    return np.asarray(energy), sim.substeps


def test_undamped_energy_drift_is_bounded(geometry):
    fabric = load_fabric().undamped()
    energy, substeps = free_vibration(geometry, fabric)
    deviation = np.abs(energy - energy[0]).max() / energy[0]
    # Stated bound: 1 % of the total energy over 0.5 s at the production time step
    # (symplectic Euler: a bounded O(dt) oscillation, no drift). This includes the
    # default bending impulses (once per physics step): holding the bending force over
    # the substeps instead drifted by +8 % here.
    assert deviation < 0.01, f"energy deviates by {deviation:.2%}"
    # No secular drift: early and late means agree to 0.1 %.
    assert abs(energy[-20:].mean() - energy[:20].mean()) / energy[0] < 0.001
    # It is integrator error: halving the substep shrinks it.
    finer, _ = free_vibration(geometry, fabric, substeps=2 * substeps)
    assert np.abs(finer - finer[0]).max() / finer[0] < 0.75 * deviation


def test_damped_energy_decreases_monotonically(geometry):
    energy, _ = free_vibration(geometry, load_fabric())
    steps = np.diff(energy)
    assert steps.max() < 1e-6 * energy[0], f"energy rose by {steps.max():.3g} J"
    assert energy[-1] < energy[0] - 0.005  # and it really dissipates (J)
