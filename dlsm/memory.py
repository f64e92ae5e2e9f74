"""Returning freed memory to the system.

glibc keeps the freed blocks of medium-sized arrays (below its adaptive mmap threshold) in the
process's heap; after a lattice or a state is built from many temporaries that heap can hold
as much again as what was kept, which the peak RSS of the next stage then adds to.
"""

from __future__ import annotations

import ctypes
import gc

# builds of at least this many particles hand their freed heap back (smaller ones: not worth
# a garbage collection)
LARGE_BUILD_PARTICLES = 100_000


def release_freed() -> None:
    """Collect garbage and hand the heap's free pages back to the system (glibc's malloc_trim;
    nothing elsewhere). Costs milliseconds: called after each large build."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass
