"""A problem's state built by parts: each rank's memory against one process's
(docs/distributed.md, "Problems by parts").

    .venv/bin/python docs/probes/problem_memory_probe.py PROBLEM H
    mpirun -n 2 ... .venv/bin/python docs/probes/problem_memory_probe.py PROBLEM H

PROBLEM: a problem file or a paper problem's name (dlsm.problem.paper_problem), H the particle
size (m) for every level. Builds the problem as `dlsm run` does (dlsm.problem.lattice_run.build:
under mpirun each rank its part of the lattice, built alone), places every particle, takes 3
explicit steps under its loads and prints per rank the local particles, the RSS before the
build, the peak RSS and the peak over the start per local particle.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    from dlsm.memory import process_status
    import numpy as np

    from dlsm.conditions import activate
    from dlsm.layout import mpi_rank_and_size
    from dlsm.problem import paper_problem
    from dlsm.problem.lattice_run import build
    from dlsm.problem.read import read_problem
    from dlsm.solvers import explicit as ex

    name, h = sys.argv[1], float(sys.argv[2])
    rank, size = mpi_rank_and_size()
    p = read_problem(name) if Path(name).exists() else paper_problem(name)
    p = replace(p, sizes=replace(p.sizes, particle_m=dict.fromkeys(p.sizes.particle_m, h)))
    start = process_status("VmRSS")
    t0 = time.perf_counter()
    st, cond, incs, _, _ = build(p, "test")
    t_build = time.perf_counter() - t0
    activate(st, np.arange(st.n_particles))
    for k in cond.factors:
        cond.factors[k] = 1.0
    cond.apply(st)
    ex.scale_masses(st)
    ex.advance(st, 3)
    hwm = process_status("VmHWM")
    total = int(st.layout.sum(float(st.n_particles if st.layout.owned is None
                                    else st.layout.owned.sum())))
    time.sleep(0.2 * rank)  # one line per rank, in order
    print(f"rank {rank} of {size}: {st.n_particles} local of {total} particles, build "
          f"{t_build:.1f} s, start {start / 1e6:.0f} MB, peak {hwm / 1e6:.0f} MB, "
          f"{(hwm - start) / st.n_particles:.0f} B per local particle over the start", flush=True)


if __name__ == "__main__":
    main()
