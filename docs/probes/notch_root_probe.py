"""The implicit notch near its root, row by row, against a line-refined FEM (docs/measurements.md,
"Cut fractions from the surface, and what limits the root").

    .venv/bin/python docs/probes/notch_root_probe.py [--sizes 2 1 0.5] [--fem-mm 0.25]

For each particle size (mm) the notch plate's node lattice is solved once by the implicit
solver; printed: the relative sigma_xx error of the rows one and two sizes under the root
(node rows), of the root particle's own stress against the FEM at its tributary centroid, and
of the root's surface value as the scene reads it (verification/scenes/notch.py, linear
extrapolation of the last two rows). The FEM: P2, notch and line mesh of --fem-mm.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from dlsm import measure
    from dlsm.geometry.scenes import notch_plate
    from reference_fem.api import solve_notch_plate
    from verification.scenes import notch
    from verification.statics import solve_linear

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=float, nargs="+", default=[2.0, 1.0, 0.5])
    p.add_argument("--fem-mm", type=float, default=0.25)
    args = p.parse_args()
    scene = notch_plate()
    x, z, top = 0.1, 0.005, float(np.max(scene.lines["monitor"][:, 1]))
    found = []
    for hmm in args.sizes:
        h = hmm * 1e-3
        st, cond = notch.notch_state(scene, h)
        solve_linear(st, cond, "implicit")
        lat = st.lattice
        idx = lat.sets["monitor"]
        row = np.round(lat.x0[idx, 1] / (0.5 * h)).astype(np.int64)
        rows = np.unique(row)[-3:]  # two under the root, the root's
        yc = measure.tributary_centroid(lat)[idx, 1]
        ys = np.array([np.mean(yc[row == r]) for r in rows])
        sxx = np.array([np.mean(st.stress[idx[row == r], 0]) for r in rows])
        surf = measure.surface_extrapolation(ys[-1], sxx[-1], ys[-2], sxx[-2], top)
        found.append((hmm, ys, sxx, surf))
        del st, cond
    pts = np.array([[x, y, z] for _, ys, _, _ in found for y in (*ys, top)])
    hf = args.fem_mm * 1e-3
    fem = solve_notch_plate(notch_mesh_size_m=hf, line_mesh_size_m=hf,
                            sample_points_m=pts).extra["points_sxx_pa"].reshape(len(found), 4)
    print("h (mm) | row 80-2h | row 80-h | root particle at its centroid | root surface value")
    for (hmm, ys, sxx, surf), f in zip(found, fem):
        e = 100 * (np.append(sxx, surf) - f) / f
        print(f"{hmm:g} | {e[0]:+.2f} % | {e[1]:+.2f} % | {e[2]:+.2f} % (centroid "
              f"{1e3 * (top - ys[2]) / hmm:.3f} h under) | {e[3]:+.2f} %")


if __name__ == "__main__":
    main()
