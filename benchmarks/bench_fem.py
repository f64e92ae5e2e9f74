"""Notch plate FEM reference: dofs, meshing, assembly and solve times at each mesh size.

Run: ``.venv/bin/python -m benchmarks.bench_fem`` (or under ``mpirun -n 2``). Prints one line per
mesh; P2, CG + GAMG (rtol 1e-10), far-field size 8 mm, notch size as listed.
``--high-nu [options]``: the nu -> 0.49 tables instead (benchmarks.bench_fem_high_nu; its options
follow the flag).
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    if "--high-nu" in argv:
        from benchmarks.bench_fem_high_nu import main as high_nu

        argv.remove("--high-nu")
        return high_nu(argv)
    from mpi4py import MPI

    from reference_fem.api import richardson, solve_notch_plate
    from reference_fem.compat import version_string

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--notch-sizes-mm", type=float, nargs="+", default=[2.0, 1.0, 0.5])
    ap.add_argument("--far-size-mm", type=float, default=8.0)
    ap.add_argument("--degree", type=int, default=2)
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    out = print if comm.rank == 0 else (lambda *a, **k: None)
    out(f"# dolfinx {version_string()}, {comm.size} rank(s), P{args.degree}, far field {args.far_size_mm} mm")
    out(f"{'notch_mm':>9} {'dofs':>9} {'mesh_s':>7} {'asm_s':>7} {'solve_s':>8} {'iters':>6} {'total_s':>8} "
        f"{'root_sxx_MPa':>13} {'root_mean_MPa':>14}")
    vals = []
    for hn in args.notch_sizes_mm:
        t0 = time.perf_counter()
        sol = solve_notch_plate(args.far_size_mm / 1e3, hn / 1e3, args.degree, comm)
        tt = time.perf_counter() - t0
        vals.append(sol.extra["root_sxx_mean_pa"])
        out(f"{hn:9.3f} {sol.dofs:9d} {sol.timings['mesh_s']:7.2f} {sol.timings['assembly_s']:7.2f} "
            f"{sol.timings['solve_s']:8.2f} {sol.extra['iterations']:6d} {tt:8.2f} "
            f"{sol.extra['root_sxx_pa'] / 1e6:13.4f} {sol.extra['root_sxx_mean_pa'] / 1e6:14.4f}")
    if len(vals) >= 3:
        try:
            c = richardson([h / 1e3 for h in args.notch_sizes_mm[-3:]], vals[-3:])
            out(f"# observed order {c.order:.2f}, Richardson root sigma_xx (mean over root generator) "
                f"{c.richardson / 1e6:.4f} MPa")
        except ValueError as exc:
            out(f"# no Richardson value: {exc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
