"""MPI: ``mpirun -n 2`` gives the serial answer to solver tolerance."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

HERE = Path(__file__).parent


def _run(tmp_path, n):
    out = tmp_path / f"answers_{n}.npz"
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               PYTHONPATH=str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, str(HERE / "mpi" / "fem_answers.py"), str(out)]
    if n > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            pytest.skip("no mpirun")
        ver = subprocess.run([mpirun, "--version"], capture_output=True, text=True).stdout
        extra = ["--oversubscribe"]
        if "Open MPI) 4" in ver or "Open MPI) 3" in ver:
            extra.append("--allow-run-as-root")
        cmd = [mpirun, "-n", str(n), *extra, *cmd]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=150)
    assert r.returncode == 0, r.stderr[-3000:]
    return dict(np.load(out))


@pytest.mark.mpi
def test_mpi_two_ranks_match_serial(tmp_path):
    """CG stops at rtol 1e-12; a different partition changes the iterates, so agreement is to
    ~1e-9 relative (condition number ~1e3 times rtol), far below any discretisation error."""
    s = _run(tmp_path, 1)
    p = _run(tmp_path, 2)
    assert int(p["size"]) == 2
    for key in ("notch_root_sxx", "notch_line_u", "notch_line_sxx", "column_u"):
        scale = np.abs(s[key]).max()
        assert np.abs(p[key] - s[key]).max() < 1e-7 * scale, key
