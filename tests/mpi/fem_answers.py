"""Solve small FEM references and write their answers (npz) on rank 0: run serially and under
``mpirun -n 2`` by tests/test_fem_mpi.py, which compares the two."""

from __future__ import annotations

import sys

import numpy as np
from mpi4py import MPI


def answers(comm) -> dict[str, np.ndarray]:
    from reference_fem.api import solve_notch_plate
    from reference_fem.elastic import Fixed, SolverSettings
    from reference_fem.mesh import structured_box
    from dlsm.material.models import ElasticMaterial
    from reference_fem.staged import solve_staged

    out = {}
    sol = solve_notch_plate(0.008, 0.002, degree=2, comm=comm, settings=SolverSettings(method="cg", rtol=1e-12))
    out["notch_root_sxx"] = np.array([sol.extra["root_sxx_pa"]])
    out["notch_line_u"] = sol.lines["monitor"]["u_m"]
    out["notch_line_sxx"] = sol.extra["line_sxx_pa"]
    s = structured_box((1.0, 1.0, 10.0), (2, 2, 20), layers=10, name="column")
    fixed = [Fixed("z0"), Fixed("x0", (0,)), Fixed("x1", (0,)), Fixed("y0", (1,)), Fixed("y1", (1,))]
    res = solve_staged(s, [[f"layer_{i}"] for i in range(1, 11)], ElasticMaterial(50e6, 0.3), 2000.0, fixed,
                       degree=2, n_line=41, solver=SolverSettings(method="cg", rtol=1e-12))
    out["column_u"] = np.nan_to_num(res.lines["axis"]["u_m"], nan=-1.0)
    return out


if __name__ == "__main__":
    comm = MPI.COMM_WORLD
    a = answers(comm)
    if comm.rank == 0:
        np.savez(sys.argv[1], size=comm.size, **a)
