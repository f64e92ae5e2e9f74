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

Strong scaling (``--scaling-mm 1.0``, replaces the cases above): the implicit notch solve at
that particle size by 1 rank x 1 thread, 1 rank x 2 threads and 2 ranks x 1 thread (mpirun,
the distributed system: dlsm.solvers.implicit.distributed_system), one after the other.

Dam line (``--dam 2.25,1.5 [--dam-fem 2.0]``, replaces the cases above): the staged dam with
both solvers at each particle size (m) and the peak settlement's error against the staged DC FEM.

Notch line (``--notch-mm 1.0[,0.5]``, replaces the cases above): the notch plate solved by the
implicit solver alone at the given particle sizes (mm), each path of ``--paths`` (auto,
assembled, matrix-free, matrix-free-gamg: GAMG on the whole spring matrix instead of the
multigrid; see dlsm.solvers.implicit.LinearSystem) in a process of its own so that
its peak memory (ru_maxrss, lattice and state included) is its own; then the FEM reference
(P2, notch mesh ``--fem-mm``, default 0.5 mm, its finest) in another, sampled at the lattices'
monitoring rows. Prints per run: path, particles, dofs, the estimated assembled K (GB), wall s
(lattice build, solve, total), Krylov iterations, peak memory (GB), sigma_xx error against the
FEM (max over the line / max |FEM|, as verification/scenes/notch.py), and the FEM's wall s,
dofs and memory. ``--notch-mm 0.5`` (4.6e6 unknowns, matrix-free) took 215 s and 15.9 GB
peak on 2 cores (21 GMRES iterations; sigma_xx error 6.2 % against FEM at 0.5 mm, 1.0 mm: 6.0 %).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dlsm.solvers.run import Increment


def _notch_case(h: float):
    from dlsm.geometry.scenes import notch_plate
    from verification.scenes.notch import notch_state

    lat = notch_state(notch_plate(), h)[0].lattice

    def make():
        return notch_state(notch_plate(), h)

    def metric(st) -> float:  # sigma_xx of the monitoring line's row nearest the notch root
        idx = lat.sets["monitor"]
        rows = np.round(lat.x0[idx, 1] / (0.5 * h)).astype(np.int64)
        return float(np.mean(st.stress[idx[rows == rows.max()], 0]))

    return f"notch h = {h * 1e3:g} mm", make, metric, "sxx_root_pa", [], lat.n_particles


def _cube_case(n: int):
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.models import ElasticMaterial
    from dlsm.state import EngineSettings, new_state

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
    im.quasi_static(st, cond, [Increment(label="load")], im.ImplicitSettings(tol=tol),
                    measure_sets=sets, progress=False, stats=stats)
    t_im = time.perf_counter() - t0
    row = {"case": name, "particles": st.n_particles, "dofs": stats.dofs,
           "assembly_s": stats.assembly_s, "solve_s": stats.solve_s,
           "iterations": stats.iterations, "implicit_s": t_im, "metric": metric_name,
           "implicit_metric": metric(st)}
    if with_explicit:
        st2, cond2 = make()
        t0 = time.perf_counter()
        hist = ex.quasi_static(st2, cond2, [Increment(label="load")],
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


def _notch_child(h: float, path: str, out: str) -> None:
    """One implicit notch solve at particle size h (m) on ``path``; figures and the monitoring
    line's rows written to ``out`` (npz)."""
    import resource

    from dlsm.geometry.scenes import notch_plate
    from dlsm.solvers import implicit as im
    from verification.scenes.notch import notch_state

    for mf in (False, True):  # numba (cached) and PETSc start-up, not timed
        _, make, _, _, _, _ = _cube_case(6)
        st, cond = make()
        im.quasi_static(st, cond, [Increment(label="warm-up")], progress=False,
                        system=im.LinearSystem(im.LinearSystemSettings(matrix_free=mf, direct_below=0)))
    t0 = time.perf_counter()
    st, cond = notch_state(notch_plate(), h)
    lat = st.lattice
    t1 = time.perf_counter()
    est = im.assembled_bytes(st)
    system = im.LinearSystem(im.LinearSystemSettings(
        matrix_free=PATHS[path], multigrid=path != "matrix-free-gamg"))
    stats = im.ImplicitStats()
    hist = im.quasi_static(st, cond, [Increment(label="load")], im.ImplicitSettings(tol=1e-5),
                           progress=False, stats=stats, system=system)
    t2 = time.perf_counter()
    mode = system.mode + (" (GAMG)" if system.mode == "matrix-free"
                          and system.preconditioner == "gamg" else "")
    system.close()
    idx = lat.sets["monitor"]
    y = lat.x0[idx, 1]
    key = np.round(y / (0.5 * h)).astype(np.int64)  # rows as verification/scenes/notch.py
    rows = np.unique(key)
    ys = np.array([np.mean(y[key == r]) for r in rows])
    sxx = np.array([np.mean(st.stress[idx[key == r], 0]) for r in rows])
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
    np.savez(out, y=ys, sxx=sxx, particles=lat.n_particles, dofs=stats.dofs, est=est,
             build_s=t1 - t0, solve_s=t2 - t1, its=stats.iterations, solves=stats.solves,
             rss=rss, mode=mode, converged=all(hist.converged), asm_s=stats.assembly_s,
             lin_s=stats.solve_s)


def _fem_child(hn: float, points: str, out: str) -> None:
    import resource

    from reference_fem.api import solve_notch_plate

    pts = np.load(points)
    t0 = time.perf_counter()
    sol = solve_notch_plate(notch_mesh_size_m=hn, sample_points_m=pts)
    wall = time.perf_counter() - t0
    np.savez(out, sxx=sol.extra["points_sxx_pa"], wall=wall, dofs=sol.dofs,
             rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0)


# --paths: the linear-solver path (LinearSystemSettings.matrix_free) of each name; the
# matrix-free path preconditioned by the two-level multigrid, or by GAMG on the whole spring
# matrix ("matrix-free-gamg", LinearSystemSettings.multigrid False)
PATHS = {"auto": None, "assembled": False, "matrix-free": True, "matrix-free-gamg": True}


def _notch_line(sizes_mm: list[float], paths: list[str], fem_mm: float) -> None:
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        runs = []
        for hmm in sizes_mm:
            for path in paths:
                out = str(Path(tmp) / f"r{len(runs)}.npz")
                subprocess.run([sys.executable, "-m", "benchmarks.bench_implicit", "--_child",
                                f"{hmm * 1e-3!r},{path},{out}"], check=True)
                r = dict(np.load(out))
                r.update(size_mm=hmm, path=path)
                runs.append(r)
        pts = np.concatenate([np.column_stack([np.full(r["y"].size, 0.1), r["y"],
                                               np.full(r["y"].size, 0.005)]) for r in runs])
        np.save(Path(tmp) / "pts.npy", pts)
        fout = str(Path(tmp) / "fem.npz")
        subprocess.run([sys.executable, "-m", "benchmarks.bench_implicit", "--_fem",
                        f"{fem_mm * 1e-3!r},{Path(tmp) / 'pts.npy'},{fout}"], check=True)
        fem = dict(np.load(fout))
    print(f"notch implicit: {'h mm':>5} {'path':<20}{'particles':>10}{'dofs':>9}{'K est GB':>9}"
          f"{'build s':>8}{'solve s':>8}{'(asm':>6}{'lin)':>6}{'total s':>8}{'its':>5}"
          f"{'peak GB':>8}{'err max':>8}")
    off = 0
    base = {}
    for r in runs:
        f = fem["sxx"][off:off + r["y"].size]
        off += r["y"].size
        err = float(np.max(np.abs(r["sxx"] - f)) / np.max(np.abs(f)))
        b = base.setdefault(r["size_mm"], r["sxx"])
        same = float(np.max(np.abs(r["sxx"] - b)) / np.max(np.abs(b)))
        print(f"{'':16}{r['size_mm']:>5g} {str(r['mode']):<20}{int(r['particles']):>10}"
              f"{int(r['dofs']):>9}{float(r['est']) / 1e9:>9.2f}{float(r['build_s']):>8.1f}"
              f"{float(r['solve_s']):>8.1f}{float(r['asm_s']):>6.1f}{float(r['lin_s']):>6.1f}"
              f"{float(r['build_s'] + r['solve_s']):>8.1f}{int(r['its']):>5}"
              f"{float(r['rss']) / 1e9:>8.2f}{err:>8.4f}"
              + ("" if same == 0.0 else f"  (sxx vs first path: {same:.1e})")
              + ("" if bool(r["converged"]) else "  NOT CONVERGED"), flush=True)
    print(f"FEM P2 notch mesh {fem_mm:g} mm: {float(fem['wall']):.1f} s, {int(fem['dofs'])} dofs, "
          f"peak {float(fem['rss']) / 1e9:.2f} GB")


def _ranks_child(h: float, out: str) -> None:
    """The notch at particle size h (m) solved implicitly by this process's ranks (under mpirun:
    each rank's part, built alone by notch_state, and the distributed system; else serial, matrix-free as
    the distributed path always is) after the same solve at 5 mm (numba, PETSc start-up);
    rank 0 writes the solve's wall s, iterations, the root row's sigma_xx and the largest peak
    RSS over the ranks to ``out`` (npz)."""
    import resource

    from dlsm.geometry.scenes import notch_plate
    from dlsm.layout import global_sizes, mpi_size
    from dlsm.solvers import distributed
    from dlsm.solvers import implicit as im
    from verification.scenes.notch import notch_state

    ranks = mpi_size()
    for size in (0.005, h):
        st, cond = notch_state(notch_plate(), size)  # under mpirun this rank's part
        work, wcond = st, cond
        if ranks > 1:
            run = distributed.LocalRun(st, cond, st.layout.part, st.layout.bond_ids)
            run.part.comm.tompi4py().Barrier()
        system = (im.LinearSystem(im.LinearSystemSettings(matrix_free=True)) if ranks == 1
                  else im.linear_system_for(work))
        stats = im.ImplicitStats()
        t0 = time.perf_counter()
        im.quasi_static(work, wcond, [Increment(label="load")], im.ImplicitSettings(tol=1e-5),
                        progress=False, stats=stats, system=system)
        wall = time.perf_counter() - t0
        system.close()
    u = distributed.gather(run, work.u) if ranks > 1 else work.u
    particles = global_sizes(st)[0]  # collective
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
    if ranks > 1:
        from mpi4py import MPI

        wall = MPI.COMM_WORLD.allreduce(wall, op=MPI.MAX)
        rss = MPI.COMM_WORLD.allreduce(rss, op=MPI.MAX)
        if run.part.rank != 0:
            return
    np.savez(out, wall=wall, its=stats.iterations, particles=particles, dofs=stats.dofs,
             rss=rss, u_max=float(np.abs(u).max()), ranks=ranks)


def _scaling(h: float) -> None:
    """Strong scaling of the implicit notch solve at h (m), one run after the other: 1 rank x
    1 thread, 1 rank x 2 threads, 2 ranks x 1 thread (mpirun); prints wall s, the speed-up
    against the first, iterations and peak RSS per rank."""
    import os
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    mpirun = shutil.which("mpirun")
    base = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    child = [sys.executable, "-m", "benchmarks.bench_implicit", "--_ranks"]
    runs = [("1 rank x 1 thread", [], "1"), ("1 rank x 2 threads", [], "2")]
    if mpirun:
        runs.append(("2 ranks x 1 thread", [mpirun, "-n", "2", "--oversubscribe"], "1"))
    print(f"implicit notch {h * 1e3:g} mm, strong scaling: {'run':<20}{'wall s':>8}{'speed-up':>9}"
          f"{'its':>5}{'peak GB/rank':>13}{'max |u| rel. to first':>23}")
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for name, prefix, threads in runs:
            out = str(Path(tmp) / f"{len(name)}_{threads}.npz")
            subprocess.run([*prefix, *child, f"{h!r},{out}"], check=True,
                           env=dict(base, NUMBA_NUM_THREADS=threads))
            r = dict(np.load(out))
            first = first or r
            print(f"{'':43}{name:<20}{float(r['wall']):>8.1f}"
                  f"{float(first['wall']) / float(r['wall']):>9.2f}{int(r['its']):>5}"
                  f"{float(r['rss']) / 1e9:>13.2f}"
                  f"{float(r['u_max']) / float(first['u_max']) - 1.0:>23.1e}", flush=True)
    print(f"{'':43}particles {int(first['particles'])}, unknowns {int(first['dofs'])}")


def _dam(sizes_m: list[float], fem_mesh_m: float) -> None:
    """The staged dam (verification/scenes/dam_settlement.py, DC rockfill III, ten layers) with
    each solver at each particle size, and the staged DC FEM at one mesh: per run the wall s,
    particles, steps (explicit) or solves (implicit), and the peak settlement's error against the
    FEM (the scene's settlement_max_rel_error), so that equal error can be read off."""
    import warnings
    from contextlib import redirect_stderr
    from io import StringIO

    from verification.scenes import dam_settlement as ds

    with redirect_stderr(StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fem = ds.fem_run(fem_mesh_m, elastic=False)
    print(f"dam settlement (FEM mesh {fem_mesh_m:g} m, {fem['wall_s']:.1f} s)")
    print(f"{'solver':<10}{'h m':>6}{'particles':>10}{'steps/solves':>13}{'wall s':>8}{'error':>8}")
    for h in sizes_m:
        for solver in ("explicit", "implicit"):
            with redirect_stderr(StringIO()):
                d = ds.dlsm_run(h, False, solver, ds.SLICE_PARTICLES["quick"])
            err = ds.compare(d, fem)["settlement_max_rel_error"]
            print(f"{solver:<10}{h:>6g}{d['particles']:>10}{d['steps']:>13}{d['wall_s']:>8.1f}"
                  f"{err:>8.4f}", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="0.0025,0.00125", help="notch particle sizes (m), comma separated")
    p.add_argument("--cube", type=int, default=20, help="particles across the patch cube")
    p.add_argument("--tol", type=float, default=1e-5, help="unbalanced-force ratio, both solvers")
    p.add_argument("--no-explicit-above", type=int, default=10**9,
                   help="skip the explicit run on cases with more particles than this")
    p.add_argument("--notched", default="test", choices=("test", "quick", "none"),
                   help="level of the notched-tension fracture line (none: skip)")
    p.add_argument("--notch-mm", default="", help="notch line: implicit particle sizes (mm), "
                   "comma separated (replaces the other cases)")
    p.add_argument("--paths", default="auto", help="notch line: linear-solver paths, comma "
                   "separated: " + ", ".join(PATHS))
    p.add_argument("--fem-mm", type=float, default=0.5, help="notch line: FEM notch mesh (mm)")
    p.add_argument("--dam", default="", help="dam line: particle sizes (m), comma separated, "
                   "both solvers against the staged FEM (replaces the other cases)")
    p.add_argument("--dam-fem", type=float, default=2.0, help="dam line: FEM mesh size (m)")
    p.add_argument("--_child", default="", help=argparse.SUPPRESS)
    p.add_argument("--scaling-mm", type=float, default=0.0, help="strong scaling of the implicit "
                   "notch solve at this particle size (mm): 1 rank x 1 and 2 threads, 2 ranks")
    p.add_argument("--_fem", default="", help=argparse.SUPPRESS)
    p.add_argument("--_ranks", default="", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._ranks:
        h, out = args._ranks.split(",")
        _ranks_child(float(h), out)
        return
    if args.scaling_mm:
        _scaling(args.scaling_mm * 1e-3)
        return
    if args._child:
        h, path, out = args._child.split(",")
        _notch_child(float(h), path, out)
        return
    if args._fem:
        hn, pts, out = args._fem.split(",")
        _fem_child(float(hn), pts, out)
        return
    if args.dam:
        from dlsm.warmup import compile_kernels

        compile_kernels()
        _dam([float(x) for x in args.dam.split(",")], args.dam_fem)
        return
    if args.notch_mm:
        paths = args.paths.split(",")
        for pth in paths:
            if pth not in PATHS:
                p.error(f"--paths: unknown path {pth!r} ({', '.join(PATHS)})")
        _notch_line([float(x) for x in args.notch_mm.split(",")], paths, args.fem_mm)
        return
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
