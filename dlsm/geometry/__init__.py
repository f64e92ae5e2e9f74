"""Scene geometries built with gmsh, shared by the DLSM lattice and the FEM reference.

No dolfinx here: a scene becomes a :class:`dlsm.geometry.mesh.SceneMesh` (plain arrays) that
``reference_fem`` turns into a dolfinx mesh and ``dlsm.lattice`` into a lattice.
"""
