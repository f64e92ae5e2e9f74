"""notched-tension: fracture from a notch (paper Sec. 4.1, Figs. 9-10), rockfill I, u_n* = 0.009 mm.

Set-up (dlsm.geometry.scenes.notched_tension; the paper gives no dimensions): a bar 100 (x) x 50
(y) x 10 (z) mm with an edge notch 10 mm deep at mid-length cut into y = 0. The lattice is the
node lattice (dlsm.lattice.build_lattice boundary "cells": particles on the grid's nodes, each
grid cube's springs), whose free faces carry no boundary layer. The notch is made 2 h wide (h
the particle size; 2 mm at full, the builder's default): with L / h even it removes two whole
cube columns centred on x = L/2, so the node column x = L/2 starts at the notch tip (a
narrower notch would cut cubes whose kept fraction keeps all their bonds). Grips (smooth): "left" (x = 0) held in x, with two point restraints that
remove the rigid motions (its (y min, z min) particle in y and z, its (y max, z min) particle in
z); "right" (x = L) pulled in +x by quasi-static displacement increments, free laterally. Clamped
grips (u = 0 on both ends) make the grip corners, not the notch, the stress concentration once
nu nears 0.5 (measured at test level, nu 0.49: the first bond broke 14.5 h from the notch tip,
the crack lay 2.4 h off the notch plane on average, and 17 % of the peak force remained). ``--solver explicit`` (the
paper's reference) relaxes each increment dynamically (damped, mass-scaled), and a bond breaks
whenever its u_n reaches u_n* (Eq. 11) during that relaxation; ``--solver implicit`` takes the
same increments with the implicit solver and event-driven breakage (after each equilibrium the
most overloaded bond breaks and the state is re-solved at the same load, until no bond is over
u_n*; a cascade that does not settle halves the increment, dlsm.solvers.implicit.quasi_static).
The two agree up to the first break and on the peak (the same equilibria); after it their
crack paths may differ where the explicit relaxation's transient overshoot breaks bonds that
the static path spares.

The problem (material, density, u_n*, grips) is read from its one definition,
dlsm/problem/paper/notched-tension.toml. Material (choice): Duncan-Chang rockfill I (Table 1), as in the paper, with the default sigma3
floor (0.1 p_a): in tension sigma3 < 0 is floored for E_i and q_f, and q = sigma1 - sigma3 is the
tensile stress, so under uniaxial tension DC follows the hyperbola q = eps / (1/E_i + R_f eps /
q_f) at sigma3 = floor. Eq. 10 as the paper uses it (nu* = 0.42, nu capped at 0.49): the
lattice's volumetric model (dlsm.springs) keeps every spring non-negative, so breakage cannot
make it unstable (the paper's k_s < 0 above nu = 0.25 diverged at the first broken bond).
Density 2000 kg/m3 (not given; irrelevant for statics).

Tensile strength implied by u_n* (written down): in uniaxial tension sigma_x the most stretched
bond is the face bond along x, u_n = eps_x h (diagonal bonds: (1 - nu) eps_x h / sqrt 2), and the
lattice reproduces uniform strain exactly, so a bond breaks at eps* = u_n* / h and
sigma_t = q_DC(eps*) = eps* / (1/E_i + R_f eps* / q_f) (linear elastic: E u_n* / h; the bond
force / cell area k_n u_n* / h^2 = E u_n* / (5 (1 - 2 nu) h) ignores the shear springs and
diagonals and is not used). With E_i = 236.6 MPa, q_f = 748 kPa at the floor: h = 2 mm gives
0.46 MPa, matching the paper's "about 0.48 MPa"; the strength is mesh dependent (~1/h at small
eps*), as any fixed u_n* makes it. Estimate of the peak: F_net = sigma_t (W - d) t.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from dlsm.conditions import Conditions
from dlsm.geometry.scenes import notched_tension
from dlsm.layout import SERIAL, global_sizes
from dlsm.material.duncan_chang import PA_KPA, DCSettings
from dlsm.errors import InputError
from dlsm.solvers import explicit as ex
from dlsm.solvers import implicit as im
from dlsm.solvers.distributed import bond_rows, scene_part, unique_values, write_state
from dlsm.solvers.solve import solve
from dlsm.state import EngineSettings, new_state
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import restrain
from verification.plots import line_plot
from verification.scene import MethodStats, RunContext, SceneResult, Tolerance
from dlsm.solvers.run import Increment
from dlsm.bonds import BOND_BROKEN

NAME = "notched-tension"
DESCRIPTION = "notched specimen in tension, DC rockfill I, u_n* = 0.009 mm: force-displacement, peak, crack path"
# material, density, u_n* and the grips: the problem's one definition
# (dlsm/problem/paper/notched-tension.toml)
PROBLEM = paper_problem("notched-tension")
_ROCK = PROBLEM.materials[0]
UN_STAR_M = _ROCK.un_star_m
RHO = _ROCK.density_kg_m3
DC_SETTINGS = _ROCK.material.settings  # Eq. 10 as the paper uses it (nu* 0.42, cap 0.49)
PULLED = next(r for r in PROBLEM.restraints if r.displacement_m)  # the pulled grip
PARTICLE = {"test": 0.005, "quick": 0.0025, "full": 0.001}
# increments up to U_MAX_FACTOR * eps* * L (the peak comes at about a third of it); the run stops
# once the specimen has parted
N_INC = {"test": 24, "quick": 30, "full": 60}
U_MAX_FACTOR = 0.8
# the damped relaxation slows as K/G grows (nu 0.49: K/G = 50): a cap of 8000 steps left the
# unbalanced-force ratio at 2-4e-3 and the reported grip forces off equilibrium (test level)
QS = ex.QuasiStaticSettings(tol=1e-4, max_steps=30000, ramp_steps=50)
# implicit: the explicit run's equilibrium criterion; one bond per breakage event (the reference)
# (quick level, measured: caps 100 events x 3 halvings and 50 x 2 give the same crack and peak;
# the unstable crack settles at no sub-increment, so the lower caps waste 300 fewer solves)
IMPLICIT = im.ImplicitSettings(tol=1e-4, max_events=50, max_halvings=2)
PARTED = 0.02  # force below 2 % of the peak after the peak: the specimen has parted
# the node lattice (particles on the grid's nodes, each cube's springs): its faces carry no
# boundary layer, and the 2 h notch removes two whole cube columns
BOUNDARY = "cells"


def kt_notch(depth_m: float, h: float) -> float:
    """Inglis-type concentration 1 + 2 sqrt(d / rho) of the rasterised notch, tip radius rho = h
    (half the 2h notch width): the most the notch can lower the peak below the net section."""
    return 1.0 + 2.0 * np.sqrt(depth_m / h)


def _tolerances(level: str) -> dict[str, Tolerance]:
    h = PARTICLE[level]
    kt = kt_notch(0.01, h)
    return {
        "crack_rms_offset_h": Tolerance(2.0, "a straight crack from the notch: bond midpoints of a "
                                        "crack in the 2h notch band lie within 1.5 h of the notch "
                                        "plane; 2 h allows a one-cell step (bonds broken within "
                                        "2 h of a grip are counted apart: grip_broken_fraction)"),
        "ligament_uncrossed_fraction": Tolerance(0.1, "the crack must cross the whole ligament (a "
                                                 "parted specimen); 10 % = the last cell rows "
                                                 "at the free edge, which may part by shear/diagonals"),
        "residual_force_fraction": Tolerance(PARTED, "a through crack leaves the halves unconnected: "
                                             "the force falls to the relaxation noise"),
        "first_break_distance_h": Tolerance(1.5, "the first bond to break is at the notch tip (the "
                                            "stress concentration): within a cell diagonal of it"),
        "peak_over_net_excess": Tolerance(
            round(1.0 / (1.0 - DC_SETTINGS.nu_cap ** 2) - 1.0, 3),
            "the net section at sigma_t bounds the peak; lateral constraint can raise it by at most "
            f"1/(1-nu^2) - 1 at the largest nu the model gives ({DC_SETTINGS.nu_cap})"),
        "peak_below_net_shortfall": Tolerance(round(1.0 - 1.0 / kt, 3),
                                              f"the notch concentration (Kt = 1 + 2 sqrt(d/rho) = "
                                              f"{kt:.2f} for rho = h) lowers the peak below the net "
                                              "section by at most 1 - 1/Kt"),
    }


TOLERANCES = _tolerances("quick")


def dc_tensile_strength_pa(h: float, un_star_m: float = UN_STAR_M,
                           settings: DCSettings = DC_SETTINGS) -> tuple[float, float]:
    """(sigma_t (Pa), eps*): the DC hyperbola at the sigma3 floor at the bond strain u_n*/h."""
    p = _ROCK.material.params
    s3 = settings.sigma3_floor_kpa
    ei = p.K * PA_KPA * (s3 / PA_KPA) ** p.n  # Eq. 3, kPa
    sphi, cphi = np.sin(np.radians(p.phi_deg)), np.cos(np.radians(p.phi_deg))
    qf = (2 * p.c_kpa * cphi + 2 * s3 * sphi) / (1 - sphi)
    eps = un_star_m / h
    return float(eps / (1.0 / ei + p.Rf * eps / qf) * 1e3), float(eps)


def _broken_midpoints(st) -> np.ndarray:
    """(n, 3) the broken bonds' midpoints (m) over the ranks, in the lattice's bond order."""
    mine = st.bond_state == BOND_BROKEN
    if st.layout.owned is not None:  # each bond by its first particle's owner
        mine &= st.layout.owned[st.bond_i]
    b = np.nonzero(mine)[0]
    x0 = st.lattice.x0
    return bond_rows(st, b, 0.5 * (x0[st.bond_i[b]] + x0[st.bond_j[b]]))


def _crack_png(path, mid, meta, h, first) -> None:
    import matplotlib.pyplot as plt

    L, W, d, b = (meta[k] for k in ("length_m", "width_m", "notch_depth_m", "notch_width_m"))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(np.array([0, L / 2 - b / 2, L / 2 - b / 2, L / 2 + b / 2, L / 2 + b / 2, L, L, 0, 0]) * 1e3,
            np.array([0, 0, d, d, 0, 0, W, W, 0]) * 1e3, "k-", lw=1)
    if mid.size:
        ax.plot(mid[:, 0] * 1e3, mid[:, 1] * 1e3, "r.", ms=3, label="broken bonds (midpoints)")
    if first.size:
        ax.plot(first[:, 0] * 1e3, first[:, 1] * 1e3, "bx", ms=6, label="first to break")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"notched tension: crack (all z projected), h = {h * 1e3:g} mm")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(ctx: RunContext) -> SceneResult:
    h = PARTICLE[ctx.level]
    solver = ctx.solver
    if solver not in ("explicit", "implicit"):
        raise InputError(f"notched-tension: --solver must be explicit or implicit, got {solver!r}")
    t0 = time.perf_counter()
    scene = notched_tension(notch_width_m=2 * h, mesh_size_m=max(h, 0.002))
    meta = scene.meta
    L, W, T, d = meta["length_m"], meta["width_m"], meta["thickness_m"], meta["notch_depth_m"]
    lat, layout = scene_part(scene, h, BOUNDARY)  # under mpirun this rank's part alone
    st = new_state(lat, PROBLEM.material(), RHO, EngineSettings(fracture=True, un_star_m=UN_STAR_M))
    st.layout = layout
    cond = Conditions(lat)
    # the grips: "left" held in x, its corner particles against the rigid motions, and the
    # control "right:x" that pulls "right" (its displacement set per increment below)
    restrain(cond, PROBLEM, layout)
    pull = f"{PULLED.group}:x"
    sigma_t, eps_star = dc_tensile_strength_pa(h)
    f_net = sigma_t * (W - d) * T
    n_inc = N_INC[ctx.level]
    du = U_MAX_FACTOR * eps_star * L / n_inc
    u_hist, f_hist, nb_hist, steps, conv = [0.0], [0.0], [0], 0, []
    first = np.zeros((0, 3))
    stats = im.ImplicitStats()
    system = im.linear_system_for(st, sticky=True) if solver == "implicit" else None
    for k in range(1, n_inc + 1):
        u = k * du
        incr = [Increment(displacements_m={pull: u}, label=f"u={u:.3e}")]
        tag = f"pull_{k}" + ("_implicit" if solver == "implicit" else "")
        hist = solve(st, cond, incr, solver, explicit_settings=QS, implicit_settings=IMPLICIT,
                     measure_sets=[PULLED.group], progress=False, stats=stats, system=system,
                     **ctx.checkpoint(tag))
        steps += hist.steps[0]
        conv.append(bool(hist.converged[0]))
        u_hist.append(u)
        f_hist.append(float(hist.reaction[PULLED.group][0][0]))
        nb_hist.append(layout.broken_bonds(st))
        if nb_hist[-1] > 0 and first.size == 0:
            first = _broken_midpoints(st)
        if layout.root:
            print(f"notched-tension: u = {u * 1e3:.4f} mm, F = {f_hist[-1]:.2f} N, broken "
                  f"{nb_hist[-1]}", file=sys.stderr)
        fpk = max(f_hist)
        if fpk > 0 and f_hist[-1] < PARTED * fpk and nb_hist[-1] > 0:
            break
    if system is not None:
        system.close()
    wall = time.perf_counter() - t0
    u_arr, f_arr = np.array(u_hist), np.array(f_hist)
    ipk = int(np.argmax(f_arr))
    f_peak = float(f_arr[ipk])
    mid = _broken_midpoints(st)
    xn = meta["notch_x_m"]
    # bonds within 2 h of a gripped face: the rigid grips hold the halves' rotation, and the
    # corner where the ligament's load path meets a grip concentrates stress; what breaks there
    # is the boundary condition's, reported as grip_broken_fraction, not part of the crack
    at_grip = (mid[:, 0] < 2 * h) | (mid[:, 0] > L - 2 * h)
    grip_frac = float(np.mean(at_grip)) if at_grip.size else 0.0
    crack = mid[~at_grip]
    if crack.size:
        rms = float(np.sqrt(np.mean((crack[:, 0] - xn) ** 2)))
        # the ligament's particle rows (from the notch tip to y = W) crossed by a broken bond
        # within 2 h of the notch plane: a bond's midpoint counts for the row whose band
        # [y_r - h/2, y_r + h/2) holds it (a node lattice's rows lie on the tip face and on y = W)
        near = crack[np.abs(crack[:, 0] - xn) <= 2 * h]
        rows = unique_values(st, np.round(lat.x0[:, 1] / (0.5 * h)).astype(np.int64)) * (0.5 * h)
        rows = rows[rows >= d - 1e-9 * h]
        crossed = np.array([np.any((near[:, 1] >= y - 0.5 * h - 1e-12 * h)
                                   & (near[:, 1] < y + 0.5 * h - 1e-12 * h)) for y in rows])
        crossed_frac = float(np.mean(crossed))
        tip = np.array([xn, d])
        # distance of the first broken bonds from the notch tip edge (the line x = xn, y = d)
        dist_tip = float(np.min(np.maximum(np.abs(first[:, 0] - xn) - meta["notch_width_m"] / 2, 0.0)
                                + np.abs(first[:, 1] - tip[1]))) / h
    else:
        rms, crossed_frac, dist_tip = float("nan"), 0.0, float("nan")
    ratio = f_peak / f_net
    particles, bonds = global_sizes(st)
    metrics = {
        "peak_force_n": f_peak, "peak_displacement_m": float(u_arr[ipk]),
        "net_section_force_n": f_net, "tensile_strength_pa": sigma_t, "bond_strain_at_break": eps_star,
        "peak_over_net": ratio,
        "peak_over_net_excess": max(0.0, ratio - 1.0), "peak_below_net_shortfall": max(0.0, 1.0 - ratio),
        "broken_bonds": int(nb_hist[-1]), "broken_fraction": nb_hist[-1] / bonds,
        "crack_rms_offset_m": rms, "crack_rms_offset_h": rms / h, "crack_rms_offset_over_width": rms / W,
        "grip_broken_fraction": grip_frac,
        "ligament_crossed_fraction": crossed_frac, "ligament_uncrossed_fraction": 1.0 - crossed_frac,
        "residual_force_fraction": float(abs(f_arr[-1]) / f_peak) if f_peak > 0 else float("nan"),
        "first_break_distance_h": dist_tip,
        "increments_converged": int(sum(conv)), "increments": len(conv),
        "notch_kt": kt_notch(d, h),
    }
    if solver == "implicit":
        metrics.update({"implicit_solves": stats.solves, "implicit_break_events": stats.break_events,
                        "implicit_break_solves": stats.break_solves,
                        "implicit_halvings": stats.halvings, "implicit_krylov_iterations": stats.iterations,
                        "implicit_preconditioners": stats.preconditioners})
    files = []
    with open(ctx.out_dir / "force_displacement.csv", "w") as fh:
        fh.write("u_m,force_n,broken_bonds\n")
        for a, b, c in zip(u_arr, f_arr, nb_hist):
            fh.write(f"{a:.6g},{b:.6g},{c:d}\n")
    files.append("force_displacement.csv")
    line_plot(ctx.out_dir / "force_displacement.png",
              [{"x": u_arr * 1e3, "y": f_arr, "fmt": "o-", "label": f"DC-DLSM h = {h * 1e3:g} mm"},
               {"x": [0, u_arr[-1] * 1e3], "y": [f_net, f_net], "fmt": "--", "color": "k",
                "label": f"net section x sigma_t = {sigma_t / 1e6:.2f} MPa"}],
              "displacement of the right grip (mm)", "force (N)",
              "notched tension: force-displacement (paper Fig. 10)")
    files.append("force_displacement.png")
    _crack_png(ctx.out_dir / "crack.png", mid, meta, h, first)
    files.append("crack.png")
    from dlsm.geometry.plot import plot_cracks

    # the 3-D picture draws the whole lattice: one process only (a distributed run has the
    # crack's midpoints in crack.png and broken_bonds.csv, and the .pvtu)
    if layout is SERIAL and plot_cracks(lat, st.bond_state == BOND_BROKEN, st.u,
                                        str(ctx.out_dir / "crack_3d.png"),
                                        "notched tension (DC-DLSM)", view="isometric"):
        files.append("crack_3d.png")
    with open(ctx.out_dir / "broken_bonds.csv", "w") as fh:
        fh.write("x_m,y_m,z_m\n")
        for p in mid:
            fh.write(f"{p[0]:.6g},{p[1]:.6g},{p[2]:.6g}\n")
    files.append("broken_bonds.csv")
    files.append(write_state(ctx.out_dir / "notched_tension_dlsm.vtu", st).name)
    notes = [
        "explicit quasi-static displacement control, breakage during the damped relaxation"
        if solver == "explicit" else
        f"implicit quasi-static displacement control, event-driven breakage: {stats.break_events} "
        f"events, {stats.solves} solves, {stats.halvings} halvings",
        f"DC rockfill I, Eq. 10 nu* {DC_SETTINGS.nu_star}, nu cap {DC_SETTINGS.nu_cap} (volumetric model)",
        f"sigma_t = q_DC(u_n*/h) = {sigma_t / 1e6:.3f} MPa at h = {h * 1e3:g} mm (paper: ~0.48 MPa)",
        f"peak {f_peak:.1f} N = {ratio:.2f} x net-section estimate {f_net:.1f} N",
    ]
    if not all(conv):
        notes.append(f"{len(conv) - sum(conv)} increment(s) hit the step cap (see stderr)")
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=wall, particles=particles, bonds=bonds, steps=steps,
                                     dofs=stats.dofs if solver == "implicit" else None)},
        tolerances=_tolerances(ctx.level), files=files, notes=notes,
        convergence=[{"method": f"dlsm-{solver}", "size_m": h, "particles": particles,
                      "bonds": bonds, "steps": steps, "wall_s": wall,
                      "error": rms / W if np.isfinite(rms) else float("nan")}],
    )
