"""Where the implicit matrix-free path's memory goes, per particle (docs/distributed.md).

    .venv/bin/python docs/probes/implicit_memory_probe.py [H_MM]

Builds the notch plate's node lattice at particle size H_MM (default 1 mm), its state, and
solves it once by the implicit solver (matrix-free above the size limit), printing the RSS and
its peak after each stage, the state's and the lattice's arrays per particle (largest first),
the numpy memory the solve holds when its first Krylov solve starts (by the line that
allocated it, tracemalloc) and the solve's peak over the state.
"""

from __future__ import annotations

import resource
import sys
import time
import tracemalloc

import numpy as np


def rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize()


def peak() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def arrays(obj, n: int) -> tuple[float, str]:
    items = sorted(((v.nbytes / n, k) for k, v in vars(obj).items() if isinstance(v, np.ndarray)),
                   reverse=True)
    return sum(b for b, _ in items), ", ".join(f"{k} {b:.0f}" for b, k in items[:10])


def main() -> None:
    from dlsm.geometry.scenes import notch_plate
    from verification.scenes import notch
    from verification.statics import solve_linear

    h = (float(sys.argv[1]) if len(sys.argv) > 1 else 1.0) * 1e-3
    scene = notch_plate()
    print(f"start: rss {rss() / 1e9:.2f} GB")
    t = time.perf_counter()
    st, cond = notch.notch_state(scene, h)
    n = st.n_particles
    print(f"lattice and state, {n} particles, {st.n_bonds} bonds: rss {rss() / 1e9:.2f} GB, "
          f"peak {peak() / 1e9:.2f} GB ({time.perf_counter() - t:.0f} s)")
    for name, obj in (("state", st), ("lattice", st.lattice)):
        total, top = arrays(obj, n)
        print(f"  {name} arrays {total:.0f} B/particle: {top}")
    from dlsm.solvers.implicit.linear_system import LinearSystem

    krylov = LinearSystem._krylov

    def itemized(self, ksp, rhs, x, guess, m, fresh):
        if tracemalloc.is_tracing():
            snap = tracemalloc.take_snapshot()
            tracemalloc.stop()
            sites: dict[str, int] = {}
            for s in snap.statistics("traceback"):  # by the innermost line of this project
                fr = next((f for f in reversed(s.traceback) if "dlsm/" in f.filename), s.traceback[-1])
                key = f"{fr.filename.split('dlsm/')[-1]}:{fr.lineno}"
                sites[key] = sites.get(key, 0) + s.size
            stats = sorted(sites.items(), key=lambda kv: -kv[1])
            held = sum(sites.values())
            print(f"  at the first Krylov solve: rss {rss() / 1e9:.2f} GB; numpy held by the solve "
                  f"{held / n:.0f} B/particle, largest:")
            for key, size in stats[:12]:
                print(f"    {size / n:6.0f} B/particle  {key}")
        return krylov(self, ksp, rhs, x, guess, m, fresh)

    LinearSystem._krylov = itemized
    r0 = rss()
    t = time.perf_counter()
    tracemalloc.start(12)
    solve_linear(st, cond, "implicit")
    print(f"solved: peak {peak() / 1e9:.2f} GB = {peak() / n:.0f} B/particle, "
          f"{(peak() - r0) / n:.0f} B/particle over the state ({time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    main()
