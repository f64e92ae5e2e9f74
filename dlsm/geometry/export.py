"""Write a SceneMesh for inspection (ParaView, gmsh): .msh, .xdmf, .vtu via meshio."""

from __future__ import annotations

import numpy as np

from dlsm.errors import InputError
from dlsm.geometry.mesh import SceneMesh


def to_meshio(mesh: SceneMesh):
    """The scene as a meshio.Mesh: tetra with cell data "cell_tags", triangles with "facet_tags"
    (both in one "gmsh:physical" field so .msh files keep the groups), field_data = groups."""
    import meshio

    cells = [("tetra", mesh.tetra.astype(np.int64)), ("triangle", mesh.triangles.astype(np.int64))]
    phys = [mesh.cell_tags.astype(np.int32), mesh.facet_tags.astype(np.int32)]
    return meshio.Mesh(
        mesh.points,
        cells,
        cell_data={"gmsh:physical": phys, "gmsh:geometrical": [p.copy() for p in phys]},
        field_data={name: np.array([tag, dim]) for name, (dim, tag) in mesh.groups.items()},
    )


def write_mesh(mesh: SceneMesh, path: str) -> None:
    """Write ``mesh`` to ``path`` (.msh as gmsh 2.2 ASCII, .xdmf, .vtu)."""
    import meshio

    m = to_meshio(mesh)
    if path.endswith(".msh"):
        meshio.write(path, m, file_format="gmsh22", binary=False)
    elif path.endswith((".xdmf", ".vtu")):
        meshio.write(path, m)
    else:
        raise InputError(f"option --export: unknown mesh format of {path!r} (use .msh, .xdmf or .vtu)")
