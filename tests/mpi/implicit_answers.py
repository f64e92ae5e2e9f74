"""Run small implicit DLSM problems and write their answers (npz) on rank 0: run serially and
under ``mpirun -n 2`` (each rank builds its part of the cube) by tests/test_implicit_mpi.py,
which compares the two. Both solver paths:
the 8^3 Duncan-Chang cube (1536 unknowns, above the direct-solve limit, below the matrix-free
one: assembled K, GAMG) and the 10^3 cube (matrix-free: shell K, GAMG on the spring matrix)."""

from __future__ import annotations

import sys

import numpy as np
from mpi4py import MPI


def answers() -> dict[str, np.ndarray]:
    from dlsm.solvers.distributed import set_rows
    from dlsm.material.duncan_chang import TABLE1
    from dlsm.solvers.implicit import assembled_bytes
    from verification.scenes import triaxial as tx

    out = {}
    for n in (8, 10):
        d = tx.dlsm_triaxial(TABLE1["II"], tx.SCENE_SETTINGS, 300.0, n, 0.02, tx.shear_targets(0.05, 6),
                             "implicit", 2, 1e-6)
        out[f"q_kpa_{n}"] = d["q_kpa"]
        out[f"eps_vol_{n}"] = d["eps_vol"]
        st = d["state"]  # under mpirun each rank's part of the cube
        out[f"u_{n}"] = set_rows(st, np.arange(st.n_particles), st.u)
        out[f"bytes_{n}"] = np.array([assembled_bytes(d["state"])])  # which path it took
    return out


if __name__ == "__main__":
    comm = MPI.COMM_WORLD
    a = answers()
    if comm.rank == 0:
        np.savez(sys.argv[1], size=comm.size, **a)
