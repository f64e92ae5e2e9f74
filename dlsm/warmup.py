"""Compile the engine's numba kernels once, before anything is timed.

numba compiles a kernel on its first call (and caches it on disk, ``cache=True``), so the first
solve in a fresh checkout carries tens of seconds of compilation. Timed work (the verification
scenes' wall times, the cost-growth study, benchmarks) calls :func:`compile_kernels` first, so
that the figures it reports are the solves' own. It runs every path of the engine once on a
4 x 4 x 4 cube: explicit relaxation (linear elastic and Duncan-Chang), fracture, implicit
(direct and GMRES + GAMG) and a few dynamic steps.
"""

from __future__ import annotations

import contextlib
import io
import time
import warnings

import numpy as np
from dlsm.solvers.run import Increment


def compile_kernels() -> float:
    """Run the tiny cube through each solver path; returns the wall time it took (s)."""
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from dlsm.solvers import explicit, implicit
    from dlsm.state import EngineSettings, new_state
    from dlsm.material.models import DCMaterial, ElasticMaterial

    t0 = time.perf_counter()
    lat = cubic_box_lattice((4, 4, 4), 1.0e-3)

    def cube(material, **settings):
        st = new_state(lat, material, 2000.0, EngineSettings(**settings))
        cond = Conditions(lat)
        for a in range(3):
            cond.roller(measure.face_pair(a)[0], a)
        cond.pressure("x1", 1.0e5)
        return st, cond

    elastic = ElasticMaterial(1.0e8, 0.2)
    dc = DCMaterial(TABLE1["II"], DCSettings())
    one = [Increment(label="warm-up")]
    # the tiny runs only compile: their step-cap warnings are not the caller's
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        for mat, extra in ((elastic, {}), (dc, {}), (elastic, {"fracture": True, "un_star_m": 1e-9})):
            st, cond = cube(mat, **extra)
            explicit.quasi_static(st, cond, one, explicit.QuasiStaticSettings(tol=1e-2, max_steps=500),
                                  progress=False)
        for mat in (elastic, dc):
            for direct_below in (10**9, 0):  # the LU path and the GMRES + GAMG path
                st, cond = cube(mat)
                system = implicit.LinearSystem(implicit.LinearSystemSettings(direct_below=direct_below))
                try:
                    implicit.quasi_static(st, cond, one, implicit.ImplicitSettings(tol=1e-3),
                                          system=system, progress=False)
                finally:
                    system.close()
        st, cond = cube(elastic, chi=0.0)
        cond.apply(st)
        explicit.set_time_step(st)
        explicit.dynamic(st, cond, 20, progress=False)
    assert np.all(np.isfinite(st.u))
    return time.perf_counter() - t0
