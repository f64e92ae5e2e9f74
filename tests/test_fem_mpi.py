"""MPI: ``mpirun -n 2`` gives the serial answer to solver tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

HERE = Path(__file__).parent


@pytest.mark.mpi
def test_mpi_two_ranks_match_serial(mpi_answers):
    """CG stops at rtol 1e-12; a different partition changes the iterates, so agreement is to
    ~1e-9 relative (condition number ~1e3 times rtol), far below any discretisation error."""
    s = mpi_answers(1, HERE / "mpi" / "fem_answers.py")
    p = mpi_answers(2, HERE / "mpi" / "fem_answers.py")
    assert int(p["size"]) == 2
    for key in ("notch_root_sxx", "notch_line_u", "notch_line_sxx", "column_u"):
        scale = np.abs(s[key]).max()
        assert np.abs(p[key] - s[key]).max() < 1e-7 * scale, key
