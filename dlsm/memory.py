"""Returning freed memory to the system.

glibc keeps the freed blocks of medium-sized arrays (below its adaptive mmap threshold) in the
process's heap; after a lattice or a state is built from many temporaries that heap can hold
as much again as what was kept, which the peak RSS of the next stage then adds to. petsc4py
does not destroy an object of a parallel communicator when Python lets it go (its destroy is
collective): it waits for a collective garbage clean-up, so every distributed state's DMDA and
ghost vectors stayed (90 MB per rank for the 1e6 bench cube's half) until one is called. And
loading PETSc turns glibc's mmap of large blocks off (:func:`allow_mmap` turns it back on).
"""

from __future__ import annotations

import ctypes
import functools
import gc
import sys

import numpy as np

# builds of at least this many particles hand their freed heap back (smaller ones: not worth
# a garbage collection)
LARGE_BUILD_PARTICLES = 100_000


def release_freed(collective: bool = False, comm=None) -> None:
    """Collect garbage and hand the heap's free pages back to the system (glibc's malloc_trim;
    nothing elsewhere). Costs milliseconds: called after each large build. ``collective``: also
    destroy the PETSc objects Python has let go on ``comm`` (PETSc.garbage_cleanup; default
    COMM_WORLD; only where petsc4py is loaded): every rank of ``comm`` must then call it at the
    same point."""
    gc.collect()
    petsc = sys.modules.get("petsc4py.PETSc")
    if collective and petsc is not None and hasattr(petsc, "garbage_cleanup"):
        petsc.garbage_cleanup(comm)
        gc.collect()
    trim()


M_MMAP_MAX = -4  # glibc's mallopt parameter: how many blocks it may serve by mmap
GLIBC_MMAP_MAX = 65536  # glibc's default for it


@functools.cache
def _libc():
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return None


def allow_mmap() -> None:
    """Let glibc serve large blocks by mmap again (its default), so that a freed array goes
    back to the system at once. Debian's PETSc links SuperLU_DIST, whose library constructor
    sets M_MMAP_MAX to 0 as PETSc loads: from then on every freed temporary stays in the heap
    and a build's peak stays resident. Called once PETSc has loaded (:func:`load_petsc`)."""
    libc = _libc()
    if libc is not None and hasattr(libc, "mallopt"):
        libc.mallopt(M_MMAP_MAX, GLIBC_MMAP_MAX)


@functools.cache
def load_petsc():
    """petsc4py.PETSc, with glibc's mmap of large blocks allowed again (:func:`allow_mmap`) the
    first time (the library constructors run once, when PETSc loads)."""
    from petsc4py import PETSc

    allow_mmap()
    return PETSc


def trim() -> None:
    """Hand the heap's free pages back to the system (glibc's malloc_trim; nothing elsewhere):
    the freed blocks below glibc's mmap threshold, and any block freed while mmap was off
    (:func:`allow_mmap`), stay resident until this is called."""
    libc = _libc()
    if libc is not None and hasattr(libc, "malloc_trim"):
        libc.malloc_trim(0)


def assign(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[...] = src, writing only the rows that differ: a page of zeros nobody has written
    is not resident (reading it maps none), so a large lattice's zero fields (velocities,
    prescribed velocities, most external forces) cost no memory until they hold something."""
    src = np.broadcast_to(src, dst.shape)
    differ = dst != src
    if differ.ndim > 1:
        differ = differ.reshape(differ.shape[0], -1).any(axis=1)
    rows = np.flatnonzero(differ)
    dst[rows] = src[rows]


def process_status(key: str) -> int:
    """A size field of this process's /proc/self/status in bytes ("VmRSS": resident now,
    "VmHWM": the peak so far); 0 where the system has none (not Linux)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0
