"""Implicit (sparse K, GMRES + GAMG) against explicit (damped relaxation) static solves, in one
run, on the same states and to the same unbalanced-force tolerance (prints figures, asserts none).

Cases: the notch plate (verification/scenes/notch.py: lattice, material and conditions) at
two particle sizes, and the patch cube (20^3, rollers on x0/y0/z0, 1 MPa on x1). Per case:
particles, dofs, implicit assembly s (pattern, values, right-hand side), solve s (AMG set-up
and GMRES), Krylov iterations, implicit total s, explicit total s, their ratio, and the
difference of a metric between the solvers: sigma_xx of the notch-root row (Pa) for the
notch, the apparent modulus E_app (Pa, Eqs. 28-31) for the cube. Timings exclude numba
compilation (a warm-up solve on a small cube runs first).

Fracture line: the notched-tension scene (verification/scenes/notched_tension.py, DC rockfill
I, u_n* = 0.009 mm) at one level (``--notched test``; "quick" takes minutes, "none" skips it),
run with both solvers: wall s, solves (implicit) or steps (explicit), breakage events and
halvings (implicit), peak force, the displacement at which it comes and the broken bonds.

Run: .venv/bin/python -m benchmarks.bench_implicit [--no-explicit-above N] [--sizes 0.0025,0.00125]
     [--notched test|quick|none]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _notch_case(h: float):
    from dlsm.geometry.scenes import notch_plate
    from dlsm.lattice import build_lattice
    from dlsm.state import ElasticMaterial, EngineSettings, new_state
    from verification.scenes.notch import E_PA, NU, RHO, _conditions

    lat = build_lattice(notch_plate(), h)

    def make():
        st = new_state(lat, ElasticMaterial(E_PA, NU), RHO, EngineSettings())
        return st, _conditions(lat)

    def metric(st) -> float:  # sigma_xx of the monitoring line's row nearest the notch root
        idx = lat.sets["monitor"]
        rows = np.round(lat.x0[idx, 1] / (0.5 * h)).astype(np.int64)
        return float(np.mean(st.stress[idx[rows == rows.max()], 0]))

    return f"notch h = {h * 1e3:g} mm", make, metric, "sxx_root_pa", [], lat.n_particles


def _cube_case(n: int):
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.state import ElasticMaterial, EngineSettings, new_state

    lat = cubic_box_lattice((n, n, n), 0.02 / n)

    def make():
        st = new_state(lat, ElasticMaterial(30.0e9, 0.3), 2450.0, EngineSettings())
        cond = Conditions(lat)
        for a in range(3):
            cond.roller(measure.face_pair(a)[0], a)
        cond.pressure("x1", 1.0e6)
        return st, cond

    def metric(st) -> float:  # Eqs. 28-31
        eps = measure.face_strains(lat, st.u)
        return float(-measure.face_stress(lat, "x0", -st.force[lat.sets["x0"]].sum(axis=0))[0] / eps[0])

    return f"patch cube {n}^3", make, metric, "E_app_pa", ["x0"], lat.n_particles


def _run(case, tol: float, with_explicit: bool) -> dict:
    from dlsm.solvers import explicit as ex
    from dlsm.solvers import implicit as im

    name, make, metric, metric_name, sets, _ = case
    st, cond = make()
    stats = im.ImplicitStats()
    t0 = time.perf_counter()
    im.quasi_static(st, cond, [ex.Increment(label="load")], im.ImplicitSettings(tol=tol),
                    measure_sets=sets, progress=False, stats=stats)
    t_im = time.perf_counter() - t0
    row = {"case": name, "particles": st.n_particles, "dofs": stats.dofs,
           "assembly_s": stats.assembly_s, "solve_s": stats.solve_s,
           "iterations": stats.iterations, "implicit_s": t_im, "metric": metric_name,
           "implicit_metric": metric(st)}
    if with_explicit:
        st2, cond2 = make()
        t0 = time.perf_counter()
        hist = ex.quasi_static(st2, cond2, [ex.Increment(label="load")],
                               ex.QuasiStaticSettings(tol=tol, max_steps=400_000),
                               measure_sets=sets, progress=False)
        row.update(explicit_s=time.perf_counter() - t0, explicit_steps=sum(hist.steps),
                   explicit_metric=metric(st2))
    return row


def _notched(level: str) -> None:
    """The notched-tension scene with each solver, one run each (figures printed)."""
    import tempfile
    from contextlib import redirect_stderr
    from io import StringIO
    from pathlib import Path

    from verification.scene import RunContext
    from verification.scenes import notched_tension as nt

    print(f"notched tension ({level}): {'solver':<9}{'wall s':>8}{'solves/steps':>13}{'events':>7}"
          f"{'halv.':>6}{'peak N':>9}{'u_peak mm':>10}{'broken':>7}")
    for solver in ("explicit", "implicit"):
        with tempfile.TemporaryDirectory() as tmp, redirect_stderr(StringIO()):
            r = nt.run(RunContext(level=level, out_dir=Path(tmp), solver=solver))
        m, d = r.metrics, r.methods["dlsm"]
        ev = m.get("implicit_break_events", "-")
        hv = m.get("implicit_halvings", "-")
        print(f"{'':<26}{solver:<9}{d.wall_s:>8.1f}{d.steps:>13}{ev:>7}{hv:>6}"
              f"{m['peak_force_n']:>9.2f}{m['peak_displacement_m'] * 1e3:>10.4f}{m['broken_bonds']:>7}",
              flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="0.0025,0.00125", help="notch particle sizes (m), comma separated")
    p.add_argument("--cube", type=int, default=20, help="particles across the patch cube")
    p.add_argument("--tol", type=float, default=1e-5, help="unbalanced-force ratio, both solvers")
    p.add_argument("--no-explicit-above", type=int, default=10**9,
                   help="skip the explicit run on cases with more particles than this")
    p.add_argument("--notched", default="test", choices=("test", "quick", "none"),
                   help="level of the notched-tension fracture line (none: skip)")
    args = p.parse_args()
    _run(_cube_case(6), args.tol, True)  # numba compilation and PETSc start-up, not timed
    cases = [_notch_case(float(h)) for h in args.sizes.split(",")] + [_cube_case(args.cube)]
    head = (f"{'case':<20}{'particles':>10}{'dofs':>9}{'asm s':>8}{'solve s':>9}{'its':>5}"
            f"{'impl s':>8}{'expl s':>9}{'steps':>8}{'ratio':>7}  metric: rel. difference")
    print(head)
    for case in cases:
        import gc

        gc.collect()
        r = _run(case, args.tol, case[-1] <= args.no_explicit_above)
        ex_s = r.get("explicit_s")
        line = (f"{r['case']:<20}{r['particles']:>10}{r['dofs']:>9}{r['assembly_s']:>8.2f}"
                f"{r['solve_s']:>9.2f}{r['iterations']:>5}{r['implicit_s']:>8.2f}")
        if ex_s is None:
            line += f"{'-':>9}{'-':>8}{'-':>7}  {r['metric']} = {r['implicit_metric']:.5g} (implicit)"
        else:
            diff = abs(r["implicit_metric"] - r["explicit_metric"]) / abs(r["explicit_metric"])
            line += (f"{ex_s:>9.1f}{r['explicit_steps']:>8}{ex_s / r['implicit_s']:>7.1f}  "
                     f"{r['metric']}: {diff:.1e} ({r['implicit_metric']:.5g} vs {r['explicit_metric']:.5g})")
        print(line, flush=True)
    if args.notched != "none":
        _notched(args.notched)


if __name__ == "__main__":
    main()
