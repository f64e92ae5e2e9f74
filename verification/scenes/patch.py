"""patch: uniaxial stress on a linear-elastic cube; apparent E and nu against the input.

Rollers on the faces x0, y0, z0 (each face held along its normal), a pressure on x1; strains
from mean face displacements over the distance between the outer particle layers (Eqs. 28-30)
and stress from the support reaction on x0 (Eq. 31). No FEM: the exact answer is the input.
The set-up is the patch problem's (dlsm/problem/paper/patch.toml).
The node lattice (dlsm.lattice.cube_lattice) carries uniform stress exactly, so what is left is
the solve's tolerance; the paper's lattice at the largest n is reported beside it
(``paper_lattice_E_rel_error``, ``paper_lattice_nu_abs_error``): its boundary layer.
"""

from __future__ import annotations

import time

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.lattice import cube_spacing
from dlsm.layout import global_sizes
from dlsm.state import NU_STABLE_MAX, EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import apply_loads, restrain
from dlsm.solvers.distributed import box_part
from dlsm.solvers.solve import SOLVERS
from verification.plots import line_plot, speed_accuracy
from verification.scene import Checkpoints, MethodStats, RunContext, SceneResult, Tolerance, no_checkpoints
from verification.statics import solve_linear

NAME = "patch"
DESCRIPTION = "uniaxial cube, linear elastic: apparent E and nu against the input"
# E, nu, density, the pressure, the side and the rollers: the patch problem's one definition
PROBLEM = paper_problem("patch")
_ELASTIC = PROBLEM.materials[0]
E_PA = float(_ELASTIC.material.E_pa)
PRESSURE_PA = next(ld.value[0] for ld in PROBLEM.loads if ld.kind == "pressure")
SIDE_M = float(PROBLEM.geometry.size[0])
# particles across the cube, coarse to fine; the last one gives the metrics
SIZES = {"test": (8, 16), "quick": (8, 12, 16, 20), "full": (10, 14, 20, 28)}
# the size study by the other solver too (the report's convergence table shows both); the test
# level runs the chosen solver alone
BOTH_SOLVERS = {"test": False, "quick": True, "full": True}

BOUNDARY = "cells"  # the node lattice: its outer particles on the faces

# the report's convergence table: the size study's errors (convergence-row key -> what it is)
CONVERGENCE_ERRORS = {"error": "E_app relative", "nu_abs_error": "nu_app absolute"}
CONVERGENCE_NOTE = ("uniform stress is exact on the node lattice at every size: the errors are "
                    "the solve's (explicit relaxation to 1e-5 of the forces), so no order")

TOLERANCES = {
    "E_rel_error": Tolerance(0.005, "the node lattice carries uniform stress exactly (E to "
                             "1e-15 with a direct solve): what is left is the relaxation's "
                             "tolerance (1e-5 of the forces); the paper's lattice is soft by "
                             "about 0.45/n (2.6 % at n = 20)"),
    "nu_abs_error": Tolerance(0.002, "the same: nu exact to the solve's tolerance; the paper's "
                              "lattice lies O(1/n) off (0.004 at n = 20)"),
}


def apparent(n: int, nu: float, solver: str, ck: Checkpoints = no_checkpoints,
             boundary: str = BOUNDARY) -> dict:
    """Apparent E (Pa) and nu of an n^3 cube; also particles, bonds, steps, wall time."""
    h = cube_spacing(n, SIDE_M, boundary)
    lat, layout = box_part((n, n, n), h, boundary)  # under mpirun this rank's part alone
    t0 = time.perf_counter()
    st = new_state(lat, ElasticMaterial(E_PA, nu), _ELASTIC.density_kg_m3, EngineSettings())
    st.layout = layout
    cond = Conditions(lat)
    restrain(cond, PROBLEM, layout)
    apply_loads(cond, PROBLEM)
    res = solve_linear(st, cond, solver, measure_sets=["x0"],
                       **ck(f"n{n}" if boundary == BOUNDARY else f"n{n}_{boundary}"))
    eps = measure.face_strains(lat, st.u, layout)  # Eqs. 28-30
    sigma = measure.face_stress(lat, "x0", res.reaction["x0"], layout)[0]  # Eq. 31
    wall = time.perf_counter() - t0
    particles, bonds = global_sizes(st)
    return {"n": n, "size_m": h, "E_app": -sigma / eps[0], "nu_app": -eps[1] / eps[0],
            "particles": particles, "bonds": bonds, "steps": res.steps, "wall_s": wall}


def run(ctx: RunContext) -> SceneResult:
    nu = float(ctx.options.get("nu", _ELASTIC.material.nu))
    if not (-0.5 < nu < NU_STABLE_MAX):
        raise InputError(f"--nu {nu}: the default lattice is stable for nu < {NU_STABLE_MAX} "
                         "(measured; docs/measurements.md), give a value below it")
    rows = [apparent(n, nu, ctx.solver, ctx.checkpoint) for n in SIZES[ctx.level]]
    last = rows[-1]
    paper = apparent(last["n"], nu, ctx.solver, ctx.checkpoint, boundary="paper")
    metrics = {
        "E_rel_error": abs(last["E_app"] - E_PA) / E_PA,
        "nu_abs_error": abs(last["nu_app"] - nu),
        "paper_lattice_E_rel_error": abs(paper["E_app"] - E_PA) / E_PA,
        "paper_lattice_nu_abs_error": abs(paper["nu_app"] - nu),
        "E_app_pa": last["E_app"], "nu_app": last["nu_app"], "nu_input": nu,
        "particles_across": last["n"],
    }
    by_solver = {ctx.solver: rows}
    if BOTH_SOLVERS[ctx.level]:
        for solver in (s for s in SOLVERS if s != ctx.solver):
            def ck(key: str, solver: str = solver):  # its own checkpoint names
                return ctx.checkpoint(f"{key}_{solver}")
            by_solver[solver] = [apparent(n, nu, solver, ck) for n in SIZES[ctx.level]]
    conv = [{"method": f"dlsm-{solver}", "size_m": r["size_m"], "particles": r["particles"],
             "bonds": r["bonds"], "steps": r["steps"], "wall_s": r["wall_s"],
             "error": abs(r["E_app"] - E_PA) / E_PA, "nu_app": r["nu_app"],
             "nu_abs_error": abs(r["nu_app"] - nu)} for solver, rs in by_solver.items() for r in rs]
    files = []
    line_plot(ctx.out_dir / "patch_E.png",
              [{"x": [r["n"] for r in rows], "y": [r["E_app"] / E_PA for r in rows], "fmt": "o-", "label": "E_app / E"},
               {"x": [r["n"] for r in rows], "y": [r["nu_app"] / nu if nu else r["nu_app"] for r in rows], "fmt": "s-",
                "label": "nu_app / nu"}],
              "particles across the cube", "apparent / input", "patch: uniaxial cube")
    files.append("patch_E.png")
    speed_accuracy(ctx.out_dir / "patch_speed_accuracy.png", conv, "patch: E error")
    files.append("patch_speed_accuracy.png")
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=last["wall_s"], particles=last["particles"],
                                     bonds=last["bonds"], steps=last["steps"])},
        tolerances=TOLERANCES, files=files, convergence=conv,
        notes=[f"solver {ctx.solver}; E = {E_PA:.3g} Pa, nu = {nu}, p = {PRESSURE_PA:.3g} Pa on x1"],
    )
