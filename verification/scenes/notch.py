"""notch: the notch plate in tension, linear elastic; sigma_xx along the monitoring line.

The set-up (docs/model.md, where the paper is silent): 200 x 100 x 10 mm, semicircular notch
R = 20 mm in the edge y = 100 mm at x = 100 mm; 1 MPa in +x on x = 200 mm; u_x = 0 on x = 0; u_y = 0 at (0, 0, 0) and
(0, 0, 10 mm), u_z = 0 at (0, 0, 0). E = 30 GPa, nu = 0.3, rho = 2450 kg/m3. Nothing can break
(no fracture check), nothing is non-linear (no DC update).

The lattice: the node lattice with cut cubes (dlsm.lattice.build_lattice boundary "cells"):
particles on the grid's nodes, each grid cube with the fraction of its volume inside the plate
(the notch's arc cuts them), its springs and volume scaled by it; uniform strain is an exact
equilibrium on whole cubes, so the plate's faces carry no boundary layer.

DLSM samples: the particles on the line x = 100 mm, z = 5 mm, averaged per row. A particle's
stress is the mean over its share of the solid, so each row is read at its particles'
tributary centroid (measure.tributary_centroid: the node itself inside, ~h/4 under the surface
at the root); the root value is that of the notch root's surface point y = 80 mm, extrapolated
linearly from the last two rows' centroids (measure.surface_extrapolation, second order). FEM
(P2) is sampled at the rows' points, the root at y = 80 mm (``fem_sxx_notch_root_pa``).

Both DLSM solvers (see :func:`runs`): the explicit solver, the paper's reference, runs the
sizes it can afford at the level; the implicit solver (one sparse solve of the same force
function) runs those and finer ones. The metrics come from the finest lattice of the run
(``metrics_from`` names it); ``implicit_vs_explicit_sxx_max_rel`` checks, on the lattices both
solved, that the implicit answer is the explicit one to the relaxation tolerance. The
convergence rows and the speed-accuracy plot show both solvers and the FEM mesh sweep.

What limits the accuracy: the root, where the cut cubes' solid fractions stand for the arc's
shape; its surface value converges at order 1.6-1.8 (1.02 % at 1 mm). Two choices make it
converge at all (docs/measurements.md, "Weighted least squares at the cut root"): the
particles' least squares weigh each bond by the solid around it, and every cut cube above 1e-3
of solid is kept; unweighted, or with the arc's slivers under 5 % left out, the root's error
jumped by 1-3 % from one size to the next. The paper's lattice (particles at cell centres,
whole cells) had the staircase (converging like sqrt(h)) and the free faces' boundary layer.
"""

from __future__ import annotations

import time

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.geometry.scenes import notch_plate
from dlsm.layout import SERIAL, global_sizes
from dlsm.state import EngineSettings, State, new_state
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import apply_loads, restrain
from dlsm.solvers.distributed import scene_part, set_rows, write_state
from verification.convergence import observed_order
from verification.plots import line_plot, speed_accuracy
from verification.scene import Checkpoints, MethodStats, RunContext, SceneResult, Tolerance, no_checkpoints
from verification.statics import solve_linear

NAME = "notch"
DESCRIPTION = "notch plate, linear elastic: sigma_xx on the monitoring line, DLSM against FEM"
# E, nu, density and traction: the notch problem's one definition, which the FEM reads too
PROBLEM = paper_problem("notch")
# particle sizes (m), coarse to fine, per solver. 5 mm leaves two particles through the 10 mm
# thickness (all surface particles): the coarse point of the convergence study only. The
# explicit solver (the paper's reference) runs the sizes it can afford at the level; the
# implicit solver (one sparse solve of the same force function) runs them too, and finer
# ones (at quick down to 1 mm, 30 s). Three sizes per solver give an observed order; each tiles
# the plate exactly (10/3 and 10/6 mm too). "test" runs the 2.5 mm lattice alone.
EXPLICIT = {"test": (0.0025,), "quick": (0.005, 0.01 / 3, 0.0025), "full": (0.0025, 0.01 / 6, 0.001)}
IMPLICIT = {"test": (), "quick": (0.005, 0.0025, 0.01 / 6, 0.001), "full": (0.002, 0.001, 0.0005)}
# FEM (P2) element sizes at the notch and along the monitoring line (m), coarse to fine; the
# finest is the reference. Refined along the line too: graded from the root alone, P2 elements
# of 3-5 mm at y = 70-76 mm put 0.8 % errors into the sampled line (measured against a mesh
# refined to 0.25 mm there), which a lattice finer than 1 mm would read as its own error.
FEM_NOTCH = {"test": (0.001,), "quick": (0.002, 0.001, 0.0005), "full": (0.001, 0.0005, 0.00025)}


# the report's convergence table: the size study's errors (convergence-row key -> what it is)
CONVERGENCE_ERRORS = {"error": "sigma_xx max over the line", "error_root": "sigma_xx at the root"}
CONVERGENCE_NOTE = "against the finest P2 FEM; the root is the line's largest error"

RELAXATION_SXX = 0.003  # what the explicit relaxation leaves in sigma_xx (AGREEMENT, measured)


def tolerances(level: str) -> dict[str, Tolerance]:
    """1.5 % at quick (the root's surface value, the line's largest error, converges at order
    1.6-1.8 on the cut node lattice: 1.02 % measured at 1 mm, quick's finest), carried to
    another level's finest h at order 1.5 to a coarser h (test's 2.5 mm: 5.9 %; 5.1 %
    measured) and at order 1 to a finer one (full's 0.5 mm: 0.75 %); plus what the explicit
    relaxation leaves (RELAXATION_SXX). Levels with two sizes or more per solver also require
    the error to fall with every refinement."""
    r = min(EXPLICIT[level] + IMPLICIT[level]) / min(IMPLICIT["quick"])
    scale = r ** 1.5 if r > 1 else r
    limit = 0.015 * scale + RELAXATION_SXX
    why = ("the cut cubes at the notch root (their solid fractions stand for the arc's shape), "
           "order 1.6-1.8: 1.02 % measured at 1 mm, 1.5 %" + (
               f" carried to this level's h (x {scale:.3g})" if scale != 1 else "")
           + ", plus the explicit relaxation's 0.3 %")
    tols = {"sxx_rel_error_max": Tolerance(limit, why),
            "sxx_root_rel_error": Tolerance(limit, "the root's surface value (the line's largest "
                                            "error): as above")}
    if min(len(EXPLICIT[level]), len(IMPLICIT[level])) >= 2:
        tols["sxx_error_refinement_ratio_max"] = Tolerance(1.0, (
            "smaller particles, higher accuracy (the paper's claim): each solver's line error at "
            "each size over the error at the next coarser size, the largest, below 1"))
    return tols


# explicit relaxation stops at an unbalanced-force ratio of 1e-5; the plate's slow bending modes
# leave ~0.3 % of max sigma_xx in the relaxed answer (measured at 2.5 mm); 1 % is three times it
AGREEMENT = Tolerance(0.01, "the explicit run's own relaxation error (unbalanced-force ratio "
                      "1e-5 leaves ~0.3 % in sigma_xx, measured); both solve the same lattice")


TOLERANCES = tolerances("quick")


def notch_conditions(lat, problem=PROBLEM, layout=SERIAL) -> Conditions:
    """The plate's restraints and its traction on the right face (module docstring)."""
    cond = Conditions(lat)
    restrain(cond, problem, layout)
    apply_loads(cond, problem)
    return cond


def notch_state(scene, h: float, problem=PROBLEM) -> tuple[State, Conditions]:
    """The scene's lattice at particle size h (m), its state and conditions, unsolved (under
    mpirun this rank's part, built alone)."""
    lat, layout = scene_part(scene, h, "cells")
    # the paper's springs (Eqs. 12, 20; k_s < 0 at nu 0.3): linear elastic, one modulus and no
    # fracture, where they are stable (docs/measurements.md: uniform-stiffness limits), the
    # paper's own model of its own scene
    st = new_state(lat, problem.material(), problem.materials[0].density_kg_m3,
                   EngineSettings(shear_model="paper"))
    st.layout = layout
    return st, notch_conditions(lat, problem, layout)


def dlsm_profile(scene, h: float, solver: str, ck: Checkpoints = no_checkpoints,
                 problem=PROBLEM) -> dict:
    """sigma_xx (Pa) per particle row along the monitoring line, and run figures."""
    t0 = time.perf_counter()
    st, cond = notch_state(scene, h, problem)
    lat = st.lattice
    res = solve_linear(st, cond, solver,
                       **ck(f"h{h * 1e3:.4g}mm" + ("" if solver == "explicit" else "_implicit")))
    # the line's particles over the ranks: y, where each is read (tributary centroid), sigma_xx
    line = set_rows(st, lat.sets["monitor"],
                    np.column_stack([lat.x0[:, 1], measure.tributary_centroid(lat)[:, 1],
                                     st.stress[:, 0]]))
    y, yc, s_xx = line.T
    row = np.round(y / (0.5 * h)).astype(np.int64)
    rows = np.unique(row)
    ys = np.array([np.mean(yc[row == r]) for r in rows])
    sxx = np.array([np.mean(s_xx[row == r]) for r in rows])
    top = float(np.max(scene.lines["monitor"][:, 1]))  # the line ends at the notch root
    if ys.size >= 2 and ys[-1] < top - 1e-9 * h:  # the root row read under the surface
        sxx[-1] = measure.surface_extrapolation(ys[-1], sxx[-1], ys[-2], sxx[-2], top)
        ys[-1] = top
    particles, bonds = global_sizes(st)
    return {"size_m": h, "y": ys, "sxx": sxx, "particles": particles, "bonds": bonds,
            "steps": res.steps, "wall_s": time.perf_counter() - t0, "state": st, "solver": solver}


def runs(level: str, solver: str) -> list[tuple[float, str]]:
    """(particle size, solver) of each DLSM run: with ``--solver explicit`` (the default) the
    explicit sizes by the explicit solver and the implicit sizes by the implicit one; with
    ``--solver implicit`` every size by the implicit solver."""
    if solver == "implicit":
        return [(h, "implicit") for h in sorted(set(EXPLICIT[level]) | set(IMPLICIT[level]), reverse=True)]
    return [(h, "explicit") for h in EXPLICIT[level]] + [(h, "implicit") for h in IMPLICIT[level]]


def run(ctx: RunContext) -> SceneResult:
    from reference_fem.api import solve_notch_plate

    scene = notch_plate()
    x_line, z_line = 0.1, 0.5 * scene.meta.get("thickness_m", 0.01)
    dl = [dlsm_profile(scene, h, solver, ctx.checkpoint) for h, solver in runs(ctx.level, ctx.solver)]
    fem = []
    for hn in FEM_NOTCH[ctx.level]:
        t0 = time.perf_counter()
        pts = [np.column_stack([np.full(d["y"].size, x_line), d["y"], np.full(d["y"].size, z_line)])
               for d in dl]
        sol = solve_notch_plate(notch_mesh_size_m=hn, line_mesh_size_m=hn,
                                sample_points_m=np.concatenate(pts),
                                problem=PROBLEM)
        fem.append({"size_m": hn, "sol": sol, "wall_s": time.perf_counter() - t0})
    ref = fem[-1]["sol"]
    sxx_ref = ref.extra["points_sxx_pa"]
    offsets = np.cumsum([0] + [d["y"].size for d in dl])
    conv = []
    for k, d in enumerate(dl):
        f = sxx_ref[offsets[k]:offsets[k + 1]]
        d["fem"] = f
        d["err_max"] = float(np.max(np.abs(d["sxx"] - f)) / np.max(np.abs(f)))
        d["err_root"] = float(abs(d["sxx"][-1] - f[-1]) / abs(f[-1]))
        conv.append({"method": f"dlsm-{d['solver']}", "size_m": d["size_m"], "particles": d["particles"],
                     "bonds": d["bonds"], "steps": d["steps"], "wall_s": d["wall_s"], "error": d["err_max"],
                     "error_root": d["err_root"]})
    root_ref = fem[-1]["sol"].extra["root_sxx_pa"]
    for f in fem:
        conv.append({"method": "fem-P2", "size_m": f["size_m"], "dofs": f["sol"].dofs,
                     "wall_s": f["wall_s"],
                     "error": abs(f["sol"].extra["root_sxx_pa"] - root_ref) / abs(root_ref)
                     if f is not fem[-1] else 0.0})
    # the metrics come from the finest lattice of the run (the chosen solver's on a tie)
    last = min(dl, key=lambda d: (d["size_m"], d["solver"] != ctx.solver))
    ref_runs = {d["size_m"]: d for d in dl if d["solver"] == "explicit"}
    twins = [(ref_runs[d["size_m"]], d) for d in dl if d["solver"] == "implicit" and d["size_m"] in ref_runs]
    metrics = {
        "sxx_rel_error_max": last["err_max"], "sxx_root_rel_error": last["err_root"],
        "dlsm_sxx_root_pa": float(last["sxx"][-1]), "fem_sxx_root_pa": float(last["fem"][-1]),
        "fem_sxx_notch_root_pa": float(root_ref), "root_row_y_m": float(last["y"][-1]),
        "metrics_from": f"dlsm-{last['solver']} h = {last['size_m'] * 1e3:.3g} mm",
        "sxx_rel_error_max_by_size": {f"{d['size_m']:.4g}": d["err_max"] for d in dl
                                      if d["solver"] == "explicit"},
        "implicit_sxx_rel_error_max_by_size": {f"{d['size_m']:.4g}": d["err_max"] for d in dl
                                               if d["solver"] == "implicit"},
    }
    # per solver, its runs coarse to fine: observed orders (max over the line, and the root's
    # surface value) and each refinement's line error over the next coarser size's
    by_solver = {sv: sorted((d for d in dl if d["solver"] == sv), key=lambda d: -d["size_m"])
                 for sv in dict.fromkeys(d["solver"] for d in dl)}
    for key, err in (("dlsm_observed_order_by_solver", "err_max"),
                     ("dlsm_root_observed_order_by_solver", "err_root")):
        metrics[key] = {sv: observed_order([d["size_m"] for d in ds], [d[err] for d in ds])
                        for sv, ds in by_solver.items()}
    ratios = [fine["err_max"] / coarse["err_max"] for ds in by_solver.values()
              for coarse, fine in zip(ds, ds[1:])]
    if ratios:
        metrics["sxx_error_refinement_ratio_max"] = float(max(ratios))
    if twins:  # the same lattices solved by both solvers: the implicit answer is the explicit one
        metrics["implicit_vs_explicit_sxx_max_rel"] = max(
            float(np.max(np.abs(a["sxx"] - b["sxx"])) / np.max(np.abs(a["fem"]))) for a, b in twins)
    tols = tolerances(ctx.level)
    if twins:
        tols["implicit_vs_explicit_sxx_max_rel"] = AGREEMENT
    files = []
    series = []
    for d in dl:  # an implicit run beside an explicit one on the same lattice would coincide
        if d["solver"] == "implicit" and d["size_m"] in ref_runs:
            continue
        series.append({"x": d["y"] * 1e3, "y": d["sxx"] / 1e6,
                       "fmt": "o-" if d["solver"] == "explicit" else "s--",
                       "label": f"DLSM h = {d['size_m'] * 1e3:.3g} mm ({d['solver']})"})
    yy = ref.lines["monitor"]["points"][:, 1]
    series.append({"x": yy * 1e3, "y": ref.extra["line_sxx_pa"] / 1e6, "fmt": "k-", "label": "FEM P2"})
    line_plot(ctx.out_dir / "notch_sxx.png", series, "y (mm), x = 100 mm, z = 5 mm",
              "sigma_xx (MPa)", "notch plate: sigma_xx along the monitoring line (paper Fig. 5)")
    files.append("notch_sxx.png")
    speed_accuracy(ctx.out_dir / "notch_speed_accuracy.png", [c for c in conv if c["error"] > 0],
                   "notch: sigma_xx error (DLSM: max on line vs FEM; FEM: root vs finest)")
    files.append("notch_speed_accuracy.png")
    for solver in dict.fromkeys(d["solver"] for d in dl):  # main solver first
        name = "notch_line.csv" if solver == ctx.solver else f"notch_line_{solver}.csv"
        with open(ctx.out_dir / name, "w") as fh:
            fh.write("size_m,y_m,dlsm_sxx_pa,fem_sxx_pa\n")
            for d in (d for d in dl if d["solver"] == solver):
                for y, a, b in zip(d["y"], d["sxx"], d["fem"]):
                    fh.write(f"{d['size_m']:.6g},{y:.6g},{a:.6g},{b:.6g}\n")
        if name != "notch_line.csv":
            files.append(name)
    files.append("notch_line.csv")
    files.append(write_state(ctx.out_dir / "notch_dlsm.vtu", last["state"]).name)
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=last["wall_s"], particles=last["particles"],
                                     bonds=last["bonds"], steps=last["steps"]),
                 "fem": MethodStats(wall_s=fem[-1]["wall_s"], dofs=fem[-1]["sol"].dofs)},
        tolerances=tols, files=files, convergence=conv,
        notes=[f"metrics from {metrics['metrics_from']}; runs: "
               + ", ".join(f"{d['solver']} {d['size_m'] * 1e3:.3g} mm" for d in dl)
               + f"; FEM P2, notch and line mesh {FEM_NOTCH[ctx.level][-1] * 1e3:g} mm"],
    )
