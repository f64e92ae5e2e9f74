"""The FEM reference as nu -> 0.49: P1 against P2 (and Taylor-Hood P2/P1 on the linear check).

Run: ``.venv/bin/python -m benchmarks.bench_fem --high-nu`` (or ``-m benchmarks.bench_fem_high_nu``);
``--only lame cube dam caps`` picks the tables, ``--dam-sizes-p1/-p2`` the dam meshes (m). Prints the tables
of docs/fem_reference.md:

- lame: thick cylinder under internal pressure, plane strain (reference_fem.lame), relative L2
  errors of displacement, stress and mean stress against the exact field, nu = 0.3 / 0.49 / 0.499,
  n_r = 2..16 cells across the wall; observed order between consecutive meshes.
- cube: drained triaxial cube (reference_fem.duncan_chang.triaxial_cube), rockfill I, 300 kPa,
  DCSettings(nu_cap=0.49), against the material point (dlsm.material.driver.predict_curves).
- dam: the staged 10-layer dam of the dam-settlement scene (same geometry, rockfill III, rho,
  layers, 100 kPa sigma3 floor, 4 mid-increment steps per layer, one-element-thick slice) with
  DCSettings(nu_cap=0.49), P1 and P2 at each mesh size; differences against the finest P2.
  The same with rockfill I, whose nu_t exceeds 0.49 at these stresses (rockfill III's stays
  below 0.38 in this dam: Eq. 10 mixes towards nu* = 0.42 only near failure).
- caps: P1 against P2 on one dam mesh at nu_cap 0.25 / 0.38 / 0.49, rockfill III and I.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dlsm.problem import paper_problem

# the dam-settlement scene's set-up (its problem dlsm/problem/paper/dam-settlement.toml, and the
# scene's FEM_N_SUB), run here at other nu caps and rockfills
DAM_ROCK = "III"
DAM_N_SUB = 4
DAM_LAYERS = len(paper_problem("dam-settlement").stages)  # 4 line points per layer below
NU_CAP = 0.49


def _order(h: list[float], e: list[float]) -> list[float]:
    """Observed order between consecutive rows: log(e_i/e_{i+1}) / log(h_i/h_{i+1})."""
    return [float(np.log(e[i] / e[i + 1]) / np.log(h[i] / h[i + 1])) if e[i] > 0 and e[i + 1] > 0 else float("nan")
            for i in range(len(e) - 1)]


def lame_rows(nus=(0.3, 0.49, 0.499), ns=(2, 4, 8, 16), methods=("P1", "P2", "TH")) -> list[dict]:
    """One row per (nu, method, n_r): dofs, errors, wall time."""
    from reference_fem.lame import LameCylinder, solve_lame, solve_lame_mixed

    rows = []
    for nu in nus:
        case = LameCylinder(nu=nu)
        for meth in methods:
            for n in ns:
                r = solve_lame_mixed(case, n) if meth == "TH" else solve_lame(case, n, int(meth[1]))
                rows.append({"nu": nu, "method": meth, "n_r": n, "h_m": r.h_m, "dofs": r.dofs, "err_u": r.err_u,
                             "err_sigma": r.err_sigma, "err_mean": r.err_mean, "wall_s": r.wall_s})
    return rows


def print_lame(rows: list[dict], out=print) -> None:
    out("## Lame cylinder (a = 1 m, b = 2 m, E = 100 MPa, p = 1 MPa, plane strain), relative L2 errors")
    out(f"{'nu':>6} {'elem':>4} {'n_r':>4} {'dofs':>7} {'err_u':>10} {'ord':>5} {'err_sigma':>10} {'ord':>5} "
        f"{'err_mean':>10} {'ord':>5} {'wall_s':>7}")
    keys = sorted({(r["nu"], r["method"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for nu, meth in keys:
        rr = [r for r in rows if r["nu"] == nu and r["method"] == meth]
        h = [r["h_m"] for r in rr]
        ou, os_, om = (_order(h, [r[k] for r in rr]) for k in ("err_u", "err_sigma", "err_mean"))
        for i, r in enumerate(rr):
            f = (lambda o: f"{o[i - 1]:5.2f}" if i > 0 else f"{'':>5}")
            out(f"{nu:6.3f} {meth:>4} {r['n_r']:4d} {r['dofs']:7d} {r['err_u']:10.3e} {f(ou)} {r['err_sigma']:10.3e} "
                f"{f(os_)} {r['err_mean']:10.3e} {f(om)} {r['wall_s']:7.2f}")


def cube_rows(sigma3_kpa: float = 300.0, n_increments=(40, 80), degrees=(1, 2)) -> list[dict]:
    """Triaxial cube (the triaxial scene's gmsh cube, side 20 mm, mesh side/2) against the
    material point, rockfill I, nu_cap 0.49."""
    from dlsm.geometry.scenes import triaxial_cube as cube_scene
    from dlsm.material.driver import predict_curves
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from reference_fem.duncan_chang import triaxial_cube

    params, st = TABLE1["I"], DCSettings(nu_cap=NU_CAP)
    scene = cube_scene(0.02, mesh_size_m=0.01)
    rows = []
    for deg in degrees:
        for n in n_increments:
            r = triaxial_cube(params, sigma3_kpa, 0.15, n, st, scene=scene, n_consolidation=3, degree=deg)
            mp = predict_curves(params, sigma3_kpa, settings=st, eps_axial=r.eps_axial)
            rows.append({"degree": deg, "n_increments": n, "dofs": r.dofs,
                         "err_q": float(np.abs(r.q_kpa - mp.q_kpa).max() / np.abs(mp.q_kpa).max()),
                         "err_ev": float(np.abs(r.eps_vol - mp.eps_vol).max() / np.abs(mp.eps_vol).max()),
                         "q_end_kpa": float(r.q_kpa[-1]), "spread_kpa": r.cell_q_spread_kpa,
                         "nu_capped": bool(r.flags & 4), "wall_s": r.wall_s})
    return rows


def print_cube(rows: list[dict], out=print) -> None:
    out("## Triaxial cube, rockfill I, sigma3 = 300 kPa, nu_cap 0.49, against the material point")
    out(f"{'elem':>4} {'incs':>5} {'dofs':>6} {'max_err_q':>10} {'max_err_ev':>10} {'q_end_kPa':>10} "
        f"{'q_spread_kPa':>12} {'nu_capped':>9} {'wall_s':>7}")
    for r in rows:
        out(f"{'P' + str(r['degree']):>4} {r['n_increments']:5d} {r['dofs']:6d} {r['err_q']:10.3e} {r['err_ev']:10.3e} "
            f"{r['q_end_kpa']:10.2f} {r['spread_kpa']:12.2e} {str(r['nu_capped']):>9} {r['wall_s']:7.1f}")


def dam_run(mesh_m: float, degree: int, nu_cap: float = NU_CAP, rock: str = DAM_ROCK) -> dict:
    """One staged DC dam run as the dam-settlement scene's fem_run, at ``nu_cap``, Table 1
    material ``rock``: line samples after the last stage (m), the wall time, and the largest
    tangent nu at the final stresses (over all quadrature points) and the fraction of points
    within 1e-4 of the cap (Eq. 10 mixes a cap-bound nu_t with nu* by a weight that is tiny but not
    zero far from failure)."""
    from dataclasses import replace

    from dlsm.geometry.scenes import dam_settlement
    from dlsm.material.duncan_chang import TABLE1
    from dlsm.material.models import DCMaterial
    from reference_fem.elastic import Fixed
    from reference_fem.problem import fixed_conditions
    from reference_fem.staged import solve_staged

    dam = paper_problem("dam-settlement")
    rockfill = dam.materials[0]
    scene = dam_settlement(mesh_size_m=mesh_m, thickness_m=mesh_m)
    mat = DCMaterial(TABLE1[rock], replace(rockfill.material.settings, nu_cap=nu_cap))
    fixed = fixed_conditions(dam) + [Fixed("back", (2,)), Fixed("front", (2,))]
    layers = [list(s.groups) for s in dam.stages]
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve_staged(scene, layers, mat, rockfill.density_kg_m3, fixed, degree=degree,
                       n_sub=DAM_N_SUB, initial_pressure_kpa=0.0, n_line=4 * len(layers) + 1,
                       g_m_s2=dam.gravity)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    from dlsm.material.duncan_chang import principal_material_kpa, tangent_moduli

    s1, s3 = principal_material_kpa(res.extra["point_stress_pa"])
    nu_t = tangent_moduli(s1, s3, mat.params, mat.settings).nu_t
    w1 = -res.lines["vertical_1"]["u_m"][-1][:, 1]
    w2 = -res.lines["vertical_2"]["u_m"][-1][:, 1]
    ux = res.lines["horizontal_1"]["u_m"][-1][:, 0]
    return {"mesh_m": mesh_m, "degree": degree, "nu_cap": nu_cap, "rock": rock, "nu_max": float(nu_t.max()),
            "nu_at_cap": float(np.mean(nu_t >= nu_cap - 1e-4)), "dofs": res.dofs, "wall_s": wall, "cpu_s": cpu,
            "w": np.concatenate([w1, w2]),
            "ux": ux, "peak_m": float(np.nanmax(w1)), "ux_max_m": float(np.nanmax(np.abs(ux))), "flags": res.flags}


def dam_rows(sizes_p1=(4.5, 3.0, 2.0, 1.5, 1.0), sizes_p2=(4.5, 3.0, 2.0), log=None,
             rock: str = DAM_ROCK) -> list[dict]:
    """P1 at sizes_p1, P2 at sizes_p2 (m)."""
    rows = []
    for deg, sizes in ((1, sizes_p1), (2, sizes_p2)):
        for h in sizes:
            r = dam_run(h, deg, rock=rock)
            rows.append(r)
            if log:
                log(f"# dam {rock} P{deg} {h:g} m: {r['dofs']} dofs, peak {r['peak_m']:.6f} m, {r['wall_s']:.1f} s "
                    f"({r['cpu_s']:.1f} s CPU), largest nu_t {r['nu_max']:.3f}, at the cap at "
                    f"{100 * r['nu_at_cap']:.1f} % of the points")
    return rows


def _iface(n_line: int = 4 * DAM_LAYERS + 1) -> np.ndarray:
    """Indices of the line points on layer interfaces (and base and crest) of one vertical line:
    nodes placed with the layer below, where "displacement since placement" is one value. In
    between, the layer above was placed later: since-placement displacement jumps at the
    interface, and a continuous FEM field smears that jump over the first element above it."""
    per = (n_line - 1) // DAM_LAYERS
    return np.arange(0, n_line, per)


def print_dam(rows: list[dict], out=print) -> None:
    """Differences against the finest P2 run: peak settlement on vertical_1 (d_peak, relative;
    ord_ref: observed order of |d_peak| between consecutive meshes; ord_diff: from the
    differences between consecutive meshes of one element, independent of the reference),
    RMS of the settlement on the layer interfaces of vertical_1 and vertical_2 (rms_w_if) and
    at all 41 points of each line (rms_w, includes the smeared placement jump) over the
    reference's peak, RMS of u_x on horizontal_1 (on an interface) over the reference's max."""
    p2 = [r for r in rows if r["degree"] == 2]
    ref = min(p2 or rows, key=lambda r: r["mesh_m"])
    n_line = len(ref["w"]) // 2
    iface = np.concatenate([_iface(n_line), n_line + _iface(n_line)])
    out(f"## Staged DC dam (rockfill {ref['rock']}, nu_cap {ref['nu_cap']:g}), against P2 at {ref['mesh_m']:g} m")
    out(f"{'elem':>4} {'mesh_m':>6} {'dofs':>7} {'peak_m':>9} {'d_peak':>9} {'ord_ref':>7} {'ord_diff':>8} "
        f"{'rms_w_if':>9} {'rms_w':>9} {'ux_max_m':>9} {'rms_ux':>9} {'wall_s':>7} {'cpu_s':>7}")
    for deg in sorted({r["degree"] for r in rows}):
        rr = sorted([r for r in rows if r["degree"] == deg], key=lambda r: -r["mesh_m"])
        pk = [r["peak_m"] for r in rr]
        hs = [r["mesh_m"] for r in rr]
        steps = [abs(pk[i + 1] - pk[i]) for i in range(len(pk) - 1)]
        # d_i = |f_{i+1} - f_i| ~ C h_i^p: the order from consecutive d's
        ord_diff = _order(hs[:-1], steps) if len(steps) >= 2 else []
        ord_ref = _order(hs, [abs(p - ref["peak_m"]) for p in pk])
        for i, r in enumerate(rr):
            dpk = (r["peak_m"] - ref["peak_m"]) / ref["peak_m"]
            dw = r["w"] - ref["w"]
            rms_if = float(np.sqrt(np.nanmean(dw[iface] ** 2)) / ref["peak_m"])
            rms_w = float(np.sqrt(np.nanmean(dw ** 2)) / ref["peak_m"])
            rms_x = float(np.sqrt(np.nanmean((r["ux"] - ref["ux"]) ** 2)) / ref["ux_max_m"])
            o1 = f"{ord_ref[i - 1]:7.2f}" if i >= 1 and r is not ref and np.isfinite(ord_ref[i - 1]) else f"{'':>7}"
            o2 = f"{ord_diff[i - 2]:8.2f}" if 2 <= i < len(ord_diff) + 2 else f"{'':>8}"
            out(f"{'P' + str(deg):>4} {r['mesh_m']:6.2f} {r['dofs']:7d} {r['peak_m']:9.6f} {dpk:9.2e} {o1} {o2} "
                f"{rms_if:9.2e} {rms_w:9.2e} {r['ux_max_m']:9.6f} {rms_x:9.2e} {r['wall_s']:7.1f} {r['cpu_s']:7.1f}")


def print_dam_caps(mesh_m: float, caps=(0.25, 0.38, 0.49), rocks=("III", "I"), out=print) -> None:
    """P1 against P2 on one mesh for several nu caps and materials: how much of P1's error is
    locking (it grows with nu), and where nu reaches the cap (nu_max: the largest tangent nu
    at the end, P2 points; at_cap: the fraction of points there)."""
    out(f"## Staged DC dam, P1 against P2 on the {mesh_m:g} m mesh, by material and nu_cap")
    out(f"{'rock':>4} {'nu_cap':>6} {'nu_max':>6} {'at_cap':>6} {'peak_P1_m':>10} {'peak_P2_m':>10} {'P1/P2-1':>9} "
        f"{'ux_P1_m':>9} {'ux_P2_m':>9} {'P1/P2-1':>9}")
    for rock in rocks:
        for cap in caps:
            a, b = dam_run(mesh_m, 1, cap, rock), dam_run(mesh_m, 2, cap, rock)
            out(f"{rock:>4} {cap:6.2f} {b['nu_max']:6.3f} {b['nu_at_cap']:6.3f} {a['peak_m']:10.6f} "
                f"{b['peak_m']:10.6f} "
                f"{a['peak_m'] / b['peak_m'] - 1:9.2e} {a['ux_max_m']:9.6f} {b['ux_max_m']:9.6f} "
                f"{a['ux_max_m'] / b['ux_max_m'] - 1:9.2e}")


def main(argv=None) -> int:
    from reference_fem.compat import version_string

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=("lame", "cube", "dam", "caps"),
                    default=("lame", "cube", "dam", "caps"))
    ap.add_argument("--caps-mesh", type=float, default=3.0, help="mesh (m) of the nu_cap table")
    ap.add_argument("--dam-rocks", nargs="+", default=["III", "I"],
                    help="Table 1 materials of the dam convergence tables (III: the scene's)")
    ap.add_argument("--dam-sizes-p1", type=float, nargs="*", default=[4.5, 3.0, 2.0, 1.5, 1.0])
    ap.add_argument("--dam-sizes-p2", type=float, nargs="*", default=[4.5, 3.0, 2.0])
    ap.add_argument("--lame-n", type=int, nargs="+", default=[2, 4, 8, 16])
    args = ap.parse_args(argv)
    print(f"# dolfinx {version_string()}, serial")
    if "lame" in args.only:
        print_lame(lame_rows(ns=tuple(args.lame_n)))
    if "cube" in args.only:
        print_cube(cube_rows())
    if "dam" in args.only:
        for rock in args.dam_rocks:
            print_dam(dam_rows(tuple(args.dam_sizes_p1), tuple(args.dam_sizes_p2), log=print, rock=rock))
    if "caps" in args.only:
        print_dam_caps(args.caps_mesh)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
