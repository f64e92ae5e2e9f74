"""Re-read a notch run's DLSM line against the FEM reference refined along the monitoring line
(docs/measurements.md, "the notch at full").

    .venv/bin/python docs/probes/notch_reference_probe.py RESULTS_DIR [--fem-mm 1 0.5 0.25]

RESULTS_DIR: a notch scene's output folder (results/notch/LEVEL), whose notch_line*.csv hold
each lattice's rows (size_m, y_m, dlsm_sxx_pa). For each FEM size (P2, notch and line mesh of
that size, verification/scenes/notch.py's reference) the probe samples sigma_xx at every row and
prints, per solver and particle size, the largest error over the line and the root's, against
the finest FEM, and the observed orders (verification.convergence.observed_order); also the
FEM sizes' own line and root differences from the finest.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from verification.convergence import observed_order


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path)
    p.add_argument("--fem-mm", type=float, nargs="+", default=[1.0, 0.5, 0.25])
    args = p.parse_args()
    from reference_fem.api import solve_notch_plate

    rows = []  # (solver, size, y, sxx)
    for name, solver in (("notch_line.csv", "explicit"), ("notch_line_implicit.csv", "implicit")):
        f = args.results / name
        if not f.is_file():
            continue
        d = np.genfromtxt(f, delimiter=",", names=True)
        for h in np.unique(d["size_m"]):
            m = d["size_m"] == h
            rows.append((solver, float(h), d["y_m"][m], d["dlsm_sxx_pa"][m]))
    pts = np.concatenate([np.column_stack([np.full(y.size, 0.1), y, np.full(y.size, 0.005)])
                          for _, _, y, _ in rows])
    fem = {}
    for hmm in args.fem_mm:
        hn = hmm * 1e-3
        sol = solve_notch_plate(notch_mesh_size_m=hn, line_mesh_size_m=hn, sample_points_m=pts)
        fem[hmm] = sol.extra["points_sxx_pa"]
        print(f"FEM {hmm:g} mm: {sol.dofs} dofs, root {sol.extra['root_sxx_pa']:.6g} Pa", flush=True)
    ref = fem[min(args.fem_mm)]
    for hmm, f in sorted(fem.items(), reverse=True):
        print(f"FEM {hmm:g} mm against the finest: line max {100 * np.max(np.abs(f - ref)) / np.max(np.abs(ref)):.3f} %")
    off = np.cumsum([0] + [y.size for _, _, y, _ in rows])
    table: dict[str, list] = {}
    for k, (solver, h, y, sxx) in enumerate(rows):
        f = ref[off[k]:off[k + 1]]
        e_max = float(np.max(np.abs(sxx - f)) / np.max(np.abs(f)))
        e_root = float(abs(sxx[-1] - f[-1]) / abs(f[-1]))
        table.setdefault(solver, []).append((h, e_max, e_root))
        print(f"{solver:<9} h = {h * 1e3:6.4g} mm: line max {100 * e_max:.3f} % "
              f"(at y = {1e3 * y[int(np.argmax(np.abs(sxx - f)))]:.1f} mm), root {100 * e_root:.3f} %")
    for solver, t in table.items():
        h, em, er = (np.array(c) for c in zip(*t))
        print(f"{solver}: observed order, line max {observed_order(h, em):.2f}, root {observed_order(h, er):.2f}")


if __name__ == "__main__":
    main()
