"""large-triaxial: drained triaxial cubes of metres with 1 m particles against the 20 mm cube.

The paper's set-up: cubes of 10, 20, 40 m with 1 m particles at sigma3 = 300 kPa, rockfill II,
against the laboratory-size cube (20 mm, 1 mm particles). The paper's rockfill II curves come
from Dong et al. (2013), which we do not have: this scene uses the paper's Table 1 parameters
directly (dlsm/problem/paper/large-triaxial.toml), the material point as the reference.

Procedure and measurement as in the triaxial scene (:func:`verification.scenes.triaxial.dlsm_triaxial`):
rollers on x0, y0, z0, isotropic consolidation to 300 kPa, axial displacement control on z1
with the lateral pressure held, Eqs. 28-31. All cubes shear along the same strain targets, so
their curves share one strain grid.

What the comparison shows: the DC-DLSM equations are scale-free (k_n, k_s proportional to
E h, forces to sigma h^2; the mass-scaled relaxation has no length in it), so a cube's response
depends only on n, the particles across (side / particle size + 1: the node lattice's outer
particles lie on the faces). A 20 m cube of 2 m particles and the 20 mm cube of 2 mm particles
(equal n) give the same curve up to the relaxation tolerance. The node lattice carries the
homogeneous cube exactly, so cubes of other n give that curve too: there is no size effect at
fixed particle size (the paper's lattice, particles at cell centres, is softer by its boundary
layer, about 0.45 / n).

Metrics: ``q_rms_rel`` = max over the large cubes of RMS (q - q_MP) / q_f;
``q_rms_rel_vs_small`` {side_m: RMS (q - q_small) / q_f}; ``same_ratio_q_rms_rel``: the large cube
with the small cube's n against it (the scale-invariance check).
"""

from __future__ import annotations

import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import failure_q_kpa, pack
from dlsm.problem import paper_problem
from dlsm.solvers.distributed import write_state
from verification.plots import line_plot
from verification.scene import MethodStats, RunContext, SceneResult, Tolerance
from verification.scenes.triaxial import (INCREMENT_Q_TOL, NU_CAP_NOTE, SCENE_SETTINGS, compare,
                                          dlsm_triaxial, particles_across, shear_targets)

NAME = "large-triaxial"
DESCRIPTION = "10-40 m triaxial cubes of 1 m particles (rockfill II, 300 kPa) vs the 20 mm cube"
# rockfill II, the density, the rollers and the cell pressure: the problem's one definition
# (dlsm/problem/paper/large-triaxial.toml); the small cube's set-up is the triaxial problem's
PROBLEM = paper_problem("large-triaxial")
SIGMA3_KPA = next(ld.value[0] for ld in PROBLEM.loads if ld.kind == "pressure") / 1e3
EPS_MAX = 0.15
SMALL_SIDE_M = 0.02


@dataclass(frozen=True)
class Level:
    """Large cubes (side m, particle size m), the small cube's particles across, increments."""

    large: tuple[tuple[float, float], ...]
    n_small: int
    n_shear: int
    n_consol: int = 4
    tol: float = 1e-4


LEVELS = {
    "test": Level(large=((6.0, 1.0), (5.0, 1.0)), n_small=7, n_shear=24),
    # quick: 10 m of 1 m and 20 m of 2 m particles (both n = 10, the small cube's n). With the old
    # fixed 100-step displacement ramp the error grew with n (n = 16: 6.5 %, n = 40: 6.4 % at full;
    # relaxation tol 1e-6 changed nothing, implicit gave 3.0 % and 1.26 %): the platen increment
    # outran the lattice's wave transit and sent the particles along another DC stress path. The
    # ramp now grows with n (explicit.ramp_for): n = 16 at 300-1000 steps is 2.5 % off.
    # The shear increments are the scene's, not the level's (levels differ in the cubes): with 24
    # the explicit DC update's first-order increment error (stiff) cancelled part of the n = 10
    # lattice's softness, so the same 10 m cube of 1 m particles gave 3.39 % at 24 and 3.53 % at 60
    # (about 0.1 % from the fine-increment limit, c/N with c from those two).
    "quick": Level(large=((10.0, 1.0), (20.0, 2.0)), n_small=11, n_shear=60),
    "full": Level(large=((10.0, 1.0), (20.0, 1.0), (40.0, 1.0)), n_small=21, n_shear=60),
}

def tolerances(level: str) -> dict[str, Tolerance]:
    """The scene's tolerances (the same at every level: the node lattice carries every cube
    exactly, whatever its n)."""
    return {
        "q_rms_rel": Tolerance(INCREMENT_Q_TOL, (
            "as in the triaxial scene: the node lattice is exact for the homogeneous cube, what "
            "is left is the increments' error, ten times over")),
        "same_ratio_q_rms_rel": Tolerance(1e-3, (
            "the DC-DLSM equations are scale-free (k ~ E h, F ~ sigma h^2, mass-scaled "
            "relaxation): equal n must give equal curves up to the relaxation tolerance (1e-4 of "
            "the forces; the step counts differ, so the runs are not bit-identical), while a "
            "real size effect would be of the paper's lattice's boundary layer, 1e-1")),
        "q_rms_rel_vs_small_max": Tolerance(1e-3, (
            "cubes of other n than the small cube: the node lattice has no boundary layer, so "
            "they too differ from it only by the relaxation tolerance")),
    }


TOLERANCES = tolerances("quick")


def _log(msg: str) -> None:
    print(f"large-triaxial: {msg}", file=sys.stderr, flush=True)


def run(ctx: RunContext) -> SceneResult:
    lv = LEVELS[ctx.level]
    params, settings = PROBLEM.materials[0].material.params, SCENE_SETTINGS
    targets = shear_targets(EPS_MAX, lv.n_shear)
    qf = failure_q_kpa(SIGMA3_KPA, pack(params, settings))
    out = Path(ctx.out_dir)
    t0 = time.perf_counter()
    small = dlsm_triaxial(params, settings, SIGMA3_KPA, lv.n_small, SMALL_SIDE_M, targets, ctx.solver,
                          lv.n_consol, lv.tol, ck=ctx.checkpoint)
    small_rel, small_ev = compare(params, settings, SIGMA3_KPA, small)
    _log(f"small cube {SMALL_SIDE_M * 1e3:g} mm, n = {lv.n_small}: q_rms_rel {small_rel:.4f} "
         f"({small['wall_s']:.1f} s)")
    runs = {}
    for side, h in lv.large:
        n = particles_across(side, h)
        d = dlsm_triaxial(params, settings, SIGMA3_KPA, n, side, targets, ctx.solver, lv.n_consol, lv.tol,
                          ck=ctx.checkpoint, problem=PROBLEM)
        rel, ev = compare(params, settings, SIGMA3_KPA, d)
        vs_small = float(np.sqrt(np.mean(((d["q_kpa"] - small["q_kpa"]) / qf) ** 2)))
        runs[side] = {"n": n, "particle_size_m": h, "curve": d, "q_rms_rel": rel, "ev_rms": ev,
                      "q_rms_rel_vs_small": vs_small}
        _log(f"{side:g} m cube, n = {n}: q_rms_rel {rel:.4f}, vs small {vs_small:.2e} ({d['wall_s']:.1f} s)")
    same = [r for r in runs.values() if r["n"] == lv.n_small]
    # levels where no large cube has the small cube's n run one more (scale check, its own size)
    if not same:
        side = float((lv.n_small - 1) * lv.large[0][1])
        d = dlsm_triaxial(params, settings, SIGMA3_KPA, lv.n_small, side, targets, ctx.solver,
                          lv.n_consol, lv.tol, ck=ctx.checkpoint, problem=PROBLEM)
        same_rel = float(np.sqrt(np.mean(((d["q_kpa"] - small["q_kpa"]) / qf) ** 2)))
        scale_side = side
    else:
        same_rel = same[0]["q_rms_rel_vs_small"]
        scale_side = [s for s, r in runs.items() if r["n"] == lv.n_small][0]
    mp = predict_curves(params, SIGMA3_KPA, settings=settings, eps_axial=small["eps_axial"])
    metrics = {
        "q_rms_rel": max(r["q_rms_rel"] for r in runs.values()),
        "q_rms_rel_vs_small": {f"{s:g}": r["q_rms_rel_vs_small"] for s, r in runs.items()},
        "q_rms_rel_vs_small_max": max(r["q_rms_rel_vs_small"] for r in runs.values()),
        "same_ratio_q_rms_rel": same_rel, "same_ratio_side_m": scale_side,
        "per_size": {f"{s:g}": {k: r[k] for k in ("n", "particle_size_m", "q_rms_rel", "ev_rms",
                                                   "q_rms_rel_vs_small")} for s, r in runs.items()},
        "small_q_rms_rel": small_rel, "small_ev_rms": small_ev, "n_small": lv.n_small,
        "shear_increments": lv.n_shear,
    }
    # files: curves (the contract's columns; one block per cube, sigma3 the same), plot, VTU
    files = []
    with open(out / "curves_dlsm.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sigma3_kpa", "eps_axial", "q_kpa", "eps_vol"])
        for r in runs.values():
            c = r["curve"]
            for a, b, v in zip(c["eps_axial"], c["q_kpa"], c["eps_vol"]):
                w.writerow([f"{SIGMA3_KPA:g}", f"{a:.8e}", f"{b:.8e}", f"{v:.8e}"])
    with open(out / "curves_by_size.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["cube", "side_m", "particle_size_m", "eps_axial", "q_kpa", "eps_vol"])
        cubes = [("small", SMALL_SIDE_M, SMALL_SIDE_M / lv.n_small, small)]
        cubes += [(f"large-{s:g}m", s, r["particle_size_m"], r["curve"]) for s, r in runs.items()]
        cubes += [("material-point", 0.0, 0.0, mp._asdict())]
        for name, s, h, c in cubes:
            for a, b, v in zip(c["eps_axial"], c["q_kpa"], c["eps_vol"]):
                w.writerow([name, f"{s:g}", f"{h:g}", f"{a:.8e}", f"{b:.8e}", f"{v:.8e}"])
    files += ["curves_dlsm.csv", "curves_by_size.csv"]
    series = [{"x": 100 * mp.eps_axial, "y": mp.q_kpa, "fmt": "-", "color": "k", "label": "material point"},
              {"x": 100 * small["eps_axial"], "y": small["q_kpa"], "fmt": "o", "ms": 5,
               "label": f"{SMALL_SIDE_M * 1e3:g} mm cube, n = {lv.n_small}"}]
    series += [{"x": 100 * r["curve"]["eps_axial"], "y": r["curve"]["q_kpa"], "fmt": "s--", "ms": 3,
                "label": f"{s:g} m cube, {r['particle_size_m']:g} m particles (n = {r['n']})"}
               for s, r in runs.items()]
    line_plot(out / "large_triaxial_q.png", series, "axial strain (%)", "q (kPa)",
              f"large triaxial: rockfill II, sigma3 = {SIGMA3_KPA:g} kPa [{ctx.level}]")
    series_v = [{"x": 100 * mp.eps_axial, "y": 100 * mp.eps_vol, "fmt": "-", "color": "k", "label": "material point"}]
    series_v += [{"x": 100 * r["curve"]["eps_axial"], "y": 100 * r["curve"]["eps_vol"], "fmt": "s--",
                  "ms": 3, "label": f"{s:g} m cube (n = {r['n']})"} for s, r in runs.items()]
    line_plot(out / "large_triaxial_ev.png", series_v, "axial strain (%)", "volumetric strain (%)",
              "large triaxial: volumetric strain")
    files += ["large_triaxial_q.png", "large_triaxial_ev.png"]
    last = list(runs.values())[-1]["curve"]
    files.append(write_state(out / "large_triaxial_last.vtu", last["state"]).name)
    conv = [{"method": f"dlsm-{ctx.solver}", "size_m": r["particle_size_m"], "side_m": s,
             "particles": r["curve"]["particles"], "steps": r["curve"]["steps"],
             "wall_s": r["curve"]["wall_s"], "error": r["q_rms_rel"]} for s, r in runs.items()]
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=time.perf_counter() - t0, particles=last["particles"],
                                     bonds=last["bonds"], steps=sum(r["curve"]["steps"] for r in runs.values()))},
        tolerances=tolerances(ctx.level), files=files, convergence=conv,
        notes=["rockfill II from the paper's Table 1 (its source data, Dong et al. 2013, are not "
               "available here); the material point is the reference",
               f"solver {ctx.solver}; {lv.n_consol} consolidation + {lv.n_shear} shear increments to "
               f"{100 * EPS_MAX:g} %", NU_CAP_NOTE,
               "explicit loading path: each increment is ramped over "
               "explicit.ramp_for(lattice) steps (40 per particle across); with a fixed 100-step "
               "platen ramp the error grew with n (16^3 cube 6.5 %, 40 m cube 6.4 % of q_f), "
               "because the increment outran the wave transit and took the particles along "
               "another DC stress path; with the ramp the 16^3 cube is 2.45 % off (implicit 3.0 %)"
               ])
