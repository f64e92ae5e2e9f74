"""The DLSM lattice: particles, bonds, volumes, alpha_3D, CSR neighbour lists, particle sets."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dlsm.errors import InputError


@dataclass
class Lattice:
    """A lattice of particles joined by bonds (i < j). SI units (m, m^2, m^3).

    Attributes
    ----------
    x0: (N, 3) float64 initial particle positions.
    volume: (N,) particle represented volume V' (Eq. 25, or the particle's own cell volume).
    radius: (N,) particle radius.
    spacing: the particle size h the lattice was built with.
    bond_i, bond_j: (B,) int64 particle indices, bond_i < bond_j.
    l0: (B,) initial bond lengths; n0: (B, 3) initial unit vectors from i to j.
    alpha3d: Eq. 13, sum(l0^2) / V over all bonds, V the total particle volume.
    nbr_ptr: (N + 1,) int64 CSR offsets; nbr_idx: (2B,) neighbour particle; nbr_bond: (2B,) bond.
    region: (N,) int32 physical tag of the 3-D region that holds each particle.
    sets: group name -> sorted int64 particle indices (regions and faces).
    set_area: face group name -> (len(set),) tributary area of each particle on that face, m^2,
        summing to the face's area; set_normal: face group name -> (len(set), 3) outward normal.
    plane_axis: as :attr:`SceneMesh.plane_axis`.
    """

    x0: np.ndarray
    volume: np.ndarray
    radius: np.ndarray
    spacing: float
    bond_i: np.ndarray
    bond_j: np.ndarray
    l0: np.ndarray
    n0: np.ndarray
    alpha3d: float
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    nbr_bond: np.ndarray
    region: np.ndarray
    sets: dict[str, np.ndarray] = field(default_factory=dict)
    set_area: dict[str, np.ndarray] = field(default_factory=dict)
    set_normal: dict[str, np.ndarray] = field(default_factory=dict)
    plane_axis: int | None = None

    @property
    def n_particles(self) -> int:
        return int(self.x0.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bond_i.shape[0])


# --- regular simple-cubic lattice ------------------------------------------------------------

#: Half of the 18 neighbour offsets (6 face + 12 edge-diagonal), each lexicographically positive,
#: so that with particles in C order of their cell index (i, j, k) the neighbour always has the
#: larger particle index and bond_i < bond_j holds by construction.
HALF_OFFSETS_18 = np.array(
    [
        (1, 0, 0), (0, 1, 0), (0, 0, 1),
        (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
    ],
    dtype=np.int64,
)

#: Analytic alpha_3D (Eq. 13) of the unbounded 18-neighbour simple-cubic lattice, times h:
#: per particle 3 face bonds of length h and 6 edge bonds of length sqrt(2) h, volume h^3,
#: so alpha_3D = (3 h^2 + 6 * 2 h^2) / h^3 = 15 / h.
ALPHA3D_SC18_TIMES_H = 15.0


def csr_neighbours(n: int, bond_i: np.ndarray, bond_j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR neighbour lists of ``n`` particles from bonds (i < j).

    Returns (nbr_ptr (n+1,), nbr_idx (2B,), nbr_bond (2B,)), int64; within a particle the entries
    are ordered by bond index (deterministic: a stable sort).
    """
    b = bond_i.shape[0]
    owner = np.concatenate([bond_i, bond_j])
    other = np.concatenate([bond_j, bond_i])
    bond = np.concatenate([np.arange(b, dtype=np.int64), np.arange(b, dtype=np.int64)])
    # sort by (owner, bond): lexsort's last key is the primary one
    order = np.lexsort((bond, owner))
    counts = np.bincount(owner, minlength=n).astype(np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, other[order].astype(np.int64), bond[order].astype(np.int64)


def regular_bonds(ijk: np.ndarray, dims: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bonds of the 18-neighbour simple-cubic lattice among the occupied cells ``ijk``.

    ``ijk`` (N, 3) int64 cell indices, sorted in C order of ``dims`` (particle p is the p-th
    occupied cell). Returns (bond_i, bond_j, offset_id) int64, bond_i < bond_j, ordered by
    (bond_i, offset) — deterministic, no sorting needed.
    """
    nx, ny, nz = (int(d) for d in dims)
    n = ijk.shape[0]
    grid = np.full(nx * ny * nz, -1, dtype=np.int64)
    lin = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
    grid[lin] = np.arange(n, dtype=np.int64)
    nbr = np.full((n, HALF_OFFSETS_18.shape[0]), -1, dtype=np.int64)
    for k, d in enumerate(HALF_OFFSETS_18):
        q = ijk + d
        ok = np.all((q >= 0) & (q < np.array([nx, ny, nz])), axis=1)
        qi = np.nonzero(ok)[0]
        lq = (q[qi, 0] * ny + q[qi, 1]) * nz + q[qi, 2]
        nbr[qi, k] = grid[lq]
    p, k = np.nonzero(nbr >= 0)  # row-major: ordered by particle, then offset
    return p.astype(np.int64), nbr[p, k], k.astype(np.int64)


def regular_lattice(
    ijk: np.ndarray,
    dims: tuple[int, int, int],
    origin: np.ndarray,
    h: float,
    region: np.ndarray | None = None,
    plane_axis: int | None = None,
) -> Lattice:
    """Simple-cubic 18-neighbour lattice on the occupied cells ``ijk`` of a grid.

    Particle p sits at the centre ``origin + (ijk[p] + 0.5) h`` of its cell and represents the
    cell's volume h^3 (m^3); radius h/2. Sets are left empty (the caller adds them).
    """
    ijk = np.ascontiguousarray(ijk, dtype=np.int64)
    n = ijk.shape[0]
    x0 = np.asarray(origin, dtype=np.float64)[None, :] + (ijk.astype(np.float64) + 0.5) * h
    bi, bj, off = regular_bonds(ijk, dims)
    d = HALF_OFFSETS_18[off].astype(np.float64) * h  # exact bond vectors of the regular lattice
    l0 = np.sqrt(np.einsum("ij,ij->i", d, d))
    n0 = d / l0[:, None]
    volume = np.full(n, h**3, dtype=np.float64)
    alpha3d = float(np.sum(l0**2) / np.sum(volume)) if n else 0.0  # Eq. 13
    ptr, idx, bond = csr_neighbours(n, bi, bj)
    if region is None:
        region = np.ones(n, dtype=np.int32)
    return Lattice(
        x0=x0, volume=volume, radius=np.full(n, 0.5 * h), spacing=float(h),
        bond_i=bi, bond_j=bj, l0=l0, n0=n0, alpha3d=alpha3d,
        nbr_ptr=ptr, nbr_idx=idx, nbr_bond=bond,
        region=np.asarray(region, dtype=np.int32), plane_axis=plane_axis,
    )


def cubic_box_lattice(n: tuple[int, int, int], h: float) -> Lattice:
    """The 18-neighbour simple-cubic lattice filling the box [0, n_x h] x [0, n_y h] x [0, n_z h].

    Particles at the cell centres (C order of (i, j, k)), volume h^3 each, radius h/2; region
    "solid" with tag 1 (all particles); face sets "x0", "x1", "y0", "y1", "z0", "z1" are the
    outermost particle layers, each particle with tributary area h^2 (so they sum to the face's
    area) and the face's outward unit normal. Exact and deterministic.
    """
    n = tuple(int(v) for v in n)
    if len(n) != 3 or min(n) < 1:
        raise InputError(f"cubic_box_lattice: n must be three positive integers, got {n}")
    if not (h > 0 and np.isfinite(h)):
        raise InputError(f"cubic_box_lattice: particle size h must be > 0, got {h}")
    ijk = np.indices(n, dtype=np.int64).reshape(3, -1).T  # C order
    lat = regular_lattice(ijk, n, np.zeros(3), h)
    lat.sets["solid"] = np.arange(lat.n_particles, dtype=np.int64)
    for axis, name in enumerate("xyz"):
        for side, last in ((0, 0), (1, n[axis] - 1)):
            ids = np.nonzero(ijk[:, axis] == last)[0].astype(np.int64)
            key = f"{name}{side}"
            lat.sets[key] = ids
            lat.set_area[key] = np.full(ids.shape[0], h * h)
            normal = np.zeros(3)
            normal[axis] = 1.0 if side else -1.0
            lat.set_normal[key] = np.tile(normal, (ids.shape[0], 1))
    return lat
