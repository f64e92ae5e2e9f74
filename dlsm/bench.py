"""``dlsm bench``: time the full DC-DLSM step against a plain central-spring step.

Both run on the same simple-cubic 18-neighbour lattice (about --particles particles) in the
same process. The DC-DLSM step is everything a quasi-static Duncan-Chang run does per step:
least-squares strain rate, incremental normal and shear bond forces, force sum + fabric stress
+ DC update (principal stresses, E_t, nu_t, k_n, k_s) + damped integration. The central-spring
step is the minimal bond kernel (k n.(u_j - u_i)) plus the gathered force sum and integration.
Figures are bond updates per second: bonds / wall time of one step (median of the timed repeats;
a DC-DLSM repeat is check_interval steps, one relaxation chunk).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numba
import numpy as np
from dlsm.errors import InputError
from dlsm.kernels import diagnostics


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=int, default=1_000_000,
                        help="approximate number of particles (a cube of side round(N^(1/3)))")
    parser.add_argument("--steps", type=int, default=5,
                        help="timed repeats of each kind (DC-DLSM: check_interval steps each)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _median_time(fn, steps: int) -> float:
    fn()  # warm-up (compilation, first touch)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_state(particles: int):
    """The benched state: a simple-cubic 18-neighbour cube of side round(particles^(1/3)),
    Duncan-Chang rockfill II (nu capped at NU_DC_MAX), rollers on x0, y0, z0, 300/300/400 kPa
    on x1, y1, z1, masses scaled, after 3 loading steps (forces, strains, stresses live)."""
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from dlsm.solvers import explicit as ex
    from dlsm.state import NU_DC_MAX, EngineSettings, new_state
    from dlsm.material.models import DCMaterial

    if particles < 8:
        raise InputError(f"--particles must be >= 8 (got {particles})")
    n = max(2, int(round(particles ** (1.0 / 3.0))))
    lat = cubic_box_lattice((n, n, n), 1.0e-3)
    st = new_state(lat, DCMaterial(TABLE1["II"], DCSettings(nu_cap=NU_DC_MAX)), 2000.0, EngineSettings())
    c = Conditions(lat)
    for a, face in enumerate(("x0", "y0", "z0")):
        c.roller(face, a)
    c.pressure("x1", 300e3)
    c.pressure("y1", 300e3)
    c.pressure("z1", 400e3)
    c.apply(st)
    ex.scale_masses(st)
    # a non-trivial state: a few steps of loading so that forces, strains and stresses are live
    ex.advance(st, 3)
    return st


def bench(particles: int, steps: int = 5) -> dict:
    """Build the lattice and the two steps, time them; returns the figures as a dict."""
    from dlsm.solvers import explicit as ex

    if particles < 8 or steps < 1:
        raise InputError(f"--particles must be >= 8 and --steps >= 1 (got {particles}, {steps})")
    st = bench_state(particles)
    lat = st.lattice

    # steps per advance call as in a relaxation: check_interval steps between its checks
    # (advance checks the time step once per call)
    chunk = st.settings.check_interval

    def dc_steps():
        ex.advance(st, chunk)

    t_dc = _median_time(dc_steps, steps) / chunk

    k = 0.5 * (st.kn_p[st.bond_i] + st.kn_p[st.bond_j])
    u = st.u.copy()
    v = np.zeros_like(u)
    fn = np.zeros(lat.n_bonds)
    m = st.m_inert.copy()
    nbr_ptr, nbr_idx, nbr_bond = st.nbr_ptr, st.nbr_idx, st.nbr_bond
    bi, bj, n0 = st.bond_i, st.bond_j, lat.n0

    def spring_step():
        diagnostics.spring_bond_forces(bi, bj, n0, k, u, fn)
        diagnostics.spring_particle_update(nbr_ptr, nbr_idx, nbr_bond, n0, fn, m, 0.1, v, u)

    t_sp = _median_time(spring_step, steps)
    B = lat.n_bonds
    return {
        "particles": lat.n_particles,
        "bonds": B,
        "threads": int(numba.get_num_threads()),
        "dc_step_bond_updates_per_s": B / t_dc,
        "spring_step_bond_updates_per_s": B / t_sp,
        "dc_step_s": t_dc,
        "spring_step_s": t_sp,
    }


def run_bench(args: argparse.Namespace) -> int:
    res = bench(int(args.particles), int(args.steps))
    if args.json:
        keys = ("particles", "bonds", "threads", "dc_step_bond_updates_per_s",
                "spring_step_bond_updates_per_s")
        print(json.dumps({k: res[k] for k in keys}))
    else:
        print(f"lattice: {res['particles']} particles, {res['bonds']} bonds, "
              f"{res['threads']} numba threads")
        print(f"DC-DLSM step:        {res['dc_step_s'] * 1e3:8.2f} ms  "
              f"{res['dc_step_bond_updates_per_s']:.3e} bond updates/s")
        print(f"central-spring step: {res['spring_step_s'] * 1e3:8.2f} ms  "
              f"{res['spring_step_bond_updates_per_s']:.3e} bond updates/s")
        print(f"ratio: {res['spring_step_bond_updates_per_s'] / res['dc_step_bond_updates_per_s']:.2f}")
    sys.stdout.flush()
    return 0
