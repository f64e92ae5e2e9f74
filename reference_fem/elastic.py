"""Linear elasticity on a scene mesh, and the assembly/solve core the incremental solvers reuse.

Signs and units: SI (Pa, m, N), tension positive. Isotropic Hooke law with per-cell (DG0) E and
nu, so the same forms serve the linear-elastic reference, the Duncan-Chang tangent stiffness
(reassembled each increment) and staged construction (inactive cells get a tiny E).

The weak form solved for a displacement (or displacement increment) du:

    int C(E, nu) : eps(du) : eps(v) dx = int b.v dx + sum_faces int t.v ds - int sigma0 : eps(v) dx

where sigma0 is a per-cell stress already carried (zero for a plain linear solve; the current
stress for an incremental step, which makes the right-hand side the out-of-balance force).

Solvers: a MUMPS Cholesky factorisation of the rows without a Dirichlet condition
(``method="lu"``; ``"auto"`` picks it below ``direct_below_dofs``), or CG + GAMG with the six
rigid-body modes as near-nullspace (rtol 1e-10 by default), on all rows, or on the free rows
(modes restricted to them) in a plane slice.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np
import ufl
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh

from reference_fem import compat
from reference_fem.mesh import FEMMesh

# ------------------------------------------------------------------------------ problem data


@dataclass(frozen=True)
class Fixed:
    """Dirichlet condition on a face group: ``components`` (0=x, 1=y, 2=z) take ``values_m``
    (zeros by default). A roller is one component, e.g. ``Fixed("x0", (0,))``."""

    group: str
    components: tuple[int, ...] = (0, 1, 2)
    values_m: tuple[float, ...] | None = None


@dataclass(frozen=True)
class PointFixed:
    """Dirichlet condition at the mesh vertex nearest to ``point_m`` (within ``tol_m``)."""

    point_m: tuple[float, float, float]
    components: tuple[int, ...]
    values_m: tuple[float, ...] | None = None
    tol_m: float = 1e-7


@dataclass(frozen=True)
class Traction:
    """Surface load on a face group: a traction vector (Pa) plus a normal pressure (Pa, positive
    pushes into the body, i.e. t = -p n)."""

    group: str
    traction_pa: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pressure_pa: float = 0.0


@dataclass(frozen=True)
class SolverSettings:
    """method: "auto" | "cg" (CG + GAMG, rigid-body near-nullspace) | "lu" (direct: MUMPS
    Cholesky of the symmetric positive definite reduced system)."""

    method: str = "auto"
    rtol: float = 1e-10
    atol: float = 1e-30
    max_it: int = 2000
    direct_below_dofs: int = 30000


@dataclass
class Timings:
    assembly_s: float = 0.0
    solve_s: float = 0.0
    iterations: int = 0
    solves: int = 0


# ------------------------------------------------------------------------------ the model


def _dg0_set(f, dof_of_cell: np.ndarray, values: np.ndarray) -> None:
    """Write per-owned-cell values (n, *shape) into a DG0 Function and update ghosts."""
    bs = f.function_space.dofmap.index_map_bs
    vals = np.asarray(values, dtype=PETSc.ScalarType).reshape(len(dof_of_cell), bs)
    idx = (dof_of_cell[:, None] * bs + np.arange(bs)[None, :]).ravel()
    f.x.array[idx] = vals.ravel()
    f.x.scatter_forward()


class ElasticModel:
    """Displacement space, per-cell material fields and the forms on one FEMMesh.

    Attributes: fm (FEMMesh), V (vector Lagrange of ``degree``), E, nu (DG0 Functions, Pa and -),
    sigma0 (tensor DG0, Pa, tension positive), body (Constant, N/m^3), body_weight (DG0 scalar
    factor multiplying ``body``, 1 by default; staged construction sets 0 on inactive cells).
    """

    def __init__(self, fm: FEMMesh, degree: int = 1, settings: SolverSettings = SolverSettings()):
        self.fm = fm
        self.msh = msh = fm.msh
        self.degree = degree
        self.settings = settings
        self.V = compat.vector_space(msh, degree)
        self.Q0 = compat.dg0_space(msh)
        self.T0 = compat.dg0_space(msh, (3, 3))
        self.n_owned = fm.num_owned_cells
        cells = np.arange(self.n_owned, dtype=np.int32)
        self.dof_q0 = compat.dofmap_list(self.Q0)[: self.n_owned, 0].astype(np.int64)
        self.dof_t0 = compat.dofmap_list(self.T0)[: self.n_owned, 0].astype(np.int64)
        self.E = dolfinx.fem.Function(self.Q0)
        self.nu = dolfinx.fem.Function(self.Q0)
        self.sigma0 = dolfinx.fem.Function(self.T0)
        self.body_weight = dolfinx.fem.Function(self.Q0)
        self.body_weight.x.array[:] = 1.0
        self.body = dolfinx.fem.Constant(msh, np.zeros(3, dtype=PETSc.ScalarType))
        self.ds = ufl.Measure("ds", domain=msh, subdomain_data=fm.facet_tags)
        self.dx = ufl.Measure("dx", domain=msh)
        self.cells = cells
        self.timings = Timings()
        self._tractions: list[tuple[Traction, object, object]] = []
        self._extra_rhs: list = []
        self._ksp = None
        self._forms = None
        self._A = None
        self._As = None
        self._free = None
        self._free_is = None
        self._near_null = None
        # cell volumes (owned cells), m^3
        q = ufl.TestFunction(self.Q0)
        vol = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(q * self.dx))
        self.volume = vol.array[self.dof_q0].copy()
        vol.destroy()

    # -- material
    def set_material(self, E_pa, nu) -> None:
        """E (Pa) and nu per owned cell (scalars broadcast)."""
        _dg0_set(self.E, self.dof_q0, np.broadcast_to(np.asarray(E_pa, float), (self.n_owned,)))
        _dg0_set(self.nu, self.dof_q0, np.broadcast_to(np.asarray(nu, float), (self.n_owned,)))

    def set_sigma0(self, sigma_pa: np.ndarray) -> None:
        """Stress carried per owned cell, (n_owned, 3, 3) Pa tension positive."""
        _dg0_set(self.sigma0, self.dof_t0, np.broadcast_to(sigma_pa, (self.n_owned, 3, 3)))

    def set_body_weight(self, w: np.ndarray) -> None:
        _dg0_set(self.body_weight, self.dof_q0, np.broadcast_to(np.asarray(w, float), (self.n_owned,)))

    def cell_midpoints(self) -> np.ndarray:
        gd = compat.geometry_dofmap(self.msh)[: self.n_owned]
        return self.msh.geometry.x[gd].mean(axis=1)

    # -- constitutive law
    def strain(self, u):
        return ufl.sym(ufl.grad(u))

    def stress(self, u, E=None, nu=None):
        E = self.E if E is None else E
        nu = self.nu if nu is None else nu
        mu = E / (2.0 * (1.0 + nu))
        lmbda = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        eps = self.strain(u)
        return 2.0 * mu * eps + lmbda * ufl.tr(eps) * ufl.Identity(3)

    # -- loads
    def add_traction(self, tr: Traction) -> None:
        """Register a traction on a face group (its values can be changed later with set_traction)."""
        t = dolfinx.fem.Constant(self.msh, np.asarray(tr.traction_pa, dtype=PETSc.ScalarType))
        p = dolfinx.fem.Constant(self.msh, PETSc.ScalarType(tr.pressure_pa))
        self._tractions.append((tr, t, p))
        self._forms = None

    def set_traction(self, index: int, traction_pa=None, pressure_pa=None) -> None:
        _, t, p = self._tractions[index]
        if traction_pa is not None:
            t.value[:] = np.asarray(traction_pa, float)
        if pressure_pa is not None:
            p.value = PETSc.ScalarType(pressure_pa)

    def add_rhs(self, linear_form) -> None:
        """Add a UFL linear form in the test function of :meth:`test_function` to the right-hand
        side (e.g. a non-uniform traction int t(x).v ds)."""
        self._extra_rhs.append(linear_form)
        self._forms = None

    def test_function(self):
        """The test function every form of this model is built on."""
        if getattr(self, "_v", None) is None:
            self._v = ufl.TestFunction(self.V)
        return self._v

    def set_body_force(self, b_n_per_m3) -> None:
        """Body force density (N/m^3), e.g. (0, 0, -rho g)."""
        self.body.value[:] = np.asarray(b_n_per_m3, float)

    # -- boundary conditions
    def dirichlet(self, fixed: list, increments: bool = False) -> list:
        """dolfinx DirichletBCs for ``Fixed``/``PointFixed`` items (values scaled to increments by
        the caller). Returns a list of (bc, Constant-or-None) pairs flattened to bcs."""
        msh = self.msh
        fdim = msh.topology.dim - 1
        bcs = []
        for item in fixed:
            values = item.values_m if item.values_m is not None else (0.0,) * len(item.components)
            if isinstance(item, Fixed):
                facets = self.fm.facet_tags.find(self.fm.tag(item.group, 2))
                for c, val in zip(item.components, values):
                    dofs = dolfinx.fem.locate_dofs_topological(self.V.sub(c), fdim, facets)
                    bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(val), dofs, self.V.sub(c)))
            elif isinstance(item, PointFixed):
                p = np.asarray(item.point_m, float)
                tol = item.tol_m

                def near(x, p=p, tol=tol):
                    return np.linalg.norm(x.T - p[None, :], axis=1) < tol

                verts = dolfinx.mesh.locate_entities(msh, 0, near)
                found = msh.comm.allreduce(len(verts), op=_MPI_SUM())
                if found == 0:
                    from dlsm.errors import InputError

                    raise InputError(f"point condition: no mesh vertex within {tol} m of {tuple(p)}")
                for c, val in zip(item.components, values):
                    dofs = dolfinx.fem.locate_dofs_topological(self.V.sub(c), 0, verts)
                    bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(val), dofs, self.V.sub(c)))
            else:
                raise TypeError(f"unknown condition {item!r}")
        if self.fm.scene.plane_axis is not None:  # slice: displacement along the axis held at zero
            c = int(self.fm.scene.plane_axis)
            im = self.V.dofmap.index_map
            blocks = np.arange(im.size_local + im.num_ghosts, dtype=np.int32)
            bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0), _sub_dofs(self.V, c, blocks), self.V.sub(c)))
        return bcs

    def blocks_bc(self, blocks: np.ndarray):
        """Dirichlet u = 0 (all components) on local dof blocks (nodes) of V."""
        blocks = np.unique(np.asarray(blocks)).astype(np.int32)
        return [dolfinx.fem.dirichletbc(PETSc.ScalarType(0), _sub_dofs(self.V, c, blocks), self.V.sub(c)) for c in range(3)]

    # -- forms
    def _build_forms(self):
        du = ufl.TrialFunction(self.V)
        v = self.test_function()
        a = ufl.inner(self.stress(du), self.strain(v)) * self.dx
        L = ufl.inner(self.body_weight * self.body, v) * self.dx - ufl.inner(self.sigma0, self.strain(v)) * self.dx
        n = ufl.FacetNormal(self.msh)
        for tr, t, p in self._tractions:
            tag = self.fm.tag(tr.group, 2)
            L = L + ufl.inner(t - p * n, v) * self.ds(tag)
        for extra in self._extra_rhs:
            L = L + extra
        self._forms = (dolfinx.fem.form(a), dolfinx.fem.form(L))
        if self._A is not None:  # the matrices belong to the previous bilinear form
            self._A.destroy()
            self._A = None
            if self._As is not None:
                self._As.destroy()
                self._As = None

    # -- solving
    def _near_nullspace(self):
        if self._near_null is None:
            modes = [
                lambda x: np.vstack([np.ones_like(x[0]), 0 * x[0], 0 * x[0]]),
                lambda x: np.vstack([0 * x[0], np.ones_like(x[0]), 0 * x[0]]),
                lambda x: np.vstack([0 * x[0], 0 * x[0], np.ones_like(x[0])]),
                lambda x: np.vstack([-x[1], x[0], 0 * x[0]]),
                lambda x: np.vstack([0 * x[0], -x[2], x[1]]),
                lambda x: np.vstack([x[2], 0 * x[0], -x[0]]),
            ]
            vecs = []
            for m in modes:
                f = dolfinx.fem.Function(self.V)
                f.interpolate(m)
                vec = compat.petsc_vec(f).copy()
                for w in vecs:  # Gram-Schmidt (GAMG wants an orthonormal basis)
                    vec.axpy(-vec.dot(w), w)
                vec.normalize()
                vecs.append(vec)
            self._near_null = PETSc.NullSpace().create(vectors=vecs, comm=self.msh.comm)
            self._near_null_vecs = vecs
        return self._near_null

    def num_dofs(self) -> int:
        im = self.V.dofmap.index_map
        return im.size_global * self.V.dofmap.index_map_bs

    def _method(self) -> str:
        """The solver method actually used ("lu" or "cg"; "auto" resolved by the dof count)."""
        method = self.settings.method
        if method == "auto":
            method = "lu" if self.num_dofs() < self.settings.direct_below_dofs else "cg"
        return method

    def _reduced(self) -> bool:
        """Solve on the free rows only? Always for the factorisation; for CG + GAMG only in a
        plane slice (a third of the rows held: GAMG on all rows diverged there at nu 0.49,
        KSP_DIVERGED_INDEFINITE_PC on the P2 dam), since elsewhere the full system keeps the
        matrix's 3-dof node blocks that GAMG aggregates by (the P2 notch test: 24 s full,
        35 s reduced)."""
        return self._method() == "lu" or self.fm.scene.plane_axis is not None

    def _make_ksp(self):
        ksp = PETSc.KSP().create(self.msh.comm)
        method = self._method()
        if method == "lu":
            # the reduced K is symmetric positive definite: Cholesky (LL^T), about half an LU's work
            ksp.setType("preonly")
            ksp.getPC().setType("cholesky")
            ksp.getPC().setFactorSolverType("mumps")
        elif method == "cg":
            ksp.setType("cg")
            pc = ksp.getPC()
            pc.setType("gamg")
            opts = PETSc.Options()
            prefix = f"rfem_{id(self)}_"
            ksp.setOptionsPrefix(prefix)
            opts[prefix + "pc_gamg_type"] = "agg"
            opts[prefix + "pc_gamg_coarse_eq_limit"] = 1000
            opts[prefix + "pc_gamg_threshold"] = 0.02
            opts[prefix + "mg_levels_ksp_type"] = "chebyshev"
            opts[prefix + "mg_levels_pc_type"] = "jacobi"
            opts[prefix + "mg_levels_esteig_ksp_type"] = "cg"
            opts[prefix + "mg_levels_ksp_chebyshev_esteig_steps"] = 20
            ksp.setFromOptions()
            ksp.setTolerances(rtol=self.settings.rtol, atol=self.settings.atol, max_it=self.settings.max_it)
        else:
            raise ValueError(f"unknown solver method {method!r}")
        self.method_used = method
        return ksp

    def _free_set(self, bcs: list, A):
        """(IS of the global rows without a Dirichlet condition, changed?) for this rank's rows.
        The system is solved on these rows only: the constrained rows (a third of them in a
        plane slice) would otherwise stay in the factor's structure through their zeroed
        couplings and, measured on the P2 dam, make the factorisation 3-4x slower."""
        rstart, rend = A.getOwnershipRange()
        n_own = rend - rstart
        mask = np.ones(n_own, bool)
        for bc in bcs:
            dofs, first_ghost = bc.dof_indices()
            d = np.asarray(dofs)[: int(first_ghost)]
            mask[d[d < n_own]] = False
        free = np.nonzero(mask)[0].astype(np.int32)
        same = self._free is not None and np.array_equal(self._free, free)
        # every rank must take the same branch: the submatrix and solver calls are collective
        same = bool(self.msh.comm.allreduce(same, op=_MPI_LAND()))
        if same:
            return self._free_is, False
        if self._free_is is not None:
            self._free_is.destroy()
        self._free = free
        self._free_is = PETSc.IS().createGeneral((free + rstart).astype(PETSc.IntType), comm=self.msh.comm)
        return self._free_is, True

    def _reduced_near_nullspace(self, iset):
        """The rigid-body modes restricted to the free rows, orthonormalised (modes that vanish
        there, e.g. out-of-plane ones in a slice, dropped)."""
        self._near_nullspace()
        vecs = []
        for v in self._near_null_vecs:
            sub = v.getSubVector(iset)
            w = sub.copy()
            v.restoreSubVector(iset, sub)
            for q in vecs:
                w.axpy(-w.dot(q), q)
            nrm = w.norm()
            if nrm > 1e-8:
                w.scale(1.0 / nrm)
                vecs.append(w)
        return PETSc.NullSpace().create(vectors=vecs, comm=self.msh.comm)

    def solve(self, bcs: list):
        """Assemble K (current E, nu) and the right-hand side and solve (on the rows without a
        Dirichlet condition where ``_reduced``, the others taking their prescribed values);
        returns the displacement (increment) as a Function in V."""
        if self._forms is None:
            self._build_forms()
        a, L = self._forms
        t0 = time.perf_counter()
        # one matrix per form, refilled each solve; its free-row block is extracted into one
        # reused submatrix, so the factor keeps its ordering and symbolic analysis while the
        # Dirichlet rows stay the same (only the numeric factorisation is redone)
        if self._A is None:
            self._A = dolfinx.fem.petsc.create_matrix(a)
        A = self._A
        A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(A, a, bcs=bcs)
        A.assemble()
        b = dolfinx.fem.petsc.assemble_vector(L)
        dolfinx.fem.petsc.apply_lifting(b, [a], [bcs])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(b, bcs)
        u = dolfinx.fem.Function(self.V)
        x = compat.petsc_vec(u)
        if self._reduced():
            iset, changed = self._free_set(bcs, A)
            if changed or self._As is None:
                if self._As is not None:
                    self._As.destroy()
                self._As = A.createSubMatrix(iset, iset)
            else:
                A.createSubMatrix(iset, iset, submat=self._As)
            As = self._As
            As.setOption(PETSc.Mat.Option.SPD, True)
            t1 = time.perf_counter()
            if self._ksp is not None and changed:  # new free rows, new sizes: a fresh solver
                self._ksp.destroy()
                self._ksp = None
            if self._ksp is None:
                self._ksp = self._make_ksp()
            if changed and self.method_used == "cg":
                As.setNearNullSpace(self._reduced_near_nullspace(iset))
            self._ksp.setOperators(As)
            b.copy(x)  # prescribed values on the Dirichlet rows (set_bc put them into b)
            bs = b.getSubVector(iset)
            xs = x.getSubVector(iset)
            self._ksp.solve(bs, xs)
            x.restoreSubVector(iset, xs)
            b.restoreSubVector(iset, bs)
        else:  # all rows (Dirichlet rows are identity rows of A)
            A.setNearNullSpace(self._near_nullspace())
            t1 = time.perf_counter()
            if self._ksp is None:
                self._ksp = self._make_ksp()
            self._ksp.setOperators(A)
            self._ksp.solve(b, x)
        reason = self._ksp.getConvergedReason()
        if reason < 0:
            raise RuntimeError(f"linear solver did not converge (PETSc reason {reason})")
        u.x.scatter_forward()
        t2 = time.perf_counter()
        self.timings.assembly_s += t1 - t0
        self.timings.solve_s += t2 - t1
        self.timings.iterations += self._ksp.getIterationNumber()
        self.timings.solves += 1
        b.destroy()
        return u

    # -- stress recovery
    def cell_tensor(self, expr) -> np.ndarray:
        """Cell averages of a (3, 3) UFL expression, (n_owned, 3, 3): int expr dx / volume."""
        tau = ufl.TestFunction(self.T0)
        vec = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(ufl.inner(expr, tau) * self.dx))
        arr = vec.array
        out = arr[(self.dof_t0[:, None] * 9 + np.arange(9)[None, :])].reshape(-1, 3, 3) / self.volume[:, None, None]
        vec.destroy()
        return out

    def cell_strain(self, u) -> np.ndarray:
        """Cell-average strain of a displacement (exact per cell for P1), (n_owned, 3, 3)."""
        return self.cell_tensor(self.strain(u))

    def cell_stress(self, u) -> np.ndarray:
        """Cell-average stress C(E, nu) : eps(u) (Pa, tension positive), (n_owned, 3, 3)."""
        return self.cell_tensor(self.stress(u))

    def project_scalar(self, expr, degree: int = 1):
        """L2 projection of a scalar expression onto continuous P``degree`` (e.g. sigma_xx for
        point values); CG + Jacobi on the mass matrix to rtol 1e-12."""
        W = compat.function_space(self.msh, "Lagrange", degree)
        p, q = ufl.TrialFunction(W), ufl.TestFunction(W)
        A = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(p * q * self.dx))
        A.assemble()
        b = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(expr * q * self.dx))
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        f = dolfinx.fem.Function(W)
        ksp = PETSc.KSP().create(self.msh.comm)
        ksp.setType("cg")
        ksp.getPC().setType("jacobi")
        ksp.setTolerances(rtol=1e-12, atol=1e-30, max_it=2000)
        ksp.setOperators(A)
        ksp.solve(b, compat.petsc_vec(f))
        f.x.scatter_forward()
        ksp.destroy()
        A.destroy()
        b.destroy()
        return f

    def face_integral(self, expr, group: str) -> float:
        """Global int_face expr ds over a face group (scalar UFL expression)."""
        val = dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * self.ds(self.fm.tag(group, 2))))
        return float(self.msh.comm.allreduce(val, op=_MPI_SUM()))

    def face_mean(self, expr, group: str) -> float:
        one = dolfinx.fem.Constant(self.msh, PETSc.ScalarType(1.0))
        return self.face_integral(expr, group) / self.face_integral(one, group)


def _MPI_SUM():
    from mpi4py import MPI

    return MPI.SUM


def _MPI_LAND():
    from mpi4py import MPI

    return MPI.LAND


def _sub_dofs(V, c: int, blocks: np.ndarray) -> np.ndarray:
    """Unrolled dofs of component c for dof blocks (what dirichletbc on V.sub(c) expects)."""
    return (np.asarray(blocks, dtype=np.int32) * 3 + c).astype(np.int32)


# ------------------------------------------------------------------------------ one-shot solve


@dataclass
class ElasticSolution:
    """Result of :func:`solve_elastic` (numpy arrays on this rank; owned cells)."""

    model: ElasticModel
    u: object  # dolfinx Function (displacement, m)
    cell_stress_pa: np.ndarray  # (n_owned, 3, 3), tension positive
    dofs: int
    assembly_s: float
    solve_s: float
    iterations: int
    meta: dict = field(default_factory=dict)


def solve_elastic(
    fm: FEMMesh,
    E_pa: float,
    nu: float,
    fixed: list,
    tractions: list[Traction] = (),
    body_force_n_per_m3=(0.0, 0.0, 0.0),
    degree: int = 1,
    settings: SolverSettings = SolverSettings(),
) -> ElasticSolution:
    """Linear elastic static solve: Dirichlet ``fixed`` (Fixed/PointFixed), ``tractions``, body
    force density (N/m^3). Returns the displacement and the per-cell stress (Pa, tension +)."""
    model = ElasticModel(fm, degree, settings)
    model.set_material(E_pa, nu)
    model.set_body_force(body_force_n_per_m3)
    for tr in tractions:
        model.add_traction(tr)
    bcs = model.dirichlet(list(fixed))
    u = model.solve(bcs)
    sig = model.cell_stress(u)
    return ElasticSolution(
        model, u, sig, model.num_dofs(), model.timings.assembly_s, model.timings.solve_s, model.timings.iterations,
        {"method": model.method_used, "degree": degree},
    )


def interpolate_expression(model: ElasticModel, expr, family: str = "DG", degree: int = 1):
    """Interpolate a scalar UFL expression into a (discontinuous) space: exact for the stress of
    P(k+1) displacements in DG k (no smoothing, unlike an L2 projection onto continuous P1)."""
    W = compat.function_space(model.msh, family, degree)
    f = dolfinx.fem.Function(W)
    f.interpolate(dolfinx.fem.Expression(expr, compat.interpolation_points(W)))
    f.x.scatter_forward()
    return f
