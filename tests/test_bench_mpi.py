"""``mpirun -n 2 dlsm bench --json``: one JSON line from rank 0 with the ranks and the largest
peak RSS over them (the contract of the distributed-lattice issue's memory bench)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

KEYS = {"particles", "bonds", "threads", "dc_step_bond_updates_per_s", "ranks",
        "peak_rss_bytes_per_rank"}


@pytest.mark.mpi
def test_bench_json_under_two_ranks():
    """Rank 0 alone prints; ``ranks`` is the communicator's size; the peak RSS is in bytes: a
    Python process with numpy, numba and the lattice holds well over 50 MB (a KiB figure read as
    bytes would be about 2e5)."""
    from conftest import mpirun_prefix

    prefix, env = mpirun_prefix(2)
    dlsm = Path(sys.executable).with_name("dlsm")
    r = subprocess.run([*prefix, str(dlsm), "bench", "--particles", "1000",
                        "--steps", "1", "--json"], env=env, capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stdout
    res = json.loads(lines[0])
    assert KEYS <= set(res)
    assert res["ranks"] == 2 and res["threads"] == 1
    assert 5e7 < res["peak_rss_bytes_per_rank"] < 2**34
