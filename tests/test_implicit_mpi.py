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
    """Two ranks aggregate differently (other Krylov iterates), so the answers agree to the
    order of the loosest solver tolerance, the trapezoidal predictor's Krylov rtol (1e-4,
    ImplicitSettings.predictor_rtol: the mean tangent moves by that much): measured 8e-5 of the
    largest displacement, 5e-6 of the largest q. The bound, 1e-3, is 100 times below the
    lattice's discretisation error (~1e-1 of q at these n) and far below what a wrong row
    split would give (O(1))."""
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
            assert err < 1e-3, (key, err)
