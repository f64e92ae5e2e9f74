"""Incremental Duncan-Chang FEM (P1 or P2 tetrahedra, stress state at quadrature points).

State: the stress at each quadrature point of the cells (Pa, tension positive; one point per
cell for P1, the per-cell state of the P1 scheme; 4 per cell for P2, where the strain is linear
per cell; reference_fem.quadrature). Each increment: principal stresses ->
(sigma1, sigma3) in kPa compression positive (``dlsm.material.duncan_chang.principal_material_kpa``)
-> E_t, nu_t from ``tangent_moduli`` (the same code and caps dlsm uses), per point -> tangent
stiffness reassembled -> solve.

Increment scheme (where the paper is silent): the mid-increment method of Duncan et al.
(1980), second order: (1) solve with the tangent at sigma_n, take half the stress increment,
sigma_mid = sigma_n + 1/2 dsigma; (2) re-solve the same increment with the tangent at sigma_mid;
sigma_{n+1} = sigma_n + C(sigma_mid) : deps. Both solves carry the out-of-balance force
F_ext(n+1) - int sigma_n : eps(v) dx on the right-hand side (equilibrium correction), so the
error of earlier increments does not accumulate as a drift from equilibrium.
For P1 tetrahedra the strain is constant per cell, so the cell state is exact for the element;
P1 locks as nu -> 0.5 (too stiff wherever the field is not homogeneous), P2 does not at nu <= 0.49
(measured: docs/fem_reference.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlsm.material.duncan_chang import DCParams, DCSettings, principal_material_kpa, tangent_moduli
from dlsm.material.models import DCMaterial, ElasticMaterial
from reference_fem.elastic import Fixed, SolverSettings, Traction
from reference_fem.mesh import FEMMesh, to_fem_mesh
from reference_fem.quadrature import QuadratureModel


def hooke(E_pa: np.ndarray, nu: np.ndarray, deps: np.ndarray) -> np.ndarray:
    """Isotropic stress increment per point: lambda tr(deps) I + 2 mu deps, (n, 3, 3)."""
    mu = E_pa / (2.0 * (1.0 + nu))
    lam = E_pa * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    tr = np.trace(deps, axis1=1, axis2=2)
    return 2.0 * mu[:, None, None] * deps + (lam * tr)[:, None, None] * np.eye(3)[None]


class DCIncrementalModel:
    """A QuadratureModel (Lagrange ``degree``) whose per-point E, nu follow the Duncan-Chang
    tangent of the per-point stress ``sigma`` (n_points, 3, 3), Pa, tension positive.

    ``tangent_shift_kpa`` (n_points,): an isotropic compression added to the stress *only where
    the tangent is evaluated* (the paper's "initial pressure" idea for staged fills), 0 by default.
    ``active`` (n_owned cells): cells that carry stiffness and state (inactive cells get
    ``inactive_factor`` times the tangent at the shift pressure and no stress).
    """

    def __init__(self, fm: FEMMesh, params: DCParams, settings: DCSettings = DCSettings(),
                 solver: SolverSettings = SolverSettings(), inactive_factor: float = 1e-9,
                 degree: int = 1):
        self.model = QuadratureModel(fm, degree, solver)
        n = self.model.n_points
        self.sigma = np.zeros((n, 3, 3))
        self.active = np.ones(self.model.n_owned, bool)
        self.inactive_factor = inactive_factor
        self.tangent_shift_kpa = np.zeros(n)
        self.flags = 0
        self.u_total = None
        self.zone_materials: tuple = (DCMaterial(params, settings),)  # one per zone (set_zones)
        self.zone = np.zeros(n, dtype=np.int64)

    def set_zones(self, materials: tuple, zone_of_cell: np.ndarray) -> None:
        """Per-zone materials (dlsm.material.models: elastic or Duncan-Chang, one per zone) and
        each owned cell's zone, (n_owned,) int: an elastic zone keeps its (E, nu) at any stress."""
        self.zone_materials = tuple(materials)
        self.zone = np.asarray(zone_of_cell, dtype=np.int64)[self.model.cell_of_point]

    @property
    def active(self) -> np.ndarray:
        """Active owned cells, (n_owned,) bool."""
        return self._active_cells

    @active.setter
    def active(self, cells: np.ndarray) -> None:
        self._active_cells = np.asarray(cells, bool).copy()
        self._active = self._active_cells[self.model.cell_of_point]  # per point

    def tangent(self, sigma_pa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-point E_t (Pa) and nu_t at the stresses ``sigma_pa`` (n_points, 3, 3)."""
        s1, s3 = principal_material_kpa(sigma_pa)
        s1 = s1 + self.tangent_shift_kpa
        s3 = s3 + self.tangent_shift_kpa
        E = np.empty(s1.shape)
        nu = np.empty(s1.shape)
        flags = np.zeros(s1.shape, dtype=np.int64)
        for k, mat in enumerate(self.zone_materials):
            sel = self.zone == k
            if isinstance(mat, ElasticMaterial):
                E[sel], nu[sel] = mat.E_pa, mat.nu
                continue
            tm = tangent_moduli(s1[sel], s3[sel], mat.params, mat.settings)
            E[sel], nu[sel], flags[sel] = tm.E_t_kpa * 1.0e3, tm.nu_t, tm.flags
        self.flags |= int(np.bitwise_or.reduce(flags[self._active])) if self._active.any() else 0
        E = np.where(self._active, E, self.inactive_factor * E)
        return E, nu

    def _solve_with(self, E, nu, bcs):
        self.model.set_material(E, nu)
        self.model.set_sigma0(self.sigma * self._active[:, None, None])
        du = self.model.solve(bcs)
        return du, self.model.point_strain(du)

    def increment(self, bcs: list):
        """One mid-increment step. The caller has already set the loads at n+1 and the Dirichlet
        values of ``bcs`` to the *increments* of prescribed displacement. Returns du."""
        act = self._active[:, None, None]
        E0, nu0 = self.tangent(self.sigma)
        _, deps1 = self._solve_with(E0, nu0, bcs)
        sig_mid = self.sigma + 0.5 * hooke(E0, nu0, deps1) * act
        E1, nu1 = self.tangent(sig_mid)
        du, deps = self._solve_with(E1, nu1, bcs)
        self.sigma = self.sigma + hooke(E1, nu1, deps) * act
        if self.u_total is None:
            import dolfinx.fem

            self.u_total = dolfinx.fem.Function(self.model.V)
        self.u_total.x.array[:] += du.x.array
        return du

    def cell_stress(self) -> np.ndarray:
        """Volume average of the point stresses over each owned cell, (n_owned, 3, 3) Pa."""
        return self.model.cell_average(self.sigma)


@dataclass
class TriaxialFEMResult:
    """Drained triaxial curves of the FEM cube (compression positive, kPa, fractions)."""

    eps_axial: np.ndarray
    q_kpa: np.ndarray
    eps_vol: np.ndarray
    sigma3_kpa: float
    flags: int
    dofs: int
    cell_q_spread_kpa: float  # max - min of per-point q at the end (0 for a homogeneous state)
    degree: int = 1
    wall_s: float = 0.0


def triaxial_cube(
    params: DCParams,
    sigma3_kpa: float,
    eps_max: float = 0.15,
    n_increments: int = 150,
    settings: DCSettings = DCSettings(),
    scene=None,
    comm=None,
    n_consolidation: int = 10,
    solver: SolverSettings = SolverSettings(method="lu"),
    grading: float = 2.0,
    degree: int = 1,
) -> TriaxialFEMResult:
    """Drained triaxial test on the cube scene (faces x0..z1): rollers on x0, y0, z0; isotropic
    consolidation from ``settings.sigma3_floor_kpa`` to sigma3 by pressure on x1, y1, z1 in
    ``n_consolidation`` increments; then, strains counted from the end of consolidation, axial
    displacement on z1 (smooth platen: u_z prescribed, no shear) with constant pressure sigma3
    on x1, y1, in ``n_increments`` equal steps to ``eps_max``. Axial stress from the reaction
    on z1 (the consistent nodal reaction of the stress state, QuadratureModel.reaction, / area),
    strains from mean face displacements (Eqs. 28-31 style).
    ``grading``: axial strain targets eps_max (k/n)^grading, small steps where the curve bends
    most (the start), larger ones on the flat part. ``degree``: displacement degree (1 or 2)."""
    import time

    from mpi4py import MPI
    from petsc4py import PETSc

    import dolfinx.fem

    comm = MPI.COMM_WORLD if comm is None else comm
    if scene is None:
        from dlsm.geometry.scenes import triaxial_cube as cube_scene

        scene = cube_scene()
    t0 = time.perf_counter()
    fm = to_fem_mesh(scene, comm)
    dc = DCIncrementalModel(fm, params, settings, solver, degree=degree)
    m = dc.model
    pts = scene.points
    side = float(pts[:, 2].max() - pts[:, 2].min())
    p0 = settings.sigma3_floor_kpa * 1e3
    p3 = sigma3_kpa * 1e3
    dc.sigma[:] = -p0 * np.eye(3)
    for face in ("x1", "y1", "z1"):
        m.add_traction(Traction(face, pressure_pa=p0))
    rollers = [Fixed("x0", (0,)), Fixed("y0", (1,)), Fixed("z0", (2,))]
    bcs = m.dirichlet(rollers)
    # consolidation (pressure-controlled on all three free faces)
    for k in range(1, n_consolidation + 1):
        p = p0 + (p3 - p0) * k / n_consolidation
        for i in range(3):
            m.set_traction(i, pressure_pa=p)
        dc.increment(bcs)
    # shear: z1 becomes displacement-controlled, its pressure load removed from the RHS
    m.set_traction(2, pressure_pa=0.0)
    du_z = dolfinx.fem.Constant(m.msh, PETSc.ScalarType(0.0))
    facets = fm.facet_tags.find(fm.tag("z1", 2))
    dofs = dolfinx.fem.locate_dofs_topological(m.V.sub(2), 2, facets)
    bcs_shear = bcs + [dolfinx.fem.dirichletbc(du_z, dofs, m.V.sub(2))]
    # the z1 reaction is carried by sigma_zz: with the z1 traction gone from the RHS, the
    # out-of-balance at n is the same; the prescribed increment closes it.
    area = m.face_integral(dolfinx.fem.Constant(m.msh, PETSc.ScalarType(1.0)), "z1")

    def measures():
        m.set_sigma0(dc.sigma)
        Fz = m.reaction("z1", 2)
        u = dc.u_total
        ux = m.face_mean(u[0], "x1")
        uy = m.face_mean(u[1], "y1")
        uz = m.face_mean(u[2], "z1")
        return -Fz / area / 1e3, ux, uy, uz

    s1_0, ux0, uy0, uz0 = measures()
    targets = eps_max * (np.arange(1, n_increments + 1) / n_increments) ** grading
    eps_a, q, ev = [0.0], [s1_0 - sigma3_kpa], [0.0]
    prev = 0.0
    for k in range(n_increments):
        du_z.value = -(targets[k] - prev) * side
        prev = targets[k]
        dc.increment(bcs_shear)
        s1, ux, uy, uz = measures()
        ea = -(uz - uz0) / side
        el = -((ux - ux0) + (uy - uy0)) / side
        eps_a.append(ea)
        q.append(s1 - sigma3_kpa)
        ev.append(ea + el)
    s1c, s3c = principal_material_kpa(dc.sigma)
    qc = s1c - s3c
    spread = float(comm.allreduce(qc.max(), op=MPI.MAX) - comm.allreduce(qc.min(), op=MPI.MIN))
    return TriaxialFEMResult(np.array(eps_a), np.array(q), np.array(ev), sigma3_kpa,
                             int(comm.allreduce(dc.flags, op=MPI.BOR)), m.num_dofs(), spread, degree,
                             time.perf_counter() - t0)
