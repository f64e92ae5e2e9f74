"""DC-DLSM: the distinct lattice spring model with the Duncan-Chang model fitted from triaxial curves.

Sign convention: the material layer (``dlsm.material``) works in geomechanics signs (compression
positive, kPa); the solvers work in SI and mechanics signs (tension positive, Pa). The conversion
happens in one place, :func:`dlsm.material.duncan_chang.principal_material_kpa_sym`.
"""

import hashlib
import os
from pathlib import Path

__version__ = "0.1.0"

# numba's on-disk cache is keyed by each file's own time stamp, so a kernel cached before an
# edit of a function it calls in another file would be reused unchanged. Every file that holds
# numba functions therefore keys one cache folder (NUMBA_CACHE_DIR, read when a function is
# decorated: set before any of them is imported), unless the caller chose a folder.
_JIT_SOURCES = ("kernels/__init__.py", "kernels/step.py", "kernels/assembly.py",
                "kernels/diagnostics.py", "springs.py", "material/duncan_chang.py",
                "material/driver.py", "geometry/raster.py", "bonds.py")


def _numba_cache_dir() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for name in _JIT_SOURCES:
        digest.update((here / name).read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dlsm" / "numba"
    return str(base / digest.hexdigest()[:16])


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
    try:  # numba already imported: its config was read, set it there too
        import sys

        if "numba" in sys.modules:
            sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
    except AttributeError:
        pass
