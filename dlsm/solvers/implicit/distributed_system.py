"""The implicit solver's linear system on the distributed layout (dlsm.solvers.distributed):
each rank solves for the dofs of the particles it owns.

The Krylov operator is a PETSc shell matrix: the product K v of the rank's owned rows is the
serial matrix-free product (dlsm.operations.internal_force, the same numba kernels) on the
rank's local lattice, after the owners' v has gone to the ghosts (two layers: an owned row of
K reaches two hops). The preconditioner is the two-level multigrid of the serial path
(dlsm.solvers.implicit.multigrid): each rank assembles the coarse rows of the coarse nodes it
owns (their anchors in its box) and the interpolation rows of its particles, with global
numbers (owned particles and coarse nodes numbered rank by rank, the others' numbers from
their owners through the DMDA); with multigrid off, GAMG on the one-hop spring matrix, each
rank assembling its particles' rows. GMRES and GAMG are PETSc's,
over PETSc.COMM_WORLD. The solution's ghost rows are filled from their owners before it is
returned, so the driver updates the local state as in a serial run.

Scope: linear elastic and Duncan-Chang increments (the trapezoidal predictor included), staged
placement and breakage events (the most overloaded bond chosen over the ranks by the layout,
dlsm.solvers.distributed.Ranks.choose_bonds; in a fracture run the spring matrix's pattern
covers the placed bonds, broken ones with zero values, so that an event keeps the structure
and GAMG's aggregation). Checkpoints (each rank its own) hold, besides the state, the
system's kept structure and, in a checkpointed run, the values its GAMG was set up with: a
resumed run sets GAMG up with those and then takes the current values, as the interrupted run
did, so it solves bit for bit as that run would have.
"""

from __future__ import annotations

import numpy as np

from dlsm import operations as ops
from dlsm.memory import load_petsc
from dlsm.solvers.implicit import multigrid
from dlsm.solvers.implicit.assembly import eliminated_unit, rigid_body_vectors
from dlsm.solvers.implicit.linear_system import (
    LinearSystem,
    LinearSystemSettings,
    gmres_gamg,
)


def coarse_numbers(part, co: multigrid.Coarsening) -> tuple[np.ndarray, np.ndarray, int]:
    """(nc,) each local coarse node's number in the distributed coarse system (-1 where this
    rank never needs it), (nc,) bool the ones this rank owns, and the global count. A coarse
    node is owned by the rank whose box holds its anchor (its grid position, clamped to the
    grid); the owners number theirs rank by rank, the others read them at the anchors (the
    ghosted box holds every anchor an owned row or an owned particle's parents reach)."""
    from dlsm.solvers.distributed import allreduce, exchange_at_nodes, in_box

    anchor = np.minimum(co.pos, np.array(part.da.getSizes()) - 1)
    owned = in_box(anchor, part.da.getRanges())
    n_own = int(np.count_nonzero(owned))
    start = int(part.comm.tompi4py().exscan(n_own) or 0)
    total = int(allreduce(part, float(n_own), "sum"))
    got = exchange_at_nodes(part, anchor[owned], start + np.arange(n_own, dtype=float), anchor)
    return np.rint(np.nan_to_num(got, nan=-1.0)).astype(np.int64), owned, total


def global_numbers(part) -> tuple[np.ndarray, int, int]:
    """(n,) each local particle's number in the distributed system (owned particles numbered
    rank by rank in their local order, a ghost's from its owner), the first number this rank
    owns and the global count."""
    from dlsm.solvers.distributed import allreduce, exchange_arrays

    comm = part.comm.tompi4py()
    n_own = int(np.count_nonzero(part.owned))
    start = int(comm.exscan(n_own) or 0)
    total = int(allreduce(part, float(n_own), "sum"))
    num = np.zeros((part.owned.size, 1))
    num[part.owned, 0] = start + np.arange(n_own)
    exchange_arrays(part, [num])  # float64 holds the numbers exactly (< 2^53)
    return np.rint(num[:, 0]).astype(np.int64), start, total


class DistributedOperator:
    """The eliminated K's owned rows applied to a distributed vector (petsc4py's Python-matrix
    protocol): free rows K P v, P zeroing the ``fixed`` dofs, fixed rows ``unit`` v, as
    :class:`dlsm.solvers.implicit.assembly.KOperator` on the whole lattice."""

    def __init__(self, st, fixed: np.ndarray, unit: float):
        self.st = st
        self.part = st.layout.part
        self.fixed = fixed
        self.unit = float(unit)
        self._w = np.zeros((st.n_particles, 3))
        self._work = ops.ForceWork.for_state(st, strain=st.strain)  # as KOperator's
        self.calls = 0
        self.diagonal: np.ndarray | None = None  # (3 n_owned,) the multigrid's Jacobi diagonal

    def getDiagonal(self, mat, d) -> None:  # petsc4py's protocol: the fine level's Jacobi
        d.array[:] = self.diagonal

    def mult(self, mat, x, y) -> None:
        from dlsm.solvers.distributed import exchange_arrays

        own = self.part.owned
        w = self._w
        x3 = x.array_r.reshape(-1, 3)
        w[own] = x3
        exchange_arrays(self.part, [w])
        w[self.fixed] = 0.0
        force = ops.internal_force(self.st, w, self._work)
        yo = -force[own]
        fx = self.fixed[own]
        yo[fx] = self.unit * x3[fx]
        y.array[:] = yo.reshape(-1)
        self.calls += 1


class DistributedSystem(LinearSystem):
    """:class:`LinearSystem`'s interface (assemble, solve, close, counters) for a state on a
    distributed layout: always the matrix-free path (the module docstring). The spring matrix's
    values and kept entries are the serial path's (LinearSystem._compact on the local lattice);
    the owned rows go to PETSc. The preconditioner takes the current values at every solve
    (GAMG keeps its aggregation while the kept structure stays; a fracture run sets it up again
    when a solve needs LinearSystemSettings.rebuild_factor times the iterations of the first
    after the last set-up, as the serial system)."""

    def __init__(self, settings: LinearSystemSettings = LinearSystemSettings(), sticky: bool = False,
                 keep_setup: bool = False):
        super().__init__(settings, sticky, keep_setup)
        self.mode = "matrix-free"
        self._numbers: tuple | None = None
        self._rows: tuple | None = None
        self._cnum: tuple | None = None  # the multigrid: coarse_numbers of the local coarse grid

    def assemble(self, st, fixed: np.ndarray) -> None:
        part = st.layout.part
        if self._numbers is None:
            self._numbers = global_numbers(part)
        fx = np.ascontiguousarray(fixed, dtype=np.bool_)
        unit = eliminated_unit(st)
        self._preconditioner_matrix(st, fx, unit)
        if self._coarse:  # PETSc's fine level holds the owned rows' diagonal
            self._diag = self._diag.reshape(-1, 3)[part.owned].reshape(-1)
        if self.operator is None or self.operator.st is not st:
            self.operator = DistributedOperator(st, fx, unit)
        self.operator.fixed, self.operator.unit = fx, unit

    def _multigrid(self, st) -> bool:
        """Whether the preconditioner is the geometric multigrid (settings.multigrid): the
        rank's local coarse grid and its numbers over the ranks, once."""
        if self._coarse is None:
            self._coarse = False
            if self.settings.multigrid:
                from dlsm.solvers.distributed import grid_nodes

                part = st.layout.part
                ijk = grid_nodes(part)
                h = float(st.lattice.spacing)
                self._coarse = multigrid.coarsening(ijk, tuple(part.da.getSizes()),
                                                    st.lattice.x0[0] - ijk[0] * h, h,
                                                    st.lattice.plane_axis)
                self._cnum = coarse_numbers(part, self._coarse)
        return bool(self._coarse)

    def _owned_rows(self, st) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The compacted preconditioner matrix's owned rows as PETSc's CSR (offsets, global
        columns sorted within each row, values); the structure's part kept while it stays.
        The spring matrix's rows are the owned particles', the multigrid's coarse matrix's
        the owned coarse nodes'."""
        data = self._csr[2]
        if self._new_structure or self._rows is None:
            if self._coarse:
                num, owned, _ = self._cnum
                self._rows = self._owned_structure(np.nonzero(owned)[0], num)
            else:
                self._rows = self._owned_structure(np.nonzero(st.layout.part.owned)[0],
                                                   self._numbers[0])
        ptr, cols, take = self._rows
        return ptr, cols, data[take]

    def _owned_structure(self, own: np.ndarray, num: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(offsets, sorted global columns, the positions of their values in the compacted
        local CSR) of the block rows ``own``, columns numbered by ``num``."""
        indptr, indices, _ = self._csr
        rows = (3 * own[:, None] + np.arange(3)[None, :]).reshape(-1)
        counts = indptr[rows + 1] - indptr[rows]
        first = np.repeat(indptr[rows] - np.cumsum(counts) + counts, counts)
        sel = first + np.arange(int(counts.sum()))
        far = num[indices[sel] // 3]
        if far.size and far.min() < 0:
            raise RuntimeError("distributed system: a column beyond the ghost layers")
        cols = 3 * far + indices[sel] % 3
        row_of = np.repeat(np.arange(rows.size), counts)
        order = np.lexsort((cols, row_of))
        ptr = np.zeros(rows.size + 1, dtype=indptr.dtype)
        np.cumsum(counts, out=ptr[1:])
        return ptr, cols[order].astype(indices.dtype), sel[order]

    def _near_null_space(self, st, M):
        """The six rigid-body modes of M's owned rows (the owned particles, or coarse nodes),
        orthonormal over the ranks."""
        if self._coarse:
            x = self._coarse.x[self._cnum[1]]
        else:
            x = st.lattice.x0[st.layout.part.owned]
        c = st.layout.sum(np.concatenate([x.sum(axis=0), [x.shape[0]]]))
        modes = rigid_body_vectors(x - c[:3] / c[3])  # about the whole lattice's centroid
        vecs = []
        for k in range(6):  # Gram-Schmidt with global dot products
            v = M.createVecRight()
            v.array[:] = modes[:, k]
            for q in vecs:
                v.axpy(-q.dot(v), q)
            v.scale(1.0 / v.norm())
            vecs.append(v)
        return vecs

    def solve(self, st, b: np.ndarray, rtol: float,
              x0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """The local x (3n: owned rows solved, ghost rows from their owners) with A x = b on
        the owned rows of ``b`` (3n, local); returns (x, iterations)."""
        from dlsm.solvers.distributed import exchange_arrays

        PETSc = load_petsc()
        part = st.layout.part
        comm = part.comm
        own = part.owned
        n_own = 3 * int(np.count_nonzero(own))
        sizes = (n_own, 3 * self._numbers[2])
        msizes = (3 * int(np.count_nonzero(self._cnum[1])), 3 * self._cnum[2]) if self._coarse else sizes
        ptr, cols, vals = self._owned_rows(st)
        ps = self._petsc
        fresh = not ps or self._new_structure or self._rebuild
        # after restore_state: set up with the interrupted run's set-up values, then the current
        replay = self._replay if (fresh and not ps and not self._new_structure
                                  and not self._rebuild) else None
        self._replay = None
        if not fresh:
            ps["M"].setValuesCSR(ptr, cols, vals)
            ps["M"].assemble()
            if "P" in ps:  # the multigrid: its fine level's diagonal and eigenvalues too
                ps["A"].assemble()
            self.value_updates += 1
        else:
            self.close()
            self._rebuild = False
            self.preconditioners += 1
            if self.keep_setup and replay is None:
                self._setup_data = self._csr[2].copy()
            setup = vals if replay is None else replay[self._rows[2]]
            M = PETSc.Mat().createAIJ(size=(msizes, msizes), bsize=3, csr=(ptr, cols, setup),
                                      comm=comm)
            vecs = self._near_null_space(st, M)
            A = PETSc.Mat().createPython((sizes, sizes), context=self.operator, comm=comm)
            A.setUp()
            prefix = f"dlsm_implicit_{id(self)}_"
            if self._coarse:
                interp = multigrid.Interpolation(self._coarse, self._kept_weights(),
                                                 np.nonzero(own)[0],
                                                 self._cnum[0], M.createVecRight())
                P = multigrid.interpolation_matrix(interp, sizes, msizes, comm)
                ksp, null = multigrid.gmres_mg(A, P, M, vecs, comm, prefix)
                ps.update(P=P, prefix=prefix)
            else:
                ksp, null = gmres_gamg(M, vecs, comm, prefix)
            ps.update(M=M, ksp=ksp, null=null, vecs=vecs, A=A, rhs=A.createVecLeft(),
                      x=A.createVecRight())
        M, ksp, A, rhs, x = ps["M"], ps["ksp"], ps["A"], ps["rhs"], ps["x"]
        A.setPythonContext(self.operator)
        ksp.setOperators(A, A if "P" in ps else M)
        if "P" in ps:  # the values are the current ones at every solve
            self._fine_level(ksp, self._current_fine(ps))
        if replay is not None:  # the old set-up (GAMG's aggregation), then the current values
            ksp.setUp()
            M.setValuesCSR(ptr, cols, vals)
            M.assemble()
            if "P" in ps:
                A.assemble()
            fresh = False
        ksp.setTolerances(rtol=rtol, atol=0.0, max_it=3000)
        rhs.array[:] = b.reshape(-1, 3)[own].reshape(-1)
        if x0 is not None:
            x.array[:] = x0.reshape(-1, 3)[own].reshape(-1)
        del vals
        self._handed_over()
        its = self._krylov(ksp, rhs, x, x0 is not None, sizes[1], fresh)
        out = np.zeros((st.n_particles, 3))
        out[own] = x.array_r.reshape(-1, 3)
        exchange_arrays(part, [out])
        return out.reshape(-1), its
