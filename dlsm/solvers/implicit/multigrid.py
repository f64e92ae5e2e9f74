"""The matrix-free path's preconditioner on a grid lattice: two-level geometric multigrid.

The lattice's particles sit on a regular grid (a clipped or cut lattice: a grid and a mask), so
a coarse grid of every other node along each axis (an axis of fewer than COARSEN_MIN_NODES
nodes, or a plane slice's axis, is not coarsened) interpolates trilinearly to the fine
particles: fine particle i's displacement is sum over its coarse parents p (up to 8) of
w_ip U_p. A coarse dof is kept where the fine particle at its node (its anchor) exists and is
free in that component, and each fine dof's weights are scaled to sum to 1 over its kept
parents (zero for a fixed dof): P then reproduces translations and has full column rank
(each kept dof is its anchor's only parent), so A_c is not singular next to voids, fixed faces
and unplaced layers. The levels:

- fine: the exact K (the matrix-free operator), smoothed by Chebyshev on the Jacobi diagonal
  of the one-hop spring matrix S (:func:`dlsm.kernels.assembly.spring_diagonal`);
- coarse: A_c = P^T S P, assembled bond by bond from the lattice's springs
  (:func:`dlsm.kernels.assembly.coarse_spring_values`), never forming S itself, solved by one
  GAMG V-cycle (its near-null space the rigid-body modes of the coarse nodes).

So no fine-level matrix is stored, nor P (a shell over the coarsening's arrays): per particle
an eighth of the coarse matrix's rows. Measured against GAMG on S: docs/measurements.md
(two-level multigrid) and docs/distributed.md (memory, strong scaling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlsm.kernels import assembly as kassembly
from dlsm.memory import load_petsc
from dlsm.solvers.implicit.assembly import (
    Pattern,
    pattern_key,
    placed_codes,
    spring_ks,
    spring_kv_to_kn,
)

# the Chebyshev smoother's interval, as fractions of the largest eigenvalue of D^-1 K estimated
# by ESTIMATE_ITERATIONS of Jacobi-preconditioned GMRES (PETSc's own default transform)
CHEBYSHEV_INTERVAL = (0.1, 1.1)
ESTIMATE_ITERATIONS = 10
# an axis with fewer grid nodes than this is not coarsened
COARSEN_MIN_NODES = 3
# how the two levels are run (PETSc options under the system's prefix; docs/measurements.md)
# GMRES's restart, both preconditioners (docs/measurements.md: GMRES(10) stagnated at rtol 1e-10)
GMRES_RESTART = 100
MG_OPTIONS = {"ksp_type": "gmres", "ksp_gmres_restart": GMRES_RESTART, "ksp_pc_side": "right",
              "pc_type": "mg", "pc_mg_levels": 2,
              "mg_levels_ksp_type": "chebyshev", "mg_levels_ksp_max_it": 2,
              "mg_levels_pc_type": "jacobi",
              "mg_coarse_ksp_type": "preonly", "mg_coarse_pc_type": "gamg",
              "mg_coarse_pc_gamg_threshold": 0.02,
              "mg_coarse_pc_gamg_reuse_interpolation": "true"}


@dataclass
class Coarsening:
    """The coarse grid of a set of fine particles (a whole lattice, or a rank's local one).

    parents (n, 8) int32 (int64 past 2^31): each fine particle's coarse nodes (local numbers,
    ascending, -1 for none), weights (n, 8) float32 their trilinear weights (exact: 1/8 ... 1); children: the transpose as CSR (ch_ptr
    (nc+1,), ch fine particles, chw weights). key (nc,) int64: each coarse node's number on the
    whole coarse grid (ascending); pos (nc, 3) int64: its grid position in fine-node units
    (may lie one node past the grid's end); x (nc, 3) its position, m; anchor (nc,) int64 the
    fine particle at its node (clamped to the grid), -1 where there is none."""

    parents: np.ndarray
    weights: np.ndarray
    ch_ptr: np.ndarray
    ch: np.ndarray
    chw: np.ndarray
    key: np.ndarray
    pos: np.ndarray
    x: np.ndarray
    anchor: np.ndarray

    @property
    def n_coarse(self) -> int:
        return int(self.key.size)


def coarsening(ijk: np.ndarray, dims: tuple[int, int, int], origin: np.ndarray, h: float,
               plane_axis: int | None = None) -> Coarsening:
    """The coarse grid of fine particles at grid nodes ``ijk`` (n, 3) of a grid of ``dims``
    nodes with node (0, 0, 0) at ``origin`` and spacing ``h`` (m): every other node along each
    coarsened axis; a fine node at an odd index takes half from each coarse neighbour."""
    n = ijk.shape[0]
    fac = [2 if (d >= COARSEN_MIN_NODES and a != plane_axis) else 1 for a, d in enumerate(dims)]
    cdims = [(d + 2) // 2 if f == 2 else d for d, f in zip(dims, fac)]
    opts = []  # per axis: two (coarse index, weight) options
    for a in range(3):
        x = ijk[:, a]
        if fac[a] == 1:
            opts.append(((x, np.ones(n)), (x, np.zeros(n))))
        else:
            odd = (x % 2) == 1
            half = np.where(odd, 0.5, 1.0)
            opts.append(((x // 2, half), (x // 2 + 1, np.where(odd, 0.5, 0.0))))
    keys = np.empty((n, 8), dtype=np.int64)
    weights = np.empty((n, 8))
    q = 0
    for cx, wx in opts[0]:
        for cy, wy in opts[1]:
            for cz, wz in opts[2]:
                weights[:, q] = wx * wy * wz
                keys[:, q] = (cx * cdims[1] + cy) * cdims[2] + cz
                q += 1
    live = weights > 0.0
    key, inv = np.unique(keys[live], return_inverse=True)
    parents = np.full((n, 8), -1, dtype=np.int64)
    parents[live] = inv
    del keys, inv
    # ascending parents per particle (-1 last), for sorted interpolation rows
    order = np.argsort(np.where(parents < 0, np.iinfo(np.int64).max, parents), axis=1, kind="stable")
    parents = np.take_along_axis(parents, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)  # 0 where there is no parent
    live = parents >= 0
    rows = np.nonzero(live)
    by_coarse = np.argsort(parents[rows], kind="stable")
    idx = np.int32 if max(n, key.size) < 2**31 - 1 else np.int64  # the weights are exact in float32
    ch = rows[0][by_coarse].astype(idx)
    chw = weights[rows][by_coarse].astype(np.float32)
    ch_ptr = np.zeros(key.size + 1, dtype=np.int64)
    np.cumsum(np.bincount(parents[rows], minlength=key.size), out=ch_ptr[1:])
    cz = key % cdims[2]
    cy = (key // cdims[2]) % cdims[1]
    cx = key // (cdims[1] * cdims[2])
    pos = np.stack([cx * fac[0], cy * fac[1], cz * fac[2]], axis=1)
    return Coarsening(parents.astype(idx), weights.astype(np.float32), ch_ptr, ch, chw, key, pos,
                      np.asarray(origin, dtype=float) + pos * float(h),
                      _anchors(ijk, dims, np.minimum(pos, np.array(dims) - 1)))


def _anchors(ijk: np.ndarray, dims, nodes: np.ndarray) -> np.ndarray:
    """The index of the fine particle at each grid node of ``nodes`` (m, 3), -1 for none."""
    def flat(g):
        return (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]

    fine = flat(ijk)
    order = np.argsort(fine, kind="stable")
    want = flat(nodes)
    at = np.minimum(np.searchsorted(fine[order], want), fine.size - 1)
    return np.where(fine[order][at] == want, order[at], -1).astype(np.int64)


def kept_weights(co: Coarsening, fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(live (nc, 3) bool: the coarse dofs kept, those whose anchor exists and is free; inv
    (n, 3): 1 / each fine dof's weight over its kept parents, 0 for a fixed dof or one with
    none)."""
    live = np.zeros((co.n_coarse, 3), dtype=np.bool_)
    has = co.anchor >= 0
    live[has] = ~fixed[co.anchor[has]]
    inv = np.empty((co.parents.shape[0], 3))
    kassembly.kept_inverse(co.parents, co.weights, live, np.ascontiguousarray(fixed), inv)
    return live, inv


def lattice_coarsening(lat) -> Coarsening | None:
    """The coarse grid of a whole lattice, or None where its particles are not on a grid."""
    from dlsm.solvers.distributed import grid_index

    try:
        ijk, dims = grid_index(lat)
    except ValueError:
        return None
    return coarsening(ijk, dims, lat.x0.min(axis=0), float(lat.spacing), lat.plane_axis)


def coarse_pattern(st, co: Coarsening, placed: bool = False) -> Pattern:
    """The block pattern of A_c over the state's active bonds (``placed``: every placed bond,
    broken ones with zero values, so that breakage keeps it), with PETSc's integer type."""
    codes = placed_codes(st) if placed else st.entry_geometry()
    ptr, cols = kassembly.coarse_spring_pattern(co.ch_ptr, co.ch, co.parents, st.nbr_ptr,
                                                st.nbr_idx, *codes)
    return Pattern.of_blocks(ptr, cols, pattern_key(st, placed))


def coarse_values_function(st, co: Coarsening, pat: Pattern, kept: tuple[np.ndarray, np.ndarray],
                           unit: float, shear: float):
    """``values(kn, ks, kv, out)``: A_c's values for spring constants kn, ks, kv (the state's
    bonds, weights and geometry; LinearSystem._compact's protocol), ``kept`` the fixed dofs'
    :func:`kept_weights`."""
    kv_to_kn = spring_kv_to_kn(st)
    live, inv = kept

    def values(kn, ks, kv, out):
        kassembly.coarse_spring_values(co.ch_ptr, co.ch, co.chw, co.parents, co.weights, live,
                                       inv, st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_w,
                                       *st.entry_geometry(), kn, ks, shear, kv, kv_to_kn, pat.ptr, pat.cols,
                                       float(unit), out)

    return values


def spring_diagonal(st, fixed: np.ndarray, unit: float, shear: float) -> np.ndarray:
    """(3N,) the spring matrix's diagonal (N/m; fixed dofs ``unit``): the fine level's Jacobi."""
    out = np.empty((st.n_particles, 3))
    kassembly.spring_diagonal(st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_w, *st.entry_geometry(), st.kn_p,
                              spring_ks(st, shear), float(shear), st.kv_p, spring_kv_to_kn(st),
                              fixed, float(unit), out)
    return out.reshape(-1)


class Interpolation:
    """P, the coarse grid's interpolation to the fine particles ``rows`` (default all, in
    order; row 3 t + c: particle rows[t], component c), as the Python context of a PETSc shell
    matrix (mult, multTranspose and their Add forms, which PCMG calls): each fine dof takes its
    kept parents' values with their scaled weights (:func:`kept_weights`), applied from the
    coarsening's own arrays (kernels.assembly.interpolate_add, restrict), never assembled.
    Distributed: ``numbers`` (nc,) each local coarse node's number in the coarse system (-1
    where this rank never needs it) and ``coarse`` a vector of that system: the local coarse
    values are scattered from their owners, and P^T's sums added into them."""

    def __init__(self, co: Coarsening, kept: tuple[np.ndarray, np.ndarray],
                 rows: np.ndarray | None = None, numbers: np.ndarray | None = None, coarse=None):
        self.co = co
        self.live, self.inv = kept  # kept_weights for the fixed dofs
        n = co.parents.shape[0]
        idx = co.ch.dtype
        self.rows = np.arange(n, dtype=idx) if rows is None else np.asarray(rows, dtype=idx)
        self.row_of = np.full(n, -1, dtype=idx)  # each fine particle's row, -1 for none
        self.row_of[self.rows] = np.arange(self.rows.size, dtype=idx)
        self.scatter = self.local = None
        if numbers is not None:
            PETSc = load_petsc()
            have = np.nonzero(numbers >= 0)[0]
            dofs = np.arange(3)

            def index_set(first):
                return PETSc.IS().createGeneral(
                    (first[:, None] + dofs).reshape(-1).astype(PETSc.IntType), comm=PETSc.COMM_SELF)

            src, dst = index_set(3 * numbers[have]), index_set(3 * have)
            self.local = PETSc.Vec().createSeq(3 * co.n_coarse, comm=PETSc.COMM_SELF)
            self.scatter = PETSc.Scatter().create(coarse, src, self.local, dst)

    def apply(self, xc: np.ndarray, y: np.ndarray) -> None:
        """y += P xc: ``xc`` (3 nc,) the local coarse nodes' values, ``y`` (3 rows,)."""
        co = self.co
        kassembly.interpolate_add(self.rows, co.parents, co.weights, self.live, self.inv, xc, y)

    def apply_transpose(self, y: np.ndarray, xc: np.ndarray) -> None:
        """xc = P^T y (xc: the local coarse nodes' sums over this rank's rows)."""
        co = self.co
        kassembly.restrict(co.ch_ptr, co.ch, co.chw, self.row_of, self.live, self.inv, y, xc)

    def mult(self, mat, x, y) -> None:
        y.set(0.0)
        self._interpolate(x, y)

    def multAdd(self, mat, x, y, z) -> None:
        if z.handle != y.handle:
            y.copy(z)
        self._interpolate(x, z)

    def multTranspose(self, mat, x, y) -> None:
        self._restrict(x, y, add=False)

    def multTransposeAdd(self, mat, x, y, z) -> None:
        if z.handle != y.handle:
            y.copy(z)
        self._restrict(x, z, add=True)

    def _interpolate(self, x, y) -> None:
        """y += P x (PETSc vectors: x the coarse system's, y the fine rows')."""
        PETSc = load_petsc()
        if self.scatter is None:
            self.apply(x.array_r, y.array)
            return
        self.scatter.scatter(x, self.local, addv=PETSc.InsertMode.INSERT_VALUES,
                             mode=PETSc.ScatterMode.FORWARD)
        self.apply(self.local.array_r, y.array)

    def _restrict(self, x, y, add: bool) -> None:
        """y (+)= P^T x (PETSc vectors: x the fine rows', y the coarse system's)."""
        PETSc = load_petsc()
        if self.scatter is None:
            out = y.array
            if not add:
                self.apply_transpose(x.array_r, out)
                return
            sums = np.empty_like(out)
            self.apply_transpose(x.array_r, sums)
            out += sums
            return
        self.apply_transpose(x.array_r, self.local.array)
        if not add:
            y.set(0.0)
        self.scatter.scatter(self.local, y, addv=PETSc.InsertMode.ADD_VALUES,
                             mode=PETSc.ScatterMode.REVERSE)

    def destroy(self, mat=None) -> None:
        """Free the scatter (PETSc calls this when the shell matrix is destroyed)."""
        for obj in (self.scatter, self.local):
            if obj is not None:
                obj.destroy()


def interpolation_matrix(interp: Interpolation, sizes, coarse_sizes, comm):
    """The PETSc shell matrix of ``interp`` (rows ``sizes``, columns ``coarse_sizes``: PETSc's
    (local, global) sizes)."""
    PETSc = load_petsc()
    P = PETSc.Mat().createPython((sizes, coarse_sizes), context=interp, comm=comm)
    P.setUp()
    return P


def gmres_mg(A, P, Ac, vecs: list, comm, prefix: str):
    """(KSP, near-null space): GMRES on the shell operator ``A`` (its Python context gives the
    Jacobi diagonal, getDiagonal), preconditioned by the two levels (MG_OPTIONS under
    ``prefix``, removed again after the set-up), the interpolation ``P`` and the coarse matrix
    ``Ac`` told the coarse rigid-body modes ``vecs``."""
    PETSc = load_petsc()
    null = PETSc.NullSpace().create(vectors=vecs, comm=comm)
    Ac.setNearNullSpace(null)
    opts = PETSc.Options()
    for key, val in MG_OPTIONS.items():
        opts[prefix + key] = val
    ksp = PETSc.KSP().create(comm=comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(A, A)
    ksp.setFromOptions()
    pc = ksp.getPC()
    pc.setMGInterpolation(1, P)
    coarse = pc.getMGCoarseSolve()
    coarse.setOperators(Ac, Ac)
    pc.getMGSmoother(1).setFromOptions()  # while the options are there
    coarse.setFromOptions()
    for key in MG_OPTIONS:
        opts.delValue(prefix + key)
    return ksp, null


def jacobi_bound(A, comm) -> float:
    """The largest eigenvalue (real part) of D^-1 A, D the shell operator's diagonal: the Ritz
    values of ESTIMATE_ITERATIONS of Jacobi-preconditioned GMRES from a fixed start vector
    (deterministic, so that a resumed run can be given the same bound it stored)."""
    PETSc = load_petsc()
    est = PETSc.KSP().create(comm=comm)
    est.setType("gmres")
    est.setOperators(A, A)
    est.getPC().setType("jacobi")
    est.setComputeEigenvalues(True)
    est.setTolerances(rtol=1e-30, atol=0.0, max_it=ESTIMATE_ITERATIONS)
    b, x = A.createVecRight(), A.createVecRight()
    lo, hi = b.getOwnershipRange()
    b.array[:] = 1.0 + 0.5 * np.sin(1.7 * np.arange(lo, hi))
    x.set(0.0)
    est.solve(b, x)
    ev = est.computeEigenvalues()
    for obj in (est, b, x):
        obj.destroy()
    return float(np.max(ev.real))


def set_smoother_bound(ksp, prefix: str, lam: float) -> None:
    """The fine level's Chebyshev interval from the bound ``lam`` of D^-1 K
    (CHEBYSHEV_INTERVAL), through the options under ``prefix`` (removed again)."""
    PETSc = load_petsc()
    opts = PETSc.Options()
    key = prefix + "mg_levels_ksp_chebyshev_eigenvalues"
    opts[key] = f"{CHEBYSHEV_INTERVAL[0] * lam!r},{CHEBYSHEV_INTERVAL[1] * lam!r}"
    ksp.getPC().getMGSmoother(1).setFromOptions()
    opts.delValue(key)
