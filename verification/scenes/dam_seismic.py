"""dam-seismic: bonded granular dam under gravity and pseudo-static lambda g (paper Sec. 5.2,
Figs. 16-18), DC rockfill I, u_n* = 0.02 m.

Set-up (dlsm.geometry.scenes.dam_seismic): the 45 m dam slice (crest 10 m, slopes 1V:1.5H, x from
the upstream toe = the heel, y up, z out of plane), one material. Plane strain: u_z = 0 on every
particle (the slice). Foundation (y = 0) fixed. Stages (explicit quasi-static, fracture on):
gravity (g = 9.81 m/s2 along -y), then the horizontal pseudo-static acceleration lambda g in +x
(downstream: the inertial load rocks the dam downstream and puts the upstream heel in tension)
raised to lambda = 0.2, 0.5, 0.8 in turn on top of gravity. One loading path, lambda increasing
(a bonded material with breakage is path dependent; the paper's separate runs for each lambda and
this monotonic path agree as long as nothing breaks before the last lambda).

The problem (material, density, u_n*, restraint, gravity, the largest lambda) is read from its
one definition, dlsm/problem/paper/dam-seismic.toml. Material (choice): Duncan-Chang rockfill I (Table 1) as in the paper, with the sigma3 floor
(0.1 p_a) that makes E_i finite where gravity leaves sigma3 near zero (crest, slopes) and in
tension zones, where DC is soft (E_t falls as q approaches q_f at the floored sigma3). Eq. 10 as
the paper uses it (nu* = 0.42, nu capped at 0.49), the lattice's volumetric model (dlsm.springs).
Density 2000 kg/m3 (chosen; the paper gives none).

Strength implied by u_n*: a bond breaks at the strain eps* = u_n*/h (0.04 at h = 0.5 m); DC in
uniaxial tension at the floor gives q(eps*) = 0.75 MPa at h = 0.5 m (paper: ~0.67 MPa), 0.54 MPa
at 3 m: a fixed u_n* makes coarse lattices weaker.

The lattice: the node lattice (dlsm.lattice.build_lattice boundary "cells"), the slopes' cut
cubes with their solid fractions; its particles lie on the foundation, the slopes and the
crest (the crest point and the lines are read at the surface).

Equilibrium: each stage is relaxed in chunks until the unbalanced-force ratio is below tol or the
crest has moved more than COLLAPSE_FRACTION of the height (a mechanism: no pseudo-static
equilibrium exists) or the step budget is spent; non-convergence is reported, never hidden.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
from dlsm.conditions import Conditions
from dlsm.geometry.scenes import dam_seismic
from dlsm.layout import SERIAL, global_sizes, owned
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import restrain
from verification.plots import line_plot
from verification.scene import Checkpoints, MethodStats, RunContext, SceneResult, Tolerance, no_checkpoints
from dlsm.solvers.run import Increment
from dlsm.solvers.distributed import (bond_rows, component_labels, scene_part, set_rows, unique_values,
                                     write_state)
from dlsm.solvers.solve import solve
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN

NAME = "dam-seismic"
DESCRIPTION = "bonded dam, gravity + pseudo-static 0.2/0.5/0.8 g, DC rockfill I: broken bonds, centre-line displacement"
# material, density, u_n*, restraint, gravity and the largest lambda: the problem's one
# definition (dlsm/problem/paper/dam-seismic.toml)
PROBLEM = paper_problem("dam-seismic")
_ROCKFILL = PROBLEM.materials[0]
UN_STAR_M = _ROCKFILL.un_star_m
RHO = _ROCKFILL.density_kg_m3
_SEISMIC = next(ld for ld in PROBLEM.loads if ld.kind == "acceleration")
LAMBDAS = (0.2, 0.5, _SEISMIC.value[0])  # the loading path, lambda increasing
DC_SETTINGS = _ROCKFILL.material.settings  # Eq. 10 as the paper uses it (nu* 0.42, cap 0.49)
PARTICLE = {"test": 3.0, "quick": 1.5, "full": 0.5}
# the node lattice (particles on the grid's nodes, the cut cubes of the slopes with their solid
# fractions): the slopes and the crest carry no boundary layer
BOUNDARY = "cells"
# step budget per stage (a collapsing stage stops earlier, at COLLAPSE_FRACTION); the node
# lattice relaxes more slowly than the paper's (its cut slope cubes: at 8000 steps the quick
# 0.2 g and 0.5 g stages stood at ratios 1.1e-4 and 1.6e-4 against tol 1e-4)
STAGE_STEPS = {"test": 6000, "quick": 12000, "full": 60000}
CHUNK = 1000
# a stage is one increment relaxed in chunks (the crest watched between them): each chunk takes
# the tangent at the state it starts from and keeps it (the DC tangent lags a chunk)
DC_SCHEME = "euler"
TOL = 1e-4
COLLAPSE_FRACTION = 0.02  # crest displacement > 2 % of H (0.9 m): a mechanism, not a static state
# a stage whose explicit state turns non-finite while bonds break and its unbalanced-force ratio
# is above this (a mechanism far from any equilibrium: measured 0.43-0.65 through the 0.5 m
# dam's collapse at 0.8 g, against <= 3e-4 in the stages that settle) is a collapse; what a
# report needs of the last finite state is kept after every chunk
COLLAPSE_RATIO = 1e-2
LAST_FINITE = ("u", "v", "bond_state", "stress")
HEEL_PARTICLES = 4  # "near the heel": within 4 particle sizes of the toe (region "heel")

TOLERANCES = {
    "gravity_broken_fraction": Tolerance(0.0, "a bonded dam stands under its own weight on a fixed "
                                         "foundation: gravity compresses it, nothing may break"),
    "broken_fraction_0.2": Tolerance(0.0, "at 0.2 g the pseudo-static safety factor of the "
                                     "cohesive (c = 175 kPa) rockfill slopes is well above 1: no "
                                     "bond may break (the paper shows none)"),
    "unconverged_stages_below_0.8": Tolerance(0.0, "gravity, 0.2 g and 0.5 g must reach static "
                                              "equilibrium (unbalanced-force ratio < 1e-4)"),
    "displacement_decrease": Tolerance(0.0, "crest displacement grows with lambda (a stiffer "
                                       "response to a larger load is impossible): the largest "
                                       "decrease between successive lambdas must be 0"),
    "broken_before_last_lambda": Tolerance(0.0, "breakage makes the response path dependent: the "
                                           "one monotonic path stands for the paper's separate "
                                           "run at each lambda only while nothing has broken "
                                           "before the last (module docstring): gravity, 0.2 g "
                                           "and 0.5 g must leave every bond below u_n*"),
}


def _owned_bonds(st) -> np.ndarray:
    """(B,) bool the bonds this process counts (a bond by its first particle's owner)."""
    return owned(st)[st.bond_i]


def _broken(st) -> np.ndarray:
    """(B,) bool the broken bonds this process counts."""
    return (st.bond_state == BOND_BROKEN) & _owned_bonds(st)


def _attached(st, foundation: np.ndarray) -> np.ndarray:
    """(N,) bool: particles joined to a foundation particle by a path of intact bonds (over the
    ranks: distributed.component_labels)."""
    label = component_labels(st, st.bond_state == BOND_ACTIVE)
    mine = label[foundation[owned(st)[foundation]]]
    return np.isin(label, unique_values(st, mine))


def _max(st, x: np.ndarray) -> float:
    return st.layout.max(float(x.max()) if x.size else -np.inf)


def stretch(st, bonds: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """The most stretched intact bond (of ``bonds``, default all) over the ranks: (u_n / u_n*,
    its midpoint (3,) m, its unit vector (3,)); u_n counted from the bond's placement (Eq. 14);
    of equal stretches the first bond of the lattice."""
    lat = st.lattice
    un = np.einsum("ij,ij->i", lat.n0, st.u[st.bond_j] - st.u[st.bond_i]) - st.un_ref
    ok = (st.bond_state == BOND_ACTIVE) & _owned_bonds(st)
    if bonds is not None:
        ok &= bonds
    r = np.where(ok, un / st.un_star, -np.inf)
    k = int(np.argmax(r))
    top = (float(r[k]), 0.5 * (lat.x0[st.bond_i[k]] + lat.x0[st.bond_j[k]]), lat.n0[k])
    if st.layout.owned is None:
        return top
    key = int(st.layout.bond_ids[k])
    best = min(st.layout.part.comm.tompi4py().allgather((-top[0], key, top[1], top[2])),
               key=lambda c: (c[0], c[1]))
    return -best[0], best[2], best[3]


def section_heel_stress_kpa(st, foundation: np.ndarray, lam: float, g: float = 9.81) -> float:
    """The heel's vertical stress (kPa, compression +) of the section taken as a rigid block on
    its base (beam statics, N/B - 6 M/B^2 per unit thickness): weight W of the placed particles,
    the pseudo-static lam W at their centroid's height, moments about the base's centre (sums
    and extremes over the ranks)."""
    lat, lay, own = st.lattice, st.layout, owned(st)
    m = st.mass * (st.active & own)
    msum = float(lay.sum(float(m.sum())))
    W = msum * g
    xc, yc = lay.sum(m @ lat.x0[:, :2]) / msum
    xb = lat.x0[foundation[own[foundation]], 0]
    hi, lo = _max(st, xb), -_max(st, -xb)
    B, x_mid = float(hi - lo), 0.5 * float(hi + lo)
    z = lat.x0[own, 2]
    t = float(_max(st, z) - (-_max(st, -z))) + lat.spacing  # the slice's thickness (plane_axis 2)
    yb = lat.x0[foundation[own[foundation]], 1]
    M = W * (xc - x_mid) + lam * W * (yc - float(lay.sum(float(yb.sum())) / lay.sum(float(yb.size))))
    return (W / B - 6.0 * M / B ** 2) / t / 1e3


def _chunk_files(path: Path, layout) -> list[tuple[int, int, Path]]:
    """The chunk checkpoints of one stage's tag path: (chunk index, steps before the chunk,
    file), in chunk order. File names: ``TAG_chunkJ_fromS.npz`` (a rank's: with the layout's
    suffix, ``TAG_chunkJ_fromS.rankR-of-K.npz``)."""
    out = []
    tail = Path(layout.checkpoint_file("x.npz")).name[1:]  # ".npz" or ".rankR-of-K.npz"
    for f in path.parent.glob(f"{path.stem}_chunk*_from*{tail}"):
        m = re.fullmatch(re.escape(path.stem) + r"_chunk(\d+)_from(\d+)" + re.escape(tail), f.name)
        if m:
            out.append((int(m.group(1)), int(m.group(2)), f))
    return sorted(out)


def crest_u(st, crest: np.ndarray) -> np.ndarray:
    """(3,) the displacement of the crest's particle (the set ``crest``), from its owner."""
    return set_rows(st, crest, st.u)[0].copy()


def _relax_stage(st, cond, factors: dict, budget: int, crest: int, H: float, label: str,
                 ck: Checkpoints = no_checkpoints) -> dict:
    """Apply the load factors and relax in chunks of CHUNK steps (one quasi_static call each,
    so the crest can be watched between them); returns steps, converged, collapsed, ratio.

    Checkpoints: one tag per stage (``ck(label)``); chunk J writes ``TAG_chunkJ_fromS.npz``
    (S: the stage's steps before it) and, once it has finished, the stage's older chunk files
    are removed: at most two files per stage while a chunk runs, one after it. On resume the
    stage jumps to its last chunk file (a finished chunk restores its end state, a stopped one
    continues), the steps before it taken from the name: bit for bit the uninterrupted run."""
    kw = ck(label)
    path = kw.get("checkpoint_path")
    j, steps = 0, 0
    resume = False
    if path is not None and kw.get("resume"):
        found = _chunk_files(Path(path), st.layout)
        if found:
            j, steps, _ = found[-1]
            resume = True
    conv, collapsed, ratio = False, False, float("nan")
    diverged = None
    u_start = crest_u(st, crest)  # the stage's start (on resume: restored by the previous stage)
    broken_start = st.layout.broken_bonds(st)
    while steps < budget:
        inc = Increment(factors=factors if j == 0 else {}, label=label)
        n = min(CHUNK, budget - steps)
        kwj = {}
        if path is not None:
            kwj = {"checkpoint_path": Path(path).with_name(f"{Path(path).stem}_chunk{j}_from{steps}.npz"),
                   "checkpoint_every_steps": kw.get("checkpoint_every_steps", 0), "resume": resume}
        last = {name: getattr(st, name).copy() for name in LAST_FINITE}
        try:
            qs = ex.QuasiStaticSettings(tol=TOL, max_steps=n, dc_scheme=DC_SCHEME, warn_at_cap=False)
            hist = solve(st, cond, [inc], "explicit", explicit_settings=qs, progress=False, **kwj)
        except FloatingPointError as exc:
            # a mechanism under way (bonds breaking in this stage, far from equilibrium): its
            # fast motion outran the mass-scaled step; the stage is a collapse, reported from
            # the last finite state (the end of the previous chunk). Anything else is an error.
            if not (j > 0 and st.layout.broken_bonds(st) > broken_start and ratio > COLLAPSE_RATIO):
                raise
            for name, val in last.items():
                getattr(st, name)[...] = val
            st.refresh_geometry()
            diverged = str(exc)
            collapsed = True
            if st.layout.root:
                print(f"dam-seismic: {label}: the state diverged during the collapse ({exc}); "
                      f"reported from the end of chunk {j}", file=sys.stderr)
            break
        resume = False
        if path is not None:  # chunk j has finished and is checkpointed: drop the older ones
            for jj, _, f in _chunk_files(Path(path), st.layout):
                if jj < j:
                    f.unlink(missing_ok=True)
        j += 1
        steps += hist.steps[0]
        ratio = float(hist.ratio[0])
        conv = bool(hist.converged[0])
        moved = float(np.linalg.norm(crest_u(st, crest) - u_start))
        broken = st.layout.broken_bonds(st)
        if st.layout.root:
            print(f"dam-seismic: {label}: {steps} steps, ratio {ratio:.2e}, broken {broken}, "
                  f"crest moved {moved:.3g} m", file=sys.stderr)
        if conv:
            break
        if moved > COLLAPSE_FRACTION * H:
            collapsed = True
            break
    return {"steps": steps, "converged": conv, "collapsed": collapsed, "ratio": ratio,
            "diverged": diverged}


def run(ctx: RunContext) -> SceneResult:
    import warnings

    h = PARTICLE[ctx.level]
    t0 = time.perf_counter()
    scene = dam_seismic(particle_size_m=h, heel_size_m=max(3.0, HEEL_PARTICLES * h))
    meta = scene.meta
    H = meta["height_m"]
    lat, layout = scene_part(scene, h, BOUNDARY)  # under mpirun this rank's part alone
    st = new_state(lat, PROBLEM.material(), RHO, EngineSettings(fracture=True, un_star_m=UN_STAR_M))
    st.layout = layout
    cond = Conditions(lat)
    restrain(cond, PROBLEM, layout)
    cond.fix_particles(np.arange(lat.n_particles), (2,))  # plane strain: the slice
    cond.gravity(PROBLEM.gravity, axis=PROBLEM.vertical)
    cond.pseudo_static(1.0, axis=_SEISMIC.axis, g_m_s2=PROBLEM.g_pseudo_static)
    cond.factors["gravity"] = 0.0
    cond.factors["seismic"] = 0.0
    crest = lat.sets["crest_centre"]  # one particle, on the ranks that hold it
    line = lat.sets["vertical_1"]
    heel = lat.sets["heel"]
    in_heel = np.zeros(lat.n_particles, dtype=bool)
    in_heel[heel] = True
    heel_bonds = in_heel[st.bond_i] | in_heel[st.bond_j]
    n_heel = layout.sum(float(np.count_nonzero(heel_bonds & _owned_bonds(st))))
    n_bonds = global_sizes(st)[1]
    budget = STAGE_STEPS[ctx.level]
    stages = [("gravity", {"gravity": 1.0, "seismic": 0.0}, None)] + \
             [(f"lambda={lam:g}", {"seismic": lam}, lam) for lam in LAMBDAS]
    rows, profiles = [], []
    total_steps = 0
    ok_before_collapse = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for label, factors, lam in stages:
            if not ok_before_collapse:
                rows.append({"label": label, "lambda": lam, "skipped": True})
                continue
            r = _relax_stage(st, cond, factors, budget, crest, H, label, ctx.checkpoint)
            total_steps += r["steps"]
            b = _broken(st)
            bb = np.nonzero(b)[0]
            mid = bond_rows(st, bb, 0.5 * (lat.x0[st.bond_i[bb]] + lat.x0[st.bond_j[bb]]))
            bonded = _attached(st, lat.sets["foundation"])
            # the centre line's rows over the ranks: y, u, attached
            rows_l = set_rows(st, line, np.column_stack([lat.x0[:, 1], st.u, bonded]))
            attached = rows_l[:, 4] > 0.5
            line_disp = np.linalg.norm(rows_l[attached, 1:4], axis=1)
            n_broken = int(layout.sum(float(np.count_nonzero(b))))
            heel_broken = int(layout.sum(float(np.count_nonzero(b & heel_bonds))))
            cu = crest_u(st, crest)
            r.update({
                "label": label, "lambda": 0.0 if lam is None else lam, "skipped": False,
                "broken": n_broken, "broken_fraction": n_broken / n_bonds,
                "heel_broken": heel_broken,
                "heel_broken_fraction": float(heel_broken / max(1, n_heel)),
                "broken_centroid_m": mid.mean(axis=0).tolist() if mid.size else None,
                "crest_u_m": cu.tolist(),
                "crest_disp_m": float(np.linalg.norm(cu)),
                # over the centre-line particles still attached to the foundation by intact
                # bonds: a detached block (cut off in a collapse) has no support and drifts
                # without bound in the mass-scaled relaxation (221 km at full, 0.8 g)
                "centre_line_mean_disp_m": float(np.mean(line_disp)),
                "centre_line_detached": int(np.count_nonzero(~attached)),
                # a collapse's mean is the sliding block's (hundreds of m at full, 0.8 g: no
                # equilibrium, shear springs never break); the median is the line's own
                "centre_line_median_disp_m": float(np.median(line_disp)),
            })
            ratio, at, _ = stretch(st)
            heel_ratio, heel_at, _ = stretch(st, heel_bonds)
            r.update({"max_stretch_ratio": ratio, "max_stretch_at_m": at[:2].tolist(),
                      "heel_max_stretch_ratio": heel_ratio, "heel_max_stretch_at_m": heel_at[:2].tolist(),
                      "statics_heel_sigma_v_kpa": section_heel_stress_kpa(
                          st, lat.sets["foundation"], 0.0 if lam is None else lam)})
            rows.append(r)
            order = np.argsort(rows_l[:, 0])
            profiles.append((label, rows_l[order, 0], rows_l[order, 1:4].copy()))
            if r["collapsed"]:
                ok_before_collapse = False  # no equilibrium: later stages cannot be defined
            if label == "lambda=0.5":
                snap_05 = write_state(ctx.out_dir / "dam_seismic_0.5g.vtu", st).name
    wall = time.perf_counter() - t0
    snap = write_state(ctx.out_dir / "dam_seismic_final.vtu", st).name
    done = [r for r in rows if not r["skipped"]]
    seis = [r for r in done if r["label"] != "gravity"]
    disp = [r["crest_disp_m"] for r in seis]
    metrics = {
        "gravity_broken_fraction": done[0]["broken_fraction"],
        "gravity_crest_settlement_m": -done[0]["crest_u_m"][1],
        "unconverged_stages_below_0.8": sum(1 for r in done if r["lambda"] < 0.8 and not r["converged"]),
        "displacement_decrease": float(max([0.0] + [a - b for a, b in zip(disp[:-1], disp[1:])])),
        "broken_before_last_lambda": max(r["broken"] for r in done if r["lambda"] < LAMBDAS[-1]),
    }
    for r in seis:
        k = f"{r['lambda']:g}"
        metrics[f"broken_fraction_{k}"] = r["broken_fraction"]
        metrics[f"broken_bonds_{k}"] = r["broken"]
        metrics[f"heel_broken_{k}"] = r["heel_broken"]
        metrics[f"heel_broken_fraction_{k}"] = r["heel_broken_fraction"]
        metrics[f"crest_displacement_m_{k}"] = r["crest_disp_m"]
        metrics[f"centre_line_mean_displacement_m_{k}"] = r["centre_line_mean_disp_m"]
        metrics[f"centre_line_detached_{k}"] = r["centre_line_detached"]
        metrics[f"centre_line_median_displacement_m_{k}"] = r["centre_line_median_disp_m"]
        if r["broken_centroid_m"] is not None:
            metrics[f"broken_centroid_x_m_{k}"] = r["broken_centroid_m"][0]
            metrics[f"broken_centroid_y_m_{k}"] = r["broken_centroid_m"][1]
        metrics[f"max_stretch_ratio_{k}"] = r["max_stretch_ratio"]
        metrics[f"max_stretch_x_m_{k}"] = r["max_stretch_at_m"][0]
        metrics[f"max_stretch_y_m_{k}"] = r["max_stretch_at_m"][1]
        metrics[f"heel_max_stretch_ratio_{k}"] = r["heel_max_stretch_ratio"]
        metrics[f"statics_heel_sigma_v_kpa_{k}"] = r["statics_heel_sigma_v_kpa"]
        metrics[f"converged_{k}"] = r["converged"]
        metrics[f"collapsed_{k}"] = r["collapsed"]
        metrics[f"diverged_{k}"] = r["diverged"] is not None
    notes = [f"DC rockfill I, nu* {DC_SETTINGS.nu_star}, nu cap {DC_SETTINGS.nu_cap}, h = {h:g} m, heel = within {max(3.0, HEEL_PARTICLES * h):g} m "
             f"of the toe; loading path gravity -> 0.2 -> 0.5 -> 0.8 g"]
    for r in rows:
        if r["skipped"]:
            notes.append(f"{r['label']}: not run (the previous stage had no equilibrium)")
            continue
        state = "equilibrium" if r["converged"] else ("COLLAPSE (no pseudo-static equilibrium)"
                                                      if r["collapsed"] else
                                                      f"not converged (ratio {r['ratio']:.1e})")
        if r["diverged"] is not None:
            state += (f" (the explicit state diverged during the collapse, {r['diverged']}: "
                      "reported from the last finite chunk)")
        notes.append(f"{r['label']}: {state}; broken {r['broken']} ({100 * r['broken_fraction']:.2f} %), "
                     f"{r['heel_broken']} near the heel; crest |u| {r['crest_disp_m']:.3g} m")
    r05 = next((r for r in seis if r["lambda"] == 0.5), None)
    if r05 is not None and r05["heel_broken"] == 0:
        notes.append(
            "the model does NOT fail from the heel at 0.5 g as the paper shows. Measured at 0.5 g: "
            f"the most stretched bond is at {r05['max_stretch_ratio']:.2f} of u_n* (x = "
            f"{r05['max_stretch_at_m'][0]:.1f} m, y = {r05['max_stretch_at_m'][1]:.1f} m: the row "
            "above the fixed foundation, where the base shear strains the diagonal bonds), the "
            f"heel's at {r05['heel_max_stretch_ratio']:.3f}; the section's statics (a rigid block on "
            f"its base) put the heel at {r05['statics_heel_sigma_v_kpa']:.0f} kPa of compression, "
            "so this profile (slopes 1V:1.5H, chosen: the paper gives no dimensions) has no heel "
            "tension to crack at 0.5 g; neither nu (cap 0.25: 0.18 of u_n*) nor the load path "
            "(0.5 g at once: 0.24) changes that (docs/measurements.md, dam-seismic against the "
            "paper). Breakage starts only when the section has no pseudo-static equilibrium")
    # files
    files = []    # files
    files = []
    with open(ctx.out_dir / "stages.csv", "w") as fh:
        fh.write("stage,lambda,converged,collapsed,steps,broken,broken_fraction,heel_broken,"
                 "crest_ux_m,crest_uy_m,crest_disp_m,centre_line_mean_disp_m\n")
        for r in done:
            fh.write(f"{r['label']},{r['lambda']:g},{int(r['converged'])},{int(r['collapsed'])},{r['steps']},"
                     f"{r['broken']},{r['broken_fraction']:.6g},{r['heel_broken']},{r['crest_u_m'][0]:.6g},"
                     f"{r['crest_u_m'][1]:.6g},{r['crest_disp_m']:.6g},{r['centre_line_mean_disp_m']:.6g}\n")
    files.append("stages.csv")
    with open(ctx.out_dir / "centre_line.csv", "w") as fh:
        fh.write("stage,y_m,ux_m,uy_m,disp_m\n")
        for label, y, u in profiles:
            for yy, uu in zip(y, u):
                fh.write(f"{label},{yy:.6g},{uu[0]:.6g},{uu[1]:.6g},{np.linalg.norm(uu):.6g}\n")
    files.append("centre_line.csv")
    series = [{"x": np.linalg.norm(u, axis=1), "y": y, "fmt": ".-", "label": label}
              for label, y, u in profiles if np.all(np.abs(u) < COLLAPSE_FRACTION * H * 10)]
    line_plot(ctx.out_dir / "centre_line.png", series, "total displacement (m)", "height y (m)",
              "dam-seismic: centre-line displacement per stage (paper Fig. 18)")
    files.append("centre_line.png")
    line_plot(ctx.out_dir / "crest_vs_lambda.png",
              [{"x": [r["lambda"] for r in done], "y": [r["crest_disp_m"] for r in done], "fmt": "o-",
                "label": "crest centre |u|"}],
              "lambda (horizontal acceleration / g)", "displacement (m)",
              "dam-seismic: crest displacement against lambda", logy=True)
    files.append("crest_vs_lambda.png")
    files += [snap] + ([snap_05] if r05 is not None else [])
    from dlsm.geometry.plot import plot_cracks

    last = done[-1]["label"] if done else "gravity"
    # the picture draws the whole lattice: one process only (a distributed run has the .pvtu)
    if layout is SERIAL and plot_cracks(lat, st.bond_state == BOND_BROKEN, st.u,
                                        str(ctx.out_dir / "cracks.png"),
                                        f"dam-seismic after {last}"):
        files.append("cracks.png")
    particles = global_sizes(st)[0]
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=wall, particles=particles, bonds=n_bonds,
                                     steps=total_steps)},
        tolerances=TOLERANCES, files=files, notes=notes,
        convergence=[{"method": "dlsm-explicit", "size_m": h, "particles": particles,
                      "bonds": n_bonds, "steps": total_steps, "wall_s": wall,
                      "error": float("nan")}],
    )
