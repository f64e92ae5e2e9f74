"""The DLSM lattice: particles, bonds, volumes, alpha_3D, CSR neighbour lists, particle sets."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dlsm.errors import InputError
from dlsm.geometry.mesh import SceneMesh, boundary_faces


@dataclass
class Lattice:
    """A lattice of particles joined by bonds (i < j). SI units (m, m^2, m^3).

    Attributes
    ----------
    x0: (N, 3) float64 initial particle positions.
    volume: (N,) particle represented volume V' (Eq. 25, or the particle's own cell volume).
    radius: (N,) particle radius.
    spacing: the particle size h the lattice was built with.
    bond_i, bond_j: (B,) particle indices, bond_i < bond_j (int32 where they fit, else int64,
    as nbr_idx and nbr_bond).
    l0: (B,) initial bond lengths; n0: (B, 3) initial unit vectors from i to j. Held as the
    table of their distinct rows and a uint8 code per bond where there are at most
    GEOMETRY_TABLE_MAX_ROWS (a grid lattice has 9; :meth:`geometry`), so that reading n0 or l0
    makes a new array (read only, in effect); :meth:`bond_rows` reads some bonds' rows.
    alpha3d: Eq. 13, sum(l0^2) / V over all bonds, V the total particle volume.
    nbr_ptr: (N + 1,) int64 CSR offsets; nbr_idx: (2B,) neighbour particle; nbr_bond: (2B,) bond.
    region: (N,) int32 physical tag of the 3-D region that holds each particle.
    sets: group name -> sorted int64 particle indices (regions and faces).
    set_area: face group name -> (len(set),) tributary area of each particle on that face, m^2,
        summing to the face's area; set_normal: face group name -> (len(set), 3) outward normal.
    plane_axis: as :attr:`SceneMesh.plane_axis`.
    bond_weight: (B,) factor on each bond's spring constants; None (the paper's lattice) gives 1
        for every bond. A node lattice (:func:`cell_weights`) gives each bond the share of the
        cubic cells it belongs to (1 inside, 1/2 or 1/4 on its surface).
    boundary: "paper" (particles at cell centres, every bond 1) or "cells" (particles on the
        nodes, :func:`regular_lattice`).
    cells: (C, 8) int32 (int64 past 2^31) a node lattice's cubes by their corner particles, corner a = 4 c_x +
        2 c_y + c_z (c in {0, 1}^3, sign vector s = 2 c - 1); pcell: (N, 8) the cube in
        which a particle is corner a, -1 where there is none; cell_fraction: (C,) the solid
        fraction of each cube (1 unless the solid's surface cuts it). Empty for the paper's
        lattice.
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
    bond_weight: np.ndarray | None = None
    boundary: str = "paper"
    cells: np.ndarray | None = None
    pcell: np.ndarray | None = None
    cell_fraction: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._pack_geometry()
        # int32 neighbour and bond lists where they fit: the state shares them (no copy)
        idx = np.int32 if max(self.x0.shape[0], self.nbr_idx.shape[0]) < 2**31 - 1 else np.int64
        for name in ("bond_i", "bond_j", "nbr_idx", "nbr_bond"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=idx))
        if self.bond_weight is None:
            self.bond_weight = np.ones(self.bond_i.shape[0])
        if self.cells is None:
            self.cells = np.zeros((0, 8), dtype=idx)
        if self.pcell is None:
            self.pcell = np.zeros((0, 8), dtype=idx)
        self.cells = np.ascontiguousarray(self.cells, dtype=idx)
        self.pcell = np.ascontiguousarray(self.pcell, dtype=idx)
        if self.cell_fraction is None:
            self.cell_fraction = np.ones(self.cells.shape[0])

    @property
    def n_particles(self) -> int:
        return int(self.x0.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bond_i.shape[0])

    def geometry(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(tab, code): the bond geometry rows (n_x, n_y, n_z, l0), bond b's row tab[code[b]]
        bit for bit, code (B,) uint8; or, for a geometry of more distinct rows than a table
        holds, (the (B, 4) rows themselves, None)."""
        return self.__dict__["_geometry"]

    def bond_rows(self, bonds: np.ndarray) -> np.ndarray:
        """(len(bonds), 4) the rows (n, l0) of the bonds ``bonds`` (indices or a mask)."""
        tab, code = self.geometry()
        return tab[bonds] if code is None else tab[code[bonds]]

    def _pack_geometry(self) -> None:
        """n0 and l0 as they were set into the table and codes of :meth:`geometry`."""
        from dlsm.kernels import step

        d = self.__dict__
        n0, l0 = d.pop("_n0_in"), d.pop("_l0_in")
        n_b = np.shape(l0)[0]
        bits = np.zeros((GEOMETRY_TABLE_MAX_ROWS, 4), dtype=np.uint64)
        code = np.zeros(n_b, dtype=np.uint8)
        t_n, rows = 0, np.empty((min(n_b, GEOMETRY_CHUNK_BONDS), 4))
        for first in range(0, n_b, GEOMETRY_CHUNK_BONDS):  # in chunks: no (B, 4) temporary
            last = min(n_b, first + GEOMETRY_CHUNK_BONDS)
            chunk = rows[:last - first]
            chunk[:, :3] = n0[first:last]
            chunk[:, 3] = l0[first:last]
            t_n = step.geometry_table(chunk.view(np.uint64), GEOMETRY_TABLE_MAX_ROWS, bits, t_n,
                                      code[first:last])
            if t_n < 0:  # more distinct rows than a table holds: every bond its own row
                rows = np.empty((n_b, 4))
                rows[:, :3] = n0
                rows[:, 3] = l0
                d["_geometry"] = (rows, None)
                return
        d["_geometry"] = (bits[:t_n].copy().view(np.float64), code)


# distinct bond-geometry rows a lattice's table holds (uint8 codes); more: every bond its own row
GEOMETRY_TABLE_MAX_ROWS = 127
GEOMETRY_CHUNK_BONDS = 1 << 18  # bonds packed at a time (an 8 MB temporary)


def _geometry_column(cols, key: str):
    """A Lattice property over columns ``cols`` of the bond geometry rows (a new array, or a
    view of the rows where there is no table; set: the lattice's geometry made again). ``key``:
    where the dataclass's __init__ leaves the value for _pack_geometry."""
    def get(self):
        if "_geometry" not in self.__dict__:  # during the dataclass's __init__
            return self.__dict__[key]
        tab, code = self.geometry()
        return tab[:, cols] if code is None else tab[code, cols]

    def put(self, value):
        d = self.__dict__
        packed = "_geometry" in d
        if packed:  # a new n0 or l0: the other one as it is
            tab, code = d.pop("_geometry")
            full = tab if code is None else tab[code]
            d["_n0_in"], d["_l0_in"] = full[:, :3], full[:, 3]
        d[key] = np.asarray(value, dtype=np.float64)
        if packed:
            self._pack_geometry()

    return property(get, put)


Lattice.n0 = _geometry_column(slice(0, 3), "_n0_in")
Lattice.l0 = _geometry_column(3, "_l0_in")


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

    Returns (nbr_ptr (n+1,), nbr_idx (2B,), nbr_bond (2B,)), int64; within a particle the bonds
    where it is i come first, then those where it is j, each in bond order (a stable sort, so
    deterministic).
    """
    b = bond_i.shape[0]
    owner = np.concatenate([bond_i, bond_j])
    other = np.concatenate([bond_j, bond_i])
    bond = np.concatenate([np.arange(b, dtype=np.int64), np.arange(b, dtype=np.int64)])
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=n).astype(np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, other[order], bond[order]


def regular_bonds(ijk: np.ndarray, dims: tuple[int, int, int],
                  periodic_axis: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bonds of the 18-neighbour simple-cubic lattice among the occupied cells ``ijk``.

    ``ijk`` (N, 3) int64 cell indices, sorted in C order of ``dims`` (particle p is the p-th
    occupied cell). Returns (p, q, offset_id) int64: the bond from p along offset
    HALF_OFFSETS_18[offset_id] to q, ordered by (p, offset) — deterministic, no sorting needed.
    Without ``periodic_axis`` q > p always. With it, offsets wrap around that axis (a plane slice
    of a body that does not vary along the axis: its out-of-plane faces are not free surfaces),
    and q < p where a bond wraps.
    """
    nx, ny, nz = (int(d) for d in dims)
    n = ijk.shape[0]
    grid = np.full(nx * ny * nz, -1, dtype=np.int64)
    lin = (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2]
    grid[lin] = np.arange(n, dtype=np.int64)
    nbr = np.full((n, HALF_OFFSETS_18.shape[0]), -1, dtype=np.int64)
    for k, d in enumerate(HALF_OFFSETS_18):
        q = ijk + d
        if periodic_axis is not None:
            q[:, periodic_axis] %= dims[periodic_axis]
        ok = np.all((q >= 0) & (q < np.array([nx, ny, nz])), axis=1)
        qi = np.nonzero(ok)[0]
        lq = (q[qi, 0] * ny + q[qi, 1]) * nz + q[qi, 2]
        nbr[qi, k] = grid[lq]
    p, k = np.nonzero(nbr >= 0)  # row-major: ordered by particle, then offset
    return p.astype(np.int64), nbr[p, k], k.astype(np.int64)


def _corner_view(grid: np.ndarray, c: tuple[int, int, int], periodic_axis: int | None,
                 fill) -> np.ndarray:
    """grid at node o + c for every cube origin o (a grid of nodes read at a cube's corner c):
    rolled by -c, with ``fill`` past the last node of an axis that does not wrap."""
    g = grid
    for a in range(3):
        if c[a]:
            g = np.roll(g, -1, axis=a)
            if a != periodic_axis:  # no cube beyond the last node
                idx = [slice(None)] * 3
                idx[a] = -1
                g = g.copy()
                g[tuple(idx)] = fill
    return g


def cube_solid(ijk: np.ndarray, dims: tuple[int, int, int],
               periodic_axis: int | None = None) -> np.ndarray:
    """(dims) bool: the grid cubes (by origin node) whose 8 corners are all in ``ijk``."""
    dims = tuple(int(d) for d in dims)
    occ = np.zeros(dims, dtype=bool)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    ok = np.ones(dims, dtype=bool)
    for c in np.ndindex(2, 2, 2):
        ok &= _corner_view(occ, c, periodic_axis, False)
    return ok


def cell_weights(ijk: np.ndarray, dims: tuple[int, int, int], bond_p: np.ndarray,
                 offsets: np.ndarray, periodic_axis: int | None = None,
                 fraction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The node lattice's cube shares: particles sit on the nodes ``ijk`` (N, 3) of a grid and
    the solid is made of the grid's cubes, cube o (its origin node) holding the solid fraction
    ``fraction[o]`` (dims-shaped; default 1 for a cube whose 8 corners are all particles, else
    0: :func:`cube_solid`).

    Returns (cubes (N,) the sum of the fractions of the cubes at each particle, 0-8, so its
    volume is cubes / 8 h^3; weight (B,) per bond, given by its particle ``bond_p`` (B,) and the
    index ``offsets`` (B,) into HALF_OFFSETS_18 from it (:func:`regular_bonds`): the sum of the
    fractions of the cubes that hold the bond over the number of cubes that hold it inside the
    solid, 4 for an axial bond and 2 for a face diagonal). Then each cube carries the same
    springs times its fraction, and under uniform strain a whole cube's corner forces are
    -(h^2/4) sigma s (s the corner's sign vector): those of a trilinear element, so the
    lattice's surface particles balance the traction over their tributary faces exactly."""
    dims = tuple(int(d) for d in dims)
    wrap = [a == periodic_axis for a in range(3)]
    frac = (cube_solid(ijk, dims, periodic_axis).astype(float) if fraction is None
            else np.asarray(fraction, dtype=float))
    pad = np.pad(frac, 1)  # pad[o + 1] = frac[o]; out of range reads 0

    def at(o: np.ndarray) -> np.ndarray:
        o = o.copy()
        for a in range(3):
            if wrap[a]:
                o[:, a] %= dims[a]
        return pad[o[:, 0] + 1, o[:, 1] + 1, o[:, 2] + 1]

    cubes = np.zeros(ijk.shape[0])
    for c in np.ndindex(2, 2, 2):  # cubes at a node: origins node - c
        cubes += at(ijk - np.array(c))
    weight = np.zeros(offsets.shape[0])
    p_ijk = ijk[bond_p]
    for k, d in enumerate(HALF_OFFSETS_18):
        sel = np.nonzero(offsets == k)[0]
        if sel.size == 0:
            continue
        choices = [((0,) if d[a] == 1 else (-1,)) if d[a] != 0 else (-1, 0) for a in range(3)]
        count = np.zeros(sel.size)
        for cx in choices[0]:
            for cy in choices[1]:
                for cz in choices[2]:
                    count += at(p_ijk[sel] + np.array([cx, cy, cz]))
        weight[sel] = count / (4.0 if np.count_nonzero(d) == 1 else 2.0)
    return cubes, weight


def cube_tables(ijk: np.ndarray, dims: tuple[int, int, int], periodic_axis: int | None = None,
                fraction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells (C, 8), pcell (N, 8), cell_fraction (C,)) of the particles on the grid nodes
    ``ijk`` (Lattice.cells, Lattice.pcell, Lattice.cell_fraction): every grid cube whose 8
    corners are particles (and whose ``fraction``, dims-shaped, is > 0 where given), in C order
    of its origin."""
    dims = tuple(int(d) for d in dims)
    n = ijk.shape[0]
    grid = np.full(dims, -1, dtype=np.int64)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = np.arange(n)
    allc = np.stack([_corner_view(grid, c, periodic_axis, -1).reshape(-1)
                     for c in np.ndindex(2, 2, 2)], axis=1)
    keep = np.all(allc >= 0, axis=1)
    frac = np.ones(allc.shape[0]) if fraction is None else np.asarray(fraction, dtype=float).reshape(-1)
    keep &= frac > 0.0
    cells = allc[keep]
    pcell = np.full((n, 8), -1, dtype=np.int64)
    for a in range(8):
        pcell[cells[:, a], a] = np.arange(cells.shape[0])
    return cells, pcell, np.ascontiguousarray(frac[keep])


def _window(ijk: np.ndarray, dims: tuple[int, int, int], plane_axis: int | None,
            fraction: np.ndarray | None, fraction_lo=(0, 0, 0)
            ) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray | None]:
    """(ijk, dims, fraction) over the bounding box of the grid nodes ``ijk`` instead of the
    whole grid ``dims``: the same bonds, cubes and weights among those nodes (a neighbour or a
    cube corner outside the box is none of them), in the same order. A plane slice's wrapped
    axis (``plane_axis``) keeps the grid's whole extent, so that its bonds still wrap.
    ``fraction`` holds the cubes from node ``fraction_lo`` on (a part's window of the grid)."""
    dims = tuple(int(d) for d in dims)
    if ijk.shape[0] == 0:
        return ijk, dims, fraction
    lo = ijk.min(axis=0)
    hi = ijk.max(axis=0) + 1
    if fraction is not None:  # the cubes below the first particles too (a part's edge)
        lo = np.minimum(lo, fraction_lo)
    if plane_axis is not None:
        lo[plane_axis], hi[plane_axis] = 0, dims[plane_axis]
    if fraction is not None:
        a, b = lo - np.asarray(fraction_lo), hi - np.asarray(fraction_lo)
        fraction = np.asarray(fraction)[a[0]:b[0], a[1]:b[1], a[2]:b[2]]
    return ijk - lo, tuple(int(v) for v in hi - lo), fraction


def regular_lattice(
    ijk: np.ndarray,
    dims: tuple[int, int, int],
    origin: np.ndarray,
    h: float,
    region: np.ndarray | None = None,
    plane_axis: int | None = None,
    boundary: str = "paper",
    fraction: np.ndarray | None = None,
    fraction_lo=(0, 0, 0),
) -> Lattice:
    """Simple-cubic 18-neighbour lattice on the occupied cells ``ijk`` of a grid.

    boundary "paper": particle p sits at the centre ``origin + (ijk[p] + 0.5) h`` of its cell
    and represents the cell's volume h^3 (m^3), every bond of weight 1. "cells": p sits on the
    grid node ``origin + ijk[p] h``, the solid is the union of the cubes between nodes
    (:func:`cell_weights`): volume (cubes at p) / 8 h^3, bonds weighted by their cubes' share,
    bonds and particles in no cube dropped; ``fraction`` (dims-shaped, by a cube's origin node)
    the solid fraction of each cube where the solid cuts the grid (default: 1 for a cube with
    all 8 corners among ``ijk``, else 0), or of a window of it from node ``fraction_lo`` on
    that spans ``ijk``. Radius h/2. Sets are left empty (the caller adds them).
    With ``plane_axis`` (a slice that is plane in nature, at least 3 cells thick, every column
    full along that axis) the bonds wrap around it: the slice is one period of the infinite
    body, so its out-of-plane faces carry no surface error (plane strain, with u = 0 along the
    axis imposed by the conditions).
    """
    if boundary not in ("paper", "cells"):
        raise InputError(f"lattice boundary must be 'paper' or 'cells', got {boundary!r}")
    ijk = np.ascontiguousarray(ijk, dtype=np.int64)
    if plane_axis is not None and dims[plane_axis] < 3:
        raise InputError(f"a plane slice needs at least 3 particles through its thickness, got "
                         f"{dims[plane_axis]} (particle size {h} m)")
    # the grid's arrays span the particles' bounding box (a part of a grid: its own window, not
    # the whole grid); a plane slice's wrapped axis stays whole
    win_ijk, win_dims, win_fraction = _window(ijk, dims, plane_axis, fraction, fraction_lo)
    bi, bj, off = regular_bonds(win_ijk, win_dims, plane_axis)
    weight = None
    if boundary == "cells":
        cubes, weight = cell_weights(win_ijk, win_dims, bi, off, plane_axis, win_fraction)
        keep = cubes > 0
        if not np.all(keep):  # particles in no cube: drop them and renumber
            new = np.cumsum(keep) - 1
            ok = (weight > 0) & keep[bi] & keep[bj]
            bi, bj, off, weight = new[bi[ok]], new[bj[ok]], off[ok], weight[ok]
            ijk, cubes = ijk[keep], cubes[keep]
            if region is not None:
                region = np.asarray(region)[keep]
        ok = weight > 0
        bi, bj, off, weight = bi[ok], bj[ok], off[ok], weight[ok]
    n = ijk.shape[0]
    shift = 0.0 if boundary == "cells" else 0.5
    x0 = np.asarray(origin, dtype=np.float64)[None, :] + (ijk.astype(np.float64) + shift) * h
    # the 9 stencil directions' exact vectors, lengths and unit vectors, read per bond
    d_tab = HALF_OFFSETS_18.astype(np.float64) * h
    l_tab = np.sqrt(np.einsum("ij,ij->i", d_tab, d_tab))
    n_tab = d_tab / l_tab[:, None]
    swap = bi > bj  # wrapped bonds: keep bond_i < bond_j, the vector still from i to j
    if np.any(swap):
        bi, bj = np.where(swap, bj, bi), np.where(swap, bi, bj)
    l0 = l_tab[off]
    n0 = n_tab[off]
    n0[swap] *= -1.0  # -(d / l) = (-d) / l bit for bit
    volume = np.full(n, h**3, dtype=np.float64) if weight is None else cubes * (h**3 / 8.0)
    wl2 = l0**2 if weight is None else weight * l0**2
    alpha3d = float(np.sum(wl2) / np.sum(volume)) if n else 0.0  # Eq. 13 (weighted bonds)
    ptr, idx, bond = csr_neighbours(n, bi, bj)
    if boundary == "cells":  # the window of the particles kept
        win_ijk, win_dims, win_fraction = _window(ijk, dims, plane_axis, fraction, fraction_lo)
        tables = cube_tables(win_ijk, win_dims, plane_axis, win_fraction)
    else:
        tables = (None, None, None)
    if region is None:
        region = np.ones(n, dtype=np.int32)
    return Lattice(
        x0=x0, volume=volume, radius=np.full(n, 0.5 * h), spacing=float(h),
        bond_i=bi, bond_j=bj, l0=l0, n0=n0, alpha3d=alpha3d,
        nbr_ptr=ptr, nbr_idx=idx, nbr_bond=bond,
        region=np.asarray(region, dtype=np.int32), plane_axis=plane_axis, bond_weight=weight,
        boundary=boundary, cells=tables[0], pcell=tables[1], cell_fraction=tables[2],
    )


def cubic_box_lattice(n: tuple[int, int, int], h: float, boundary: str = "paper",
                      part: tuple[tuple[int, int], ...] | None = None) -> Lattice:
    """The 18-neighbour simple-cubic lattice of n_x x n_y x n_z particles, spacing h.

    boundary "paper": particles at the cell centres of the box [0, n_x h] x ..., volume h^3
    each, every face particle with tributary area h^2. "cells": particles on the nodes of the
    box [0, (n_x - 1) h] x ... (:func:`regular_lattice`), volumes and face areas the cubes' and
    squares' shares (h^2 on a face, h^2 / 2 on an edge, h^2 / 4 at a corner). Both: C order of
    (i, j, k), radius h/2; region "solid" with tag 1 (all particles); face sets "x0", "x1",
    "y0", "y1", "z0", "z1" are the outermost particle layers, each particle with its tributary
    area (they sum to the face's area) and the face's outward unit normal. Exact and
    deterministic. ``part`` ((lo, hi) per axis): only the particles with lo <= (i, j, k) < hi,
    as they are in the whole box (coordinates, bonds among them in the same order, face areas);
    a particle at the part's edge lacks the bonds and cubes that reach outside it.
    """
    n = tuple(int(v) for v in n)
    if len(n) != 3 or min(n) < 1:
        raise InputError(f"cubic_box_lattice: n must be three positive integers, got {n}")
    if not (h > 0 and np.isfinite(h)):
        raise InputError(f"cubic_box_lattice: particle size h must be > 0, got {h}")
    if boundary == "cells" and min(n) < 2:
        raise InputError(f"cubic_box_lattice: a node lattice needs 2 or more particles per axis, got {n}")
    # the nodes of the box, or of the part (clipped to the box) alone, in C order
    lo = np.array([0, 0, 0] if part is None else [max(0, int(a)) for a, _ in part])
    hi = np.array(n if part is None else [min(m, int(b)) for m, (_, b) in zip(n, part)])
    ijk = np.indices(tuple(np.maximum(hi - lo, 0)), dtype=np.int64).reshape(3, -1).T + lo
    lat = regular_lattice(ijk, n, np.zeros(3), h, boundary=boundary)
    lat.sets["solid"] = np.arange(lat.n_particles, dtype=np.int64)
    for axis, name in enumerate("xyz"):
        others = [a for a in range(3) if a != axis]
        for side, last in ((0, 0), (1, n[axis] - 1)):
            ids = np.nonzero(ijk[:, axis] == last)[0].astype(np.int64)
            key = f"{name}{side}"
            lat.sets[key] = ids
            area = np.full(ids.shape[0], h * h)
            if boundary == "cells":  # half a square per in-face axis the particle ends
                for a in others:
                    area[(ijk[ids, a] == 0) | (ijk[ids, a] == n[a] - 1)] *= 0.5
            lat.set_area[key] = area
            normal = np.zeros(3)
            normal[axis] = 1.0 if side else -1.0
            lat.set_normal[key] = np.tile(normal, (ids.shape[0], 1))
    return lat


def cube_spacing(n: int, side_m: float, boundary: str = "cells") -> float:
    """The spacing of n^3 particles filling the cube [0, side_m]^3: side_m / (n - 1) with the
    outer particles on the faces ("cells"), or side_m / n with the particles at the cell
    centres ("paper")."""
    n = int(n)
    return side_m / (n - 1) if boundary == "cells" and n > 1 else side_m / n


def cube_lattice(n: int, side_m: float, boundary: str = "cells") -> Lattice:
    """n^3 particles filling the cube [0, side_m]^3 (:func:`cubic_box_lattice`, spacing
    :func:`cube_spacing`)."""
    return cubic_box_lattice((int(n),) * 3, cube_spacing(n, side_m, boundary), boundary=boundary)


# --- a regular lattice clipped by a scene's tetrahedral mesh ---------------------------------

def _grid_dims(extent: np.ndarray, h: float) -> tuple[int, int, int]:
    """Cells per axis: the extent divided by h, rounded when it is a whole number (to 1e-6)."""
    r = extent / h
    n = np.where(np.abs(r - np.round(r)) < 1e-6, np.round(r), np.ceil(r))
    return tuple(int(max(1, v)) for v in n)


def _tri_normals_outward(points: np.ndarray, tetra: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Area vectors (K, 3) of the triangles, oriented out of the tetrahedron they bound.

    Each triangle is matched to the tetrahedron face with the same three nodes; the normal is
    flipped when it points towards that tetrahedron's fourth node.
    """
    a, b, c = (points[tri[:, k]] for k in range(3))
    area_vec = 0.5 * np.cross(b - a, c - a)
    faces = np.concatenate([tetra[:, [1, 2, 3]], tetra[:, [0, 2, 3]], tetra[:, [0, 1, 3]], tetra[:, [0, 1, 2]]])
    opposite = np.concatenate([tetra[:, 0], tetra[:, 1], tetra[:, 2], tetra[:, 3]])
    n = np.int64(points.shape[0])
    fs = np.sort(faces, axis=1)
    ts = np.sort(tri, axis=1)
    if float(n) ** 3 < 2.0**62:
        fkey = (fs[:, 0] * n + fs[:, 1]) * n + fs[:, 2]
        tkey = (ts[:, 0] * n + ts[:, 1]) * n + ts[:, 2]
    else:  # pragma: no cover - meshes beyond 1.6e6 nodes
        fkey = np.array([hash(tuple(r)) for r in fs]); tkey = np.array([hash(tuple(r)) for r in ts])
    order = np.argsort(fkey, kind="stable")
    pos = np.searchsorted(fkey[order], tkey)
    pos = np.minimum(pos, order.size - 1)
    found = fkey[order][pos] == tkey
    if not np.all(found):
        raise ValueError(f"{int((~found).sum())} boundary triangles bound no tetrahedron")
    d = points[opposite[order][pos]]
    flip = np.einsum("ij,ij->i", d - a, area_vec) > 0
    area_vec[flip] *= -1.0
    return area_vec


def _triangle_samples(points: np.ndarray, tri: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids of a uniform m x m subdivision of each triangle (m from its longest edge, so
    sub-triangles are smaller than ``spacing``). Returns (samples (S,3), weight (S,) area m^2,
    triangle index (S,)); the weights of one triangle sum to its area exactly."""
    a, b, c = (points[tri[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    edge = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                            np.linalg.norm(a - c, axis=1)]), axis=0)
    m_all = np.maximum(1, np.ceil(edge / spacing)).astype(np.int64)
    xs, ws, ts = [], [], []
    for m in np.unique(m_all):
        sel = np.nonzero(m_all == m)[0]
        # barycentric centroids of the m^2 sub-triangles (m(m+1)/2 upward, m(m-1)/2 downward)
        bc = []
        for i in range(m):
            for j in range(m - i):
                bc.append(((i + 1 / 3) / m, (j + 1 / 3) / m))
                if j < m - i - 1:
                    bc.append(((i + 2 / 3) / m, (j + 2 / 3) / m))
        bc = np.array(bc)
        w1, w2 = bc[:, 0], bc[:, 1]
        w0 = 1.0 - w1 - w2
        x = (w0[None, :, None] * a[sel, None, :] + w1[None, :, None] * b[sel, None, :]
             + w2[None, :, None] * c[sel, None, :])
        xs.append(x.reshape(-1, 3))
        ws.append(np.repeat(area[sel] / (m * m), bc.shape[0]))
        ts.append(np.repeat(sel, bc.shape[0]))
    if not xs:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(xs), np.concatenate(ws), np.concatenate(ts)


def _face_samples(points: np.ndarray, tri: np.ndarray, unit: np.ndarray, lo: np.ndarray,
                  h: float, sub: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area samples of a face group's triangles (samples (S,3), area weight (S,), triangle (S,)).

    Triangles whose normal is along a grid axis are sampled on a sub-grid of spacing h/sub
    aligned with the particle cells, so a flat face that covers a particle's cell face gets
    exactly h^2 for that particle (a sample on an edge shared by two triangles counts once).
    Other triangles (curved or sloping faces) use :func:`_triangle_samples` at h/sub. The weights
    are scaled so that they sum to the triangles' area exactly.
    """
    a, b, c = (points[tri[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    axis = np.argmax(np.abs(unit), axis=1)
    aligned = np.abs(unit[np.arange(len(unit)), axis]) > 1.0 - 1e-9
    s = h / sub
    keys, xs_al, ts_al = [], [], []
    for t in np.nonzero(aligned)[0]:
        k = axis[t]
        ia, ib = [d for d in range(3) if d != k]
        P = np.stack([a[t], b[t], c[t]])
        g0 = np.floor((P[:, [ia, ib]].min(axis=0) - lo[[ia, ib]]) / s).astype(np.int64)
        g1 = np.ceil((P[:, [ia, ib]].max(axis=0) - lo[[ia, ib]]) / s).astype(np.int64)
        gi, gj = np.meshgrid(np.arange(g0[0], g1[0]), np.arange(g0[1], g1[1]), indexing="ij")
        gi, gj = gi.ravel(), gj.ravel()
        pa = lo[ia] + (gi + 0.5) * s
        pb = lo[ib] + (gj + 0.5) * s
        # barycentric inside test in the (ia, ib) plane, closed (ties removed below)
        x1, y1 = P[0, ia], P[0, ib]
        d = (P[1, ia] - x1) * (P[2, ib] - y1) - (P[2, ia] - x1) * (P[1, ib] - y1)
        l1 = ((pa - x1) * (P[2, ib] - y1) - (P[2, ia] - x1) * (pb - y1)) / d
        l2 = ((P[1, ia] - x1) * (pb - y1) - (pa - x1) * (P[1, ib] - y1)) / d
        eps = 1e-9
        ok = (l1 >= -eps) & (l2 >= -eps) & (l1 + l2 <= 1 + eps)
        plane = np.round((P[0, k] - lo[k]) / s).astype(np.int64)
        x = np.empty((int(ok.sum()), 3))
        x[:, k] = P[0, k]
        x[:, ia], x[:, ib] = pa[ok], pb[ok]
        keys.append(np.stack([np.full(ok.sum(), k), np.full(ok.sum(), plane), gi[ok], gj[ok]], axis=1))
        xs_al.append(x)
        ts_al.append(np.full(ok.sum(), t))
    xs_list, ws_list, ts_list = [], [], []
    if keys:
        K = np.concatenate(keys)
        _, first = np.unique(K, axis=0, return_index=True)
        first = np.sort(first)
        x_al = np.concatenate(xs_al)[first]
        t_al = np.concatenate(ts_al)[first]
        w_al = np.full(first.size, s * s)
        a_al = area[aligned].sum()
        if w_al.sum() > 0:
            w_al *= a_al / w_al.sum()
        xs_list.append(x_al), ws_list.append(w_al), ts_list.append(t_al)
    other = np.nonzero(~aligned)[0]
    if other.size:
        x_o, w_o, t_o = _triangle_samples(points, tri[other], s)
        xs_list.append(x_o), ws_list.append(w_o), ts_list.append(other[t_o])
    if not xs_list:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(xs_list), np.concatenate(ws_list), np.concatenate(ts_list)


def _line_set(x0: np.ndarray, ends: np.ndarray, h: float) -> np.ndarray:
    """Particles whose cell the segment ``ends`` passes through (perpendicular offset <= h/2 in
    each axis the line does not run along), sorted by index."""
    a, b = ends
    d = b - a
    L = float(np.linalg.norm(d))
    u = d / L
    s = (x0 - a) @ u
    perp = (x0 - a) - s[:, None] * u
    ok = (s >= -0.5 * h) & (s <= L + 0.5 * h) & np.all(np.abs(perp) <= 0.5 * h * (1 + 1e-9), axis=1)
    return np.nonzero(ok)[0].astype(np.int64)


# sub-samples per cube edge for a cut cube's solid fraction; cubes below the smallest fraction
# are left out (corners that would hold next to nothing). Kept small: a floor of 0.05 left out
# the arc's slivers beside the notch root, an error that did not fall with h
# (docs/measurements.md, "Weighted least squares at the cut root")
CUT_SAMPLES = 8
CUT_FRACTION_MIN = 1e-3


def _surface_facets(mesh: SceneMesh) -> tuple[np.ndarray, np.ndarray]:
    """(triangles (F, 3, 3) m, |n|_1 (F,) of their unit normals) of the solid's surface."""
    faces = np.sort(boundary_faces(mesh.tetra), axis=1)  # vertex order: ties between facets break alike
    tri = np.ascontiguousarray(mesh.points[faces], dtype=np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    ok = length > 0
    return np.ascontiguousarray(tri[ok]), np.abs(normal[ok] / length[ok, None]).sum(axis=1)


def _refine_cut_fractions(frac: np.ndarray, inside: np.ndarray,
                          facets: tuple[np.ndarray, np.ndarray], origin: np.ndarray, h: float,
                          m: int, start: np.ndarray) -> None:
    """Replace, in place, the sampled fraction of every cube the surface enters by the sum of
    its sub-cubes' shares of solid under the nearest surface facet's plane
    (geometry.raster.cut_cube_fractions): a count of inside sub-cube centres steps by 1/m along
    a surface nearly parallel to the grid (the notch's root), the planes' shares do not.
    ``frac`` is the window of cubes from cube ``start`` of the grid from ``origin``."""
    from dlsm.geometry.raster import cut_cube_fractions, facet_cubes

    tri, l1_normal = facets
    cdims = np.array(frac.shape, dtype=np.int64)
    cube, fac = facet_cubes(tri, origin, h, cdims, start)
    if cube.size == 0:
        return
    order = np.argsort(cube, kind="stable")
    cube, fac = cube[order], fac[order]
    cubes, first = np.unique(cube, return_index=True)
    ptr = np.append(first, cube.size).astype(np.int64)
    flat_inside = inside.reshape(-1, m ** 3)
    share = cut_cube_fractions(cubes, ptr, fac, tri, l1_normal,
                               np.ascontiguousarray(flat_inside[cubes]), origin, h, cdims, m,
                               start)
    share[share < 1e-9] = 0.0  # a sum of shares at round-off from whole or empty
    share[share > 1.0 - 1e-9] = 1.0
    frac.reshape(-1)[cubes] = share


# sub-cube samples held at once while the cubes are sampled (slabs of cubes along x): 4 M
# (32 MB of owners, about 80 MB with the slab's copies) whatever the lattice's size; every
# process pays it, so it is kept small (a slab costs one pass over the tetrahedra)
SAMPLES_PER_SLAB = 1 << 22


def _sample_cubes(mesh: SceneMesh, origin: np.ndarray, cdims: tuple[int, int, int], h: float,
                  m: int, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(fraction, region) of every cube of the window of cdims cubes per axis from cube
    ``start`` of the grid of size h from ``origin``: the
    solid fraction from its m^3 sub-cube centres (refined where the surface enters it,
    :func:`_refine_cut_fractions`) and the region tag of its first inside sample's
    tetrahedron (0 for none). Sampled by slabs of whole cube layers along x, so that memory
    does not grow with the grid; a window's cubes are the whole grid's bit for bit."""
    from dlsm.geometry.raster import rasterise_tets

    pts = np.ascontiguousarray(mesh.points, dtype=np.float64)
    tets = np.ascontiguousarray(mesh.tetra, dtype=np.int64)
    facets = _surface_facets(mesh)
    frac = np.empty(cdims)
    region = np.empty(cdims, dtype=np.int32)
    layer = cdims[1] * cdims[2] * m ** 3
    step = max(1, SAMPLES_PER_SLAB // layer)
    start = np.asarray(start, dtype=np.int64)
    for i0 in range(0, cdims[0], step):
        nx = min(step, cdims[0] - i0)
        first = start + np.array([i0, 0, 0])  # the slab's first cube in the grid
        sub = rasterise_tets(pts, tets, origin, h / m, nx * m, cdims[1] * m, cdims[2] * m, 1e-9,
                             first * m)
        sub = sub.reshape(nx, m, cdims[1], m, cdims[2], m).transpose(0, 2, 4, 1, 3, 5)
        sub = sub.reshape((nx, cdims[1], cdims[2], m ** 3))
        inside = sub >= 0
        f = inside.mean(axis=-1)
        _refine_cut_fractions(f, inside, facets, origin, h, m, first)
        tet = np.take_along_axis(sub, inside.argmax(axis=-1)[..., None], axis=-1)[..., 0]
        frac[i0:i0 + nx] = f
        region[i0:i0 + nx] = np.where(tet >= 0, mesh.cell_tags[np.maximum(tet, 0)], 0)
    return frac, region


@dataclass(frozen=True)
class GridPart:
    """A rank's part of a lattice's grid (:func:`lattice_grid`): the particles at grid indices
    lo <= ijk < hi of ``ghosted`` ((lo, hi) per axis), those in ``owned`` its own."""

    owned: tuple
    ghosted: tuple


def lattice_grid(mesh: SceneMesh, particle_size_m: float,
                 boundary: str) -> tuple[np.ndarray, tuple[int, int, int]]:
    """(origin (3,) m, dims) of :func:`build_lattice`'s grid: the particle at grid index ijk
    sits at origin + ijk h (the nodes for "cells", the cell centres for "paper"), dims per
    axis."""
    h = float(particle_size_m)
    lo = mesh.points.min(axis=0).astype(np.float64)
    dims = _grid_dims(mesh.points.max(axis=0) - lo, h)
    pa = mesh.plane_axis
    if boundary == "cells":
        origin = lo.copy()
        if pa is not None:
            origin[pa] += 0.5 * h
        return origin, tuple(d if a == pa else d + 1 for a, d in enumerate(dims))
    return lo + 0.5 * h, dims


def _part_range(dims, part: GridPart | None, plane_axis: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) the grid indices of the part's particles (the whole grid without one; a plane
    slice's wrapped axis is never split)."""
    lo, hi = np.zeros(3, dtype=np.int64), np.array(dims, dtype=np.int64)
    if part is not None:
        lo = np.maximum(lo, [int(a) for a, _ in part.ghosted])
        hi = np.minimum(hi, [int(b) for _, b in part.ghosted])
    if plane_axis is not None:
        lo[plane_axis], hi[plane_axis] = 0, dims[plane_axis]
    return lo, hi


def _complete_cells(ijk: np.ndarray, solid: np.ndarray, w_lo: np.ndarray, ndims,
                    pa: int | None) -> np.ndarray:
    """(N,) bool: the node lattice's particles at grid nodes ``ijk`` that have all 18 stencil
    bonds (a bond is there when one of the cubes that hold it is solid; ``solid`` the cubes
    by origin node from ``w_lo``, spanning the origins ijk - 1 to ijk)."""
    pad = np.pad(solid, 1)

    def at(o: np.ndarray) -> np.ndarray:
        o = o - w_lo + 1
        if pa is not None:
            o[:, pa] = (o[:, pa] - 1) % ndims[pa] + 1
        return pad[o[:, 0], o[:, 1], o[:, 2]]

    ok = np.ones(ijk.shape[0], dtype=bool)
    for e in np.concatenate([HALF_OFFSETS_18, -HALF_OFFSETS_18]):
        choices = [(0,) if d == 1 else (-1,) if d == -1 else (-1, 0) for d in e]
        held = np.zeros(ijk.shape[0], dtype=bool)
        for c in np.array(np.meshgrid(*choices, indexing="ij")).reshape(3, -1).T:
            held |= at(ijk + c)
        ok &= held
    return ok


def _complete_cells_occupied(ijk: np.ndarray, occ: np.ndarray, w_lo: np.ndarray, dims,
                             pa: int | None) -> np.ndarray:
    """(N,) bool: the paper lattice's particles at cells ``ijk`` whose 18 stencil neighbours are
    all particles (``occ`` the occupied cells from ``w_lo``, spanning ijk - 1 to ijk + 1)."""
    pad = np.pad(occ, 1)
    ok = np.ones(ijk.shape[0], dtype=bool)
    for e in np.concatenate([HALF_OFFSETS_18, -HALF_OFFSETS_18]):
        q = ijk + e
        if pa is not None:
            q[:, pa] %= dims[pa]
        inside = np.all((q >= 0) & (q < np.asarray(dims)), axis=1)
        o = np.clip(q - w_lo + 1, 0, np.array(pad.shape) - 1)
        ok &= inside & pad[o[:, 0], o[:, 1], o[:, 2]]
    return ok


def _cut_node_lattice(mesh: SceneMesh, h: float,
                      part: GridPart | None = None) -> tuple[Lattice, np.ndarray]:
    """The node lattice of a scene (boundary "cells") and (N,) which of its particles have all
    18 stencil bonds: the grid cubes of size h (:func:`lattice_grid`), each
    with the fraction of its volume inside the solid (CUT_SAMPLES^3 sub-cube centres tested
    against the tetrahedra), the cubes above CUT_FRACTION_MIN kept with all their corners as
    particles (some lie outside the solid: they carry the cut cube's share). A particle takes
    the region of its last cube in corner order (the one below it: the nodes on an interface
    of layers belong to the lower, as a finite element's nodes are placed with it), a cube
    that of its first inside sample. A
    plane slice's periodic axis keeps the cells' count of nodes (its period), and its cubes the
    fraction of the slice's section. With ``part``: the particles of its ghosted box only, from
    the cubes that touch them (no array of the whole grid)."""

    pa = mesh.plane_axis
    m = CUT_SAMPLES
    node_origin, ndims = lattice_grid(mesh, h, "cells")
    cdims = np.array([1 if a == pa else d - 1 for a, d in enumerate(ndims)])  # cubes sampled
    a_lo, a_hi = _part_range(ndims, part, pa)
    # the cubes that touch the part's nodes (origins a_lo - 1 to a_hi - 1); the window of nodes
    # from w_lo holds them by origin
    w_lo = np.maximum(a_lo - 1, 0)
    c_hi = np.minimum(a_hi, cdims)
    if pa is not None:
        w_lo[pa], c_hi[pa] = 0, 1
    # the cubes start at the first node (a slice's at its cells' centres: its section does not
    # vary along the plane axis)
    frac, cube_region = _sample_cubes(mesh, node_origin, tuple(int(v) for v in c_hi - w_lo), h, m,
                                      w_lo)
    frac[frac < CUT_FRACTION_MIN] = 0.0
    if pa is not None:  # the same section all through the slice
        reps = [1, 1, 1]
        reps[pa] = ndims[pa]
        frac, cube_region = np.tile(frac, reps), np.tile(cube_region, reps)
    w_dims = tuple(int(v) for v in a_hi - w_lo)
    fr = np.zeros(w_dims)
    reg = np.zeros(w_dims, dtype=np.int32)
    sl = tuple(slice(0, c) for c in frac.shape)
    fr[sl], reg[sl] = frac, cube_region
    if part is None and not np.any(fr > 0):
        raise InputError(f"scene {mesh.name}: particle size {h} m leaves no grid cube inside the solid")
    # particles: the corners of the kept cubes, each with its first cube's region
    node = np.zeros(w_dims, dtype=bool)
    node_reg = np.zeros(w_dims, dtype=np.int32)
    for c in np.ndindex(2, 2, 2):  # corner 7 last: the cube below wins (a layer's top nodes)
        keep = fr > 0
        sh = np.roll(keep, shift=c, axis=(0, 1, 2))
        rg = np.roll(reg, shift=c, axis=(0, 1, 2))
        for a in range(3):
            if c[a] and a != pa:  # nothing wraps into index 0
                idx = [slice(None)] * 3
                idx[a] = 0
                sh[tuple(idx)] = False
        node |= sh
        node_reg = np.where(sh, rg, node_reg)
    mine = tuple(slice(int(a - w), None) for a, w in zip(a_lo, w_lo))  # the part's nodes
    ijk = np.argwhere(node[mine]).astype(np.int64) + a_lo  # C order
    region = node_reg[mine][node[mine]]
    lat = regular_lattice(ijk, ndims, node_origin, h, region=region, plane_axis=pa,
                          boundary="cells", fraction=fr, fraction_lo=w_lo)
    assert lat.n_particles == ijk.shape[0]  # every node is a corner of a cube the window holds
    return lat, _complete_cells(ijk, fr > 0, w_lo, ndims, pa)


def _clipped_cell_lattice(mesh: SceneMesh, h: float,
                          part: GridPart | None = None) -> tuple[Lattice, np.ndarray]:
    """The paper's lattice of a scene (boundary "paper") and (N,) which of its particles have
    all 18 stencil neighbours: a particle at every cell centre inside a tetrahedron (the first
    containing tetrahedron wins) with that tetrahedron's region tag. With ``part``: the cells
    of its ghosted box only (rasterised with one more layer, for the stencil)."""
    from dlsm.geometry.raster import rasterise_tets

    pa = mesh.plane_axis
    lo = mesh.points.min(axis=0).astype(np.float64)
    _, dims = lattice_grid(mesh, h, "paper")
    a_lo, a_hi = _part_range(dims, part, pa)
    w_lo = np.maximum(a_lo - 1, 0)
    w_hi = np.minimum(a_hi + 1, dims)
    if pa is not None:
        w_lo[pa], w_hi[pa] = 0, dims[pa]
    w_dims = tuple(int(v) for v in w_hi - w_lo)
    owner = rasterise_tets(np.ascontiguousarray(mesh.points, dtype=np.float64),
                           np.ascontiguousarray(mesh.tetra, dtype=np.int64),
                           lo, h, w_dims[0], w_dims[1], w_dims[2], 1e-9, w_lo).reshape(w_dims)
    occ = owner >= 0
    mine = tuple(slice(int(a - w), int(b - w)) for a, b, w in zip(a_lo, a_hi, w_lo))
    cells = np.argwhere(occ[mine]).astype(np.int64)
    if part is None and cells.shape[0] == 0:
        raise InputError(f"scene {mesh.name}: particle size {h} m leaves no particle inside the solid")
    region = mesh.cell_tags[owner[mine][occ[mine]]].astype(np.int32)
    ijk = cells + a_lo
    lat = regular_lattice(ijk, dims, lo, h, region=region, plane_axis=pa)
    return lat, _complete_cells_occupied(ijk, occ, w_lo, dims, pa)


def nearest_lowest(tree, ids: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the nearest of the points ``ids`` in ``tree`` to each of ``xs``, its distance); of
    points at the same distance (bit for bit) the lowest id, whatever points the tree holds
    (a part's tree is a subset of the whole's)."""
    k = min(TIES_HELD, ids.size)
    dist, nearest = tree.query(xs, k=k)
    dist, nearest = dist.reshape(len(xs), k), nearest.reshape(len(xs), k)
    tie = dist == dist[:, :1]
    pid = np.where(tie, ids[np.minimum(nearest, ids.size - 1)], np.iinfo(np.int64).max).min(axis=1)
    return pid, dist[:, 0]


TIES_HELD = 8  # points at one distance a face sample chooses among (at most a cube's 8 corners)


def _face_sets(lat: Lattice, mesh: SceneMesh, complete: np.ndarray, h: float,
               part: GridPart | None) -> None:
    """The 2-D groups' particle sets, tributary areas and normals into ``lat``: each area sample
    of a group's triangles (:func:`_face_samples`) goes to its nearest particle among those
    lacking stencil bonds (a plane slice's out-of-plane faces are none of the lattice's
    surfaces: their sets are empty). A part takes the samples near its particles; its own particles'
    shares are the whole lattice's when no particle beyond the ghosted box can be nearer (an
    InputError where one could: the ghost layers are too thin for that surface)."""
    from scipy.spatial import cKDTree

    lo = mesh.points.min(axis=0)
    outer = np.nonzero(~complete)[0]
    area_vec = _tri_normals_outward(mesh.points, mesh.tetra, mesh.triangles)
    unit = area_vec / np.linalg.norm(area_vec, axis=1)[:, None]
    tree = cKDTree(lat.x0[outer]) if outer.size else None
    if part is not None:
        origin, dims = lattice_grid(mesh, h, lat.boundary)
        g_lo, g_hi = _part_range(dims, part, lat.plane_axis)
        o_lo, o_hi = _part_range(dims, GridPart(part.owned, part.owned), lat.plane_axis)
        # beyond the ghosted box: from these planes on (a side at the grid's edge: nothing)
        below = np.where(g_lo > 0, origin + (g_lo - 1) * h, -np.inf)
        above = np.where(g_hi < np.asarray(dims), origin + g_hi * h, np.inf)
        own_lo, own_hi = origin + o_lo * h - 0.5 * h, origin + (o_hi - 1) * h + 0.5 * h
    for gname, (dim, tag) in mesh.groups.items():
        if dim != 2:
            continue
        tri_ids = np.nonzero(mesh.facet_tags == tag)[0]
        if lat.plane_axis is not None:  # a plane slice's bonds wrap across its out-of-plane faces
            tri_ids = tri_ids[np.abs(unit[tri_ids, lat.plane_axis]) < 1.0 - 1e-9]
        xs, w, t = _face_samples(mesh.points, mesh.triangles[tri_ids], unit[tri_ids], lo, h)
        if part is not None:  # the samples within reach of the part's particles
            near = np.all((xs >= below - 2 * h) & (xs <= above + 2 * h), axis=1)
            xs, w, t = xs[near], w[near], t[near]
        if tree is None or xs.shape[0] == 0:
            lat.sets[gname] = np.zeros(0, dtype=np.int64)
            lat.set_area[gname] = np.zeros(0)
            lat.set_normal[gname] = np.zeros((0, 3))
            continue
        pid, dist = nearest_lowest(tree, outer, xs)
        if part is not None:
            x = lat.x0[pid]
            own = np.all((x >= own_lo) & (x <= own_hi), axis=1)
            reach = np.minimum(np.min(xs - below, axis=1), np.min(above - xs, axis=1))
            if np.any(own & (dist >= reach)):
                raise InputError(f"scene {mesh.name}: a sample of face group {gname} lies "
                                 f"{float(dist[own].max()):.3g} m from its nearest surface "
                                 f"particle, beyond the ghost layers; run on fewer ranks")
        ids, inv = np.unique(pid, return_inverse=True)
        lat.sets[gname] = ids.astype(np.int64)
        lat.set_area[gname] = np.bincount(inv, weights=w, minlength=ids.size)
        nv = np.stack([np.bincount(inv, weights=w * unit[tri_ids[t], k], minlength=ids.size)
                       for k in range(3)], axis=1)
        lat.set_normal[gname] = nv / np.linalg.norm(nv, axis=1)[:, None]


def build_lattice(mesh: SceneMesh, particle_size_m: float, boundary: str = "paper",
                  part: GridPart | None = None) -> Lattice:
    """The default DLSM lattice of a scene: regular simple cubic (18 neighbours), clipped by the
    scene's tetrahedral mesh.

    The grid of cells of size h = ``particle_size_m`` starts at the mesh's bounding-box minimum.
    boundary "paper": a particle sits at every cell centre inside a tetrahedron (first
    containing tetrahedron wins), represents the volume h^3 and takes that tetrahedron's region
    tag. "cells": the node lattice of the grid cubes the solid covers, each with its solid
    fraction (:func:`_cut_node_lattice`). Sets: one per 3-D group
    (particles of that region); one per 2-D group (the boundary particles nearest to the group's
    triangles, sampled finer than h, each with its tributary area, m^2 — the areas sum to the
    group's area exactly — and the area-weighted outward normal); one per monitoring line
    (particles whose cell the line crosses); one per ``mesh.meta["points"]`` entry (the nearest
    particle); of particles at one distance, the lowest index. Deterministic: the same mesh and
    size give the same lattice bit for bit.

    ``part`` (a rank's box of :func:`lattice_grid`): the particles of its ghosted box only, in
    the whole lattice's order, built without an array of the whole grid; its own particles'
    bonds, weights, volumes and sets are the whole lattice's bit for bit, a ghost's only where
    the box holds all it needs (the outermost layer lacks bonds and cubes beyond the box).
    alpha3d is the part's own, and the points sets are left to the caller (the nearest over
    the ranks).
    """
    h = float(particle_size_m)
    if not (np.isfinite(h) and h > 0):
        raise InputError(f"particle size must be a positive length in metres, got {particle_size_m!r}")
    if boundary not in ("paper", "cells"):
        raise InputError(f"lattice boundary must be 'paper' or 'cells', got {boundary!r}")
    if mesh.tetra.shape[0] == 0:
        raise InputError(f"scene {mesh.name}: the mesh has no tetrahedra")
    dims = _grid_dims(mesh.points.max(axis=0) - mesh.points.min(axis=0), h)
    n_cells = dims[0] * dims[1] * dims[2]
    if n_cells > 400_000_000:
        raise InputError(f"--size {h} m gives a grid of {n_cells} cells for scene {mesh.name}: too fine")
    build = _cut_node_lattice if boundary == "cells" else _clipped_cell_lattice
    lat, complete = build(mesh, h, part)
    for gname, (dim, tag) in mesh.groups.items():
        if dim == 3:
            lat.sets[gname] = np.nonzero(lat.region == tag)[0].astype(np.int64)
    _face_sets(lat, mesh, complete, h, part)
    for lname, ends in mesh.lines.items():
        lat.sets[lname] = _line_set(lat.x0, np.asarray(ends, dtype=np.float64), h)
    if part is None:
        from scipy.spatial import cKDTree

        full = cKDTree(lat.x0)
        every = np.arange(lat.n_particles, dtype=np.int64)
        for pname, xyz in mesh.meta.get("points", {}).items():
            p, _ = nearest_lowest(full, every, np.asarray(xyz, dtype=np.float64)[None, :])
            lat.sets[pname] = p.astype(np.int64)
    return lat


def missing_stencil_bonds(lat: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """(particle, offset) pairs of the stencil bonds a particle lacks because its neighbour
    would lie outside the solid: returns (particles (M,), offsets (M, 3) in units of h)."""
    stencil = np.concatenate([HALF_OFFSETS_18, -HALF_OFFSETS_18]).astype(np.int64)
    code = lambda d: (d[:, 0] + 1) * 9 + (d[:, 1] + 1) * 3 + (d[:, 2] + 1)  # noqa: E731
    N = lat.n_particles
    owner = np.repeat(np.arange(N), np.diff(lat.nbr_ptr))
    # bond vectors seen from each end (not x0 differences: wrapped bonds of a plane slice)
    sign = np.where(lat.bond_i[lat.nbr_bond] == owner, 1.0, -1.0)
    vec = sign[:, None] * lat.n0[lat.nbr_bond] * lat.l0[lat.nbr_bond][:, None]
    d = np.rint(vec / lat.spacing).astype(np.int64)
    present = np.zeros((N, 27), dtype=bool)
    present[owner, code(d)] = True
    miss = ~present[:, code(stencil)]
    p, k = np.nonzero(miss)
    return p.astype(np.int64), stencil[k]


_VOIGT = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))


def surface_stress_operators(lat: Lattice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every particle lacking stencil bonds: (indices (S,), A (S,6,6), B (S,6,6)) with
    sigma_missing = (k_n A + k_s B) eps (Voigt xx yy zz xy yz xz, tensor shear components),
    the Eq. 24 share the missing bonds would give under the particle's own strain eps:
    per missing bond (unit n, length l), l^2/(2V') [k_n (n.eps n) n n + k_s sym((eps n - (n.eps n) n) n)]."""
    p, off = missing_stencil_bonds(lat)
    idx, inv = np.unique(p, return_inverse=True)
    A = np.zeros((idx.size, 6, 6))
    Bm = np.zeros((idx.size, 6, 6))
    if idx.size == 0:
        return idx, A, Bm
    l = np.linalg.norm(off, axis=1) * lat.spacing
    n = off / np.linalg.norm(off, axis=1)[:, None]
    w = l**2 / (2.0 * lat.volume[p])
    for c, (a, b) in enumerate(_VOIGT):
        eps = np.zeros((3, 3))
        eps[a, b] = eps[b, a] = 1.0
        en = n @ eps  # (M,3) eps n
        nen = np.einsum("ma,ma->m", en, n)
        shear = en - nen[:, None] * n
        for r, (i, j) in enumerate(_VOIGT):
            normal_part = w * nen * n[:, i] * n[:, j]
            shear_part = w * 0.5 * (shear[:, i] * n[:, j] + shear[:, j] * n[:, i])
            np.add.at(A[:, r, c], inv, normal_part)
            np.add.at(Bm[:, r, c], inv, shear_part)
    return idx, A, Bm


# --- quality report ----------------------------------------------------------------------------

def fabric_tensor(lat: Lattice, bond_weight: np.ndarray | None = None, weight: str = "l2") -> np.ndarray:
    """Normalised second-order fabric sum(c w n (x) n) / sum(c w), w = l0^2 (``"l2"``) or 1
    (``"count"``), c = ``bond_weight`` (default 1 for every bond; see :func:`interior_bond_weight`).

    Isotropic when it equals I / 3.
    """
    c = np.ones(lat.n_bonds) if bond_weight is None else bond_weight
    w = c * (lat.l0**2 if weight == "l2" else 1.0)
    return np.einsum("b,bi,bj->ij", w, lat.n0, lat.n0) / w.sum()


def fabric_tensor4(lat: Lattice, bond_weight: np.ndarray | None = None) -> np.ndarray:
    """Normalised l0^2-weighted fourth-order fabric sum(l^2 n n n n) / sum(l^2), (3,3,3,3).

    Isotropic when it equals (d_ij d_kl + d_ik d_jl + d_il d_jk) / 15 — the condition under
    which Eqs. 12 and 20 (energy matching for an isotropic bond distribution) hold.
    """
    c = np.ones(lat.n_bonds) if bond_weight is None else bond_weight
    w = c * lat.l0**2
    n = lat.n0
    return np.einsum("b,bi,bj,bk,bl->ijkl", w, n, n, n, n) / w.sum()


def isotropic4() -> np.ndarray:
    """(d_ij d_kl + d_ik d_jl + d_il d_jk) / 15, the fourth-order fabric of an isotropic set."""
    d = np.eye(3)
    return (np.einsum("ij,kl->ijkl", d, d) + np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d)) / 15.0


def interior_bond_weight(lat: Lattice) -> np.ndarray:
    """Per-bond weight of the interior particles' fabric: each particle with the full 18
    neighbours owns half of each of its bonds, so a bond counts 0, 1/2 or 1. This is the fabric
    "away from boundaries": the sum over interior particles of their own bond stars."""
    full = (np.diff(lat.nbr_ptr) == 2 * HALF_OFFSETS_18.shape[0]).astype(np.float64)
    return 0.5 * (full[lat.bond_i] + full[lat.bond_j])


@dataclass
class LatticeQuality:
    """Figures of merit of a lattice (SI units; fabric anisotropies are dimensionless)."""

    n_particles: int
    n_bonds: int
    spacing_m: float
    coordination_mean: float
    coordination_min: int
    coordination_max: int
    bond_length_min_m: float
    bond_length_max_m: float
    bond_length_cv: float  # std / mean of l0
    alpha3d_per_m: float
    alpha3d_times_h: float
    fabric2: list  # normalised sum(l^2 n n) / sum(l^2), all bonds
    fabric2_anisotropy: float  # max |F - I/3| / (1/3), all bonds
    fabric2_interior_anisotropy: float
    fabric4_interior_anisotropy: float  # max |F4 - iso4| / max(iso4), interior particles' bonds
    particle_volume_m3: float
    solid_volume_m3: float | None
    volume_ratio: float | None
    n_sets: dict
    boundary: str = "paper"
    cubes: int = 0  # the node lattice's grid cubes, and those the surface cuts (fraction < 1)
    cut_cubes: int = 0
    cut_fraction_min: float | None = None

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    def lines(self) -> list[str]:
        out = [
            f"particles {self.n_particles}, bonds {self.n_bonds}, spacing h = {self.spacing_m:g} m",
            f"coordination mean {self.coordination_mean:.3f}, min {self.coordination_min}, max {self.coordination_max}",
            f"bond length [{self.bond_length_min_m:g}, {self.bond_length_max_m:g}] m, cv {self.bond_length_cv:.4f}",
            f"alpha3d {self.alpha3d_per_m:.6g} 1/m (alpha3d*h = {self.alpha3d_times_h:.4f}, unbounded lattice 15)",
            "fabric sum(l^2 n n)/sum(l^2): " + " ".join(f"{v:.4f}" for v in np.diag(np.array(self.fabric2))),
            f"fabric anisotropy: 2nd order all {self.fabric2_anisotropy:.2e}, interior {self.fabric2_interior_anisotropy:.2e}; "
            f"4th order interior {self.fabric4_interior_anisotropy:.2e}",
        ]
        v = f"particle volume {self.particle_volume_m3:.6g} m^3"
        if self.solid_volume_m3:
            v += f", solid {self.solid_volume_m3:.6g} m^3, ratio {self.volume_ratio:.5f}"
        out.append(v)
        if self.boundary == "cells":
            out.append(f"node lattice: {self.cubes} cubes, {self.cut_cubes} cut by the surface"
                       + (f" (smallest solid fraction {self.cut_fraction_min:.3f})" if self.cut_cubes else ""))
        out.append("sets: " + ", ".join(f"{k} {n}" for k, n in self.n_sets.items()))
        return out


def lattice_quality(lat: Lattice, solid_volume_m3: float | None = None) -> LatticeQuality:
    """Coordination, bond-length spread, fabric isotropy and volume balance of ``lat``."""
    coord = np.diff(lat.nbr_ptr)
    f2 = fabric_tensor(lat)
    ib = interior_bond_weight(lat)
    iso2 = np.eye(3) / 3
    f2i = fabric_tensor(lat, ib) if ib.sum() > 0 else np.full((3, 3), np.nan)
    f4i = fabric_tensor4(lat, ib) if ib.sum() > 0 else np.full((3, 3, 3, 3), np.nan)
    iso4 = isotropic4()
    vol = float(lat.volume.sum())
    return LatticeQuality(
        n_particles=lat.n_particles,
        n_bonds=lat.n_bonds,
        spacing_m=lat.spacing,
        coordination_mean=float(coord.mean()),
        coordination_min=int(coord.min()),
        coordination_max=int(coord.max()),
        bond_length_min_m=float(lat.l0.min()),
        bond_length_max_m=float(lat.l0.max()),
        bond_length_cv=float(lat.l0.std() / lat.l0.mean()),
        alpha3d_per_m=lat.alpha3d,
        alpha3d_times_h=lat.alpha3d * lat.spacing,
        fabric2=f2.tolist(),
        fabric2_anisotropy=float(np.abs(f2 - iso2).max() * 3),
        fabric2_interior_anisotropy=float(np.abs(f2i - iso2).max() * 3),
        fabric4_interior_anisotropy=float(np.abs(f4i - iso4).max() / iso4.max()),
        particle_volume_m3=vol,
        solid_volume_m3=solid_volume_m3,
        volume_ratio=(vol / solid_volume_m3) if solid_volume_m3 else None,
        n_sets={k: int(v.size) for k, v in lat.sets.items()},
        boundary=lat.boundary,
        cubes=int(lat.cells.shape[0]),
        cut_cubes=int(np.count_nonzero(lat.cell_fraction < 1.0)),
        cut_fraction_min=float(lat.cell_fraction.min()) if np.any(lat.cell_fraction < 1.0) else None,
    )
