"""A gmsh session with deterministic meshing, and the extraction of its mesh into a SceneMesh.

Only API calls common to gmsh 4.8 (Debian 12) and 4.13 (Debian 13) are used. Every session is
``gmsh.initialize()`` ... ``gmsh.finalize()`` in a try/finally (see :func:`gmsh_session`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np

from dlsm.geometry.mesh import SceneMesh

TET4 = 4  # gmsh element type: 4-node tetrahedron
TRI3 = 2  # gmsh element type: 3-node triangle


def _set_option(name: str, value: float) -> None:
    """Set a numeric gmsh option, ignoring ones this gmsh version does not know."""
    import gmsh

    try:
        gmsh.option.setNumber(name, value)
    except Exception:  # unknown option in this version: meshing stays deterministic without it
        pass


@contextlib.contextmanager
def gmsh_session(model_name: str) -> Iterator[object]:
    """Initialise gmsh quietly with deterministic settings; always finalise.

    Deterministic: one thread, fixed 2-D (Frontal-Delaunay, 6) and 3-D (Delaunay, 1) algorithms,
    fixed random factor/seed, so the same input gives the same mesh, node for node.
    """
    import gmsh

    gmsh.initialize([], False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        _set_option("General.Verbosity", 1)
        _set_option("General.NumThreads", 1)
        _set_option("Mesh.MaxNumThreads1D", 1)
        _set_option("Mesh.MaxNumThreads2D", 1)
        _set_option("Mesh.MaxNumThreads3D", 1)
        _set_option("Mesh.Algorithm", 6)
        _set_option("Mesh.Algorithm3D", 1)
        _set_option("Mesh.RandomFactor", 1e-9)
        _set_option("Mesh.RandomSeed", 1)
        _set_option("Mesh.Optimize", 1)
        gmsh.model.add(model_name)
        yield gmsh
    finally:
        gmsh.finalize()


def surfaces_by_box(
    surfaces: list[int], lo: np.ndarray, hi: np.ndarray, tol: float
) -> list[int]:
    """Surface tags of ``surfaces`` whose bounding box lies inside [lo - tol, hi + tol]."""
    import gmsh

    out = []
    for s in surfaces:
        b = np.array(gmsh.model.getBoundingBox(2, s))
        if np.all(b[:3] >= lo - tol) and np.all(b[3:] <= hi + tol):
            out.append(s)
    return out


def extract_scene_mesh(
    name: str,
    lines: dict[str, np.ndarray] | None = None,
    plane_axis: int | None = None,
    meta: dict | None = None,
) -> SceneMesh:
    """Read the meshed current gmsh model into a :class:`SceneMesh` (nodes renumbered 0..N-1).

    Tetrahedra come from every 3-D physical group (cell_tags = the group's tag); triangles from
    every 2-D physical group (facet_tags = the group's tag). Groups of other dimensions are not
    exported. Ordering follows gmsh's entity and element order, so it is deterministic.
    """
    import gmsh

    node_tags, coords, _ = gmsh.model.mesh.getNodes(-1, -1, False, False)
    node_tags = np.asarray(node_tags, dtype=np.int64)
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    groups: dict[str, tuple[int, int]] = {}
    tets, ctags, tris, ftags = [], [], [], []
    for dim, tag in sorted(gmsh.model.getPhysicalGroups()):
        gname = gmsh.model.getPhysicalName(dim, tag)
        if dim not in (2, 3):
            continue
        groups[gname] = (int(dim), int(tag))
        etype = TET4 if dim == 3 else TRI3
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
            types, _, enodes = gmsh.model.mesh.getElements(dim, int(ent))
            for t, en in zip(types, enodes):
                if int(t) != etype:
                    continue
                conn = np.asarray(en, dtype=np.int64).reshape(-1, 4 if dim == 3 else 3)
                (tets if dim == 3 else tris).append(conn)
                (ctags if dim == 3 else ftags).append(np.full(conn.shape[0], tag, dtype=np.int32))
    tet = np.concatenate(tets) if tets else np.zeros((0, 4), np.int64)
    tri = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    used = np.unique(np.concatenate([tet.ravel(), tri.ravel()]))
    # map gmsh node tags -> 0..N-1 in increasing tag order
    order = np.argsort(node_tags)
    sorted_tags = node_tags[order]
    keep = order[np.searchsorted(sorted_tags, used)]
    points = coords[keep]
    tet = np.searchsorted(used, tet).astype(np.int64)
    tri = np.searchsorted(used, tri).astype(np.int64)
    return SceneMesh(
        name=name,
        points=points,
        tetra=tet,
        cell_tags=np.concatenate(ctags) if ctags else np.zeros(0, np.int32),
        triangles=tri,
        facet_tags=np.concatenate(ftags) if ftags else np.zeros(0, np.int32),
        groups=groups,
        lines={k: np.asarray(v, dtype=np.float64).reshape(2, 3) for k, v in (lines or {}).items()},
        plane_axis=plane_axis,
        meta=dict(meta or {}),
    )
