"""MPI: the implicit DLSM solver under ``mpirun -n 2`` (rows split between the ranks, the lattice
state replicated) gives the serial answer to solver tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlsm.solvers.implicit import MATRIX_FREE_ABOVE_BYTES

HERE = Path(__file__).parent


@pytest.mark.mpi
def test_implicit_two_ranks_match_serial(mpi_answers):
    """Each increment's GMRES stops at a relative residual below the relaxation tolerance
    (1e-6 here); two ranks aggregate differently (other iterates), so the answers agree to
    about that tolerance times K's condition growth over the increments: 1e-5 of the largest
    value (measured: 4e-9 on u, 2e-10 on q), far below the lattice's discretisation error
    (~1e-2)."""
    script = HERE / "mpi" / "implicit_answers.py"
    s = mpi_answers(1, script)
    p = mpi_answers(2, script)
    assert int(p["size"]) == 2
    # both solver paths: the 8^3 cube assembled, the 10^3 cube matrix-free
    assert s["bytes_8"][0] < MATRIX_FREE_ABOVE_BYTES < s["bytes_10"][0]
    for n in (8, 10):
        for key in (f"q_kpa_{n}", f"eps_vol_{n}", f"u_{n}"):
            scale = np.abs(s[key]).max()
            assert scale > 0
            err = np.abs(p[key] - s[key]).max() / scale
            assert err < 1e-5, (key, err)
