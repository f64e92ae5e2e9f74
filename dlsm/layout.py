"""Where a state lives: the whole lattice in one process (:data:`SERIAL`), or one MPI rank's
part of it (dlsm.solvers.distributed.Ranks). The explicit driver calls these hooks after every
step and for its reductions, so the same driver runs either layout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Serial:
    """One process holds every particle: nothing to exchange, reductions are the values."""

    owned: np.ndarray | None = None  # None: every particle is this process's

    def after_step(self, st) -> None:
        """Nothing: no other process holds copies of these particles."""

    def sum(self, x: float) -> float:
        return x

    def min(self, x: float) -> float:
        return x


SERIAL = Serial()
