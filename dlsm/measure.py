"""Boundary measurements (Eqs. 28-31) and line samples of particle fields (SI, tension +).

The triaxial cube: strain along an axis = (mean displacement of the far face set - mean of the
near face set) / L*, L* the effective length = distance between the two faces' particle layers
(Eqs. 28-30); stress = reaction on a face / face area L^2 (Eq. 31).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlsm.errors import InputError
from dlsm.lattice import Lattice
from dlsm.layout import SERIAL


def face_pair(axis: int) -> tuple[str, str]:
    """Names of the near and far face sets along an axis ("x0", "x1") ..."""
    c = "xyz"[axis]
    return f"{c}0", f"{c}1"


def effective_length(lattice: Lattice, axis: int, layout=SERIAL) -> float:
    """L* (m): distance between the mean positions of the two faces' particles along axis (over
    the ranks of a distributed ``layout``, each particle counted by its owner)."""
    a, b = face_pair(axis)
    return (_set_mean(lattice, lattice.x0, b, axis, layout)
            - _set_mean(lattice, lattice.x0, a, axis, layout))


def _set_mean(lattice: Lattice, values: np.ndarray, name: str, axis: int, layout) -> float:
    """The mean of column ``axis`` of a per-particle array over a set's particles, over the
    processes (each particle counted by its owner)."""
    idx = lattice.sets[name]
    if layout.owned is not None:
        idx = idx[layout.owned[idx]]
    x = values[idx, axis]
    return float(layout.sum(float(x.sum())) / layout.sum(float(x.size)))


def face_strains(lattice: Lattice, u: np.ndarray, layout=SERIAL) -> np.ndarray:
    """(3,) boundary strains eps_x, eps_y, eps_z (Eqs. 28-30), tension positive (over the ranks
    of a distributed ``layout``)."""
    eps = np.zeros(3)
    for axis in range(3):
        a, b = face_pair(axis)
        if a not in lattice.sets or b not in lattice.sets:
            raise InputError(f"measure: lattice has no face sets {a!r}/{b!r}")
        du = _set_mean(lattice, u, b, axis, layout) - _set_mean(lattice, u, a, axis, layout)
        eps[axis] = du / effective_length(lattice, axis, layout)
    return eps


def face_area(lattice: Lattice, face: str, layout=SERIAL) -> float:
    """Area of a face set (m^2): the sum of its particles' tributary areas (L^2 for a cube;
    over the ranks of a distributed ``layout``, each particle's by its owner)."""
    if face not in lattice.set_area:
        raise InputError(f"measure: set {face!r} has no tributary areas")
    area = lattice.set_area[face]
    if layout.owned is not None:
        area = area[layout.owned[lattice.sets[face]]]
    return float(layout.sum(float(np.sum(area))))


def face_stress(lattice: Lattice, face: str, reaction_n: np.ndarray, layout=SERIAL) -> np.ndarray:
    """(3,) traction (Pa) the support exerts on a face, reaction / area (Eq. 31; the area over
    the ranks of a distributed ``layout``)."""
    return np.asarray(reaction_n, dtype=float) / face_area(lattice, face, layout)


def reaction(force: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(3,) support reaction on a set: -(sum of net forces) (N); zero on free particles at
    equilibrium, the restraint force on restrained ones."""
    return -np.asarray(force)[idx].sum(axis=0)


def tributary_centroid(lattice: Lattice) -> np.ndarray:
    """(N, 3) the centroid of each particle's share of the solid (m): its position on the
    paper's lattice; on a node lattice the fraction-weighted mean of the centres of its cubes'
    octants at it (x_p - (h/4) s over its cubes), which lies inside the solid for a particle on
    or beyond the surface. A particle's stress is its share's mean: read it there."""
    if lattice.cells.shape[0] == 0:
        return lattice.x0.copy()
    s = np.array(list(np.ndindex(2, 2, 2)), dtype=float) * 2.0 - 1.0
    c = lattice.pcell
    phi = np.where(c >= 0, lattice.cell_fraction[np.maximum(c, 0)], 0.0)  # (N, 8)
    off = -0.25 * lattice.spacing * (phi @ s) / np.maximum(phi.sum(axis=1), 1e-300)[:, None]
    return lattice.x0 + off


def displacement_point(lattice: Lattice) -> np.ndarray:
    """(N, 3) where a particle's displacement is compared with a field (m): its node when one
    of its cubes is whole (the node is a corner of a cube inside the solid, and its
    displacement is the field's there), else its tributary centroid (the nodes of cut cubes
    only can lie outside the solid)."""
    if lattice.cells.shape[0] == 0:
        return lattice.x0.copy()
    c = lattice.pcell
    phi = np.where(c >= 0, lattice.cell_fraction[np.maximum(c, 0)], 0.0)  # (N, 8)
    whole = np.any(phi >= 1.0, axis=1)
    return np.where(whole[:, None], lattice.x0, tributary_centroid(lattice))


def surface_extrapolation(s_near: float, v_near: float, s_next: float, v_next: float,
                          s_surface: float) -> float:
    """The value at a surface point s_surface (along a line) from two samples (s, v) inside,
    linearly: second order for a smooth field (the error ~ curvature x distance^2)."""
    return v_near + (v_near - v_next) * (s_surface - s_near) / (s_near - s_next)


@dataclass
class LineSample:
    """Particle values near a straight line: s (m) arclength of each particle's projection,
    idx the particles, values (len(idx), ...)."""

    s: np.ndarray
    idx: np.ndarray
    values: np.ndarray


def sample_line(x0: np.ndarray, values: np.ndarray, start, end, radius_m: float) -> LineSample:
    """Particles within radius_m (m) of the segment start-end, ordered along it."""
    a = np.asarray(start, dtype=float)
    b = np.asarray(end, dtype=float)
    d = b - a
    L = float(np.linalg.norm(d))
    if L == 0 or radius_m <= 0:
        raise InputError("measure: a line sample needs two distinct end points and radius > 0")
    t = (x0 - a) @ d / L
    dist = np.linalg.norm((x0 - a) - np.outer(t, d / L), axis=1)
    sel = np.nonzero((dist <= radius_m) & (t >= -radius_m) & (t <= L + radius_m))[0]
    order = np.argsort(t[sel], kind="stable")
    sel = sel[order]
    return LineSample(t[sel], sel, np.asarray(values)[sel])
