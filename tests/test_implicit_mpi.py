"""MPI: the triaxial scene's implicit runs under ``mpirun -n 2`` (each rank builds and solves
its part of the cube, dlsm.layout.box_part) give the serial answer to solver tolerance."""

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
    ImplicitSettings.predictor_rtol: the mean tangent moves by that much): q and eps_vol within
    1e-3 (measured 2-3e-4), 100 times below the lattice's discretisation error (~1e-1 of q at
    these n) and far below what a wrong row split would give (O(1)). The displacement field
    itself is looser: near failure at nu 0.49 (E_t a few % of E_i, K/G ~ 50) the tangent is
    ill-conditioned, and the Krylov tolerance's freedom shows in the displacement pattern
    (measured 1.7e-2 / 3.1e-2 of the largest |u| at n = 8 / 10, with q equal to 3e-4): 5e-2."""
    script = HERE / "mpi" / "implicit_answers.py"
    s = mpi_answers(1, script)
    p = mpi_answers(2, script)
    assert int(p["size"]) == 2
    # both solver paths: the 8^3 cube assembled, the 10^3 cube matrix-free
    assert s["bytes_8"][0] < MATRIX_FREE_ABOVE_BYTES < s["bytes_10"][0]
    for n in (8, 10):
        for key in (f"q_kpa_{n}", f"eps_vol_{n}", f"u_{n}"):
            # strains against the axial strain of the run (5 %, implicit_answers.py): at nu
            # near 0.49 eps_vol = eps_a (1 - 2 nu) is itself nearly zero
            scale = 0.05 if key.startswith("eps_vol") else np.abs(s[key]).max()
            assert scale > 0
            err = np.abs(p[key] - s[key]).max() / scale
            assert err < (5e-2 if key.startswith("u_") else 1e-3), (key, err)
