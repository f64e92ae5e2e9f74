"""Implicit quasi-static DLSM: the lattice stiffness assembled as a sparse matrix and solved.

The force function is exactly the explicit engine's (normal springs plus the shear term from the
bond-averaged least-squares strain, Eqs. 11-20), written for small displacements ``u`` from the
reference positions. It is linear in ``u`` for given spring constants: f_int(u) = -K u, with

    K_ii += k_n m m^T,  K_ic -= k_n m m^T                       (normal spring, Eq. 11)
    f_i  += (k_s l0 / 2) P (eps_i + eps_c) m,  P = I - m m^T      (shear, Eqs. 17-19)

per bond (i, c) seen from i (m its unit vector from i to c), eps_p the particle's symmetric
least-squares strain over its active bonds (Eq. 19). The shear term couples a bond to the
neighbours of both its particles: K's pattern is particle to particle within two bond hops.
:func:`dlsm.kernels.stiffness_values` assembles it directly in CSR (3x3 blocks, rows in particle
order), from the state's own geometry arrays (cgeo, ainv), so K is the Jacobian of the explicit
force function to round-off (tests/test_implicit.py probes it).

K is not symmetric (||K - K^T||_F / ||K||_F = 1.9 % at nu = 0.3 on a 6^3 cube, 1.5 % on the
2.5 mm notch lattice; tests/test_implicit.py), so the Krylov method is GMRES, not CG; the preconditioner is PETSc's
smoothed-aggregation AMG (GAMG) with the lattice's six rigid-body modes as near-null space.
Large lattices (matrix-free path, :class:`KOperator`): the two-hop pattern holds ~90 3x3 blocks
per particle (>15 GB at the notch plate's 0.5 mm, 4.8e6 unknowns). Above
:data:`MATRIX_FREE_ABOVE_BYTES` of estimated assembled memory (:func:`assembled_bytes`) K is
not assembled: GMRES applies it through the engine's own force kernels (the total-form force of a
displacement field with the current spring constants is linear in it, so K v = -f_int(v)
exactly, Duncan-Chang included with the current tangent k_n, k_s), and GAMG preconditions with
the one-hop two-particle spring matrix (:func:`dlsm.kernels.spring_stiffness_values`: the
normal springs plus the shear springs' affine share, symmetric, ~19 blocks per particle), which
its smoothers apply too (PETSC_OPTIONS), and whose values lag between solves of one structure
(LinearSystem.lag_factor).
Sign convention: tension positive; ``f_int`` is the force the bonds exert on the particles.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dlsm import kernels


# --------------------------------------------------------------------------------------------
# assembly
# --------------------------------------------------------------------------------------------
def _no_fixed(st) -> np.ndarray:
    return np.zeros((st.n_particles, 3), dtype=np.bool_)


def solver_fixed(st) -> np.ndarray:
    """(N, 3) bool: the dofs the implicit solve does not solve for: restrained components and
    every component of a particle not placed yet (staged construction)."""
    return np.ascontiguousarray(st.dof_fixed | ~st.active[:, None])


@dataclass
class Pattern:
    """K's sparsity over the state's active bonds: block CSR (ptr (N+1,), cols (nnzb,)) and
    its scalar CSR (sptr (3N+1,), sidx (9 nnzb,)) with PETSc's integer type; ``key`` the
    active-bond mask it was built for (a new pattern is needed when bonds are placed or
    break)."""

    ptr: np.ndarray
    cols: np.ndarray
    sptr: np.ndarray
    sidx: np.ndarray
    key: np.ndarray

    @property
    def n_dofs(self) -> int:
        return int(self.sptr.size - 1)


def _placed_cgeo(st) -> np.ndarray:
    """The per-CSR-entry geometry (kernels.csr_geometry) with broken bonds counted as
    active: the pattern over placed bonds, which breakage does not change."""
    broken = st.bond_state == kernels.BOND_BROKEN
    if not np.any(broken):
        return st.cgeo
    bs = st.bond_state.copy()
    bs[broken] = kernels.BOND_ACTIVE
    cg = np.empty_like(st.cgeo)
    kernels.csr_geometry(st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bgeo, bs, cg)
    return cg


def stiffness_pattern(st, index_dtype=np.int64, placed: bool = False) -> Pattern:
    """The pattern of K for the state's active bonds (:func:`dlsm.kernels.stiffness_pattern`);
    ``placed``: over the placed bonds, broken ones included (they get zero values), so that
    breakage keeps the pattern; its key is then the mask of bonds not broken-or-active."""
    cgeo = _placed_cgeo(st) if placed else st.cgeo
    ptr, cols = kernels.stiffness_pattern(st.nbr_ptr, st.nbr_idx, cgeo)
    nnz = 9 * int(ptr[-1])
    if nnz >= np.iinfo(index_dtype).max:
        raise OverflowError(f"stiffness pattern: {nnz} entries exceed the index type {index_dtype}")
    sptr = np.empty(3 * st.n_particles + 1, dtype=index_dtype)
    sidx = np.empty(nnz, dtype=index_dtype)
    kernels.stiffness_scalar_pattern(ptr, cols, sptr, sidx)
    return Pattern(ptr, cols, sptr, sidx, _pattern_key(st, placed))


def _pattern_key(st, placed: bool) -> np.ndarray:
    if placed:
        return st.bond_state != kernels.BOND_INACTIVE
    return st.bond_state == kernels.BOND_ACTIVE


def stiffness_values(st, pat: Pattern, fixed: np.ndarray | None = None, unit: float = 1.0,
                     out: np.ndarray | None = None) -> np.ndarray:
    """K's values (N/m) in ``pat``'s scalar layout for the state's current k_n, k_s (Eqs. 12,
    20); ``fixed`` (N, 3) dofs eliminated (row: ``unit`` on the diagonal; column: zero)."""
    vals = np.empty(pat.sidx.size) if out is None else out
    fx = _no_fixed(st) if fixed is None else np.ascontiguousarray(fixed, dtype=np.bool_)
    kernels.stiffness_values(st.nbr_ptr, st.nbr_idx, st.cgeo, st.ainv, st.kn_p, st.ks_p,
                             pat.ptr, pat.cols, fx, float(unit), vals)
    return vals


def stiffness_matrix(st, fixed: np.ndarray | None = None) -> sp.csr_matrix:
    """K (3N x 3N, N/m, dof 3i+a = particle i, component a) with f_int = -K u for the state's
    active bonds and current spring constants; ``fixed`` (N, 3) dofs eliminated as in
    :func:`stiffness_values` (default: none, K itself)."""
    pat = stiffness_pattern(st)
    vals = stiffness_values(st, pat, fixed)
    n = pat.n_dofs
    return sp.csr_matrix((vals, pat.sidx, pat.sptr), shape=(n, n))


def rigid_body_modes(x0: np.ndarray) -> np.ndarray:
    """(3N, 6) orthonormal basis of the rigid-body displacements of points x0 (N, 3), m:
    three translations and three rotations about the centroid (GAMG's near-null space)."""
    N = x0.shape[0]
    V = np.zeros((3 * N, 6))
    xc = x0 - x0.mean(axis=0)
    for c in range(3):
        V[c::3, c] = 1.0
    V[0::3, 3], V[1::3, 3] = -xc[:, 1], xc[:, 0]
    V[1::3, 4], V[2::3, 4] = -xc[:, 2], xc[:, 1]
    V[2::3, 5], V[0::3, 5] = -xc[:, 0], xc[:, 2]
    q, _ = np.linalg.qr(V)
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
    every = np.broadcast_to(np.ones(4), (st.nbr_idx.shape[0], 4))  # every bond counts
    mean = np.mean([kernels._two_hop(int(i), st.nbr_ptr, st.nbr_idx, every).shape[0] for i in idx])
    isz = np.dtype(_index_dtype()).itemsize
    return float(mean * N * 9 * (8 + isz) * (1.0 + 2 * 0.55))


class KOperator:
    """The eliminated K (the assembled path's matrix, see :func:`stiffness_values`) applied to
    a vector without assembling it: free rows (K P v), P zeroing the ``fixed`` dofs; fixed rows
    ``unit`` v. K w = -f_int(w), the total-form force of :func:`dlsm.solvers.explicit.
    internal_force` for displacements w (m -> N) with the state's current k_n, k_s, cgeo, ainv
    (Eqs. 11, 17-20), evaluated by the engine's kernels into buffers kept between calls. Holds
    a reference to ``st``: the values are those at the time of each call."""

    def __init__(self, st, fixed: np.ndarray, unit: float):
        self.st = st
        self.fixed = np.ascontiguousarray(fixed, dtype=np.bool_)
        self.unit = float(unit)
        N, B = st.n_particles, st.bforce.shape[0]
        self._w = np.zeros((N, 3))
        self._strain = np.zeros_like(st.strain)
        self._bforce = np.zeros((B, st.bforce.shape[1]))
        self._force = np.zeros((N, 3))
        self._stress = np.zeros_like(st.stress)
        self._zero3 = np.zeros((N, 3))
        self._zero6 = np.zeros_like(st.stress)
        self._broken = np.zeros_like(st.just_broken)
        self.calls = 0
        self.partition: _Partition | None = None  # set by LinearSystem.solve

    def apply(self, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(3N,) A v, A the eliminated K (N/m) for v (3N,) in m."""
        st, w = self.st, self._w
        v3 = np.asarray(v).reshape(-1, 3)
        w[:] = v3
        w[self.fixed] = 0.0
        self._bforce[:] = 0.0  # bonds not active keep zero force
        kernels.local_strain(st.nbr_ptr, st.nbr_idx,
                             *st.entry_geometry(), w, st.ainv, self._strain)
        kernels.bond_forces(st.bond_i, st.bond_j, *st.bond_geometry(), st.bond_state, w, self._strain,
                            st.kn_p, st.ks_p, self._bforce, 1.0, False, False, w, st.un_ref,
                            st.un_star, self._broken)
        kernels.particle_update(
            st.nbr_ptr, st.nbr_bond, *st.entry_geometry(), self._bforce,
            self._zero3, st.volume, st.active,
            st.dof_fixed, st.v_presc, st.m_inert, 0.0, 0.0, st.v, st.u, self._force,
            self._stress, self._zero6, False, False, False, st.packed, float(st.alpha3d),
            st.E_t, st.nu_t, st.kn_p, st.ks_p, st.dc_flags)
        y = np.negative(self._force, out=None if out is None else out.reshape(-1, 3))
        y[self.fixed] = self.unit * v3[self.fixed]
        self.calls += 1
        return y.reshape(-1)

    def mult(self, mat, x, y) -> None:  # petsc4py's Python-matrix protocol
        part = self.partition
        if part is None or part.size == 1:
            self.apply(x.array_r, y.array)
        else:  # replicated state: the whole product from the gathered vector, own rows kept
            y.array[:] = self.apply(part.gather(x.array_r))[part.lo:part.hi]


# --------------------------------------------------------------------------------------------
# the linear solver
# --------------------------------------------------------------------------------------------
# Measured on the 2.5 mm notch lattice (37,000 unknowns): GAMG without the rigid-body
# near-null space needs ~160 FGMRES iterations (13 s) even with GMRES smoothers, and stalls with
# its default Chebyshev smoother; with the near-null space and block size 3 the default
# Chebyshev/Jacobi smoother converges in ~23 right-preconditioned GMRES iterations (0.5 s) once
# weak couplings are dropped from the aggregation graph (threshold 0.02: 58 iterations at 0).
# BoomerAMG: 71 iterations, 11 s; ILU(0): no convergence in 2000; MUMPS LU: 14 s. Right
# preconditioning makes rtol a bound on the true residual. Reusing the aggregation for new
# values on the same pattern: 1.1 s instead of 1.9 s per solve (DC increments).
# pc_use_amat false: GAMG's finest-level smoother and residual use the preconditioner matrix,
# not the Krylov operator (on the matrix-free path that is the Python KOperator: its ~5
# products per V-cycle were most of a cycle's cost; measured on the 1.5 m dam, 14k unknowns:
# PC apply 4.1 ms, 40 solves 3.2 s -> 2.1 s, GMRES iterations 311 -> 338; notch 1 mm matrix-free
# 18 iterations either way, solve 11.6 -> 10.1 s; the assembled path: the same matrix)
PETSC_OPTIONS = {"ksp_type": "gmres", "ksp_gmres_restart": 100, "ksp_pc_side": "right",
                 "pc_type": "gamg", "pc_gamg_threshold": 0.02,
                 "pc_gamg_reuse_interpolation": "true", "pc_use_amat": "false"}
# Entries of K below this fraction of their row's largest are cancellation residue of the
# two-hop sums (measured <= 5e-17 of the largest entry on the notch lattice, genuine couplings
# >= 1e-6 of it): they are dropped, which removes 45 % of the pattern (structural zeros of the
# 3x3 blocks and eliminated columns included) and makes GMRES 3x cheaper per iteration.
DROP_BELOW = 1e-12
# k_s / k_n of the generic values that seed the kept entries (_generic_mask): any
# value away from 0 (nu = 0.25) fills the shear term's entries
GENERIC_KS_SHARE = 0.3
# The matrix-free path (KOperator + GAMG on the one-hop spring matrix) takes over when the
# assembled K would need more than this (assembled_bytes). Measured on the notch plate, 2 cores
# (benchmarks/bench_implicit.py --notch-mm, both paths, same sigma_xx to 7e-11):
#   1.67 mm, 125,205 unknowns, K est. 0.71 GB: assembled 11.8 s, 22 its, peak 1.33 GB;
#                                              matrix-free 4.3 s, 24 its, peak 0.70 GB
#   1.0 mm, 580,037 unknowns, K est. 3.58 GB:  assembled 63.2 s, 19 its, peak 5.42 GB;
#                                              matrix-free 20.9 s, 22 its, peak 2.17 GB
# The matrix-free path is faster already at mid sizes (its V-cycle works on ~19 blocks per
# row instead of ~50 kept of ~90). Measured on Duncan-Chang runs (1 thread, same answers):
#   10^3 triaxial cube (15 MB est.): assembled 4.6 s, matrix-free 2.4 s
#   16^3 triaxial cube (73 MB):      assembled 32.5 s, matrix-free 8.9 s
#   1.5 m staged dam (4635 particles): assembled 11-12 s, matrix-free 6.2-6.7 s
# so it is the default from 10 MB up. Fracture runs (sticky patterns) keep the assembled path
# up to FRACTURE_MATRIX_FREE_ABOVE_BYTES: its kept structure and GAMG aggregation survive the
# breakage events, where the spring matrix's pattern follows the active bonds and is set up
# again after every event.
MATRIX_FREE_ABOVE_BYTES = 1.0e7
FRACTURE_MATRIX_FREE_ABOVE_BYTES = 3.0e9
# Shear share of the matrix-free path's preconditioner matrix (kernels.spring_stiffness_values:
# 0 normal springs only, 1 the shear term's affine part; negative k_s, nu > 0.25 by Eq. 20,
# is clipped to 0: a negative shear spring makes the matrix indefinite). Measured on the 5 mm
# notch lattice (nu = 0.3, k_s < 0): normal springs alone bound K from above (largest
# eigenvalue of S^-1 K: 1.000), GMRES with an exact S solve converges in 15 iterations.
SPRING_SHEAR = 0.0


class _Partition:
    """Rows of the eliminated system owned by this MPI rank (PETSc.COMM_WORLD): whole
    particles, an even split, rank r holding rows [lo, hi). Under ``mpirun`` every rank keeps
    the whole lattice state (replicated, updated identically from the gathered solution);
    only the Krylov solve and its preconditioner are distributed. One rank: all rows."""

    def __init__(self, n: int, comm):
        self.comm = comm
        size, rank = comm.getSize(), comm.getRank()
        parts = n // 3
        bounds = [3 * (parts * r // size) for r in range(size + 1)]
        self.lo, self.hi = bounds[rank], bounds[rank + 1]
        self.sizes = (self.hi - self.lo, n)
        self.counts = np.diff(bounds)
        self.size = size

    def csr(self, indptr: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The owned rows' (offsets from 0, global column indices)."""
        if self.size == 1:
            return indptr, indices
        a, b = indptr[self.lo], indptr[self.hi]
        return indptr[self.lo:self.hi + 1] - a, indices[a:b]

    def values(self, indptr: np.ndarray, data: np.ndarray) -> np.ndarray:
        return data if self.size == 1 else data[indptr[self.lo]:indptr[self.hi]]

    def gather(self, local: np.ndarray) -> np.ndarray:
        """The whole vector from every rank's owned part (a copy)."""
        if self.size == 1:
            return np.array(local)
        out = np.empty(int(self.counts.sum()))
        self.comm.tompi4py().Allgatherv(np.ascontiguousarray(local), [out, self.counts])
        return out


@dataclass
class LinearSystem:
    """K du = r on all 3N dofs, solver-fixed dofs eliminated (rows: a diagonal entry; columns
    dropped), kept between solves: the two-hop pattern is rebuilt only when the active bonds
    change, and the PETSc matrix, KSP and GAMG aggregation are reused for new values while the
    kept entries (see DROP_BELOW) stay the same.

    direct_below: unknowns below which a sparse LU (scipy) solves instead of GMRES + GAMG.
        The two-hop stencil fills a 3D lattice's LU fast: measured on Duncan-Chang cubes
        (92 solves each), 8^3 (1536 unknowns) 0.023 s per LU solve against 0.005 s GAMG, 10^3
        (3000) 0.18 s against 0.012 s; hence 1500, not more.
    sticky (fracture runs): the pattern covers the placed bonds, broken ones included with zero
    values, and an entry once kept stays in the compacted structure (union of the kept sets), so
    a broken bond changes values only: the PETSc matrix and the GAMG aggregation are reused
    across breakage events. The aggregation is set up again when a solve needs more than
    ``rebuild_factor`` times the Krylov iterations of the first solve after the last set-up
    (a crack the old aggregates straddle).
    matrix_free: True/False forces the path, None (default) chooses it by size: matrix-free when
    :func:`assembled_bytes` exceeds ``matrix_free_above_bytes`` (``sticky``: at least
    FRACTURE_MATRIX_FREE_ABOVE_BYTES; module docstring). Then the
    Krylov operator is :class:`KOperator` (exact K, never assembled), the preconditioner GAMG
    on the one-hop spring matrix, whose pattern follows the active bonds (``sticky`` is
    ignored: breakage rebuilds it); no direct solve. ``mode`` says which path the last
    assembly took ("assembled" or "matrix-free").
    lag_factor (matrix-free path): the preconditioner keeps the spring-matrix values it last
    took (GAMG is not set up again for them: the operator is the exact K, so the answer is
    the same to the Krylov tolerance) until a solve needs more than lag_factor times the
    iterations of the first solve after they were taken; the next solve then takes the
    current values. A new structure (particles placed, bonds broken) sets up afresh.
    Measured on the 1.5 m dam (40 solves, 10 structures): GAMG's re-set-up for new values
    (coarse operators, smoother estimates) was most of each solve's cost (~50 ms of a 7-9
    iteration solve, 14k unknowns).
    keep_setup (checkpointed runs; :func:`quasi_static` sets it): keep a copy of the matrix
    values the preconditioner was last set up with (one float per kept entry), and of the
    values it holds (matrix-free: lagged), so that :meth:`checkpoint_state` /
    :meth:`restore_state` can rebuild, after a resume, the very GAMG aggregation and values the
    interrupted run was using (see :meth:`restore_state`).
    Call :meth:`close` when done (frees PETSc objects)."""

    direct_below: int = 1500
    sticky: bool = False
    rebuild_factor: float = 3.0
    lag_factor: float = 1.5
    matrix_free: bool | None = None
    matrix_free_above_bytes: float = MATRIX_FREE_ABOVE_BYTES
    spring_shear: float = SPRING_SHEAR
    mode: str = ""
    operator: KOperator | None = None
    pattern: Pattern | None = None
    patterns: int = 0  # two-hop patterns built
    preconditioners: int = 0  # PETSc operators set up from scratch
    value_updates: int = 0  # preconditioner value refreshes on a kept set-up
    lagged: int = 0  # matrix-free solves on lagged preconditioner values
    _vals: np.ndarray | None = None
    _csr: tuple | None = None
    _mask: np.ndarray | None = None
    _new_structure: bool = True
    _setup_its: int = 0
    _rebuild: bool = False
    _values_its: int = 0  # iterations of the first solve with the values M holds
    _refresh: bool = False  # the next (matrix-free) solve hands M the current values
    _held_data: np.ndarray | None = None  # keep_setup: the values M holds
    _petsc: dict = field(default_factory=dict)
    keep_setup: bool = False
    _setup_data: np.ndarray | None = None
    _replay: np.ndarray | None = None
    _restored_key: np.ndarray | None = None

    def checkpoint_state(self) -> dict:
        """What a resumed run needs to solve bit for bit as this system would: the path
        (mode), the sticky mask (kept entries, history dependent), the last compacted
        structure, the preconditioner's set-up iteration count and rebuild flag, and, if a
        PETSc preconditioner is live and keep_setup is on, the values it was set up with.
        name -> ndarray or JSON value (:func:`dlsm.checkpoint.save_checkpoint` aux)."""
        out: dict = {"ls.mode": self.mode, "ls.setup_its": int(self._setup_its),
                     "ls.rebuild": bool(self._rebuild), "ls.live": bool(self._petsc),
                     "ls.values_its": int(self._values_its), "ls.refresh": bool(self._refresh)}
        if self._mask is not None:
            out["ls.mask"] = self._mask
            out["ls.key"] = self.pattern.key
        if self._csr is not None:
            out["ls.indptr"], out["ls.indices"] = self._csr[0], self._csr[1]
        if self._petsc and self._setup_data is not None:
            out["ls.setup_data"] = self._setup_data
            if self._held_data is not None:
                out["ls.held_data"] = self._held_data
        return out

    def restore_state(self, d: dict) -> None:
        """Take over a :meth:`checkpoint_state` (the pattern is rebuilt from the state, which
        determines it). The next solve on the PETSc path, if the checkpointed system had a live
        preconditioner whose set-up values were kept, first sets GAMG up with those values and
        then hands it the current ones as the interrupted run did (pc_gamg_reuse_interpolation:
        the aggregation and interpolation of the old set-up, coarse operators and smoothers of
        the new values; on the matrix-free path the values it held, lagged, unless the
        interrupted run would have refreshed them), so the Krylov solve is the same
        computation."""
        if "ls.mode" not in d:
            return
        self.close()
        self.pattern = None
        self.mode = self.mode or str(d["ls.mode"])
        self._setup_its = int(d["ls.setup_its"])
        self._rebuild = bool(d["ls.rebuild"])
        self._values_its = int(d.get("ls.values_its", 0))
        self._refresh = bool(d.get("ls.refresh", False))
        hd = d.get("ls.held_data")
        self._held_data = np.array(hd) if hd is not None else None
        self._mask = np.array(d["ls.mask"]) if "ls.mask" in d else None
        self._restored_key = np.array(d["ls.key"]) if "ls.key" in d else None
        self._csr = ((np.array(d["ls.indptr"]), np.array(d["ls.indices"]), None)
                     if "ls.indptr" in d else None)
        self._new_structure = self._csr is None
        sd = d.get("ls.setup_data")
        self._replay = np.array(sd) if sd is not None else None
        self._setup_data = self._replay
        if d["ls.live"] and self._replay is None:
            self._rebuild = True  # no set-up values kept: a fresh set-up (to Krylov tolerance)

    def assemble(self, st, fixed: np.ndarray) -> None:
        """Build (or refill) the eliminated matrix for the state's bonds and stiffnesses (the
        matrix-free path: the preconditioner matrix, and the operator)."""
        if not self.mode:
            mf = self.matrix_free
            if mf is None:
                above = self.matrix_free_above_bytes
                if self.sticky:
                    above = max(above, FRACTURE_MATRIX_FREE_ABOVE_BYTES)
                mf = assembled_bytes(st) > above
            self.mode = "matrix-free" if mf else "assembled"
        if self.mode == "matrix-free":
            self._assemble_springs(st, fixed)
            return
        pat = self._use_pattern(_pattern_key(st, self.sticky),
                                lambda: stiffness_pattern(st, _index_dtype(), placed=self.sticky))
        fx = np.ascontiguousarray(fixed, dtype=np.bool_)
        unit = _unit(st)

        def values(kn, ks, out):
            kernels.stiffness_values(st.nbr_ptr, st.nbr_idx, st.cgeo, st.ainv, kn, ks, pat.ptr,
                                     pat.cols, fx, unit, out)

        self._compact(st, pat, values, st.ks_p)

    def _assemble_springs(self, st, fixed: np.ndarray) -> None:
        """The matrix-free path: the one-hop spring matrix (kernels.spring_stiffness_values)
        over the active bonds, compacted as the assembled path's K, and the KOperator."""
        key = _pattern_key(st, False)

        def build() -> Pattern:
            ptr, cols = kernels.spring_stiffness_pattern(st.nbr_ptr, st.nbr_idx, st.cgeo)
            idt = _index_dtype()
            sptr = np.empty(3 * st.n_particles + 1, dtype=idt)
            sidx = np.empty(9 * int(ptr[-1]), dtype=idt)
            kernels.stiffness_scalar_pattern(ptr, cols, sptr, sidx)
            return Pattern(ptr, cols, sptr, sidx, key)

        pat = self._use_pattern(key, build)
        unit = _unit(st)
        fx = np.ascontiguousarray(fixed, dtype=np.bool_)

        def values(kn, ks, out):
            kernels.spring_stiffness_values(st.nbr_ptr, st.nbr_idx, st.cgeo, kn, ks,
                                            float(self.spring_shear), pat.ptr, pat.cols, fx,
                                            unit, out)

        self._compact(st, pat, values, np.maximum(st.ks_p, 0.0) if self.spring_shear else st.ks_p)
        self.operator = KOperator(st, fx, unit) if (
            self.operator is None or self.operator.st is not st) else self.operator
        self.operator.fixed, self.operator.unit = fx, unit

    def _use_pattern(self, key: np.ndarray, build) -> Pattern:
        """The pattern for ``key``: the current one while its key is the same, else ``build()``;
        a new pattern drops the kept-entries mask and the compacted structure, unless it is the
        one the mask of a restored checkpoint belongs to (restore_state, the same key)."""
        if self.pattern is None or not np.array_equal(self.pattern.key, key):
            keep = (self.pattern is None and self._restored_key is not None
                    and np.array_equal(self._restored_key, key))
            self.pattern = build()
            self._vals = np.empty(self.pattern.sidx.size)
            if not keep:
                self._mask = None
                self._csr = None  # a new structure
            self.patterns += 1
        self._restored_key = None
        return self.pattern

    def _compact(self, st, pat: Pattern, values, ks: np.ndarray) -> None:
        """Fill the values (``values(kn, ks, out)``, the state's k_n and ``ks``) and compact them
        into self._csr with the DROP_BELOW rule, keeping every entry kept before: the generic
        mask (seeded once per pattern, see _generic_mask) and, in sticky fracture runs, the
        entries of broken bonds; a new structure when the pattern is new or the kept set grew."""
        if self._mask is None:
            self._mask = _generic_mask(st, pat, values)
        vals = self._vals
        values(st.kn_p, ks, vals)
        counts = np.empty(pat.n_dofs, dtype=pat.sptr.dtype)
        added = kernels.csr_keep_mask(pat.sptr, vals, DROP_BELOW, self._mask, counts)
        self._new_structure = self._csr is None or added > 0
        indptr = np.zeros(pat.n_dofs + 1, dtype=pat.sptr.dtype)
        np.cumsum(counts, out=indptr[1:])
        indices = np.empty(int(indptr[-1]), dtype=pat.sidx.dtype)
        data = np.empty(int(indptr[-1]))
        kernels.csr_keep_fill(pat.sptr, pat.sidx, vals, self._mask, indptr, indices, data)
        self._csr = (indptr, indices, data)

    def matrix(self) -> sp.csr_matrix:
        """The last assembled (eliminated, compacted) matrix: K, or on the matrix-free path
        the preconditioner's spring matrix."""
        n = self.pattern.n_dofs
        indptr, indices, data = self._csr
        return sp.csr_matrix((data, indices, indptr), shape=(n, n))

    def solve(self, st, b: np.ndarray, rtol: float,
              x0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """x with A x = b for the last assembled A; returns (x, iterations). ``x0``: GMRES's
        initial guess (zero if None; PETSc's test stays |r| < rtol |b|, so a good guess saves
        iterations). Raises RuntimeError if GMRES does not converge."""
        n = self.pattern.n_dofs
        mf = self.mode == "matrix-free"
        if n <= self.direct_below and not mf:
            return spla.spsolve(self.matrix().tocsc(), b), 1
        from petsc4py import PETSc

        comm = PETSc.COMM_WORLD
        part = _Partition(n, comm)
        indptr, indices, data = self._csr
        ps = self._petsc
        fresh = not ps or self._new_structure or self._rebuild
        # after restore_state: set up with the interrupted run's set-up values, then reuse
        replay = self._replay if (fresh and not ps and not self._new_structure
                                  and not self._rebuild) else None
        self._replay = None
        rows = part.csr(indptr, indices)
        # matrix-free: the preconditioner's values lag (lag_factor) unless refreshed
        take = not mf or self._refresh
        if not fresh:  # same pattern: new values, keep the aggregation
            if take:
                self._take_values(ps["M"], rows, part.values(indptr, data), data)
            else:
                self.lagged += 1
        else:
            self.close()
            self._rebuild = False
            self.preconditioners += 1
            setup = data if replay is None else replay
            if self.keep_setup and replay is None:
                self._setup_data = data.copy()
                self._held_data = None
            # a copy (createAIJ): PETSc's set-up on a matrix wrapping our arrays
            # (createAIJWithArrays) was measured 30x slower
            M = PETSc.Mat().createAIJ(size=(part.sizes, part.sizes), bsize=3,
                                      csr=(*rows, part.values(indptr, setup)), comm=comm)
            vecs = []
            for v in rigid_body_modes(st.lattice.x0).T:
                pv = M.createVecRight()
                pv.array[:] = v[part.lo:part.hi]
                vecs.append(pv)
            null = PETSc.NullSpace().create(vectors=vecs, comm=comm)
            M.setNearNullSpace(null)
            ksp = PETSc.KSP().create(comm=comm)
            prefix = f"dlsm_implicit_{id(self)}_"
            opts = PETSc.Options()
            for key, val in PETSC_OPTIONS.items():
                opts[prefix + key] = val
            ksp.setOptionsPrefix(prefix)
            ksp.setFromOptions()
            for key in PETSC_OPTIONS:
                opts.delValue(prefix + key)
            ps.update(M=M, ksp=ksp, null=null, vecs=vecs, rhs=M.createVecLeft(),
                      x=M.createVecRight())
            if mf:  # GMRES on the exact K, GAMG on the spring matrix
                A = PETSc.Mat().createPython((part.sizes, part.sizes), context=self.operator,
                                             comm=comm)
                A.setUp()
                ps["A"] = A
        M, ksp, rhs, x = ps["M"], ps["ksp"], ps["rhs"], ps["x"]
        if mf:
            self.operator.partition = part
            ps["A"].setPythonContext(self.operator)
            ksp.setOperators(ps["A"], M)
        else:
            ksp.setOperators(M)
        ksp.setTolerances(rtol=rtol, atol=0.0, max_it=3000)
        if replay is not None:  # the old set-up, then the values the uninterrupted run held
            ksp.setUp()
            held = data if take else self._held_data
            if held is not None:
                self._take_values(M, rows, part.values(indptr, held), held)
            fresh = False
        rhs.array[:] = b[part.lo:part.hi]
        ksp.setInitialGuessNonzero(x0 is not None)
        if x0 is not None:
            x.array[:] = x0[part.lo:part.hi]
        ksp.solve(rhs, x)
        reason = ksp.getConvergedReason()
        its = ksp.getIterationNumber()
        if reason <= 0:
            raise RuntimeError(f"GMRES+GAMG did not converge on {n} unknowns "
                               f"(reason {reason}, {its} iterations)")
        if fresh:
            self._setup_its = max(1, its)
        elif self.sticky and its > self.rebuild_factor * self._setup_its:
            self._rebuild = True  # the aggregation no longer fits the (cracked) matrix
        if fresh or take:
            self._values_its, self._refresh = max(1, its), False
        elif mf and its > self.lag_factor * self._values_its:
            self._refresh = True  # the lagged values no longer fit: the next solve takes new
        return part.gather(x.array_r), its

    def _take_values(self, M, rows, local: np.ndarray, data: np.ndarray) -> None:
        """Hand the preconditioner matrix new values (same structure; GAMG keeps its
        aggregation and sets up its coarse operators for them at the next solve)."""
        M.setValuesCSR(*rows, local)
        M.assemble()
        self.value_updates += 1
        if self.keep_setup and self.mode == "matrix-free":  # (assembled: the current K's)
            self._held_data = data.copy()

    def close(self) -> None:
        """Free the PETSc objects (the next solve sets them up again)."""
        for key in ("ksp", "A", "M", "null", "rhs", "x"):
            obj = self._petsc.get(key)
            if obj is not None:
                obj.destroy()
        for v in self._petsc.get("vecs", []):
            v.destroy()
        self._petsc.clear()


def _generic_mask(st, pat: Pattern, values) -> np.ndarray:
    """The entries of ``pat`` above DROP_BELOW for generic stiffnesses (k_n varied from
    particle to particle, k_s = GENERIC_KS_SHARE k_n; ``values(kn, ks, out)`` fills the
    matrix's values): what the active bonds and the eliminated dofs can fill, whatever the
    tangent. Seeding LinearSystem's kept set with it keeps the compacted structure, and so
    GAMG's aggregation, when k_s passes through 0 (nu_t at the DC cap 0.25) or comes back
    (measured on the 2.25 m dam: 10 set-ups in 40 solves, one per layer, instead of 30); the
    structural zeros (3x3 blocks of axis bonds, eliminated columns) are dropped as before."""
    i = np.arange(st.n_particles)
    kn = np.abs(st.kn_p) * (1.0 + 0.25 * np.sin(1.7 * i))  # no accidental cancellation
    vals = np.empty(pat.sidx.size)
    values(kn, GENERIC_KS_SHARE * kn, vals)
    mask = np.zeros(vals.size, dtype=np.bool_)
    kernels.csr_keep_mask(pat.sptr, vals, DROP_BELOW, mask, np.empty(pat.n_dofs, dtype=pat.sptr.dtype))
    return mask


def _unit(st) -> float:
    """The diagonal entry of an eliminated row (N/m): the mean k_n of the placed particles."""
    kn = st.kn_p[st.active]
    return float(np.mean(kn)) if kn.size and np.mean(kn) > 0 else 1.0


def _index_dtype():
    """PETSc's integer type where petsc4py is there (the pattern is handed over without a
    cast), int64 otherwise (serial scipy solves only)."""
    try:
        from petsc4py import PETSc

        return PETSc.IntType
    except ImportError:
        return np.int64


# --------------------------------------------------------------------------------------------
# equilibrium steps and the quasi-static driver
# --------------------------------------------------------------------------------------------
@dataclass
class ImplicitStep:
    """One equilibrium solve: unknowns, Krylov iterations, unbalanced-force ratio after it."""

    dofs: int
    iterations: int
    ratio: float


def equilibrium_step(st, du_prescribed: np.ndarray | None = None, rtol: float = 1e-9,
                     system: LinearSystem | None = None,
                     stats: ImplicitStats | None = None,
                     guess: np.ndarray | None = None) -> ImplicitStep:
    """Bring a state to equilibrium with one tangent solve, the implicit twin of relaxing it.

    Solves K du = r, r the unbalanced force (external plus bond forces, N) on the free dofs of the
    placed particles, with du = ``du_prescribed`` (N, 3) on restrained dofs (zero if None).
    Then updates exactly as the explicit engine does, with the field du in place of v dt:
    bond forces F += k du (Eqs. 11, 17, current tangent stiffnesses), fabric stress (Eq. 24),
    and, for Duncan-Chang, E_t, nu_t, k_n, k_s per particle. For a linear-elastic state starting
    from rest one step is the exact static answer; for Duncan-Chang, repeating it is an
    equilibrium iteration with the tangent stiffness. ``system``: reuse its pattern and
    preconditioner set-up (one is made and closed here if None); ``stats``: timings added;
    ``guess``: (N, 3) an estimate of du (its free dofs start GMRES; e.g. the trapezoidal
    predictor's du for the corrector).
    """
    t0 = time.perf_counter()
    own = system is None
    if own:
        system = LinearSystem()
    try:
        fixed = solver_fixed(st)
        system.assemble(st, fixed)
        du = np.zeros((st.n_particles, 3))
        if du_prescribed is not None:
            du[fixed] = np.asarray(du_prescribed, float)[fixed]
        du[~st.active] = 0.0
        _update_forces(st)
        r = st.force.copy()
        if np.any(du):  # move K_fc du_c to the right-hand side (K du = -F_int(du))
            from dlsm.solvers.explicit import internal_force

            r += internal_force(st, du)
        r[fixed] = 0.0
        t1 = time.perf_counter()
        x0 = None
        if guess is not None:
            x0 = np.where(fixed, 0.0, guess).reshape(-1)
        x, its = system.solve(st, r.reshape(-1), rtol, x0)
        t2 = time.perf_counter()
        x = x.reshape(-1, 3)
        du[~fixed] = x[~fixed]
    finally:
        if own:
            system.close()
    st.u += du
    strain = np.zeros_like(st.strain)
    kernels.local_strain(st.nbr_ptr, st.nbr_idx, *st.entry_geometry(),
                         du, st.ainv, strain)
    kernels.surface_stress_update(st.surface_idx, st.surface_normal, st.surface_shear, st.active,
                                  st.kn_p, st.ks_p, strain, 1.0, True, st.surface_stress)
    kernels.bond_forces(st.bond_i, st.bond_j, *st.bond_geometry(), st.bond_state, du, strain, st.kn_p,
                        st.ks_p, st.bforce, 1.0, True, False, st.u, st.un_ref, st.un_star,
                        st.just_broken)
    _update_forces(st, dc=st.is_dc)
    step = ImplicitStep(dofs=int(np.count_nonzero(~fixed)), iterations=its, ratio=unbalanced(st))
    if stats is not None:
        stats.assembly_s += t1 - t0
        stats.solve_s += t2 - t1
        stats.update_s += time.perf_counter() - t2
        stats.solves += 1
        stats.iterations += its
        stats.dofs = max(stats.dofs, step.dofs)
    return step


def _update_forces(st, dc: bool = False) -> None:
    """force = f_ext + bond forces, fabric stress and (``dc``) the DC update; no motion."""
    st.v[:] = 0.0
    kernels.particle_update(
        st.nbr_ptr, st.nbr_bond, *st.entry_geometry(), st.bforce, st.fext, st.volume,
        st.active, st.dof_fixed, st.v_presc, st.m_inert, 0.0, 0.0, st.v, st.u, st.force,
        st.stress, st.surface_stress, True, dc, False, st.packed, st.alpha3d, st.E_t, st.nu_t, st.kn_p,
        st.ks_p, st.dc_flags)


def unbalanced(st) -> float:
    """The explicit engine's unbalanced-force ratio of the current state."""
    from dlsm.solvers.explicit import unbalanced_ratio

    return float(unbalanced_ratio(st))


@dataclass
class ImplicitStats:
    """Where an implicit run's time went (filled by :func:`quasi_static` when passed):
    assembly_s (patterns and values), solve_s (linear solves incl. AMG set-up), update_s (force,
    stress and DC updates after each solve), seconds; solves, Krylov iterations (sum), two-hop
    patterns built, PETSc preconditioners set up from scratch, the largest unknown count.

    Fracture (event-driven breakage, see :func:`quasi_static`): break_events (times the most
    overloaded bond(s) were broken, those of sub-increments taken again after a halving
    included), bonds_broken (kept ones only), break_solves (equilibrium solves at fixed load
    after an event, likewise all), halvings (sub-increments halved because a cascade did not settle
    within ImplicitSettings.max_events), uncapped (cascades let run to the end at the smallest
    sub-increment); per increment: events_per_increment, halvings_per_increment."""

    assembly_s: float = 0.0
    solve_s: float = 0.0
    update_s: float = 0.0
    solves: int = 0
    iterations: int = 0
    patterns: int = 0
    preconditioners: int = 0
    dofs: int = 0
    break_events: int = 0
    bonds_broken: int = 0
    break_solves: int = 0
    halvings: int = 0
    uncapped: int = 0
    events_per_increment: list = field(default_factory=list)
    halvings_per_increment: list = field(default_factory=list)


@dataclass(frozen=True)
class ImplicitSettings:
    """tol: unbalanced-force ratio that ends an increment's equilibrium iterations (the explicit
    driver's criterion); max_iterations: tangent solves per equilibrium (hitting it is recorded
    and warned about, never silent); rtol: Krylov tolerance of each solve (100 times below the
    default tol: one solve per increment meets tol, and the unbalanced-force check, not rtol,
    decides); predictor_rtol: that of the trapezoidal predictor's solve (it only reads the
    tangent at the predicted end: an error e in its du moves that tangent by O(e)). Measured
    on the 1.5 m dam (40 solves): rtol 1e-9 for both, 501 GMRES iterations, 7.6 s; rtol 1e-7
    and predictor 1e-3, 307 iterations, 5.8 s, the peak settlement 1e-6 apart (the default
    predictor 1e-4: tests/test_implicit_mpi.py saw 1.4e-4 of q move between partitions at 1e-3).
    The corrector's GMRES starts from the predictor's du. With the smoother on the spring
    matrix and lagged preconditioner values (LinearSystem) the 1.5 m dam takes 2.0 s (338
    iterations; explicit relaxation 27 s at the same peak settlement to 0.2 %).

    scheme (Duncan-Chang only; a linear-elastic increment is one exact solve): "euler" takes
    each increment with the tangent at its start (first order in the increment); "trapezoidal"
    solves it once so (predictor), then again from the start with the mean of the start and
    predicted tangents k_n, k_s (Heun; second order, two solves). Both end in equilibrium of the
    bond forces they accumulate (F += k du is linear in du), as the explicit driver's do.

    Fracture (states with EngineSettings.fracture; see :func:`quasi_static`):
    max_events: breakage events per (sub-)increment before the cascade counts as not settling
    and the sub-increment is halved; max_halvings: halvings per increment, after which the
    cascade at the smallest sub-increment runs until no bond is over u_n* (an unstable crack
    under displacement control: no smaller step avoids it); break_band: 0 breaks the single
    most overloaded bond per event (the reference); b > 0 breaks, per event, every bond over
    u_n* whose overload u_n/u_n* is within the fraction b of the largest (batching ties, e.g.
    a uniform section; b = 1e-9 batches round-off ties only)."""

    tol: float = 1e-5
    max_iterations: int = 30
    rtol: float = 1e-7
    predictor_rtol: float = 1e-4
    scheme: str = "trapezoidal"
    max_events: int = 100
    max_halvings: int = 4
    break_band: float = 0.0

    def __post_init__(self) -> None:
        from dlsm.errors import InputError

        if self.scheme not in ("euler", "trapezoidal"):
            raise InputError(f"implicit settings: scheme must be 'euler' or 'trapezoidal', got {self.scheme!r}")
        if self.max_events < 1 or self.max_halvings < 0:
            raise InputError(f"implicit settings: max_events must be >= 1 and max_halvings >= 0, "
                             f"got {self.max_events}, {self.max_halvings}")
        if not (0.0 <= self.break_band < 1.0):
            raise InputError(f"implicit settings: break_band must lie in [0, 1), got {self.break_band}")


_INCREMENT_FIELDS = ("u", "bforce", "stress", "surface_stress", "force", "E_t", "nu_t", "kn_p",
                     "ks_p", "dc_flags")
# what a breakage event changes besides an increment's fields (restored when a sub-increment
# is halved; the geometry derived from bond_state then by refresh_geometry)
_FRACTURE_FIELDS = _INCREMENT_FIELDS + ("bond_state", "just_broken")
# Forces below this fraction of the largest force sum the run has carried are round-off of the
# incremental updates (F += k du accumulates ~1e-16 of the largest force ever carried): once a
# specimen has parted, its unbalance is measured against this floor, not against its own
# vanishing forces.
FORCE_FLOOR = 1e-6


def _trapezoidal_predictor(st, du0: np.ndarray, rtol: float, system: LinearSystem,
                           stats: ImplicitStats | None) -> np.ndarray:
    """Heun's predictor for a DC increment: solve with the start tangent, read the tangent
    at the predicted end, restore the start and leave k_n, k_s at the mean of the two (the
    caller's solve then takes the increment with it). Returns the predicted du (N, 3), the
    corrector's initial guess."""
    saved = {name: getattr(st, name).copy() for name in _INCREMENT_FIELDS}
    equilibrium_step(st, du0, rtol, system, stats)
    du_pred = st.u - saved["u"]
    kn1, ks1 = st.kn_p.copy(), st.ks_p.copy()
    for name, val in saved.items():
        getattr(st, name)[...] = val
    st.kn_p[:] = 0.5 * (saved["kn_p"] + kn1)
    st.ks_p[:] = 0.5 * (saved["ks_p"] + ks1)
    return du_pred


def force_sum(st) -> float:
    """The denominator of the unbalanced-force ratio (kernels.unbalanced_ratio), N: over the
    placed particles, |f_ext|_1 plus |F_n| + |F_s|_1 of each of their bonds."""
    act = st.active
    ends = act[st.bond_i].astype(float) + act[st.bond_j]
    return float(np.abs(st.fext[act]).sum() + np.abs(st.bforce).sum(axis=1) @ ends)


def bond_normal_deformation(st) -> np.ndarray:
    """(B,) u_n = n . (u_j - u_i) - un_ref (m, elongation positive): the breakage measure of
    :func:`dlsm.kernels.bond_forces` (Eq. 14, small-strain form, counted from placement)."""
    d = st.u[st.bond_j] - st.u[st.bond_i]
    return np.einsum("ij,ij->i", st.bgeo[:, :3], d) - st.un_ref


def overloaded_bonds(st) -> tuple[np.ndarray, np.ndarray]:
    """(indices, u_n / u_n*) of the active bonds at or over their ultimate normal deformation
    (u_n >= u_n*: the spring no longer holds, Eq. 11)."""
    un = bond_normal_deformation(st)
    idx = np.nonzero((st.bond_state == kernels.BOND_ACTIVE) & (un >= st.un_star))[0]
    return idx, un[idx] / st.un_star[idx]


def break_bonds(st, idx: np.ndarray) -> None:
    """Break bonds ``idx`` for good (Eq. 11): normal and shear spring together, forces zero,
    state BOND_BROKEN, the particles' geometry (CSR entries, least-squares inverse) refreshed:
    what :func:`dlsm.kernels.bond_forces` does on breakage."""
    st.bond_state[idx] = kernels.BOND_BROKEN
    st.just_broken[idx] = 1
    st.bforce[idx] = 0.0
    st.refresh_geometry()


@dataclass
class _Run:
    """What the driver carries between equilibria: the settings, the linear system, the
    stats and the largest force sum seen (FORCE_FLOOR)."""

    settings: ImplicitSettings
    system: LinearSystem
    stats: ImplicitStats | None
    force_max: float = 0.0

    def converged(self, st, ratio: float) -> bool:
        if ratio < self.settings.tol:
            return True
        den = force_sum(st)
        self.force_max = max(self.force_max, den)
        floor = FORCE_FLOOR * self.force_max
        return bool(den < floor and ratio * den < self.settings.tol * floor)


def _equilibrate(st, run: _Run, du0: np.ndarray | None, predict: bool) -> tuple[int, float, bool]:
    """Tangent solves at the current loads until the unbalanced-force ratio is below tol (or
    max_iterations); the first takes the prescribed increment ``du0`` (None: none), with
    Heun's predictor first if ``predict`` and the state is DC with the trapezoidal scheme.
    Returns (solves, ratio, converged)."""
    s = run.settings
    solves = 0
    guess = None
    if predict and st.is_dc and s.scheme == "trapezoidal":
        guess = _trapezoidal_predictor(st, du0, max(s.rtol, s.predictor_rtol), run.system,
                                       run.stats)
        solves += 1
    first, ratio, ok = True, np.inf, False
    while solves < s.max_iterations:
        res = equilibrium_step(st, du0 if first else None, s.rtol, run.system, run.stats,
                               guess if first else None)
        first = False
        solves += 1
        ratio = res.ratio
        if not np.isfinite(ratio):
            raise FloatingPointError(f"implicit solver: non-finite unbalanced-force ratio {ratio}")
        run.force_max = max(run.force_max, force_sum(st))
        ok = run.converged(st, ratio)
        if ok:
            break
    return solves, ratio, ok


def _cascade(st, run: _Run, cap: int | None) -> tuple[bool, int, int, int, float, bool]:
    """Event-driven breakage at fixed load: while some bond is over u_n*, break the most
    overloaded one (or the band of ImplicitSettings.break_band) and re-solve to equilibrium.
    Stops unsettled after ``cap`` events (None: no cap). Returns (settled, events, bonds
    broken, solves, last ratio, all equilibria converged); ratio is nan if no event."""
    band = run.settings.break_band
    events = broken = solves = 0
    ratio, ok = float("nan"), True
    while True:
        idx, over = overloaded_bonds(st)
        if idx.size == 0:
            return True, events, broken, solves, ratio, ok
        if cap is not None and events >= cap:
            return False, events, broken, solves, ratio, ok
        if band > 0.0:
            sel = idx[over >= (1.0 - band) * over.max()]
        else:
            sel = idx[[int(np.argmax(over))]]  # ties: the lowest bond index (deterministic)
        break_bonds(st, sel)
        events += 1
        broken += sel.size
        n, ratio, conv = _equilibrate(st, run, None, predict=False)
        solves += n
        ok = ok and conv


def quasi_static(st, cond, increments, settings: ImplicitSettings = ImplicitSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True,
                 stats: ImplicitStats | None = None, system: LinearSystem | None = None,
                 checkpoint_path=None, checkpoint_every_steps: int = 0, resume: bool = False):
    """The implicit twin of :func:`dlsm.solvers.explicit.quasi_static`: same increments, same
    placement rules (staged construction), same :class:`History` (``steps`` counts solves,
    ``broken`` the bonds broken in the increment).

    Per increment: place the named sets, apply the load factors, move displacement controls to
    their targets, then tangent solves (:func:`equilibrium_step`) until the unbalanced-force
    ratio is below ``settings.tol``. One :class:`LinearSystem` serves the whole run (pattern
    and AMG aggregation reused while the active bonds stay); ``system``: one to use (and leave
    open) instead, e.g. across calls of one increment each. ``stats``: filled with timings.

    Fracture (``st.settings.fracture``), event-driven: after each equilibrium, while some
    active bond has u_n >= u_n* (Eq. 11), break the most overloaded one (largest u_n / u_n*;
    normal and shear spring together, for good) and re-solve at the same load. If that cascade
    has not settled after ``settings.max_events`` events, the state goes back to the start of
    the (sub-)increment and it is taken in two halves (load factors and control targets
    linearly interpolated), down to ``settings.max_halvings`` halvings; at that depth the
    cascade runs until no bond is over u_n*. The pattern covers the placed bonds (broken ones
    get zero stiffness) and the matrix structure and AMG aggregation are kept across events
    (:class:`LinearSystem`, sticky). Events, re-solves and halvings go to ``stats``.

    Checkpoints (the explicit driver's keywords, :mod:`dlsm.checkpoint`): with
    ``checkpoint_path`` a checkpoint is written after every increment (state, conditions,
    history, and the solver's own state: the largest force sum seen, the linear system's
    :meth:`LinearSystem.checkpoint_state`); SIGINT/SIGTERM during an increment are acted on at
    its end, after its checkpoint (:class:`dlsm.solvers.explicit._Interrupts`: KeyboardInterrupt
    or SystemExit(143)). The increment is the unit: its solves (and a fracture increment's
    cascade and halvings) are not interrupted, so ``checkpoint_every_steps`` (>= 0) is accepted
    for the explicit driver's signature and ignored. ``resume``: continue from the checkpoint
    at checkpoint_path if there is one (finished increments skipped, ``st``, ``cond`` and a
    passed ``system`` restored in place; a checkpoint of other increments, settings or measured
    sets is refused): the result is bit for bit that of an uninterrupted run (the direct solve
    is a function of the matrix alone, the sticky mask is restored; on the GMRES + GAMG path
    the preconditioner is set up again with the values the interrupted run had set it up with
    and then reused, see :meth:`LinearSystem.restore_state`). ``stats`` counts the work done in
    this call only.
    """
    import os

    from dlsm.errors import InputError
    from dlsm.solvers.explicit import (History, Progress, _Interrupts, _run_id, check_finite,
                                       check_run_arguments, place_and_check, record)

    sets = check_run_arguments(st, measure_sets, checkpoint_path, checkpoint_every_steps, resume)
    fracture = bool(st.settings.fracture)
    hist = History()
    bar = Progress(len(increments), "dlsm implicit", enabled=progress)
    own = system is None
    if own:
        system = LinearSystem(sticky=fracture)
    system.sticky = system.sticky or fracture
    system.keep_setup = system.keep_setup or checkpoint_path is not None
    patterns0, precs0 = system.patterns, system.preconditioners
    run = _Run(settings, system, stats, force_sum(st))
    run_id = "implicit " + _run_id(list(increments), settings, sets)
    start_k = 0
    if resume and os.path.exists(checkpoint_path):
        from dlsm import checkpoint as ckp

        ck = ckp.read_for_run(checkpoint_path, run_id)
        ckp.restore_into(st, cond, ck)
        hist, start_k = ck.history, ck.increment_index
        run.force_max = float(ck.aux["force_max"])
        system.restore_state(ck.aux)

    def save(k_done: int) -> None:
        if checkpoint_path is not None:
            from dlsm.checkpoint import save_checkpoint

            save_checkpoint(checkpoint_path, st, cond, hist, k_done, None,
                            {"run": run_id, "solver": "implicit"},
                            {"force_max": float(run.force_max), **system.checkpoint_state()})

    intr = _Interrupts(checkpoint_path is not None)
    intr.__enter__()
    try:
        for k in range(start_k, len(increments)):
            incr = increments[k]
            place_and_check(st, cond, incr, k)
            label = incr.label or f"increment {k + 1}"
            f0 = {n: float(cond.factors[n]) for n in incr.factors}
            controls = {}
            for name, target in incr.displacements_m.items():
                idx, c = cond.controls[name]
                controls[name] = (idx, c, st.u[idx, c].copy(), float(target))
            s0, depth = 0.0, 0
            solves, broken, events, halvings = 0, 0, 0, 0
            ratio, converged = np.inf, True
            while s0 < 1.0:
                s1 = min(1.0, s0 + 0.5 ** depth)
                saved = None
                if fracture:
                    saved = ({n: getattr(st, n).copy() for n in _FRACTURE_FIELDS},
                             dict(cond.factors), (solves, broken, events, ratio, converged))
                for n, f in incr.factors.items():
                    cond.factors[n] = f0[n] + s1 * (float(f) - f0[n])
                cond.apply(st)
                du0 = np.zeros_like(st.u)
                for idx, c, ua, ub in controls.values():
                    du0[idx, c] = (ua + s1 * (ub - ua)) - st.u[idx, c]
                n, ratio, ok = _equilibrate(st, run, du0, predict=True)
                solves += n
                converged = converged and ok
                if fracture:
                    cap = settings.max_events if depth < settings.max_halvings else None
                    settled, ev, nb, n, r, ok = _cascade(st, run, cap)
                    solves += n
                    events += ev
                    broken += nb
                    if stats is not None:
                        stats.break_events += ev
                        stats.bonds_broken += nb
                        stats.break_solves += n
                        stats.uncapped += int(cap is None and ev > settings.max_events)
                    if not settled:  # back to the sub-increment's start, take it in halves
                        fields, factors, counters = saved
                        for name, val in fields.items():
                            getattr(st, name)[...] = val
                        st.refresh_geometry()
                        cond.factors.clear()
                        cond.factors.update(factors)
                        cond.apply(st)
                        solves_kept = solves  # the work is spent: count it
                        solves, broken, events, ratio, converged = counters
                        solves = solves_kept
                        depth += 1
                        halvings += 1
                        if stats is not None:
                            stats.halvings += 1
                            stats.bonds_broken -= nb
                        if progress:
                            bar.close()
                            sys.stderr.write(f"dlsm: {label}: breakage cascade not settled after "
                                             f"{settings.max_events} events: sub-increment halved "
                                             f"(1/{2 ** depth} of the increment)\n")
                        continue
                    if ev:
                        ratio = r
                        converged = converged and ok
                s0 = s1
            check_finite(st, label)
            hist.label.append(label)
            hist.steps.append(solves)
            hist.ratio.append(ratio)
            hist.converged.append(converged)
            hist.factors.append(dict(cond.factors))
            hist.broken.append(broken)
            hist.mass_scaling.append((1.0, 1.0))
            hist.dt.append(0.0)
            if stats is not None:
                stats.events_per_increment.append(events)
                stats.halvings_per_increment.append(halvings)
            record(st, hist, sets)
            bar.update(k + 1)
            if not converged:
                bar.close()
                sys.stderr.write(f"dlsm: warning: {label}: {solves} implicit solves left the "
                                 f"unbalanced-force ratio at {ratio:.2e} > tol {settings.tol:.1e}\n")
            save(k + 1)
            if intr.pending is not None:
                bar.close()
                intr.stop(f"checkpoint after {label} written to {checkpoint_path}")
    finally:
        intr.restore()
        if own:
            system.close()
        if stats is not None:
            stats.patterns += system.patterns - patterns0
            stats.preconditioners += system.preconditioners - precs0
    bar.close()
    return hist
