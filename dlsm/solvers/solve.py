"""One entry point for a quasi-static run by either solver (``--solver explicit|implicit``)."""

from __future__ import annotations

from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.layout import SERIAL, mpi_size
from dlsm.solvers import explicit, implicit
from dlsm.solvers.run import History, Increment
from dlsm.state import State

SOLVERS = ("explicit", "implicit")


def solve(st: State, cond: Conditions, increments: list[Increment], solver: str, *,
          explicit_settings: explicit.QuasiStaticSettings | None = None,
          implicit_settings: implicit.ImplicitSettings | None = None,
          measure_sets: list[str] | None = None, progress: bool = True,
          stats: implicit.ImplicitStats | None = None,
          system: implicit.LinearSystem | None = None, checkpoint_path=None,
          checkpoint_every_steps: int = 0, resume: bool = False) -> History:
    """Run ``increments`` on ``st`` under ``cond`` to equilibrium with ``solver``: the damped
    explicit relaxation (:func:`dlsm.solvers.explicit.quasi_static`, with
    ``explicit_settings``; default: QuasiStaticSettings with the lattice's loading ramp) or the
    implicit tangent solves (:func:`dlsm.solvers.implicit.quasi_static`, with
    ``implicit_settings``, ``stats`` and ``system``). Checkpoint arguments go to either driver.
    An unknown solver is refused (InputError, one line). Under mpirun a serial state is solved
    by parts, one per rank (:func:`dlsm.solvers.distributed.solve_cut`), and every rank's
    ``st`` holds the answer afterwards."""
    ck = dict(checkpoint_path=checkpoint_path, checkpoint_every_steps=checkpoint_every_steps,
              resume=resume)
    if solver not in SOLVERS:
        raise InputError(f"unknown solver {solver!r} (one of {', '.join(SOLVERS)})")
    if mpi_size() > 1 and st.layout is SERIAL and system is None:
        # under mpirun a whole state (every rank holds it, as a scene or problem builds it) is
        # solved by parts, each rank its own (dlsm.solvers.distributed)
        from dlsm.solvers import distributed

        return distributed.solve_cut(st, cond, lambda s, c: solve(
            s, c, increments, solver, explicit_settings=explicit_settings,
            implicit_settings=implicit_settings, measure_sets=measure_sets, progress=progress,
            stats=stats, **ck))
    if solver == "explicit":
        qs = explicit_settings or explicit.QuasiStaticSettings(
            ramp_steps=explicit.ramp_for(st.lattice))
        return explicit.quasi_static(st, cond, increments, qs, measure_sets=measure_sets,
                                     progress=progress, **ck)
    if solver == "implicit":
        return implicit.quasi_static(st, cond, increments,
                                     implicit_settings or implicit.ImplicitSettings(),
                                     measure_sets=measure_sets, progress=progress, stats=stats,
                                     system=system, **ck)
