"""One static solve of a DLSM state by the chosen solver (``--solver explicit|implicit``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlsm.conditions import Conditions
from dlsm.solvers import explicit, implicit
from dlsm.solvers.run import Increment
from dlsm.solvers.solve import solve
from dlsm.state import State


@dataclass
class StaticResult:
    steps: int  # explicit time steps, or implicit solves
    converged: bool
    reaction: dict[str, np.ndarray]  # measured set -> support reaction (N, 3)


def solve_linear(st: State, cond: Conditions, solver: str, measure_sets: list[str] = (),
                 tol: float = 1e-5, *, checkpoint_path=None, checkpoint_every_steps: int = 0,
                 resume: bool = False) -> StaticResult:
    """Apply every load at full factor and solve for static equilibrium (linear elastic).

    checkpoint_path, checkpoint_every_steps, resume: passed to the solver's ``quasi_static``
    (:func:`dlsm.solvers.explicit.quasi_static`, :func:`dlsm.solvers.implicit.quasi_static`;
    a scene passes ``**ctx.checkpoint(tag)``, with a tag of its own per solver). The implicit
    solver checkpoints after its one increment and ignores checkpoint_every_steps."""
    hist = solve(st, cond, [Increment(label="load")], solver,
                 explicit_settings=explicit.QuasiStaticSettings(tol=tol, max_steps=200_000),
                 implicit_settings=implicit.ImplicitSettings(tol=tol),
                 measure_sets=list(measure_sets), checkpoint_path=checkpoint_path,
                 checkpoint_every_steps=checkpoint_every_steps, resume=resume)
    return StaticResult(steps=int(sum(hist.steps)), converged=all(hist.converged),
                        reaction={k: np.asarray(v[-1]) for k, v in hist.reaction.items()})
