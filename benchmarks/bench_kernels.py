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
from dlsm.kernels import step


CLOCK = time.perf_counter


def _median(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t0 = CLOCK()
        fn()
        ts.append(CLOCK() - t0)
    return float(np.median(ts))


def kernel_times(particles: int, repeat: int) -> list[tuple[str, float]]:
    from dlsm.bench import bench_state
    from dlsm.solvers import explicit as ex

    t0 = time.perf_counter()
    st = bench_state(particles)
    t_build = time.perf_counter() - t0
    s = st.settings
    f, sc, inc, alpha = st.v, st.dt, True, float(st.alpha3d)
    # the kernels run on copies where they accumulate, so that repeats see the same state
    v0, u0, bf0, sf0 = st.v.copy(), st.u.copy(), st.bforce.copy(), st.surface_stress.copy()

    def restore():
        st.v[:] = v0
        st.u[:] = u0
        st.bforce[:] = bf0
        st.surface_stress[:] = sf0

    rows = [("build lattice + state (once)", t_build)]

    def t(name, fn):
        rows.append((name, _median(fn, repeat)))

    with ops.threads_for(st):
        bcode, btab = st.bond_geometry()
        ccode, ctab = st.entry_geometry()
        t("local_strain", lambda: step.local_strain(
            st.nbr_ptr, st.nbr_idx, ccode, ctab, f, st.ainv,
            st.strain))
        t("surface_stress_update", lambda: step.surface_stress_update(
            st.surface_idx, st.surface_normal, st.surface_shear, st.active, st.kn_p, st.ks_p,
            st.strain, sc, inc, st.surface_stress))
        t("bond_forces", lambda: step.bond_forces(
            st.bond_i, st.bond_j, bcode, btab, st.bond_state, f, st.strain, st.kn_p, st.ks_p,
            st.bforce, sc, inc, s.fracture, st.u, st.un_ref, st.un_star, st.just_broken))
        for name, stress, dc in (("particle_update (force+integrate)", False, False),
                                 ("particle_update (+stress)", True, False),
                                 ("particle_update (+stress+DC)", True, True)):
            t(name, lambda stress=stress, dc=dc: step.particle_update(
                st.nbr_ptr, st.nbr_bond, ccode, ctab, st.bforce, st.fext,
                st.volume, st.active, st.dof_fixed, st.v_presc, st.m_inert, s.chi, st.dt, st.v,
                st.u, st.force, st.stress, st.surface_stress, stress, dc, True, st.packed, alpha,
                st.E_t, st.nu_t, st.kn_p, st.ks_p, st.dc_flags))
        t("check_time_step (per advance)", lambda: ex.check_time_step(st))
        t("moving_critical_dt", lambda: ex.moving_critical_dt(st))
    restore()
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
