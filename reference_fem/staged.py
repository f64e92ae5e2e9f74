"""Staged construction: regions activated one stage at a time under self-weight.

Choices (where the paper is silent):
- Inactive cells stay in the mesh with ``inactive_factor`` (1e-9) times the stiffness and no
  weight, and every node that touches no active cell has its displacement increment held at zero.
  So the matrix stays well conditioned and a node's displacement is zero until it is placed:
  the accumulated displacement *is* the displacement since placement (how dam settlement is
  measured in the field: a gauge installed when the fill reaches it).
- A new layer is placed stress-free on the undeformed geometry (small strain).
- Linear elastic: each stage solves K du = (weight of the new cells) (superposition, exact;
  P1 or P2). Duncan-Chang: P1 or P2, stress state at quadrature points (one per cell for P1,
  four for P2), the new layer's weight ramped in ``n_sub`` mid-increment steps with equilibrium
  correction (reference_fem.duncan_chang); the
  tangent is evaluated at the stress plus ``initial_pressure_kpa`` of isotropic compression
  (the paper's 100 kPa "initial pressure" for stability), the equilibrium uses the stress itself.
- Gravity along -up_axis (z; y for a plane slice with plane_axis 2), rho in kg/m^3, g = 9.81.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from petsc4py import PETSc

import dolfinx.fem

from dlsm.geometry.mesh import SceneMesh
from dlsm.material.models import DCMaterial, Material, Zoned, has_dc, zones
from reference_fem import compat
from reference_fem.elastic import ElasticModel, Fixed, SolverSettings
from reference_fem.mesh import FEMMesh, to_fem_mesh
from reference_fem.sampling import eval_function, line_points

G_M_S2 = 9.81


@dataclass
class StagedResult:
    """lines: name -> {"points" (n,3), "s_m" (n,), "u_m" (n_stages, n, 3) displacement since
    placement after each stage (NaN where not yet placed)}; cell_stress_pa: final, owned cells
    (Pa, tension positive; for Duncan-Chang the volume average of the point stresses, which are in
    extra["point_stress_pa"] with their coordinates extra["point_x_m"]); wall_s: the whole solve."""

    stages: list[list[str]]
    lines: dict[str, dict[str, np.ndarray]]
    cell_stress_pa: np.ndarray
    cell_midpoints_m: np.ndarray
    dofs: int
    flags: int = 0
    fm: FEMMesh | None = None
    u: object = None
    extra: dict = field(default_factory=dict)
    wall_s: float = 0.0


def _cell_region(fm: FEMMesh) -> np.ndarray:
    n = fm.num_owned_cells
    return np.asarray(fm.scene.cell_tags)[fm.scene_cell[:n]]


def cell_zones(fm: FEMMesh, material: Material) -> np.ndarray:
    """(n_owned,) int: each owned cell's zone (row of dlsm.material.models.zones); a Zoned
    material's groups must be 3-D groups of the mesh that hold every cell."""
    region = _cell_region(fm)
    if not isinstance(material, Zoned):
        return np.zeros(region.shape, dtype=np.int64)
    zone = np.full(region.shape, -1, dtype=np.int64)
    for k, g in enumerate(material.groups):
        zone[(region == fm.tag(g, 3)) & (zone < 0)] = k
    if np.any(zone < 0):
        raise ValueError(f"zoned material: cells outside the groups {list(material.groups)}")
    return zone


def cell_density(fm: FEMMesh, rho_kg_m3: float | dict[str, float]) -> np.ndarray:
    """(n_owned,) kg/m^3: one density, or one per 3-D group (every cell's group named)."""
    region = _cell_region(fm)
    if not isinstance(rho_kg_m3, dict):
        return np.full(region.shape, float(rho_kg_m3))
    rho = np.full(region.shape, np.nan)
    for g, r in rho_kg_m3.items():
        rho[region == fm.tag(g, 3)] = float(r)
    if np.any(np.isnan(rho)):
        raise ValueError(f"density: cells outside the groups {sorted(rho_kg_m3)}")
    return rho


def _placed_blocks(model: ElasticModel, active: np.ndarray):
    """Indicator Function in V: 1 at dofs of nodes touching an active cell (any rank), else 0."""
    ind = dolfinx.fem.Function(model.V)
    dm = compat.dofmap_list(model.V)[: model.n_owned]
    blocks = np.unique(dm[active].ravel())
    ind.x.array[:] = 0.0
    for c in range(3):
        ind.x.array[blocks * 3 + c] = 1.0
    vec = compat.petsc_vec(ind)
    vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    arr = ind.x.array
    arr[:] = np.minimum(arr, 1.0)
    return ind, np.nonzero(arr[0::3] == 0.0)[0]


@dataclass
class Loading:
    """What follows the stages: tractions (reference_fem.elastic.Traction, at full value),
    prescribed displacements (Fixed with ``values_m``, full value), a body acceleration
    (m/s^2, 3 components, times each cell's density), all ramped in ``increments`` equal steps
    (one exact solve when every zone is linear elastic)."""

    tractions: list = field(default_factory=list)
    prescribed: list = field(default_factory=list)
    acceleration_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    increments: int = 1


def solve_staged(
    scene: SceneMesh,
    stages: list[list[str]] | Callable,
    material: Material,
    rho_kg_m3: float | dict[str, float],
    fixed: list,
    degree: int = 1,
    n_sub: int = 4,
    initial_pressure_kpa: float = 0.0,
    inactive_factor: float = 1e-9,
    comm=None,
    n_line: int = 51,
    solver: SolverSettings = SolverSettings(),
    line_names: list[str] | None = None,
    up_axis: int | None = None,
    g_m_s2: float = G_M_S2,
    loading: Loading | None = None,
) -> StagedResult:
    """Build ``scene`` stage by stage under self-weight (g ``g_m_s2``), then apply ``loading``.
    ``stages``: ``stages[k]`` = region names placed at stage k, or a function (cell midpoints
    (n, 3), cell region tags (n,)) -> each owned cell's stage index. ``fixed`` = Dirichlet
    conditions (foundation, side rollers). Returns the displacement since placement along the
    scene's lines after each stage (and after the loading, a last record). Gravity acts along
    -``up_axis``: default 1 (y) for a plane slice whose plane_axis is 2 (the dam), else 2 (z).
    ``degree``: displacement degree, 1 or 2, for either material (P2 for nu near 0.5: P1 locks)."""
    import time

    from mpi4py import MPI

    t0 = time.perf_counter()
    comm = MPI.COMM_WORLD if comm is None else comm
    fm = to_fem_mesh(scene, comm)
    region = _cell_region(fm)
    mats = zones(material)
    zone = cell_zones(fm, material)
    rho = cell_density(fm, rho_kg_m3)
    is_dc = has_dc(material)
    if is_dc:
        from reference_fem.duncan_chang import DCIncrementalModel

        first = next(m for m in mats if isinstance(m, DCMaterial))
        dc = DCIncrementalModel(fm, first.params, first.settings, solver, inactive_factor, degree)
        dc.set_zones(mats, zone)
        model = dc.model
        dc.tangent_shift_kpa[:] = initial_pressure_kpa
    else:
        model = ElasticModel(fm, degree, solver)
        E_zone = np.array([m.E_pa for m in mats])[zone]
        nu_zone = np.array([m.nu for m in mats])[zone]
    if up_axis is None:
        up_axis = 1 if scene.plane_axis == 2 else 2
    b = np.zeros(3)
    b[up_axis] = -g_m_s2  # times each cell's density (the body weights below)
    model.set_body_force(b)
    if callable(stages):
        cell_stage = np.asarray(stages(model.cell_midpoints(), region), dtype=np.int64)
        stage_masks = [cell_stage == k for k in range(int(comm.allreduce(cell_stage.max(), op=MPI.MAX)) + 1)]
        stages = [[f"stage_{k + 1}"] for k in range(len(stage_masks))]
    else:
        stage_masks = [np.isin(region, [fm.tag(r, 3) for r in st]) for st in stages]
    base_bcs = model.dirichlet(list(fixed))
    u_total = dolfinx.fem.Function(model.V)
    sigma = np.zeros((model.n_owned, 3, 3))
    active = np.zeros(model.n_owned, bool)
    lines = {}
    for name, ends in scene.lines.items():
        if line_names is None or name in line_names:
            pts = line_points(ends[0], ends[1], n_line)
            lines[name] = {"points": pts, "s_m": np.linalg.norm(pts - pts[0], axis=1), "u_m": []}

    def record(ind):
        for rec in lines.values():
            u = eval_function(fm, u_total, rec["points"])
            placed = eval_function(fm, ind, rec["points"])[:, 0] > 1.0 - 1e-9
            u[~placed] = np.nan
            rec["u_m"].append(u)

    for mask in stage_masks:
        new = mask & ~active
        active = active | new
        ind, free_blocks = _placed_blocks(model, active)
        bcs = base_bcs + model.blocks_bc(free_blocks)
        if is_dc:
            dc.active = active
            dc.u_total = u_total
            for k in range(1, n_sub + 1):
                w = np.where(new, k / n_sub, active.astype(float))
                model.set_body_weight(w * rho)
                dc.increment(bcs)
            sigma = dc.cell_stress()
        else:
            E = np.where(active, E_zone, inactive_factor * E_zone)
            model.set_material(E, nu_zone)
            model.set_body_weight(new * rho)  # superposition: only the new weight
            model.set_sigma0(np.zeros((model.n_owned, 3, 3)))
            du = model.solve(bcs)
            u_total.x.array[:] += du.x.array
            u_total.x.scatter_forward()
            dsig = model.cell_stress(du)
            sigma = sigma + dsig * active[:, None, None]
        record(ind)
    if loading is not None:
        sigma = _load(model, dc if is_dc else None, loading, bcs, b, rho, active, sigma, u_total)
        record(ind)
    for rec in lines.values():
        rec["u_m"] = np.array(rec["u_m"])
    extra = {"degree": degree}
    if is_dc:
        extra.update(point_stress_pa=dc.sigma, point_x_m=model.point_coordinates())
    return StagedResult(stages, lines, sigma, model.cell_midpoints(), model.num_dofs(),
                        int(comm.allreduce(dc.flags, op=MPI.BOR)) if is_dc else 0, fm, u_total, extra,
                        time.perf_counter() - t0)


def _load(model: ElasticModel, dc, loading: Loading, bcs: list, b: np.ndarray, rho: np.ndarray,
          active: np.ndarray, sigma: np.ndarray, u_total) -> np.ndarray:
    """The loading phase after the stages (see :class:`Loading`); returns the cell stress."""
    for tr in loading.tractions:
        model.add_traction(tr)
    n = loading.increments if dc is not None else 1  # linear: one exact solve
    presc = [Fixed(f.group, f.components, tuple(v / n for v in f.values_m)) for f in loading.prescribed]
    bcs = bcs + model.dirichlet(presc)
    acc = np.asarray(loading.acceleration_m_s2, float)
    model.set_body_weight(rho * active)  # every cell is placed: its whole weight
    if dc is not None:
        for k in range(1, n + 1):
            for i, tr in enumerate(loading.tractions):
                model.set_traction(i, np.asarray(tr.traction_pa) * k / n, tr.pressure_pa * k / n)
            model.set_body_force(b + acc * k / n)
            dc.increment(bcs)
        return dc.cell_stress()
    model.set_body_force(acc)  # superposition: only the added loads
    model.set_sigma0(np.zeros((model.n_owned, 3, 3)))
    du = model.solve(bcs)
    u_total.x.array[:] += du.x.array
    u_total.x.scatter_forward()
    return sigma + model.cell_stress(du) * active[:, None, None]


def oedometer_settlement_m(z_m: np.ndarray, height_m: float, n_layers: int, unit_weight_n_m3: float,
                           constrained_modulus_pa: float) -> np.ndarray:
    """Closed-form settlement since placement (downward positive, m) of a laterally confined
    linear-elastic column of height H built in n equal layers (h = H/n) on a rigid base.

    Stage k adds layer k, z in [(k-1)h, kh]; its weight raises the vertical stress by gamma h
    below (k-1)h and by gamma (kh - s) at s inside the layer. The 1-D strain increment is that
    divided by M = E (1-nu) / ((1+nu)(1-2nu)). A point at height z is placed at stage
    k(z) = ceil(z/h) (a point on the top of layer j is placed with layer j), so

        w(z) = (gamma/M) sum_{k=k(z)}^{n} [ h min(z, (k-1)h) + int_{(k-1)h}^{min(z, kh)} (kh - s) ds ]

    n = 1: w = gamma (H z - z^2/2) / M; n -> infinity: w = gamma z (H - z) / M (largest at
    mid-height, the classic fill-settlement profile).
    """
    z = np.asarray(z_m, float)
    H, n = float(height_m), int(n_layers)
    h = H / n
    kz = np.maximum(1, np.ceil(z / h - 1e-9)).astype(int)
    w = np.zeros_like(z)
    for k in range(1, n + 1):
        lo, hi = (k - 1) * h, k * h
        top = np.minimum(z, hi)
        inside = np.where(z > lo, (k * h) * (top - lo) - 0.5 * (top**2 - lo**2), 0.0)
        dw = h * np.minimum(z, lo) + inside
        w += np.where(k >= kz, dw, 0.0)
    return unit_weight_n_m3 / constrained_modulus_pa * w
