"""The in-house Warp membrane simulator of the membrane-coupled delta array.

Modules (import what you need; importing the package itself is light, no Warp):

* ``membrane_sim.fabric`` - ``FabricModel``, ``load_fabric``: orthotropic nonlinear
  tension-only fabric (default nylon-spandex), isotropic linear special case.
* ``membrane_sim.mesh`` - ``MembraneMesh``: triangulation at d/2, d/4, d/8 with lock patches.
* ``membrane_sim.bodies`` - ``RigidObject``: boxes, cylinders, spheres, any triangle mesh.
* ``membrane_sim.kernels`` - the Warp kernels (forces, contact, integration).
* ``membrane_sim.sim`` - ``MembraneArraySim``, ``SimConfig``: the batched scene; implements
  ``control.array.Array``.
* ``membrane_sim.cli`` - ``waves sim`` demo, ``travelling_wave``, ``standard_scene``.
"""

__all__ = ["bodies", "cli", "fabric", "kernels", "mesh", "sim"]
