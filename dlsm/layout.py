"""Where a state lives: the whole lattice in one process (:data:`SERIAL`), or one MPI rank's
part of it (dlsm.solvers.distributed.Ranks). The engine calls ``sync`` after every step and
every tangent update (the owners' particle fields to the other processes' copies) and the
reductions for its sums and minima, so the same driver runs either layout."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np


def launched_by_mpirun() -> bool:
    """Whether an MPI launcher started this process (Open MPI, MPICH/Hydra or Slurm's PMI)."""
    return any(k in os.environ for k in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"))


def mpi_rank_and_size() -> tuple[int, int]:
    """(this process's MPI rank, the number of ranks): (0, 1) without a launcher."""
    if not launched_by_mpirun():
        return 0, 1
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank, MPI.COMM_WORLD.size


def mpi_size() -> int:
    """The number of MPI ranks this process runs among (1 without a launcher)."""
    return mpi_rank_and_size()[1]


@dataclass(frozen=True)
class Serial:
    """One process holds every particle: nothing to exchange, reductions are the values."""

    owned: np.ndarray | None = None  # None: every particle is this process's
    root: bool = True  # the process that reports (progress bar, warnings)

    def sync(self, st) -> None:
        """Nothing: no other process holds copies of these particles."""

    def sum(self, x):
        """A number or an array, summed over the processes."""
        return x

    def min(self, x: float) -> float:
        return x

    def max(self, x: float) -> float:
        return x

    def choose_bonds(self, st, idx: np.ndarray, over: np.ndarray,
                     band: float) -> tuple[np.ndarray, int]:
        """The implicit driver's breakage event: of the overloaded bonds ``idx`` (u_n / u_n*
        ``over``), the most overloaded (ties: the lowest bond index), or with ``band`` > 0
        every one within the band of the largest; (chosen bonds, how many)."""
        if idx.size == 0:
            return idx, 0
        if band > 0.0:
            sel = idx[over >= (1.0 - band) * over.max()]
        else:
            sel = idx[[int(np.argmax(over))]]  # argmax: the first of equal values
        return sel, int(sel.size)

    def broken_bonds(self, st) -> int:
        """How many bonds are broken (each counted once over the processes)."""
        return st.n_broken()

    def first_message(self, msg: str | None) -> str | None:
        """The first process's ``msg`` that is not None (every process gets it), or None:
        a failure that one process finds is raised by all, none left in a collective."""
        return msg

    def nearest(self, x0: np.ndarray, xyz) -> np.ndarray:
        """The index (1,) of the particle of positions ``x0`` nearest to ``xyz`` (of equal
        distances the lowest)."""
        return np.array([int(np.argmin(np.linalg.norm(x0 - np.asarray(xyz, dtype=float), axis=1)))])

    def checkpoint_file(self, path):
        """The file this process checkpoints to, for a run's checkpoint ``path``: the path."""
        return path


SERIAL = Serial()


def owned(st) -> np.ndarray:
    """(N,) bool the particles of state ``st`` that this process owns (all in one process)."""
    own = st.layout.owned
    return np.ones(st.n_particles, dtype=bool) if own is None else own


def global_sizes(st) -> tuple[int, int]:
    """(particles, bonds) of state ``st`` over the processes, each counted by its owner (a
    bond by its first particle's)."""
    own = owned(st)
    lay = st.layout
    return (int(lay.sum(float(np.count_nonzero(own)))),
            int(lay.sum(float(np.count_nonzero(own[st.bond_i])))))
