"""Per-kernel timing of the explicit DC-DLSM step (what ``dlsm bench`` times as a whole).

Builds the bench's lattice and state (dlsm.bench.bench_state: simple cubic, 18 neighbours,
Duncan-Chang rockfill II under 300/300/400 kPa), then times each kernel of one step on its
own (median of --repeat calls), the per-advance time-step check, and a full 10-step advance.
Prints figures, asserts nothing.

Run: .venv/bin/python -m benchmarks.bench_kernels [--particles 200000 1000000] [--repeat 5]
     NUMBA_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_kernels --cpu-time  (work, on a
     busy machine)
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from dlsm import operations as ops


CLOCK = time.perf_counter


def kernel_times(particles: int, repeat: int) -> list[tuple[str, float]]:
    """Each pass of one explicit step (dlsm.operations), timed on its own, then a 10-step
    advance. The passes accumulate (incremental form), so repeats restore the state first."""
    from dlsm.bench import bench_state
    from dlsm.solvers import explicit as ex

    t0 = time.perf_counter()
    st = bench_state(particles)
    t_build = time.perf_counter() - t0
    inc = st.settings.form == "incremental"
    keep = {k: getattr(st, k).copy() for k in ("v", "u", "bforce", "surface_stress", "pvol")}

    def restore():
        for k, a in keep.items():
            getattr(st, k)[:] = a

    rows = [("build lattice + state (once)", t_build)]

    def t(name, fn):  # the restore is not timed
        ts = []
        for _ in range(repeat + 1):  # the first call warms up
            restore()
            t0 = CLOCK()
            fn()
            ts.append(CLOCK() - t0)
        restore()
        rows.append((name, float(np.median(ts[1:]))))

    with ops.threads_for(st):
        t("local strain rate", lambda: ops.local_strain(st, st.v, st.strain))
        t("surface stress share", lambda: ops.surface_pass(st, st.strain, st.dt, inc,
                                                             st.surface_stress))
        if st.volumetric:
            t("volumetric stress", lambda: ops.volumetric_pass(st, st.v, st.strain, st.dt, inc, st.pvol, st.cell_p))
        t("bond forces", lambda: ops.bond_pass(st, st.v, st.strain, st.bforce, st.dt, inc,
                                                st.settings.fracture, st.just_broken))
        for name, stress, dc in (("particles (force+integrate)", False, False),
                                 ("particles (+stress)", True, False),
                                 ("particles (+stress+DC)", True, True)):
            t(name, lambda stress=stress, dc=dc: ops.particle_pass(
                st, st.bforce, st.fext, st.force, st.stress, st.surface_stress, st.pvol,
                st.vscale, do_stress=stress, do_dc=dc, do_integrate=True, chi=st.settings.chi,
                dt=st.dt))
        t("check_time_step (per advance)", lambda: ex.check_time_step(st))
    t("advance(10) / 10", lambda: ex.advance(st, 10))
    rows[-1] = (rows[-1][0], rows[-1][1] / 10)
    return rows, st.n_bonds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cpu-time", action="store_true",
                    help="process CPU time instead of wall time: with NUMBA_NUM_THREADS=1 the "
                         "kernels' own work, much less sensitive to other load on the machine")
    a = ap.parse_args()
    global CLOCK
    if a.cpu_time:
        CLOCK = time.process_time
    print(f"numba threads: {numba.get_num_threads()}")
    for n in a.particles:
        rows, B = kernel_times(n, a.repeat)
        print(f"\n~{n} particles, {B} bonds")
        print(f"{'kernel':<40}{'ms':>10}{'bond updates/s':>16}")
        for name, sec in rows:
            print(f"{name:<40}{sec * 1e3:>10.2f}{B / sec:>16.3e}")


if __name__ == "__main__":
    main()
