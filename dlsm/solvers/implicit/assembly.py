"""The implicit solver's matrices and operator: K's sparsity pattern and values, the one-hop
spring matrix that preconditions the matrix-free path, and K applied without assembling it.

The force function is exactly the explicit engine's (normal springs plus the shear term from the
bond-averaged least-squares strain, Eqs. 11-20), written for small displacements ``u`` from the
reference positions. It is linear in ``u`` for given spring constants: f_int(u) = -K u, with

    K_ii += k_n m m^T,  K_ic -= k_n m m^T                       (normal spring, Eq. 11)
    f_i  += (k_s l0 / 2) P (eps_i + eps_c) m,  P = I - m m^T      (shear, Eqs. 17-19)

per bond (i, c) seen from i (m its unit vector from i to c), eps_p the particle's symmetric
least-squares strain over its active bonds (Eq. 19). The shear term couples a bond to the
neighbours of both its particles: K's pattern is particle to particle within two bond hops.
:func:`dlsm.kernels.assembly.stiffness_values` assembles it directly in CSR (3x3 blocks, rows in
particle order) from the state's own geometry arrays (State.entry_geometry, ainv), so K is
the Jacobian of the explicit force function to round-off. K is not symmetric (the shear
term): the Krylov method is GMRES. :class:`KOperator` applies K through the engine's own force
(:func:`dlsm.operations.internal_force`). Sign convention: tension positive; ``f_int`` is the
force the bonds exert on the particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dlsm import operations as ops
from dlsm.memory import load_petsc
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN, BOND_INACTIVE
from dlsm.kernels import assembly, step

# Entries of K below this fraction of their row's largest are cancellation residue of the
# two-hop sums: dropped (measured residue and gain: docs/measurements.md, implicit solver).
DROP_BELOW = 1e-12
# k_s / k_n of the generic values that seed the kept entries (generic_mask): any value away
# from 0 (nu = 0.25) fills the shear term's entries
GENERIC_KS_SHARE = 0.3
# The matrix-free path (KOperator, preconditioned from the one-hop springs) takes over when the
# assembled K would need more than this (assembled_bytes; measured: docs/measurements.md,
# implicit solver). Fracture runs (sticky patterns) keep the assembled path up to the second:
# its kept structure and GAMG aggregation survive breakage events.
MATRIX_FREE_ABOVE_BYTES = 1.0e7
FRACTURE_MATRIX_FREE_ABOVE_BYTES = 3.0e9
# K_v h / k_n of the generic values (any value away from 0 fills the volumetric term's entries)
GENERIC_KV_SHARE = 0.3
# Shear share of the matrix-free path's preconditioner matrix (assembly.spring_stiffness_values:
# 0 the normal springs only, 1 the shear term's affine part as two-particle springs)
SPRING_SHEAR = 0.0


def _no_fixed(st) -> np.ndarray:
    return np.zeros((st.n_particles, 3), dtype=np.bool_)


def solver_fixed(st) -> np.ndarray:
    """(N, 3) bool: the dofs the implicit solve does not solve for: restrained components and
    every component of a particle not placed yet (staged construction)."""
    return np.ascontiguousarray(st.dof_fixed | ~st.active[:, None])


@dataclass
class Pattern:
    """K's sparsity over the state's active bonds: block CSR (ptr (N+1,), cols (nnzb,)) and
    its scalar CSR's row starts (sptr (3N+1,), PETSc's integer type; the columns are made on
    demand, :meth:`scalar_columns`: the kernels read the block pattern); ``key`` the
    active-bond mask it was built for (a new pattern is needed when bonds are placed or
    break)."""

    ptr: np.ndarray
    cols: np.ndarray
    sptr: np.ndarray
    key: np.ndarray

    @classmethod
    def of_blocks(cls, ptr: np.ndarray, cols: np.ndarray, key: np.ndarray,
                  idt=None) -> Pattern:
        """The pattern of the block CSR (ptr, cols), scalar rows in the integer type ``idt``
        (default PETSc's)."""
        idt = index_dtype() if idt is None else idt
        nnz = 9 * int(ptr[-1])
        if nnz >= np.iinfo(idt).max:
            raise OverflowError(f"stiffness pattern: {nnz} entries exceed the index type {idt}")
        sptr = np.empty(3 * (ptr.size - 1) + 1, dtype=idt)
        assembly.scalar_row_starts(ptr, sptr)
        return cls(ptr, cols, sptr, key)

    @property
    def n_dofs(self) -> int:
        return int(self.sptr.size - 1)

    @property
    def nnz(self) -> int:
        """Scalar entries."""
        return int(self.sptr[-1])

    def scalar_columns(self) -> np.ndarray:
        """(nnz,) the scalar CSR's column indices (sptr's integer type)."""
        sidx = np.empty(self.nnz, dtype=self.sptr.dtype)
        assembly.scalar_columns(self.ptr, self.cols, sidx)
        return sidx


def placed_codes(st) -> tuple[np.ndarray, np.ndarray]:
    """The entry geometry (ccode, ctab) of State.entry_geometry with broken bonds counted as
    active: the pattern over placed bonds, which breakage does not change."""
    broken = st.bond_state == BOND_BROKEN
    if not np.any(broken):
        return st.entry_geometry()
    bs = st.bond_state.copy()
    bs[broken] = BOND_ACTIVE
    _, _, ctab, ccode = st.geometry_codes()
    live = np.empty_like(ccode)
    step.csr_live_codes(st.nbr_bond, bs, ccode, ctab.shape[0] - 1, live)
    return live, ctab


def stiffness_pattern(st, index_dtype=np.int64, placed: bool = False) -> Pattern:
    """The pattern of K for the state's active bonds (:func:`dlsm.kernels.assembly.stiffness_pattern`);
    ``placed``: over the placed bonds, broken ones included (they get zero values), so that
    breakage keeps the pattern; its key is then the mask of bonds not broken-or-active."""
    codes = placed_codes(st) if placed else st.entry_geometry()
    ptr, cols = assembly.stiffness_pattern(st.nbr_ptr, st.nbr_idx, *codes)
    return Pattern.of_blocks(ptr, cols, pattern_key(st, placed), index_dtype)


def pattern_key(st, placed: bool) -> np.ndarray:
    """The bond mask a pattern is built for: active bonds, or (``placed``) every placed bond."""
    if placed:
        return st.bond_state != BOND_INACTIVE
    return st.bond_state == BOND_ACTIVE


def stiffness_values(st, pat: Pattern, fixed: np.ndarray | None = None, unit: float = 1.0,
                     out: np.ndarray | None = None) -> np.ndarray:
    """K's values (N/m) in ``pat``'s scalar layout for the state's current k_n, k_s (Eqs. 12,
    20) and K_v; ``fixed`` (N, 3) dofs eliminated (row: ``unit`` on the diagonal; column:
    zero)."""
    vals = np.empty(pat.nnz) if out is None else out
    fx = _no_fixed(st) if fixed is None else np.ascontiguousarray(fixed, dtype=np.bool_)
    lat = st.lattice
    assembly.stiffness_values(st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_w,
                              *st.entry_geometry(), st.ainv, st.kn_p, st.ks_p, st.volume,
                              st.kv_p, st.volumetric, lat.pcell, st.cell_alive,
                              lat.cell_fraction, lat.cells, float(lat.spacing), pat.ptr,
                              pat.cols, fx, float(unit), vals)
    return vals


def stiffness_matrix(st, fixed: np.ndarray | None = None) -> sp.csr_matrix:
    """K (3N x 3N, N/m, dof 3i+a = particle i, component a) with f_int = -K u for the state's
    active bonds and current spring constants; ``fixed`` (N, 3) dofs eliminated as in
    :func:`stiffness_values` (default: none, K itself)."""
    pat = stiffness_pattern(st)
    vals = stiffness_values(st, pat, fixed)
    n = pat.n_dofs
    return sp.csr_matrix((vals, pat.scalar_columns(), pat.sptr), shape=(n, n))


def spring_pattern(st, placed: bool = False) -> Pattern:
    """The one-hop pattern of the spring matrix over the state's active bonds (``placed``: the
    placed bonds, broken ones included with zero values, as :func:`stiffness_pattern`)."""
    codes = placed_codes(st) if placed else st.entry_geometry()
    ptr, cols = assembly.spring_stiffness_pattern(st.nbr_ptr, st.nbr_idx, *codes)
    return Pattern.of_blocks(ptr, cols, pattern_key(st, placed))


def spring_ks(st, shear: float) -> np.ndarray:
    """(N,) the k_s the spring matrix takes (N/m): the particles', clipped at 0 where it has a
    shear share (a negative shear spring would make it indefinite)."""
    return np.maximum(st.ks_p, 0.0) if shear else st.ks_p


def spring_kv_to_kn(st) -> float:
    """The factor the spring matrix's normal springs take K_v by (kernels.assembly.
    spring_stiffness_values): 3 / alpha_3D where the state has the volumetric term, else 0."""
    return 3.0 / float(st.alpha3d) if st.volumetric else 0.0


def rigid_body_vectors(xc: np.ndarray) -> np.ndarray:
    """(3N, 6) the rigid-body displacements of points xc (N, 3) relative to a centre, m: three
    translations and three rotations about it (not orthonormalised)."""
    N = xc.shape[0]
    V = np.zeros((3 * N, 6))
    for c in range(3):
        V[c::3, c] = 1.0
    V[0::3, 3], V[1::3, 3] = -xc[:, 1], xc[:, 0]
    V[1::3, 4], V[2::3, 4] = -xc[:, 2], xc[:, 1]
    V[2::3, 5], V[0::3, 5] = -xc[:, 0], xc[:, 2]
    return V


def rigid_body_modes(x0: np.ndarray) -> np.ndarray:
    """(3N, 6) orthonormal basis of the rigid-body displacements of points x0 (N, 3), m:
    three translations and three rotations about the centroid (GAMG's near-null space)."""
    q, _ = np.linalg.qr(rigid_body_vectors(x0 - x0.mean(axis=0)))
    return q


def assembled_bytes(st, samples: int = 512) -> float:
    """Estimated memory (bytes) of the assembled path's K: the two-hop block count, from the
    exact counts of ``samples`` evenly spread particles, times 9 scalars of (8-byte value +
    PETSc index) for the full pattern, plus the compacted copy and PETSc's copy (each about
    55 % of it after DROP_BELOW, measured on the notch lattice). GAMG's hierarchy and GMRES's
    vectors come on top. Counted over all the lattice's bonds, placed or not, broken or not:
    the size a staged or fracture run's K reaches (the path is chosen once per run)."""
    N = st.n_particles
    if N == 0:
        return 0.0
    idx = np.unique(np.linspace(0, N - 1, min(samples, N)).astype(np.int64))
    every = np.zeros(st.nbr_idx.shape[0], dtype=np.uint8), np.ones((1, 4))  # every bond counts
    mean = np.mean([assembly.two_hop(int(i), st.nbr_ptr, st.nbr_idx, *every).shape[0]
                    for i in idx])
    isz = np.dtype(index_dtype()).itemsize
    return float(mean * N * 9 * (8 + isz) * (1.0 + 2 * 0.55))


class KOperator:
    """The eliminated K (the assembled path's matrix, see :func:`stiffness_values`) applied to
    a vector without assembling it: free rows (K P v), P zeroing the ``fixed`` dofs; fixed rows
    ``unit`` v. K w = -f_int(w), the total-form force (:func:`dlsm.operations.internal_force`)
    of displacements w (m -> N) with the state's current stiffnesses, entry geometry and ainv
    (Eqs. 11, 17-20), into buffers kept between calls. Holds a reference to ``st``: the values
    are those at the time of each call. ``partition``: the MPI rows of this rank (set by the linear
    system before each solve; None serially)."""

    def __init__(self, st, fixed: np.ndarray, unit: float):
        self.st = st
        self.fixed = np.ascontiguousarray(fixed, dtype=np.bool_)
        self.unit = float(unit)
        self._w = np.zeros((st.n_particles, 3))
        # the state's strain as the product's scratch: the implicit path never reads it (the
        # bond update writes the increment's strain there, ops.add_increment)
        self._work = ops.ForceWork.for_state(st, strain=st.strain)
        self.calls = 0
        self.partition = None
        self.diagonal: np.ndarray | None = None  # (3N,) the multigrid's Jacobi diagonal

    def getDiagonal(self, mat, d) -> None:  # petsc4py's protocol: the fine level's Jacobi
        d.array[:] = self.diagonal

    def apply(self, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(3N,) A v, A the eliminated K (N/m) for v (3N,) in m."""
        w = self._w
        v3 = np.asarray(v).reshape(-1, 3)
        w[:] = v3
        w[self.fixed] = 0.0
        force = ops.internal_force(self.st, w, self._work)
        y = np.negative(force, out=None if out is None else out.reshape(-1, 3))
        y[self.fixed] = self.unit * v3[self.fixed]
        self.calls += 1
        return y.reshape(-1)

    def mult(self, mat, x, y) -> None:  # petsc4py's Python-matrix protocol
        part = self.partition
        if part is None or part.size == 1:
            self.apply(x.array_r, y.array)
        else:  # replicated state: the whole product from the gathered vector, own rows kept
            y.array[:] = self.apply(part.gather(x.array_r))[part.lo:part.hi]


def generic_mask(st, pat: Pattern, values) -> np.ndarray:
    """The entries of ``pat`` above DROP_BELOW for generic stiffnesses (k_n varied from
    particle to particle, k_s = GENERIC_KS_SHARE k_n, K_v = GENERIC_KV_SHARE k_n / h where the
    state has the volumetric term; ``values(kn, ks, kv, out)`` fills the matrix's values): what
    the active bonds and the eliminated dofs can fill, whatever the tangent. Seeding LinearSystem's kept set with it keeps the compacted structure, and so
    GAMG's aggregation, when k_s passes through 0 (nu_t at the DC cap 0.25) or comes back
    (docs/measurements.md, implicit solver); the structural zeros (3x3 blocks of axis bonds, eliminated columns) are dropped as before."""
    i = np.arange(st.n_particles)
    kn = np.abs(st.kn_p) * (1.0 + 0.25 * np.sin(1.7 * i))  # no accidental cancellation
    vals = np.empty(pat.nnz)
    kv = (GENERIC_KV_SHARE / st.lattice.spacing) * kn if st.volumetric else np.zeros_like(kn)
    values(kn, GENERIC_KS_SHARE * kn, kv, vals)
    mask = np.zeros(vals.size, dtype=np.bool_)
    assembly.csr_keep_mask(pat.sptr, vals, DROP_BELOW, mask, np.empty(pat.n_dofs, dtype=pat.sptr.dtype))
    return mask


def eliminated_unit(st) -> float:
    """The diagonal entry of an eliminated row (N/m): the mean k_n of the placed particles
    (a distributed state: of the owned ones, over the ranks)."""
    own = st.layout.owned
    kn = st.kn_p[st.active if own is None else st.active & own]
    total = st.layout.sum(np.array([kn.sum(), kn.size], dtype=float))
    return float(total[0] / total[1]) if total[1] and total[0] > 0 else 1.0


def index_dtype():
    """PETSc's integer type where petsc4py is there (the pattern is handed over without a
    cast), int64 otherwise (serial scipy solves only)."""
    try:
        return load_petsc().IntType
    except ImportError:
        return np.int64
