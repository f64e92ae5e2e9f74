"""The implicit solver's linear system: K du = r with the restrained dofs eliminated, solved by
GMRES + GAMG through petsc4py (or a sparse LU for small systems), its pattern, compacted
structure and preconditioner kept between solves; the matrix-free path; MPI row partition.

The Krylov method is GMRES (K is not symmetric), right-preconditioned (rtol bounds the true
residual), with PETSc's smoothed-aggregation AMG and the lattice's six rigid-body modes as
near-null space; GAMG's smoother uses the preconditioner matrix (pc_use_amat false: on the
matrix-free path the Krylov operator is a Python product). The measured choices of these
options and thresholds: docs/measurements.md, implicit solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dlsm.kernels import assembly as kassembly
from dlsm.layout import mpi_size
from dlsm.memory import LARGE_BUILD_PARTICLES, load_petsc, trim
from dlsm.solvers.implicit import multigrid
from dlsm.solvers.implicit.assembly import (
    DROP_BELOW,
    FRACTURE_MATRIX_FREE_ABOVE_BYTES,
    MATRIX_FREE_ABOVE_BYTES,
    SPRING_SHEAR,
    KOperator,
    Pattern,
    assembled_bytes,
    eliminated_unit,
    generic_mask,
    index_dtype,
    pattern_key,
    rigid_body_modes,
    spring_ks,
    spring_kv_to_kn,
    spring_pattern,
    stiffness_pattern,
)

PETSC_OPTIONS = {"ksp_type": "gmres", "ksp_gmres_restart": multigrid.GMRES_RESTART,
                 "ksp_pc_side": "right", "pc_type": "gamg", "pc_gamg_threshold": 0.02,
                 "pc_gamg_reuse_interpolation": "true", "pc_use_amat": "false"}


def gmres_gamg(M, vecs: list, comm, prefix: str):
    """(KSP, near-null space) for the preconditioner matrix ``M``: PETSC_OPTIONS under the
    options ``prefix`` (removed again after the set-up, so that nothing leaks into other
    solvers), GAMG told the rigid-body modes ``vecs`` (PETSc vectors)."""
    PETSc = load_petsc()
    null = PETSc.NullSpace().create(vectors=vecs, comm=comm)
    M.setNearNullSpace(null)
    ksp = PETSc.KSP().create(comm=comm)
    opts = PETSc.Options()
    for key, val in PETSC_OPTIONS.items():
        opts[prefix + key] = val
    ksp.setOptionsPrefix(prefix)
    ksp.setFromOptions()
    for key in PETSC_OPTIONS:
        opts.delValue(prefix + key)
    return ksp, null


def release_krylov_basis(ksp, n: int) -> None:
    """Free GMRES's basis (24 B per particle per vector, 25 vectors after 20 iterations) until
    the next solve: a new GMRES of the same restart; the preconditioner's set-up stays (the
    KSP's side, tolerances and PC are kept by a type change). A system of ``n`` unknowns from
    a large lattice's size on also hands the freed pages back (they would stay resident
    through the bond update, the run's peak)."""
    ksp.setType("preonly")
    ksp.setType("gmres")
    ksp.setGMRESRestart(multigrid.GMRES_RESTART)
    if n >= 3 * LARGE_BUILD_PARTICLES:
        trim()


class Partition:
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


@dataclass(frozen=True)
class LinearSystemSettings:
    """How a :class:`LinearSystem` solves (fixed for a run).

    direct_below: unknowns below which a sparse LU (scipy) solves instead of GMRES + GAMG (the
        two-hop stencil fills a 3D lattice's LU fast: docs/measurements.md, implicit solver).
    rebuild_factor (fracture runs, sticky): the aggregation is set up again when a solve needs
        more than this times the Krylov iterations of the first solve after the last set-up (a
        crack the old aggregates straddle).
    lag_factor (matrix-free path): the preconditioner keeps the spring-matrix values it last
        took (GAMG is not set up again for them: the operator is the exact K, so the answer is
        the same to the Krylov tolerance) until a solve needs more than lag_factor times the
        iterations of the first solve after they were taken; the next solve then takes the
        current values.
    matrix_free: True/False forces the path, None chooses it by size: matrix-free when
        :func:`assembled_bytes` exceeds ``matrix_free_above_bytes`` (sticky runs: at least
        FRACTURE_MATRIX_FREE_ABOVE_BYTES).
    spring_shear: the shear share of the matrix-free path's spring matrix (assembly.SPRING_SHEAR).
    multigrid: the matrix-free path's preconditioner on a grid lattice in one process is the
        two-level geometric multigrid (dlsm.solvers.implicit.multigrid: no fine-level matrix);
        False: GAMG on the whole one-hop spring matrix (the path of a lattice off a grid).
    """

    direct_below: int = 1500
    rebuild_factor: float = 3.0
    lag_factor: float = 1.5
    matrix_free: bool | None = None
    matrix_free_above_bytes: float = MATRIX_FREE_ABOVE_BYTES
    spring_shear: float = SPRING_SHEAR
    multigrid: bool = True


class LinearSystem:
    """K du = r on all 3N dofs, solver-fixed dofs eliminated (rows: a diagonal entry; columns
    dropped), kept between solves: the two-hop pattern is rebuilt only when the active bonds
    change, and the PETSc matrix, KSP and GAMG aggregation are reused for new values while the
    kept entries (see DROP_BELOW) stay the same.

    sticky (fracture runs): the pattern covers the placed bonds, broken ones included with zero
    values, and an entry once kept stays in the compacted structure (union of the kept sets), so
    a broken bond changes values only: the PETSc matrix and the GAMG aggregation are reused
    across breakage events (set up again per LinearSystemSettings.rebuild_factor).
    Matrix-free path (LinearSystemSettings.matrix_free): the Krylov operator is
    :class:`KOperator` (exact K, never assembled), the preconditioner on a grid lattice the
    two-level multigrid (dlsm.solvers.implicit.multigrid: M is then its coarse matrix), off a
    grid GAMG on the one-hop spring matrix (sticky: either pattern over the placed bonds, as
    the assembled path's), with lagged values; no direct solve. ``mode`` says which path the last
    assembly took ("assembled" or "matrix-free").
    keep_setup (checkpointed runs; the driver sets it): keep a copy of the matrix values the
    preconditioner was last set up with (one float per kept entry), and of the values it holds
    (matrix-free: lagged), so that :meth:`checkpoint_state` / :meth:`restore_state` can rebuild,
    after a resume, the very GAMG aggregation and values the interrupted run was using (the
    multigrid: also its fine level's diagonal and Chebyshev bound).
    Counters: patterns (patterns built), preconditioners (PETSc set-ups from scratch),
    value_updates (preconditioner value refreshes on a kept set-up), lagged (matrix-free solves
    on lagged values). Call :meth:`close` when done (frees PETSc objects)."""

    def __init__(self, settings: LinearSystemSettings = LinearSystemSettings(), sticky: bool = False,
                 keep_setup: bool = False):
        self.settings = settings
        self.sticky = sticky
        self.keep_setup = keep_setup
        self.mode = ""
        self.operator: KOperator | None = None
        self.pattern: Pattern | None = None
        self.patterns = 0
        self.preconditioners = 0
        self.value_updates = 0
        self.lagged = 0
        self._csr: tuple | None = None
        self._mask: np.ndarray | None = None
        self._new_structure = True
        self._setup_its = 0  # iterations of the first solve after the last set-up
        self._rebuild = False
        self._values_its = 0  # iterations of the first solve with the values M holds
        self._refresh = False  # the next (matrix-free) solve hands M the current values
        self._held_data: np.ndarray | None = None  # keep_setup: the values M holds
        self._petsc: dict = {}
        self._setup_data: np.ndarray | None = None
        self._replay: np.ndarray | None = None
        self._restored_key: np.ndarray | None = None
        self._coarse = None  # multigrid.Coarsening, False off a grid or with multigrid off
        self._mg_fixed: np.ndarray | None = None  # the fixed dofs of the multigrid's P
        self._kept: tuple | None = None  # (_mg_fixed, live, inv): see _kept_weights
        self._diag: np.ndarray | None = None  # the multigrid's spring diagonal, current
        # keep_setup: the fine level's (diagonal, bound) at the set-up and the last refresh
        self._setup_fine: tuple | None = None
        self._held_fine: tuple | None = None

    @property
    def preconditioner(self) -> str:
        """What preconditions the Krylov solves: "multigrid" (the matrix-free path on a grid
        lattice) or "gamg" (GAMG on the assembled K or on the spring matrix)."""
        return "multigrid" if self._coarse else "gamg"

    def checkpoint_state(self) -> dict:
        """What a resumed run needs to solve bit for bit as this system would: the path
        (mode), the sticky mask (kept entries, history dependent), the last compacted
        structure's row offsets (the columns follow from the pattern and the mask), the
        preconditioner's set-up iteration count and rebuild flag, and, if a PETSc
        preconditioner is live and keep_setup is on, the values it was set up with.
        name -> ndarray or JSON value (:func:`dlsm.checkpoint.save_checkpoint` aux)."""
        out: dict = {"ls.mode": self.mode, "ls.setup_its": int(self._setup_its),
                     "ls.rebuild": bool(self._rebuild), "ls.live": bool(self._petsc),
                     "ls.values_its": int(self._values_its), "ls.refresh": bool(self._refresh)}
        if self._mask is not None:
            out["ls.mask"] = self._mask
            out["ls.key"] = self.pattern.key
        if self._csr is not None:
            out["ls.indptr"] = self._csr[0]
        if self._mg_fixed is not None:
            out["ls.mg_fixed"] = self._mg_fixed
        if self._petsc and self._setup_data is not None:
            out["ls.setup_data"] = self._setup_data
            if self._held_data is not None:
                out["ls.held_data"] = self._held_data
            for name, fine in (("setup", self._setup_fine), ("held", self._held_fine)):
                if fine is not None:
                    out[f"ls.{name}_diag"], out[f"ls.{name}_bound"] = fine[0], float(fine[1])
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
        self._csr = (np.array(d["ls.indptr"]), None, None) if "ls.indptr" in d else None
        self._new_structure = self._csr is None
        sd = d.get("ls.setup_data")
        self._replay = np.array(sd) if sd is not None else None
        self._mg_fixed = np.array(d["ls.mg_fixed"]) if "ls.mg_fixed" in d else None
        self._setup_fine, self._held_fine = (
            (np.array(d[f"ls.{k}_diag"]), float(d[f"ls.{k}_bound"])) if f"ls.{k}_diag" in d else None
            for k in ("setup", "held"))
        self._setup_data = self._replay
        if d["ls.live"] and self._replay is None:
            self._rebuild = True  # no set-up values kept: a fresh set-up (to Krylov tolerance)

    def assemble(self, st, fixed: np.ndarray) -> None:
        """Build (or refill) the eliminated matrix for the state's bonds and stiffnesses (the
        matrix-free path: the preconditioner matrix, and the operator)."""
        if not self.mode:
            mf = self.settings.matrix_free
            if mf is None:
                above = self.settings.matrix_free_above_bytes
                if self.sticky:
                    above = max(above, FRACTURE_MATRIX_FREE_ABOVE_BYTES)
                mf = assembled_bytes(st) > above
            self.mode = "matrix-free" if mf else "assembled"
        if self.mode == "matrix-free":
            self._assemble_springs(st, fixed)
            return
        pat = self._use_pattern(pattern_key(st, self.sticky),
                                lambda: stiffness_pattern(st, index_dtype(), placed=self.sticky))
        fx = np.ascontiguousarray(fixed, dtype=np.bool_)
        unit = eliminated_unit(st)

        def values(kn, ks, kv, out):
            lat = st.lattice
            kassembly.stiffness_values(st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_w,
                                       *st.entry_geometry(), st.ainv, kn, ks, st.volume, kv,
                                       st.volumetric, lat.pcell, st.cell_alive,
                                       lat.cell_fraction, lat.cells, float(lat.spacing),
                                       pat.ptr, pat.cols, fx, unit, out)

        self._compact(st, pat, values, st.ks_p)

    def _assemble_springs(self, st, fixed: np.ndarray) -> None:
        """The matrix-free path: the spring matrix (:meth:`_spring_matrix`) and the KOperator."""
        unit = eliminated_unit(st)
        fx = np.ascontiguousarray(fixed, dtype=np.bool_)
        self._preconditioner_matrix(st, fx, unit)
        self.operator = KOperator(st, fx, unit) if (
            self.operator is None or self.operator.st is not st) else self.operator
        self.operator.fixed, self.operator.unit = fx, unit

    def _preconditioner_matrix(self, st, fx: np.ndarray, unit: float) -> None:
        """The matrix-free path's preconditioner matrix: the multigrid's coarse matrix and
        (self._diag, all local dofs) its fine level's diagonal, or the spring matrix."""
        if self._multigrid(st):
            self._coarse_matrix(st, fx, unit)
            self._diag = multigrid.spring_diagonal(st, fx, unit, self.settings.spring_shear)
        else:
            self._spring_matrix(st, fx, unit)

    def _multigrid(self, st) -> bool:
        """Whether the preconditioner is the geometric multigrid (decided once per system:
        settings.multigrid, one process, a grid lattice); sets self._coarse."""
        if self._coarse is None:
            self._coarse = False
            if self.settings.multigrid and mpi_size() == 1:
                self._coarse = multigrid.lattice_coarsening(st.lattice) or False
        return bool(self._coarse)

    def _coarse_matrix(self, st, fx: np.ndarray, unit: float) -> None:
        """The multigrid's coarse matrix A_c = P^T S P (multigrid.coarse_values_function),
        compacted into self._csr as the spring matrix would be, its pattern over the placed
        bonds in sticky runs; new fixed dofs (a new P) make a new structure."""
        co = self._coarse
        pat = self._use_pattern(pattern_key(st, self.sticky),
                                lambda: multigrid.coarse_pattern(st, co, placed=self.sticky))
        shear = float(self.settings.spring_shear)
        new_fixed = self._mg_fixed is None or not np.array_equal(self._mg_fixed, fx)
        if new_fixed:
            self._mg_fixed = fx.copy()
        values = multigrid.coarse_values_function(st, co, pat, self._kept_weights(), unit, shear)
        self._compact(st, pat, values, spring_ks(st, shear))
        if new_fixed:
            self._new_structure = True

    def _kept_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """multigrid.kept_weights of the coarsening for the fixed dofs ``_mg_fixed``, made once
        per fixed set and shared by the coarse matrix's values and the interpolation."""
        if self._kept is None or self._kept[0] is not self._mg_fixed:
            self._kept = (self._mg_fixed, *multigrid.kept_weights(self._coarse, self._mg_fixed))
        return self._kept[1], self._kept[2]

    def _spring_matrix(self, st, fx: np.ndarray, unit: float) -> None:
        """The one-hop spring matrix (kernels.spring_stiffness_values), compacted as the
        assembled path's K, eliminated rows ``unit``; sticky (fracture runs): its pattern over
        the placed bonds, broken ones with zero values, so that a breakage event changes values
        only and GAMG keeps its aggregation."""
        pat = self._use_pattern(pattern_key(st, self.sticky),
                                lambda: spring_pattern(st, placed=self.sticky))
        shear = float(self.settings.spring_shear)
        kv_to_kn = spring_kv_to_kn(st)

        def values(kn, ks, kv, out):
            kassembly.spring_stiffness_values(st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_w,
                                              *st.entry_geometry(), kn, ks, shear,
                                              kv, kv_to_kn, pat.ptr, pat.cols, fx, unit, out)

        self._compact(st, pat, values, spring_ks(st, shear))

    def _use_pattern(self, key: np.ndarray, build) -> Pattern:
        """The pattern for ``key``: the current one while its key is the same, else ``build()``;
        a new pattern drops the kept-entries mask and the compacted structure, unless it is the
        one the mask of a restored checkpoint belongs to (restore_state, the same key)."""
        if self.pattern is None or not np.array_equal(self.pattern.key, key):
            keep = (self.pattern is None and self._restored_key is not None
                    and np.array_equal(self._restored_key, key))
            self.pattern = build()
            if not keep:
                self._mask = None
                self._csr = None  # a new structure
            self.patterns += 1
        self._restored_key = None
        return self.pattern

    def _compact(self, st, pat: Pattern, values, ks: np.ndarray) -> None:
        """Fill the values (``values(kn, ks, kv, out)``, the state's k_n and ``ks``) and compact them
        into self._csr with the DROP_BELOW rule, keeping every entry kept before: the generic
        mask (seeded once per pattern, see _generic_mask) and, in sticky fracture runs, the
        entries of broken bonds; a new structure when the pattern is new or the kept set grew."""
        if self._mask is None:
            self._mask = generic_mask(st, pat, values)
        vals = np.empty(pat.nnz)  # the pattern's values, compacted below
        values(st.kn_p, ks, st.kv_p, vals)
        counts = np.empty(pat.n_dofs, dtype=pat.sptr.dtype)
        added = kassembly.csr_keep_mask(pat.sptr, vals, DROP_BELOW, self._mask, counts)
        self._new_structure = self._csr is None or added > 0
        indptr = np.zeros(pat.n_dofs + 1, dtype=pat.sptr.dtype)
        np.cumsum(counts, out=indptr[1:])
        indices = np.empty(int(indptr[-1]), dtype=pat.sptr.dtype)
        data = np.empty(int(indptr[-1]))
        kassembly.csr_keep_fill(pat.ptr, pat.cols, pat.sptr, vals, self._mask, indptr, indices, data)
        del vals
        self._csr = (indptr, indices, data)

    def _handed_over(self) -> None:
        """The matrix-free path, after PETSc took (or lagged past) the values: drop ours and
        the column indices (PETSc holds its copy; the next assembly compacts new ones), keep
        the row offsets (that a structure exists, and its row counts)."""
        self._csr = (self._csr[0], None, None)

    def matrix(self) -> sp.csr_matrix:
        """The last assembled (eliminated, compacted) matrix: K, or on the matrix-free path
        the preconditioner's spring matrix (the multigrid: its coarse matrix)."""
        n = self.pattern.n_dofs
        indptr, indices, data = self._csr
        return sp.csr_matrix((data, indices, indptr), shape=(n, n))

    def solve(self, st, b: np.ndarray, rtol: float,
              x0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """x with A x = b for the last assembled A; returns (x, iterations). ``x0``: GMRES's
        initial guess (zero if None; PETSc's test stays |r| < rtol |b|, so a good guess saves
        iterations). Raises RuntimeError if GMRES does not converge."""
        mf = self.mode == "matrix-free"
        mg = mf and bool(self._coarse)
        n = 3 * st.n_particles if mg else self.pattern.n_dofs
        if n <= self.settings.direct_below and not mf:
            return spla.spsolve(self.matrix().tocsc(), b), 1
        PETSc = load_petsc()
        comm = PETSc.COMM_WORLD
        part = Partition(n, comm)
        mpart = Partition(self.pattern.n_dofs, comm) if mg else part  # the matrix M's rows
        indptr, indices, data = self._csr
        ps = self._petsc
        fresh = not ps or self._new_structure or self._rebuild
        # after restore_state: set up with the interrupted run's set-up values, then reuse
        replay = self._replay if (fresh and not ps and not self._new_structure
                                  and not self._rebuild) else None
        self._replay = None
        rows = mpart.csr(indptr, indices)
        # matrix-free: the preconditioner's values lag (lag_factor) unless refreshed
        take = not mf or self._refresh
        if not fresh:  # same pattern: new values, keep the aggregation
            if take:
                self._take_values(ps["M"], rows, mpart.values(indptr, data), data)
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
            M = PETSc.Mat().createAIJ(size=(mpart.sizes, mpart.sizes), bsize=3,
                                      csr=(*rows, mpart.values(indptr, setup)), comm=comm)
            vecs = []
            for v in rigid_body_modes(self._coarse.x if mg else st.lattice.x0).T:
                pv = M.createVecRight()
                pv.array[:] = v[mpart.lo:mpart.hi]
                vecs.append(pv)
            prefix = f"dlsm_implicit_{id(self)}_"
            if mf:  # GMRES on the exact K
                A = PETSc.Mat().createPython((part.sizes, part.sizes), context=self.operator,
                                             comm=comm)
                A.setUp()
                ps["A"] = A
            if mg:  # the two levels: K smoothed on the fine level, M the coarse matrix
                interp = multigrid.Interpolation(self._coarse, self._kept_weights())
                P = multigrid.interpolation_matrix(interp, part.sizes, mpart.sizes, comm)
                ksp, null = multigrid.gmres_mg(ps["A"], P, M, vecs, comm, prefix)
                ps.update(P=P, prefix=prefix, rhs=P.createVecLeft(), x=P.createVecLeft())
            else:  # GAMG on M (matrix-free: the spring matrix)
                ksp, null = gmres_gamg(M, vecs, comm, prefix)
                ps.update(rhs=M.createVecLeft(), x=M.createVecRight())
            ps.update(M=M, ksp=ksp, null=null, vecs=vecs)
        M, ksp, rhs, x = ps["M"], ps["ksp"], ps["rhs"], ps["x"]
        if mf:
            self.operator.partition = part
            ps["A"].setPythonContext(self.operator)
            ksp.setOperators(ps["A"], ps["A"] if mg else M)
        else:
            ksp.setOperators(M)
        ksp.setTolerances(rtol=rtol, atol=0.0, max_it=3000)
        if replay is not None:  # the old set-up, then the values the uninterrupted run held
            if mg:
                self._fine_level(ksp, self._setup_fine)
            ksp.setUp()
            held = data if take else self._held_data
            if held is not None:
                self._take_values(M, rows, mpart.values(indptr, held), held)
                if mg:
                    self._fine_level(ksp, self._current_fine(ps) if take else self._held_fine)
                    ksp.setUp()
            fresh = False
        elif mg and (fresh or take):  # the fine level's diagonal and Chebyshev bound
            fine = self._current_fine(ps)
            self._fine_level(ksp, fine)
            if self.keep_setup:
                if fresh:
                    self._setup_fine, self._held_fine = fine, None
                else:
                    self._held_fine = fine
        if mf:  # PETSc holds the values and the structure now
            data = held = setup = rows = indices = None
            self._handed_over()
        rhs.array[:] = b[part.lo:part.hi]
        if x0 is not None:
            x.array[:] = x0[part.lo:part.hi]
        its = self._krylov(ksp, rhs, x, x0 is not None, n, fresh)
        if fresh or take:
            self._values_its, self._refresh = max(1, its), False
        elif mf and its > self.settings.lag_factor * self._values_its:
            self._refresh = True  # the lagged values no longer fit: the next solve takes new
        return part.gather(x.array_r), its

    def _current_fine(self, ps) -> tuple[np.ndarray, float]:
        """The multigrid's fine-level values for the current state: (the spring diagonal,
        the bound of D^-1 K); each assembly makes a new diagonal, so the tuple stays valid."""
        self.operator.diagonal = self._diag
        return self._diag, multigrid.jacobi_bound(ps["A"], ps["A"].getComm())

    def _fine_level(self, ksp, fine: tuple[np.ndarray, float]) -> None:
        """Give the multigrid's fine level (Jacobi diagonal, Chebyshev bound) ``fine``; PETSc
        reads the diagonal at its next set-up."""
        self.operator.diagonal = fine[0]
        multigrid.set_smoother_bound(ksp, self._petsc["prefix"], fine[1])

    def _krylov(self, ksp, rhs, x, guess: bool, n: int, fresh: bool) -> int:
        """Solve with the set-up KSP (``guess``: x holds an initial guess), raise RuntimeError
        if GMRES does not converge on the ``n`` unknowns; a fresh set-up's iterations are the
        yardstick of the sticky runs' rebuild rule. Returns the iterations."""
        ksp.setInitialGuessNonzero(guess)
        ksp.solve(rhs, x)
        reason, its = ksp.getConvergedReason(), ksp.getIterationNumber()
        release_krylov_basis(ksp, n)
        if reason <= 0:
            raise RuntimeError(f"GMRES+GAMG did not converge on {n} unknowns "
                               f"(reason {reason}, {its} iterations)")
        if fresh:
            self._setup_its = max(1, its)
        elif self.sticky and its > self.settings.rebuild_factor * self._setup_its:
            self._rebuild = True  # the aggregation no longer fits the (cracked) matrix
        return its

    def _take_values(self, M, rows, local: np.ndarray, data: np.ndarray) -> None:
        """Hand the preconditioner matrix new values (same structure; GAMG keeps its
        aggregation and sets up its coarse operators for them at the next solve)."""
        M.setValuesCSR(*rows, local)
        M.assemble()
        if "P" in self._petsc:  # the multigrid: its fine level's diagonal and eigenvalues too
            self._petsc["A"].assemble()
        self.value_updates += 1
        if self.keep_setup and self.mode == "matrix-free":  # (assembled: the current K's)
            self._held_data = data.copy()

    def close(self) -> None:
        """Free the PETSc objects (the next solve sets them up again)."""
        for key in ("ksp", "A", "M", "P", "null", "rhs", "x"):
            obj = self._petsc.get(key)
            if obj is not None:
                obj.destroy()
        for v in self._petsc.get("vecs", []):
            v.destroy()
        self._petsc.clear()
