"""``dlsm bench``: time the full DC-DLSM step against a plain central-spring step.

Both run on the same simple-cubic 18-neighbour lattice (about --particles particles) in the
same process. The DC-DLSM step is everything a quasi-static Duncan-Chang run does per step:
least-squares strain rate, incremental normal and shear bond forces, the volumetric stress and
force, force sum + fabric stress + DC update (principal stresses, E_t, nu_t, k_n, k_s, K_v) +
damped integration; the same step with nu capped at 1/4 (pair springs only) gives the
volumetric term's cost, and the same step on the node lattice (dlsm.lattice, boundary
"cells": weighted bonds, the volumetric energy per cube, the edge and corner read-out share)
what its exact boundary costs. The central-spring
step is the minimal bond kernel (k n.(u_j - u_i)) plus the gathered force sum and integration.
Figures are bond updates per second: bonds / wall time of one step (median of the timed repeats;
a DC-DLSM repeat is check_interval steps, one relaxation chunk).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numba
import numpy as np

from dlsm.errors import InputError
from dlsm.kernels import diagnostics
from dlsm.layout import mpi_rank_and_size
from dlsm.memory import release_freed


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


def cube_side(particles: int) -> int:
    """Particles along the side of the bench's cube of about ``particles`` particles (>= 2)."""
    return max(2, round(particles ** (1.0 / 3.0)))


def cube_bonds(n: int) -> int:
    """Bonds of the n^3 simple-cubic 18-neighbour cube: 3 n^2 (n - 1) along the axes and
    6 n (n - 1)^2 along the face diagonals."""
    return 3 * n * n * (n - 1) + 6 * n * (n - 1) ** 2


def _state_bytes(st) -> int:
    """The numpy arrays a state holds (its own, its lattice's, its surface tables')."""
    seen, total = set(), 0
    for obj in (st, st.lattice, st.surface):
        for v in vars(obj).values():
            if isinstance(v, np.ndarray) and id(v) not in seen:
                seen.add(id(v))
                total += v.nbytes
    return total


def available_bytes() -> int:
    """Memory available to this process now (MemAvailable, else the physical memory)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


# the build's temporaries (lattice construction, CSR sorting) and the bench's own copies on top
# of the state's arrays
BUILD_PEAK_FACTOR = 1.5


def estimated_bytes(n: int) -> int:
    """Peak memory of :func:`bench_state` for the n^3 cube: the state's bytes per particle
    and per bond, fitted on two small cubes, times BUILD_PEAK_FACTOR."""
    sizes = (6, 9)
    rows, b = [], []
    for m in sizes:
        st = _dc_state(m)
        rows.append((m ** 3, st.n_bonds))
        b.append(_state_bytes(st))
    per_particle, per_bond = np.linalg.solve(np.array(rows, dtype=float), np.array(b, dtype=float))
    return int(BUILD_PEAK_FACTOR * (per_particle * n ** 3 + per_bond * cube_bonds(n)))


def _dc_state(n: int, settings=None, boundary: str = "paper"):
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from dlsm.material.models import DCMaterial
    from dlsm.state import EngineSettings, new_state

    lat = cubic_box_lattice((n, n, n), 1.0e-3, boundary=boundary)
    return new_state(lat, DCMaterial(TABLE1["II"], settings or DCSettings()), 2000.0,
                     EngineSettings())


def _bench_conditions(lat):
    """The bench's loads: rollers on x0, y0, z0, 300/300/400 kPa on x1, y1, z1."""
    from dlsm.conditions import Conditions

    c = Conditions(lat)
    for a, face in enumerate(("x0", "y0", "z0")):
        c.roller(face, a)
    c.pressure("x1", 300e3)
    c.pressure("y1", 300e3)
    c.pressure("z1", 400e3)
    return c


def bench_state(particles: int, settings=None, boundary: str = "paper"):
    """The benched state: a simple-cubic 18-neighbour cube of side round(particles^(1/3)),
    Duncan-Chang rockfill II (``settings``, default DCSettings(): Eq. 10 with nu* 0.42 and the
    cap 0.49, so the volumetric term is on), rollers on x0, y0, z0, 300/300/400 kPa on x1, y1,
    z1, masses scaled, after 3 loading steps (forces, strains, stresses live); ``boundary``:
    the lattice's (dlsm.lattice.cubic_box_lattice). Refused
    (InputError) when its estimated memory exceeds what is available."""
    from dlsm.solvers import explicit as ex

    if particles < 8:
        raise InputError(f"--particles must be >= 8 (got {particles})")
    n = cube_side(particles)
    need, have = estimated_bytes(n), available_bytes()
    if need > have:
        raise InputError(f"--particles {particles}: the {n}^3 cube needs about "
                         f"{need / 2**30:.3g} GiB, {have / 2**30:.3g} GiB are available; "
                         f"give at most about {int(particles * have / need):.3g} particles")
    st = _dc_state(n, settings, boundary)
    _bench_conditions(st.lattice).apply(st)
    ex.scale_masses(st)
    # a non-trivial state: a few steps of loading so that forces, strains and stresses are live
    ex.advance(st, 3)
    return st


def _dc_step_time(st, steps: int) -> float:
    """Median wall time of one DC-DLSM step (a repeat is check_interval steps, one relaxation
    chunk: advance checks the time step once per call)."""
    from dlsm.solvers import explicit as ex

    chunk = st.settings.check_interval
    return _median_time(lambda: ex.advance(st, chunk), steps) / chunk


def _spring_step_time(st, steps: int) -> float:
    """Median wall time of the minimal central-spring step on the state's lattice."""
    lat = st.lattice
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

    return _median_time(spring_step, steps)


def _distributed_run(n: int, settings=None, boundary: str = "paper"):
    """The bench's state (:func:`bench_state`) distributed: this rank's part of the n^3 cube,
    built alone (dlsm.solvers.distributed.box_run), masses scaled, after 3 loading steps."""
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from dlsm.material.models import DCMaterial
    from dlsm.solvers import distributed
    from dlsm.solvers import explicit as ex
    from dlsm.state import EngineSettings

    run = distributed.box_run((n, n, n), 1.0e-3, boundary,
                              DCMaterial(TABLE1["II"], settings or DCSettings()), 2000.0,
                              EngineSettings(), _bench_conditions)
    ex.scale_masses(run.state)
    distributed.exchange(run.state, run.part)
    ex.advance(run.state, 3)
    return run


def _distributed_step_time(st, steps: int) -> float:
    """Median wall time of one distributed DC-DLSM step of a rank's state (the slowest rank's;
    a repeat is check_interval steps with their ghost exchanges)."""
    from dlsm.solvers import explicit as ex

    chunk = st.settings.check_interval
    t = _median_time(lambda: ex.advance(st, chunk), steps) / chunk
    return st.layout.max(t)


def _timed(make, step_time, steps: int) -> tuple[float, float, float, float]:
    """(DC-DLSM, central-spring, pair-springs-only DC-DLSM, node-lattice DC-DLSM) step times
    (s) of the states ``make(settings, boundary)`` builds, one at a time."""
    from dlsm.material.duncan_chang import DCSettings
    from dlsm.springs import NU_PAIR_MAX

    st = make(None, "paper")
    t_dc, t_sp = step_time(st, steps), _spring_step_time(st, steps)
    del st
    release_freed(collective=True)  # every rank, between the states
    pair = make(DCSettings(nu_cap=NU_PAIR_MAX, nu_star=NU_PAIR_MAX), "paper")
    t_pair = step_time(pair, steps)
    del pair
    release_freed(collective=True)  # every rank, between the states
    node = make(None, "cells")
    t_node = step_time(node, steps)
    return t_dc, t_sp, t_pair, t_node


def _figures(n: int, t: tuple[float, float, float, float]) -> dict:
    """The bench's figures for the n^3 cube from :func:`_timed`'s times."""
    t_dc, t_sp, t_pair, t_node = t
    B = cube_bonds(n)
    return {
        "particles": n ** 3, "bonds": B, "threads": int(numba.get_num_threads()),
        "dc_step_bond_updates_per_s": B / t_dc, "pair_dc_step_bond_updates_per_s": B / t_pair,
        "spring_step_bond_updates_per_s": B / t_sp, "volumetric_cost": t_dc / t_pair - 1.0,
        "node_dc_step_bond_updates_per_s": B / t_node, "node_lattice_cost": t_node / t_dc - 1.0,
        "node_dc_step_s": t_node, "dc_step_s": t_dc, "pair_dc_step_s": t_pair, "spring_step_s": t_sp,
    }


def _check(particles: int, steps: int) -> None:
    if particles < 8 or steps < 1:
        raise InputError(f"--particles must be >= 8 and --steps >= 1 (got {particles}, {steps})")


def distributed_bench(particles: int, steps: int = 5) -> dict:
    """:func:`bench` over the MPI ranks: the three DC-DLSM steps on the cube distributed by
    PETSc (each rank builds and steps its part, exchanging ghosts every step), bond updates
    per second of the whole cube, each step's time the slowest rank's; the central-spring step
    on each rank's part without exchange (the kernel's own rate)."""
    _check(particles, steps)
    n = cube_side(particles)
    t = _timed(lambda settings, boundary: _distributed_run(n, settings, boundary).state,
               _distributed_step_time, steps)
    from mpi4py import MPI

    t_sp = MPI.COMM_WORLD.allreduce(t[1], op=MPI.MAX)  # the slowest rank's
    return _figures(n, (t[0], t_sp, t[2], t[3]))


def bench(particles: int, steps: int = 5) -> dict:
    """Build the lattice and the steps, time them; returns the figures as a dict. Three steps
    on the same cube: DC-DLSM with the volumetric term (the default material), DC-DLSM with
    nu capped at 1/4 (no volumetric term: the pair springs alone), DC-DLSM on the node lattice,
    central springs."""
    _check(particles, steps)
    return _figures(cube_side(particles),
                    _timed(lambda settings, boundary: bench_state(particles, settings, boundary),
                           _dc_step_time, steps))


def peak_rss_bytes() -> int:
    """This process's peak resident set size, bytes (Linux reports ru_maxrss in KiB)."""
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def rank_figures() -> tuple[int, int, int]:
    """(rank, ranks, the largest peak RSS over the ranks in bytes): one process without an MPI
    launcher; under mpirun each rank holds its part of the lattice (:func:`distributed_bench`)."""
    rank, ranks = mpi_rank_and_size()
    if ranks == 1:
        return 0, 1, peak_rss_bytes()
    from mpi4py import MPI

    return rank, ranks, int(MPI.COMM_WORLD.allreduce(peak_rss_bytes(), op=MPI.MAX))


def run_bench(args: argparse.Namespace) -> int:
    ranks = rank_figures()[1]
    res = (bench if ranks == 1 else distributed_bench)(int(args.particles), int(args.steps))
    rank, ranks, rss = rank_figures()
    res["ranks"], res["peak_rss_bytes_per_rank"] = ranks, rss
    if rank != 0:  # rank 0 prints for all
        return 0
    if args.json:
        keys = ("particles", "bonds", "threads", "dc_step_bond_updates_per_s",
                "pair_dc_step_bond_updates_per_s", "spring_step_bond_updates_per_s",
                "volumetric_cost", "node_dc_step_bond_updates_per_s", "node_lattice_cost",
                "ranks", "peak_rss_bytes_per_rank")
        print(json.dumps({k: res[k] for k in keys}))
    else:
        print(f"lattice: {res['particles']} particles, {res['bonds']} bonds, "
              f"{res['threads']} numba threads")
        print(f"DC-DLSM step:        {res['dc_step_s'] * 1e3:8.2f} ms  "
              f"{res['dc_step_bond_updates_per_s']:.3e} bond updates/s")
        print(f"DC-DLSM, nu <= 1/4:  {res['pair_dc_step_s'] * 1e3:8.2f} ms  "
              f"{res['pair_dc_step_bond_updates_per_s']:.3e} bond updates/s  "
              f"(the volumetric term costs {100 * res['volumetric_cost']:.0f} % of it)")
        print(f"DC-DLSM, node lattice: {res['node_dc_step_s'] * 1e3:6.2f} ms  "
              f"{res['node_dc_step_bond_updates_per_s']:.3e} bond updates/s  "
              f"(its exact boundary costs {100 * res['node_lattice_cost']:.0f} % of the DC step)")
        print(f"central-spring step: {res['spring_step_s'] * 1e3:8.2f} ms  "
              f"{res['spring_step_bond_updates_per_s']:.3e} bond updates/s")
        print(f"ratio: {res['spring_step_bond_updates_per_s'] / res['dc_step_bond_updates_per_s']:.2f}")
        print(f"ranks: {ranks}, peak RSS per rank {rss / 2**20:.0f} MiB "
              f"({rss / res['particles']:.0f} bytes per particle, the process's whole footprint)")
    sys.stdout.flush()
    return 0
