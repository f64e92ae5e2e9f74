"""A rank's memory against one process's: the bench's first state built and stepped
(docs/distributed.md, memory per rank).

    .venv/bin/python docs/probes/rank_memory_probe.py N
    mpirun -n 2 ... .venv/bin/python docs/probes/rank_memory_probe.py N

Builds the bench's DC-DLSM state on the N^3 cube (one process: the whole cube; under mpirun:
each rank its part, dlsm.solvers.distributed.box_run), takes 3 steps, and prints per rank the
local particles, the RSS before the build (the interpreter, numba, PETSc and MPI), the peak
RSS, and the peak over the start per local particle. Run at N = 10 for the fixed footprint
(the kernels loaded, the DMDA made) and at a large N for the per-particle slope.
"""

from __future__ import annotations

import sys
import time


def main() -> None:
    from dlsm.memory import process_status
    from dlsm import bench
    from dlsm.layout import mpi_rank_and_size
    from dlsm.solvers import explicit as ex

    n = int(sys.argv[1])
    rank, size = mpi_rank_and_size()
    start = process_status("VmRSS")
    if size == 1:
        st = bench._dc_state(n)
        bench._bench_conditions(st.lattice).apply(st)
        ex.scale_masses(st)
        ex.advance(st, 3)
    else:
        st = bench._distributed_run(n).state
    time.sleep(0.2 * rank)  # one line per rank, in order
    hwm = process_status("VmHWM")
    print(f"rank {rank} of {size}: {st.n_particles} local particles, start {start / 1e6:.0f} MB, "
          f"peak {hwm / 1e6:.0f} MB, {(hwm - start) / st.n_particles:.0f} B per local particle "
          "over the start", flush=True)


if __name__ == "__main__":
    main()
