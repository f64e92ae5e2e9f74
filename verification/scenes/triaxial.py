"""triaxial: drained triaxial tests on the DC-DLSM cube, from triaxial data to curves.

The non-parameterised promise: the data file goes in (``--data FILE``, default the bundled
rockfill I synthetic set), the Duncan-Chang parameters come out of
:func:`dlsm.material.calibration.fit_dc`, and for each confining pressure of the data the cube
(the paper's 20 mm with 1 mm particles at ``full``) is tested:

* rollers on x0, y0, z0; isotropic consolidation by pressure on x1, y1, z1 from a seating
  pressure (above the model's sigma3 floor, so no particle starts on it) to sigma3, in
  geometric steps;
* shear: z1 under axial displacement control (smooth platen), the lateral pressures held,
  strains counted from the end of consolidation, to the data's largest axial strain (capped at
  15 %); the steps grow with the strain (small where the curve bends most);
* measured as in the laboratory (Eqs. 28-31): strains from mean face displacements over the
  distance between the outer particle layers, sigma_1 from the z1 reaction over the face area.

References, same parameters and :class:`DCSettings`: the material-point driver
(:func:`dlsm.material.driver.predict_curves`, the exact integration of the model along the
drained path) on the DLSM's own strain grid, and the incremental DC FEM cube
(:func:`reference_fem.duncan_chang.triaxial_cube`). The data points are shown and their misfit
reported (it measures the model and the fit, not the solver).

Metrics, per sigma3 in ``per_sigma3`` and as the max over pressures:
``q_rms_rel`` = RMS over the curve of (q_DLSM - q_MP) / q_f, q_f the Mohr-Coulomb deviator at
failure; ``ev_rms`` = RMS of eps_vol(DLSM) - eps_vol(MP) (fraction); ``fem_q_rms_rel`` the same
for FEM vs MP; ``data_q_rms_rel`` DLSM vs the data points (interpolated, up to the data's peak).

Convergence study (quick, full), at the data's pressure nearest 300 kPa: q_rms_rel of the DLSM
cube against the particle size with both solvers (rows "dlsm-explicit", "dlsm-implicit",
study "size") and of the FEM cube against its mesh ("fem-P1"; the reference is P1-only), the
observed orders (``dlsm_observed_order``, ``dlsm_observed_order_by_solver``,
``fem_observed_order``), the speed-accuracy plot, and ``implicit_vs_explicit``: the two solvers
at the main n against the explicit run's own convergence tolerance.
"""

from __future__ import annotations

import csv
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cube_spacing
from dlsm.layout import global_sizes
from dlsm.material.calibration import fit_dc
from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import DCParams, DCSettings, failure_q_kpa, pack
from dlsm.material.triaxial_data import TriaxialTest, read_triaxial_csv
from dlsm.solvers import explicit, implicit
from dlsm.solvers.distributed import box_part, write_state
from dlsm.solvers.solve import SOLVERS, solve
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import restrain
from verification.convergence import observed_order
from verification.plots import speed_accuracy
from verification.scene import Checkpoints, MethodStats, RunContext, SceneResult, Tolerance, no_checkpoints
from dlsm.solvers.run import Increment

NAME = "triaxial"
DESCRIPTION = "drained triaxial cube from triaxial data (fit_dc): DLSM vs material point, DC FEM, data"
# the cube, its density, rollers and cell-pressure faces, and the default data: the triaxial
# problem's one definition (dlsm/problem/paper/triaxial.toml); --data replaces the data
PROBLEM = paper_problem("triaxial")
DEFAULT_DATA = PROBLEM.materials[0].data_path
SIDE_M = float(PROBLEM.geometry.size[0])  # the paper's cube
AXIAL_FACE = "z1"  # the platen: under displacement control in the shear
EPS_CAP = 0.15  # largest axial strain sheared to (the paper's curves end at 15 %)
SEAT_FRACTION = 0.1  # seating pressure = this x sigma3 (above the 10 kPa floor for sigma3 >= 102 kPa)
# the node lattice: its outer particles on the cube's faces, each cube of the grid carrying the
# same springs, so uniform strain is an exact equilibrium (docs/model.md, the node lattice)
BOUNDARY = "cells"


@dataclass(frozen=True)
class Level:
    """Resolution of one level: particles across, shear increments, consolidation increments,
    FEM increments, how many of the data's pressures (None = all)."""

    n: int
    n_shear: int
    n_consol: int
    n_fem: int
    pressures: int | None
    tol: float = 1e-4


LEVELS = {
    "test": Level(n=6, n_shear=24, n_consol=4, n_fem=40, pressures=2),
    "quick": Level(n=10, n_shear=40, n_consol=5, n_fem=60, pressures=None),
    "full": Level(n=20, n_shear=100, n_consol=8, n_fem=150, pressures=None),
}

# Convergence study (quick, full; not at test, which must stay fast): at one representative
# confining pressure, the DLSM cube at coarser particle counts across (the main n is added) with
# both solvers, and the FEM cube at several mesh sizes (side / k), each q_rms_rel against the
# material point. The FEM cube is homogeneous (smooth platens, one stress state per P1 cell),
# so its error does not move with the mesh: only its increments set it (a flat line, order ~0).
# the report's convergence table: the size study's errors (convergence-row key -> what it is)
CONVERGENCE_ERRORS = {"error": "q_rms_rel against the material point"}
CONVERGENCE_NOTE = ("uniform strain is exact on the node lattice at every size: the errors are "
                    "the increments' and the explicit relaxation's, so no order")
SWEEP_SIGMA3_KPA = 300.0  # the data's pressure nearest to this one is used
SWEEP_N = {"test": (), "quick": (4, 6, 8), "full": (6, 10, 14)}
# FEM meshes of the study: gmsh's target size side / k (the main mesh, side / 2, is reused).
# gmsh's own size from the box corners caps the elements at about side / 6, so side / 2 .. side /
# 4 all give the same 337-node mesh; the rows carry the effective node spacing,
# side / (nodes^(1/3) - 1). side / 12 (5676 dofs) costs 50 s for the same error to 1e-13.
SWEEP_FEM_DIV = {"test": (), "quick": (8,), "full": (8, 12)}

# The cube is homogeneous (smooth platens) and the node lattice carries uniform strain exactly
# (every particle reads the bulk stress, every cube balances its faces' traction), so every
# particle follows the material point's stress path: what is left of the q error is the
# increments' (the trapezoidal implicit scheme and the explicit relaxation) and the relaxation
# tolerance, measured 0.12-0.16 % of q_f at 40 increments with both solvers at n = 4-10
# (docs/measurements.md, the node lattice). The limit is ten times that; the paper's lattice
# (particles at cell centres) misses it by its boundary layer, 4-7 % at n = 10.
INCREMENT_Q_TOL = 0.01
INCREMENT_EV_TOL = 0.001


def tolerances(level: str) -> dict[str, Tolerance]:
    """The scene's tolerances (the same at every level: the cube is exact, its increments are
    not)."""
    return {
        "q_rms_rel": Tolerance(INCREMENT_Q_TOL, (
            "the node lattice is exact for the homogeneous cube: the increments' error (0.12-"
            "0.16 % of q_f measured at 40 increments, the same at n = 4-10) and the relaxation "
            "tolerance, ten times over")),
        "ev_rms": Tolerance(INCREMENT_EV_TOL, (
            "the same for eps_vol: 1e-5-3e-5 measured at 40 increments, against 0.003 asked "
            "of the lattice")),
        "fem_q_rms_rel": Tolerance(0.03, "the FEM cube is homogeneous (smooth platens), so it "
                                   "only differs from the material point by its increments "
                                   "(mid-increment tangent, second order): a cross-check of "
                                   "the reference itself"),
    }


TOLERANCES = tolerances("quick")
# where the size study ran both solvers (quick, full): how far the implicit answer lies beyond
# the explicit run's own convergence tolerance (metric: the excess, so the limit is 0)
AGREEMENT = Tolerance(0.0, "implicit and explicit solve the same cube: their q_rms_rel and their "
                      "q curves (RMS over q_f) may differ by at most the explicit run's own "
                      "convergence tolerance (its last particle-size step, its increment "
                      "spread and its relaxation error, all measured in this run)")


# --------------------------------------------------------------------------------------------
def particles_across(side_m: float, size_m: float, boundary: str = BOUNDARY) -> int:
    """Particles across a cube of ``side_m`` with particles of ``size_m`` (dlsm.lattice.cube_lattice)."""
    n = int(round(side_m / size_m))
    return n + 1 if boundary == "cells" else n


def shear_targets(eps_max: float, n: int, grading: float = 1.5) -> np.ndarray:
    """(n,) axial strain targets eps_max (k/n)^grading: small steps where the curve bends most."""
    return eps_max * (np.arange(1, n + 1) / n) ** grading


def _qs(solver: str, cond: Conditions, st, incs, tol: float, sets: list[str], checkpoint: dict | None = None):
    """The cube's increments by ``solver``; checkpoint: RunContext.checkpoint kwargs."""
    qs = explicit.QuasiStaticSettings(tol=tol, max_steps=20000,
                                      ramp_steps=explicit.ramp_for(st.lattice, layout=st.layout))
    return solve(st, cond, incs, solver, explicit_settings=qs,
                 implicit_settings=implicit.ImplicitSettings(tol=tol, max_iterations=40),
                 measure_sets=sets, progress=False, **(checkpoint or {}))


def dlsm_triaxial(params: DCParams, settings: DCSettings, sigma3_kpa: float, n: int, side_m: float,
                  eps_targets: np.ndarray, solver: str = "explicit", n_consol: int = 5,
                  tol: float = 1e-4, ck: Checkpoints = no_checkpoints,
                  boundary: str = BOUNDARY, problem=None) -> dict:
    """Drained triaxial test of an n^3 DLSM cube of side ``side_m`` (m) at ``sigma3_kpa`` (kPa);
    ``boundary``: the lattice's (dlsm.lattice.cube_lattice).

    Returns eps_axial, q_kpa, eps_vol (compression positive, from the end of consolidation, the
    first entry 0 at the end of consolidation), the final state, steps, wall time, convergence,
    the particle spacing size_m. ``problem``: the cube's restraints, cell-pressure faces and
    density (default the triaxial problem)."""
    problem = PROBLEM if problem is None else problem
    t0 = time.perf_counter()
    lat, layout = box_part((n, n, n), cube_spacing(n, side_m, boundary), boundary)  # mpirun: a part
    st = new_state(lat, DCMaterial(params, settings), problem.materials[0].density_kg_m3, EngineSettings())
    st.layout = layout
    cond = Conditions(lat)
    restrain(cond, problem, layout)  # the rollers
    cell = [ld.group for ld in problem.loads if ld.kind == "pressure"]  # the cell-pressure faces
    for face in cell:
        cond.pressure(face, 1.0, name=face)  # 1 Pa, scaled by the increments' factors
    faces = [f"{c}{s}" for c in "xyz" for s in "01"]
    p3 = sigma3_kpa * 1e3
    seat = SEAT_FRACTION * p3
    ps = seat * (p3 / seat) ** (np.arange(0, n_consol + 1) / n_consol)
    incs = [Increment(factors=dict.fromkeys(cell, p), label=f"consolidation {p / 1e3:.0f} kPa")
            for p in ps]
    tag = f"sigma3_{sigma3_kpa:g}kpa_n{n}_side{side_m * 1e3:g}mm_shear{len(eps_targets)}"  # ck: checkpoint kwargs
    if boundary != "cells":
        tag += f"_{boundary}"
    if solver != "explicit":  # its own tags: both solvers may run in one scene run
        tag += f"_{solver}"
    h1 = _qs(solver, cond, st, incs, tol, faces, ck(f"{tag}_consolidation"))
    u0 = {f: np.array(h1.mean_u[f][-1]) for f in faces}
    L = [measure.effective_length(lat, a, layout) for a in range(3)]
    cond.displacement_control("axial", AXIAL_FACE, 2)
    uz0 = u0["z1"][2]
    incs = [Increment(factors={AXIAL_FACE: 0.0}, displacements_m={"axial": uz0 - e * L[2]},
                               label=f"shear {100 * e:.2f} %") for e in eps_targets]
    h2 = _qs(solver, cond, st, incs, tol, faces, ck(f"{tag}_shear"))
    area = measure.face_area(lat, "z1", layout)
    ea, q, ev = [0.0], [0.0], [0.0]
    for k in range(len(eps_targets)):
        eps = np.array([(h2.mean_u[f"{c}1"][k][a] - u0[f"{c}1"][a]) - (h2.mean_u[f"{c}0"][k][a] - u0[f"{c}0"][a])
                        for a, c in enumerate("xyz")]) / np.array(L)  # Eqs. 28-30, tension +
        s1 = -h2.reaction["z1"][k][2] / area / 1e3  # Eq. 31, kPa, compression +
        ea.append(-eps[2])
        q.append(s1 - sigma3_kpa)
        ev.append(-eps.sum())
    conv = all(h1.converged) and all(h2.converged)
    particles, bonds = global_sizes(st)
    return {"eps_axial": np.array(ea), "q_kpa": np.array(q), "eps_vol": np.array(ev), "state": st,
            "steps": int(sum(h1.steps) + sum(h2.steps)), "wall_s": time.perf_counter() - t0,
            "converged": conv, "particles": particles, "bonds": bonds, "size_m": lat.spacing}


def fem_triaxial(params: DCParams, settings: DCSettings, sigma3_kpa: float, eps_max: float,
                 n_increments: int, side_m: float = SIDE_M, mesh_size_m: float | None = None) -> dict:
    """The incremental DC FEM cube (homogeneous: smooth platens, so a coarse mesh is exact);
    mesh_size_m: gmsh target size (m), default side / 2."""
    from dlsm.geometry.scenes import triaxial_cube as cube_scene
    from reference_fem.duncan_chang import triaxial_cube

    t0 = time.perf_counter()
    scene = cube_scene(side_m, mesh_size_m=side_m / 2 if mesh_size_m is None else mesh_size_m)
    r = triaxial_cube(params, sigma3_kpa, eps_max, n_increments, settings, scene=scene, n_consolidation=3)
    return {"eps_axial": r.eps_axial, "q_kpa": r.q_kpa, "eps_vol": r.eps_vol, "dofs": r.dofs,
            "wall_s": time.perf_counter() - t0, "flags": r.flags}


def compare(params: DCParams, settings: DCSettings, sigma3_kpa: float, curve: dict) -> tuple[float, float]:
    """(RMS (q - q_MP) / q_f, RMS (eps_vol - eps_vol_MP)) of a curve on its own strain grid."""
    mp = predict_curves(params, sigma3_kpa, settings=settings, eps_axial=curve["eps_axial"])
    qf = failure_q_kpa(sigma3_kpa, pack(params, settings))
    return (float(np.sqrt(np.mean(((curve["q_kpa"] - mp.q_kpa) / qf) ** 2))),
            float(np.sqrt(np.mean((curve["eps_vol"] - mp.eps_vol) ** 2))))


def data_misfit(params: DCParams, settings: DCSettings, test: TriaxialTest, curve: dict) -> float:
    """RMS (q_curve - q_data) / q_f over the data points up to the data's peak q that lie inside
    the curve's strain range (curve interpolated linearly)."""
    ip = int(np.argmax(test.q_kpa))
    e, q = test.eps_axial[: ip + 1], test.q_kpa[: ip + 1]
    m = e <= curve["eps_axial"][-1]
    qf = failure_q_kpa(test.sigma3_kpa, pack(params, settings))
    qc = np.interp(e[m], curve["eps_axial"], curve["q_kpa"])
    return float(np.sqrt(np.mean(((qc - q[m]) / qf) ** 2)))


# --------------------------------------------------------------------------------------------
# The model as the paper uses it, one setting for the material point, the FEM and the DLSM:
# Eq. 10 with nu* = 0.42, nu capped at 0.49 (the DLSM's volumetric model carries any nu < 0.5)
SCENE_SETTINGS = DCSettings()
NU_CAP_NOTE = (
    f"DCSettings (Eq. 10, nu* = {SCENE_SETTINGS.nu_star}, nu cap {SCENE_SETTINGS.nu_cap}) for "
    "all three methods; the DLSM lattice: pair springs at min(nu, 1/4) plus the volumetric "
    "energy (dlsm.springs)")


def _write_curves(path: Path, rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sigma3_kpa", "eps_axial", "q_kpa", "eps_vol"])
        for s3, e, q, v in rows:
            for a, b, c in zip(e, q, v):
                w.writerow([f"{s3:g}", f"{a:.8e}", f"{b:.8e}", f"{c:.8e}"])


def _plot(path: Path, tests: list[TriaxialTest], curves: dict, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, t in enumerate(tests):
        col = colours[k % len(colours)]
        c = curves[t.sigma3_kpa]
        a1.plot(100 * t.eps_axial, t.q_kpa, "o", ms=3, color=col, mfc="none",
                label=f"data {t.sigma3_kpa:g} kPa")
        a2.plot(100 * t.eps_axial, 100 * t.eps_vol, "o", ms=3, color=col, mfc="none")
        for key, fmt, lab in (("mp", "-", "material point"), ("fem", "--", "FEM"), ("dlsm", "s:", "DLSM")):
            cc = c[key]
            a1.plot(100 * cc["eps_axial"], cc["q_kpa"], fmt, ms=3, color=col, label=lab if k == 0 else None)
            a2.plot(100 * cc["eps_axial"], 100 * cc["eps_vol"], fmt, ms=3, color=col)
    a1.set_xlabel("axial strain (%)")
    a1.set_ylabel("q = sigma1 - sigma3 (kPa)")
    a2.set_xlabel("axial strain (%)")
    a2.set_ylabel("volumetric strain (%, contraction +)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    a1.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _row(method: str, size_m: float, particles, dofs, steps, increments: int, wall_s: float,
         error: float, sigma3_kpa: float, study: str = "pressures", bonds=None) -> dict:
    """One convergence row (the same keys for every method, as the report's table wants).
    study: "pressures" (the main resolution at every sigma3), "size" (the particle-size / mesh
    sweep at SWEEP_SIGMA3_KPA), "increments" (the increment study)."""
    return {"method": method, "study": study, "size_m": size_m, "particles": particles, "bonds": bonds,
            "dofs": dofs, "steps": steps, "increments": increments, "wall_s": wall_s, "error": error,
            "sigma3_kpa": sigma3_kpa}


def curve_difference(params: DCParams, settings: DCSettings, sigma3_kpa: float, a: dict, b: dict) -> dict:
    """How far two DLSM curves of one test lie apart: RMS (q_a - q_b) / q_f and RMS
    (eps_vol_a - eps_vol_b), b interpolated onto a's strain grid (both start at 0)."""
    qf = failure_q_kpa(sigma3_kpa, pack(params, settings))
    qb = np.interp(a["eps_axial"], b["eps_axial"], b["q_kpa"])
    vb = np.interp(a["eps_axial"], b["eps_axial"], b["eps_vol"])
    return {"q_curve_rms_diff_rel": float(np.sqrt(np.mean(((a["q_kpa"] - qb) / qf) ** 2))),
            "ev_curve_rms_diff": float(np.sqrt(np.mean((a["eps_vol"] - vb) ** 2)))}


def _log(msg: str) -> None:
    print(f"triaxial: {msg}", file=sys.stderr, flush=True)


def _size_study(ctx: RunContext, lv: Level, params: DCParams, settings: DCSettings, tests: list[TriaxialTest],
                curves: dict, per: dict, conv: list[dict]) -> dict:
    """The convergence study at the data's pressure nearest SWEEP_SIGMA3_KPA: DLSM at
    SWEEP_N[level] + the main n with both solvers (the main run's curve is reused for
    ctx.solver), FEM P1 at side / SWEEP_FEM_DIV[level]; appends study="size" rows to ``conv``
    and returns the metrics: observed orders and the implicit-vs-explicit agreement."""
    t = min(tests, key=lambda t: abs(t.sigma3_kpa - SWEEP_SIGMA3_KPA))
    s3 = float(t.sigma3_kpa)
    eps_max = float(min(EPS_CAP, np.max(t.eps_axial)))
    targets = shear_targets(eps_max, lv.n_shear)
    # one-off start-up (numba kernels, the implicit driver's solver set-up) outside the timed
    # rows: a 3^3 cube, two shear increments, per solver
    for solver in SOLVERS:
        dlsm_triaxial(params, settings, s3, 3, SIDE_M, targets[:2], solver, 1, lv.tol)
    main = {}  # solver -> curve at the main n
    orders = {}
    for solver in SOLVERS:
        hs, es = [], []
        for n in (*SWEEP_N[ctx.level], lv.n):
            if n == lv.n and solver == ctx.solver:
                d = curves[s3]["dlsm"]  # the main run at this pressure
            else:
                d = dlsm_triaxial(params, settings, s3, n, SIDE_M, targets, solver, lv.n_consol, lv.tol,
                                  ck=ctx.checkpoint)
            qr, evr = compare(params, settings, s3, d)
            conv.append(_row(f"dlsm-{solver}", d["size_m"], d["particles"], None, d["steps"], lv.n_shear,
                             d["wall_s"], qr, s3, study="size", bonds=d["bonds"]))
            _log(f"size study sigma3 {s3:g}: {solver} n = {n}: q_rms_rel {qr:.4f} ev_rms {evr:.2e} "
                 f"({d['wall_s']:.1f} s, converged {d['converged']})")
            hs.append(d["size_m"])
            es.append(qr)
            if n == lv.n:
                main[solver] = d
        orders[solver] = observed_order(hs, es)
    # the paper's lattice (particles at cell centres) on the same cube: what the node lattice buys
    pl = dlsm_triaxial(params, settings, s3, lv.n, SIDE_M, targets, "implicit", lv.n_consol, lv.tol,
                       ck=ctx.checkpoint, boundary="paper")
    pq, pev = compare(params, settings, s3, pl)
    conv.append(_row("dlsm-implicit-paper-lattice", pl["size_m"], pl["particles"], None, pl["steps"],
                     lv.n_shear, pl["wall_s"], pq, s3, study="size", bonds=pl["bonds"]))
    _log(f"size study sigma3 {s3:g}: the paper's lattice, implicit, n = {lv.n}: q_rms_rel {pq:.4f} "
         f"ev_rms {pev:.2e}")
    fh, fe = [], []
    for k in (None, *SWEEP_FEM_DIV[ctx.level]):  # None: the main mesh, from the main run
        f = curves[s3]["fem"] if k is None else fem_triaxial(params, settings, s3, eps_max, lv.n_fem,
                                                             mesh_size_m=SIDE_M / k)
        fq, _ = compare(params, settings, s3, f)
        size = SIDE_M / ((f["dofs"] / 3) ** (1 / 3) - 1)  # effective node spacing (m)
        conv.append(_row("fem-P1", size, None, f["dofs"], None, lv.n_fem, f["wall_s"], fq, s3, study="size"))
        _log(f"size study sigma3 {s3:g}: FEM P1 mesh {size * 1e3:.2f} mm ({f['dofs']} dofs): q_rms_rel "
             f"{fq:.2e} ({f['wall_s']:.1f} s)")
        fh.append(size)
        fe.append(fq)
    # agreement of the two solvers at the main n: the relative difference of the scene's main
    # metric and the distance between the curves, against the explicit run's own convergence
    # tolerance (how much its q_rms_rel still moves: last particle-size step, plus the largest
    # move on halving / doubling the increments in the increment study; the explicit DC update
    # is first order in the increment, the implicit trapezoidal one second order)
    qe, eve = compare(params, settings, s3, main["explicit"])
    qi, evi = compare(params, settings, s3, main["implicit"])
    ex_rows = [r for r in conv if r["study"] == "size" and r["method"] == "dlsm-explicit"]
    ex_rows.sort(key=lambda r: r["size_m"])
    size_step = abs(ex_rows[0]["error"] - ex_rows[1]["error"]) if len(ex_rows) >= 2 else float("nan")
    inc = [r["error"] for r in conv if r["study"] == "increments" and r["method"] == "dlsm-explicit"
           and r["sigma3_kpa"] == s3]
    inc_spread = max(abs(e - qe) for e in inc) if inc else float("nan")
    # the relaxation's own error: the main explicit cube relaxed ten times tighter (on the node
    # lattice the particle-size and increment errors are ~1e-3 of q_f, where the relaxation's
    # 1e-4 of the forces is no longer negligible)
    tight = dlsm_triaxial(params, settings, s3, lv.n, SIDE_M, targets, "explicit", lv.n_consol,
                          lv.tol / 10)
    relax = curve_difference(params, settings, s3, main["explicit"], tight)["q_curve_rms_diff_rel"]
    _log(f"explicit relaxation error (n = {lv.n}, {s3:g} kPa, tol {lv.tol:g} vs {lv.tol / 10:g}): "
         f"{relax:.2e} of q_f ({tight['wall_s']:.1f} s)")
    # all are errors of the explicit answer (particle size, increments, relaxation): their sum
    # bounds it
    own_tol = float(np.nansum([size_step, inc_spread, relax]))
    diff = curve_difference(params, settings, s3, main["implicit"], main["explicit"])
    agree = {"sigma3_kpa": s3, "particles_across": lv.n,
             "q_rms_rel_explicit": qe, "q_rms_rel_implicit": qi,
             "q_rms_rel_rel_diff": abs(qi - qe) / qe, "ev_rms_explicit": eve, "ev_rms_implicit": evi,
             **diff, "explicit_size_step_q_rms_rel": size_step,
             "explicit_increment_spread_q_rms_rel": inc_spread, "explicit_relaxation_q_rms_rel": relax,
             "explicit_convergence_tol": own_tol,
             "within_explicit_tolerance": bool(abs(qi - qe) <= own_tol
                                               and diff["q_curve_rms_diff_rel"] <= own_tol),
             "wall_s_explicit": main["explicit"]["wall_s"], "wall_s_implicit": main["implicit"]["wall_s"]}
    _log(f"implicit vs explicit (n = {lv.n}, {s3:g} kPa): q_rms_rel {qi:.4f} vs {qe:.4f}, curves "
         f"{diff['q_curve_rms_diff_rel']:.4f} of q_f apart; explicit's own tolerance {own_tol:.4f}")
    return {"dlsm_observed_order": orders[ctx.solver], "dlsm_observed_order_by_solver": orders,
            "fem_observed_order": observed_order(fh, fe), "size_study_sigma3_kpa": s3,
            "paper_lattice_q_rms_rel": pq, "paper_lattice_ev_rms": pev,
            "implicit_vs_explicit_q_rms_rel_diff": agree["q_rms_rel_rel_diff"],
            "implicit_vs_explicit_beyond_tolerance": max(
                0.0, abs(qi - qe) - own_tol, diff["q_curve_rms_diff_rel"] - own_tol),
            "implicit_vs_explicit": agree}


def run(ctx: RunContext) -> SceneResult:
    lv = LEVELS[ctx.level]
    data = Path(ctx.data_path) if ctx.data_path is not None else DEFAULT_DATA
    tests_all = read_triaxial_csv(data, **ctx.options.get("reader", {}))  # runner: --data's options
    fit = fit_dc(tests_all, source=str(data))
    params, settings = fit.params, SCENE_SETTINGS
    # one test per pressure (the first), in increasing sigma3; at `test` the lowest and highest
    by_s3: dict[float, TriaxialTest] = {}
    for t in tests_all:
        by_s3.setdefault(t.sigma3_kpa, t)
    tests = [by_s3[s] for s in sorted(by_s3)]
    if lv.pressures is not None and len(tests) > lv.pressures:
        tests = [tests[0], tests[-1]] if lv.pressures == 2 else tests[: lv.pressures]
    out = Path(ctx.out_dir)
    per, curves, rows, conv = {}, {}, [], []
    dl_wall = fem_wall = 0.0
    steps = 0
    fem_dofs = 0
    d_last = None
    all_conv = True
    for t in tests:
        s3 = float(t.sigma3_kpa)
        eps_max = float(min(EPS_CAP, np.max(t.eps_axial)))
        d = dlsm_triaxial(params, settings, s3, lv.n, SIDE_M, shear_targets(eps_max, lv.n_shear),
                          ctx.solver, lv.n_consol, lv.tol, ck=ctx.checkpoint)
        f = fem_triaxial(params, settings, s3, eps_max, lv.n_fem)
        mp = predict_curves(params, s3, eps_max, 300, settings=settings)
        q_rel, ev = compare(params, settings, s3, d)
        fq_rel, fev = compare(params, settings, s3, f)
        per[s3] = {"q_rms_rel": q_rel, "ev_rms": ev, "fem_q_rms_rel": fq_rel, "fem_ev_rms": fev,
                   "data_q_rms_rel": data_misfit(params, settings, t, d),
                   "mp_data_q_rms_rel": data_misfit(params, settings, t, mp._asdict()),
                   "q_end_dlsm_kpa": float(d["q_kpa"][-1]), "q_end_mp_kpa": float(mp.q_kpa[-1]),
                   "eps_max": eps_max, "converged": d["converged"]}
        curves[s3] = {"dlsm": d, "fem": f, "mp": mp._asdict()}
        rows.append((s3, d["eps_axial"], d["q_kpa"], d["eps_vol"]))
        dl_wall += d["wall_s"]
        fem_wall += f["wall_s"]
        steps += d["steps"]
        fem_dofs = f["dofs"]
        all_conv &= d["converged"]
        d_last = d
        conv.append(_row(f"dlsm-{ctx.solver}", SIDE_M / lv.n, d["particles"], None, d["steps"], lv.n_shear,
                         d["wall_s"], q_rel, s3, bonds=d["bonds"]))
        conv.append(_row("fem-P1", SIDE_M / 2, None, f["dofs"], None, lv.n_fem, f["wall_s"], fq_rel, s3))
        _log(f"sigma3 {s3:g} kPa: DLSM q_rms_rel {q_rel:.4f} ev_rms {ev:.2e} ({d['wall_s']:.1f} s, "
             f"{d['steps']} steps); FEM {fq_rel:.4f} ({f['wall_s']:.1f} s)")
    notes = [f"data {data.name}: {len(tests_all)} tests; fitted {params.to_dict()}",
             f"solver {ctx.solver}; cube {SIDE_M * 1e3:g} mm, {lv.n}^3 particles (h = {SIDE_M / lv.n * 1e3:g} mm); "
             f"{lv.n_consol} consolidation + {lv.n_shear} shear increments (targets eps_max (k/n)^1.5), "
             f"relaxation tol {lv.tol:g}; FEM {lv.n_fem} increments",
             NU_CAP_NOTE]
    if not all_conv:
        notes.append("WARNING: some DLSM increments stopped at the step cap")
    # increment study (quick, full): the explicit DC update is path dependent and first order in
    # the increment; measure how the error moves with the increment count at the lowest pressure
    metrics_extra = {}
    if ctx.level != "test":
        t = tests[0]
        s3 = float(t.sigma3_kpa)
        eps_max = float(min(EPS_CAP, np.max(t.eps_axial)))
        study = {}
        for m in (lv.n_shear // 2, lv.n_shear * 2):
            d = dlsm_triaxial(params, settings, s3, lv.n, SIDE_M, shear_targets(eps_max, m), ctx.solver,
                              lv.n_consol, lv.tol, ck=ctx.checkpoint)
            qr, evr = compare(params, settings, s3, d)
            study[m] = {"q_rms_rel": qr, "ev_rms": evr, "wall_s": d["wall_s"]}
            conv.append(_row(f"dlsm-{ctx.solver}", SIDE_M / lv.n, d["particles"], None, d["steps"],
                             m, d["wall_s"], qr, s3, study="increments", bonds=d["bonds"]))
            _log(f"increment study sigma3 {s3:g}: {m} increments q_rms_rel {qr:.4f} ev_rms {evr:.2e}")
        study[lv.n_shear] = {"q_rms_rel": per[s3]["q_rms_rel"], "ev_rms": per[s3]["ev_rms"],
                             "wall_s": conv[0]["wall_s"]}
        metrics_extra["increment_study"] = {"sigma3_kpa": s3, "by_increments": dict(sorted(study.items()))}
        metrics_extra.update(_size_study(ctx, lv, params, settings, tests, curves, per, conv))
    metrics = {
        "q_rms_rel": max(p["q_rms_rel"] for p in per.values()),
        "ev_rms": max(p["ev_rms"] for p in per.values()),
        "fem_q_rms_rel": max(p["fem_q_rms_rel"] for p in per.values()),
        "data_q_rms_rel": max(p["data_q_rms_rel"] for p in per.values()),
        "per_sigma3": per, "particles_across": lv.n, "shear_increments": lv.n_shear,
        "fit_params": params.to_dict(), "nu_cap": SCENE_SETTINGS.nu_cap,
        "nu_star": SCENE_SETTINGS.nu_star, **metrics_extra,
    }
    files = []
    _write_curves(out / "curves_dlsm.csv", rows)
    _write_curves(out / "curves_fem.csv", [(s, c["fem"]["eps_axial"], c["fem"]["q_kpa"], c["fem"]["eps_vol"])
                                           for s, c in curves.items()])
    _write_curves(out / "curves_material_point.csv",
                  [(s, c["mp"]["eps_axial"], c["mp"]["q_kpa"], c["mp"]["eps_vol"]) for s, c in curves.items()])
    files += ["curves_dlsm.csv", "curves_fem.csv", "curves_material_point.csv"]
    _plot(out / "triaxial_curves.png", tests, curves,
          f"triaxial ({data.name}): data, material point, FEM, DLSM {lv.n}^3 [{ctx.level}]")
    files.append("triaxial_curves.png")
    size_rows = [r for r in conv if r["study"] == "size"]
    with warnings.catch_warnings():  # at test: one particle size per method, no order to fit
        warnings.simplefilter("ignore")
        if size_rows:
            s3s = size_rows[0]["sigma3_kpa"]
            speed_accuracy(out / "triaxial_speed_accuracy.png", size_rows,
                           f"triaxial {s3s:g} kPa: q_rms_rel vs material point (DLSM: particle size, "
                           "both solvers; FEM P1: mesh size)")
        else:
            speed_accuracy(out / "triaxial_speed_accuracy.png", conv, "triaxial: q_rms_rel vs material point")
    files.append("triaxial_speed_accuracy.png")
    files.append(write_state(out / "triaxial_last.vtu", d_last["state"]).name)
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=dl_wall, particles=d_last["particles"],
                                     bonds=d_last["bonds"], steps=steps),
                 "fem": MethodStats(wall_s=fem_wall, dofs=fem_dofs)},
        tolerances={**tolerances(ctx.level), **({"implicit_vs_explicit_beyond_tolerance": AGREEMENT}
                                     if "implicit_vs_explicit_beyond_tolerance" in metrics else {})},
        files=files, notes=notes, convergence=conv)
