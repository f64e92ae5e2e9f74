"""The in-memory mesh description exchanged between geometry, lattice and FEM (metres)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SceneMesh:
    """One scene's solid, as gmsh meshed it, with every named physical group.

    Attributes
    ----------
    name: scene name (``"notch"``, ``"cube"``, ...).
    points: (N, 3) float64 node coordinates, m.
    tetra: (M, 4) int64 node indices of the linear tetrahedra.
    cell_tags: (M,) int32 physical tag of the 3-D region each tetrahedron belongs to.
    triangles: (K, 3) int64 node indices of boundary triangles that belong to a 2-D group.
    facet_tags: (K,) int32 physical tag of each triangle's 2-D group.
    groups: physical group name -> (dim, tag); dim 3 for regions, 2 for faces.
    lines: monitoring line name -> (2, 3) array of its end points, m.
    plane_axis: ``None`` for a 3-D scene; 0, 1 or 2 for a slice that is plane in nature
        (plane strain: displacement along that axis held at zero everywhere, exact for the slice).
    meta: the dimensions and choices the builder used (written to results for the record).
    """

    name: str
    points: np.ndarray
    tetra: np.ndarray
    cell_tags: np.ndarray
    triangles: np.ndarray
    facet_tags: np.ndarray
    groups: dict[str, tuple[int, int]]
    lines: dict[str, np.ndarray] = field(default_factory=dict)
    plane_axis: int | None = None
    meta: dict = field(default_factory=dict)


def boundary_faces(tetra: np.ndarray) -> np.ndarray:
    """(F, 3) node indices of the faces that belong to one tetrahedron only (the solid's
    surface; faces between two tetrahedra, of one region or two, are inside), each in the
    vertex order its tetrahedron gives it."""
    faces = np.concatenate([tetra[:, [1, 2, 3]], tetra[:, [0, 2, 3]], tetra[:, [0, 1, 3]],
                            tetra[:, [0, 1, 2]]])
    _, idx, counts = np.unique(np.sort(faces, axis=1), axis=0, return_index=True,
                               return_counts=True)
    return faces[idx[counts == 1]]
