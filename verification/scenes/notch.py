"""notch: the notch plate in tension, linear elastic; sigma_xx along the monitoring line.

The set-up pinned down in SPEC.md: 200 x 100 x 10 mm, semicircular notch R = 20 mm in the edge
y = 100 mm at x = 100 mm; 1 MPa in +x on x = 200 mm; u_x = 0 on x = 0; u_y = 0 at (0, 0, 0) and
(0, 0, 10 mm), u_z = 0 at (0, 0, 0). E = 30 GPa, nu = 0.3, rho = 2450 kg/m3. Nothing can break
(no fracture check), nothing is non-linear (no DC update).

DLSM samples: the particles whose cells the line x = 100 mm, z = 5 mm crosses, averaged per row
(the line runs along cell faces, so each row's value is the mean of the cells either side, a
second-order estimate on the line). FEM (P2) is sampled at the same points. The "root" values
are those of the row nearest the notch root, y = 80 mm - h/2, for both methods; the FEM value at
the geometric root is reported as ``fem_sxx_notch_root_pa``.
"""

from __future__ import annotations

import time

import numpy as np

from dlsm.conditions import Conditions
from dlsm.geometry.scenes import notch_plate
from dlsm.lattice import build_lattice
from dlsm.state import ElasticMaterial, EngineSettings, new_state
from verification.plots import line_plot, speed_accuracy
from verification.scene import MethodStats, RunContext, SceneResult, Tolerance
from verification.statics import solve_linear

NAME = "notch"
DESCRIPTION = "notch plate, linear elastic: sigma_xx on the monitoring line, DLSM against FEM"
E_PA, NU, RHO, TRACTION_PA = 30.0e9, 0.3, 2450.0, 1.0e6
# particle sizes (m), coarse to fine (the last gives the metrics); FEM notch mesh sizes (m)
# 5 mm leaves two particles through the 10 mm thickness (all surface particles): the coarse
# point of the convergence study only. "test" runs the 2.5 mm lattice alone.
PARTICLES = {"test": (0.0025,), "quick": (0.005, 0.0025), "full": (0.001, 0.0005)}
FEM_NOTCH = {"test": (0.001,), "quick": (0.002, 0.001, 0.0005), "full": (0.002, 0.001, 0.0005)}


def tolerances(level: str) -> dict[str, Tolerance]:
    """The issue's 8 % at quick and full. At test (2.5 mm, R/h = 8) the staircase of the notch
    (cells of 2.5 mm on a 20 mm radius) and the lattice's boundary layer leave 10.8 % (measured,
    both solvers); 12 % is that with the relaxation tolerance's margin."""
    limit = 0.12 if level == "test" else 0.08
    why = ("staircase notch (cells of size h on R = 20 mm) and the lattice's boundary layer: "
           f"{'measured 10.8 % at h = 2.5 mm' if level == 'test' else 'the issue target'}")
    return {"sxx_rel_error_max": Tolerance(limit, why),
            "sxx_root_rel_error": Tolerance(limit + 0.02, "the root row sits in the steepest "
                                            "gradient, where the staircase error is largest")}


TOLERANCES = tolerances("quick")


def _conditions(lat) -> Conditions:
    cond = Conditions(lat)
    cond.roller("left", 0)
    cond.fix("pin_origin", (1, 2))  # the particles nearest the point restraints
    cond.fix("pin_top", (1,))
    cond.traction("right", (TRACTION_PA, 0.0, 0.0))
    return cond


def dlsm_profile(scene, h: float, solver: str) -> dict:
    """sigma_xx (Pa) per particle row along the monitoring line, and run figures."""
    t0 = time.perf_counter()
    lat = build_lattice(scene, h)
    st = new_state(lat, ElasticMaterial(E_PA, NU), RHO, EngineSettings())
    res = solve_linear(st, _conditions(lat), solver)
    idx = lat.sets["monitor"]
    y = lat.x0[idx, 1]
    rows = np.unique(np.round(y / (0.5 * h)).astype(np.int64))
    ys = np.array([np.mean(y[np.round(y / (0.5 * h)).astype(np.int64) == r]) for r in rows])
    sxx = np.array([np.mean(st.stress[idx[np.round(y / (0.5 * h)).astype(np.int64) == r], 0])
                    for r in rows])
    return {"size_m": h, "y": ys, "sxx": sxx, "particles": lat.n_particles, "bonds": lat.n_bonds,
            "steps": res.steps, "wall_s": time.perf_counter() - t0, "state": st}


def run(ctx: RunContext) -> SceneResult:
    from reference_fem.api import solve_notch_plate

    scene = notch_plate()
    x_line, z_line = 0.1, 0.5 * scene.meta.get("thickness_m", 0.01)
    dl = [dlsm_profile(scene, h, ctx.solver) for h in PARTICLES[ctx.level]]
    fem = []
    for hn in FEM_NOTCH[ctx.level]:
        t0 = time.perf_counter()
        pts = [np.column_stack([np.full(d["y"].size, x_line), d["y"], np.full(d["y"].size, z_line)])
               for d in dl]
        sol = solve_notch_plate(notch_mesh_size_m=hn, sample_points_m=np.concatenate(pts))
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
        conv.append({"method": f"dlsm-{ctx.solver}", "size_m": d["size_m"], "particles": d["particles"],
                     "bonds": d["bonds"], "steps": d["steps"], "wall_s": d["wall_s"], "error": d["err_max"]})
    root_ref = fem[-1]["sol"].extra["root_sxx_pa"]
    for f in fem:
        conv.append({"method": "fem-P2", "size_m": f["size_m"], "dofs": f["sol"].dofs,
                     "wall_s": f["wall_s"],
                     "error": abs(f["sol"].extra["root_sxx_pa"] - root_ref) / abs(root_ref)
                     if f is not fem[-1] else 0.0})
    last = dl[-1]
    metrics = {
        "sxx_rel_error_max": last["err_max"], "sxx_root_rel_error": last["err_root"],
        "dlsm_sxx_root_pa": float(last["sxx"][-1]), "fem_sxx_root_pa": float(last["fem"][-1]),
        "fem_sxx_notch_root_pa": float(root_ref), "root_row_y_m": float(last["y"][-1]),
        "sxx_rel_error_max_by_size": {f"{d['size_m']:g}": d["err_max"] for d in dl},
    }
    files = []
    series = []
    for d in dl:
        series.append({"x": d["y"] * 1e3, "y": d["sxx"] / 1e6, "fmt": "o-", "label": f"DLSM h = {d['size_m'] * 1e3:g} mm"})
    yy = ref.lines["monitor"]["points"][:, 1]
    series.append({"x": yy * 1e3, "y": ref.extra["line_sxx_pa"] / 1e6, "fmt": "k-", "label": "FEM P2"})
    line_plot(ctx.out_dir / "notch_sxx.png", series, "y (mm), x = 100 mm, z = 5 mm",
              "sigma_xx (MPa)", "notch plate: sigma_xx along the monitoring line (paper Fig. 5)")
    files.append("notch_sxx.png")
    speed_accuracy(ctx.out_dir / "notch_speed_accuracy.png", [c for c in conv if c["error"] > 0],
                   "notch: sigma_xx error (DLSM: max on line vs FEM; FEM: root vs finest)")
    files.append("notch_speed_accuracy.png")
    with open(ctx.out_dir / "notch_line.csv", "w") as fh:
        fh.write("size_m,y_m,dlsm_sxx_pa,fem_sxx_pa\n")
        for d in dl:
            for y, a, b in zip(d["y"], d["sxx"], d["fem"]):
                fh.write(f"{d['size_m']:.6g},{y:.6g},{a:.6g},{b:.6g}\n")
    files.append("notch_line.csv")
    from dlsm.io import write_snapshot

    write_snapshot(ctx.out_dir / "notch_dlsm.vtu", last["state"])
    files.append("notch_dlsm.vtu")
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=last["wall_s"], particles=last["particles"],
                                     bonds=last["bonds"], steps=last["steps"]),
                 "fem": MethodStats(wall_s=fem[-1]["wall_s"], dofs=fem[-1]["sol"].dofs)},
        tolerances=tolerances(ctx.level), files=files, convergence=conv,
        notes=[f"solver {ctx.solver}; FEM P2, notch mesh {FEM_NOTCH[ctx.level][-1] * 1e3:g} mm"],
    )
