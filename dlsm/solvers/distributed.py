"""The explicit engine distributed over MPI ranks by PETSc: each rank owns a box of the grid.

A regular (or clipped) lattice is a structured grid with a mask, so a PETSc DMDA (box stencil,
width 2) partitions it: each rank owns the particles whose grid node lies in its DMDA box and
holds two ghost layers around it. The step is the serial one (dlsm.operations.explicit_step,
the same numba kernels) on the rank's local lattice (owned + ghost particles); after every step
the owners' displacement, velocity and spring constants overwrite the ghosts' (a PETSc
scatter of the owned particles near the box's faces into the ghosts; the DMDA only chose the
boxes and keeps no vectors). Why two layers: an owned particle's force needs the bonds to its
neighbours (ghost layer 1), whose forces need the strain of those neighbours, whose least
squares need their own neighbours (layer 2). Values the rank computes in the ghost layers
themselves are not used (an outer ghost lacks some of its bonds). Reductions (the
unbalanced-force ratio, the time step) run over the owned particles with MPI sums and minima;
results are gathered only when asked for (:func:`gather`). The serial driver
(dlsm.solvers.explicit) does all of it through the state's layout (dlsm.layout; here
:class:`Ranks`): one driver for both.

Scope of this first layout: the explicit quasi-static driver (dlsm.solvers.explicit: load
ramps, displacement controls, the Duncan-Chang schemes, measured sets, fracture, staged
placement) and the relaxation under fixed loads (:func:`relax`); checkpoints per rank. A box
lattice (:func:`box_run`) and a scene's clipped lattice (:func:`lattice_partition`, as
`dlsm run` builds a problem) are built by parts, each rank its owned box and ghosts alone; a
whole lattice that every rank already holds (a verification scene's) is cut
(:func:`local_run`, :func:`solve_cut`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from dataclasses import fields as dataclass_fields

import numpy as np

from dlsm.conditions import Conditions, Load
from dlsm.lattice import Lattice, csr_neighbours
from dlsm.layout import SERIAL, mpi_size
from dlsm.memory import LARGE_BUILD_PARTICLES, load_petsc, release_freed
from dlsm.solvers import explicit
from dlsm.state import EngineSettings, State, new_state

GHOST_LAYERS = 2  # see the module docstring
# what the owners send to the ghosts after every step: u, v and the particle spring constants
EXCHANGED = ("u", "v", "kn_p", "ks_p", "kv_p")


def grid_index(lat: Lattice) -> tuple[np.ndarray, tuple[int, int, int]]:
    """(N, 3) each particle's grid node (i, j, k) and the grid's dimensions: the lattice's
    particles sit on a regular grid of spacing h (at the nodes or the cell centres)."""
    rel = (lat.x0 - lat.x0.min(axis=0)) / lat.spacing
    ijk = np.rint(rel).astype(np.int64)
    if np.max(np.abs(rel - ijk)) > 1e-6:
        raise ValueError("distributed: the lattice is not a regular grid")
    return ijk, tuple(int(d) for d in ijk.max(axis=0) + 1)


@dataclass
class Partition:
    """One rank's share: ``glob`` (n,) the global index of each local particle (sorted), ``owned``
    (n,) bool, the DMDA that chose the boxes (one value per node; no vectors kept), each local
    particle's node offset in the ghosted box (``l_off``), and the ghost exchange: the owned
    particles other ranks hold as ghosts (``send``), the ghosts (``ghost``) and each ghost's slot
    in the ranks' joined send lists (``source``)."""

    comm: object
    da: object
    glob: np.ndarray
    owned: np.ndarray
    send: np.ndarray  # the owned local particles other ranks hold as ghosts (near the box's faces)
    ghost: np.ndarray  # the local particles this rank does not own
    source: np.ndarray  # each ghost -> its owner's send slot (numbered rank by rank)
    l_off: np.ndarray  # local particle -> its node's offset in the ghosted box (PETSc's order)
    n_global: int
    scatters: dict = field(default_factory=dict)  # width -> (Scatter, send Vec, ghost Vec)

    @property
    def rank(self) -> int:
        return self.comm.getRank()

    @property
    def size(self) -> int:
        return self.comm.getSize()


WIDTH = 9  # values exchanged per ghost each step: the EXCHANGED fields, 3 + 3 + 1 + 1 + 1


def grid_partition(dims: tuple[int, int, int], comm=None, plane_axis: int | None = None):
    """The DMDA over a grid of ``dims`` nodes (box stencil, GHOST_LAYERS wide, one value per
    node) on ``comm`` (default PETSc.COMM_WORLD): PETSc chooses each rank's box. A plane slice
    (``plane_axis``, bonds wrapped around it) is not split along that axis, so every rank holds
    whole columns and the wrapped bonds stay within it."""
    PETSc = load_petsc()
    comm = PETSc.COMM_WORLD if comm is None else comm
    release_freed(collective=True, comm=comm)  # every rank of comm: earlier DMDAs and vectors
    procs = [PETSc.DECIDE] * 3
    if plane_axis is not None:
        procs[plane_axis] = 1
    return PETSc.DMDA().create(dim=3, dof=1, sizes=tuple(int(d) for d in dims),
                               proc_sizes=tuple(procs), stencil_width=GHOST_LAYERS,
                               stencil_type=PETSc.DMDA.StencilType.BOX, comm=comm)


def in_box(ijk: np.ndarray, ranges) -> np.ndarray:
    """(n,) bool: the grid nodes ``ijk`` (n, 3) with lo <= ijk[:, a] < hi on every axis of
    ``ranges`` ((lo, hi) per axis, a DMDA's getRanges or getGhostRanges)."""
    inside = np.ones(ijk.shape[0], dtype=bool)
    for a, (lo, hi) in enumerate(ranges):
        inside &= (ijk[:, a] >= lo) & (ijk[:, a] < hi)
    return inside


def box_offset(ijk: np.ndarray, ranges) -> np.ndarray:
    """(n,) int64 each grid node's place in the box ``ranges`` in PETSc's order (x fastest, then
    y, z)."""
    (x0, x1), (y0, y1), (z0, _) = ranges
    return (((ijk[:, 2] - z0) * (y1 - y0) + (ijk[:, 1] - y0)) * (x1 - x0)
            + (ijk[:, 0] - x0)).astype(np.int64)


def _partition(da, ijk: np.ndarray, glob: np.ndarray, n_global: int) -> Partition:
    """The Partition of the local particles at grid nodes ``ijk`` (all inside the DMDA's
    ghosted box) with global indices ``glob``. The owners number their send lists rank by rank
    and the ghosts read their slots once through the DMDA (one value per node); the exchange
    itself moves the send lists only."""
    from mpi4py import MPI

    own, ghosted = da.getRanges(), da.getGhostRanges()
    owned = in_box(ijk, own)
    near = np.zeros(glob.size, dtype=bool)  # within GHOST_LAYERS of a face of the owned box
    for a, (lo, hi) in enumerate(own):
        near |= (ijk[:, a] < lo + GHOST_LAYERS) | (ijk[:, a] >= hi - GHOST_LAYERS)
    send = np.nonzero(owned & near)[0].astype(np.int64)
    ghost = np.nonzero(~owned)[0].astype(np.int64)
    l_off = box_offset(ijk, ghosted)
    comm = da.getComm().tompi4py()
    start = int(comm.exscan(send.size) or 0)
    slots = _values_at_nodes(da, box_offset(ijk[send], own),
                             start + np.arange(send.size, dtype=float), l_off[ghost])
    if comm.allreduce(bool(np.isnan(slots).any()), op=MPI.LOR):  # every rank raises
        raise RuntimeError("distributed: a ghost particle that its owner does not send")
    return Partition(da.getComm(), da, glob, owned, send, ghost, np.rint(slots).astype(np.int64),
                     l_off, n_global)


def _values_at_nodes(da, own_off: np.ndarray, values: np.ndarray,
                     read_off: np.ndarray) -> np.ndarray:
    """The values (float64) the ranks put at the owned-box offsets ``own_off`` of the DMDA
    ``da`` (one value per node), read at this rank's ghosted-box offsets ``read_off``; NaN
    where nothing was put. The two vectors live for this call only. Collective."""
    gvec, lvec = da.createGlobalVec(), da.createLocalVec()
    g = gvec.getArray()
    g[:] = np.nan
    g[own_off] = values
    da.globalToLocal(gvec, lvec)
    out = lvec.getArray(readonly=True)[read_off].copy()
    gvec.destroy()
    lvec.destroy()
    return out


def partition(lat: Lattice, comm=None) -> Partition:
    """The DMDA partition of the whole lattice ``lat``'s grid (every rank holds ``lat``): this
    rank's particles are those in its ghosted box."""
    ijk, dims = grid_index(lat)
    da = grid_partition(dims, comm, plane_axis=lat.plane_axis)
    glob = np.nonzero(in_box(ijk, da.getGhostRanges()))[0].astype(np.int64)
    return _partition(da, ijk[glob], glob, lat.n_particles)


def box_partition(n: tuple[int, int, int], h: float, boundary: str = "paper",
                  comm=None) -> tuple[Lattice, Partition]:
    """This rank's part of the box lattice dlsm.lattice.cubic_box_lattice(n, h, boundary),
    built alone (never the whole lattice; its alpha3d the whole's), and its Partition."""
    from dlsm.lattice import cubic_box_lattice

    da = grid_partition(n, comm)
    lat = cubic_box_lattice(n, h, boundary, part=da.getGhostRanges())
    if lat.n_particles >= LARGE_BUILD_PARTICLES:  # the whole grid's index arrays
        release_freed()
    ijk, _ = grid_index(lat)
    ijk += np.array([lo for lo, _ in da.getGhostRanges()])  # the part's first node
    glob = (ijk[:, 0] * n[1] + ijk[:, 1]) * n[2] + ijk[:, 2]
    part = _partition(da, ijk, glob, int(np.prod(n)))
    lat.alpha3d = _whole_alpha3d(lat, part)
    return lat, part


def lattice_partition(mesh, h: float, boundary: str, comm=None) -> tuple[Lattice, Partition]:
    """This rank's part of the scene lattice dlsm.lattice.build_lattice(mesh, h, boundary),
    built alone (never the whole lattice: dlsm.lattice.GridPart), and its Partition. A
    particle's global index is its grid node's (C order: the whole lattice's order, with
    gaps). The points sets are the nearest particle over the ranks. An InputError of any
    rank's build is raised by every rank, as is a rank's box that holds no particle."""
    from dlsm.errors import InputError
    from dlsm.lattice import GridPart, build_lattice, lattice_grid

    origin, dims = lattice_grid(mesh, h, boundary)
    da = grid_partition(dims, comm, plane_axis=mesh.plane_axis)
    part = GridPart(tuple(da.getRanges()), tuple(da.getGhostRanges()))
    comm = da.getComm().tompi4py()
    msg, lat = None, None
    try:
        lat = build_lattice(mesh, h, boundary, part=part)
        if not np.any(in_box(_grid_ijk(lat, origin), part.owned)):
            msg = (f"scene {mesh.name}: rank {comm.rank}'s box of the grid holds no particle "
                   f"of the solid; run on fewer ranks")
    except InputError as e:
        msg = str(e)
    msg = first_message(comm, msg)
    if msg is not None:
        raise InputError(msg)
    if lat.n_particles >= LARGE_BUILD_PARTICLES:
        release_freed()
    ijk = _grid_ijk(lat, origin)
    glob = np.ravel_multi_index(tuple(ijk.T), dims).astype(np.int64)
    n = int(comm.allreduce(int(np.count_nonzero(in_box(ijk, part.owned)))))
    p = _partition(da, ijk, glob, n)
    _nearest_points(lat, p, mesh.meta.get("points", {}))
    lat.alpha3d = _whole_alpha3d(lat, p)
    return lat, p


def _grid_ijk(lat: Lattice, origin: np.ndarray) -> np.ndarray:
    """(n, 3) int64 the grid index of each particle of a lattice on the grid from ``origin``."""
    return np.rint((lat.x0 - origin) / lat.spacing).astype(np.int64)


def _nearest_points(lat: Lattice, p: Partition, points: dict) -> None:
    """The points sets of a part (name -> (3,) m): the particle nearest to each point over all
    ranks (of equal distances the lowest global index, as the whole lattice's build), in the
    set of every rank that holds it."""
    from scipy.spatial import cKDTree

    from dlsm.lattice import nearest_lowest

    own = np.nonzero(p.owned)[0]
    tree = cKDTree(lat.x0[own])
    comm = p.comm.tompi4py()
    for name, xyz in points.items():
        pid, d = nearest_lowest(tree, own, np.asarray(xyz, dtype=np.float64)[None, :])
        best = min(comm.allgather((float(d[0]), int(p.glob[pid[0]]))))
        lat.sets[name] = np.nonzero(p.glob == best[1])[0].astype(np.int64)


def bond_numbers(lat: Lattice, glob: np.ndarray) -> np.ndarray:
    """(B,) int64 each bond's number in the whole regular lattice's order: 9 g + k for the bond
    from the particle of global index g along stencil offset k (dlsm.lattice.HALF_OFFSETS_18;
    the whole lattice orders its bonds by (particle, offset)), so that two layouts choose the
    same bond of equal overloads."""
    from dlsm.lattice import HALF_OFFSETS_18

    tab, code = lat.geometry()
    d = np.rint(tab[:, :3] * tab[:, 3:4] / lat.spacing).astype(np.int64)  # offset of each row
    key = {tuple(o): k for k, o in enumerate(HALF_OFFSETS_18)}
    forward = np.array([tuple(o) in key for o in d])
    k_row = np.array([key[tuple(o)] if f else key[tuple(-o)] for o, f in zip(d, forward)])
    f = forward[code]
    start = np.where(f, lat.bond_i, lat.bond_j)  # the particle the offset leaves from
    return glob[start] * HALF_OFFSETS_18.shape[0] + k_row[code]


def _whole_alpha3d(lat: Lattice, part: Partition) -> float:
    """Eq. 13 over the whole lattice from the parts: each bond summed by its first particle's
    owner, each volume by its owner (a part's Lattice.alpha3d; its state's alpha_3D is then the
    whole's in either alpha_mode, the "bulk" one being a lone particle's). Collective."""
    own = part.owned
    return (allreduce(part, float(np.sum((lat.bond_weight * lat.l0 ** 2)[own[lat.bond_i]])), "sum")
            / allreduce(part, float(np.sum(lat.volume[own])), "sum"))


def sub_lattice(lat: Lattice, keep: np.ndarray) -> tuple[Lattice, np.ndarray]:
    """The lattice of the particles ``keep`` (sorted global indices): the bonds and cubes among
    them in their global order (so every particle's neighbour list keeps its order), sets and
    face areas restricted; alpha_3D stays the whole lattice's (Eq. 13 is a global sum). Also
    returns the global index of each of its bonds."""
    n = lat.n_particles
    new = np.full(n, -1, dtype=np.int64)
    new[keep] = np.arange(keep.size)
    bsel = np.nonzero((new[lat.bond_i] >= 0) & (new[lat.bond_j] >= 0))[0]
    bi, bj = new[lat.bond_i[bsel]], new[lat.bond_j[bsel]]
    ptr, idx, bond = csr_neighbours(keep.size, bi, bj)
    cells = pcell = frac = None
    if lat.cells.shape[0]:
        csel = np.nonzero(np.all(new[lat.cells] >= 0, axis=1))[0]
        cells = new[lat.cells[csel]]
        frac = lat.cell_fraction[csel]
        cnew = np.full(lat.cells.shape[0], -1, dtype=np.int64)
        cnew[csel] = np.arange(csel.size)
        old = lat.pcell[keep]
        pcell = np.where(old >= 0, cnew[np.maximum(old, 0)], -1)
    rows = lat.bond_rows(bsel)
    out = Lattice(
        x0=lat.x0[keep], volume=lat.volume[keep], radius=lat.radius[keep], spacing=lat.spacing,
        bond_i=bi, bond_j=bj, l0=rows[:, 3], n0=rows[:, :3], alpha3d=lat.alpha3d,
        nbr_ptr=ptr, nbr_idx=idx, nbr_bond=bond, region=lat.region[keep],
        plane_axis=lat.plane_axis, bond_weight=lat.bond_weight[bsel], boundary=lat.boundary,
        cells=cells, pcell=pcell, cell_fraction=frac)
    for name, ids in lat.sets.items():
        m = new[ids] >= 0
        out.sets[name] = new[ids[m]]
        if name in lat.set_area:
            out.set_area[name] = lat.set_area[name][m]
        if name in lat.set_normal:
            out.set_normal[name] = lat.set_normal[name][m]
    return out, bsel


def sub_conditions(cond: Conditions, lat: Lattice, keep: np.ndarray) -> Conditions:
    """``cond`` (on the whole lattice) restricted to the particles ``keep`` of ``lat``."""
    new = np.full(cond.lattice.n_particles, -1, dtype=np.int64)
    new[keep] = np.arange(keep.size)
    out = Conditions(lat, fixed=cond.fixed[keep].copy(), v_presc=cond.v_presc[keep].copy())
    for name, ld in cond.loads.items():
        m = new[ld.idx] >= 0
        out.loads[name] = Load(name, new[ld.idx[m]], ld.value[m], ld.per_mass)
    out.factors = dict(cond.factors)
    for name, (idx, c) in cond.controls.items():
        out.controls[name] = (new[idx[new[idx] >= 0]], c)
    return out


def first_message(comm, msg: str | None) -> str | None:
    """The lowest rank's ``msg`` that is not None, on every rank of the mpi4py ``comm``: a
    flag's maximum, and only where some rank failed, an allgather of the messages."""
    if not comm.allreduce(msg is not None, op=_mpi().LOR):
        return None
    return next(m for m in comm.allgather(msg) if m is not None)


def _mpi():
    from mpi4py import MPI

    return MPI


@dataclass(frozen=True)
class Ranks:
    """The layout (dlsm.layout) of a rank's part: after every step the owners' fields go to
    the ghosts; reductions are MPI sums and minima over the ranks."""

    part: Partition
    bond_ids: np.ndarray | None = None  # each local bond's index in the whole lattice (cut runs)

    @property
    def owned(self) -> np.ndarray:
        return self.part.owned

    @property
    def root(self) -> bool:
        """Rank 0 reports (progress bar, warnings) for all."""
        return self.part.rank == 0

    def sync(self, st: State) -> None:
        exchange(st, self.part)

    def sum(self, x):
        """A number or an array summed over the ranks."""
        return allreduce(self.part, x, "sum")

    def min(self, x: float) -> float:
        return allreduce(self.part, x, "min")

    def max(self, x: float) -> float:
        return allreduce(self.part, x, "max")

    def first_message(self, msg: str | None) -> str | None:
        return first_message(self.part.comm.tompi4py(), msg)

    def choose_bonds(self, st: State, idx: np.ndarray, over: np.ndarray,
                     band: float) -> tuple[np.ndarray, int]:
        """The implicit driver's breakage event over the ranks: of the overloaded bonds ``idx``
        (local, with their u_n / u_n* ``over``), each judged by the owner of its first
        particle, the most overloaded one over all ranks (ties: the lowest bond index of the
        whole lattice, as the serial driver), or with ``band`` > 0 every one within the band
        of the largest. Returns (the local indices of the chosen bonds, on every rank that
        holds them; how many were chosen over the ranks); (empty, 0) when no rank has one."""
        if self.bond_ids is None:
            raise ValueError("distributed breakage events need the whole lattice's bond "
                             "numbers (a run cut by local_run)")
        mine = self.part.owned[st.bond_i[idx]]
        o, g = over[mine], self.bond_ids[idx[mine]]
        top = self.max(float(o.max()) if o.size else -np.inf)
        if not np.isfinite(top):
            return np.empty(0, dtype=np.int64), 0
        if band > 0.0:
            chosen = np.concatenate(self.part.comm.tompi4py().allgather(g[o >= (1.0 - band) * top]))
        else:
            first = float(g[o == top].min()) if np.any(o == top) else np.inf
            chosen = np.array([int(self.min(first))])
        return np.nonzero(np.isin(self.bond_ids, chosen))[0], int(chosen.size)

    def nearest(self, x0: np.ndarray, xyz) -> np.ndarray:
        """The local index of the particle nearest to ``xyz`` over the ranks (of equal
        distances the lowest global index), on every rank that holds it (else empty)."""
        own = np.nonzero(self.part.owned)[0]
        d = np.linalg.norm(x0[own] - np.asarray(xyz, dtype=float), axis=1)
        i = int(np.argmin(d))
        best = min(self.part.comm.tompi4py().allgather((float(d[i]), int(self.part.glob[own[i]]))))
        return np.nonzero(self.part.glob == best[1])[0]

    def checkpoint_file(self, path):
        """This rank's checkpoint for a run's ``path``: STEM.rankR-of-K.SUFFIX beside it (a run
        resumes on the same K, each rank from its own part)."""
        from pathlib import Path

        p = Path(path)
        return str(p.with_name(f"{p.stem}.rank{self.part.rank}-of-{self.part.size}{p.suffix}"))

    def broken_bonds(self, st: State) -> int:
        """Broken bonds over the ranks, each counted by the owner of its bond_i."""
        from dlsm.bonds import BOND_BROKEN

        mine = np.count_nonzero((st.bond_state == BOND_BROKEN) & self.part.owned[st.bond_i])
        return int(self.sum(float(mine)))


@dataclass
class LocalRun:
    """A rank's state on its local lattice (its layout :class:`Ranks`), its conditions (applied
    to it), its partition and, for a lattice cut from a whole one, the global index of each
    local bond."""

    state: State
    cond: Conditions
    part: Partition
    bonds: np.ndarray | None = None


def local_run(lat: Lattice, material, density_kg_m3, settings: EngineSettings,
              cond: Conditions, comm=None, active: np.ndarray | None = None) -> LocalRun:
    """Partition ``lat`` (held whole), build this rank's state on its local lattice (the same
    material, density, settings and placed particles ``active`` as a serial run) and apply its
    share of ``cond``."""
    part = partition(lat, comm)
    sub, bonds = sub_lattice(lat, part.glob)
    rho = np.asarray(density_kg_m3, dtype=float)
    st = new_state(sub, material, rho[part.glob] if rho.ndim else float(rho), settings,
                   active=None if active is None else np.asarray(active)[part.glob])
    st.layout = Ranks(part, bonds)
    local = sub_conditions(cond, sub, part.glob)
    local.apply(st)
    return LocalRun(st, local, part, bonds)


def box_run(n: tuple[int, int, int], h: float, boundary: str, material, density_kg_m3: float,
            settings: EngineSettings, conditions, comm=None) -> LocalRun:
    """A box lattice built by parts (:func:`box_partition`): this rank's state, with
    ``conditions(local_lattice)`` (the Conditions, built on the local lattice's own sets and
    face areas, as on the whole box)."""
    lat, part = box_partition(n, h, boundary, comm)
    st = new_state(lat, material, density_kg_m3, settings)
    st.layout = Ranks(part)
    cond = conditions(lat)
    cond.apply(st)
    return LocalRun(st, cond, part)


def exchange(st: State, p: Partition) -> None:
    """The owners' u, v, k_n, k_s, K_v into every rank's ghost copies. Bond states need no
    exchange: a bond breaks on its u_n (Eq. 11), from the displacements of its two ends, which
    every rank holding the bond has from its owners."""
    exchange_arrays(p, [getattr(st, k).reshape(st.n_particles, -1) for k in EXCHANGED])


def exchange_arrays(p: Partition, cols: list[np.ndarray]) -> None:
    """The owners' rows of each (n, k) local array into the ghosts' rows, in place: the rows
    of the owned particles near the box's faces, side by side, go to the ghosts by one PETSc
    scatter (made once per total width, over vectors of the send and ghost rows only)."""
    edges = np.cumsum([0] + [c.shape[1] for c in cols])  # each array's columns in a row
    width = int(edges[-1])
    if width not in p.scatters:
        p.scatters[width] = _ghost_scatter(p, width)
    scatter, sendvec, ghostvec = p.scatters[width]
    rows = sendvec.getArray().reshape(-1, width)  # a view: written in place
    for c, a, b in zip(cols, edges[:-1], edges[1:]):
        rows[:, a:b] = c[p.send]
    scatter.scatter(sendvec, ghostvec)  # INSERT, FORWARD
    rows = ghostvec.getArray(readonly=True).reshape(-1, width)
    for c, a, b in zip(cols, edges[:-1], edges[1:]):
        c[p.ghost] = rows[:, a:b]


def _ghost_scatter(p: Partition, width: int):
    """(scatter, send vector, ghost vector) of ``width`` values per particle: the send vector
    holds this rank's send rows (distributed over the ranks in rank order), the ghost vector
    (this rank's alone) its ghosts' rows, filled from the send slots ``p.source``."""
    PETSc = load_petsc()
    sendvec = PETSc.Vec().createMPI((width * p.send.size, PETSc.DECIDE), comm=p.comm)
    ghostvec = PETSc.Vec().createSeq(width * p.ghost.size, comm=PETSc.COMM_SELF)
    src = PETSc.IS().createBlock(width, p.source.astype(PETSc.IntType), comm=PETSc.COMM_SELF)
    return PETSc.Scatter().create(sendvec, src, ghostvec, None), sendvec, ghostvec


def grid_nodes(p: Partition) -> np.ndarray:
    """(n, 3) int64 each local particle's node (i, j, k) on the whole grid."""
    (gx0, gx1), (gy0, gy1), (gz0, _) = p.da.getGhostRanges()
    node = p.l_off
    nx, ny = gx1 - gx0, gy1 - gy0
    return np.stack([gx0 + node % nx, gy0 + (node // nx) % ny, gz0 + node // (nx * ny)], axis=1)


def exchange_at_nodes(p: Partition, own_ijk: np.ndarray, values: np.ndarray,
                      read_ijk: np.ndarray) -> np.ndarray:
    """Values (float64) that the ranks put at grid nodes of their own boxes (``own_ijk`` (m, 3),
    ``values`` (m,)), read at the nodes ``read_ijk`` (r, 3) of this rank's ghosted box (a
    particle or not); NaN where nothing was put or the node lies outside the ghosted box."""
    ranges = p.da.getGhostRanges()
    r = np.asarray(read_ijk, dtype=np.int64)
    inside = in_box(r, ranges)
    out = np.full(r.shape[0], np.nan)
    out[inside] = _values_at_nodes(p.da, box_offset(np.asarray(own_ijk, dtype=np.int64),
                                                    p.da.getRanges()),
                                   values, box_offset(r[inside], ranges))
    return out


def allreduce(p: Partition, value, op: str):
    """``value`` (a number or an array) summed ("sum") or the least ("min") or largest ("max")
    over the ranks."""
    from mpi4py import MPI

    ops_ = {"sum": MPI.SUM, "min": MPI.MIN, "max": MPI.MAX}
    if np.ndim(value):  # elementwise, by the buffer interface
        mine = np.ascontiguousarray(value, dtype=float)
        out = np.empty_like(mine)
        p.comm.tompi4py().Allreduce(mine, out, op=ops_[op])
        return out
    return float(p.comm.tompi4py().allreduce(value, op=ops_[op]))


def relax(run: LocalRun, tol: float, max_steps: int) -> explicit.RelaxResult:
    """Damped relaxation under the applied loads, mass-scaled: the serial engine's own
    (dlsm.solvers.explicit.scale_masses and relax), whose steps and reductions go through the
    state's layout (:class:`Ranks`)."""
    explicit.scale_masses(run.state)
    exchange(run.state, run.part)
    return explicit.relax(run.state, tol, max_steps, rescale_masses=True)


def write_pvtu(st: State, path) -> str:
    """Parallel VTU of a rank's state ``st`` (layout :class:`Ranks`): each rank writes its owned
    particles as ``STEM_RANK.vtu`` beside ``path`` (dlsm.io.write_snapshot), rank 0 the
    ``.pvtu`` index of the pieces (the state is never gathered). Broken bonds between two
    ranks' particles are not drawn. Collective."""
    from pathlib import Path

    from dlsm.io import write_pvtu as index
    from dlsm.io import write_snapshot

    path = Path(path)
    p = st.layout.part
    pieces = [f"{path.stem}_{r}.vtu" for r in range(p.size)]
    write_snapshot(path.with_name(pieces[p.rank]), st, np.nonzero(p.owned)[0])
    p.comm.tompi4py().Barrier()  # the index after every piece
    if p.rank == 0:
        index(path.with_suffix(".pvtu"), pieces, st)
    return str(path.with_suffix(".pvtu"))


# State arrays that are the lattice's topology or its cubes', not per particle or bond: a local
# state builds its own from its local lattice
_TOPOLOGY = frozenset({"nbr_ptr", "nbr_idx", "nbr_bond", "bond_i", "bond_j", "packed",
                       "cell_p", "vscale"})


def state_arrays(st: State) -> tuple[list[str], list[str]]:
    """(per-particle, per-bond) array fields of a State: every array field whose rows are the
    particles or the bonds (not the topology), so that a field added to State travels too."""
    n, b = st.n_particles, st.n_bonds
    per_p, per_b = [], []
    for f in dataclass_fields(State):
        v = getattr(st, f.name)
        if f.name in _TOPOLOGY or not isinstance(v, np.ndarray) or v.ndim == 0:
            continue
        if v.shape[0] == n:
            per_p.append(f.name)
        elif v.shape[0] == b:
            per_b.append(f.name)
    return per_p, per_b


def scatter_from(whole: State, run: LocalRun) -> None:
    """``whole`` (the serial state on the whole lattice, held by every rank) into this rank's
    local state: its particles' and bonds' rows, the clock and the mass scaling."""
    st, glob = run.state, run.part.glob
    per_p, per_b = state_arrays(whole)
    for k in per_p:
        getattr(st, k)[...] = getattr(whole, k)[glob]
    for k in per_b:
        getattr(st, k)[...] = getattr(whole, k)[run.bonds]
    st.steps, st.time, st.dt, st.mass_scaling = whole.steps, whole.time, whole.dt, whole.mass_scaling
    st.refresh_geometry()


def gather_into(run: LocalRun, whole: State) -> None:
    """The owners' rows of every particle and bond array into ``whole``, the serial state on
    the whole lattice the run was cut from, on every rank. Collective."""
    p = run.part
    comm = p.comm.tompi4py()
    st = run.state
    own_b = p.owned[st.bond_i]
    per_p, per_b = state_arrays(st)
    mine = ({k: getattr(st, k)[p.owned] for k in per_p}, p.glob[p.owned],
            {k: getattr(st, k)[own_b] for k in per_b}, run.bonds[own_b])
    for fields, idx, bfields, bidx in comm.allgather(mine):
        for k, v in fields.items():
            getattr(whole, k)[idx] = v
        for k, v in bfields.items():
            getattr(whole, k)[bidx] = v
    whole.steps, whole.time, whole.dt, whole.mass_scaling = st.steps, st.time, st.dt, st.mass_scaling
    whole.refresh_geometry()


def solve_cut(whole: State, cond: Conditions, run_solver) -> object:
    """Run ``run_solver(local_state, local_conditions)`` on this rank's part of ``whole`` (a
    serial state that every rank holds, as a scene builds it), then bring every rank's whole
    state up to date (one gather per call, not per step) and return what the solver returned.
    The part is cut once per state and kept with it; the state's current fields
    and ``cond`` (restraints, loads, factors) go to the part at every call, the factors the
    solver left come back into ``cond``. Collective."""
    run = whole.__dict__.get("_local_run")
    if run is None:
        run = local_run(whole.lattice, whole.material, whole.density, whole.settings, cond,
                        active=whole.active)
        whole.__dict__["_local_run"] = run
    scatter_from(whole, run)
    run.cond = sub_conditions(cond, run.state.lattice, run.part.glob)
    run.cond.apply(run.state)
    out = run_solver(run.state, run.cond)
    gather_into(run, whole)
    cond.factors.update(run.cond.factors)
    return out


def gather(run: LocalRun, values: np.ndarray) -> np.ndarray | None:
    """The owned rows of a per-particle array from every rank, in global order, on rank 0
    (None on the others)."""
    return gather_rows(run.part, values, np.nonzero(run.part.owned)[0], root=0)


def gather_rows(p: Partition, values: np.ndarray, rows: np.ndarray, root: int | None = None):
    """``values[rows]`` of every rank (rows: local particles, each owned by this rank), in
    global order: on rank ``root`` (None on the others), or with root None on every rank."""
    return _in_key_order(p, p.glob[rows], np.asarray(values)[rows], root)


def _in_key_order(p: Partition, keys: np.ndarray, values: np.ndarray, root: int | None = None):
    """Every rank's ``values`` (one row per key), joined and sorted by ``keys`` (global
    numbers): on rank ``root`` (None on the others), or with root None on every rank."""
    comm = p.comm.tompi4py()
    parts = comm.allgather((keys, values)) if root is None else comm.gather((keys, values), root=root)
    if parts is None:
        return None
    order = np.argsort(np.concatenate([k for k, _ in parts]), kind="stable")
    return np.concatenate([v for _, v in parts])[order]


# --- either layout: what a scene or problem calls, serial or under mpirun -----------------

def _ranks(lat, part):
    """The layout of a rank's part built alone (its bonds numbered as the whole lattice's)."""
    return Ranks(part, bond_numbers(lat, part.glob))


def box_part(n: tuple[int, int, int], h: float, boundary: str):
    """(lattice, layout) of dlsm.lattice.cubic_box_lattice(n, h, boundary): the whole box in
    one process (dlsm.layout.SERIAL); under mpirun this rank's part, built alone
    (:func:`box_partition`), and its layout."""
    if mpi_size() == 1:
        from dlsm.lattice import cubic_box_lattice

        return cubic_box_lattice(n, h, boundary), SERIAL
    lat, part = box_partition(n, h, boundary)
    return lat, _ranks(lat, part)


def scene_part(mesh, h: float, boundary: str):
    """(lattice, layout) of dlsm.lattice.build_lattice(mesh, h, boundary): the whole lattice in
    one process; under mpirun this rank's part, built alone
    (:func:`lattice_partition`), and its layout."""
    if mpi_size() == 1:
        from dlsm.lattice import build_lattice

        return build_lattice(mesh, h, boundary=boundary), SERIAL
    lat, part = lattice_partition(mesh, h, boundary)
    return lat, _ranks(lat, part)


def set_rows(st, idx: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` of the particles ``idx`` of state ``st`` (a set; all of them:
    ``np.arange(st.n_particles)``) over the processes, in the whole lattice's order, on every
    process (only those rows travel). Collective under mpirun."""
    if st.layout.owned is None:
        return np.asarray(values)[idx]
    return gather_rows(st.layout.part, values, idx[st.layout.owned[idx]])


def bond_rows(st, bonds: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (one row per bond of ``bonds``, each owned by this process: a bond by its
    first particle's owner) over the processes, in the whole lattice's bond order, on every
    process. Collective under mpirun."""
    if st.layout.owned is None:
        return np.asarray(values)
    return _in_key_order(st.layout.part, st.layout.bond_ids[bonds], np.asarray(values))


def unique_values(st, values: np.ndarray) -> np.ndarray:
    """The sorted distinct ``values`` (a per-particle array's) over the processes, on every
    process. Collective under mpirun."""
    mine = np.unique(values)
    if st.layout.owned is None:
        return mine
    return np.unique(np.concatenate(st.layout.part.comm.tompi4py().allgather(mine)))


def component_labels(st, live: np.ndarray) -> np.ndarray:
    """(N,) float64 each local particle's connected component over the bonds ``live`` (B,)
    bool, over the ranks: the least global index of the particles it joins (in one process,
    the least particle index). A rank labels its own graph's components, hands its owned
    labels to the ghosts, and repeats until no label changes on any rank (a component crosses
    the ranks in as many rounds as it crosses boxes). Collective under mpirun."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = st.n_particles
    g = coo_matrix((np.ones(int(np.count_nonzero(live))), (st.bond_i[live], st.bond_j[live])),
                   shape=(n, n))
    _, comp = connected_components(g, directed=False)
    lay = st.layout
    label = (np.arange(n) if lay.owned is None else lay.part.glob).astype(np.float64)
    while True:
        least = np.full(int(comp.max()) + 1 if n else 0, np.inf)
        np.minimum.at(least, comp, label)
        new = least[comp]
        if lay.owned is None:
            return new
        changed = bool(np.any(new[lay.owned] != label[lay.owned]))
        label = new[:, None].copy()
        exchange_arrays(lay.part, [label])  # the ghosts take their owners' labels
        label = label[:, 0]
        if not lay.part.comm.tompi4py().allreduce(changed, op=_mpi().LOR):
            return label


def write_state(path, state):
    """The state for ParaView at ``path`` (.vtu): one file (dlsm.io.write_snapshot); a
    distributed state's (under mpirun) as a .pvtu index and one piece of owned particles per
    rank, all beside rank 0's ``path`` (:func:`write_pvtu`). Collective.
    Returns the file to open."""
    from pathlib import Path

    from dlsm.io import write_snapshot

    if state.layout is SERIAL:
        return write_snapshot(path, state)
    path = state.layout.part.comm.tompi4py().bcast(str(path), root=0)  # rank 0's folder
    return Path(write_pvtu(state, path))


# the model's network: latency per message (s) and bandwidth (bytes/s) of a commodity cluster
# interconnect (10-25 Gb/s Ethernet or InfiniBand EDR is faster: the model is pessimistic)
LATENCY_S = 5.0e-6
BANDWIDTH_B_S = 1.25e9
NEIGHBOURS = 26  # a box-stencil DMDA rank inside the process grid
REDUCTIONS_PER_CHECK = 3  # the ratio's two sums, the time step's minimum


def weak_scaling(step_s_per_particle: float, particles_per_rank: int, ranks: int,
                 check_interval: int = 50) -> dict:
    """A weak-scaling model of the distributed explicit step: each of ``ranks`` ranks owns a
    cube of m^3 = ``particles_per_rank`` particles inside the process grid and holds
    (m + 2 w)^3 - m^3 ghosts (w = GHOST_LAYERS), receiving WIDTH doubles for each per step in
    NEIGHBOURS messages; every ``check_interval`` steps REDUCTIONS_PER_CHECK allreduces of
    log2(ranks) latencies. ``step_s_per_particle``: the measured compute time of one step per
    particle on one rank. Returns the step's parts (s) and the efficiency compute / total."""
    m = round(particles_per_rank ** (1.0 / 3.0))
    ghosts = (m + 2 * GHOST_LAYERS) ** 3 - m ** 3
    compute = step_s_per_particle * m ** 3
    exchange = NEIGHBOURS * LATENCY_S + ghosts * WIDTH * 8 / BANDWIDTH_B_S
    reduce = REDUCTIONS_PER_CHECK * LATENCY_S * np.log2(max(ranks, 2)) / check_interval
    total = compute + exchange + reduce
    return {"ranks": ranks, "particles_per_rank": m ** 3, "ghosts_per_rank": ghosts,
            "halo_bytes_per_step": ghosts * WIDTH * 8, "compute_s": compute,
            "exchange_s": exchange, "reduction_s": reduce, "efficiency": compute / total}
