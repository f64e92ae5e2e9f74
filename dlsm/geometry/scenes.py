"""The paper's scenes as gmsh models (OpenCASCADE kernel), meshed into one :class:`SceneMesh`.

Every builder takes its dimensions in metres (paper values as defaults) and a tetrahedral mesh
size, and returns a SceneMesh whose physical groups name every face, region and line that the
scene loads, fixes, measures or stages. The FEM reference meshes from it directly; the DLSM
lattice is clipped by the same tetrahedra (``dlsm.lattice.build_lattice``). No dolfinx here.

Axes: x, y, z; for the dam slices y is vertical (up) and z the out-of-plane axis (plane_axis=2).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dlsm.errors import InputError
from dlsm.geometry.gmsh_model import extract_scene_mesh, gmsh_session, surfaces_by_box
from dlsm.geometry.mesh import SceneMesh

#: physical tag numbering: regions 1.., faces 101..
REGION_TAG0 = 1
FACE_TAG0 = 101


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise InputError(f"scene option {name} must be a positive length in metres, got {value!r}")
    return float(value)


def _mesh_3d(gmsh, size_max: float, size_min: float | None = None) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", size_max)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size_min if size_min is not None else 0.0)
    gmsh.model.mesh.generate(3)


def _box_face_groups(gmsh, lo: np.ndarray, hi: np.ndarray, names: dict[str, tuple[int, int]],
                     tag0: int, tol: float) -> dict[str, int]:
    """Physical 2-D groups for box-aligned planar faces: name -> (axis, side 0/1)."""
    surfaces = [s for _, s in gmsh.model.getEntities(2)]
    tags = {}
    for k, (gname, (axis, side)) in enumerate(names.items()):
        flo, fhi = lo.copy(), hi.copy()
        if side == 0:
            fhi[axis] = lo[axis]
        else:
            flo[axis] = hi[axis]
        found = surfaces_by_box(surfaces, flo, fhi, tol)
        if not found:
            raise RuntimeError(f"scene geometry: no surface found for face group {gname}")
        tags[gname] = gmsh.model.addPhysicalGroup(2, found, tag0 + k)
        gmsh.model.setPhysicalName(2, tags[gname], gname)
    return tags


BOX_FACES = {"x0": (0, 0), "x1": (0, 1), "y0": (1, 0), "y1": (1, 1), "z0": (2, 0), "z1": (2, 1)}


def triaxial_cube(side_m: float = 0.02, mesh_size_m: float | None = None) -> SceneMesh:
    """The triaxial specimen: a cube [0, L]^3, L = ``side_m`` (paper: 20 mm; 10, 20, 40 m for
    the size-effect tests).

    Groups: region "solid" (tag 1); faces "x0", "x1", "y0", "y1", "z0", "z1" (the planes
    x = 0, x = L, ...). Tetrahedra of size ``mesh_size_m`` (default L / 8).
    """
    side = _positive("side_m", side_m)
    h = _positive("mesh_size_m", mesh_size_m) if mesh_size_m is not None else side / 8.0
    with gmsh_session("triaxial_cube") as gmsh:
        vol = gmsh.model.occ.addBox(0.0, 0.0, 0.0, side, side, side)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [vol], REGION_TAG0)
        gmsh.model.setPhysicalName(3, REGION_TAG0, "solid")
        _box_face_groups(gmsh, np.zeros(3), np.full(3, side), BOX_FACES, FACE_TAG0, 1e-4 * side)
        _mesh_3d(gmsh, h)
        return extract_scene_mesh(
            "triaxial_cube",
            meta={"side_m": side, "mesh_size_m": h, "solid_volume_m3": side**3},
        )
