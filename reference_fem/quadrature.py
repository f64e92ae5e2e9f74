"""An ElasticModel whose material (E, nu) and carried stress live at quadrature points.

For P1 tetrahedra the strain is constant per cell and one point per cell (the centroid rule)
is exact: this reproduces the per-cell (DG0) model. For P2 the strain is linear per cell, so a
per-cell state is no longer exact; the state is carried at the points of the degree-2 rule (4
per tetrahedron), where the stiffness and the internal force are integrated. The rule is the
lowest that integrates the P2 stiffness of a constant C exactly (eps(u) : C : eps(v) is
quadratic) and it has no spurious zero-energy mode (4 points x 6 strains = 24 = 30 - 6 rigid).

Points are numbered cell-major: point p = c * nq + q for owned cell c (local order) and rule
point q. Arrays over points are (n_points,) or (n_points, 3, 3); units as ElasticModel (Pa,
tension positive).
"""

from __future__ import annotations

import numpy as np
import ufl
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc

from reference_fem import compat
from reference_fem.elastic import ElasticModel, SolverSettings
from reference_fem.mesh import FEMMesh


def state_quadrature_degree(degree: int) -> int:
    """Rule degree that integrates the stiffness of displacement degree k exactly for constant C:
    2 (k - 1), at least 1 (P1: the centroid, P2: 4 points)."""
    return max(1, 2 * (int(degree) - 1))


def _set_values(f, idx: np.ndarray, values: np.ndarray) -> None:
    f.x.array[idx.ravel()] = np.asarray(values, dtype=PETSc.ScalarType).ravel()
    f.x.scatter_forward()


class QuadratureModel(ElasticModel):
    """ElasticModel (Lagrange ``degree``) with E, nu (scalar) and sigma0 (3x3) quadrature Functions.

    Attributes beyond ElasticModel: quad_degree, nq (points per cell), n_points, ref_points
    (nq, 3) reference coordinates, point_volume (n_points,) m^3 (weights times |det J|, they sum
    to the cell volume), cell_of_point (n_points,).
    """

    def __init__(self, fm: FEMMesh, degree: int = 2, settings: SolverSettings = SolverSettings(),
                 quad_degree: int | None = None):
        super().__init__(fm, degree, settings)
        msh = self.msh
        self.quad_degree = qd = state_quadrature_degree(degree) if quad_degree is None else int(quad_degree)
        self.ref_points, w = compat.quadrature_rule(msh, qd)
        self.nq = len(w)
        self.n_points = self.n_owned * self.nq
        self.QS = compat.quadrature_space(msh, qd)
        self.QT = compat.quadrature_space(msh, qd, (3, 3))
        # every dx term of the forms (stiffness, body force, sigma0) uses this one rule
        self.dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": qd, "quadrature_scheme": "default"})
        n = self.n_owned
        self._idx_s = compat.dofmap_list(self.QS)[:n].astype(np.int64)  # (n, nq)
        blocks = compat.dofmap_list(self.QT)[:n].astype(np.int64)
        self._idx_t = blocks[:, :, None] * 9 + np.arange(9)[None, None, :]  # (n, nq, 9)
        self.E = dolfinx.fem.Function(self.QS)
        self.nu = dolfinx.fem.Function(self.QS)
        self.sigma0 = dolfinx.fem.Function(self.QT)
        self.cell_of_point = np.repeat(np.arange(n), self.nq)
        self.point_volume = (self.volume[:, None] * (w / w.sum())[None, :]).ravel()
        self._eps_expr = None
        self._fint = None

    # -- per-point fields
    def set_material(self, E_pa, nu) -> None:
        """E (Pa) and nu per point, (n_points,) (scalars broadcast)."""
        shape = (self.n_owned, self.nq)
        _set_values(self.E, self._idx_s, np.broadcast_to(np.asarray(E_pa, float), (self.n_points,)).reshape(shape))
        _set_values(self.nu, self._idx_s, np.broadcast_to(np.asarray(nu, float), (self.n_points,)).reshape(shape))

    def set_sigma0(self, sigma_pa: np.ndarray) -> None:
        """Stress carried per point, (n_points, 3, 3) Pa tension positive."""
        vals = np.broadcast_to(np.asarray(sigma_pa, float), (self.n_points, 3, 3)).reshape(self.n_owned, self.nq, 9)
        _set_values(self.sigma0, self._idx_t, vals)

    def point_strain(self, u) -> np.ndarray:
        """sym grad u at the points, (n_points, 3, 3); u in V. (One compiled Expression on a
        work Function: compiling one per solve would cost more than the solve.)"""
        if self._eps_expr is None:
            self._u_work = dolfinx.fem.Function(self.V)
            self._eps_expr = dolfinx.fem.Expression(self.strain(self._u_work), self.ref_points)
        self._u_work.x.array[:] = u.x.array
        vals = compat.expression_eval(self._eps_expr, self.msh, self.cells)
        return np.asarray(vals).reshape(self.n_points, 3, 3)

    def point_coordinates(self) -> np.ndarray:
        """Physical coordinates of the points, (n_points, 3) m."""
        expr = dolfinx.fem.Expression(ufl.SpatialCoordinate(self.msh), self.ref_points)
        return np.asarray(compat.expression_eval(expr, self.msh, self.cells)).reshape(self.n_points, 3)

    def cell_average(self, point_values: np.ndarray) -> np.ndarray:
        """Volume average over each owned cell of per-point values, (n_owned, ...)."""
        v = np.asarray(point_values, float)
        wv = (v.reshape(self.n_points, -1) * self.point_volume[:, None]).reshape(self.n_owned, self.nq, -1)
        return (wv.sum(axis=1) / self.volume[:, None]).reshape((self.n_owned,) + v.shape[1:])

    # -- reactions
    def reaction(self, group: str, component: int) -> float:
        """Global sum over the owned dofs of ``component`` on face ``group`` of the internal force
        int sigma0 : eps(v) dx (N): the consistent nodal reaction of the carried stress, i.e. the
        force the body exerts on the support (int sigma n ds for an exact stress field)."""
        if self._fint is None:
            v = ufl.TestFunction(self.V)
            self._fint = dolfinx.fem.form(ufl.inner(self.sigma0, self.strain(v)) * self.dx)
        vec = dolfinx.fem.petsc.assemble_vector(self._fint)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        facets = self.fm.facet_tags.find(self.fm.tag(group, 2))
        dofs = np.asarray(dolfinx.fem.locate_dofs_topological(self.V.sub(component), 2, facets))
        n_local = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        arr = vec.getArray(readonly=True)
        total = float(arr[dofs[dofs < n_local]].sum())
        vec.destroy()
        from mpi4py import MPI

        return float(self.msh.comm.allreduce(total, op=MPI.SUM))
