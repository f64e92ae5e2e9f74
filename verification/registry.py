"""The scenes of the verification suite, in the order the suite runs them."""

from __future__ import annotations

import importlib
from types import ModuleType

# name -> module under verification.scenes
SCENES: dict[str, str] = {
    "patch": "patch",
    "notch": "notch",
    "triaxial": "triaxial",
    "large-triaxial": "large_triaxial",
    "notched-tension": "notched_tension",
    "dam-settlement": "dam_settlement",
    "dam-seismic": "dam_seismic",
}


def available() -> dict[str, ModuleType]:
    """Scene name -> module, for the scenes whose module exists."""
    out = {}
    for name, mod in SCENES.items():
        try:
            out[name] = importlib.import_module(f"verification.scenes.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"verification.scenes.{mod}":
                raise
    return out
