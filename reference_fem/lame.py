"""Locking check with a known answer: the Lame thick cylinder under internal pressure, plane strain.

Exact field (radius a inside, b outside, pressure p on r = a, r = b free; plane strain, E, nu):

    u_r(r) = (1 + nu) p a^2 / (E (b^2 - a^2)) * ((1 - 2 nu) r + b^2 / r),   u_theta = u_z = 0.

Its volumetric part (div u = 2 (1 + nu)(1 - 2 nu) p a^2 / (E (b^2 - a^2))) vanishes as nu -> 0.5
while lambda div u (the mean stress) stays finite: the case where P1 tetrahedra lock.

The FEM problem: a quarter of a one-element-thick slice of the cylinder (plane_axis 2: u_z = 0
at every node), rollers on the symmetry planes x = 0 and y = 0, and on r = a and r = b either
(``loading="traction"``, default) the exact traction sigma_exact . n_h on the faceted faces (the
internal pressure, and the small traction the facets need outside), or (``"dirichlet"``) the
exact displacement interpolated into the space. Either way the faceted boundary adds no
geometric error: the exact field solves the problem posed on the faceted domain, and the only
error is the element's. Signs: tension positive, SI units.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from dlsm.geometry.mesh import SceneMesh
from reference_fem.mesh import structured_box


@dataclass(frozen=True)
class LameCylinder:
    """The thick cylinder: radii a_m < b_m (m), internal pressure p_pa (Pa, pushes outward),
    Young's modulus E_pa (Pa), Poisson ratio nu."""

    a_m: float = 1.0
    b_m: float = 2.0
    p_pa: float = 1.0e6
    E_pa: float = 100.0e6
    nu: float = 0.49

    def _coef(self) -> float:
        a, b = self.a_m, self.b_m
        return (1.0 + self.nu) * self.p_pa * a * a / (self.E_pa * (b * b - a * a))

    def u_r(self, r):
        """Radial displacement (m) at radius r (m)."""
        r = np.asarray(r, float)
        return self._coef() * ((1.0 - 2.0 * self.nu) * r + self.b_m ** 2 / r)

    def displacement(self, x: np.ndarray) -> np.ndarray:
        """Exact displacement at points x (3, n) -> (3, n) (dolfinx interpolation layout)."""
        r = np.hypot(x[0], x[1])
        ur = self.u_r(r)
        return np.vstack([ur * x[0] / r, ur * x[1] / r, np.zeros_like(r)])

    def ufl_displacement(self, msh):
        """The exact displacement as a UFL expression of the spatial coordinate."""
        import ufl

        x = ufl.SpatialCoordinate(msh)
        r = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
        ur = self._coef() * ((1.0 - 2.0 * self.nu) * r + self.b_m ** 2 / r)
        return ufl.as_vector([ur * x[0] / r, ur * x[1] / r, 0.0 * x[0]])


def quarter_annulus(a_m: float, b_m: float, n_r: int, n_theta: int | None = None) -> SceneMesh:
    """Quarter annulus a <= r <= b, 0 <= theta <= pi/2, one element thick (h_r = (b - a)/n_r),
    n_r x n_theta x 1 boxes of 6 Kuhn tetrahedra mapped (r, theta) -> (r cos, r sin).
    n_theta defaults to the nearest whole number that makes the cells square at mid-radius.
    Groups: faces "inner" (r = a), "outer" (r = b), "sym_y" (theta = 0, the plane y = 0),
    "sym_x" (theta = pi/2, the plane x = 0), "back"/"front" (z = 0, z = t); region "solid".
    plane_axis 2."""
    h = (b_m - a_m) / n_r
    if n_theta is None:
        n_theta = max(1, int(round(0.25 * np.pi * (a_m + b_m) / h)))
    box = structured_box((1.0, 1.0, h), (n_r, n_theta, 1), name="lame_quarter_annulus")
    r = a_m + (b_m - a_m) * box.points[:, 0]
    th = 0.5 * np.pi * box.points[:, 1]
    pts = np.column_stack([r * np.cos(th), r * np.sin(th), box.points[:, 2]])
    rename = {"x0": "inner", "x1": "outer", "y0": "sym_y", "y1": "sym_x", "z0": "back", "z1": "front"}
    groups = {rename.get(k, k): v for k, v in box.groups.items()}
    return dataclasses.replace(box, points=pts, groups=groups, lines={}, plane_axis=2,
                               meta={"a_m": a_m, "b_m": b_m, "n_r": n_r, "n_theta": n_theta, "h_m": h,
                                     "builder": "quarter_annulus"})


@dataclass
class LameResult:
    """Relative L2 errors of one solve against the exact field: displacement (err_u), stress
    (err_sigma) and mean stress tr(sigma)/3 (err_mean; the field that a locking element gets
    wrong first, the exact one is constant)."""

    degree: int
    n_r: int
    h_m: float
    nu: float
    dofs: int
    err_u: float
    err_sigma: float
    err_mean: float
    wall_s: float


def solve_lame(case: LameCylinder, n_r: int, degree: int, comm=None, method: str = "lu",
               loading: str = "traction") -> LameResult:
    """Solve the quarter cylinder at n_r cells across the wall with Lagrange ``degree``;
    ``loading``: "traction" or "dirichlet" on the curved faces (module docstring)."""
    import ufl
    from mpi4py import MPI

    import dolfinx.fem

    from reference_fem.elastic import ElasticModel, Fixed, SolverSettings
    from reference_fem.mesh import to_fem_mesh

    comm = MPI.COMM_WORLD if comm is None else comm
    t0 = time.perf_counter()
    scene = quarter_annulus(case.a_m, case.b_m, n_r)
    fm = to_fem_mesh(scene, comm)
    m = ElasticModel(fm, degree, SolverSettings(method=method, rtol=1e-12))
    m.set_material(case.E_pa, case.nu)
    bcs = m.dirichlet([Fixed("sym_y", (1,)), Fixed("sym_x", (0,))])
    ue = case.ufl_displacement(m.msh)
    se = m.stress(ue)
    if loading == "traction":
        n = ufl.FacetNormal(m.msh)
        v = m.test_function()
        for face in ("inner", "outer"):
            ds = m.ds(fm.tag(face, 2), metadata={"quadrature_degree": 8})
            m.add_rhs(ufl.inner(ufl.dot(se, n), v) * ds)
    elif loading == "dirichlet":
        u_bc = dolfinx.fem.Function(m.V)
        u_bc.interpolate(case.displacement)
        for face in ("inner", "outer"):
            facets = fm.facet_tags.find(fm.tag(face, 2))
            dofs = dolfinx.fem.locate_dofs_topological(m.V, 2, facets)
            bcs.append(dolfinx.fem.dirichletbc(u_bc, dofs))
    else:
        raise ValueError(f"loading must be 'traction' or 'dirichlet', got {loading!r}")
    u = m.solve(bcs)
    # errors with a rule well above the integrands' degree (the exact field is not polynomial)
    dxe = ufl.Measure("dx", domain=m.msh, metadata={"quadrature_degree": 8})
    sh = m.stress(u)

    def integral(expr) -> float:
        return float(comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * dxe)), op=MPI.SUM))

    err_u = np.sqrt(integral(ufl.inner(u - ue, u - ue)) / integral(ufl.inner(ue, ue)))
    err_s = np.sqrt(integral(ufl.inner(sh - se, sh - se)) / integral(ufl.inner(se, se)))
    dp = ufl.tr(sh - se) / 3.0
    err_p = np.sqrt(integral(dp * dp) / integral((ufl.tr(se) / 3.0) ** 2))
    return LameResult(degree, n_r, scene.meta["h_m"], case.nu, m.num_dofs(), float(err_u), float(err_s),
                      float(err_p), time.perf_counter() - t0)


def solve_lame_mixed(case: LameCylinder, n_r: int, comm=None) -> LameResult:
    """The same problem (traction loading) with Taylor-Hood P2 displacement / P1 pressure
    p = -lambda div u: a(u, p; v, q) = int 2 mu eps(u):eps(v) - p div v - q div u - p q / lambda,
    uniformly stable as lambda -> infinity (the locking-free reference; indefinite, MUMPS LU).
    Returned with degree = -2 (mixed) so tables can tell it from pure P2."""
    import ufl
    from mpi4py import MPI
    from petsc4py import PETSc

    import dolfinx.fem
    import dolfinx.fem.petsc

    from reference_fem import compat
    from reference_fem.mesh import to_fem_mesh

    comm = MPI.COMM_WORLD if comm is None else comm
    t0 = time.perf_counter()
    scene = quarter_annulus(case.a_m, case.b_m, n_r)
    fm = to_fem_mesh(scene, comm)
    msh = fm.msh
    W = compat.mixed_space(msh, [("Lagrange", 2, (3,)), ("Lagrange", 1, ())])
    Wu = W.sub(0)
    fdim = msh.topology.dim - 1
    bcs = []
    for face, comp in (("sym_y", 1), ("sym_x", 0)):
        dofs = dolfinx.fem.locate_dofs_topological(Wu.sub(comp), fdim, fm.facet_tags.find(fm.tag(face, 2)))
        bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0), dofs, Wu.sub(comp)))
    n_cells = msh.topology.index_map(3).size_local + msh.topology.index_map(3).num_ghosts
    msh.topology.create_connectivity(3, 3)  # cell dofs by cell "entities" (0.9 requires it)
    dofs_z = dolfinx.fem.locate_dofs_topological(Wu.sub(2), 3, np.arange(n_cells, dtype=np.int32))
    bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0), dofs_z, Wu.sub(2)))  # plane strain
    mu = case.E_pa / (2.0 * (1.0 + case.nu))
    lam = case.E_pa * case.nu / ((1.0 + case.nu) * (1.0 - 2.0 * case.nu))
    u, p = ufl.TrialFunctions(W)
    v, q = ufl.TestFunctions(W)

    def eps(w):
        return ufl.sym(ufl.grad(w))

    a = (2.0 * mu * ufl.inner(eps(u), eps(v)) - p * ufl.div(v) - q * ufl.div(u) - p * q / lam) * ufl.dx
    ue = case.ufl_displacement(msh)
    se = 2.0 * mu * eps(ue) + lam * ufl.tr(eps(ue)) * ufl.Identity(3)
    n = ufl.FacetNormal(msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=fm.facet_tags, metadata={"quadrature_degree": 8})
    L = sum(ufl.inner(ufl.dot(se, n), v) * ds(fm.tag(face, 2)) for face in ("inner", "outer"))
    problem = dolfinx.fem.petsc.LinearProblem(
        a, L, bcs=bcs, petsc_options={"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
        **compat.petsc_options_kwargs("lame_th_"))
    wh = problem.solve()
    uh, ph = ufl.split(wh)
    sh = 2.0 * mu * eps(uh) - ph * ufl.Identity(3)
    dxe = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": 8})

    def integral(expr) -> float:
        return float(comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * dxe)), op=MPI.SUM))

    err_u = np.sqrt(integral(ufl.inner(uh - ue, uh - ue)) / integral(ufl.inner(ue, ue)))
    err_s = np.sqrt(integral(ufl.inner(sh - se, sh - se)) / integral(ufl.inner(se, se)))
    dp = ufl.tr(sh - se) / 3.0
    err_p = np.sqrt(integral(dp * dp) / integral((ufl.tr(se) / 3.0) ** 2))
    im = W.dofmap.index_map
    return LameResult(-2, n_r, scene.meta["h_m"], case.nu, im.size_global * W.dofmap.index_map_bs, float(err_u),
                      float(err_s), float(err_p), time.perf_counter() - t0)
