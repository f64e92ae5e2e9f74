"""The largest implicit solve of this machine (docs/distributed.md, implicit memory).

    .venv/bin/python docs/probes/implicit_box_probe.py N [BOUNDARY]

An N^3 box of the 18-neighbour lattice (1 cm particles, BOUNDARY "paper" by default or
"cells"), linear elastic (E 30 GPa, nu 0.2), rollers on x0, y0, z0 and 1 MPa on x1, solved by
the implicit driver in one increment (matrix-free, the two-level multigrid). Prints the peak RSS
after the build and after the solve (total and per particle), the wall time, the Krylov
iterations and the apparent modulus of the loaded face (it must be the input's, 30 GPa, to the
lattice's bulk calibration).
"""

from __future__ import annotations

import sys
import time

import numpy as np


def peak() -> int:
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmHWM"))


def main() -> None:
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.models import ElasticMaterial
    from dlsm.solvers import implicit as im
    from dlsm.solvers.run import Increment
    from dlsm.state import EngineSettings, new_state

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    boundary = sys.argv[2] if len(sys.argv) > 2 else "paper"
    h, p = 0.01, 1.0e6
    t = time.perf_counter()
    lat = cubic_box_lattice((n, n, n), h, boundary)
    st = new_state(lat, ElasticMaterial(30.0e9, 0.2), 2000.0, EngineSettings())
    cond = Conditions(lat)
    for a in range(3):
        cond.roller(measure.face_pair(a)[0], a)
    cond.pressure("x1", p)
    cond.apply(st)
    N = st.n_particles
    print(f"{N} particles, {st.n_bonds} bonds: built in {time.perf_counter() - t:.0f} s, "
          f"peak {peak() / 1e9:.2f} GB = {peak() / N:.0f} B/particle", flush=True)
    t = time.perf_counter()
    stats = im.ImplicitStats()
    hist = im.quasi_static(st, cond, [Increment(label="load")], im.ImplicitSettings(tol=1e-5),
                           progress=False, stats=stats)
    length = h * (n - 1) if boundary == "cells" else h * n  # node span or cell span
    e_app = -p * length / float(np.mean(st.u[lat.sets["x1"], 0]))
    print(f"solved in {time.perf_counter() - t:.0f} s ({stats.dofs} unknowns, {stats.iterations} "
          f"Krylov iterations, converged {all(hist.converged)}): peak {peak() / 1e9:.2f} GB = "
          f"{peak() / N:.0f} B/particle; apparent modulus {e_app / 1e9:.4g} GPa")


if __name__ == "__main__":
    main()
