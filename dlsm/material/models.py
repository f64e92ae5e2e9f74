"""The materials a DLSM state or an FEM reference is built with, defined once.

Both :mod:`dlsm` and :mod:`reference_fem` take these: a linear elastic material (E, nu) or a
Duncan-Chang material (the eight parameters of :class:`DCParams` and the evaluation settings
of :class:`DCSettings`). SI units: E in Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlsm.errors import InputError
from dlsm.material.duncan_chang import DCParams, DCSettings


@dataclass(frozen=True)
class ElasticMaterial:
    """Linear elastic: constant Young's modulus E_pa (Pa) and Poisson ratio nu (-1 < nu < 0.5;
    k_n = 3E/(alpha(1-2nu)) of Eq. 12 diverges at 0.5)."""

    E_pa: float
    nu: float

    def __post_init__(self) -> None:
        if not (self.E_pa > 0 and np.isfinite(self.E_pa)):
            raise InputError(f"elastic material: E_pa must be > 0, got {self.E_pa}")
        if not (-1.0 < self.nu < 0.5):
            raise InputError(
                f"elastic material: nu must lie in (-1, 0.5) (k_n = 3E/(alpha(1-2nu)) diverges at "
                f"0.5), got {self.nu}")


@dataclass(frozen=True)
class DCMaterial:
    """Duncan-Chang non-linear elastic material (Eqs. 2-10): tangent E_t, nu_t from the stress,
    per DLSM particle or per FEM cell."""

    params: DCParams
    settings: DCSettings = DCSettings()



@dataclass(frozen=True)
class Zoned:
    """Different materials in one body: ``materials[k]`` fills the region (3-D physical group)
    ``groups[k]``: the particles of that set (DLSM), the cells of that group (FEM). Elastic and
    Duncan-Chang zones may be mixed (a stiff foundation under a DC fill)."""

    groups: tuple[str, ...]
    materials: tuple[ElasticMaterial | DCMaterial, ...]

    def __post_init__(self) -> None:
        if len(self.groups) != len(self.materials) or not self.groups:
            raise InputError("zoned material: one material per group, at least one")
        if len(set(self.groups)) != len(self.groups):
            raise InputError(f"zoned material: a group named twice in {list(self.groups)}")
        for m in self.materials:
            if not isinstance(m, (ElasticMaterial, DCMaterial)):
                raise InputError(f"zoned material: a zone must be elastic or Duncan-Chang, got {m!r}")


Material = ElasticMaterial | DCMaterial | Zoned


def zones(material: Material) -> tuple[ElasticMaterial | DCMaterial, ...]:
    """The materials of a body, one per zone (one for a single material)."""
    return material.materials if isinstance(material, Zoned) else (material,)


def has_dc(material: Material) -> bool:
    """Whether any zone is Duncan-Chang (the state needs the incremental DC update)."""
    return any(isinstance(m, DCMaterial) for m in zones(material))


def top_nu(material: Material) -> float:
    """The largest Poisson ratio any zone can reach (elastic nu, or the DC cap)."""
    return max(m.nu if isinstance(m, ElasticMaterial) else m.settings.nu_cap for m in zones(material))
