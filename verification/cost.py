"""Cost growth: DLSM time per step and time to solution against particle count.

Time per step: the full DC-DLSM step of ``dlsm bench`` on cubes of 10^3 to 10^6 particles.
Time to solution: the patch scene's static solves (explicit relaxation and implicit), read from
its saved convergence rows. Both fitted with a power law t ~ N^p. Writes
``results/cost/LEVEL/cost.json`` and ``cost.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dlsm.io import write_summary
from verification.convergence import observed_order

SIZES = {"test": (1_000, 8_000), "quick": (1_000, 10_000, 100_000, 1_000_000),
         "full": (1_000, 10_000, 100_000, 1_000_000)}


def run_cost(level: str, results: Path) -> Path:
    """Measure, plot and save; returns the JSON path."""
    import sys

    from dlsm.bench import bench
    from verification.plots import line_plot

    out = results / "cost" / level
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in SIZES[level]:
        sys.stderr.write(f"[cost] DC-DLSM step on ~{n} particles\n")
        r = bench(n, steps=5)
        rows.append({"particles": r["particles"], "bonds": r["bonds"], "step_s": r["dc_step_s"],
                     "bond_updates_per_s": r["dc_step_bond_updates_per_s"]})
    solve = {}
    patch = results / "patch" / level / "summary.json"
    if patch.is_file():
        for row in json.loads(patch.read_text()).get("convergence", []):
            solve.setdefault(row["method"], []).append((row["particles"], row["wall_s"]))
    N = np.array([r["particles"] for r in rows], float)
    T = np.array([r["step_s"] for r in rows])
    data = {"step": rows, "step_exponent": observed_order(N, T), "solve": {}, "threads": None}
    series = [{"x": N, "y": T, "fmt": "o-", "label": f"DC-DLSM step (N^{data['step_exponent']:.2f})"}]
    for method, pts in solve.items():
        n_, t_ = np.array(pts, float).T
        p = observed_order(n_, t_)
        data["solve"][method] = {"particles": n_.tolist(), "wall_s": t_.tolist(), "exponent": p}
        series.append({"x": n_, "y": t_, "fmt": "s--", "label": f"patch time to solution, {method} (N^{p:.2f})"})
    import numba

    data["threads"] = int(numba.get_num_threads())
    line_plot(out / "cost.png", series, "particles", "wall time (s)",
              "DLSM cost growth", logx=True, logy=True)
    return write_summary(out / "cost.json", data)
