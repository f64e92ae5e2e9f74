"""The implicit matrix-free path's peak memory and time on the notch plate (docs/distributed.md).

    .venv/bin/python docs/probes/implicit_peak_probe.py [H_MM]

Builds the notch plate's node lattice at particle size H_MM (default 1 mm) and its state,
solves it once by the implicit solver and prints the solve's and the Krylov part's seconds, the
Krylov iterations, the peak RSS (bytes and per particle, the interpreter included) and the
largest displacement. Unlike implicit_memory_probe.py it traces nothing, so its times are the
solver's own.
"""

from __future__ import annotations

import sys
import time


def peak() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def main() -> None:
    from dlsm.geometry.scenes import notch_plate
    from dlsm.solvers.implicit.linear_system import LinearSystem
    from verification.scenes import notch
    from verification.statics import solve_linear

    h = (float(sys.argv[1]) if len(sys.argv) > 1 else 1.0) * 1e-3
    its, krylov_s = [], []
    krylov = LinearSystem._krylov

    def timed(self, *args, **kwargs):
        t = time.perf_counter()
        n = krylov(self, *args, **kwargs)
        krylov_s.append(time.perf_counter() - t)
        its.append(n)
        return n

    LinearSystem._krylov = timed
    st, cond = notch.notch_state(notch_plate(), h)
    n = st.n_particles
    build = peak()
    t = time.perf_counter()
    solve_linear(st, cond, "implicit")
    print(f"notch {h * 1e3:g} mm, {n} particles: solve {time.perf_counter() - t:.1f} s, "
          f"Krylov {sum(krylov_s):.1f} s, iterations {its}; peak {peak() / 1e9:.2f} GB = "
          f"{peak() / n:.0f} B/particle (build {build / 1e9:.2f} GB); "
          f"largest |u| {abs(st.u).max():.6e} m")


if __name__ == "__main__":
    main()
