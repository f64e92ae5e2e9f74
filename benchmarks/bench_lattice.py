"""Time to build DLSM lattices of about 1e4, 1e5 and 1e6 particles (prints figures, asserts none).

Two builders: ``cubic_box_lattice`` (the box, no geometry) and ``build_lattice`` clipping the
regular lattice by the triaxial cube's gmsh tet mesh (rasterisation, face sets by nearest
surface samples). Target (issue 3): 1e6 particles in < 60 s, cost growing no faster than
N log N: the printed "t / (N log N)" column should not grow with N.

Run: .venv/bin/python -m benchmarks.bench_lattice
"""

from __future__ import annotations

import math
import time


def main() -> None:
    from dlsm.geometry.scenes import triaxial_cube
    from dlsm.lattice import build_lattice, cubic_box_lattice

    side = 1.0
    mesh = triaxial_cube(side_m=side, mesh_size_m=side / 6)
    build_lattice(mesh, side / 10)  # numba compilation, not timed
    print(f"{'builder':<22}{'N':>10}{'bonds':>11}{'t [s]':>9}{'t/(N log N) [ns]':>18}")
    for n in (22, 46, 100):  # 1.06e4, 9.7e4, 1e6 particles
        t0 = time.perf_counter()
        lat = cubic_box_lattice((n, n, n), side / n)
        t_box = time.perf_counter() - t0
        t0 = time.perf_counter()
        lat2 = build_lattice(mesh, side / n)
        t_scene = time.perf_counter() - t0
        for name, lt, t in (("cubic_box_lattice", lat, t_box), ("build_lattice(cube)", lat2, t_scene)):
            N = lt.n_particles
            print(f"{name:<22}{N:>10}{lt.n_bonds:>11}{t:>9.2f}{1e9 * t / (N * math.log(N)):>18.1f}")


if __name__ == "__main__":
    main()
