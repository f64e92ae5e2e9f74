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


def _set_size_field(gmsh, formula: str) -> None:
    """Mesh size from a MathEval field of x, y, z (m), used alone (no size from points/boundary)."""
    f = gmsh.model.mesh.field.add("MathEval")
    gmsh.model.mesh.field.setString(f, "F", formula)
    gmsh.model.mesh.field.setAsBackgroundMesh(f)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)


def _add_group(gmsh, dim: int, entities: list[int], tag: int, name: str) -> None:
    if not entities:
        raise RuntimeError(f"scene geometry: no entity found for group {name}")
    gmsh.model.addPhysicalGroup(dim, sorted(entities), tag)
    gmsh.model.setPhysicalName(dim, tag, name)


def notch_plate(
    length_m: float = 0.2,
    width_m: float = 0.1,
    thickness_m: float = 0.01,
    notch_radius_m: float = 0.02,
    mesh_size_m: float = 0.004,
    notch_mesh_size_m: float = 0.001,
) -> SceneMesh:
    """The notch plate of SPEC.md: x along the 200 mm length, y across the 100 mm width, z through
    the 10 mm thickness; a semicircular notch of radius R = 20 mm cut through the thickness into
    the edge y = width, centred at x = length / 2.

    Groups: region "solid"; faces "left" (x = 0, roller u_x = 0), "right" (x = length, traction
    1 MPa in +x), "notch" (the notch's half-cylinder), "bottom" (y = 0), "top" (y = width, both
    sides of the notch), "back" (z = 0), "front" (z = thickness). Line "monitor" from
    (L/2, 0, t/2) to the notch root (L/2, W - R, t/2). ``meta["points"]``: the point restraints
    "pin_origin" (0, 0, 0): u_y = u_z = 0 and "pin_top" (0, 0, t): u_y = 0 (in
    ``meta["point_restraints"]``). A 3-D plate (plane_axis None): the load is in-plane, and
    plane stress is what the 3-D solid gives. Tetrahedra: ``mesh_size_m`` far from the notch,
    graded linearly down to ``notch_mesh_size_m`` on it.
    """
    L = _positive("length_m", length_m)
    W = _positive("width_m", width_m)
    t = _positive("thickness_m", thickness_m)
    R = _positive("notch_radius_m", notch_radius_m)
    hmax = _positive("mesh_size_m", mesh_size_m)
    hmin = min(_positive("notch_mesh_size_m", notch_mesh_size_m), hmax)
    if not (2 * R < L and R < W):
        raise InputError(f"notch_plate: notch radius {R} m does not fit a {L} x {W} m plate")
    tol = 1e-4 * min(t, R)
    with gmsh_session("notch_plate") as gmsh:
        occ = gmsh.model.occ
        box = occ.addBox(0.0, 0.0, 0.0, L, W, t)
        cyl = occ.addCylinder(L / 2, W, 0.0, 0.0, 0.0, t, R)
        out, _ = occ.cut([(3, box)], [(3, cyl)])
        occ.synchronize()
        _add_group(gmsh, 3, [tag for _, tag in out], REGION_TAG0, "solid")
        surfaces = [s for _, s in gmsh.model.getEntities(2)]
        lo, hi = np.zeros(3), np.array([L, W, t])
        planes = {"left": (0, 0), "right": (0, 1), "bottom": (1, 0), "top": (1, 1), "back": (2, 0), "front": (2, 1)}
        used: set[int] = set()
        for k, (gname, (axis, side)) in enumerate(planes.items()):
            flo, fhi = lo.copy(), hi.copy()
            if side == 0:
                fhi[axis] = lo[axis]
            else:
                flo[axis] = hi[axis]
            found = surfaces_by_box(surfaces, flo, fhi, tol)
            used.update(found)
            _add_group(gmsh, 2, found, FACE_TAG0 + k, gname)
        _add_group(gmsh, 2, [s for s in surfaces if s not in used], FACE_TAG0 + len(planes), "notch")
        grade = 0.5  # size grows by 0.5 m per m away from the notch surface
        _set_size_field(
            gmsh,
            f"min({hmax}, {hmin} + {grade} * max(0, sqrt((x-{L/2})^2 + (y-{W})^2) - {R}))",
        )
        _mesh_3d(gmsh, hmax, 0.0)
        return extract_scene_mesh(
            "notch_plate",
            lines={"monitor": np.array([[L / 2, 0.0, t / 2], [L / 2, W - R, t / 2]])},
            meta={
                "length_m": L, "width_m": W, "thickness_m": t, "notch_radius_m": R,
                "notch_centre_m": [L / 2, W, 0.0], "mesh_size_m": hmax, "notch_mesh_size_m": hmin,
                "solid_volume_m3": (L * W - 0.5 * np.pi * R**2) * t,
                "points": {"pin_origin": [0.0, 0.0, 0.0], "pin_top": [0.0, 0.0, t]},
                "point_restraints": {"pin_origin": ["uy", "uz"], "pin_top": ["uy"]},
                "load": {"face": "right", "traction_pa": [1.0e6, 0.0, 0.0]},
                "axes": "x along length, y across width, z through thickness",
            },
        )
