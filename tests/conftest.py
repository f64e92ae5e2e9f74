"""Shared fixtures."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent


def pytest_configure(config):
    """Under pytest-xdist (``make test``: one worker per core) each worker runs the kernels on
    one numba thread: two workers of two threads each oversubscribe the two cores, and a
    parallel kernel then waits on a descheduled thread. (NUMBA_NUM_THREADS itself cannot change
    here, for the worker's subprocesses: numba rereads it at every compilation.)"""
    if hasattr(config, "workerinput"):
        import numba

        numba.set_num_threads(1)


def mpirun_prefix(n: int) -> tuple[list[str], dict]:
    """(``mpirun -n n`` with the flags this Open MPI needs, the environment: one numba thread
    per rank, root allowed); skips the test if there is no mpirun."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               NUMBA_NUM_THREADS="1",
               PYTHONPATH=str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.skip("no mpirun")
    ver = subprocess.run([mpirun, "--version"], capture_output=True, text=True).stdout
    extra = ["--oversubscribe"]
    if "Open MPI) 4" in ver or "Open MPI) 3" in ver:
        extra.append("--allow-run-as-root")
    return [mpirun, "-n", str(n), *extra], env


def run_answers(folder: Path, n: int, script: Path, *args: str) -> dict:
    """An answers script (tests/mpi/) run serially (n = 1) or under ``mpirun -n n``, with
    ``args`` after its output path in ``folder``; the npz it writes on rank 0, as a dict.
    Skips if there is no mpirun."""
    out = folder / f"{script.stem}_{n}{''.join('_' + a for a in args)}.npz"
    cmd = [sys.executable, str(script), str(out), *args]
    prefix, env = mpirun_prefix(n)
    if n > 1:
        cmd = prefix + cmd
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return dict(np.load(out))


@pytest.fixture
def mpi_answers(tmp_path):
    """run(n, script, *args): :func:`run_answers` into the test's own folder."""

    def run(n: int, script: Path, *args: str) -> dict:
        return run_answers(tmp_path, n, script, *args)

    return run
